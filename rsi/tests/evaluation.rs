//! Autonomous evaluation in the twin with a built-in checkpoint: deterministic, and
//! independent of the worker count.

use learner::model::BuiltinPolicy;
use learner::train::train;
use rsi::eval::rollout::ChunkSource;
use testkit::tiny::{tiny_dataset, train_options};

/// A checkpoint trained one epoch on the tiny dataset in `dir`, and S3 on the Piper.
fn tiny_checkpoint(dir: &std::path::Path) -> (std::path::PathBuf, sim_twin::Scene, sim_twin::Station) {
    let data = dir.join("data");
    tiny_dataset(&data);
    let ckpt = dir.join("ckpt");
    train(&train_options(&data, ckpt.clone(), 1)).unwrap();
    (ckpt, sim_twin::Scene::load("s3").unwrap(), sim_twin::Station::new(sim_twin::ArmKind::Piper).unwrap())
}

/// Each worker's policy: the checkpoint, in process.
fn in_process(ckpt: &std::path::Path) -> impl Fn() -> anyhow::Result<Box<dyn ChunkSource>> + Sync + '_ {
    move || Ok(Box::new(rsi::eval::rollout::InProcess(BuiltinPolicy::load(ckpt)?)))
}

/// Evaluation is deterministic and thread-count independent: the same seed gives the
/// same trials (resets, outcomes, times) on one worker or two, and its resets are not
/// the collection's; each trial says where the source object ended and what reset it drew.
#[test]
fn evaluation_trials_do_not_depend_on_the_worker_count() {
    use rsi::eval::rollout::RolloutOptions;
    use rsi::eval::{EvalOptions, eval_seed, evaluate};
    let dir = tempfile::tempdir().unwrap();
    let (ckpt, scene, station) = tiny_checkpoint(dir.path());
    let make = in_process(&ckpt);
    let run = |threads| {
        let options = EvalOptions {
            tasks: vec!["S3-2".into()],
            episodes: 3,
            seed: 5,
            threads,
            rollout: RolloutOptions { max_seconds: 0.6, image_size: 32, ..Default::default() },
            shard: None,
            watch: None,
        };
        evaluate(&scene, &station, "tiny", &options, &make, &|_| {}).unwrap()
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.trials, two.trials);
    assert_eq!(one.trials.len(), 3);
    for (k, t) in one.trials.iter().enumerate() {
        assert_eq!(t.seed, Some(eval_seed(5, "S3-2", k as u64)));
        assert_ne!(t.seed, Some(motion::demo::attempt_seed(5, "S3-2", k as u64)));
        // 0.6 s in, the pencil case still lies where it was reset: about 0.21 m short of
        // the metal box's centre along the box's x (scene file: x 0.25 against 0.46, resets
        // a few cm), on the table.
        let [x, y, z] = t.source_in_target_m.expect("a twin trial says where the source ended");
        assert!((x + 0.21).abs() < 0.07 && y.abs() < 0.07 && z.abs() < 0.05, "{x} {y} {z}");
        // And the reset it was drawn, the same the twin draws for that seed.
        let twin = sim_twin::Twin::new(scene.clone(), station.clone(), t.seed.unwrap()).unwrap();
        assert_eq!(t.reset, twin.reset_sample().offsets());
        // Within the scene file's pencil-case range: x +-3 cm, y +-2 cm, yaw +-0.15 rad.
        let [dx, dy, dyaw] = t.reset["pencil_case"];
        assert!(dx.abs() <= 0.03 && dy.abs() <= 0.02 && dyaw.abs() <= 0.15 && dx != 0.0, "{dx} {dy} {dyaw}");
    }
}

/// An evaluation sharded three ways, merged, is the one-process evaluation byte for byte:
/// each shard runs every third trial with the trial's own number and seed.
#[test]
fn three_shards_merge_into_the_one_process_report() {
    use rsi::eval::rollout::RolloutOptions;
    use rsi::eval::{EvalOptions, Shard, evaluate};
    let dir = tempfile::tempdir().unwrap();
    let (ckpt, scene, station) = tiny_checkpoint(dir.path());
    let make = in_process(&ckpt);
    let run = |shard| {
        let options = EvalOptions {
            tasks: vec!["S3-2".into(), "S3-1".into()],
            episodes: 4,
            seed: 5,
            threads: 2,
            rollout: RolloutOptions { max_seconds: 0.4, image_size: 32, ..Default::default() },
            shard,
            watch: None,
        };
        evaluate(&scene, &station, "tiny", &options, &make, &|_| {}).unwrap()
    };
    let whole = run(None);
    let shards: Vec<_> = (0..3).rev().map(|index| run(Some(Shard::new(index, 3).unwrap()))).collect();
    assert_eq!(shards.iter().map(|s| s.trials.len()).collect::<Vec<_>>(), [2, 3, 3]);
    let merged = record::evaluation::shards::merge(shards).unwrap();
    assert_eq!(serde_json::to_string_pretty(&merged).unwrap(), serde_json::to_string_pretty(&whole).unwrap());
    assert!(whole.shard.is_none() && whole.trials.len() == 8);
    // A shard that does not exist cannot be asked for.
    let e = Shard::new(3, 3).unwrap_err();
    assert!(e.to_string().contains("shard 3 of 3"), "{e}");
}
