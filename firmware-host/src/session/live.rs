//! The session's live view ([`::live::LiveView`], `[live]` in the run config): the worker
//! hands it every tick record (decimated there), every loop event, each camera's new
//! frames a client watches, and the session's status a few times a second. Nothing here
//! waits on a client.

use control::{FaultSet, TickRecord, TimedEvent};
use record::log_messages::SessionStatus;

/// The live view and what the worker keeps for it.
pub struct LiveFeed {
    view: ::live::LiveView,
    frames: Option<crate::vision::FrameFollower>,
    status_every_ns: u64,
    next_status_ns: u64,
    first_ns: Option<u64>,
}

/// What the status says about the run's trials and recording.
pub struct Progress {
    /// The trial, when there are trials (a campaign's or an evaluation's).
    pub trial: String,
    /// What to set up for the next trial (a campaign's announcement).
    pub setup: String,
    /// Episodes committed.
    pub episodes: u64,
    /// The operator's latest mark or command.
    pub last_mark: String,
}

impl LiveFeed {
    /// A feed into `view`, with the cameras' frames from `frames`, status at `status_hz`.
    pub fn new(view: ::live::LiveView, frames: Option<crate::vision::FrameFollower>, status_hz: f64) -> LiveFeed {
        LiveFeed { view, frames, status_every_ns: (1e9 / status_hz.max(0.1)) as u64, next_status_ns: 0, first_ns: None }
    }

    /// One tick record: joint states, new camera frames, and the status when due.
    pub(super) fn on_record(&mut self, r: &TickRecord, faults: FaultSet, progress: impl FnOnce() -> Progress) {
        self.view.tick(r);
        if let Some(follower) = self.frames.as_mut() {
            for (camera, f) in follower.new_frames() {
                if f.format == cameras::PixelFormat::Jpeg && self.view.wants_image(camera) {
                    self.view.image(camera, f.taken_ns(), "jpeg", &f.data);
                }
            }
        }
        let first = *self.first_ns.get_or_insert(r.time_ns);
        if r.time_ns < self.next_status_ns {
            return;
        }
        self.next_status_ns = r.time_ns + self.status_every_ns;
        let p = progress();
        self.view.status(SessionStatus {
            time_ns: r.time_ns,
            source: record::episode::source_name(r.source).into(),
            tick: r.tick,
            elapsed_s: (r.time_ns - first) as f64 * 1e-9,
            faults: faults.to_string(),
            trial: p.trial,
            setup: p.setup,
            episode: p.episodes,
            last_mark: p.last_mark,
            records_dropped: r.records_dropped,
            live_dropped: 0,
        });
    }

    /// One loop event.
    pub(super) fn on_event(&self, e: &TimedEvent) {
        self.view.event(e);
    }

    /// What the live view did.
    pub fn stats(&self) -> ::live::LiveStats {
        self.view.stats()
    }
}
