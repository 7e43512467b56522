//! Real2Sim: the shipped reconstruction interpenetrates; rectification separates it with minimal,
//! horizontal moves of whole groups, keeps each group's internal relations, and names bad input.

use std::path::{Path, PathBuf};

use sim_twin::real2sim::{LoadedManifest, rectify};

fn shipped() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/real2sim/desk_scan/manifest.json")
}

#[test]
fn the_shipped_scan_interpenetrates_and_is_rectified() {
    let loaded = LoadedManifest::load(&shipped()).unwrap();
    let (rectified, report) = rectify(&loaded).unwrap();
    assert!(report.overlaps_before.len() >= 4, "{:?}", report.overlaps_before);
    assert!(report.overlaps_after.is_empty(), "{:?}", report.overlaps_after);
    // The root group does not move horizontally.
    let root = report.objects.iter().find(|o| o.name == report.root).unwrap();
    assert_eq!(root.phr, [0.0, 0.0]);
    // A group moves as one: the phone keeps its place on the laptop through PHR.
    let laptop = report.objects.iter().find(|o| o.name == "laptop").unwrap();
    let phone = report.objects.iter().find(|o| o.name == "phone").unwrap();
    assert!((laptop.phr[0] - phone.phr[0]).abs() < 1e-6 && (laptop.phr[1] - phone.phr[1]).abs() < 1e-6);
    // Sunk objects come up onto their supports (AIR, vertical); the notebook comes up onto the table.
    assert!(phone.air[2] > 0.005, "{phone:?}");
    let apple = report.objects.iter().find(|o| o.name == "apple").unwrap();
    assert!(apple.air[2] > 0.005, "{apple:?}");
    let notebook = rectified.objects.iter().find(|o| o.name == "notebook").unwrap();
    assert!(notebook.pose.xyz[2].abs() < 1e-6, "{:?}", notebook.pose);
    // Every group appears in exactly one batch.
    let moved: usize = report.batches.iter().map(|b| b.len()).sum();
    assert_eq!(moved, report.groups.len() - 1);
}

#[test]
fn phr_shifts_are_minimal() {
    let loaded = LoadedManifest::load(&shipped()).unwrap();
    let (_, report) = rectify(&loaded).unwrap();
    // Undo 5 mm of a group's PHR shift: it must overlap again (so the shift was not larger than needed).
    let book = report.objects.iter().find(|o| o.name == "book").unwrap();
    let length = (book.phr[0].powi(2) + book.phr[1].powi(2)).sqrt();
    assert!(length > 0.005, "the book had to move: {book:?}");
    let mut again = loaded.clone();
    let i = again.manifest.objects.iter().position(|o| o.name == "book").unwrap();
    let back = (length - 0.005) / length;
    let o = &mut again.manifest.objects[i];
    o.pose.xyz[0] += book.phr[0] * back;
    o.pose.xyz[1] += book.phr[1] * back;
    let (_, check) = rectify(&again).unwrap();
    let book_again = check.objects.iter().find(|o| o.name == "book").unwrap();
    assert!(book_again.phr[0].abs() + book_again.phr[1].abs() > 1e-4, "short of the minimal shift it still overlaps");
}

#[test]
fn malformed_manifests_name_the_file_and_field() {
    let dir = std::env::temp_dir().join(format!("embodirsi-r2s-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = shipped();
    for f in std::fs::read_dir(src.parent().unwrap()).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, dir.join(f.file_name().unwrap())).unwrap();
    }
    let text = std::fs::read_to_string(&src).unwrap();
    let bad = dir.join("bad.json");
    std::fs::write(&bad, text.replace("\"of\": \"laptop\"", "\"of\": \"desk\"")).unwrap();
    let err = LoadedManifest::load(&bad).unwrap_err().to_string();
    assert!(err.contains("bad.json: objects.phone.relation.of"), "{err}");
    std::fs::write(&bad, text.replace("mug.obj", "missing.obj")).unwrap();
    let err = LoadedManifest::load(&bad).unwrap_err().to_string();
    assert!(err.contains("objects.mug.mesh") && err.contains("missing.obj"), "{err}");
    std::fs::write(&bad, text.replace("\"category\": \"mug\",", "\"category\": \"mug\", \"colour\": 1,")).unwrap();
    let err = LoadedManifest::load(&bad).unwrap_err().to_string();
    assert!(err.contains("colour"), "{err}");
}
