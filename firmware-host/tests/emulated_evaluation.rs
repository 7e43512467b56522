//! An autonomous evaluation through the whole robot path, as separate processes:
//! `firmware-host emulate` (the twin's arms on the emulated CAN bus, its three cameras,
//! and an emulated session that resets the scene, says "next" and judges each trial with
//! the twin's success predicate) and `firmware-host run` (evaluation mode, the cameras,
//! the arms moved to the start pose between trials, the policy over openpi's websocket
//! from `embodirsi serve-policy` of a checkpoint trained here on a few demonstrations).
//! Each trial runs on the reset `embodirsi eval` draws for it, the robot process scores it
//! by the session's mark, and both runs' outcomes are printed side by side. They are not
//! asserted equal: a checkpoint of a few demonstrations passes or fails a reset by when it
//! is asked (one 50 Hz step sooner or later changes most outcomes in the twin itself), and
//! the emulated runs differ from one another; the figures are in
//! `docs/results/2026-12-24-emulated-evaluation.md`.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::SHARED_CPU_DRIVER;

const TASK: &str = "S1-1";
const TRIALS: usize = 4;
/// Rendered (and captured) image side, px: the rig's cameras are square at it, as
/// `eval --image-size` renders.
const IMAGE: usize = 96;
/// Trial length, s (this checkpoint's successes take 6 to 9 s).
const MAX_SECONDS: f64 = 12.0;
/// Both ask the policy at steps 0, 25, 50, ... (openpi's ALOHA runtime does; the robot
/// process with `[policy] ask_every_steps`).
const REPLAN: u64 = 25;

fn embodirsi(exe: &Path, args: &[&str], d: &Path) {
    let out = Command::new(exe).args(args).current_dir(d).output().unwrap();
    assert!(out.status.success(), "embodirsi {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// `firmware-host COMMAND --config d/COMMAND.toml`, its report on a pipe, its log in
/// `d/COMMAND.log`.
fn firmware_host(command: &str, d: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .args([command, "--config"])
        .arg(d.join(format!("{command}.toml")))
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(d.join(format!("{command}.log"))).unwrap())
        .spawn()
        .unwrap()
}

fn interrupt(child: &mut Child) {
    let _ = Command::new("kill").args(["-INT", &child.id().to_string()]).status();
}

fn trials(report: &Path) -> Vec<serde_json::Value> {
    let Ok(text) = std::fs::read_to_string(report) else { return Vec::new() };
    let r: serde_json::Value = serde_json::from_str(&text).unwrap();
    r["trials"].as_array().cloned().unwrap_or_default()
}

#[test]
fn an_emulated_evaluation_scores_the_trials_that_embodirsi_eval_scores() {
    let exe = testkit::bins::workspace_bin("embodirsi", Path::new(env!("CARGO_BIN_EXE_firmware-host")));
    // LCM's multicast needs a route: the session talks inside its own network namespace.
    if !common::inside_netns("an_emulated_evaluation_scores_the_trials_that_embodirsi_eval_scores") {
        return;
    }
    let d = std::env::temp_dir().join(format!("fh-emulated-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();

    // A checkpoint of a few demonstrations, and its evaluation in the twin.
    let size = IMAGE.to_string();
    embodirsi(
        &exe,
        &["collect", "--scene", "s1", "--task", TASK, "--episodes", "8", "--image-size", &size, "--out", "data"],
        &d,
    );
    embodirsi(&exe, &["train", "--dataset", "data", "--out", "ckpt", "--epochs", "15", "--image-size", "32"], &d);
    let (max_s, replan, trials_arg) = (MAX_SECONDS.to_string(), REPLAN.to_string(), TRIALS.to_string());
    embodirsi(
        &exe,
        &[
            "eval",
            "--scene",
            "s1",
            "--task",
            TASK,
            "--episodes",
            &trials_arg,
            "--seed",
            "0",
            "--policy",
            "ckpt",
            "--image-size",
            &size,
            "--max-seconds",
            &max_s,
            "--replan-steps",
            &replan,
            "--temporal-ensemble",
            "off",
            "--out",
            "sim-eval",
        ],
        &d,
    );

    // The same checkpoint served, and the emulated station with its session.
    let mut server = Command::new(&exe)
        .args(["serve-policy", "--transport", "websocket", "--addr", "127.0.0.1:0", "--ckpt"])
        .arg(d.join("ckpt"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(server.stdout.take().unwrap()), &mut line).unwrap();
    let url = line.split_whitespace().find(|w| w.starts_with("ws://")).expect(&line).to_string();
    let (bus, rig, key) = (d.join("bus"), common::emulated_rig(&d, IMAGE), common::operator_key(&d));
    let lcm = format!("[lcm]\nenabled = true\nkey_file = {key:?}\nstate_hz = 50\n");
    std::fs::write(
        d.join("emulate.toml"),
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n[twin]\nscene = \"s1\"\n[cameras]\nrig = {rig:?}\n\
             {lcm}[session]\ntask = \"{TASK}\"\ntrials = {TRIALS}\nseed = 0\nmax_seconds = {MAX_SECONDS}\n\
             report = {:?}\npolicy = \"ckpt\"\n",
            d.join("emu-eval")
        ),
    )
    .unwrap();
    let mut emu = firmware_host("emulate", &d);
    for _ in 0..500 {
        if bus.join("can1.dev").exists() && bus.join("camera-cam_right_wrist.port").exists() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }

    // The robot process: evaluation mode, the policy over the websocket, the cameras.
    let scene = sim_twin::Scene::load("s1").unwrap();
    let instruction = &scene.spec.tasks.iter().find(|t| t.id == TASK).unwrap().instruction;
    let home = sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap().home;
    std::fs::write(
        d.join("run.toml"),
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n{SHARED_CPU_DRIVER}[loop]\nmode = \"evaluation\"\n\
             [run]\nseconds = 300\n[policy]\nspec = \"{url}\"\nprompt = {instruction:?}\nask_every_steps = {REPLAN}\n\
             [cameras]\nrig = {rig:?}\npolicy_image_size = {IMAGE}\n{lcm}\
             [evaluation]\nreport = {:?}\nscene = \"s1_office\"\ntask = \"{TASK}\"\nstart_pose = {:?}\n\
             [recording]\ndataset = {:?}\ntask = {instruction:?}\n",
            d.join("run-eval.json"),
            home.0,
            d.join("robot-data"),
        ),
    )
    .unwrap();
    let mut run = firmware_host("run", &d);
    let emu_report = d.join("emu-eval/report.json");
    let t0 = Instant::now();
    while trials(&emu_report).len() < TRIALS && t0.elapsed() < Duration::from_secs(240) {
        if run.try_wait().unwrap().is_some() || emu.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    // Let the last mark reach the robot process, then stop it (it disables the drives).
    std::thread::sleep(Duration::from_millis(500));
    interrupt(&mut run);
    let out = run.wait_with_output().unwrap();
    interrupt(&mut emu);
    let _ = emu.wait();
    let _ = server.kill();
    let _ = server.wait();
    let log = |name: &str| std::fs::read_to_string(d.join(name)).unwrap_or_default();
    let context = format!("run.log:\n{}\nemulate.log:\n{}", log("run.log"), log("emulate.log"));
    assert!(out.status.success(), "{context}");
    let r: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    let s = &r["session"];
    assert_eq!(s["faults_seen"], "none", "{r}\n{context}");
    assert_eq!(s["intervention_ticks"], 0, "{r}");
    assert_eq!(s["cameras"]["faults"].as_array().unwrap().len(), 0, "{r}");
    assert!(s["policy"]["chunks"].as_u64().unwrap() >= 2 * TRIALS as u64, "{r}");
    assert_eq!(r["at_rest_when_disabled"], true, "{r}");

    let sim = trials(&d.join("sim-eval/report.json"));
    let emulated = trials(&emu_report);
    let robot = trials(&d.join("run-eval.json"));
    assert_eq!(emulated.len(), TRIALS, "{context}");
    assert_eq!(robot.len(), TRIALS, "the robot process scored each trial by the session's marks: {robot:?}");
    let outcome = |t: &serde_json::Value| t["success"].as_bool().unwrap();
    for k in 0..TRIALS {
        let (a, b) = (&sim[k], &emulated[k]);
        assert_eq!((&a["seed"], &a["reset"]), (&b["seed"], &b["reset"]), "trial {k}: the same reset");
        assert_eq!(outcome(&robot[k]), outcome(b), "trial {k}: the robot's mark is the session's verdict");
        assert_eq!(robot[k]["note"], b["note"], "trial {k}: the mark carries the predicate's reason");
        let seconds = b["duration_s"].as_f64().unwrap();
        assert!(if outcome(b) { seconds < MAX_SECONDS } else { seconds == MAX_SECONDS }, "trial {k}: {b}");
        eprintln!(
            "trial {k}: twin {} {:.1} s {:?} | emulated {} {seconds:.1} s {:?}",
            outcome(a),
            a["duration_s"].as_f64().unwrap(),
            a["note"],
            outcome(b),
            b["note"],
        );
    }
    // Each trial's first frame shows the trial's own reset, as the twin renders it (the
    // session once said "next" with the scene just reset, and the first observation
    // showed the trial before: 8-10 of 255 off, and a first chunk up to 0.8 rad apart).
    let ds = record::lerobot::Dataset::open(&d.join("robot-data")).unwrap();
    ds.validate().unwrap();
    assert_eq!(ds.episodes.len(), TRIALS, "one evaluation episode per trial");
    let station = sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap();
    let head = sim_twin::render::Camera::default_rig(IMAGE, IMAGE)[0];
    for (k, e) in ds.episodes.iter().enumerate() {
        assert_eq!(e.meta.success, Some(outcome(&emulated[k])), "episode {k} is marked as its trial");
        let first = ds.read_episode(e.index).unwrap().swap_remove(0);
        let seed = sim_twin::reset_sampler::eval_seed(0, TASK, k as u64);
        let twin = sim_twin::Twin::new(scene.clone(), station.clone(), seed).unwrap();
        let mut frame = sim_twin::render::Frame::new(IMAGE, IMAGE);
        sim_twin::render::Renderer::new(&twin).render(&twin, &head, &mut frame).unwrap();
        let seen = &first.images[0].rgb;
        let diff = seen.iter().zip(&frame.rgb).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>()
            / frame.rgb.len() as f64;
        assert!(diff < 3.0, "trial {k}: the first head image is {diff:.1} of 255 off the twin's render of its reset");
    }
    // The policy drove every trial from the start pose.
    let requests = s["policy"]["requests"].as_u64().unwrap();
    assert!(requests as f64 >= TRIALS as f64 * 0.9 * 50.0 / REPLAN as f64, "{requests} requests: {r}");
    std::fs::remove_dir_all(&d).unwrap();
}
