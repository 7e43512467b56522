//! HIL episodes as LeRobot datasets: `firmware-host run` records every tick at 50 Hz
//! (joint state, the action sent, the active source, `intervention` while the operator
//! commands), so an episode keeps both the policy's and the operator's segments.
//! The operator's marks end episodes as LeRobot's HIL flow does: success or failure
//! commits the episode with that outcome, re-record drops it; whatever is left at the
//! end of the run is committed unjudged. Off the real-time thread. Frames stream into
//! the dataset as they come (images encoded on the writer's threads, a row group on disk
//! every second), so an episode's length does not grow the process: the whole episode
//! held in memory grew it by 0.45 MB/s with three small cameras (found by the fault
//! soak).
//!
//! With cameras, every frame holds each camera's newest frame at that tick (a camera's
//! JPEG as it came). A camera fault ends the episode there: what was recorded is
//! committed unjudged with the fault among its events (never as a success), and
//! recording resumes with a new episode once every camera is fresh again.

use std::path::Path;

use control::{TickFlags, TickRecord, TimedEvent};
use record::lerobot::episode_writer::EpisodeWriter;
use record::lerobot::{DatasetSpec, DatasetWriter};
use record::{DataSource, EpisodeEvent, EpisodeMeta, RecordedFrame};

/// The dataset writer between episodes, or the episode being written (which holds it).
enum Writing {
    Idle(Box<DatasetWriter>),
    Episode(Box<EpisodeWriter<'static, Box<DatasetWriter>>>),
    /// After an error that lost the writer (recording has stopped).
    Lost,
}

/// Records the session's episodes.
pub struct HilRecorder {
    writing: Writing,
    task: String,
    events: Vec<EpisodeEvent>,
    started_ns: Option<u64>,
    next_ns: u64,
    /// Episodes committed.
    pub committed: u64,
    /// Episodes the operator dropped (re-record).
    pub dropped: u64,
    /// The first error, if writing failed (recording then stops; nothing recorded is lost).
    pub error: Option<String>,
    session: String,
    source: DataSource,
    cameras: usize,
    /// The scene, reset seed and reset of the episodes (a campaign's trial).
    trial: Option<(String, u64, std::collections::BTreeMap<String, [f64; 3]>)>,
}

impl HilRecorder {
    /// A new dataset at `root` for episodes of `task`, with `cameras` (name, height,
    /// width; empty for none).
    pub fn create(
        root: &Path,
        task: &str,
        cameras: Vec<(String, usize, usize)>,
    ) -> Result<HilRecorder, record::RecordError> {
        let count = cameras.len();
        let spec = DatasetSpec {
            fps: 50,
            robot_type: "aloha".into(),
            cameras,
            video: false,
            advantage: false,
            camera_timing: count > 0,
            // The robot knows no object poses.
            privileged_objects: Vec::new(),
        };
        let session = format!(
            "hil-{}",
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
        );
        Ok(HilRecorder {
            writing: Writing::Idle(Box::new(DatasetWriter::create(root, spec)?)),
            task: task.to_string(),
            events: Vec::new(),
            started_ns: None,
            next_ns: 0,
            committed: 0,
            dropped: 0,
            error: None,
            session,
            source: DataSource::Hil,
            cameras: count,
            trial: None,
        })
    }

    /// Episodes marked as another data source (evaluation runs record `evaluation`).
    pub fn with_source(mut self, source: DataSource) -> HilRecorder {
        self.source = source;
        self
    }

    /// The episodes from the next one on are of `task` (its instruction), on `scene`
    /// with the reset of `seed` (`reset`: per group, `[dx m, dy m, dyaw rad]`): a
    /// campaign's trial. An episode already begun keeps the task it began with.
    pub fn set_trial(
        &mut self,
        task: &str,
        scene: &str,
        seed: u64,
        reset: std::collections::BTreeMap<String, [f64; 3]>,
    ) {
        self.task = task.to_string();
        self.trial = Some((scene.to_string(), seed, reset));
    }

    /// Takes a frame every 20 ms of loop time, with the cameras' newest frames.
    pub fn on_tick(&mut self, r: &TickRecord, cameras: Option<&mut crate::vision::RobotCameras>) {
        if r.time_ns < self.next_ns || self.error.is_some() {
            return;
        }
        self.next_ns = r.time_ns + 20_000_000;
        let images = match cameras {
            Some(c) if self.cameras > 0 => match c.dataset_images(r.time_ns) {
                Ok((images, used)) => images
                    .into_iter()
                    .zip(used)
                    .map(|(i, u)| i.with_timing(record::FrameTiming { seq: u.seq, age_ms: u.age_ms as f32 }))
                    .collect(),
                Err(fault) => {
                    self.camera_fault(r.time_ns, &fault.to_string());
                    return;
                }
            },
            _ => Vec::new(),
        };
        let f32s = |v: &control::JointVector| v.0.map(|x| x as f32);
        let frame = RecordedFrame {
            state: f32s(&r.state.position),
            velocity: f32s(&r.state.velocity),
            effort: f32s(&r.state.effort),
            action: f32s(&r.command.position),
            source: r.source,
            intervention: r.flags.contains(TickFlags::INTERVENTION),
            recovery: r.flags.contains(TickFlags::RECOVERY),
            limited: r.flags.contains(TickFlags::LIMITED),
            advantage: None,
            images,
            privileged_object_poses: Vec::new(),
        };
        if let Writing::Idle(_) = self.writing {
            let Writing::Idle(writer) = std::mem::replace(&mut self.writing, Writing::Lost) else { return };
            self.writing = match writer.begin_owned_episode(&self.task) {
                Ok(episode) => Writing::Episode(Box::new(episode)),
                Err((e, writer)) => {
                    self.error = Some(e.to_string());
                    Writing::Idle(writer)
                }
            };
        }
        let Writing::Episode(episode) = &mut self.writing else { return };
        self.started_ns.get_or_insert(r.time_ns);
        if let Err(e) = episode.push(frame) {
            self.error = Some(e.to_string());
            self.abandon();
        }
    }

    /// Frames of the episode being recorded.
    pub fn frames(&self) -> usize {
        match &self.writing {
            Writing::Episode(e) => e.frames(),
            _ => 0,
        }
    }

    /// Drops the episode being written (its files go; the writer stays for the next).
    fn abandon(&mut self) {
        if let Writing::Episode(_) = self.writing {
            let Writing::Episode(episode) = std::mem::replace(&mut self.writing, Writing::Lost) else { return };
            if let Some(writer) = episode.abandon() {
                self.writing = Writing::Idle(writer);
            }
        }
    }

    /// A camera failed at `time_ns`: the episode so far is committed unjudged with the
    /// fault among its events (nothing recorded is lost, nothing counts as a success).
    pub fn camera_fault(&mut self, time_ns: u64, what: &str) {
        if self.frames() == 0 {
            return;
        }
        let time_s = time_ns.saturating_sub(self.started_ns.unwrap_or(time_ns)) as f64 * 1e-9;
        self.events.push(EpisodeEvent { time_s, kind: record::EpisodeEventKind::Fault, reason: what.to_string() });
        self.end_episode(Some(None), what);
    }

    /// Keeps the loop events an episode records (takeovers, gates, outcome).
    pub fn on_event(&mut self, e: &TimedEvent) {
        if let Some(ev) = EpisodeEvent::from_loop(e, self.started_ns.unwrap_or(e.time_ns)) {
            self.events.push(ev);
        }
    }

    /// Forgets the frames since the last episode ended without counting a drop (the
    /// operator resetting the scene between evaluation trials).
    pub fn discard(&mut self) {
        self.abandon();
        self.events.clear();
        self.started_ns = None;
    }

    /// Ends the current episode: `Some(outcome)` commits it, `None` drops it (re-record).
    pub fn end_episode(&mut self, outcome: Option<Option<bool>>, why: &str) {
        let frames = self.frames();
        let mut events = std::mem::take(&mut self.events);
        let start = self.started_ns.take();
        let Some(success) = outcome else {
            self.abandon();
            self.dropped += 1;
            return;
        };
        if frames == 0 || self.error.is_some() {
            self.abandon();
            return;
        }
        events.push(EpisodeEvent {
            time_s: frames as f64 * 0.02,
            kind: record::EpisodeEventKind::Outcome,
            reason: why.to_string(),
        });
        let meta = EpisodeMeta {
            task: self.task.clone(),
            scene: self.trial.as_ref().map_or_else(|| "robot".into(), |t| t.0.clone()),
            config_id: String::new(),
            seed: self.trial.as_ref().map_or(0, |t| t.1),
            round: 0,
            data_source: self.source,
            success,
            episode_id: format!("{}-{}-{}", self.session, self.committed, start.unwrap_or(0)),
            reset: self.trial.as_ref().map(|t| t.2.clone()).unwrap_or_default(),
            events,
        };
        let Writing::Episode(episode) = std::mem::replace(&mut self.writing, Writing::Lost) else { return };
        let (done, writer) = episode.finish_owned(&meta);
        // Committed means on disk: wait for the commit thread (off the real-time thread).
        let done = done.and_then(|_| writer.as_ref().map_or(Ok(()), |w| w.flush()));
        match done {
            Ok(()) => self.committed += 1,
            Err(e) => self.error = Some(e.to_string()),
        }
        if let Some(writer) = writer {
            self.writing = Writing::Idle(writer);
        }
    }
}
