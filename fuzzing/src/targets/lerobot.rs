//! A LeRobot v3 dataset from disk: the tiny image dataset of `testkit/data` with one of
//! its files replaced by the input, opened, validated and read whole; or one stored
//! camera image (PNG or JPEG) decoded as the reader does.

use std::path::{Path, PathBuf};

use record::lerobot::reader::{Dataset, decode_image};

/// The dataset's files, in the order the selector byte picks them.
pub const FILES: [&str; 5] = [
    "meta/info.json",
    "meta/episodes/chunk-000/file-000.parquet",
    "data/chunk-000/file-000.parquet",
    "meta/tasks.parquet",
    "meta/stats.json",
];

fn source() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../testkit/data/aloha-tiny-image")
}

/// `[selector][bytes]`: selector % 6 < 5 replaces [`FILES`]`[selector % 6]` with the
/// bytes; 5 decodes the bytes as an image of the size the next two bytes give.
pub fn dataset(data: &[u8]) {
    let Some((selector, bytes)) = data.split_first() else { return };
    let pick = usize::from(*selector) % (FILES.len() + 1);
    if pick == FILES.len() {
        if let [w, h, image @ ..] = bytes {
            let _ = decode_image(image, (usize::from(*w) + 1, usize::from(*h) + 1), Path::new("image"));
        }
        return;
    }
    let root = crate::scratch::fresh().join("dataset");
    for file in FILES {
        let to = root.join(file);
        std::fs::create_dir_all(to.parent().expect("a file in a folder")).expect("scratch is writable");
        std::fs::copy(source().join(file), &to).expect("the tiny dataset is in the repository");
    }
    std::fs::write(root.join(FILES[pick]), bytes).expect("scratch is writable");
    let Ok(dataset) = Dataset::open(&root) else { return };
    let valid = dataset.validate().is_ok();
    let _ = dataset.task_table();
    for episode in &dataset.episodes {
        let read = dataset.read_episode(episode.index);
        // What `validate` passes, training reads: it must check what the reader relies on.
        assert!(
            !valid || read.is_ok(),
            "validate passed episode {} that does not read: {:?}",
            episode.index,
            read.err()
        );
        let _ = dataset.frame_tasks(episode.from);
    }
}
