//! The `embodirsi` binary: help, bad input named clearly, and the benchmark's JSON line.

use std::process::Command;

fn embodirsi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_embodirsi"))
}

fn write_config(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("embodirsi-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn help_documents_every_bench_loop_flag() {
    let out = embodirsi().args(["bench", "loop", "--help"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for flag in ["--rate", "--seconds", "--spin-us", "--config", "--lock-memory", "--fifo-priority", "--cpu", "--check"]
    {
        assert!(text.contains(flag), "--help lacks {flag}:\n{text}");
    }
}

#[test]
fn an_invalid_rate_is_named() {
    let out = embodirsi().args(["bench", "loop", "--rate", "0", "--seconds", "0.1"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("rate_hz") && err.contains("--rate"), "{err}");
}

#[test]
fn an_unknown_config_field_is_named_with_the_file() {
    let path = write_config("unknown.toml", "rate_hz = 500.0\n[watchdog.policy]\nhold_s = 0.1\nstop_after_s = 1.0\n");
    let out = embodirsi().args(["bench", "loop", "--seconds", "0.1", "--config"]).arg(&path).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("hold_s") && err.contains("unknown.toml"), "{err}");
}

#[test]
fn limits_with_min_above_max_are_named() {
    let path = write_config(
        "limits.toml",
        "[limits.right.wrist_angle]\nmin = 1.0\nmax = -1.0\nvelocity = 2.0\nacceleration = 5.0\n",
    );
    let out = embodirsi().args(["bench", "loop", "--seconds", "0.1", "--config"]).arg(&path).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("limits.right.wrist_angle: min (1) is greater than max (-1)"), "{err}");
}

#[test]
fn bench_loop_prints_a_table_and_a_json_last_line() {
    let out = embodirsi().args(["bench", "loop", "--rate", "1000", "--seconds", "0.2"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("period error p99 (us)"));
    let last = text.lines().last().unwrap();
    let json: serde_json::Value = serde_json::from_str(last).unwrap();
    assert_eq!(json["rate_hz"], 1000.0);
    let f = |side: &str, key: &str| json[side][key].as_f64().unwrap_or_else(|| panic!("{side}.{key}: {json}"));
    for side in ["realtime", "baseline"] {
        assert_eq!(json[side]["ticks"], 200);
        // The quantiles are ordered and the error is what a 1 ms loop can have: every tick
        // ran, so none was late by the whole 0.2 s run.
        let (p50, p99, max) =
            (f(side, "p50_period_error_us"), f(side, "p99_period_error_us"), f(side, "max_period_error_us"));
        assert!(0.0 <= p50 && p50 <= p99 && p99 <= max && max < 200_000.0, "{side}: {p50} {p99} {max}");
        let (c50, c99, cmax) = (f(side, "p50_compute_us"), f(side, "p99_compute_us"), f(side, "max_compute_us"));
        assert!(0.0 < c50 && c50 <= c99 && c99 <= cmax, "{side}: compute {c50} {c99} {cmax}");
        // 200 ticks in at least 0.2 s of wall time (a tick can start late, never early).
        let rate = f(side, "achieved_rate_hz");
        assert!(rate > 0.0 && rate <= 1000.0 * 1.01, "{side}: {rate} Hz");
        let received =
            json[side]["records_received"].as_u64().unwrap() + json[side]["records_dropped"].as_u64().unwrap();
        assert!(received <= 200, "{side}: {received} records of 200 ticks");
    }
    // The ratio is the baseline's p99 over the real-time loop's (JSON has no infinity:
    // a real-time p99 of 0 gives null).
    let realtime_p99 = f("realtime", "p99_period_error_us");
    match json["p99_period_error_ratio"].as_f64() {
        Some(ratio) => {
            let want = f("baseline", "p99_period_error_us") / realtime_p99;
            assert!((ratio - want).abs() <= 1e-9 * want.abs().max(1.0), "{ratio} against {want}");
        }
        None => assert_eq!(realtime_p99, 0.0, "{json}"),
    }
}

fn last_json(out: &std::process::Output) -> serde_json::Value {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    serde_json::from_str(text.lines().last().unwrap()).unwrap()
}

#[test]
fn kin_fk_prints_the_tool_pose_of_both_models() {
    let out = embodirsi().args(["kin", "fk", "--arm", "vx300s", "--joints", "0,0,0,0,0,0"]).output().unwrap();
    let json = last_json(&out);
    let x = json["tcp"]["position_m"][0].as_f64().unwrap();
    assert!((x - 0.529294).abs() < 1e-9, "{json}");
    let out = embodirsi().args(["kin", "fk", "--arm", "piper", "--joints", "0,1.2,-1,0,0.3,0"]).output().unwrap();
    let q = last_json(&out)["tcp"]["quaternion_wxyz"].as_array().unwrap().len();
    assert_eq!(q, 4);
    let out = embodirsi().args(["kin", "fk", "--arm", "ur5", "--joints", "0,0,0,0,0,0"]).output().unwrap();
    assert!(String::from_utf8(out.stderr).unwrap().contains("unknown arm `ur5` (known: piper, vx300s)"));
    let out = embodirsi().args(["kin", "fk", "--joints", "0,0,0"]).output().unwrap();
    assert!(String::from_utf8(out.stderr).unwrap().contains("expected 6 angles"));
}

#[test]
fn sim_runs_deterministically_and_reports_its_real_time_factor() {
    let run = || embodirsi().args(["sim", "--scene", "s3", "--seed", "1", "--seconds", "0.5"]).output().unwrap();
    let (a, b) = (last_json(&run()), last_json(&run()));
    assert_eq!(a["ticks"], 250);
    assert_eq!(a["sim_seconds"], 0.5);
    let (rtf, wall) = (a["real_time_factor"].as_f64().unwrap(), a["wall_seconds"].as_f64().unwrap());
    assert!(wall > 0.0 && (rtf - 0.5 / wall).abs() <= 1e-9 * rtf, "{a}");
    assert_eq!(a["state_hash"], b["state_hash"]);
    let out = embodirsi().args(["sim", "--scene", "s9"]).output().unwrap();
    assert!(String::from_utf8(out.stderr).unwrap().contains("unknown scene `s9`"));
}

#[test]
fn render_writes_a_png_and_names_a_bad_camera() {
    let path = std::env::temp_dir().join(format!("embodirsi-cli-{}-s1.png", std::process::id()));
    let out = embodirsi()
        .args(["render", "--scene", "s1", "--camera", "cam_high", "--width", "64", "--height", "48", "--out"])
        .arg(&path)
        .output()
        .unwrap();
    last_json(&out);
    assert_eq!(&std::fs::read(&path).unwrap()[1..4], b"PNG");
    let out = embodirsi().args(["render", "--camera", "cam_top", "--out"]).arg(&path).output().unwrap();
    assert!(String::from_utf8(out.stderr).unwrap().contains("unknown camera `cam_top`"));
}

#[test]
fn bench_sim_and_render_print_their_figures() {
    let json = last_json(&embodirsi().args(["bench", "sim", "--scene", "s1", "--seconds", "0.2"]).output().unwrap());
    let f = |v: &serde_json::Value, key: &str| v[key].as_f64().unwrap_or_else(|| panic!("{key}: {v}"));
    for drive in ["servo", "servo_fast", "motors"] {
        let d = &json[drive];
        // 0.2 s of 2 ms steps; the rate, the step time and the real-time factor agree.
        assert_eq!(d["steps"], 100, "{json}");
        let (rate, step_us, rtf) = (f(d, "steps_per_s"), f(d, "mean_step_us"), f(d, "real_time_factor"));
        assert!(rate > 0.0 && (rate * step_us * 1e-6 - 1.0).abs() < 1e-6, "{drive}: {rate} steps/s, {step_us} us");
        assert!((rtf - rate * 0.002).abs() <= 1e-6 * rtf, "{drive}: real-time factor {rtf} at {rate} steps/s");
    }
    let speedup = f(&json, "speedup");
    let want = f(&json["servo"], "steps_per_s") / f(&json["motors"], "steps_per_s");
    assert!((speedup - want).abs() <= 1e-9 * want, "{speedup} against {want}");
    let json = last_json(&embodirsi().args(["bench", "render", "--frames", "5", "--size", "64"]).output().unwrap());
    assert_eq!((&json["frames"], &json["size"]), (&5.into(), &64.into()), "{json}");
    let (fps, ips, image_us) = (f(&json, "frames_per_s"), f(&json, "images_per_s"), f(&json, "mean_image_us"));
    // Three cameras a frame; the mean image time is the inverse of the image rate.
    assert!(fps > 0.0 && (ips - 3.0 * fps).abs() <= 1e-6 * ips, "{json}");
    assert!((ips * image_us * 1e-6 - 1.0).abs() < 1e-6, "{json}");
}

#[test]
fn real2sim_rectify_separates_the_shipped_scan() {
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../sim-twin/assets/real2sim/desk_scan/manifest.json");
    let out_path = std::env::temp_dir().join(format!("embodirsi-rect-{}.json", std::process::id()));
    let out =
        embodirsi().args(["real2sim", "rectify", "--manifest", manifest, "--out"]).arg(&out_path).output().unwrap();
    let json = last_json(&out);
    assert!(!json["overlaps_before"].as_array().unwrap().is_empty());
    assert!(json["overlaps_after"].as_array().unwrap().is_empty());
    let written: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    assert_eq!(written["objects"].as_array().unwrap().len(), 8);
}

#[test]
fn a_rectified_scan_becomes_a_scene_that_simulates_and_renders() {
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../sim-twin/assets/real2sim/desk_scan/manifest.json");
    let scene = std::env::temp_dir().join(format!("embodirsi-desk-{}.toml", std::process::id()));
    last_json(&embodirsi().args(["real2sim", "scene", "--manifest", manifest, "--out"]).arg(&scene).output().unwrap());
    let run = last_json(
        &embodirsi().args(["sim", "--motion", "hold", "--seconds", "1", "--scene"]).arg(&scene).output().unwrap(),
    );
    // Rectified objects settle where they are: nothing is thrown apart by interpenetration.
    assert_eq!(run["objects_moved"], 0, "{run}");
    let png = scene.with_extension("png");
    last_json(
        &embodirsi()
            .args(["render", "--width", "64", "--height", "48", "--scene"])
            .arg(&scene)
            .arg("--out")
            .arg(&png)
            .output()
            .unwrap(),
    );
}

#[test]
fn dataset_validate_accepts_lerobots_data_and_names_a_missing_file() {
    let root = testkit::data::lerobot_written(testkit::data::IMAGE_DATASET);
    let out = embodirsi().args(["dataset", "validate"]).arg(&root).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8(out.stdout).unwrap().contains("2 episodes, 40 frames at 50 fps"));
    let json = last_json(&embodirsi().args(["dataset", "info"]).arg(&root).output().unwrap());
    assert_eq!(json["frames"], 40);
    let missing = std::env::temp_dir().join("embodirsi-no-dataset-here");
    let out = embodirsi().args(["dataset", "validate"]).arg(&missing).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8(out.stderr).unwrap().contains("meta/info.json"));
}

#[test]
fn sim_records_a_lerobot_dataset_that_validates() {
    let root = std::env::temp_dir().join(format!("embodirsi-simrec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let json = last_json(
        &embodirsi()
            .args(["sim", "--scene", "s2", "--seconds", "0.5", "--image-size", "32", "--record"])
            .arg(&root)
            .output()
            .unwrap(),
    );
    assert_eq!(json["frames_recorded"], 25);
    let out = embodirsi().args(["dataset", "validate"]).arg(&root).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // Recording into an existing dataset is refused, and it stays intact.
    let out = embodirsi().args(["sim", "--scene", "s2", "--seconds", "0.1", "--record"]).arg(&root).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8(out.stderr).unwrap().contains("a dataset exists here already"));
    assert!(embodirsi().args(["dataset", "validate"]).arg(&root).output().unwrap().status.success());
}

#[test]
fn sim_logs_an_mcap_that_the_official_reader_opens() {
    let path = std::env::temp_dir().join(format!("embodirsi-sim-{}.mcap", std::process::id()));
    last_json(&embodirsi().args(["sim", "--scene", "s3", "--seconds", "0.4", "--mcap"]).arg(&path).output().unwrap());
    let check = "import sys\nfrom mcap.reader import make_reader\nr = make_reader(open(sys.argv[1], 'rb'))\ns = r.get_summary()\n\
                 t = {c.topic: s.schemas[c.schema_id].name for c in s.channels.values()}\n\
                 assert t['/camera/cam_high'] == 'foxglove.CompressedImage' and t['/tf'] == 'foxglove.FrameTransforms', t\n\
                 assert s.statistics.message_count > 200, s.statistics.message_count\nprint('ok')\n";
    let out =
        std::process::Command::new(testkit::python::data_python()).args(["-c", check]).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn dataset_merge_takes_lerobots_data_and_counts_each_episode_once() {
    let root = testkit::data::lerobot_written(testkit::data::IMAGE_DATASET);
    let out = std::env::temp_dir().join(format!("embodirsi-merge-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let json =
        last_json(&embodirsi().args(["dataset", "merge", "--out"]).arg(&out).args([&root, &root]).output().unwrap());
    assert_eq!(
        (json["episodes_read"].as_u64(), json["episodes_written"].as_u64(), json["duplicates"].as_u64()),
        (Some(4), Some(2), Some(2))
    );
    assert!(embodirsi().args(["dataset", "validate"]).arg(&out).output().unwrap().status.success());
}

#[test]
fn sigint_during_a_logged_run_finishes_the_mcap_and_records_no_half_episode() {
    let dir = std::env::temp_dir().join(format!("embodirsi-sigint-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (mcap, dataset) = (dir.join("run.mcap"), dir.join("dataset"));
    let child = embodirsi()
        .args(["sim", "--scene", "s1", "--seconds", "600", "--image-size", "16", "--mcap"])
        .arg(&mcap)
        .arg("--record")
        .arg(&dataset)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    assert!(std::process::Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap().success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("interrupted"));
    // The log has its summary (finished cleanly), and the dataset holds no episode.
    let check = "import sys\nfrom mcap.reader import make_reader\ns = make_reader(open(sys.argv[1], 'rb')).get_summary()\nassert s is not None and s.statistics.message_count > 0\nprint('ok')\n";
    let py =
        std::process::Command::new(testkit::python::data_python()).args(["-c", check]).arg(&mcap).output().unwrap();
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let info = embodirsi().args(["dataset", "info"]).arg(&dataset).output().unwrap();
    assert!(
        String::from_utf8_lossy(&info.stdout).contains("\"episodes\":0"),
        "{}",
        String::from_utf8_lossy(&info.stdout)
    );
}

#[test]
fn kill_9_during_logging_leaves_an_mcap_that_recover_salvages() {
    let dir = std::env::temp_dir().join(format!("embodirsi-kill9-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (mcap, saved) = (dir.join("run.mcap"), dir.join("saved.mcap"));
    let mut child = embodirsi()
        .args(["sim", "--scene", "s1", "--seconds", "600", "--mcap"])
        .arg(&mcap)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(2000));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let json = last_json(
        &embodirsi().args(["dataset", "recover", "--mcap"]).arg(&mcap).arg("--out").arg(&saved).output().unwrap(),
    );
    assert_eq!(json["input_complete"], false);
    assert!(json["messages"].as_u64().unwrap() > 100, "{json}");
    let check = "import sys\nfrom mcap.reader import make_reader\ns = make_reader(open(sys.argv[1], 'rb')).get_summary()\nassert s.statistics.message_count > 100\nprint('ok')\n";
    let py =
        std::process::Command::new(testkit::python::data_python()).args(["-c", check]).arg(&saved).output().unwrap();
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
}

#[test]
fn kill_9_while_recording_episodes_leaves_every_committed_one_loadable() {
    let dir = std::env::temp_dir().join(format!("embodirsi-kill9-record-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut child = embodirsi()
        .args(["bench", "record", "--seconds", "600", "--episode-seconds", "0.5", "--height", "48", "--width", "64"])
        .arg("--out")
        .arg(&dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait for a few commits, then kill in the middle of the next episode.
    let info = dir.join("meta/info.json");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while std::time::Instant::now() < deadline {
        let text = std::fs::read_to_string(&info).unwrap_or_default();
        if serde_json::from_str::<serde_json::Value>(&text).is_ok_and(|v| v["total_episodes"].as_u64() >= Some(3)) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    std::thread::sleep(std::time::Duration::from_millis(230));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let out = embodirsi().args(["dataset", "validate"]).arg(&dir).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json = last_json(&embodirsi().args(["dataset", "info"]).arg(&dir).output().unwrap());
    let episodes = json["episodes"].as_u64().unwrap();
    assert!(episodes >= 3, "{json}");
    // Each committed episode has its 25 frames; the one cut short is not visible.
    assert_eq!(json["frames"].as_u64(), Some(25 * episodes), "{json}");
}

/// A policy moving both arms (a function of the policy step), served over shared memory
/// from a thread of this test process.
struct Sway;

impl policy_bridge::Policy for Sway {
    fn infer(&mut self, obs: &policy_bridge::ObservationView<'_>) -> Result<Vec<[f32; 14]>, String> {
        if obs.images.len() != 3 || obs.images.iter().any(|(_, i)| i.height != 224 || i.rgb.iter().all(|p| *p == 0)) {
            return Err("expected three rendered 224x224 cameras".into());
        }
        Ok((0..50)
            .map(|k| {
                let s = ((obs.step + k) as f32 * 0.02 * 2.5).sin();
                let mut a = [0f32; 14];
                for base in [0, 7] {
                    a[base + 1] = 0.5 + 0.3 * s;
                    a[base + 2] = -0.5 - 0.3 * s;
                    a[base + 6] = 0.5 + 0.4 * s;
                }
                a
            })
            .collect())
    }
}

#[test]
fn sim_with_an_out_of_process_policy_is_deterministic_in_lockstep() {
    let name = format!("cli-sim-{}", std::process::id());
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let server = {
        let (name, stop) = (name.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut s = policy_bridge::shm::ShmServer::create(&name).unwrap();
            s.serve(&mut Sway, &stop).unwrap();
            s.served
        })
    };
    let spec = format!("shm:{name}");
    let run = || {
        last_json(&embodirsi().args(["sim", "--scene", "s1", "--seconds", "2", "--policy", &spec]).output().unwrap())
    };
    let (a, b) = (run(), run());
    let hold =
        last_json(&embodirsi().args(["sim", "--scene", "s1", "--seconds", "2", "--motion", "hold"]).output().unwrap());
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let served = server.join().unwrap();
    assert_eq!(a["state_hash"], b["state_hash"], "same seed, same policy: bit-identical");
    assert_ne!(a["state_hash"], hold["state_hash"], "the policy moved the arms");
    // 2 s at a chunk per 25 steps: 4 chunks per run.
    assert_eq!(served, 8);
}

/// Every command path of the binary (`[]`, `["sim"]`, `["bench", "loop"]`, ...), from
/// the "Commands:" lists of the help texts.
fn command_paths() -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut todo = vec![Vec::<String>::new()];
    while let Some(path) = todo.pop() {
        let help = String::from_utf8(embodirsi().args(&path).arg("--help").output().unwrap().stdout).unwrap();
        let commands = help.lines().skip_while(|l| *l != "Commands:").skip(1).take_while(|l| !l.trim().is_empty());
        for name in commands.filter_map(|l| l.split_whitespace().next()).filter(|n| *n != "help") {
            todo.push([path.clone(), vec![name.to_string()]].concat());
        }
        out.push(path);
    }
    out.sort();
    out
}

/// docs/cli.md is the binary's own `--help` of every command, so it cannot drift from
/// the code. `EMBODIRSI_WRITE_CLI_DOCS=1 cargo test -p embodirsi --test cli` rewrites it.
#[test]
fn docs_cli_md_is_every_commands_help() {
    let mut doc = String::from(
        "# The command line\n\nEvery `embodirsi` command's `--help`, as the binary prints it (generated: \
         `EMBODIRSI_WRITE_CLI_DOCS=1 cargo test -p embodirsi --test cli`; a test fails when this file and the \
         binary disagree). The robot process has its own: `firmware-host --help`.\n",
    );
    for path in command_paths() {
        let help = String::from_utf8(embodirsi().args(&path).arg("--help").output().unwrap().stdout).unwrap();
        let title = if path.is_empty() { "embodirsi".to_string() } else { format!("embodirsi {}", path.join(" ")) };
        doc += &format!("\n## `{title}`\n\n```text\n{}\n```\n", help.trim_end());
    }
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/cli.md");
    if std::env::var_os("EMBODIRSI_WRITE_CLI_DOCS").is_some() {
        std::fs::write(&file, &doc).unwrap();
    }
    let written = std::fs::read_to_string(&file).unwrap_or_default();
    assert!(
        written == doc,
        "docs/cli.md is not the binary's help: run EMBODIRSI_WRITE_CLI_DOCS=1 cargo test -p embodirsi --test cli"
    );
}

/// Sizes and counts from the command line are checked before anything is allocated for
/// them: a huge frame or attempt plan is an error naming the flag, not an abort.
#[test]
fn huge_sizes_and_counts_are_refused_naming_the_flag() {
    let png = std::env::temp_dir().join(format!("embodirsi-cli-{}-huge.png", std::process::id()));
    let out = embodirsi()
        .args(["render", "--scene", "s1", "--width", "100000", "--height", "100000", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--width: 100000 is invalid"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let out = embodirsi()
        .args(["collect", "--scene", "s1", "--episodes", "4294967295", "--out"])
        .arg(dir.path().join("d"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("--episodes: 4294967295 is invalid"), "{err}");
    assert!(!dir.path().join("d").exists(), "nothing was written");
}

#[test]
fn the_round_commands_name_bad_input_before_running() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let o = embodirsi().args(args).current_dir(dir.path()).output().unwrap();
        assert!(!o.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = run(&["rollouts", "--scene", "s3", "--policy", "none", "--per-task", "2", "--retain", "3", "--out", "r"]);
    assert!(e.contains("--retain: 3 is invalid"), "{e}");
    let e = run(&["rollouts", "--scene", "s3", "--policy", "no-such-checkpoint", "--out", "r"]);
    assert!(e.contains("--policy no-such-checkpoint"), "{e}");
    // Rollouts that never finished (an empty log) are no input for attribution.
    std::fs::create_dir_all(dir.path().join("empty")).unwrap();
    std::fs::write(dir.path().join("empty/rollouts.jsonl"), "").unwrap();
    let e = run(&["attribute", "--scene", "s3", "--rollouts", "empty", "--out", "a"]);
    assert!(e.contains("holds no rollout record"), "{e}");
    let e = run(&["attribute", "--scene", "s3", "--rollouts", "none", "--out", "a"]);
    assert!(e.contains("--rollouts"), "{e}");
    // A hand-edited distribution: a weight beyond [0, 1], a task or group of another scene.
    for (text, says) in [
        (r#"{"alpha": 2.0, "hard": {}}"#, "alpha 2 is invalid"),
        (r#"{"alpha": 0.5, "hard": {"S9-1": []}}"#, "task S9-1 is not of scene"),
        (
            r#"{"alpha": 0.5, "hard": {"S3-2": [{"group": "moon", "range": {"x": [0, 0], "y": [0, 0], "yaw": [0, 0]}, "weight": 1}]}}"#,
            "reset group moon",
        ),
    ] {
        std::fs::write(dir.path().join("d.json"), text).unwrap();
        let e = run(&["collect", "--scene", "s3", "--task", "S3-2", "--distribution", "d.json", "--out", "c"]);
        assert!(e.contains("--distribution") && e.contains(says), "{e}");
        assert!(!dir.path().join("c").exists(), "a dataset was begun");
    }
}
