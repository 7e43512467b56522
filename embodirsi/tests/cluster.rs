//! `embodirsi cluster`: an evaluation as three shards on a real single-node Slurm
//! cluster started by the test (a job array and a merge job after it) writes the report
//! the one-process evaluation writes, byte for byte; the Kubernetes manifests' shard and
//! merge commands, run here as the containers would run them (JOB_COMPLETION_INDEX set,
//! the claim a local folder), do too (no Kubernetes cluster runs here: the manifests are
//! checked for what the Job controller reads, not applied). Bad stages are refused
//! before anything is written.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

const EXE: &str = env!("CARGO_BIN_EXE_embodirsi");

fn eval_stage(ckpt: &Path) -> Vec<String> {
    ["eval", "--scene", "s3", "--task", "S3-2,S3-1", "--episodes", "2", "--max-seconds", "0.4", "--image-size", "32"]
        .iter()
        .map(|s| s.to_string())
        .chain(["--policy".to_string(), ckpt.display().to_string()])
        .collect()
}

fn run(args: &[String]) -> std::process::Output {
    Command::new(EXE).args(args).output().unwrap()
}

fn ok(o: &std::process::Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn a_sharded_eval_on_slurm_and_by_the_k8s_commands_equals_one_process() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = testkit::tiny::tiny_checkpoint(dir.path());
    let stage = eval_stage(&ckpt);
    let whole = dir.path().join("whole");
    ok(&run(&[stage.clone(), vec!["--out".into(), whole.display().to_string()]].concat()));
    let expected = read(&whole.join("report.json"));

    // Slurm: generate, submit, wait, compare.
    let out = dir.path().join("slurm");
    let cli = |sub: &str, out: &Path, extra: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = ["cluster", sub, "--shards", "3", "--cpus", "1", "--out"].map(String::from).to_vec();
        a.push(out.display().to_string());
        a.extend(extra.iter().map(|s| s.to_string()));
        a.push("--".into());
        a.extend(stage.clone());
        a
    };
    ok(&run(&cli("slurm", &out, &["--time", "00:30:00"])));
    let script = read(&out.join("shards.sbatch"));
    assert!(script.contains("#SBATCH --array=0-2") && script.contains("#SBATCH --time=00:30:00"), "{script}");
    let cluster = testkit::slurm::Cluster::start(&dir.path().join("cluster"), 2);
    let submitted = cluster.command(&out.join("submit.sh").display().to_string()).output().unwrap();
    assert!(submitted.status.success(), "{}\n{}", String::from_utf8_lossy(&submitted.stderr), cluster.logs());
    assert!(cluster.wait_idle(Duration::from_secs(600)), "jobs still queued: {}", cluster.logs());
    let merged = out.join("merged/report.json");
    let logs: String = (0..3).map(|i| read(&out.join(format!("logs/shard-{i}.log")))).collect();
    assert!(merged.exists(), "no merged report\n{logs}\n{}\n{}", read(&out.join("logs/merge.log")), cluster.logs());
    assert_eq!(read(&merged), expected, "the Slurm run's report differs from one process's");
    drop(cluster);

    // Kubernetes: the Indexed Job's command per index, and the merge Job's, run here.
    let claim = dir.path().join("claim");
    let manifests = dir.path().join("k8s");
    let k8s_out = claim.join("run");
    let m = manifests.display().to_string();
    let c = claim.display().to_string();
    let args = ["--image", "embodirsi:test", "--claim", "work", "--mount", &c, "--manifests", &m, "--exe", EXE];
    ok(&run(&cli("k8s", &k8s_out, &args)));
    let job: serde_json::Value = serde_json::from_str(&read(&manifests.join("shards.yaml"))).unwrap();
    let spec = &job["spec"];
    assert_eq!(
        (&job["kind"], &spec["completionMode"], &spec["completions"]),
        (&"Job".into(), &"Indexed".into(), &3.into())
    );
    let pod = &spec["template"]["spec"];
    assert_eq!(pod["volumes"][0]["persistentVolumeClaim"]["claimName"], "work");
    assert_eq!(pod["containers"][0]["volumeMounts"][0]["mountPath"], c.as_str());
    let command = |v: &serde_json::Value| -> Vec<String> {
        serde_json::from_value(v["spec"]["template"]["spec"]["containers"][0]["command"].clone()).unwrap()
    };
    let shard = command(&job);
    assert_eq!(shard[..2], ["bash".to_string(), "-c".to_string()]);
    for i in 0..3 {
        let o = Command::new("bash").args(&shard[1..]).env("JOB_COMPLETION_INDEX", i.to_string()).output().unwrap();
        assert!(o.status.success(), "index {i}: {}", String::from_utf8_lossy(&o.stderr));
    }
    let merge: serde_json::Value = serde_json::from_str(&read(&manifests.join("merge.yaml"))).unwrap();
    let o = Command::new("bash").args(&command(&merge)[1..]).output().unwrap();
    assert!(o.status.success(), "merge: {}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(read(&k8s_out.join("merged/report.json")), expected, "the k8s commands' report differs");
    assert!(read(&manifests.join("submit.sh")).contains("kubectl wait --for=condition=complete"));

    // An RSI round's monitored rollouts the same way: the merge Job's folder is the
    // one-process run's, record for record.
    let stage: Vec<String> = ["rollouts", "--scene", "s3", "--task", "S3-2", "--per-task", "4", "--retain", "2"]
        .into_iter()
        .map(String::from)
        .chain(["--max-seconds", "20", "--image-size", "32", "--policy"].map(String::from))
        .chain([ckpt.display().to_string()])
        .collect();
    let whole = dir.path().join("rollouts-whole");
    ok(&run(&[stage.clone(), vec!["--out".into(), whole.display().to_string()]].concat()));
    let (manifests, k8s_out) = (dir.path().join("k8s-rollouts"), claim.join("rollouts"));
    let m = manifests.display().to_string();
    let args = ["--image", "embodirsi:test", "--claim", "work", "--mount", &c, "--manifests", &m, "--exe", EXE];
    let mut a: Vec<String> = ["cluster", "k8s", "--shards", "3", "--cpus", "1", "--out"].map(String::from).to_vec();
    a.push(k8s_out.display().to_string());
    a.extend(args.iter().map(|s| s.to_string()));
    a.push("--".into());
    a.extend(stage);
    ok(&run(&a));
    let job: serde_json::Value = serde_json::from_str(&read(&manifests.join("shards.yaml"))).unwrap();
    for i in 0..3 {
        let o = Command::new("bash").args(&command(&job)[1..]).env("JOB_COMPLETION_INDEX", i.to_string()).output();
        let o = o.unwrap();
        assert!(o.status.success(), "rollouts index {i}: {}", String::from_utf8_lossy(&o.stderr));
    }
    let merge: serde_json::Value = serde_json::from_str(&read(&manifests.join("merge.yaml"))).unwrap();
    let o = Command::new("bash").args(&command(&merge)[1..]).output().unwrap();
    assert!(o.status.success(), "merge-rollouts: {}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(read(&k8s_out.join("merged/rollouts.jsonl")), read(&whole.join("rollouts.jsonl")));
}

#[test]
fn a_stage_the_cluster_cannot_run_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let refuse = |stage: &[&str], shards: &str, why: &str| {
        let out = dir.path().join(format!("x{}", stage.len()));
        let mut a = vec!["cluster", "slurm", "--shards", shards, "--out"];
        let o = out.display().to_string();
        a.push(&o);
        a.push("--");
        a.extend(stage);
        let r = Command::new(EXE).args(&a).output().unwrap();
        let e = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && e.contains(why), "{stage:?}: {e}");
        assert!(!out.join("submit.sh").exists());
    };
    refuse(&["train", "--out", "x"], "2", "expected `eval ...`, `collect ...` or `rollouts ...`");
    refuse(&["eval", "--scene", "s1", "--policy", "p", "--out", "y"], "2", "the cluster sets it");
    refuse(&["eval", "--scene", "s1", "--policy", "p", "--episodez", "3"], "2", "--episodez");
    // S1 has six subtasks: a collection shards by subtask.
    refuse(&["collect", "--scene", "s1", "--episodes", "2"], "9", "at most 6");
}
