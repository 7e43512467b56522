//! A crash-safe LeRobot v3.0 dataset writer.
//!
//! Each episode goes to its own data file (v3.0 allows one or many episodes per file);
//! every file is written under a temporary name, synced and renamed into place, and
//! `meta/info.json` is renamed last. A reader trusts `info.json`'s `total_episodes`, so
//! an episode interrupted anywhere before that rename is simply absent, never half-visible.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{BinaryBuilder, BooleanBuilder, Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Fields, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::json;

use super::info::Info;
use super::joint_names;
use super::stats::Stat;
use crate::episode::{EpisodeMeta, RecordedFrame, source_name};
use crate::error::{RecordError, Result};

/// What a new dataset holds.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetSpec {
    /// Frames per second (ALOHA: 50).
    pub fps: u32,
    /// Robot type (`aloha`).
    pub robot_type: String,
    /// Cameras: LeRobot name (`cam_high`), height and width in px.
    pub cameras: Vec<(String, usize, usize)>,
}

/// One committed episode.
#[derive(Clone, Debug)]
struct EpisodeRecord {
    index: u64,
    task: String,
    length: u64,
    from: u64,
    chunk: u64,
    file: u64,
    stats: BTreeMap<String, Stat>,
    meta: EpisodeMeta,
}

/// Writes a LeRobot v3.0 dataset, one episode at a time.
pub struct DatasetWriter {
    root: PathBuf,
    spec: DatasetSpec,
    info: Info,
    episodes: Vec<EpisodeRecord>,
    tasks: Vec<String>,
}

/// Reads one 14-vector feature of a frame.
type VectorOf = dyn Fn(&RecordedFrame) -> [f32; 14];

/// Per-frame scalar columns and their dtypes: LeRobot's, then ours.
const SCALAR_FEATURES: [(&str, &str); 7] = [
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
    ("intervention", "bool"),
    ("control_source", "string"),
];

const VECTOR_FEATURES: [&str; 4] = ["observation.state", "action", "observation.velocity", "observation.effort"];
const CHUNKS_SIZE: u64 = 1000;

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(|e| RecordError::io(&tmp, e))?;
    f.write_all(bytes).map_err(|e| RecordError::io(&tmp, e))?;
    f.sync_all().map_err(|e| RecordError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| RecordError::io(path, e))
}

fn parquet_bytes(batch: &RecordBatch, path: &Path) -> Result<Vec<u8>> {
    let props = WriterProperties::builder().set_compression(Compression::SNAPPY).build();
    let mut buf = Vec::new();
    let mut w = ArrowWriter::try_new(&mut buf, batch.schema(), Some(props))
        .map_err(|e| RecordError::invalid(path, format!("parquet: {e}")))?;
    w.write(batch).map_err(|e| RecordError::invalid(path, format!("parquet: {e}")))?;
    w.close().map_err(|e| RecordError::invalid(path, format!("parquet: {e}")))?;
    Ok(buf)
}

/// A variable-length list of `item` values, as pyarrow names it.
fn list_of(item: DataType) -> DataType {
    DataType::List(Arc::new(Field::new("item", item, true)))
}

fn vector_field(name: &str, dim: usize) -> Field {
    Field::new(
        name,
        DataType::FixedSizeList(Arc::new(Field::new("element", DataType::Float32, true)), dim as i32),
        true,
    )
}

fn image_type() -> DataType {
    DataType::Struct(Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ]))
}

fn png(image: &crate::episode::CameraImage) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, image.width as u32, image.height as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().map_err(|e| RecordError::BadEpisode(format!("PNG: {e}")))?;
    w.write_image_data(&image.rgb).map_err(|e| RecordError::BadEpisode(format!("PNG: {e}")))?;
    drop(w);
    Ok(out)
}

impl DatasetWriter {
    /// Creates an empty dataset at `root` (which must not hold one already).
    pub fn create(root: &Path, spec: DatasetSpec) -> Result<DatasetWriter> {
        if root.join("meta/info.json").exists() {
            return Err(RecordError::invalid(root.join("meta/info.json"), "a dataset exists here already"));
        }
        if spec.fps == 0 {
            return Err(RecordError::BadEpisode("fps must be > 0".into()));
        }
        for dir in ["meta/episodes/chunk-000", "data/chunk-000"] {
            std::fs::create_dir_all(root.join(dir)).map_err(|e| RecordError::io(root.join(dir), e))?;
        }
        let mut features = serde_json::Map::new();
        for name in VECTOR_FEATURES {
            features.insert(name.into(), json!({"dtype": "float32", "shape": [14], "names": joint_names()}));
        }
        for (cam, h, w) in &spec.cameras {
            features.insert(
                format!("observation.images.{cam}"),
                json!({"dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channels"]}),
            );
        }
        for (name, dtype) in SCALAR_FEATURES {
            features.insert(name.into(), json!({"dtype": dtype, "shape": [1], "names": null}));
        }
        let info = Info {
            codebase_version: "v3.0".into(),
            robot_type: Some(spec.robot_type.clone()),
            total_episodes: 0,
            total_frames: 0,
            total_tasks: 0,
            chunks_size: CHUNKS_SIZE,
            data_files_size_in_mb: 100,
            video_files_size_in_mb: 200,
            fps: spec.fps,
            splits: BTreeMap::from([("train".to_string(), "0:0".to_string())]),
            data_path: "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet".into(),
            video_path: None,
            features,
        };
        let w = DatasetWriter { root: root.into(), spec, info, episodes: Vec::new(), tasks: Vec::new() };
        w.write_info()?;
        Ok(w)
    }

    /// Episodes committed so far.
    pub fn episodes(&self) -> u64 {
        self.info.total_episodes
    }

    fn write_info(&self) -> Result<()> {
        let path = self.root.join("meta/info.json");
        let text = serde_json::to_string_pretty(&self.info).map_err(|e| RecordError::invalid(&path, e.to_string()))?;
        write_atomic(&path, text.as_bytes())
    }

    fn check(&self, frames: &[RecordedFrame]) -> Result<()> {
        if frames.is_empty() {
            return Err(RecordError::BadEpisode("no frames".into()));
        }
        for (i, f) in frames.iter().enumerate() {
            let all = f.state.iter().chain(&f.velocity).chain(&f.effort).chain(&f.action);
            if all.into_iter().any(|v| !v.is_finite()) {
                return Err(RecordError::BadEpisode(format!("frame {i}: a joint value is not finite")));
            }
            if f.images.len() != self.spec.cameras.len() {
                return Err(RecordError::BadEpisode(format!(
                    "frame {i}: {} images for {} cameras",
                    f.images.len(),
                    self.spec.cameras.len()
                )));
            }
            for (img, (cam, h, w)) in f.images.iter().zip(&self.spec.cameras) {
                if img.width != *w || img.height != *h || img.rgb.len() != 3 * w * h {
                    return Err(RecordError::BadEpisode(format!(
                        "frame {i}: {cam} is {}x{}, the dataset's is {w}x{h}",
                        img.width, img.height
                    )));
                }
            }
        }
        Ok(())
    }

    /// Writes one episode and commits it; returns its episode index. On error nothing of
    /// the episode is visible and every earlier episode is intact.
    pub fn write_episode(&mut self, meta: &EpisodeMeta, frames: &[RecordedFrame]) -> Result<u64> {
        self.check(frames)?;
        let index = self.info.total_episodes;
        let (chunk, file) = (index / CHUNKS_SIZE, index % CHUNKS_SIZE);
        let from = self.info.total_frames;
        let task_index = match self.tasks.iter().position(|t| *t == meta.task) {
            Some(i) => i,
            None => {
                self.tasks.push(meta.task.clone());
                self.tasks.len() - 1
            }
        };
        let n = frames.len();
        let fps = self.spec.fps as f64;

        // Columns.
        let vector = |get: &VectorOf| -> ArrayRef {
            let values: Vec<f32> = frames.iter().flat_map(get).collect();
            Arc::new(FixedSizeListArray::new(
                Arc::new(Field::new("element", DataType::Float32, true)),
                14,
                Arc::new(Float32Array::from(values)),
                None,
            ))
        };
        let mut fields = vec![];
        let mut columns: Vec<ArrayRef> = vec![];
        let getters: [(&str, &VectorOf); 4] = [
            ("observation.state", &|f| f.state),
            ("action", &|f| f.action),
            ("observation.velocity", &|f| f.velocity),
            ("observation.effort", &|f| f.effort),
        ];
        for (name, get) in getters {
            fields.push(vector_field(name, 14));
            columns.push(vector(get));
        }
        for (c, (cam, _, _)) in self.spec.cameras.iter().enumerate() {
            let mut bytes = BinaryBuilder::new();
            let mut paths = StringBuilder::new();
            for (i, f) in frames.iter().enumerate() {
                bytes.append_value(png(&f.images[c])?);
                paths.append_value(format!("frame-{i:06}.png"));
            }
            let image_fields = match image_type() {
                DataType::Struct(f) => f,
                _ => unreachable!("image_type is a struct"),
            };
            let array = StructArray::new(
                image_fields,
                vec![Arc::new(bytes.finish()) as ArrayRef, Arc::new(paths.finish())],
                None,
            );
            fields.push(Field::new(format!("observation.images.{cam}"), image_type(), true));
            columns.push(Arc::new(array));
        }
        // Timestamps are exactly frame_index / fps (as float32, as LeRobot stores them).
        fields.push(Field::new("timestamp", DataType::Float32, true));
        columns.push(Arc::new(Float32Array::from((0..n).map(|i| (i as f64 / fps) as f32).collect::<Vec<_>>())));
        for (name, values) in [
            ("frame_index", (0..n as i64).collect::<Vec<_>>()),
            ("episode_index", vec![index as i64; n]),
            ("index", (from as i64..from as i64 + n as i64).collect()),
            ("task_index", vec![task_index as i64; n]),
        ] {
            fields.push(Field::new(name, DataType::Int64, true));
            columns.push(Arc::new(Int64Array::from(values)));
        }
        fields.push(Field::new("intervention", DataType::Boolean, true));
        columns.push(Arc::new(BooleanArray::from(frames.iter().map(|f| f.intervention).collect::<Vec<_>>())));
        fields.push(Field::new("control_source", DataType::Utf8, true));
        columns.push(Arc::new(StringArray::from(frames.iter().map(|f| source_name(f.source)).collect::<Vec<_>>())));

        let schema = Schema::new(fields).with_metadata(std::collections::HashMap::from([(
            "huggingface".to_string(),
            self.hf_features().to_string(),
        )]));
        let data_rel = self.info.data_file(chunk, file);
        let data_path = self.root.join(&data_rel);
        let batch = RecordBatch::try_new(Arc::new(schema), columns)
            .map_err(|e| RecordError::invalid(&data_path, e.to_string()))?;
        if let Some(dir) = data_path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
        }
        write_atomic(&data_path, &parquet_bytes(&batch, &data_path)?)?;

        // Statistics of this episode.
        let mut stats = BTreeMap::new();
        for (name, get) in getters {
            let mut s = Stat::new(14);
            for f in frames {
                s.add(&get(f).map(|x| x as f64));
            }
            stats.insert(name.to_string(), s);
        }
        for (c, (cam, _, _)) in self.spec.cameras.iter().enumerate() {
            let mut s = Stat::new(3);
            for f in frames {
                for px in f.images[c].rgb.chunks_exact(3) {
                    s.add(&[px[0] as f64 / 255.0, px[1] as f64 / 255.0, px[2] as f64 / 255.0]);
                }
            }
            stats.insert(format!("observation.images.{cam}"), s);
        }
        for (name, values) in [
            ("timestamp", (0..n).map(|i| (i as f64 / fps) as f32 as f64).collect::<Vec<_>>()),
            ("frame_index", (0..n).map(|i| i as f64).collect()),
            ("episode_index", vec![index as f64; n]),
            ("index", (from..from + n as u64).map(|i| i as f64).collect()),
            ("task_index", vec![task_index as f64; n]),
        ] {
            let mut s = Stat::new(1);
            for v in values {
                s.add(&[v]);
            }
            stats.insert(name.to_string(), s);
        }

        let record = EpisodeRecord {
            index,
            task: meta.task.clone(),
            length: n as u64,
            from,
            chunk,
            file,
            stats,
            meta: meta.clone(),
        };
        self.episodes.push(record);
        let committed = self.write_meta();
        if committed.is_err() {
            // Keep memory in step with disk: the episode is not committed.
            self.episodes.pop();
            if task_index + 1 == self.tasks.len() && !self.episodes.iter().any(|e| e.task == meta.task) {
                self.tasks.pop();
            }
            return committed.map(|_| index);
        }
        Ok(index)
    }

    fn hf_features(&self) -> serde_json::Value {
        let mut f = serde_json::Map::new();
        for name in VECTOR_FEATURES {
            f.insert(
                name.into(),
                json!({"feature": {"dtype": "float32", "_type": "Value"}, "length": 14, "_type": "List"}),
            );
        }
        for (cam, _, _) in &self.spec.cameras {
            f.insert(format!("observation.images.{cam}"), json!({"_type": "Image"}));
        }
        for (name, dtype) in SCALAR_FEATURES {
            f.insert(name.into(), json!({"dtype": dtype, "_type": "Value"}));
        }
        json!({"info": {"features": f}})
    }

    /// Rewrites the episodes, tasks and stats files, then `info.json` (the commit).
    fn write_meta(&mut self) -> Result<()> {
        self.write_episodes_file()?;
        self.write_tasks_file()?;
        self.write_stats_file()?;
        let last = self.episodes.last().map_or((0, 0), |e| (e.index + 1, e.from + e.length));
        self.info.total_episodes = last.0;
        self.info.total_frames = last.1;
        self.info.total_tasks = self.tasks.len() as u64;
        self.info.splits.insert("train".into(), format!("0:{}", last.0));
        self.write_info()
    }

    fn write_episodes_file(&self) -> Result<()> {
        let path = self.root.join("meta/episodes/chunk-000/file-000.parquet");
        let e = &self.episodes;
        let i64s = |f: &dyn Fn(&EpisodeRecord) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from(e.iter().map(f).collect::<Vec<_>>()))
        };
        let mut fields = vec![Field::new("episode_index", DataType::Int64, true)];
        let mut cols: Vec<ArrayRef> = vec![i64s(&|r| r.index as i64)];
        let mut tasks = ListBuilder::new(StringBuilder::new());
        for r in e {
            tasks.values().append_value(&r.task);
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

    fn write_tasks_file(&self) -> Result<()> {
        let path = self.root.join("meta/tasks.parquet");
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
            Arc::new(Int64Array::from((0..self.tasks.len() as i64).collect::<Vec<_>>())),
            Arc::new(arrow_array::LargeStringArray::from(self.tasks.iter().map(|s| s.as_str()).collect::<Vec<_>>())),
        ];
        let batch =
            RecordBatch::try_new(Arc::new(schema), cols).map_err(|e| RecordError::invalid(&path, e.to_string()))?;
        write_atomic(&path, &parquet_bytes(&batch, &path)?)
    }

    fn write_stats_file(&self) -> Result<()> {
        let path = self.root.join("meta/stats.json");
        let mut all: BTreeMap<String, Stat> = BTreeMap::new();
        for r in &self.episodes {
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
}
