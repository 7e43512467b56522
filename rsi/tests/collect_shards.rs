//! A collection sharded three ways by subtask, its datasets merged in shard order, is the
//! one-process collection: the same episodes in the same order, frame for frame (states,
//! actions, images, privileged poses) with the same episode metadata.

use std::path::Path;
use std::sync::atomic::AtomicBool;

use record::lerobot::{Dataset, MergeFilter, merge};
use rsi::collect::run::{CollectOptions, collect};
use rsi::shard::Shard;

fn options(out: &Path, shard: Option<Shard>) -> CollectOptions {
    CollectOptions { seed: 3, threads: 2, image_size: 16, shard, ..CollectOptions::new(out.to_path_buf(), 1) }
}

#[test]
fn three_collection_shards_merge_into_the_one_process_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let mut scene = sim_twin::Scene::load("s1").unwrap();
    scene.spec.tasks.truncate(4);
    let stop = AtomicBool::new(false);
    let whole = dir.path().join("whole");
    collect(scene.clone(), &options(&whole, None), &stop).unwrap();
    let shards: Vec<_> = (0..3).map(|i| dir.path().join(format!("shard{i}"))).collect();
    for (i, out) in shards.iter().enumerate() {
        let r = collect(scene.clone(), &options(out, Some(Shard::new(i as u32, 3).unwrap())), &stop).unwrap();
        // Four subtasks over three shards: 2, 1, 1.
        assert_eq!(r.tasks.len(), [2, 1, 1][i], "shard {i}");
    }
    let merged = dir.path().join("merged");
    merge(&shards, &merged, &MergeFilter::default()).unwrap();
    let (a, b) = (Dataset::open(&whole).unwrap(), Dataset::open(&merged).unwrap());
    assert_eq!(a.episodes.len(), 4);
    assert_eq!(a.episodes.len(), b.episodes.len());
    for (x, y) in a.episodes.iter().zip(&b.episodes) {
        assert_eq!((x.index, &x.tasks, x.length, &x.meta), (y.index, &y.tasks, y.length, &y.meta));
        assert_eq!(a.read_episode(x.index).unwrap(), b.read_episode(y.index).unwrap(), "episode {}", x.index);
    }
    // More shards than subtasks: the empty one says so.
    let e = collect(scene, &options(&dir.path().join("none"), Some(Shard::new(4, 5).unwrap())), &stop).unwrap_err();
    assert!(e.to_string().contains("use at most 4 shards"), "{e}");
}
