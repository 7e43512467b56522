//! Durable file writes: a reader sees the old file or the new one, never a part, and a
//! power cut after the call cannot bring the old one (or none) back.

use std::io::Write;
use std::path::Path;

use crate::error::{RecordError, Result};

/// Writes `bytes` to `path` through a synced temporary file renamed over it, then syncs
/// the folder: a reader sees the old file or the new one, never a part.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(|e| RecordError::io(&tmp, e))?;
    f.write_all(bytes).map_err(|e| RecordError::io(&tmp, e))?;
    f.sync_all().map_err(|e| RecordError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| RecordError::io(path, e))?;
    sync_parent(path)
}

/// Makes a rename into `path`'s folder durable: the folder's own entry is synced, so a
/// power cut after the call cannot bring the old file (or none) back.
pub fn sync_parent(path: &Path) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let handle = std::fs::File::open(dir).map_err(|e| RecordError::io(dir, e))?;
    handle.sync_all().map_err(|e| RecordError::io(dir, e))
}
