//! A trained checkpoint through the command line: `serve-policy` answers over the
//! openpi protocol and `eval` drives the twin with it; `dataset export` writes what
//! openpi / LeRobot train on, the advantage label as text.

use testkit::tiny::{tiny_checkpoint, tiny_dataset};

/// `embodirsi serve-policy` answers over the openpi websocket protocol, and `embodirsi
/// eval` drives the twin with it (and with the checkpoint loaded in process) and
/// writes the report.
#[test]
fn the_checkpoint_serves_and_evaluates_in_the_twin() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let ckpt = tiny_checkpoint(dir.path());
    let exe = env!("CARGO_BIN_EXE_embodirsi");
    let mut server = std::process::Command::new(exe)
        .args(["serve-policy", "--transport", "websocket", "--addr", "127.0.0.1:0", "--ckpt"])
        .arg(&ckpt)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(server.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url = line.split_whitespace().find(|w| w.starts_with("ws://")).expect(&line).to_string();
    for (policy, out) in [(url.as_str(), "eval-ws"), (ckpt.to_str().unwrap(), "eval-local")] {
        let status = std::process::Command::new(exe)
            .args(["eval", "--scene", "s3", "--task", "S3-2", "--episodes", "1", "--max-seconds", "1"])
            .args(["--image-size", "32", "--policy", policy, "--out"])
            .arg(dir.path().join(out))
            .status()
            .unwrap();
        assert!(status.success(), "eval with {policy}");
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join(out).join("report.json")).unwrap()).unwrap();
        assert_eq!(report["trials"].as_array().unwrap().len(), 1);
        assert_eq!(report["tasks"][0]["task"], "S3-2");
        let png = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(dir.path().join(out).join("resets.png")).unwrap(),
        ));
        assert_eq!(png.read_info().unwrap().info().width, 300, "one subtask, one panel");
    }
    let _ = server.kill();
    let _ = server.wait();
}

/// `embodirsi dataset export`: the labels travel as text in each frame's task (the task
/// changes within an episode where the label does), images come out 224 x 224, the
/// advantage column stays, the result validates and pyarrow reads the same tasks; an
/// input given twice is written once.
#[test]
fn the_export_for_openpi_conditions_each_frame_instruction_on_its_label() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    tiny_dataset(&data);
    let ds = record::lerobot::Dataset::open(&data).unwrap();
    // Hand-chosen labels: the first half of every episode negative, the rest positive.
    let labels: Vec<Vec<bool>> =
        ds.episodes.iter().map(|e| (0..e.length).map(|i| i >= e.length / 2).collect()).collect();
    let labelled = dir.path().join("labelled");
    record::lerobot::label::copy_with_advantage(&ds, &labels, &labelled).unwrap();
    let out = dir.path().join("export");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["dataset", "export", "--dataset"])
        .arg(&labelled)
        .arg("--dataset")
        .arg(&labelled)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ex = record::lerobot::Dataset::open(&out).unwrap();
    ex.validate().unwrap();
    assert_eq!(ex.episodes.len(), ds.episodes.len(), "the second copy of each episode is skipped");
    assert!(ex.info.feature("advantage").is_some());
    assert!(ex.cameras().iter().all(|(_, h, w)| (*h, *w) == (224, 224)));
    for (e, want) in ex.episodes.iter().zip(&labels) {
        let tasks = ex.frame_tasks(e.index).unwrap();
        let instruction = &ds.episodes[e.index as usize].meta.task;
        let expected: Vec<String> = want
            .iter()
            .map(|z| format!("{instruction} Advantage: {}", if *z { "positive" } else { "negative" }))
            .collect();
        assert_eq!(tasks, expected);
        assert_eq!(e.tasks.len(), 2, "the episode lists both of its frames' tasks: {:?}", e.tasks);
        let frames = ex.read_episode(e.index).unwrap();
        assert_eq!(frames.iter().map(|f| f.advantage.unwrap()).collect::<Vec<_>>(), *want);
        assert_eq!((frames[0].images[0].width, frames[0].images[0].height), (224, 224));
    }
    assert_eq!(ex.task_table().unwrap().len(), 4);
    // An independent reader sees the same per-frame tasks.
    let script = r#"
import sys, pyarrow.parquet as pq
root = sys.argv[1]
tasks = pq.read_table(f"{root}/meta/tasks.parquet").to_pandas()
by_index = {int(i): t for t, i in zip(tasks.index, tasks["task_index"])}
data = pq.read_table(f"{root}/data/chunk-000/file-000.parquet").to_pydict()
print(by_index[data["task_index"][0]])
print(by_index[data["task_index"][-1]])
"#;
    let py =
        std::process::Command::new(testkit::python::data_python()).arg("-c").arg(script).arg(&out).output().unwrap();
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let text = String::from_utf8_lossy(&py.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].ends_with("Advantage: negative") && lines[1].ends_with("Advantage: positive"), "{text}");
}

/// `eval --num-shards 3` run as three shards (the index from the flag, and from a Slurm
/// array's environment), joined by `report merge-shards`, writes the report.json that
/// the one-process `eval` writes, byte for byte.
#[test]
fn a_sharded_eval_merges_into_the_one_process_report() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = tiny_checkpoint(dir.path());
    let exe = env!("CARGO_BIN_EXE_embodirsi");
    let eval = |out: &str, shard: &[&str], env: Option<&str>| {
        let mut cmd = std::process::Command::new(exe);
        cmd.args(["eval", "--scene", "s3", "--task", "S3-2,S3-1", "--episodes", "2", "--max-seconds", "0.4"])
            .args(["--image-size", "32", "--policy"])
            .arg(&ckpt)
            .arg("--out")
            .arg(dir.path().join(out))
            .args(shard)
            .env_remove("SLURM_ARRAY_TASK_ID")
            .env_remove("JOB_COMPLETION_INDEX");
        if let Some(index) = env {
            cmd.env("SLURM_ARRAY_TASK_ID", index);
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    eval("whole", &[], None);
    eval("shard0", &["--num-shards", "3", "--shard-index", "0"], None);
    eval("shard1", &["--num-shards", "3"], Some("1"));
    eval("shard2", &["--num-shards", "3", "--shard-index", "2"], None);
    let merge = std::process::Command::new(exe)
        .args(["report", "merge-shards", "--out"])
        .arg(dir.path().join("merged"))
        .args(["shard2", "shard0", "shard1"].map(|s| dir.path().join(s)))
        .output()
        .unwrap();
    assert!(merge.status.success(), "{}", String::from_utf8_lossy(&merge.stderr));
    let read = |d: &str| std::fs::read_to_string(dir.path().join(d).join("report.json")).unwrap();
    assert_eq!(read("merged"), read("whole"));
    assert!(dir.path().join("merged/resets.png").exists());
    // Two shards of three are not the evaluation.
    let short = std::process::Command::new(exe)
        .args(["report", "merge-shards", "--out"])
        .arg(dir.path().join("short"))
        .args(["shard0", "shard1"].map(|s| dir.path().join(s)))
        .output()
        .unwrap();
    assert!(!short.status.success() && String::from_utf8_lossy(&short.stderr).contains("shard 2 of 3 is missing"));
}

/// `rollouts` in three shards (one taking its index from a Slurm array variable), joined
/// by `merge-rollouts`, is the one-process run: the same records byte for byte and the
/// same retained episodes frame for frame; a missing shard or one of another plan is
/// refused.
#[test]
fn sharded_rollouts_merge_into_the_one_process_rollouts() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = tiny_checkpoint(dir.path());
    let exe = env!("CARGO_BIN_EXE_embodirsi");
    let rollouts = |out: &str, extra: &[&str], env: Option<(&str, &str)>| {
        let mut c = std::process::Command::new(exe);
        c.args(["rollouts", "--scene", "s3", "--task", "S3-2", "--per-task", "5", "--retain", "2"]);
        c.args(["--image-size", "32", "--max-seconds", "20", "--seed", "4", "--threads", "2", "--policy"]);
        c.arg(&ckpt).arg("--out").arg(dir.path().join(out)).args(extra);
        if let Some((k, v)) = env {
            c.env(k, v);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    rollouts("whole", &[], None);
    rollouts("s0", &["--num-shards", "3", "--shard-index", "0"], None);
    rollouts("s1", &["--num-shards", "3"], Some(("SLURM_ARRAY_TASK_ID", "1")));
    rollouts("s2", &["--num-shards", "3", "--shard-index", "2"], None);
    let merge = |out: &str, shards: &[&str]| {
        std::process::Command::new(exe)
            .args(["merge-rollouts", "--out"])
            .arg(dir.path().join(out))
            .args(shards.iter().map(|s| dir.path().join(s)))
            .output()
            .unwrap()
    };
    // Given in any order.
    let o = merge("merged", &["s2", "s0", "s1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let read = |p: &str| std::fs::read_to_string(dir.path().join(p)).unwrap();
    assert_eq!(read("merged/rollouts.jsonl"), read("whole/rollouts.jsonl"));
    let summary = |p: &str| serde_json::from_str::<serde_json::Value>(&read(p)).unwrap()["tasks"].clone();
    assert_eq!(summary("merged/summary.json"), summary("whole/summary.json"));
    let kept = summary("whole/summary.json")[0]["retained"].as_u64().unwrap();
    assert!(kept > 0, "no rollout was kept, so the datasets compare nothing");
    let open = |p: &str| record::lerobot::Dataset::open(&dir.path().join(p)).unwrap();
    let (a, b) = (open("whole/data"), open("merged/data"));
    assert_eq!(a.episodes.len() as u64, kept);
    assert_eq!(a.episodes.len(), b.episodes.len());
    for (x, y) in a.episodes.iter().zip(&b.episodes) {
        assert_eq!((x.index, x.length, &x.meta), (y.index, y.length, &y.meta));
        assert_eq!(a.read_episode(x.index).unwrap(), b.read_episode(y.index).unwrap(), "episode {}", x.index);
    }
    let o = merge("partial", &["s0", "s2"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("shard 1 of 3 is missing"));
    rollouts("other", &["--num-shards", "3", "--shard-index", "1", "--round", "2"], None);
    let o = merge("mixed", &["s0", "other", "s2"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("another plan"));
}
