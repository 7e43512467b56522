//! The supervisor end to end on a tiny S3 RSI workflow (R0's scene check,
//! demonstrations, training and evaluation, then one round of monitored rollouts,
//! attribution, adaptive demonstrations, accumulation, a value model and advantage
//! labels, training from R0's policy and evaluation) through `embodirsi workflow` and MCP: a supervisor killed with SIGKILL
//! while its training job runs is restarted and reconciles the job instead of rerunning
//! it, and the reports equal an uninterrupted run's; a corrupt artifact makes exactly its
//! skill and its dependents redo, with the old outputs kept aside.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use supervisor::store::Store;
use supervisor::{JobState, SkillId, SkillKind};

const SPEC: &str = r#"
scene = "s3"
task = "S3-2"
seed = 0
threads = 2
rounds = 1

[scene_check]
attempts = 1
image_size = 32

[motion]
episodes = 2
image_size = 32

[train]
# Long enough (about 4 s here) that the restarted supervisor finds the job still running.
epochs = 24
image_size = 16

[eval]
episodes = 2
max_seconds = 8.0
image_size = 32

[round]
rollouts = 4
retain = 2
# Time for a correction to finish the task (the tiny R0 policy needs them all).
max_seconds = 20.0
episodes = 2
epochs = 4
attribute_args = ["--grid-min-observations", "1", "--grid-min-failures", "1"]
"#;

/// The workflow's skills, in order.
fn skills() -> Vec<SkillId> {
    let spec = supervisor::WorkflowSpec::from_toml(SPEC, Path::new("spec.toml")).unwrap();
    supervisor::skill::workflow(&spec, Path::new("/run")).unwrap().iter().map(|s| s.id).collect()
}

const R0_TRAIN: SkillId = SkillId::r0(SkillKind::Train);

fn embodirsi(args: &[&str], run: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_embodirsi")).args(args).arg("--run").arg(run).output().unwrap()
}

fn text(o: &Output) -> String {
    format!("{}\n{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

fn init(run: &Path, spec_text: &str) {
    let spec = run.with_extension("toml");
    std::fs::write(&spec, spec_text).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["workflow", "init", "--spec"])
        .arg(&spec)
        .arg("--run")
        .arg(run)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
}

/// R0's and R1's reports' trials, without the policy's path (which names the run folder).
fn trials(run: &Path) -> serde_json::Value {
    let of = |round| {
        let path = supervisor::skill::report_path(run, round);
        let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        assert_eq!(report["tasks"][0]["trials"], 2, "{report}");
        serde_json::json!({ "trials": report["trials"], "tasks": report["tasks"] })
    };
    serde_json::json!({ "r0": of(0), "r1": of(1) })
}

fn jobs_of(run: &Path, skill: SkillId) -> Vec<supervisor::JobRecord> {
    Store::open(run).unwrap().jobs().unwrap().into_iter().filter(|j| j.skill == skill).collect()
}

#[test]
fn a_killed_supervisor_reconciles_its_running_job_and_a_corrupt_artifact_redoes_only_its_dependents() {
    let dir = tempfile::tempdir().unwrap();

    // The uninterrupted run.
    let straight = dir.path().join("straight");
    init(&straight, SPEC);
    let o = embodirsi(&["workflow", "run"], &straight);
    assert!(o.status.success(), "{}", text(&o));
    let expected = trials(&straight);
    for skill in skills() {
        assert_eq!(jobs_of(&straight, skill).len(), 1, "{skill}");
    }
    // The round's rollouts were corrected, kept and accumulated with both rounds'
    // demonstrations.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(straight.join("r1/rollouts/summary.json")).unwrap()).unwrap();
    let kept = summary["tasks"][0]["retained"].as_u64().unwrap();
    assert!(kept > 0, "no rollout kept: {summary}");
    let merged = record::lerobot::Dataset::open(&supervisor::skill::training_data(&straight, 1)).unwrap();
    assert_eq!(merged.info.total_episodes, 2 + kept + 2);
    // The round's policy trained on the value model's labelled copy of that data.
    let r1_train = jobs_of(&straight, SkillId::of(1, SkillKind::Train)).pop().unwrap();
    let labelled = supervisor::skill::annotated_dir(&straight, 1).display().to_string();
    assert!(r1_train.argv.windows(2).any(|w| w == ["--dataset", labelled.as_str()]), "{:?}", r1_train.argv);

    // The same workflow, its supervisor killed while the training job runs.
    let killed = dir.path().join("killed");
    init(&killed, SPEC);
    let mut sup = Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["workflow", "run", "--run"])
        .arg(&killed)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let train = loop {
        if let Some(j) = Store::open(&killed).ok().and_then(|s| s.latest(R0_TRAIN).ok().flatten())
            && j.state == JobState::Running
            // Its wrapper has written its pid (a moment after the spawn).
            && supervisor::job::wrapper_pid(&j.dir).is_some()
        {
            break j;
        }
        assert!(start.elapsed() < Duration::from_secs(600), "no training job started");
        assert!(sup.try_wait().unwrap().is_none(), "the supervisor ended before training");
        std::thread::sleep(Duration::from_millis(50));
    };
    sup.kill().unwrap(); // SIGKILL
    sup.wait().unwrap();
    // The job is not the supervisor's: it runs on (or has just ended) without it.
    assert_ne!(supervisor::job::liveness(&train.dir), supervisor::job::Liveness::Gone);

    let o = embodirsi(&["workflow", "run"], &killed);
    assert!(o.status.success(), "{}", text(&o));
    let log = text(&o);
    assert!(log.contains(&format!("job {} (train) still running: reattached", train.id)), "{log}");
    let trains = jobs_of(&killed, R0_TRAIN);
    assert_eq!(trains.len(), 1, "the training job was rerun: {trains:?}");
    assert_eq!(trains[0].state, JobState::Succeeded);
    assert_eq!(trials(&killed), expected, "the interrupted run's report differs");

    let plan_of = |run: &Path| -> Vec<supervisor::SkillStatus> {
        let o = embodirsi(&["workflow", "plan"], run);
        assert!(o.status.success(), "{}", text(&o));
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).lines().last().unwrap()).unwrap()
    };
    let redone = |run: &Path, which: &[SkillId]| {
        for skill in skills() {
            let states: Vec<JobState> = jobs_of(run, skill).iter().map(|j| j.state).collect();
            match which.contains(&skill) {
                true => assert_eq!(states, [JobState::Stale, JobState::Succeeded], "{skill}"),
                false => assert_eq!(states, [JobState::Succeeded], "{skill} was redone"),
            }
        }
    };
    use supervisor::Status::{Invalid, Valid};

    // R0's report corrupted: only R0's evaluation and the comparison, which reads it, are
    // redone; the round, which reads R0's policy and data but not its report, stays valid.
    std::fs::write(supervisor::skill::report_path(&straight, 0), "{").unwrap();
    let plan = plan_of(&straight);
    let invalid: Vec<SkillId> = plan.iter().filter(|r| r.status != Valid).map(|r| r.skill).collect();
    assert_eq!(invalid, [SkillId::r0(SkillKind::Eval), SkillId::COMPARE], "{plan:?}");
    let o = embodirsi(&["workflow", "run"], &straight);
    assert!(o.status.success(), "{}", text(&o));
    redone(&straight, &[SkillId::r0(SkillKind::Eval), SkillId::COMPARE]);
    assert_eq!(trials(&straight), expected);

    // A dataset file truncated: scene stays, R0's motion and everything that reads it,
    // directly or not, is redone.
    let parquet = supervisor::skill::dataset_dir(&straight, 0).join("data/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&parquet).unwrap();
    std::fs::write(&parquet, &bytes[..bytes.len() / 2]).unwrap();
    let plan = plan_of(&straight);
    let statuses: Vec<supervisor::Status> = plan.iter().map(|r| r.status).collect();
    // The scene's check and preparation (config, grasp, capture), then the dataset.
    assert_eq!(statuses[..5], [Valid, Valid, Valid, Valid, Invalid], "{plan:?}");
    assert!(statuses[5..].iter().all(|s| *s == Invalid), "{plan:?}");
    assert!(plan[4].detail.as_deref().unwrap().contains("dataset"), "{plan:?}");

    let o = embodirsi(&["workflow", "run"], &straight);
    assert!(o.status.success(), "{}", text(&o));
    let all = skills();
    let preparation = [SkillKind::Scene, SkillKind::Config, SkillKind::Grasp, SkillKind::Capture];
    let without_scene: Vec<SkillId> = all.iter().copied().filter(|s| !preparation.contains(&s.kind)).collect();
    for skill in &without_scene {
        let jobs = jobs_of(&straight, *skill);
        assert_eq!(jobs.last().map(|j| j.state), Some(JobState::Succeeded), "{skill}");
        assert_eq!(jobs[jobs.len() - 2].state, JobState::Stale, "{skill}");
    }
    for skill in &all[..4] {
        assert_eq!(jobs_of(&straight, *skill).len(), 1, "the valid {skill} was redone");
    }
    assert_eq!(trials(&straight), expected);
    // Nothing produced was deleted: the truncated dataset is kept aside.
    let aside = straight.join(".superseded");
    let kept: Vec<String> =
        std::fs::read_dir(&aside).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(kept.iter().any(|k| k.starts_with("motion-before-job-")), "{kept:?}");

    // The same workflow driven by the official Python MCP client, its server killed
    // (SIGKILL) while the training job runs, then a new server reconnected to.
    let through_mcp = dir.path().join("mcp");
    let spec = supervisor::WorkflowSpec::from_toml(SPEC, Path::new("spec.toml")).unwrap();
    let o = Command::new(testkit::python::mcp_python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcp_client.py"))
        .arg(env!("CARGO_BIN_EXE_embodirsi"))
        .arg(&through_mcp)
        .arg(serde_json::to_string(&spec).unwrap())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let out: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(out["reports"], expected, "{out}");
    let trains: Vec<&serde_json::Value> =
        out["jobs"].as_array().unwrap().iter().filter(|j| j["skill"] == "train").collect();
    assert_eq!(trains.len(), 1, "the training job was rerun: {out}");
    assert_eq!((&trains[0]["id"], &trains[0]["state"]), (&out["killed_during_job"], &serde_json::json!("succeeded")));
    let errors = &out["errors"];
    assert_eq!(errors["bad_spec"]["field"], "spec.train.epochs", "{errors}");
    assert_eq!(errors["unknown_skill"]["field"], "boundary", "{errors}");
    assert_eq!(errors["unknown_skill"]["code"], -32602, "{errors}");
    assert_eq!(errors["unknown_job"]["field"], "id", "{errors}");
    assert_eq!(
        (&errors["malformed"]["field"], &errors["malformed"]["code"]),
        (&"boundary".into(), &(-32602).into()),
        "{errors}"
    );
    assert!(out["progress"].as_array().is_some_and(|p| !p.is_empty()), "no progress notifications: {out}");

    // The same server over streamable HTTP, on loopback with a bearer token: the finished
    // run plans as valid to the end; a wrong token is refused.
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "s3cret-token\n").unwrap();
    std::fs::set_permissions(&token_file, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let mut http = Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["supervise", "--http", "127.0.0.1:0", "--token-file"])
        .arg(&token_file)
        .arg("--run")
        .arg(&through_mcp)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let url = {
        use std::io::BufRead;
        let mut lines = std::io::BufReader::new(http.stderr.take().unwrap()).lines();
        let line =
            lines.find_map(|l| l.ok().filter(|l| l.contains("streamable HTTP at "))).expect("the server's address");
        // Keep reading its stderr: a closed pipe would end the server at its next line.
        std::thread::spawn(move || lines.for_each(drop));
        line.rsplit(' ').next().unwrap().to_string()
    };
    let ask = |auth: &str| {
        use std::io::{Read, Write};
        let addr = url.trim_start_matches("http://").trim_end_matches("/mcp");
        let mut tcp = std::net::TcpStream::connect(addr).unwrap();
        let body = r#"{"jsonrpc":"2.0","id":1,"method":"ping"}"#;
        let head = format!("POST /mcp HTTP/1.1\r\nHost: {addr}\r\n{auth}Content-Type: application/json\r\n");
        let request = format!(
            "{head}Accept: application/json, text/event-stream\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        );
        tcp.write_all(request.as_bytes()).unwrap();
        let mut reply = String::new();
        let _ = tcp.read_to_string(&mut reply);
        reply
    };
    assert!(ask("").starts_with("HTTP/1.1 401"), "{}", ask(""));
    assert!(ask("Authorization: Bearer s3cret-tokem\r\n").starts_with("HTTP/1.1 401"));
    let o = Command::new(testkit::python::mcp_python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcp_client.py"))
        .args(["--http", &url, "s3cret-token"])
        .output()
        .unwrap();
    let _ = http.kill();
    let _ = http.wait();
    assert!(o.status.success(), "{}", text(&o));
    let plan: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).lines().last().unwrap()).unwrap();
    let statuses: Vec<&serde_json::Value> = plan["skills"].as_array().unwrap().iter().map(|r| &r["status"]).collect();
    assert_eq!(statuses, ["valid"; 7], "{plan}"); // to R0's eval, as the client asked

    // The external backends: training by a command template (here the built-in learner's
    // own command, as a lab's script would be), evaluation through a websocket policy
    // server the job starts (openpi's protocol), with the in-process run's replanning.
    let external = dir.path().join("external");
    let train_command = r#"command = ["{embodirsi}", "train", "--dataset", "{dataset}", "--out", "{out}", "--epochs", "{epochs}", "--seed", "{seed}", "--image-size", "16"]"#;
    let server = r#"policy_server = ["{embodirsi}", "serve-policy", "--ckpt", "{checkpoint}", "--transport", "websocket", "--addr", "127.0.0.1:{port}"]"#;
    let eval_args = r#"args = ["--replan-steps", "10", "--temporal-ensemble", "0.01"]"#;
    // Round 1's training continues from R0's checkpoint as the built-in one does.
    let init_args = r#"init_args = ["--init", "{init}"]"#;
    let rollout_args = r#"rollout_args = ["--replan-steps", "10", "--temporal-ensemble", "0.01"]"#;
    let spec_text = SPEC
        .replace("[train]\n", &format!("[train]\n{train_command}\n{init_args}\n"))
        .replace("[eval]\n", &format!("[eval]\n{server}\n{eval_args}\n"))
        .replace("[round]\n", &format!("[round]\n{rollout_args}\n"));
    init(&external, &spec_text);
    let o = embodirsi(&["workflow", "run"], &external);
    assert!(o.status.success(), "{}", text(&o));
    for skill in [SkillId::r0(SkillKind::Eval), SkillId::of(1, SkillKind::Rollouts), SkillId::of(1, SkillKind::Eval)] {
        let job = jobs_of(&external, skill).pop().unwrap();
        let log = supervisor::job::log_tail(&job.dir, 1 << 20).unwrap();
        assert!(log.contains("starting the policy server") && log.contains("--policy ws://127.0.0.1:"), "{log}");
    }
    let rollouts = |run: &Path| std::fs::read_to_string(run.join("r1/rollouts/rollouts.jsonl")).unwrap();
    assert_eq!(rollouts(&external), rollouts(&straight), "the rollouts through the server differ");
    assert_eq!(trials(&external), expected, "the external backends' reports differ from the in-process run's");
    // Each training job probed what the trainer wrote, served as the evaluation serves it,
    // and the validator knows a checkpoint changed since.
    for skill in [SkillId::r0(SkillKind::Train), SkillId::of(1, SkillKind::Train)] {
        let job = jobs_of(&external, skill).pop().unwrap();
        let log = supervisor::job::log_tail(&job.dir, 1 << 20).unwrap();
        assert!(log.contains("the checkpoint answers the probe: 50 steps"), "{log}");
        assert!(log.contains("served by the policy server"), "{log}");
    }
    let weights = external.join("r1/train/policy/model.safetensors");
    let mut bytes = std::fs::read(&weights).unwrap();
    bytes.push(0);
    std::fs::write(&weights, bytes).unwrap();
    let o = embodirsi(&["workflow", "plan"], &external);
    assert!(text(&o).contains("changed since its probe"), "{}", text(&o));

    // Bad input: an unknown boundary names the skills there are.
    let o = embodirsi(&["workflow", "plan", "--to", "r1/grasp"], &straight);
    assert!(!o.status.success());
    assert!(text(&o).contains("unknown skill \"r1/grasp\""), "{}", text(&o));
}

/// A tiny workflow with the static baseline beside the loop (no value model, to keep it
/// short).
const STATIC_SPEC: &str = r#"
scene = "s3"
task = "S3-2"
seed = 0
threads = 2
rounds = 1

[scene_check]
attempts = 1
image_size = 32

[motion]
episodes = 2
image_size = 32

[train]
epochs = 4
image_size = 16

[eval]
episodes = 2
max_seconds = 8.0
image_size = 32

[round]
rollouts = 2
retain = 1
max_seconds = 20.0
episodes = 1
epochs = 2
value_epochs = 0
static_baseline = true
attribute_args = ["--grid-min-observations", "1", "--grid-min-failures", "1"]
"#;

#[test]
fn the_static_baseline_runs_beside_the_loop_from_the_same_r0_and_compare_pairs_them() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    init(&run, STATIC_SPEC);
    // The baseline's arm alone first: R0 and static/r1, nothing of the loop's round.
    let o = embodirsi(&["workflow", "run", "--to", "static/r1/eval"], &run);
    assert!(o.status.success(), "{}", text(&o));
    let store = Store::open(&run).unwrap();
    let ran: Vec<String> = store.jobs().unwrap().iter().map(|j| j.skill.name()).collect();
    assert!(ran.iter().all(|n| !n.starts_with("r1/")), "{ran:?}");
    assert!(ran.contains(&"eval".to_string()) && ran.contains(&"static/r1/eval".to_string()), "{ran:?}");

    // Then the goal: the loop's round and the comparison; nothing of the baseline again.
    let o = embodirsi(&["workflow", "run"], &run);
    assert!(o.status.success(), "{}", text(&o));
    let spec = supervisor::WorkflowSpec::from_toml(STATIC_SPEC, Path::new("spec.toml")).unwrap();
    for s in supervisor::skill::workflow(&spec, &run).unwrap() {
        let jobs = jobs_of(&run, s.id);
        assert_eq!(jobs.iter().map(|j| j.state).collect::<Vec<_>>(), [JobState::Succeeded], "{}", s.id);
    }
    // The baseline's round: episodes + retain new demonstrations from p_0, accumulated on
    // R0's two.
    let baseline = |p: &str| record::lerobot::Dataset::open(&run.join(p)).unwrap().info.total_episodes;
    assert_eq!(baseline("static/r1/motion/demos"), 2);
    assert_eq!(baseline("static/r1/data/merged"), 2 + 2);
    let motion = jobs_of(&run, SkillId::baseline(1, SkillKind::Motion)).pop().unwrap();
    assert!(!motion.argv.iter().any(|a| a == "--distribution"), "{:?}", motion.argv);

    // Both arms' evaluations drew the same resets; the comparison pairs them.
    let resets = |p: &str| -> Vec<serde_json::Value> {
        let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join(p)).unwrap()).unwrap();
        r["trials"].as_array().unwrap().iter().map(|t| t["reset"].clone()).collect()
    };
    assert_eq!(resets("static/r1/eval/report.json"), resets("r1/eval/report.json"));
    let compare: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("compare/report.json")).unwrap()).unwrap();
    let rounds = compare["reports"][0]["rounds"].as_array().unwrap();
    let budgets: Vec<u64> = rounds.iter().map(|r| r["cumulative_per_task"].as_u64().unwrap()).collect();
    assert_eq!(budgets, [2, 4], "{compare}");
    let comparison = &compare["comparisons"][0];
    let r1_rate = |p: &str| -> f64 {
        let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.join(p)).unwrap()).unwrap();
        r["tasks"][0]["success_percent"].as_f64().unwrap()
    };
    assert_eq!(comparison["tasks"][0][1].as_f64(), Some(r1_rate("static/r1/eval/report.json")), "{comparison}");
    assert_eq!(comparison["tasks"][0][2].as_f64(), Some(r1_rate("r1/eval/report.json")), "{comparison}");
    let md = std::fs::read_to_string(run.join("compare/report.md")).unwrap();
    assert!(md.contains("Static versus adaptive"), "{md}");
    assert!(run.join("compare/report.png").is_file());

    // Bad input: budgets or baseline reports that do not match the rounds are refused by
    // name, and the comparison is left as it was.
    let report_rounds = |extra: &[&str]| {
        let mut args = vec!["report", "rounds", "--out"];
        let out = run.join("compare").display().to_string();
        let (r0, r1) = (run.join("eval").display().to_string(), run.join("r1/eval").display().to_string());
        args.extend([out.as_str(), r0.as_str(), r1.as_str()]);
        args.extend(extra);
        Command::new(env!("CARGO_BIN_EXE_embodirsi")).args(&args).output().unwrap()
    };
    let o = report_rounds(&["--budgets", "2"]);
    assert!(!o.status.success() && text(&o).contains("--budgets: 1 budgets for 2 rounds"), "{}", text(&o));
    let o = report_rounds(&["--budgets", "2,4", "--static", "a.json", "--static", "b.json"]);
    assert!(!o.status.success() && text(&o).contains("a.json"), "{}", text(&o));
    assert_eq!(std::fs::read_to_string(run.join("compare/report.md")).unwrap(), md);

    // Bad input: the baseline has no rollouts.
    let o = embodirsi(&["workflow", "plan", "--to", "static/r1/rollouts"], &run);
    assert!(!o.status.success());
    assert!(text(&o).contains("unknown skill \"static/r1/rollouts\""), "{}", text(&o));
}

/// R0 with a training command of `train_argv` and a stall time of 3 s.
fn stall_spec(train_argv: &str) -> String {
    format!(
        "scene = \"s3\"\ntask = \"S3-2\"\nthreads = 2\nstall_minutes = 0.05\n\n[scene_check]\nattempts = 1\nimage_size = 32\n\n\
         [motion]\nepisodes = 1\nimage_size = 32\n\n[train]\ncommand = {train_argv}\n"
    )
}

/// The processes of session `sid` still alive (not zombies, which are only waiting to
/// be reaped).
fn session_members(sid: i64) -> Vec<i64> {
    let zombie = |pid: i64| {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .map_or(true, |s| s.rfind(')').is_some_and(|i| s[i + 1..].trim_start().starts_with('Z')))
    };
    supervisor::job::session_processes(sid).into_iter().map(|(pid, _)| pid).filter(|p| !zombie(*p)).collect()
}

#[test]
fn a_stalled_job_is_stopped_and_failed_naming_why_and_a_busy_silent_one_is_not() {
    let dir = tempfile::tempdir().unwrap();
    // Silent, idle and deaf to SIGTERM: stopped with SIGKILL after the grace.
    let hung = dir.path().join("hung");
    init(&hung, &stall_spec(r#"["sh", "-c", "trap '' TERM; echo waiting; sleep 600"]"#));
    let t0 = Instant::now();
    let o = embodirsi(&["workflow", "run"], &hung);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("stalled: no output"), "{}", text(&o));
    let job = jobs_of(&hung, R0_TRAIN).pop().unwrap();
    assert_eq!(job.state, JobState::Failed);
    assert!(job.detail.as_deref().unwrap().starts_with("stalled"), "{job:?}");
    let (sid, _) = supervisor::job::wrapper_pid(&job.dir).unwrap();
    assert_eq!(session_members(sid), Vec::<i64>::new(), "the job's processes outlived its stop");
    assert!(t0.elapsed() < Duration::from_secs(120), "{:?}", t0.elapsed());
    // The skills before it stay valid; the plan says why it failed.
    let o = embodirsi(&["workflow", "plan"], &hung);
    assert!(text(&o).contains("stalled"), "{}", text(&o));
    assert_eq!(jobs_of(&hung, SkillId::r0(SkillKind::Motion)).len(), 1);

    // Silent but busy for twice the stall time: it runs to its end (and fails on its exit
    // code, not as stalled).
    let busy = dir.path().join("busy");
    init(&busy, &stall_spec(r#"["timeout", "6", "sh", "-c", "while :; do :; done"]"#));
    let o = embodirsi(&["workflow", "run"], &busy);
    assert!(!o.status.success(), "{}", text(&o));
    let job = jobs_of(&busy, R0_TRAIN).pop().unwrap();
    assert_eq!((job.state, job.exit_code, job.detail.as_deref()), (JobState::Failed, Some(124), Some("exit code 124")));
}
