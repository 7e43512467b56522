//! What the dataset files share: atomic, durable writes and parquet encoding.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::{DataType, Field};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use crate::error::{RecordError, Result};

/// Writes `bytes` to `path` through a synced temporary file renamed over it, then syncs
/// the folder: a reader sees the old file or the new one, never a part.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(|e| RecordError::io(&tmp, e))?;
    f.write_all(bytes).map_err(|e| RecordError::io(&tmp, e))?;
    f.sync_all().map_err(|e| RecordError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| RecordError::io(path, e))?;
    sync_parent(path)
}

/// Makes a rename into `path`'s folder durable: the folder's own entry is synced, so a
/// power cut after the call cannot bring the old file (or none) back.
pub(crate) fn sync_parent(path: &Path) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let handle = std::fs::File::open(dir).map_err(|e| RecordError::io(dir, e))?;
    handle.sync_all().map_err(|e| RecordError::io(dir, e))
}

/// `batch` as a snappy-compressed parquet file in memory (`path` names it in errors).
pub(crate) fn parquet_bytes(batch: &RecordBatch, path: &Path) -> Result<Vec<u8>> {
    let props = WriterProperties::builder().set_compression(Compression::SNAPPY).build();
    let mut buf = Vec::new();
    let mut w = ArrowWriter::try_new(&mut buf, batch.schema(), Some(props))
        .map_err(|e| RecordError::invalid(path, format!("parquet: {e}")))?;
    w.write(batch).map_err(|e| RecordError::invalid(path, format!("parquet: {e}")))?;
    w.close().map_err(|e| RecordError::invalid(path, format!("parquet: {e}")))?;
    Ok(buf)
}

/// A variable-length list of `item` values, as pyarrow names it.
pub(crate) fn list_of(item: DataType) -> DataType {
    DataType::List(Arc::new(Field::new("item", item, true)))
}
