//! The external judge sees what the monitor sees: every `decide` request of a monitored
//! rollout carries the monitor's window of camera frames (each camera, oldest first, as
//! PNG files that exist when the judge reads them), and the folder goes with the judge.

use anyhow::Result;
use policy_bridge::protocol::{ActionReply, Observation};
use rsi::eval::rollout::{ChunkSource, RolloutOptions};
use rsi::monitor::judge::{ExternalJudge, WINDOW_FRAMES};
use rsi::monitored::{MonitoredOptions, run_monitored};

/// Holds the joints where they are.
struct Still;

impl ChunkSource for Still {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        Ok(ActionReply { start_step: obs.step, actions: vec![obs.state; 50], infer_ms: 0.0, server_ms: None })
    }
}

/// A judge that checks, for every `decide` request, that each image file it is given is
/// a PNG on disk, logs what it was shown (one JSON line per request) and says continue.
const JUDGE: &str = r#"
import json, os, sys
log = open(sys.argv[1], "w")
for line in sys.stdin:
    r = json.loads(line)
    seen = {}
    for cam, files in r.get("images", {}).items():
        ok = []
        for f in files:
            try:
                ok.append(open(f, "rb").read(8) == b"\x89PNG\r\n\x1a\n")
            except OSError:
                ok.append(False)
        seen[cam] = ok
    first = next(iter(r["images"].values()))[0]
    log.write(json.dumps({"time_s": r["time_s"], "times": r["image_times_s"], "seen": seen,
                          "files": r["images"], "on_disk": len(os.listdir(os.path.dirname(first)))}) + "\n")
    log.flush()
    print(json.dumps({"decision": "continue", "confidence": 0.5, "reason": "looked"}), flush=True)
"#;

#[test]
fn the_judge_is_shown_the_monitors_window_of_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (script, log) = (dir.path().join("judge.py"), dir.path().join("judge.jsonl"));
    std::fs::write(&script, JUDGE).unwrap();
    let scene = sim_twin::Scene::load("s1").unwrap();
    let settings = control::LoopConfig::default().validate().unwrap();
    let station = sim_twin::Station::new(Default::default()).unwrap();
    let g = motion::demo::DemoGenerator::for_task(scene, station, settings, Some("S1-1")).unwrap();
    let index = g.task_index("S1-1").unwrap();
    let options = MonitoredOptions {
        rollout: RolloutOptions { image_size: 24, max_seconds: 3.0, ..Default::default() },
        ..Default::default()
    };
    let mut judge = ExternalJudge::spawn(&format!("python3 {} {}", script.display(), log.display())).unwrap();
    run_monitored(&g, index, 5, 0, &mut Still, &options, Some(&mut judge)).unwrap();
    drop(judge);

    let requests: Vec<serde_json::Value> =
        std::fs::read_to_string(&log).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    // The monitor looks at 5 Hz: 14 looks in 3 s (not at step 0).
    assert!(requests.len() >= 10, "{} requests", requests.len());
    for (k, r) in requests.iter().enumerate() {
        let seen = r["seen"].as_object().unwrap();
        let names: Vec<&str> = seen.keys().map(|s| s.as_str()).collect();
        assert_eq!(names, ["cam_high", "cam_left_wrist", "cam_right_wrist"], "{r}");
        let window = (k + 1).min(WINDOW_FRAMES);
        for (cam, ok) in seen {
            let ok = ok.as_array().unwrap();
            assert_eq!(ok.len(), window, "{cam} in request {k}: {r}");
            assert!(ok.iter().all(|o| o == true), "{cam} in request {k}: a file was missing or not a PNG: {r}");
        }
        // Oldest first, the newest the look this request is about.
        let times: Vec<f64> = r["times"].as_array().unwrap().iter().map(|t| t.as_f64().unwrap()).collect();
        assert!(times.windows(2).all(|w| w[0] < w[1]) && times.last() == r["time_s"].as_f64().as_ref(), "{r}");
        // Only the window is on disk while the judge lives.
        assert_eq!(r["on_disk"].as_u64(), Some(3 * window as u64), "{r}");
    }
    // And nothing once it is gone.
    let last = requests.last().unwrap();
    let file = last["files"]["cam_high"][0].as_str().unwrap();
    let folder = std::path::Path::new(file).parent().unwrap();
    assert!(!folder.exists(), "{} outlived the judge", folder.display());
}
