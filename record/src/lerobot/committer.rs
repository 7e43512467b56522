//! The commit thread: makes finished episodes durable and visible, in order, while the
//! writer thread goes on with the next episode.
//!
//! Syncing a data file of a long camera episode takes from tenths of a second to seconds
//! on an ordinary disk; done on the writer thread, that stall would drop frames of the
//! next episode. Here each finished episode's data file is synced, renamed into place,
//! the metadata files are rewritten and `meta/info.json` is renamed last (the commit).
//! If a commit fails, every later episode is refused too (their data files already carry
//! the episode indices that would follow), and the error is reported on the next call.

use std::fs::File;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;

use crossbeam_channel::Sender;

use super::info::Info;
use super::meta_files::EpisodeRecord;
use super::meta_files::{write_episodes_file, write_stats_file, write_tasks_file};
use crate::durable::write_atomic;
use crate::error::{RecordError, Result};

/// One finished episode, its data file complete but not yet synced.
pub(crate) struct CommitJob {
    pub tmp: PathBuf,
    pub path: PathBuf,
    pub file: File,
    pub record: EpisodeRecord,
    /// The task table as of this episode.
    pub tasks: Vec<String>,
    /// Finished videos of this episode (temporary, final path), renamed before the data file.
    pub videos: Vec<(PathBuf, PathBuf)>,
}

#[derive(Default)]
struct Progress {
    committed: u64,
    failure: Option<String>,
}

/// Handle to the commit thread.
pub(crate) struct Committer {
    jobs: Option<Sender<CommitJob>>,
    progress: Arc<(Mutex<Progress>, Condvar)>,
    thread: Option<JoinHandle<()>>,
}

struct State {
    root: PathBuf,
    info: Info,
    episodes: Vec<EpisodeRecord>,
    video_keys: Vec<String>,
}

impl State {
    fn commit(&mut self, job: CommitJob) -> Result<()> {
        for (tmp, path) in &job.videos {
            let f = File::open(tmp).map_err(|e| RecordError::io(tmp, e))?;
            f.sync_all().map_err(|e| RecordError::io(tmp, e))?;
            std::fs::rename(tmp, path).map_err(|e| RecordError::io(path, e))?;
            // The rename is durable only once the folder's entry is.
            crate::durable::sync_parent(path)?;
        }
        job.file.sync_all().map_err(|e| RecordError::io(&job.tmp, e))?;
        drop(job.file);
        std::fs::rename(&job.tmp, &job.path).map_err(|e| RecordError::io(&job.path, e))?;
        crate::durable::sync_parent(&job.path)?;
        self.episodes.push(job.record);
        let written = (|| {
            write_episodes_file(&self.root, &self.episodes, &self.video_keys, self.info.fps)?;
            write_tasks_file(&self.root, &job.tasks)?;
            write_stats_file(&self.root, &self.episodes)?;
            let mut info = self.info.clone();
            let last = self.episodes.last().map_or((0, 0), |e| (e.index + 1, e.from + e.length));
            info.total_episodes = last.0;
            info.total_frames = last.1;
            info.total_tasks = job.tasks.len() as u64;
            info.splits.insert("train".into(), format!("0:{}", last.0));
            let path = self.root.join("meta/info.json");
            let text = serde_json::to_string_pretty(&info).map_err(|e| RecordError::invalid(&path, e.to_string()))?;
            write_atomic(&path, text.as_bytes())?;
            self.info = info;
            Ok(())
        })();
        if written.is_err() {
            // Keep memory in step with disk: the episode is not committed, and its data
            // file, which nothing references, goes.
            self.episodes.pop();
            let _ = std::fs::remove_file(&job.path);
        }
        written
    }
}

impl Committer {
    /// Starts the thread for the dataset at `root`, whose `info.json` says `info`.
    pub fn start(root: PathBuf, info: Info, video_keys: Vec<String>) -> std::io::Result<Committer> {
        let (jobs, rx) = crossbeam_channel::unbounded::<CommitJob>();
        let progress = Arc::new((Mutex::new(Progress::default()), Condvar::new()));
        let shared = progress.clone();
        let mut state = State { root, info, episodes: Vec::new(), video_keys };
        let thread = std::thread::Builder::new().name("dataset-commit".into()).spawn(move || {
            for job in rx {
                let refused = shared.0.lock().map(|p| p.failure.is_some()).unwrap_or(true);
                let outcome = if refused {
                    let _ = std::fs::remove_file(&job.tmp);
                    Ok(())
                } else {
                    let tmp = job.tmp.clone();
                    let videos = job.videos.clone();
                    let index = job.record.index;
                    state.commit(job).map_err(|e| {
                        let _ = std::fs::remove_file(&tmp);
                        for (t, p) in &videos {
                            let _ = std::fs::remove_file(t);
                            let _ = std::fs::remove_file(p);
                        }
                        format!("episode {index} was not committed: {e}")
                    })
                };
                let (lock, changed) = &*shared;
                if let Ok(mut p) = lock.lock() {
                    match outcome {
                        Ok(()) if !refused => p.committed = state.info.total_episodes,
                        Ok(()) => {}
                        Err(message) => p.failure = Some(message),
                    }
                }
                changed.notify_all();
            }
        })?;
        Ok(Committer { jobs: Some(jobs), progress, thread: Some(thread) })
    }

    fn failure(&self) -> Option<RecordError> {
        let p = self.progress.0.lock().ok()?;
        p.failure.as_ref().map(|m| RecordError::BadEpisode(format!("{m}; later episodes are refused")))
    }

    /// Hands a finished episode over; fails if an earlier commit failed.
    pub fn submit(&self, job: CommitJob) -> Result<()> {
        if let Some(e) = self.failure() {
            let _ = std::fs::remove_file(&job.tmp);
            job.videos.iter().for_each(|(t, _)| drop(std::fs::remove_file(t)));
            return Err(e);
        }
        match &self.jobs {
            Some(jobs) => jobs.send(job).map_err(|_| RecordError::BadEpisode("the commit thread has stopped".into())),
            None => Err(RecordError::BadEpisode("the commit thread has stopped".into())),
        }
    }

    /// Episodes committed (visible on disk) so far.
    pub fn committed(&self) -> u64 {
        self.progress.0.lock().map_or(0, |p| p.committed)
    }

    /// Waits until `episodes` episodes are committed, or fails with the commit error.
    pub fn wait_for(&self, episodes: u64) -> Result<()> {
        let (lock, changed) = &*self.progress;
        let mut p = lock.lock().map_err(|_| RecordError::BadEpisode("the commit thread panicked".into()))?;
        loop {
            if p.committed >= episodes {
                return Ok(());
            }
            if let Some(m) = &p.failure {
                return Err(RecordError::BadEpisode(m.clone()));
            }
            if self.thread.as_ref().is_none_or(|t| t.is_finished()) {
                return Err(RecordError::BadEpisode("the commit thread has stopped".into()));
            }
            p = changed
                .wait_timeout(p, std::time::Duration::from_millis(100))
                .map_err(|_| RecordError::BadEpisode("the commit thread panicked".into()))?
                .0;
        }
    }
}

impl Drop for Committer {
    /// Commits everything handed over before the writer goes away.
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
