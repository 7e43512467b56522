//! Streaming one episode into its data file: frames are checked and queued as they
//! come, camera images are PNG-encoded on the writer's worker threads, and every
//! [`ROW_GROUP_FRAMES`] frames become one parquet row group on disk, so memory stays
//! bounded however long the episode runs.
//!
//! The data file is written under a temporary name; [`EpisodeWriter::finish`] syncs,
//! renames it into place and commits the metadata. Dropping an unfinished episode
//! removes its temporary file: the dataset never shows it.

use std::collections::{BTreeMap, VecDeque};
use std::fs::File;
use std::marker::PhantomData;
use std::ops::DerefMut;
use std::path::PathBuf;
use std::sync::Arc;

use arrow_array::StructArray;
use arrow_array::builder::{BinaryBuilder, StringBuilder};
use arrow_array::{ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch, StringArray};
use arrow_schema::{DataType, Field};
use parquet::arrow::ArrowWriter;

use super::encoder::{ImageTag, image_stat};
use super::meta_files::EpisodeRecord;
use super::stats::Stat;
use super::video::VideoWriter;
use super::writer::{
    CHUNKS_SIZE, DatasetWriter, PRIVILEGED_OBJECT_POSES, VECTOR_FEATURES, data_properties, image_fields, privileged_len,
};
use crate::episode::{EpisodeMeta, RecordedFrame, source_name};
use crate::error::{RecordError, Result};

/// Frames per parquet row group (1 s at 50 Hz).
pub const ROW_GROUP_FRAMES: usize = 50;
/// Frames whose images may be in flight on the encoders before `push` waits for them.
const MAX_PENDING_FRAMES: usize = 2 * ROW_GROUP_FRAMES;

/// One frame waiting for its images.
struct Pending {
    frame: RecordedFrame,
    png: Vec<Option<Vec<u8>>>,
    /// Each camera's image statistics, merged in frame order when the row is written:
    /// the encoder threads finish in any order, and float sums depend on the order.
    stats: Vec<Option<Stat>>,
    missing: usize,
    /// The frame's task (the episode's, or its own instruction).
    task_index: usize,
    /// Each camera's frame sequence number and age, ms (datasets with camera timing).
    timing: Vec<(i64, f32)>,
}

/// An episode being written. See the module docs. It holds its dataset writer as `D`:
/// borrowed (`begin_episode`), or owned (`begin_owned_episode`: a recorder that keeps
/// the writer between episodes and the open episode in one place), given back by
/// [`EpisodeWriter::finish_owned`] and [`EpisodeWriter::abandon`].
pub struct EpisodeWriter<'a, D: DerefMut<Target = DatasetWriter> = &'a mut DatasetWriter> {
    /// `None` only once finished or abandoned.
    dataset: Option<D>,
    borrow: PhantomData<&'a mut DatasetWriter>,
    task: String,
    task_index: usize,
    /// Tasks its frames added to the table beyond the episode's (forgotten if abandoned).
    extra_tasks: Vec<(String, usize)>,
    /// Statistics of the frames' task indices.
    task_stat: Stat,
    index: u64,
    from: u64,
    generation: u64,
    tmp: PathBuf,
    path: PathBuf,
    parquet: Option<ArrowWriter<File>>,
    pending: VecDeque<Pending>,
    /// Episode frame index of `pending[0]`.
    first_pending: usize,
    pushed: usize,
    stats: BTreeMap<String, Stat>,
    /// One ffmpeg per camera in video datasets (empty otherwise).
    videos: Vec<VideoWriter>,
}

/// The episode's dataset writer (an error once the episode is finished or abandoned).
macro_rules! dataset {
    ($writer:ident) => {
        $writer.dataset.as_deref_mut().ok_or_else(closed)?
    };
}

/// The same, read only.
macro_rules! dataset_ref {
    ($writer:ident) => {
        $writer.dataset.as_deref().ok_or_else(closed)?
    };
}

fn closed() -> RecordError {
    RecordError::BadEpisode("the episode is already finished".into())
}

/// Reads one 14-vector feature of a frame.
type VectorOf = dyn Fn(&RecordedFrame) -> [f32; 14];

fn vector(values: Vec<f32>) -> ArrayRef {
    Arc::new(FixedSizeListArray::new(
        Arc::new(Field::new("element", DataType::Float32, true)),
        14,
        Arc::new(Float32Array::from(values)),
        None,
    ))
}

/// Starts the kernel writing the file's dirty pages back without waiting for it, so that
/// the `fsync` that commits the episode has little left to do and does not stall the
/// writer for seconds at the end of a long episode (RocksDB's `bytes_per_sync` idea).
fn start_writeback(file: &File) {
    use std::os::fd::AsRawFd;
    // SAFETY: a plain syscall on an open descriptor; failure only loses the hint.
    unsafe {
        libc::sync_file_range(file.as_raw_fd(), 0, 0, libc::SYNC_FILE_RANGE_WRITE);
    }
}

/// The files of a new episode: its index and first global frame, the temporary and
/// final data file paths, the parquet writer and, in video datasets, one encoder per
/// camera.
type EpisodeFiles = (u64, u64, PathBuf, PathBuf, ArrowWriter<File>, Vec<VideoWriter>);

fn open_files(dataset: &mut DatasetWriter) -> Result<EpisodeFiles> {
    let (index, from) = dataset.next_episode();
    let path = dataset.root.join(dataset.info.data_file(index / CHUNKS_SIZE, index % CHUNKS_SIZE));
    let tmp = path.with_extension("parquet.tmp");
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| RecordError::io(dir, e))?;
    }
    let file = File::create(&tmp).map_err(|e| RecordError::io(&tmp, e))?;
    let parquet = ArrowWriter::try_new(file, dataset.schema.clone(), Some(data_properties(&dataset.spec)))
        .map_err(|e| RecordError::invalid(&tmp, format!("parquet: {e}")))?;
    let mut videos = Vec::new();
    if let Some(encoder) = dataset.video_encoder {
        for (cam, h, w) in &dataset.spec.cameras {
            let key = format!("observation.images.{cam}");
            let rel = dataset.info.video_file(&key, index / CHUNKS_SIZE, index % CHUNKS_SIZE).unwrap_or_default();
            videos.push(VideoWriter::start(&dataset.root.join(rel), *w, *h, dataset.spec.fps, encoder)?);
        }
    }
    Ok((index, from, tmp, path, parquet, videos))
}

impl<'a, D: DerefMut<Target = DatasetWriter>> EpisodeWriter<'a, D> {
    /// Opens the episode's files; on error the dataset writer comes back with it.
    pub(crate) fn begin(mut dataset: D, task: &str) -> std::result::Result<Self, (RecordError, D)> {
        let (index, from, tmp, path, parquet, videos) = match open_files(&mut dataset) {
            Ok(files) => files,
            Err(e) => return Err((e, dataset)),
        };
        dataset.generation += 1;
        let generation = dataset.generation;
        let task_index = dataset.task_index(task);
        Ok(EpisodeWriter {
            dataset: Some(dataset),
            borrow: PhantomData,
            task: task.to_string(),
            task_index,
            extra_tasks: Vec::new(),
            task_stat: Stat::new(1),
            index,
            from,
            generation,
            tmp,
            path,
            parquet: Some(parquet),
            pending: VecDeque::new(),
            first_pending: 0,
            pushed: 0,
            stats: BTreeMap::new(),
            videos,
        })
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> usize {
        self.pushed
    }

    fn check(&self, f: &RecordedFrame) -> Result<()> {
        let i = self.pushed;
        let all = f.state.iter().chain(&f.velocity).chain(&f.effort).chain(&f.action);
        if all.into_iter().any(|v| !v.is_finite()) {
            return Err(RecordError::BadEpisode(format!("frame {i}: a joint value is not finite")));
        }
        let privileged = privileged_len(&dataset_ref!(self).spec);
        if privileged > 0 {
            let poses = &f.privileged_object_poses;
            if poses.len() != privileged || poses.iter().any(|v| !v.is_finite()) {
                return Err(RecordError::BadEpisode(format!(
                    "frame {i}: {} privileged pose values (want {privileged}, all finite)",
                    poses.len()
                )));
            }
        }
        let cameras = &dataset_ref!(self).spec.cameras;
        if f.images.len() != cameras.len() {
            return Err(RecordError::BadEpisode(format!(
                "frame {i}: {} images for {} cameras",
                f.images.len(),
                cameras.len()
            )));
        }
        for (img, (cam, h, w)) in f.images.iter().zip(cameras) {
            let bytes_ok = match &img.jpeg {
                Some(j) => super::jpeg::is_jpeg(j),
                None => img.rgb.len() == 3 * w * h,
            };
            if img.width != *w || img.height != *h || !bytes_ok {
                return Err(RecordError::BadEpisode(format!(
                    "frame {i}: {cam} is {}x{}, the dataset's is {w}x{h}",
                    img.width, img.height
                )));
            }
        }
        Ok(())
    }

    /// Adds the next frame. Its images go to the encoders; a full row group goes to
    /// disk. Waits only when [`MAX_PENDING_FRAMES`] frames still wait for images.
    pub fn push(&mut self, frame: RecordedFrame) -> Result<()> {
        let t = self.task_index;
        self.push_frame(frame, t)
    }

    /// Adds the next frame with its own task (a per-frame instruction, such as an
    /// advantage-conditioned one); the episode lists every task its frames carry.
    pub fn push_with_task(&mut self, frame: RecordedFrame, task: &str) -> Result<()> {
        let t = if task == self.task {
            self.task_index
        } else if let Some((_, t)) = self.extra_tasks.iter().find(|(name, _)| name == task) {
            *t
        } else {
            let t = dataset!(self).task_index(task);
            self.extra_tasks.push((task.to_string(), t));
            t
        };
        self.push_frame(frame, t)
    }

    fn push_frame(&mut self, mut frame: RecordedFrame, task_index: usize) -> Result<()> {
        self.check(&frame)?;
        self.task_stat.add(&[task_index as f64]);
        let getters: [(&str, [f32; 14]); 4] = [
            (VECTOR_FEATURES[0], frame.state),
            (VECTOR_FEATURES[1], frame.action),
            (VECTOR_FEATURES[2], frame.velocity),
            (VECTOR_FEATURES[3], frame.effort),
        ];
        for (name, v) in getters {
            self.stats.entry(name.to_string()).or_insert_with(|| Stat::new(14)).add(&v.map(|x| x as f64));
        }
        let privileged = privileged_len(&dataset_ref!(self).spec);
        if privileged > 0 {
            let values: Vec<f64> = frame.privileged_object_poses.iter().map(|x| f64::from(*x)).collect();
            self.stats.entry(PRIVILEGED_OBJECT_POSES.to_string()).or_insert_with(|| Stat::new(privileged)).add(&values);
        }
        let images = std::mem::take(&mut frame.images);
        let timing: Vec<(i64, f32)> = match dataset_ref!(self).spec.camera_timing {
            true => images.iter().map(|i| i.timing.map_or((-1, f32::NAN), |t| (t.seq as i64, t.age_ms))).collect(),
            false => Vec::new(),
        };
        if !self.videos.is_empty() {
            // Video: ffmpeg encodes in its own process; statistics are cheap (thinned grid).
            for (c, image) in images.iter().enumerate() {
                let decoded;
                let image = match &image.jpeg {
                    // ffmpeg takes raw frames: a camera's JPEG is decoded first.
                    Some(jpeg) => {
                        decoded = super::jpeg::decode(jpeg, image.width, image.height)
                            .map_err(|e| RecordError::BadEpisode(format!("frame {}: {e}", self.pushed)))?;
                        &decoded
                    }
                    None => image,
                };
                let cam = &dataset_ref!(self).spec.cameras[c].0;
                self.stats
                    .entry(format!("observation.images.{cam}"))
                    .or_insert_with(|| Stat::new(3))
                    .merge(&image_stat(image));
                self.videos[c].push(&image.rgb)?;
            }
            self.pending.push_back(Pending {
                frame,
                png: Vec::new(),
                stats: Vec::new(),
                missing: 0,
                task_index,
                timing,
            });
            self.pushed += 1;
            while self.complete_front() >= ROW_GROUP_FRAMES {
                self.write_rows(ROW_GROUP_FRAMES)?;
            }
            return Ok(());
        }
        let missing = images.len();
        for (camera, image) in images.into_iter().enumerate() {
            let tag = ImageTag { generation: self.generation, frame: self.pushed, camera };
            dataset!(self).encoder.submit(tag, image);
        }
        self.pending.push_back(Pending {
            frame,
            png: vec![None; missing],
            stats: vec![None; missing],
            missing,
            task_index,
            timing,
        });
        self.pushed += 1;
        self.collect(false)?;
        while self.pending.len() > MAX_PENDING_FRAMES {
            self.collect(true)?;
        }
        Ok(())
    }

    /// Files finished images into their frames; writes every complete row group.
    fn collect(&mut self, wait: bool) -> Result<()> {
        let mut blocking = wait;
        loop {
            let done = if blocking {
                blocking = false;
                let next = dataset!(self).encoder.recv();
                if next.is_none() {
                    return Err(RecordError::BadEpisode("the image encoder threads have stopped".into()));
                }
                next
            } else {
                dataset!(self).encoder.try_recv()
            };
            let Some(done) = done else { break };
            if done.tag.generation != self.generation {
                continue; // an abandoned episode's image
            }
            let png = done.png.map_err(|e| RecordError::BadEpisode(format!("frame {}: {e}", done.tag.frame)))?;
            let p = &mut self.pending[done.tag.frame - self.first_pending];
            p.png[done.tag.camera] = Some(png);
            p.stats[done.tag.camera] = Some(done.stat);
            p.missing -= 1;
        }
        while self.complete_front() >= ROW_GROUP_FRAMES {
            self.write_rows(ROW_GROUP_FRAMES)?;
        }
        Ok(())
    }

    fn complete_front(&self) -> usize {
        self.pending.iter().take_while(|p| p.missing == 0).count()
    }

    /// Writes the first `n` pending frames (all complete) as one row group.
    fn write_rows(&mut self, n: usize) -> Result<()> {
        let rows: Vec<Pending> = self.pending.drain(..n).collect();
        for p in &rows {
            for (c, stat) in p.stats.iter().enumerate() {
                if let Some(stat) = stat {
                    let cam = &dataset_ref!(self).spec.cameras[c].0;
                    self.stats.entry(format!("observation.images.{cam}")).or_insert_with(|| Stat::new(3)).merge(stat);
                }
            }
        }
        let first = self.first_pending;
        self.first_pending += n;
        let fps = dataset_ref!(self).spec.fps as f64;
        let mut columns: Vec<ArrayRef> = Vec::new();
        let vectors: [&VectorOf; 4] = [&|f| f.state, &|f| f.action, &|f| f.velocity, &|f| f.effort];
        for get in vectors {
            columns.push(vector(rows.iter().flat_map(|p| get(&p.frame)).collect()));
        }
        let image_columns = if self.videos.is_empty() { dataset_ref!(self).spec.cameras.len() } else { 0 };
        for c in 0..image_columns {
            let (mut bytes, mut paths) = (BinaryBuilder::new(), StringBuilder::new());
            for (k, p) in rows.iter().enumerate() {
                let image = p.png[c].as_deref().unwrap_or_default();
                let ext = if super::jpeg::is_jpeg(image) { "jpg" } else { "png" };
                bytes.append_value(image);
                paths.append_value(format!("frame-{:06}.{ext}", first + k));
            }
            columns.push(Arc::new(StructArray::new(
                image_fields(),
                vec![Arc::new(bytes.finish()) as ArrayRef, Arc::new(paths.finish())],
                None,
            )));
        }
        let frames = first..first + n;
        // Timestamps are exactly frame_index / fps (as float32, as LeRobot stores them).
        columns.push(Arc::new(Float32Array::from(frames.clone().map(|i| (i as f64 / fps) as f32).collect::<Vec<_>>())));
        let global = self.from as i64 + first as i64;
        for values in [
            frames.clone().map(|i| i as i64).collect::<Vec<_>>(),
            vec![self.index as i64; n],
            (global..global + n as i64).collect(),
            rows.iter().map(|p| p.task_index as i64).collect(),
        ] {
            columns.push(Arc::new(Int64Array::from(values)));
        }
        columns.push(Arc::new(BooleanArray::from(rows.iter().map(|p| p.frame.intervention).collect::<Vec<_>>())));
        columns.push(Arc::new(StringArray::from(rows.iter().map(|p| source_name(p.frame.source)).collect::<Vec<_>>())));
        if dataset_ref!(self).spec.advantage {
            let labels: Vec<bool> = rows.iter().map(|p| p.frame.advantage.unwrap_or(false)).collect();
            columns.push(Arc::new(BooleanArray::from(labels)));
        }
        if dataset_ref!(self).spec.camera_timing {
            let n = dataset_ref!(self).spec.cameras.len() as i32;
            let list = |t: DataType, values: ArrayRef| -> ArrayRef {
                Arc::new(FixedSizeListArray::new(Arc::new(Field::new("element", t, true)), n, values, None))
            };
            let seq: Vec<i64> = rows.iter().flat_map(|p| p.timing.iter().map(|t| t.0)).collect();
            let age: Vec<f32> = rows.iter().flat_map(|p| p.timing.iter().map(|t| t.1)).collect();
            columns.push(list(DataType::Int64, Arc::new(Int64Array::from(seq))));
            columns.push(list(DataType::Float32, Arc::new(Float32Array::from(age))));
        }
        let privileged = privileged_len(&dataset_ref!(self).spec);
        if privileged > 0 {
            let values: Vec<f32> = rows.iter().flat_map(|p| p.frame.privileged_object_poses.iter().copied()).collect();
            let field = Arc::new(Field::new("element", DataType::Float32, true));
            columns.push(Arc::new(FixedSizeListArray::new(
                field,
                privileged as i32,
                Arc::new(Float32Array::from(values)),
                None,
            )));
        }
        let batch = RecordBatch::try_new(dataset_ref!(self).schema.clone(), columns)
            .map_err(|e| RecordError::invalid(&self.tmp, e.to_string()))?;
        let parquet = self.parquet.as_mut().ok_or_else(|| RecordError::BadEpisode("episode already closed".into()))?;
        let io = |e: parquet::errors::ParquetError| match e {
            parquet::errors::ParquetError::External(inner) => {
                RecordError::io(&self.tmp, std::io::Error::other(inner.to_string()))
            }
            other => RecordError::invalid(&self.tmp, format!("parquet: {other}")),
        };
        parquet.write(&batch).map_err(io)?;
        parquet.flush().map_err(io)?;
        start_writeback(parquet.inner());
        Ok(())
    }

    /// Waits for the remaining images, completes the data file and hands the episode to
    /// the commit thread, which syncs it, renames it into place and commits it while the
    /// caller records the next one ([`DatasetWriter::flush`] waits for that). `meta.task`
    /// must be the task the episode began with. Returns its episode index. On error
    /// nothing of the episode is visible.
    pub fn finish(mut self, meta: &EpisodeMeta) -> Result<u64> {
        self.complete(meta)
    }

    /// As [`EpisodeWriter::finish`], giving the dataset writer back whatever happened
    /// (an owned episode's writer goes on to the next episode).
    pub fn finish_owned(mut self, meta: &EpisodeMeta) -> (Result<u64>, Option<D>) {
        let done = self.complete(meta);
        self.discard();
        (done, self.dataset.take())
    }

    /// Drops the episode (nothing of it becomes visible) and gives the dataset writer back.
    pub fn abandon(mut self) -> Option<D> {
        self.discard();
        self.dataset.take()
    }

    /// Removes an unfinished episode's temporary file and the tasks it added.
    fn discard(&mut self) {
        if self.task_index == usize::MAX {
            return;
        }
        self.parquet = None;
        let _ = std::fs::remove_file(&self.tmp);
        if let Some(dataset) = self.dataset.as_deref_mut() {
            // Newest first: the table is a stack of the tasks this episode added.
            for (_, t) in self.extra_tasks.iter().rev() {
                dataset.forget_task(*t);
            }
            dataset.forget_task(self.task_index);
        }
        self.task_index = usize::MAX;
    }

    fn complete(&mut self, meta: &EpisodeMeta) -> Result<u64> {
        if self.pushed == 0 {
            return Err(RecordError::BadEpisode("no frames".into()));
        }
        if meta.task != self.task {
            return Err(RecordError::BadEpisode(format!(
                "episode began as task {:?} and ends as {:?}",
                self.task, meta.task
            )));
        }
        while self.complete_front() < self.pending.len() {
            self.collect(true)?;
        }
        while !self.pending.is_empty() {
            self.write_rows(self.pending.len().min(ROW_GROUP_FRAMES))?;
        }
        let parquet = self.parquet.take().ok_or_else(|| RecordError::BadEpisode("episode already closed".into()))?;
        let file = parquet.into_inner().map_err(|e| RecordError::invalid(&self.tmp, format!("parquet: {e}")))?;
        let n = self.pushed as u64;
        let mut stats = std::mem::take(&mut self.stats);
        let fps = dataset_ref!(self).spec.fps as f64;
        let (index, from) = (self.index, self.from);
        let columns: [(&str, &dyn Fn(u64) -> f64); 4] = [
            ("timestamp", &|i| (i as f64 / fps) as f32 as f64),
            ("frame_index", &|i| i as f64),
            ("episode_index", &|_| index as f64),
            ("index", &|i| (from + i) as f64),
        ];
        for (name, value) in columns {
            let mut s = Stat::new(1);
            (0..n).for_each(|i| s.add(&[value(i)]));
            stats.insert(name.to_string(), s);
        }
        stats.insert("task_index".to_string(), std::mem::replace(&mut self.task_stat, Stat::new(1)));
        let record = EpisodeRecord {
            index,
            task: self.task.clone(),
            extra_tasks: self.extra_tasks.iter().map(|(t, _)| t.clone()).collect(),
            length: n,
            from,
            chunk: index / CHUNKS_SIZE,
            file: index % CHUNKS_SIZE,
            stats,
            meta: meta.clone(),
        };
        let mut videos = Vec::with_capacity(self.videos.len());
        for v in &mut self.videos {
            v.finish()?;
            videos.push((v.tmp.clone(), v.path.clone()));
        }
        let (tmp, path) = (self.tmp.clone(), self.path.clone());
        let index = dataset!(self).hand_over(tmp, path, file, record, videos)?;
        self.task_index = usize::MAX; // handed over: Drop leaves the tmp file and tasks alone
        Ok(index)
    }
}

impl<D: DerefMut<Target = DatasetWriter>> Drop for EpisodeWriter<'_, D> {
    fn drop(&mut self) {
        // Unfinished (or failed while finishing): the temporary file must not linger.
        self.discard();
    }
}

impl DatasetWriter {
    /// Starts an episode of `task` (its instruction); frames go to disk as they are
    /// pushed, and the episode becomes visible only when [`EpisodeWriter::finish`] commits.
    pub fn begin_episode(&mut self, task: &str) -> Result<EpisodeWriter<'_>> {
        EpisodeWriter::begin(self, task).map_err(|(e, _)| e)
    }

    /// As [`DatasetWriter::begin_episode`], the episode owning the writer (given back by
    /// [`EpisodeWriter::finish_owned`] and [`EpisodeWriter::abandon`], and with the error
    /// when the episode's files cannot be opened).
    #[allow(clippy::type_complexity)]
    pub fn begin_owned_episode(
        self: Box<Self>,
        task: &str,
    ) -> std::result::Result<EpisodeWriter<'static, Box<DatasetWriter>>, (RecordError, Box<DatasetWriter>)> {
        EpisodeWriter::begin(self, task)
    }

    /// Writes one episode held in memory and waits until it is committed; returns its
    /// episode index. On error nothing of the episode is visible and every earlier
    /// episode is intact.
    pub fn write_episode(&mut self, meta: &EpisodeMeta, frames: &[RecordedFrame]) -> Result<u64> {
        let mut episode = self.begin_episode(&meta.task)?;
        for f in frames {
            episode.push(f.clone())?;
        }
        let index = episode.finish(meta)?;
        self.committer.wait_for(index + 1)?;
        Ok(index)
    }
}
