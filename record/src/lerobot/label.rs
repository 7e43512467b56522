//! A copy of a dataset with a per-frame `advantage` column, made at the file level: the
//! data files are rewritten row group by row group with the column added (replaced if it
//! is there), everything else (episodes, tasks, stats, videos) is copied byte for byte,
//! and `meta/info.json` gains the feature. Images are never decoded or re-encoded, which
//! makes labelling a round's data a matter of seconds instead of minutes.
//!
//! The copy is built in a sibling `*.partial` folder and renamed into place at the end,
//! so an interrupted labelling leaves no half dataset under the target name.

use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, ArrayRef, BooleanArray, Int64Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::reader::Dataset;
use super::writer::{ADVANTAGE, DatasetSpec, data_properties};
use crate::error::{RecordError, Result};

fn copy_tree(from: &Path, to: &Path, skip: &dyn Fn(&Path) -> bool) -> Result<()> {
    std::fs::create_dir_all(to).map_err(|e| RecordError::io(to, e))?;
    for entry in std::fs::read_dir(from).map_err(|e| RecordError::io(from, e))? {
        let entry = entry.map_err(|e| RecordError::io(from, e))?;
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if skip(&src) {
            continue;
        }
        if src.is_dir() {
            copy_tree(&src, &dst, skip)?;
        } else {
            std::fs::copy(&src, &dst).map_err(|e| RecordError::io(&src, e))?;
        }
    }
    Ok(())
}

/// Writes `ds` with `labels[episode][frame]` as its `advantage` column to `out` (which
/// must not exist). Every frame of every episode needs its label.
pub fn copy_with_advantage(ds: &Dataset, labels: &[Vec<bool>], out: &Path) -> Result<()> {
    if out.exists() {
        return Err(RecordError::invalid(out, "already exists: labels go into a new copy"));
    }
    if labels.len() != ds.episodes.len() {
        return Err(RecordError::invalid(
            out,
            format!("{} label lists for {} episodes", labels.len(), ds.episodes.len()),
        ));
    }
    let partial = out.with_extension("partial");
    if partial.exists() {
        std::fs::remove_dir_all(&partial).map_err(|e| RecordError::io(&partial, e))?;
    }
    let data_dir = ds.root.join("data");
    copy_tree(&ds.root, &partial, &|p| p == data_dir || p.ends_with("meta/info.json"))?;
    let spec = DatasetSpec {
        fps: ds.info.fps,
        robot_type: ds.info.robot_type.clone().unwrap_or_else(|| "aloha".into()),
        cameras: ds.cameras(),
        video: ds.has_video(),
        advantage: true,
        camera_timing: ds.info.feature(super::writer::CAMERA_FRAME_SEQ).is_some(),
        // The data files' other columns are copied as they are (the privileged poses too).
        privileged_objects: Vec::new(),
    };
    let mut files: Vec<(u64, u64)> = ds.episodes.iter().map(|e| (e.chunk, e.file)).collect();
    files.sort_unstable();
    files.dedup();
    let position: std::collections::HashMap<u64, usize> =
        ds.episodes.iter().enumerate().map(|(i, e)| (e.index, i)).collect();
    for (chunk, file) in files {
        let rel = ds.info.data_file(chunk, file);
        let (src, dst) = (ds.root.join(&rel), partial.join(&rel));
        let reader = std::fs::File::open(&src).map_err(|e| RecordError::io(&src, e))?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(reader)
            .map_err(|e| RecordError::invalid(&src, format!("parquet: {e}")))?;
        let source_schema = builder.schema().clone();
        let mut fields: Vec<Field> =
            source_schema.fields().iter().filter(|f| f.name() != ADVANTAGE).map(|f| f.as_ref().clone()).collect();
        fields.push(Field::new(ADVANTAGE, DataType::Boolean, true));
        let mut metadata = source_schema.metadata().clone();
        if let Some(hf) = metadata.get("huggingface").and_then(|t| serde_json::from_str::<serde_json::Value>(t).ok()) {
            let mut hf = hf;
            if let Some(f) = hf.pointer_mut("/info/features").and_then(|f| f.as_object_mut()) {
                f.insert(ADVANTAGE.into(), serde_json::json!({"dtype": "bool", "_type": "Value"}));
            }
            metadata.insert("huggingface".to_string(), hf.to_string());
        }
        let schema = Arc::new(Schema::new(fields).with_metadata(metadata));
        if let Some(dir) = dst.parent() {
            std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
        }
        let out_file = std::fs::File::create(&dst).map_err(|e| RecordError::io(&dst, e))?;
        let mut writer = ArrowWriter::try_new(out_file, schema.clone(), Some(data_properties(&spec)))
            .map_err(|e| RecordError::invalid(&dst, format!("parquet: {e}")))?;
        let batches = builder.build().map_err(|e| RecordError::invalid(&src, format!("parquet: {e}")))?;
        for batch in batches {
            let batch = batch.map_err(|e| RecordError::invalid(&src, format!("parquet: {e}")))?;
            let int = |name: &str| -> Result<Int64Array> {
                batch
                    .column_by_name(name)
                    .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
                    .ok_or_else(|| RecordError::invalid(&src, format!("no int64 column `{name}`")))
            };
            let (episode, frame) = (int("episode_index")?, int("frame_index")?);
            let mut column = Vec::with_capacity(batch.num_rows());
            for r in 0..batch.num_rows() {
                let e = position.get(&(episode.value(r) as u64)).ok_or_else(|| {
                    RecordError::invalid(&src, format!("row {r}: episode {} is not committed", episode.value(r)))
                })?;
                let label = labels[*e].get(frame.value(r) as usize).ok_or_else(|| {
                    RecordError::invalid(
                        &src,
                        format!("episode {}: no label for frame {}", episode.value(r), frame.value(r)),
                    )
                })?;
                column.push(*label);
            }
            let mut columns: Vec<ArrayRef> = batch
                .schema()
                .fields()
                .iter()
                .zip(batch.columns())
                .filter(|(f, _)| f.name() != ADVANTAGE)
                .map(|(_, c)| c.clone())
                .collect();
            columns.push(Arc::new(BooleanArray::from(column)));
            let labelled =
                RecordBatch::try_new(schema.clone(), columns).map_err(|e| RecordError::invalid(&dst, e.to_string()))?;
            writer.write(&labelled).map_err(|e| RecordError::invalid(&dst, format!("parquet: {e}")))?;
            writer.flush().map_err(|e| RecordError::invalid(&dst, format!("parquet: {e}")))?;
        }
        writer.close().map_err(|e| RecordError::invalid(&dst, format!("parquet: {e}")))?;
    }
    let mut info = ds.info.clone();
    info.features.insert(ADVANTAGE.into(), serde_json::json!({"dtype": "bool", "shape": [1], "names": null}));
    let info_path = partial.join("meta/info.json");
    let text = serde_json::to_string_pretty(&info).map_err(|e| RecordError::invalid(&info_path, e.to_string()))?;
    std::fs::write(&info_path, text).map_err(|e| RecordError::io(&info_path, e))?;
    std::fs::rename(&partial, out).map_err(|e| RecordError::io(out, e))?;
    crate::durable::sync_parent(out)
}
