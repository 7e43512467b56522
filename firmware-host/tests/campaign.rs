//! An evaluation campaign rehearsed end to end against the emulator, as separate
//! processes: `firmware-host emulate` (the twin's arms on the emulated CAN bus, its
//! cameras, and a session that follows the campaign's announcements: it resets the scene
//! to each announced trial's reset, says "next" and judges with the twin's predicate),
//! `firmware-host campaign` (2 subtasks x 3 trials, shuffled) with `embodirsi-policy`
//! logging every prompt it is sent, and this test as a second operator console that
//! marks some trials itself (success on two, re-record on one) before the emulator's
//! judgement would. The campaign is killed (SIGKILL) once 4 trials are scored, and
//! resumed by the same command.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use firmware_host::lcm::auth::OperatorKey;
use firmware_host::lcm::types::{CampaignTrialMsg, OperatorEventMsg, Signature};
use firmware_host::lcm::udpm::{DEFAULT_URL, LcmPublisher, LcmSubscriber, UdpmUrl};

mod common;
use common::SHARED_CPU_DRIVER;

const IMAGE: usize = 64;
/// The emulator fails a trial the predicate has not passed after this, s.
const MAX_SECONDS: f64 = 3.0;

fn state(out: &Path) -> serde_json::Value {
    std::fs::read_to_string(out.join("campaign.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(serde_json::Value::Null)
}

fn scored(out: &Path) -> usize {
    state(out)["slots"].as_array().map_or(0, |s| s.iter().filter(|s| !s["trial"].is_null()).count())
}

fn campaign(d: &Path, log: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_firmware-host"))
        .args(["campaign", "--plan"])
        .arg(d.join("campaign.toml"))
        .arg("--out")
        .arg(d.join("out"))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(d.join(log)).unwrap())
        .spawn()
        .unwrap()
}

/// `operator_event_t.kind`s.
const SUCCESS: i8 = 2;
const FAILURE: i8 = 3;
const RE_RECORD: i8 = 4;
const NEXT: i8 = 6;

/// The test's own operator console, signed as `console`: with `says_next` it says
/// "next" to each attempt announced; half a second after it first hears an attempt
/// running (the trial has frames to record by then) it marks it as `decide` says (slot,
/// attempt -> kind). Returns the marks it sent.
fn console(
    key: PathBuf,
    stop: Arc<AtomicBool>,
    says_next: bool,
    decide: fn(i32, i32) -> Option<i8>,
) -> std::thread::JoinHandle<Vec<(i32, i32, i8)>> {
    std::thread::spawn(move || {
        let key = OperatorKey::load(&key).unwrap();
        let url = UdpmUrl::parse(DEFAULT_URL).unwrap();
        let mut sub = LcmSubscriber::new(&url, std::net::Ipv4Addr::LOCALHOST).unwrap();
        let mut publisher = LcmPublisher::new(&url, std::net::Ipv4Addr::LOCALHOST).unwrap();
        let (mut marked, mut sequence) = (Vec::new(), 0);
        let mut heard: Option<(CampaignTrialMsg, Instant)> = None;
        let mut started: Vec<(i32, i32)> = Vec::new();
        let mut send = |kind: i8, session: i64| {
            sequence += 1;
            let mut e = OperatorEventMsg {
                utime: 0,
                kind,
                detail: "console".into(),
                signature: Signature { session, sequence, sender: "console".into(), mac: [0; 32] },
            };
            e.signature.mac = key.sign("EMBODIRSI_OPERATOR", &e.encode_unsigned());
            publisher.publish("EMBODIRSI_OPERATOR", &e.encode()).unwrap();
        };
        while !stop.load(Ordering::Relaxed) {
            if let Ok(Some((ch, data))) = sub.recv(Duration::from_millis(20))
                && ch == "EMBODIRSI_CAMPAIGN"
                && let Ok(m) = CampaignTrialMsg::decode(&data)
            {
                let key = (m.trial, m.attempt);
                if says_next && !m.running && !m.done && !started.contains(&key) {
                    started.push(key);
                    send(NEXT, m.session);
                }
                if m.running && heard.as_ref().is_none_or(|(h, _)| (h.trial, h.attempt) != key) {
                    heard = Some((m, Instant::now()));
                }
            }
            let Some((m, since)) = heard.as_ref() else { continue };
            let done = marked.iter().any(|(t, a, _)| (*t, *a) == (m.trial, m.attempt));
            if done || since.elapsed() < Duration::from_millis(500) {
                continue;
            }
            let Some(kind) = decide(m.trial, m.attempt) else { continue };
            send(kind, m.session);
            marked.push((m.trial, m.attempt, kind));
        }
        marked
    })
}

#[test]
fn a_campaign_killed_after_four_trials_resumes_and_scores_each_trial_once() {
    if !common::inside_netns("a_campaign_killed_after_four_trials_resumes_and_scores_each_trial_once") {
        return;
    }
    let d = std::env::temp_dir().join(format!("fh-campaign-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let (key, out) = (common::operator_key(&d), d.join("out"));
    let lcm = format!("[lcm]\nenabled = true\nkey_file = {key:?}\nstate_hz = 50\n");

    // The policy: the echo policy, logging the prompts it is sent.
    let policy_exe = testkit::bins::workspace_bin("embodirsi-policy", Path::new(env!("CARGO_BIN_EXE_firmware-host")));
    let mut server = Command::new(policy_exe)
        .args(["--ws", "127.0.0.1:0", "--log-prompts"])
        .arg(d.join("prompts.tsv"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut first = [0u8; 64];
    let n = server.stdout.as_mut().unwrap().read(&mut first).unwrap();
    let line = String::from_utf8_lossy(&first[..n]).to_string();
    let url = line.split_whitespace().find(|w| w.starts_with("ws://")).expect(&line).to_string();

    let session =
        format!("[session]\nfollow_campaign = true\nmax_seconds = {MAX_SECONDS}\nreport = {:?}\n", d.join("emu"));
    let (bus, rig, mut emu) = common::camera_emulator(&d, IMAGE, &format!("{lcm}{session}"));
    let home = sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap().home;
    std::fs::write(
        d.join("run.toml"),
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n{SHARED_CPU_DRIVER}[loop]\nmode = \"evaluation\"\n\
             [policy]\nprompt = \"a prompt the campaign replaces\"\nask_every_steps = 25\n\
             [cameras]\nrig = {rig:?}\npolicy_image_size = {IMAGE}\n{lcm}\
             [evaluation]\nstart_pose = {:?}\nstart_move_s = 1.0\n[recording]\ndataset = \"unused: the campaign's\"\n",
            home.0,
        ),
    )
    .unwrap();
    std::fs::write(
        d.join("campaign.toml"),
        format!(
            "kind = \"evaluation\"\nrun_config = \"run.toml\"\nscene = \"s1\"\nsubtasks = [\"S1-1\", \"S1-2\"]\n\
             trials = 3\norder = \"shuffled\"\nseed = 3\npolicy = \"{url}\"\n"
        ),
    )
    .unwrap();
    let stop_console = Arc::new(AtomicBool::new(false));
    // Slot 1's first attempt re-recorded, slots 2 and 5 succeed; the emulator judges the rest.
    let decide = |trial, attempt| match (trial, attempt) {
        (1, 1) => Some(RE_RECORD),
        (2, _) | (5, _) => Some(SUCCESS),
        _ => None,
    };
    let marks = console(key.clone(), stop_console.clone(), false, decide);

    let mut run = campaign(&d, "campaign-0.log");
    let t0 = Instant::now();
    while scored(&out) < 4 && t0.elapsed() < Duration::from_secs(180) && run.try_wait().unwrap().is_none() {
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = |name: &str| std::fs::read_to_string(d.join(name)).unwrap_or_default();
    assert_eq!(scored(&out), 4, "campaign-0.log:\n{}\nemulate.log:\n{}", log("campaign-0.log"), log("emulate.log"));
    run.kill().unwrap();
    let _ = run.wait();

    let mut resumed = campaign(&d, "campaign-1.log");
    let t1 = Instant::now();
    let status = loop {
        if let Some(s) = resumed.try_wait().unwrap() {
            break Some(s);
        }
        if t1.elapsed() > Duration::from_secs(180) {
            let _ = resumed.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    stop_console.store(true, Ordering::Relaxed);
    let marked = marks.join().unwrap();
    let _ = Command::new("kill").args(["-INT", &emu.id().to_string()]).status();
    let _ = emu.wait();
    let _ = server.kill();
    let _ = server.wait();
    let context = format!("campaign-1.log:\n{}\nemulate.log:\n{}", log("campaign-1.log"), log("emulate.log"));
    assert!(status.is_some_and(|s| s.success()), "the resumed campaign ends by itself once complete\n{context}");

    // Exactly the 6 planned trials, each once, in the plan's order.
    let s = state(&out);
    let slots = s["slots"].as_array().unwrap();
    let report: serde_json::Value = serde_json::from_str(&log("out/report.json")).unwrap();
    let trials = report["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 6, "{context}");
    assert!(out.join("report.md").exists() && out.join("resets.png").exists(), "eval's three views");
    assert_eq!(s["sessions"].as_array().unwrap().len(), 2, "two runs of the command");
    for (slot, t) in slots.iter().zip(trials) {
        assert_eq!((&slot["task"], &slot["task_trial"], &slot["seed"]), (&t["task"], &t["trial"], &t["seed"]));
    }
    let ended = |slot: &serde_json::Value| -> Vec<String> {
        slot["attempts"].as_array().unwrap().iter().map(|a| a["ended"].as_str().unwrap().to_string()).collect()
    };
    assert_eq!(ended(&slots[1])[0], "re_record", "the console's re-record voids slot 1's first attempt");
    assert!(ended(&slots[1]).len() >= 2, "and it is done again: {:?}", ended(&slots[1]));
    for k in [2, 5] {
        assert_eq!(ended(&slots[k]).last().unwrap(), "success", "the console marked slot {k} success");
    }
    assert!(marked.contains(&(1, 1, RE_RECORD)), "{marked:?}");

    // The table, by hand from the marks: per task, success marks over scored trials.
    let mut by_task: std::collections::BTreeMap<String, (u32, u32)> = Default::default();
    for slot in slots {
        let last = ended(slot).last().unwrap().clone();
        assert!(last == "success" || last == "failure", "a scored slot ends in a mark: {last}");
        let e = by_task.entry(slot["task"].as_str().unwrap().to_string()).or_default();
        e.0 += u32::from(last == "success");
        e.1 += 1;
    }
    let rates: Vec<f64> = by_task.values().map(|(s, n)| 100.0 * *s as f64 / *n as f64).collect();
    for t in report["tasks"].as_array().unwrap() {
        let (s, n) = by_task[t["task"].as_str().unwrap()];
        assert_eq!((t["successes"].as_u64().unwrap(), t["trials"].as_u64().unwrap()), (u64::from(s), u64::from(n)));
    }
    let mean = rates.iter().sum::<f64>() / 2.0;
    let sd = ((rates[0] - mean).powi(2) + (rates[1] - mean).powi(2)).sqrt();
    let scene = &report["scenes"][0];
    assert!((scene["mean_percent"].as_f64().unwrap() - mean).abs() < 1e-9, "{scene}");
    assert!((scene["sd_percent"].as_f64().unwrap() - sd).abs() < 1e-9, "{scene}");

    // The emulator set up and judged each scored trial on the slot's reset.
    let emulated: serde_json::Value = serde_json::from_str(&log("emu/report.json")).unwrap();
    for t in trials.iter().filter(|t| t["success"] == false) {
        let same = emulated["trials"].as_array().unwrap().iter().any(|e| {
            (&e["task"], &e["trial"], &e["seed"], &e["success"]) == (&t["task"], &t["trial"], &t["seed"], &t["success"])
        });
        assert!(same, "the emulator judged {t} on its reset\n{context}");
    }

    // Every prompt the policy was sent is the instruction of the trial then running, in
    // the order the trials ran (attempts in slot order are chronological).
    let scene_spec = sim_twin::Scene::load("s1").unwrap();
    let instruction = |task: &str| scene_spec.spec.tasks.iter().find(|t| t.id == task).unwrap().instruction.clone();
    let mut expected: Vec<String> = Vec::new();
    for slot in slots {
        for _ in slot["attempts"].as_array().unwrap() {
            let text = instruction(slot["task"].as_str().unwrap());
            if expected.last() != Some(&text) {
                expected.push(text);
            }
        }
    }
    let mut sent: Vec<String> = Vec::new();
    for line in log("prompts.tsv").lines() {
        let prompt = line.split_once('\t').unwrap().1.to_string();
        if sent.last() != Some(&prompt) {
            sent.push(prompt);
        }
    }
    assert_eq!(sent, expected, "the prompts sent follow the trials' tasks");

    // The resumed run's dataset holds its scored trials, each on its slot's reset.
    let ds = record::lerobot::Dataset::open(&out.join("sessions/001/dataset")).unwrap();
    ds.validate().unwrap();
    let in_second: Vec<&serde_json::Value> =
        slots.iter().filter(|s| s["attempts"].as_array().unwrap().last().unwrap()["session"] == 1).collect();
    let judged: Vec<_> = ds.episodes.iter().filter(|e| e.meta.success.is_some()).collect();
    assert_eq!(judged.len(), in_second.len(), "one evaluation episode per trial scored in the second run");
    for (e, slot) in judged.iter().zip(&in_second) {
        assert_eq!(e.meta.seed, slot["seed"].as_u64().unwrap());
        assert_eq!(e.meta.task, instruction(slot["task"].as_str().unwrap()));
    }
    std::fs::remove_dir_all(&d).unwrap();
}

/// Two campaigns' folders (their state written as `firmware-host campaign` writes it,
/// marked here) pooled by `embodirsi report merge`: the pooled table is the one counted
/// by hand; a campaign of another policy is refused unless `--allow-mixed`.
#[test]
fn report_merge_pools_two_campaigns_and_refuses_another_policy() {
    use firmware_host::campaign::plan::LoadedPlan;
    use firmware_host::campaign::state::{CampaignState, Ended};
    let exe = testkit::bins::workspace_bin("embodirsi", Path::new(env!("CARGO_BIN_EXE_firmware-host")));
    let d = tempfile::tempdir().unwrap();
    let plan = LoadedPlan::from_toml_str(
        "run_config = \"run.toml\"\nscene = \"s1\"\nsubtasks = [\"S1-1\", \"S1-2\"]\ntrials = 2\n",
        d.path(),
    )
    .unwrap();
    // Day 1: S1-1 success, failure; S1-2 success, success. Day 2: all failures but one.
    let days = [("day1", "ckpt-a", [true, false, true, true]), ("day2", "ckpt-a", [false, true, false, false])];
    let other = ("other", "ckpt-b", [true; 4]);
    for (name, policy, outcomes) in days.iter().chain([&other]) {
        let mut s = CampaignState::new(&plan, policy, "robot").unwrap();
        for (slot, success) in outcomes.iter().enumerate() {
            s.begin(slot, 0);
            s.end(slot, if *success { Ended::Success } else { Ended::Failure }, "", 5.0);
        }
        let dir = d.path().join(name);
        std::fs::create_dir_all(&dir).unwrap();
        s.write(&dir, &plan.scene).unwrap();
    }
    let merge = |extra: &[&str], inputs: &[&str]| {
        let mut c = Command::new(&exe);
        c.args(["report", "merge", "--out"]).arg(d.path().join("pooled")).args(extra);
        c.args(inputs.iter().map(|i| d.path().join(i)));
        c.output().unwrap()
    };
    let out = merge(&[], &["day1", "day2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let pooled: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.path().join("pooled/report.json")).unwrap()).unwrap();
    assert_eq!(pooled["trials"].as_array().unwrap().len(), 8);
    // By hand: S1-1 2 of 4 (50 %), S1-2 2 of 4 (50 %); mean 50, SD 0; pooled 4 of 8.
    let rows: Vec<_> = pooled["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (t["task"].as_str().unwrap().to_string(), t["successes"].as_u64().unwrap(), t["trials"].as_u64().unwrap())
        })
        .collect();
    assert_eq!(rows, [("S1-1".to_string(), 2, 4), ("S1-2".to_string(), 2, 4)]);
    assert_eq!(pooled["scenes"][0]["mean_percent"], 50.0);
    assert_eq!(pooled["pooled_successes"], 4);
    assert!(d.path().join("pooled/report.md").exists() && d.path().join("pooled/resets.png").exists());

    let refused = merge(&[], &["day1", "other"]);
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && why.contains("policy") && why.contains("--allow-mixed"), "{why}");
    let mixed = merge(&["--allow-mixed"], &["day1", "other"]);
    assert!(mixed.status.success(), "{}", String::from_utf8_lossy(&mixed.stderr));
    let twice = merge(&[], &["day1", "day1"]);
    assert!(String::from_utf8_lossy(&twice.stderr).contains("count twice"));
}

/// A HIL collection campaign, quota 1 per task, with the test as the operator's console
/// ("next", then a mark): a failed episode stays in the dataset but fills no quota, a
/// re-recorded one is dropped, and the campaign ends by itself once each task has its
/// success; every episode carries its trial's task and reset.
#[test]
fn a_collection_campaign_fills_each_quota_with_success_marked_episodes() {
    if !common::inside_netns("a_collection_campaign_fills_each_quota_with_success_marked_episodes") {
        return;
    }
    let (d, bus, mut emu) = common::emulated_station("collection-campaign");
    let key = common::operator_key(&d);
    std::fs::write(
        d.join("run.toml"),
        format!(
            "[bus]\ntransport = \"emulated\"\nemulated_dir = {bus:?}\n{SHARED_CPU_DRIVER}[loop]\nmode = \"hil_collection\"\n\
             [lcm]\nenabled = true\nkey_file = {key:?}\nstate_hz = 50\n"
        ),
    )
    .unwrap();
    std::fs::write(
        d.join("campaign.toml"),
        "kind = \"collection\"\nrun_config = \"run.toml\"\nscene = \"s1\"\nsubtasks = [\"S1-1\", \"S1-2\"]\ntrials = 1\n",
    )
    .unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let decide = |trial, attempt| match (trial, attempt) {
        (0, 1) => Some(FAILURE),
        (1, 1) => Some(RE_RECORD),
        _ => Some(SUCCESS),
    };
    let marks = console(key, stop.clone(), true, decide);
    let mut run = campaign(&d, "campaign.log");
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = run.try_wait().unwrap() {
            break Some(s);
        }
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = run.kill();
            break None;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    stop.store(true, Ordering::Relaxed);
    let marked = marks.join().unwrap();
    let _ = emu.kill();
    let _ = emu.wait();
    let log = std::fs::read_to_string(d.join("campaign.log")).unwrap_or_default();
    assert!(status.is_some_and(|s| s.success()), "the campaign ends once each quota is filled\n{log}");
    assert_eq!(marked, [(0, 1, FAILURE), (0, 2, SUCCESS), (1, 1, RE_RECORD), (1, 2, SUCCESS)], "{log}");

    let out = d.join("out");
    let ds = record::lerobot::Dataset::open(&out.join("sessions/000/dataset")).unwrap();
    ds.validate().unwrap();
    let scene = sim_twin::Scene::load("s1").unwrap();
    let instruction = |task: &str| scene.spec.tasks.iter().find(|t| t.id == task).unwrap().instruction.clone();
    let episodes: Vec<_> = ds.episodes.iter().map(|e| (e.meta.task.clone(), e.meta.success)).collect();
    assert_eq!(
        episodes,
        [(instruction("S1-1"), Some(false)), (instruction("S1-1"), Some(true)), (instruction("S1-2"), Some(true))],
        "the failure kept, the re-record dropped"
    );
    let s = state(&out);
    for (e, slot) in ds.episodes.iter().skip(1).zip(s["slots"].as_array().unwrap()) {
        assert_eq!(e.meta.seed, slot["seed"].as_u64().unwrap(), "each episode on its trial's reset");
        assert_eq!(serde_json::to_value(&e.meta.reset).unwrap(), slot["reset"]);
        assert_eq!(e.meta.data_source, record::DataSource::Hil);
    }
    std::fs::remove_dir_all(&d).unwrap();
}
