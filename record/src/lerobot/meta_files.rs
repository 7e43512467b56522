//! The metadata files a commit rewrites: `meta/episodes/...parquet`, `meta/tasks.parquet`
//! and `meta/stats.json` (then the writer renames `meta/info.json`, the commit itself).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{BooleanBuilder, Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{ArrayRef, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field, Schema};
use serde_json::json;

use super::parquet_io::{list_of, parquet_bytes};
use super::stats::Stat;
use crate::durable::write_atomic;
use crate::episode::EpisodeMeta;
use crate::error::{RecordError, Result};

/// One committed episode: its row of `meta/episodes`, its tasks and its statistics.
#[derive(Clone, Debug)]
pub(crate) struct EpisodeRecord {
    pub index: u64,
    pub task: String,
    /// Further tasks its frames carry (per-frame instructions), in first-use order.
    pub extra_tasks: Vec<String>,
    pub length: u64,
    pub from: u64,
    pub chunk: u64,
    pub file: u64,
    pub stats: BTreeMap<String, Stat>,
    pub meta: EpisodeMeta,
}

pub(crate) fn write_episodes_file(root: &Path, e: &[EpisodeRecord], video_keys: &[String], fps: u32) -> Result<()> {
    let path = root.join("meta/episodes/chunk-000/file-000.parquet");
    let i64s = |f: &dyn Fn(&EpisodeRecord) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from(e.iter().map(f).collect::<Vec<_>>()))
    };
    let mut fields = vec![Field::new("episode_index", DataType::Int64, true)];
    let mut cols: Vec<ArrayRef> = vec![i64s(&|r| r.index as i64)];
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for r in e {
        tasks.values().append_value(&r.task);
        for extra in &r.extra_tasks {
            tasks.values().append_value(extra);
        }
        tasks.append(true);
    }
    fields.push(Field::new("tasks", list_of(DataType::Utf8), true));
    cols.push(Arc::new(tasks.finish()));
    for (name, f) in [
        ("length", &(|r: &EpisodeRecord| r.length as i64) as &dyn Fn(&EpisodeRecord) -> i64),
        ("data/chunk_index", &|r: &EpisodeRecord| r.chunk as i64),
        ("data/file_index", &|r: &EpisodeRecord| r.file as i64),
        ("dataset_from_index", &|r: &EpisodeRecord| r.from as i64),
        ("dataset_to_index", &|r: &EpisodeRecord| (r.from + r.length) as i64),
    ] {
        fields.push(Field::new(name, DataType::Int64, true));
        cols.push(i64s(f));
    }
    let stat_names: Vec<String> = e.first().map(|r| r.stats.keys().cloned().collect()).unwrap_or_default();
    for name in &stat_names {
        for part in ["min", "max", "mean", "std"] {
            let mut b = ListBuilder::new(Float64Builder::new());
            for r in e {
                let s = &r.stats[name];
                let v = match part {
                    "min" => s.min.clone(),
                    "max" => s.max.clone(),
                    "mean" => s.mean(),
                    _ => s.std(),
                };
                for x in v {
                    b.values().append_value(x);
                }
                b.append(true);
            }
            fields.push(Field::new(format!("stats/{name}/{part}"), list_of(DataType::Float64), true));
            cols.push(Arc::new(b.finish()));
        }
        let mut b = ListBuilder::new(Int64Builder::new());
        for r in e {
            b.values().append_value(r.stats[name].count as i64);
            b.append(true);
        }
        fields.push(Field::new(format!("stats/{name}/count"), list_of(DataType::Int64), true));
        cols.push(Arc::new(b.finish()));
    }
    // Each episode's videos are their own files, as its data is.
    for key in video_keys {
        for (part, f) in [
            ("chunk_index", &(|r: &EpisodeRecord| r.chunk as i64) as &dyn Fn(&EpisodeRecord) -> i64),
            ("file_index", &|r: &EpisodeRecord| r.file as i64),
        ] {
            fields.push(Field::new(format!("videos/{key}/{part}"), DataType::Int64, true));
            cols.push(i64s(f));
        }
        fields.push(Field::new(format!("videos/{key}/from_timestamp"), DataType::Float64, true));
        cols.push(Arc::new(arrow_array::Float64Array::from(vec![0.0; e.len()])));
        fields.push(Field::new(format!("videos/{key}/to_timestamp"), DataType::Float64, true));
        cols.push(Arc::new(arrow_array::Float64Array::from(
            e.iter().map(|r| r.length as f64 / fps as f64).collect::<Vec<_>>(),
        )));
    }
    for name in ["meta/episodes/chunk_index", "meta/episodes/file_index"] {
        fields.push(Field::new(name, DataType::Int64, true));
        cols.push(i64s(&|_| 0));
    }
    // Ours, beyond LeRobot's columns.
    let mut success = BooleanBuilder::new();
    for r in e {
        success.append_option(r.meta.success);
    }
    fields.push(Field::new("success", DataType::Boolean, true));
    cols.push(Arc::new(success.finish()));
    for (name, f) in [
        (
            "data_source",
            &(|r: &EpisodeRecord| r.meta.data_source.as_str().to_string()) as &dyn Fn(&EpisodeRecord) -> String,
        ),
        ("config_id", &|r: &EpisodeRecord| r.meta.config_id.clone()),
        ("reset", &|r: &EpisodeRecord| serde_json::to_string(&r.meta.reset).unwrap_or_default()),
        ("events", &|r: &EpisodeRecord| serde_json::to_string(&r.meta.events).unwrap_or_default()),
        ("scene", &|r: &EpisodeRecord| r.meta.scene.clone()),
        ("episode_id", &|r: &EpisodeRecord| r.meta.episode_id.clone()),
    ] {
        fields.push(Field::new(name, DataType::Utf8, true));
        cols.push(Arc::new(StringArray::from(e.iter().map(f).collect::<Vec<_>>())));
    }
    for (name, f) in [
        ("round", &(|r: &EpisodeRecord| r.meta.round as i64) as &dyn Fn(&EpisodeRecord) -> i64),
        ("seed", &|r: &EpisodeRecord| r.meta.seed as i64),
    ] {
        fields.push(Field::new(name, DataType::Int64, true));
        cols.push(i64s(f));
    }
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols)
        .map_err(|e| RecordError::invalid(&path, e.to_string()))?;
    write_atomic(&path, &parquet_bytes(&batch, &path)?)
}

pub(crate) fn write_tasks_file(root: &Path, tasks: &[String]) -> Result<()> {
    let path = root.join("meta/tasks.parquet");
    // The layout pandas writes (LeRobot reads it with pandas): task strings as the index.
    let pandas = json!({
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "attributes": {}, "creator": {"library": "embodirsi", "version": env!("CARGO_PKG_VERSION")}, "pandas_version": "2.2.0"
    });
    let schema = Schema::new(vec![
        Field::new("task_index", DataType::Int64, true),
        Field::new("__index_level_0__", DataType::LargeUtf8, true),
    ])
    .with_metadata(std::collections::HashMap::from([("pandas".to_string(), pandas.to_string())]));
    let cols: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from((0..tasks.len() as i64).collect::<Vec<_>>())),
        Arc::new(arrow_array::LargeStringArray::from(tasks.iter().map(|s| s.as_str()).collect::<Vec<_>>())),
    ];
    let batch = RecordBatch::try_new(Arc::new(schema), cols).map_err(|e| RecordError::invalid(&path, e.to_string()))?;
    write_atomic(&path, &parquet_bytes(&batch, &path)?)
}

pub(crate) fn write_stats_file(root: &Path, episodes: &[EpisodeRecord]) -> Result<()> {
    let path = root.join("meta/stats.json");
    let mut all: BTreeMap<String, Stat> = BTreeMap::new();
    for r in episodes {
        for (name, s) in &r.stats {
            match all.get_mut(name) {
                Some(a) => a.merge(s),
                None => {
                    all.insert(name.clone(), s.clone());
                }
            }
        }
    }
    let out: serde_json::Map<String, serde_json::Value> =
        all.iter().map(|(name, s)| (name.clone(), s.to_json(name.starts_with("observation.images.")))).collect();
    write_atomic(&path, serde_json::to_string_pretty(&out).unwrap_or_default().as_bytes())
}
