//! `firmware-host run` and `firmware-host emulate` as separate processes, talking Piper
//! frames over the emulated bus: scripted motion, a run-time fault, startup checks.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

mod common;
use common::SHARED_CPU_DRIVER;

/// The tests here run real-time processes (the loop, the emulator): one scenario at a
/// time, so that on a small CI machine they do not starve each other into stale feedback.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_firmware-host"))
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fh-proc-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `firmware-host emulate` on the bus in `d`, with `extra` config sections; returns
/// once it has bound its sockets.
fn emulate_with(d: &Path, extra: &str) -> Child {
    let cfg = d.join("emulate.toml");
    std::fs::write(&cfg, format!("[bus]\ntransport = \"emulated\"\nemulated_dir = {:?}\n{extra}", d.join("bus")))
        .unwrap();
    let child =
        bin().args(["emulate", "--config"]).arg(&cfg).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    for _ in 0..200 {
        if d.join("bus/can1.dev").exists() && d.join("bus/emulator.ctl").exists() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

fn emulator(d: &Path) -> Child {
    emulate_with(d, "[twin]\nscene = \"s1\"\n")
}

fn goal() -> Vec<f64> {
    let home = sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap().home;
    let mut g = home.0.to_vec();
    for base in [0, 7] {
        g[base] += 0.3;
        g[base + 1] += 0.2;
        g[base + 4] -= 0.3;
        g[base + 6] = 0.4;
    }
    g
}

fn run_config(d: &Path, seconds: f64) -> PathBuf {
    let cfg = d.join("run.toml");
    let g = goal();
    std::fs::write(
        &cfg,
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {:?}\n[run]\nseconds = {seconds}\nreport = {:?}\n\
             [recording]\nmcap = {:?}\n[motion]\nwaypoints = [{{ at_s = 1.2, position = {g:?} }}, {{ at_s = 2.0, position = {g:?} }}]\n",
            d.join("bus"),
            d.join("report.json"),
            d.join("run.mcap"),
        ),
    )
    .unwrap();
    cfg
}

fn last_json(out: &std::process::Output) -> serde_json::Value {
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().unwrap_or("{}"))
        .unwrap_or_else(|e| panic!("{e}: {text} / {}", String::from_utf8_lossy(&out.stderr)))
}

fn stop(mut child: Child) -> serde_json::Value {
    let pid = child.id().to_string();
    assert!(Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
    let _ = child.wait();
    let out = child.wait_with_output().unwrap();
    last_json(&out)
}

#[test]
fn a_scripted_motion_through_can_frames_between_two_processes_reaches_its_goal() {
    let _serial = serial();
    let d = dir("motion");
    let emu = emulator(&d);
    let out = bin().args(["run", "--config"]).arg(run_config(&d, 3.0)).output().unwrap();
    let stats = stop(emu);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r = last_json(&out);
    let s = &r["session"];
    assert_eq!(s["faults_seen"], "none", "{r}");
    let error = s["final_error"].as_f64().unwrap();
    assert!(error < 0.02, "final joint error {error} rad: {r}");
    assert_eq!(r["bus_counters"]["left"]["malformed"], 0);
    assert!(r["bus_counters"]["right"]["rx_frames"].as_u64().unwrap() > 5000, "{r}");
    // The emulator received the commands: 4 frames per tick per arm.
    assert!(stats["stats"]["feedback_sent"][0].as_u64().unwrap() > 5000, "{stats}");
    // The session was recorded.
    assert!(std::fs::metadata(d.join("run.mcap")).unwrap().len() > 10_000);
    assert!(d.join("report.json").exists());
}

#[test]
fn an_estop_injected_at_run_time_stops_the_arms_and_stays_reported() {
    let _serial = serial();
    let d = dir("inject");
    let emu = emulator(&d);
    let run = bin()
        .args(["run", "--config"])
        .arg(run_config(&d, 3.0))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    let inject = |words: &[&str]| {
        let out = bin().args(["inject", "--dir"]).arg(d.join("bus")).args(words).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    inject(&["bus_off", "right", "100"]);
    std::thread::sleep(Duration::from_millis(500));
    inject(&["estop", "left"]);
    let out = run.wait_with_output().unwrap();
    let _ = stop(emu);
    let r = last_json(&out);
    let faults = r["session"]["faults_seen"].as_str().unwrap();
    assert!(faults.contains("arm_estop") && faults.contains("communication"), "{r}");
    // The bus-off was logged with its reason, and the bus reopened.
    let events = r["driver_events"].as_array().unwrap();
    assert!(
        events.iter().any(|e| e["event"] == "bus_reopened" && e["arm"] == "right" && e["reason"] == "bus-off"),
        "{r}"
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("driver: {\"event\":\"bus_reopened\""));
    let bad = bin().args(["inject", "--dir"]).arg(d.join("bus")).args(["explode"]).output().unwrap();
    assert!(!bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("unknown fault"));
    assert_eq!(r["session"]["final_source"], "stopped");
    assert_eq!(r["session"]["stop_cause"], "fault");
}

/// What fails to open (an MCAP path that cannot be written, a policy nobody serves, a
/// setting that is not a number) is an error before the first enable frame: the drives
/// are never powered.
#[test]
fn what_cannot_be_opened_fails_before_the_drives_are_enabled() {
    let _serial = serial();
    for (name, edit, named) in [
        ("mcap", "mcap = \"/nonexistent/dir/run.mcap\"", "/nonexistent/dir/run.mcap"),
        ("policy", "[policy]\nspec = \"ws://127.0.0.1:1\"\ntimeout_s = 0.3", "[policy] spec"),
        ("timeout", "[policy]\ntimeout_s = nan", "policy.timeout_s"),
    ] {
        let d = dir(&format!("unopened-{name}"));
        let emu = emulator(&d);
        let cfg = run_config(&d, 1.0);
        let text = std::fs::read_to_string(&cfg).unwrap();
        let text = if name == "mcap" {
            text.lines()
                .map(|l| if l.starts_with("mcap") { edit.to_string() } else { l.to_string() })
                .collect::<Vec<_>>()
                .join("\n")
        } else {
            format!("{text}{edit}\n")
        };
        std::fs::write(&cfg, text).unwrap();
        let out = bin().args(["run", "--config"]).arg(&cfg).output().unwrap();
        let stats = stop(emu);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(named), "{name}: {err}");
        assert_eq!(stats["stats"]["enabled_at_end"], serde_json::json!([false, false]), "{name}: {stats}");
        assert_eq!(stats["stats"]["disables"], serde_json::json!([0, 0]), "{name}: never enabled: {stats}");
    }
}

/// SIGINT in the middle of a motion: the loop brakes the arms to rest, then the drives
/// are disabled (an arm disabled while moving would fall).
#[test]
fn an_interrupted_run_brakes_the_arms_to_rest_before_disabling_them() {
    let _serial = serial();
    let d = dir("interrupted");
    let emu = emulator(&d);
    let run = bin()
        .args(["run", "--config"])
        .arg(run_config(&d, 10.0))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Mid-motion: the script reaches its goal at 1.2 s from a start ~0.5 s in.
    std::thread::sleep(Duration::from_millis(1200));
    let pid = run.id().to_string();
    assert!(Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
    let out = run.wait_with_output().unwrap();
    let stats = stop(emu);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r = last_json(&out);
    assert_eq!((&r["interrupted"], &r["at_rest_when_disabled"]), (&true.into(), &true.into()), "{r}");
    let s = &stats["stats"];
    assert_eq!(s["enabled_at_end"], serde_json::json!([false, false]), "{stats}");
    assert_eq!(s["disables"], serde_json::json!([1, 1]), "{stats}");
    for arm in 0..2 {
        let speed = s["speed_at_disable"][arm].as_f64().unwrap();
        assert!(speed < 0.05, "arm {arm} was disabled moving at {speed} rad/s: {stats}");
    }
}

#[test]
fn startup_checks_say_what_is_wrong() {
    let _serial = serial();
    // No emulator: the arms do not answer.
    let d = dir("startup");
    let cfg = run_config(&d, 1.0);
    let text = std::fs::read_to_string(&cfg).unwrap().replace("[run]\n", "[run]\nstartup_timeout_s = 0.3\n");
    std::fs::write(&cfg, text).unwrap();
    let out = bin().args(["run", "--config"]).arg(&cfg).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("left arm on can0 sends no feedback"), "{err}");

    // A CAN interface that does not exist.
    let cfg = d.join("socketcan.toml");
    std::fs::write(&cfg, "[bus]\ntransport = \"socketcan\"\nleft = \"can97\"\nright = \"can98\"\n").unwrap();
    let out = bin().args(["run", "--config"]).arg(&cfg).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("CAN interface can97") && err.contains("ip link"), "{err}");

    // Inconsistent limits and unknown keys name the key.
    let cfg = d.join("limits.toml");
    std::fs::write(&cfg, "[loop.limits.left.elbow]\nmin = 1.0\nmax = -1.0\nvelocity = 1.0\nacceleration = 1.0\n")
        .unwrap();
    let out = bin().args(["run", "--config"]).arg(&cfg).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("limits.left.elbow"), "{err}");
    let cfg = d.join("typo.toml");
    std::fs::write(&cfg, "[driver]\nstale_after = 5\n").unwrap();
    let out = bin().args(["run", "--config"]).arg(&cfg).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("stale_after"), "{err}");
}

/// A policy holding both arms at a pose near home, a function of nothing but time.
struct Pose(Vec<f64>);

impl policy_bridge::Policy for Pose {
    fn infer(&mut self, obs: &policy_bridge::ObservationView<'_>) -> Result<Vec<[f32; 14]>, String> {
        let _ = obs.step;
        Ok(vec![std::array::from_fn(|j| self.0[j] as f32); 50])
    }
}

#[test]
fn run_drives_the_arms_from_an_out_of_process_policy_and_holds_then_stops_when_it_dies() {
    let _serial = serial();
    let d = dir("policy");
    let emu = emulator(&d);
    let name = format!("fh-run-{}", std::process::id());
    let stop_policy = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let server = {
        let (name, stop) = (name.clone(), stop_policy.clone());
        std::thread::spawn(move || {
            let mut s = policy_bridge::shm::ShmServer::create(&name).unwrap();
            s.serve(&mut Pose(goal()), &stop).unwrap();
            s.served
        })
    };
    let cfg = d.join("run-policy.toml");
    std::fs::write(
        &cfg,
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {:?}\n{SHARED_CPU_DRIVER}[run]\nseconds = 4.0\n\
             [policy]\nspec = \"shm:{name}\"\nprompt = \"hold the pose\"\n",
            d.join("bus")
        ),
    )
    .unwrap();
    let run = bin().args(["run", "--config"]).arg(&cfg).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    // The policy goes away after 2 s: the last chunk runs out, the watchdog holds, then stops.
    std::thread::sleep(Duration::from_millis(2000));
    stop_policy.store(true, std::sync::atomic::Ordering::Relaxed);
    let served = server.join().unwrap();
    let out = run.wait_with_output().unwrap();
    let _ = stop(emu);
    let r = last_json(&out);
    let s = &r["session"];
    assert!(served >= 2, "served {served}");
    assert_eq!(s["faults_seen"], "none", "{r}");
    assert!(s["policy"]["chunks"].as_u64().unwrap() >= 2, "{r}");
    // The arms reached the policy's pose before it went away.
    let fin: Vec<f64> = s["final_position"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let err = (0..14).filter(|j| j % 7 != 6).map(|j| (fin[j] - goal()[j]).abs()).fold(0.0, f64::max);
    assert!(err < 0.02, "joint error {err} to the policy's pose");
    assert_eq!(s["final_source"], "stopped", "{r}");
    assert_eq!(s["stop_cause"], "watchdog", "{r}");
    let events = s["events"].as_array().unwrap();
    assert!(events.iter().any(|e| e.as_str().unwrap().contains("watchdog_hold")), "{r}");
}

#[test]
fn leader_arms_on_the_buses_take_over_by_moving_and_the_followers_follow() {
    let _serial = serial();
    let d = dir("leader");
    let bus = d.join("bus");
    let target = "[0.3, 0.5, -0.5, 0.0, 0.2, 0.0, 0.3]";
    let rest = "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]";
    let leaders = format!(
        "{{ at_s = 1.5, arm = \"left\", position = {rest} }}, {{ at_s = 2.5, arm = \"left\", position = {target} }},\n\
         {{ at_s = 1.5, arm = \"right\", position = {rest} }}, {{ at_s = 2.5, arm = \"right\", position = {target} }},\n"
    );
    let emu = emulator_with_leaders(&d, &leaders);
    let run_cfg = d.join("run.toml");
    std::fs::write(
        &run_cfg,
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n{SHARED_CPU_DRIVER}[loop]\nmode = \"hil_collection\"\n\
             [run]\nseconds = 4.0\n[operator]\nleader_arms = true\nleader_takeover_rad = 0.05\n"
        ),
    )
    .unwrap();
    let out = bin().args(["run", "--config"]).arg(&run_cfg).output().unwrap();
    let _ = stop(emu);
    let r = last_json(&out);
    let s = &r["session"];
    assert_eq!(s["faults_seen"], "none", "{r}");
    let events: Vec<String> = s["events"].as_array().unwrap().iter().map(|e| e.as_str().unwrap().into()).collect();
    assert!(events.iter().any(|e| e.contains("\"to\":\"operator\"")), "moving a leader took over: {events:?}");
    assert!(s["intervention_ticks"].as_u64().unwrap() > 300, "{r}");
    let fin: Vec<f64> = s["final_position"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let want = [0.3, 0.5, -0.5, 0.0, 0.2, 0.0];
    let err = (0..6).map(|j| (fin[j] - want[j]).abs().max((fin[7 + j] - want[j]).abs())).fold(0.0, f64::max);
    assert!(err < 0.02, "the followers are {err} rad from the leaders");
    assert!((fin[6] - 0.3).abs() < 0.05 && (fin[13] - 0.3).abs() < 0.05, "grippers follow: {fin:?}");
}

/// The emulator with scripted leader arms on both buses.
fn emulator_with_leaders(d: &Path, leaders: &str) -> Child {
    emulate_with(d, &format!("[emulator]\nleaders = [\n{leaders}]\n"))
}

fn takeover_time_s(session: &serde_json::Value) -> Option<f64> {
    session["events"].as_array()?.iter().find_map(|e| {
        let e: serde_json::Value = serde_json::from_str(e.as_str()?).ok()?;
        // Loop time from the tick number (500 Hz); event times are CLOCK_MONOTONIC.
        (e["event"]["source_changed"]["to"] == "operator").then(|| e["tick"].as_f64().unwrap_or(0.0) * 0.002)
    })
}

#[test]
fn with_wait_for_alignment_a_far_leader_takes_over_only_once_brought_to_the_follower() {
    let _serial = serial();
    let d = dir("align");
    // The leaders rest far from the followers (which hold their home, all zeros); moving
    // them on (1.5 -> 2.0 s) asks for a takeover; they come to the followers' pose at
    // 3.0 -> 3.5 s.
    let (far, farther, near) = (
        "[0.6, 0.8, -0.8, 0.0, 0.4, 0.0, 1.0]",
        "[0.7, 0.9, -0.8, 0.0, 0.4, 0.0, 1.0]",
        "[0.03, 0.02, -0.02, 0.0, 0.0, 0.0, 1.0]",
    );
    let mut leaders = String::new();
    for arm in ["left", "right"] {
        for (t, p) in [(0.1, far), (1.5, far), (2.0, farther), (3.0, farther), (3.5, near)] {
            leaders += &format!("{{ at_s = {t}, arm = \"{arm}\", position = {p} }},\n");
        }
    }
    let emu = emulator_with_leaders(&d, &leaders);
    let run_cfg = d.join("run.toml");
    std::fs::write(
        &run_cfg,
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {:?}\n{SHARED_CPU_DRIVER}[loop]\nmode = \"hil_collection\"\n\
             [run]\nseconds = 5.0\n[operator]\nleader_arms = true\nleader_takeover_rad = 0.05\n\
             handover = \"wait_for_alignment\"\nalign_rad = 0.1\n",
            d.join("bus")
        ),
    )
    .unwrap();
    let out = bin().args(["run", "--config"]).arg(&run_cfg).output().unwrap();
    let _ = stop(emu);
    let r = last_json(&out);
    let s = &r["session"];
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("waiting for the leader arms"), "{stderr} {r}");
    let at = takeover_time_s(s).unwrap_or_else(|| panic!("no takeover: {r}"));
    // Leader motion starts at 1.5 s of emulator time (the loop starts a little later):
    // ramp mode would take over around then; here only after the leaders came back.
    assert!(at > 2.6, "took over at {at:.2} s, before the leaders were aligned");
    assert!(s["max_command_step"].as_f64().unwrap() < 0.02, "an aligned takeover does not jump: {r}");
}

#[test]
fn an_evaluation_run_scores_trials_from_the_keys_and_refuses_takeover() {
    let _serial = serial();
    let d = dir("eval");
    let emu = emulator(&d);
    let g = goal();
    let run_cfg = d.join("run.toml");
    let report = d.join("eval.json");
    std::fs::write(
        &run_cfg,
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {:?}\n{SHARED_CPU_DRIVER}[loop]\nmode = \"evaluation\"\n[run]\nseconds = 4.0\n\
             [operator]\nkeyboard = true\n[evaluation]\nreport = {report:?}\ntask = \"S1-4\"\n\
             [recording]\ntask = \"Place the mouse on the mouse pad.\"\ndataset = {:?}\n\
             [motion]\nwaypoints = [{{ at_s = 1.0, position = {g:?} }}]\n",
            d.join("bus"),
            d.join("eval-dataset"),
        ),
    )
    .unwrap();
    let mut child = bin()
        .args(["run", "--config"])
        .arg(&run_cfg)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut keys = child.stdin.take().unwrap();
    use std::io::Write;
    // Trial 0 succeeds; a takeover is refused; trial 1 starts and fails.
    for (wait_ms, key) in [(1500, "s"), (200, "t"), (300, "n"), (800, "f")] {
        std::thread::sleep(Duration::from_millis(wait_ms));
        keys.write_all(key.as_bytes()).unwrap();
        keys.flush().unwrap();
    }
    let out = child.wait_with_output().unwrap();
    let _ = stop(emu);
    let r = last_json(&out);
    let s = &r["session"];
    assert_eq!(s["intervention_ticks"], 0, "no takeover in evaluation: {r}");
    assert!(
        s["events"].as_array().unwrap().iter().any(|e| e.as_str().unwrap().contains("not_permitted_in_mode")),
        "{r}"
    );
    let e = &s["evaluation"];
    assert_eq!(e["tasks"][0]["trials"], 2, "{e}");
    assert_eq!(e["tasks"][0]["successes"], 1, "{e}");
    assert_eq!(e["tasks"][0]["task"], "S1-4");
    let written: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(written, *e);
    assert_eq!(written["scene_balanced_percent"], 50.0);
    // The trials are recorded as evaluation episodes with their outcomes.
    let ds = record::lerobot::Dataset::open(&d.join("eval-dataset")).unwrap();
    ds.validate().unwrap();
    let outcomes: Vec<_> = ds.episodes.iter().map(|e| e.meta.success).collect();
    assert_eq!(outcomes, vec![Some(true), Some(false)]);
    assert!(ds.episodes.iter().all(|e| e.meta.data_source == record::DataSource::Evaluation));
}
