//! `embodirsi rsi` end to end at a tiny budget, as a client of the supervisor's skill
//! graph: every skill runs, the reports are written, every final failure is attributed,
//! a rerun keeps every valid skill, and an artifact made invalid is redone with what
//! read it.

use std::path::Path;
use std::process::Command;

/// The loop at a tiny budget. Episodes get 14 simulated seconds: long enough for a
/// correction that the stall check starts (4 s without progress) to finish, so that the
/// run has corrected successes whose labels the test checks (at 6 s every correction
/// ran out of time and the label check never ran).
fn rsi(out: &Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["rsi", "--scene", "s3", "--rounds", "1", "--budget-divisor", "100", "--eval-episodes", "1"])
        .args(["--epochs", "1", "--value-epochs", "1", "--max-seconds", "14", "--collect-image-size", "32"])
        .args(["--policy-image-size", "32", "--image-size", "16", "--out"])
        .arg(out)
        .args(if extra.contains(&"--threads") { &[][..] } else { &["--threads", "2"][..] })
        .args(extra)
        .output()
        .unwrap()
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn the_loop_runs_every_skill_reports_and_resumes_from_the_earliest_invalid_one() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rsi");
    let first = rsi(&out, &[]);
    assert!(first.status.success(), "{}", stderr(&first));
    let stdout = String::from_utf8_lossy(&first.stdout);
    assert!(stdout.contains("| Task | R0 (1) | R1 (3) |"), "{stdout}");
    assert!(stdout.contains("Scene-balanced mean"), "{stdout}");
    for f in ["report.md", "report.json", "report.png"] {
        assert!(out.join("adaptive").join(f).exists(), "{f}");
    }
    // The run folder is the supervisor's: its workflow, and every skill's artifact.
    assert!(out.join("workflow.toml").exists() && out.join("supervisor.db").exists());
    assert!(stderr(&first).contains("15 skills valid (15 run now, 0 kept)"), "{}", stderr(&first));
    // pi_0 trains on the demonstrations alone (Algorithm 1); labels start with R1, whose
    // policy trains on the labelled copy of the accumulated data.
    let trained_on = |skill: &str| -> Vec<String> {
        let config = std::fs::read_to_string(out.join(skill).join("policy/policy.json")).unwrap();
        let config: serde_json::Value = serde_json::from_str(&config).unwrap();
        config["datasets"].as_array().unwrap().iter().map(|d| d.as_str().unwrap().to_owned()).collect()
    };
    assert_eq!(trained_on("train"), [out.join("motion/demos").display().to_string()]);
    assert_eq!(trained_on("r1/train"), [out.join("r1/annotate/data").display().to_string()]);
    assert!(out.join("r1/value/model/model.safetensors").exists());
    // Each evaluation says how its failures ended and maps them over the resets.
    for f in ["report.md", "resets.png"] {
        assert!(out.join("eval").join(f).exists(), "eval/{f}");
    }
    let rollouts = out.join("r1/rollouts");
    let records: Vec<serde_json::Value> = std::fs::read_to_string(rollouts.join("rollouts.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // Two rollouts per retained episode, one retained per subtask, four subtasks.
    assert_eq!(records.len(), 8);
    for r in &records {
        let failed = r["completed"] == true && r["success"] == false;
        assert_eq!(failed, !r["attribution"].is_null(), "{r}");
    }
    assert!(out.join("r1/attribute/grid.json").exists() && out.join("r1/attribute/distribution.json").exists());
    // Corrected successes are retained, and their labels follow the interventions: the
    // correction's frames positive, the policy's frame just before it negative. The tiny
    // run makes at least one (deterministically: same seed, same episodes), so the check
    // below always runs; the labelling rule itself is also tested on a built correction
    // (learner/tests/value.rs).
    let corrected = records.iter().filter(|r| r["success"] == true && r["corrections_executed"] != 0).count();
    assert!(corrected > 0, "the tiny run made no corrected success: {records:?}");
    let labelled = out.join("r1/annotate/data");
    let ds = record::lerobot::Dataset::open(&labelled).unwrap();
    let mut handovers = 0;
    for e in &ds.episodes {
        let frames = ds.read_episode(e.index).unwrap();
        for (t, f) in frames.iter().enumerate() {
            if f.source == control::Source::Recovery {
                assert_eq!(f.advantage, Some(true), "episode {} frame {t}", e.index);
                if t > 0 && frames[t - 1].source == control::Source::Policy {
                    assert_eq!(frames[t - 1].advantage, Some(false), "episode {} frame {}", e.index, t - 1);
                    handovers += 1;
                }
            }
        }
    }
    assert!(handovers > 0, "no policy-to-correction handover in {}", labelled.display());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("adaptive/report.json")).unwrap()).unwrap();
    let rounds = report["reports"][0]["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2);
    assert_eq!(rounds[1]["evaluation"]["tasks"].as_array().unwrap().len(), 4);
    for r in rounds {
        assert_eq!(
            r["evaluation"]["setting"],
            "autonomous (policy only), asked every 10 steps, temporal ensemble m = 0.01"
        );
    }

    // Everything valid: nothing runs, and the same report comes out. Another thread
    // count is the same workflow.
    let again = rsi(&out, &["--threads", "1"]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(stderr(&again).contains("15 skills valid (0 run now, 15 kept)"), "{}", stderr(&again));
    assert_eq!(String::from_utf8_lossy(&again.stdout), stdout);

    // The R1 checkpoint made invalid: it is redone and the evaluation that read it,
    // nothing before it; training is deterministic, so the weights come out
    // bit-identical.
    let weights_file = out.join("r1/train/policy/model.safetensors");
    let weights = std::fs::read(&weights_file).unwrap();
    std::fs::write(&weights_file, &weights[..weights.len() / 2]).unwrap();
    let third = rsi(&out, &[]);
    assert!(third.status.success(), "{}", stderr(&third));
    let e = stderr(&third);
    assert!(e.contains("15 skills valid (2 run now, 13 kept)"), "{e}");
    assert!(e.contains("(r1/train) started") && e.contains("(r1/eval) started"), "{e}");
    assert!(std::fs::read(&weights_file).unwrap() == weights);

    // Other settings are another workflow: refused, naming what differs, nothing touched.
    let other = rsi(&out, &["--alpha", "0.9"]);
    assert!(!other.status.success());
    assert!(stderr(&other).contains("holds a run of other settings (round differs"), "{}", stderr(&other));
    assert!(std::fs::read(&weights_file).unwrap() == weights);
}

#[test]
fn bad_settings_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let o = rsi(&dir.path().join("x"), &["--alpha", "1.5"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--alpha"), "{}", stderr(&o));
    let o = rsi(&dir.path().join("y"), &["--rounds", "3"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--rounds"), "{}", stderr(&o));
    let o = rsi(&dir.path().join("z"), &["--schedule", "5+1,10+5"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("R0 is demonstrations only"), "{}", stderr(&o));
    let o = rsi(&dir.path().join("w"), &["--replan-steps", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--replan-steps"), "{}", stderr(&o));
    for d in ["x", "y", "z", "w"] {
        assert!(!dir.path().join(d).exists(), "{d}");
    }
}

/// `rsi --station`: the loop runs on a lab's station file. Its demonstrations start at
/// the file's home pose, not the default layout's.
#[test]
fn the_loop_runs_on_a_station_file() {
    let dir = tempfile::tempdir().unwrap();
    let home = [0.1, 0.3, -0.3, 0.0, 0.2, 0.0, 1.0, -0.1, 0.3, -0.3, 0.0, 0.2, 0.0, 1.0];
    let file = dir.path().join("station.toml");
    std::fs::write(&file, format!("arm = \"piper\"\nhome = {home:?}\n")).unwrap();
    let out = dir.path().join("run");
    let o = Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["rsi", "--scene", "s3", "--rounds", "0", "--budget-divisor", "100", "--eval-episodes", "1"])
        .args(["--epochs", "1", "--value-epochs", "1", "--max-seconds", "4", "--collect-image-size", "32"])
        .args(["--policy-image-size", "32", "--image-size", "16", "--threads", "2", "--station"])
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let tail: String = stderr(&o).lines().rev().take(8).collect::<Vec<_>>().join("\n");
    assert!(o.status.success(), "{tail}");
    // R0 is shared by both arms of the comparison: it sits above them.
    let demos = out.join("motion/demos");
    let ds = record::lerobot::Dataset::open(&demos).unwrap_or_else(|e| panic!("{}: {e}", demos.display()));
    assert!(!ds.episodes.is_empty());
    let first = &ds.read_episode(0).unwrap()[0];
    for (got, want) in first.state.iter().zip(home) {
        assert!((f64::from(*got) - want).abs() < 0.02, "starts at {:?}, the file's home is {home:?}", first.state);
    }
    // Mounts 5 cm further out leave S3-4 without a demonstration (its attempts fail in
    // execution): the scene skill, the first, fails naming it and why, before any
    // collection.
    let wide = dir.path().join("wide.toml");
    let mounts = "[mounts.left]\nposition_m = [0.0, 0.35, 0.0]\n[mounts.right]\nposition_m = [0.0, -0.35, 0.0]\n";
    std::fs::write(&wide, format!("arm = \"piper\"\nhome = {home:?}\n{mounts}")).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["rsi", "--scene", "s3", "--rounds", "0", "--budget-divisor", "100", "--eval-episodes", "1"])
        .args(["--collect-image-size", "32", "--threads", "2", "--station"])
        .arg(&wide)
        .arg("--out")
        .arg(dir.path().join("wide"))
        .output()
        .unwrap();
    let e = stderr(&o);
    assert!(!o.status.success() && e.contains("skill scene failed") && e.contains("subtasks make none: S3-4"), "{e}");
    assert!(e.contains("the candy_wrapper is outside the can's walls"), "{e}");
    // The file and --arm name the arm twice: refused.
    let both = Command::new(env!("CARGO_BIN_EXE_embodirsi"))
        .args(["rsi", "--scene", "s3", "--arm", "piper", "--station"])
        .arg(&file)
        .args(["--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!both.status.success() && stderr(&both).contains("--station"), "{}", stderr(&both));
}
