//! What the dataset files share: parquet encoding (their writes go through
//! [`crate::durable`]).

use std::path::Path;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::{DataType, Field};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use crate::error::{RecordError, Result};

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
