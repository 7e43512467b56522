//! Replays every kept corpus input (`fuzz/corpus/<target>/*`) through its target on the
//! stable toolchain: the inputs libFuzzer found interesting, and those that once crashed
//! a target, stay passing.

use std::path::Path;

fn corpus(target: &str) -> Vec<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus").join(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e} (every target keeps a corpus)", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    files
}

#[test]
fn every_target_has_a_fuzz_binary_and_a_seeded_corpus() {
    let bins = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/fuzz_targets");
    for (name, _) in fuzzing::TARGETS {
        assert!(bins.join(format!("{name}.rs")).is_file(), "no fuzz/fuzz_targets/{name}.rs");
        assert!(!corpus(name).is_empty(), "{name}: empty corpus");
    }
}

#[test]
fn every_kept_input_passes_its_target() {
    for (name, body) in fuzzing::TARGETS {
        let files = corpus(name);
        for file in &files {
            let data = std::fs::read(file).unwrap();
            if std::panic::catch_unwind(|| body(&data)).is_err() {
                panic!("{name}: {} fails (reproduce: scripts/fuzz.sh {name} FILE)", file.display());
            }
        }
        eprintln!("{name}: {} inputs", files.len());
    }
}
