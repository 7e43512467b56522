//! `firmware-host run` with cameras (real GStreamer pipelines: `videotestsrc` encoded to
//! JPEG, as a UVC camera sends MJPEG) against `firmware-host emulate`: the policy gets
//! every camera's image at its size, the HIL dataset holds the frames, and a camera that
//! stops mid-episode stops the arms with a sensor fault and leaves an episode that is
//! not a success.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

mod common;
use common::SHARED_CPU_DRIVER;

/// Two real-time processes per test: one scenario at a time on a small CI machine.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

const CAMERAS: [&str; 3] = ["cam_high", "cam_left_wrist", "cam_right_wrist"];

/// A rig of three live test sources at 320 x 240 and 15 Hz: two sending JPEG (as a UVC
/// camera sends MJPEG), `cam_right_wrist` RGB (as a YUYV camera arrives, converted);
/// `cam_left_wrist` ends after `left_frames` frames when given.
fn rig(d: &Path, left_frames: Option<u32>) -> PathBuf {
    let mut text = String::new();
    for (i, name) in CAMERAS.iter().enumerate() {
        let limit = match (i, left_frames) {
            (1, Some(n)) => format!(" num-buffers={n}"),
            _ => String::new(),
        };
        let (encode, format) =
            if i == 2 { ("videoconvert ! video/x-raw,format=RGB", "rgb") } else { ("jpegenc", "jpeg") };
        text += &format!(
            "[[camera]]\nname = \"{name}\"\nwidth = 320\nheight = 240\nfps = 15\n\
             pipeline = \"videotestsrc is-live=true pattern=ball{limit} ! video/x-raw,width=320,height=240,framerate=15/1 ! {encode}\"\n\
             format = \"{format}\"\nstale_after_ms = 300\nfov_y_deg = 60\n\
             mount = {{ world = {{ eye = [0.0, 0.0, 0.6], look_at = [0.4, 0.0, 0.0] }} }}\n\n"
        );
    }
    let path = d.join("rig.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Holds the arms at their first observed pose; counts observations and checks each
/// carries the three cameras at 64 x 64.
struct Still {
    observations: Arc<AtomicU64>,
    bad: Arc<AtomicU64>,
    pose: Option<[f32; 14]>,
}

impl policy_bridge::Policy for Still {
    fn infer(&mut self, obs: &policy_bridge::ObservationView<'_>) -> Result<Vec<[f32; 14]>, String> {
        let names: Vec<_> = obs.images.iter().map(|(n, _)| *n).collect();
        let sized = obs.images.iter().all(|(_, i)| (i.width, i.height, i.rgb.len()) == (64, 64, 64 * 64 * 3));
        let lit = obs.images.iter().all(|(_, i)| i.rgb.iter().any(|&b| b > 0));
        if names != CAMERAS || !sized || !lit {
            self.bad.fetch_add(1, Ordering::Relaxed);
        }
        self.observations.fetch_add(1, Ordering::Relaxed);
        Ok(vec![*self.pose.get_or_insert(obs.state); 50])
    }
}

struct Served {
    observations: Arc<AtomicU64>,
    bad: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

fn serve(name: &str) -> Served {
    let (observations, bad, stop) = (Arc::default(), Arc::default(), Arc::new(AtomicBool::new(false)));
    let mut policy = Still { observations: Arc::clone(&observations), bad: Arc::clone(&bad), pose: None };
    let (name, flag) = (name.to_string(), stop.clone());
    let thread = std::thread::spawn(move || {
        let mut s = policy_bridge::shm::ShmServer::create(&name).unwrap();
        s.serve(&mut policy, &flag).unwrap();
    });
    Served { observations, bad, stop, thread }
}

/// The ALOHA rig with every camera emulated, at 160 x 120 and 15 Hz.
fn emulated_rig(d: &Path) -> PathBuf {
    let mut text = String::new();
    for (i, name) in CAMERAS.iter().enumerate() {
        let mount = if i == 0 {
            "{ world = { eye = [-0.12, 0.0, 0.62], look_at = [0.36, 0.0, 0.0] } }".to_string()
        } else {
            let arm = if i == 1 { "left" } else { "right" };
            format!("{{ wrist = {{ arm = \"{arm}\", xyz = [0.0, 0.06, -0.09], rpy = [-0.35, 0.0, 3.14159] }} }}")
        };
        text += &format!(
            "[[camera]]\nname = \"{name}\"\nwidth = 160\nheight = 120\nfps = 15\nemulated = true\n\
             stale_after_ms = 400\nfov_y_deg = 60\nmount = {mount}\n\n"
        );
    }
    let path = d.join("emulated-rig.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run(d: &Path, bus: &Path, rig: &Path, policy: &str, seconds: f64) -> serde_json::Value {
    let cfg = d.join("run.toml");
    std::fs::write(
        &cfg,
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n{SHARED_CPU_DRIVER}[loop]\nmode = \"hil_collection\"\n\
             [run]\nseconds = {seconds}\n[policy]\nspec = \"shm:{policy}\"\nprompt = \"hold\"\n\
             [recording]\ndataset = {:?}\nmcap = {:?}\ntask = \"hold\"\n[cameras]\nrig = {rig:?}\npolicy_image_size = 64\n",
            d.join("dataset"),
            d.join("run.mcap"),
        ),
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .args(["run", "--config"])
        .arg(&cfg)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(text.lines().last().unwrap()).unwrap()
}

fn stop(mut emu: std::process::Child) {
    let _ = Command::new("kill").args(["-INT", &emu.id().to_string()]).status();
    let _ = emu.wait();
}

#[test]
fn the_policy_gets_every_cameras_image_and_the_dataset_holds_the_frames() {
    let _serial = serial();
    let (d, bus, emu) = common::emulated_station("cameras-run");
    let name = format!("fh-cam-{}", std::process::id());
    let policy = serve(&name);
    let r = run(&d, &bus, &rig(&d, None), &name, 3.0);
    policy.stop.store(true, Ordering::Relaxed);
    policy.thread.join().unwrap();
    stop(emu);
    let s = &r["session"];
    assert_eq!(s["faults_seen"], "none", "{r}");
    let observations = policy.observations.load(Ordering::Relaxed);
    assert!(observations >= 3, "{observations} observations: {r}");
    assert_eq!(policy.bad.load(Ordering::Relaxed), 0, "observations without the three 64x64 images");
    let cams = &s["cameras"];
    assert_eq!(cams["faults"].as_array().unwrap().len(), 0, "{cams}");
    for h in cams["health"].as_array().unwrap() {
        assert!(h["frames"].as_u64().unwrap() >= 30, "{h}");
    }
    // Capture to request: a 15 Hz camera's newest frame is at most one interval (67 ms)
    // old, plus the machine's scheduling.
    let p50 = cams["observation_age_ms"][0].as_f64().unwrap();
    assert!(p50 < 100.0, "{cams}");

    let ds = record::lerobot::Dataset::open(&d.join("dataset")).unwrap();
    let frames_checked = ds.validate().unwrap();
    assert!(frames_checked > 100, "{frames_checked} frames");
    let frames = ds.read_episode(0).unwrap();
    assert!(frames.iter().all(|f| f.images.len() == 3 && f.images.iter().all(|i| (i.width, i.height) == (320, 240))));
    // Each row names the frame each camera gave and its age: a 15 Hz camera's frame is
    // held for about three 50 Hz rows, never older than the staleness budget.
    let timing: Vec<_> = frames.iter().map(|f| f.images[0].timing.expect("camera timing")).collect();
    assert!(timing.windows(2).all(|w| w[1].seq >= w[0].seq));
    assert!(timing.iter().all(|t| (0.0..=300.0).contains(&t.age_ms)), "{timing:?}");
    let distinct = timing.iter().map(|t| t.seq).collect::<std::collections::BTreeSet<_>>().len();
    assert!(distinct * 2 < timing.len() && distinct * 5 > timing.len(), "{distinct} frames over {} rows", timing.len());
    let data = d.join("dataset/data/chunk-000/file-000.parquet");
    let check = "import sys, io, pyarrow.parquet as pq\nfrom PIL import Image\n\
                 t = pq.read_table(sys.argv[1]).to_pydict()\n\
                 for cam, kind in (('cam_high', 'JPEG'), ('cam_left_wrist', 'JPEG'), ('cam_right_wrist', 'PNG')):\n\
                 \x20   im = Image.open(io.BytesIO(t['observation.images.' + cam][0]['bytes']))\n\
                 \x20   assert (im.format, im.size) == (kind, (320, 240)), (cam, im.format, im.size)\n\
                 assert len(t['observation.camera_frame_seq'][0]) == 3 and len(t['observation.camera_frame_age_ms'][0]) == 3\n\
                 print('ok', len(t['observation.state']))\n";
    let out = Command::new(testkit::python::data_python()).args(["-c", check]).arg(&data).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // The MCAP log holds every camera's frames as foxglove.CompressedImage: the JPEG
    // cameras' own, the RGB camera's encoded in its pipeline.
    assert_eq!(r["camera_frames_not_logged"], 0, "{r}");
    let check = "import sys, json, base64, collections\nfrom mcap.reader import make_reader\n\
                 n = collections.Counter()\n\
                 for schema, channel, message in make_reader(open(sys.argv[1], 'rb')).iter_messages():\n\
                 \x20   if schema.name == 'foxglove.CompressedImage':\n\
                 \x20       m = json.loads(message.data)\n\
                 \x20       assert m['format'] == 'jpeg' and base64.b64decode(m['data'])[:2] == b'\\xff\\xd8'\n\
                 \x20       n[channel.topic] += 1\n\
                 print(json.dumps(n))\n";
    let out =
        Command::new(testkit::python::data_python()).args(["-c", check]).arg(d.join("run.mcap")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let counts: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for cam in CAMERAS {
        let n = counts[format!("/camera/{cam}")].as_u64().unwrap_or(0);
        assert!(n >= 30, "{n} frames of {cam} in the log: {counts}");
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_camera_that_stops_mid_episode_stops_the_arms_and_the_episode_is_no_success() {
    let _serial = serial();
    let (d, bus, emu) = common::emulated_station("cameras-fault");
    let name = format!("fh-camfault-{}", std::process::id());
    let policy = serve(&name);
    // 30 frames at 15 Hz: the left wrist camera ends about 2 s in.
    let r = run(&d, &bus, &rig(&d, Some(30)), &name, 4.0);
    policy.stop.store(true, Ordering::Relaxed);
    policy.thread.join().unwrap();
    stop(emu);
    let s = &r["session"];
    assert_eq!(s["final_source"], "stopped", "{r}");
    assert_eq!(s["stop_cause"], "fault", "{r}");
    assert!(s["faults_seen"].as_str().unwrap().contains("sensor"), "{r}");
    let faults = s["cameras"]["faults"].as_array().unwrap();
    assert!(faults[0].as_str().unwrap().contains("cam_left_wrist"), "{faults:?}");
    assert_eq!(r["at_rest_when_disabled"], true, "{r}");
    // No command stepped faster than its joint's velocity limit through the stop.
    let settings = control::LoopConfig::default().validate().unwrap();
    let dt = settings.period_ns as f64 * 1e-9;
    for (j, step) in s["max_joint_steps"].as_array().unwrap().iter().enumerate() {
        assert!(step.as_f64().unwrap() <= settings.limits.joint(j).velocity * dt * (1.0 + 1e-9), "joint {j}: {r}");
    }
    // What was recorded before the fault is kept, unjudged, with the fault named.
    let ds = record::lerobot::Dataset::open(&d.join("dataset")).unwrap();
    ds.validate().unwrap();
    let first = &ds.episodes[0].meta;
    assert_eq!(first.success, None, "{first:?}");
    assert!(
        first.events.iter().any(|e| e.kind == record::EpisodeEventKind::Fault && e.reason.contains("cam_left_wrist")),
        "{:?}",
        first.events
    );
    assert!(ds.episodes.iter().all(|e| e.meta.success != Some(true)));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn the_emulator_serves_the_twins_cameras_and_the_robot_process_sees_the_scene() {
    let _serial = serial();
    let d = std::env::temp_dir().join(format!("fh-cameras-emulated-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let (bus, rig) = (d.join("bus"), emulated_rig(&d));
    std::fs::write(
        d.join("emulate.toml"),
        format!("[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n[twin]\nscene = \"s1\"\n[cameras]\nrig = {rig:?}\n"),
    )
    .unwrap();
    let emu = Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .args(["emulate", "--config"])
        .arg(d.join("emulate.toml"))
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    for _ in 0..300 {
        if bus.join("can1.dev").exists() && bus.join("camera-cam_right_wrist.port").exists() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let name = format!("fh-camemu-{}", std::process::id());
    let policy = serve(&name);
    let r = run(&d, &bus, &rig, &name, 3.0);
    // A camera the emulator silences at run time (`camera_silent`) is a camera fault:
    // the arms stop.
    std::fs::rename(d.join("dataset"), d.join("dataset-first")).unwrap();
    let silence = {
        let bus = bus.clone();
        std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(1500));
            Command::new(env!("CARGO_BIN_EXE_firmware-host"))
                .args(["inject", "--dir"])
                .arg(&bus)
                .args(["camera_silent", "2"])
                .status()
                .unwrap()
        })
    };
    let silenced = run(&d, &bus, &rig, &name, 3.0);
    assert!(silence.join().unwrap().success());
    std::fs::remove_dir_all(d.join("dataset")).unwrap();
    std::fs::rename(d.join("dataset-first"), d.join("dataset")).unwrap();
    policy.stop.store(true, Ordering::Relaxed);
    policy.thread.join().unwrap();
    stop(emu);
    assert_eq!(silenced["session"]["stop_cause"], "fault", "{silenced}");
    assert!(silenced.to_string().contains("cam_right_wrist"), "the camera is named: {silenced}");
    let s = &r["session"];
    assert_eq!(s["faults_seen"], "none", "{r}");
    assert!(policy.observations.load(Ordering::Relaxed) >= 3, "{r}");
    assert_eq!(policy.bad.load(Ordering::Relaxed), 0, "observations without the three images");
    // The recorded frames are the twin's renders: the head camera sees the table (not a
    // flat image), and its view of the scene matches a render of the same rig here.
    let ds = record::lerobot::Dataset::open(&d.join("dataset")).unwrap();
    ds.validate().unwrap();
    let frames = ds.read_episode(0).unwrap();
    let head = &frames.last().unwrap().images[0];
    assert_eq!((head.width, head.height), (160, 120));
    let twin = sim_twin::Twin::new(
        sim_twin::Scene::load("s1").unwrap(),
        sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap(),
        0,
    )
    .unwrap();
    let rig = cameras::Rig::load(&rig).unwrap();
    let camera = sim_twin::render::Camera::from_spec(&rig.cameras[0]).unwrap();
    let mut local = sim_twin::render::Frame::new(160, 120);
    sim_twin::render::Renderer::new(&twin).render(&twin, &camera, &mut local).unwrap();
    let diff = head.rgb.iter().zip(&local.rgb).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>()
        / local.rgb.len() as f64;
    let spread = {
        let mean = local.rgb.iter().map(|&v| v as f64).sum::<f64>() / local.rgb.len() as f64;
        local.rgb.iter().map(|&v| (v as f64 - mean).abs()).sum::<f64>() / local.rgb.len() as f64
    };
    assert!(spread > 10.0, "the head camera sees a scene, not a flat image ({spread})");
    assert!(diff < spread / 3.0, "served head image differs from the twin's render by {diff} (spread {spread})");
    std::fs::remove_dir_all(&d).unwrap();
}
