//! The supervisor end to end on a tiny S3 workflow (scene check, demonstrations,
//! training, evaluation) through `embodirsi workflow`: a supervisor killed with SIGKILL
//! while its training job runs is restarted and reconciles the job instead of rerunning
//! it, and the report equals an uninterrupted run's; a truncated dataset file makes
//! exactly its skill and the ones after it redo, with the old outputs kept aside.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use supervisor::store::Store;
use supervisor::{JobState, SkillKind};

const SPEC: &str = r#"
scene = "s3"
task = "S3-2"
seed = 0
threads = 2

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
"#;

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

/// The report's trials, without the policy's path (which names the run folder).
fn trials(run: &Path) -> serde_json::Value {
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(supervisor::skill::report_path(run)).unwrap()).unwrap();
    assert_eq!(report["tasks"][0]["trials"], 2, "{report}");
    serde_json::json!({ "trials": report["trials"], "tasks": report["tasks"] })
}

fn jobs_of(run: &Path, skill: SkillKind) -> Vec<supervisor::JobRecord> {
    Store::open(run).unwrap().jobs().unwrap().into_iter().filter(|j| j.skill == skill).collect()
}

#[test]
fn a_killed_supervisor_reconciles_its_running_job_and_a_corrupt_artifact_redoes_only_its_dependents() {
    let dir = tempfile::tempdir().unwrap();

    // The uninterrupted run.
    let straight = dir.path().join("straight");
    init(&straight, SPEC);
    let o = embodirsi(&["workflow", "run", "--to", "eval"], &straight);
    assert!(o.status.success(), "{}", text(&o));
    let expected = trials(&straight);
    for skill in SkillKind::ALL {
        assert_eq!(jobs_of(&straight, skill).len(), 1, "{skill}");
    }

    // The same workflow, its supervisor killed while the training job runs.
    let killed = dir.path().join("killed");
    init(&killed, SPEC);
    let mut sup = Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["workflow", "run", "--to", "eval", "--run"])
        .arg(&killed)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let train = loop {
        if let Some(j) = Store::open(&killed).ok().and_then(|s| s.latest(SkillKind::Train).ok().flatten())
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

    let o = embodirsi(&["workflow", "run", "--to", "eval"], &killed);
    assert!(o.status.success(), "{}", text(&o));
    let log = text(&o);
    assert!(log.contains(&format!("job {} (train) still running: reattached", train.id)), "{log}");
    let trains = jobs_of(&killed, SkillKind::Train);
    assert_eq!(trains.len(), 1, "the training job was rerun: {trains:?}");
    assert_eq!(trains[0].state, JobState::Succeeded);
    assert_eq!(trials(&killed), expected, "the interrupted run's report differs");

    // A dataset file truncated: scene stays, motion and everything after it is redone.
    let parquet = supervisor::skill::dataset_dir(&straight).join("data/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&parquet).unwrap();
    std::fs::write(&parquet, &bytes[..bytes.len() / 2]).unwrap();
    let o = embodirsi(&["workflow", "plan", "--to", "eval"], &straight);
    assert!(o.status.success(), "{}", text(&o));
    let plan: Vec<supervisor::SkillStatus> =
        serde_json::from_str(String::from_utf8_lossy(&o.stdout).lines().last().unwrap()).unwrap();
    let statuses: Vec<supervisor::Status> = plan.iter().map(|r| r.status).collect();
    use supervisor::Status::{Invalid, Valid};
    assert_eq!(statuses, [Valid, Invalid, Invalid, Invalid], "{}", text(&o));
    assert!(plan[1].detail.as_deref().unwrap().contains("dataset"), "{plan:?}");

    let o = embodirsi(&["workflow", "run", "--to", "eval"], &straight);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(jobs_of(&straight, SkillKind::Scene).len(), 1, "the valid scene check was redone");
    for skill in [SkillKind::Motion, SkillKind::Train, SkillKind::Eval] {
        let jobs = jobs_of(&straight, skill);
        assert_eq!(jobs.iter().map(|j| j.state).collect::<Vec<_>>(), [JobState::Stale, JobState::Succeeded], "{skill}");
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
    assert_eq!(serde_json::json!({ "trials": out["trials"], "tasks": out["tasks"] }), expected, "{out}");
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
    assert_eq!(statuses, ["valid"; 4], "{plan}");

    // The external backends: training by a command template (here the built-in learner's
    // own command, as a lab's script would be), evaluation through a websocket policy
    // server the job starts (openpi's protocol), with the in-process run's replanning.
    let external = dir.path().join("external");
    let train_command = r#"command = ["{embodirsi}", "train", "--dataset", "{dataset}", "--out", "{out}", "--epochs", "{epochs}", "--seed", "{seed}", "--image-size", "16"]"#;
    let server = r#"policy_server = ["{embodirsi}", "serve-policy", "--ckpt", "{checkpoint}", "--transport", "websocket", "--addr", "127.0.0.1:{port}"]"#;
    let eval_args = r#"args = ["--replan-steps", "10", "--temporal-ensemble", "0.01"]"#;
    let spec_text = SPEC
        .replace("[train]\n", &format!("[train]\n{train_command}\n"))
        .replace("[eval]\n", &format!("[eval]\n{server}\n{eval_args}\n"));
    init(&external, &spec_text);
    let o = embodirsi(&["workflow", "run", "--to", "eval"], &external);
    assert!(o.status.success(), "{}", text(&o));
    let eval_job = jobs_of(&external, SkillKind::Eval).pop().unwrap();
    let log = supervisor::job::log_tail(&eval_job.dir, 1 << 20).unwrap();
    assert!(log.contains("starting the policy server") && log.contains("--policy ws://127.0.0.1:"), "{log}");
    assert_eq!(trials(&external), expected, "the external backends' report differs from the in-process run's");

    // Bad input: an unknown boundary names the skills there are.
    let o = embodirsi(&["workflow", "plan", "--to", "grasp"], &straight);
    assert!(!o.status.success());
    assert!(text(&o).contains("unknown skill \"grasp\""), "{}", text(&o));
}
