//! A scratch folder per process (and thread), emptied before each input, for targets
//! whose code under test reads files.

use std::path::PathBuf;

/// An empty folder of this process and thread (created on first use, emptied on each call).
pub fn fresh() -> PathBuf {
    let thread = format!("{:?}", std::thread::current().id()).replace(|c: char| !c.is_ascii_alphanumeric(), "");
    let dir = std::env::temp_dir().join(format!("embodirsi-fuzz-{}-{thread}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("the temporary folder is writable");
    dir
}

/// Splits `data` at the first `separator` into (before, after); all of it is `before`
/// when the separator is absent.
pub fn split<'a>(data: &'a [u8], separator: &[u8]) -> (&'a [u8], &'a [u8]) {
    match data.windows(separator.len()).position(|w| w == separator) {
        Some(at) => (&data[..at], &data[at + separator.len()..]),
        None => (data, &[]),
    }
}
