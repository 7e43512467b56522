//! `embodirsi collect`: validated demonstrations land in a valid LeRobot dataset with
//! every attempt logged, and the result does not depend on the number of threads.

use std::process::Command;

fn embodirsi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_embodirsi"))
}

fn collect(out: &std::path::Path, threads: usize) -> std::process::Output {
    embodirsi()
        .args(["collect", "--scene", "s1", "--task", "S1-4", "--episodes", "2", "--seed", "3", "--image-size", "32"])
        .args(["--threads", &threads.to_string(), "--out"])
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn collected_demonstrations_form_a_valid_dataset_and_do_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let (one, two) = (dir.path().join("one"), dir.path().join("two"));
    let a = collect(&one, 1);
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    let b = collect(&two, 2);
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    let v = embodirsi().args(["dataset", "validate"]).arg(&one).output().unwrap();
    assert!(v.status.success(), "{}{}", String::from_utf8_lossy(&v.stdout), String::from_utf8_lossy(&v.stderr));
    // Same attempts, same verdicts, same episodes (ids carry the final state hash).
    let log = |p: &std::path::Path| -> Vec<serde_json::Value> {
        std::fs::read_to_string(p.join("attempts.jsonl"))
            .unwrap()
            .lines()
            .map(|l| {
                let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
                v.as_object_mut().unwrap().remove("cpu_s");
                v
            })
            .collect()
    };
    let (la, lb) = (log(&one), log(&two));
    assert_eq!(la, lb);
    assert!(la.iter().filter(|l| l["accepted"] == true).count() == 2, "{la:?}");
    for line in &la {
        assert!(line["config_id"].as_str().unwrap().starts_with("s1_office/S1-4/"));
        assert!(line["reset"]["mouse"].is_array());
        if line["accepted"] == false {
            assert!(line["rejected_by"].is_string(), "a rejection names its validator: {line}");
        }
    }
    let episodes = |p: &std::path::Path| std::fs::read(p.join("meta/episodes/chunk-000/file-000.parquet")).unwrap();
    assert_eq!(episodes(&one), episodes(&two));
}

#[test]
fn an_unknown_task_is_named_with_the_scenes_tasks() {
    let dir = tempfile::tempdir().unwrap();
    let out = embodirsi()
        .args(["collect", "--scene", "s1", "--task", "S9-9", "--episodes", "1", "--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("S9-9") && err.contains("S1-1"), "{err}");
}

#[test]
fn a_perturbed_collection_records_the_clean_targets_as_actions_and_the_detoured_states() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, perturb: &str| {
        let out = dir.path().join(name);
        let o = embodirsi()
            .args([
                "collect",
                "--scene",
                "s1",
                "--task",
                "S1-4",
                "--episodes",
                "2",
                "--seed",
                "3",
                "--image-size",
                "16",
            ])
            .args(["--perturb-rad", perturb, "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        out
    };
    let (clean, perturbed) = (run("clean", "0"), run("perturbed", "0.03"));
    let log = std::fs::read_to_string(perturbed.join("attempts.jsonl")).unwrap();
    let peaks: Vec<f64> = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["detour_peak_rad"].as_f64().unwrap())
        .collect();
    assert!(peaks.iter().all(|&p| p > 0.0), "every perturbed attempt logs its detour: {peaks:?}");
    let (a, b) = (record::lerobot::Dataset::open(&clean).unwrap(), record::lerobot::Dataset::open(&perturbed).unwrap());
    for episode in 0..2 {
        let (fa, fb) = (a.read_episode(episode).unwrap(), b.read_episode(episode).unwrap());
        assert_eq!(fa.len(), fb.len(), "the same program, the same length");
        let (mut action_gap, mut state_gap): (f32, f32) = (0.0, 0.0);
        for (x, y) in fa.iter().zip(&fb) {
            for j in 0..14 {
                action_gap = action_gap.max((x.action[j] - y.action[j]).abs());
                state_gap = state_gap.max((x.state[j] - y.state[j]).abs());
            }
        }
        // Labels: the program's targets, whatever the arm did (float rounding aside).
        assert!(action_gap < 1e-5, "episode {episode}: actions differ by {action_gap} rad");
        assert!(state_gap > 0.01, "episode {episode}: the detour left the states {state_gap} rad from the clean run");
    }
    // Bad input is refused with the flag's name.
    let o = embodirsi()
        .args(["collect", "--scene", "s1", "--task", "S1-4", "--episodes", "1", "--perturb-rad=-1", "--out"])
        .arg(dir.path().join("bad"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--perturb-rad"), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn an_interrupted_collection_says_exactly_what_is_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cut");
    let mut child = embodirsi()
        .args(["collect", "--scene", "s1", "--task", "S1-4", "--episodes", "40", "--seed", "3", "--image-size", "32"])
        .args(["--threads", "2", "--out"])
        .arg(&out)
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Interrupt as soon as the first episode is committed, while later ones are in flight.
    let committed = |out: &std::path::Path| -> u64 {
        std::fs::read_to_string(out.join("meta/info.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| v["total_episodes"].as_u64())
            .unwrap_or(0)
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(240);
    while committed(&out) == 0 {
        assert!(std::time::Instant::now() < deadline, "no episode committed in 240 s");
        assert!(child.try_wait().unwrap().is_none(), "collect ended before it was interrupted");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let sent = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(sent.success());
    let result = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(!result.status.success(), "{stderr}");
    let said: u64 = stderr
        .split("interrupted: ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no 'interrupted: N episodes' in {stderr}"));
    assert_eq!(said, committed(&out), "{stderr}");
    // Every accepted attempt in the log is one of them.
    let logged = std::fs::read_to_string(out.join("attempts.jsonl"))
        .unwrap()
        .lines()
        .filter(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["episode_index"].is_u64())
        .count() as u64;
    assert_eq!(logged, said);
    let v = embodirsi().args(["dataset", "validate"]).arg(&out).output().unwrap();
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stderr));
}
