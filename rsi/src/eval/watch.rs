//! `embodirsi eval --live` and `rsi --live`: one episode at a time on the live view
//! (an evaluation's trial, a monitored rollout with its corrections), in real time. The
//! first worker to start an episode while none is watched takes the view, publishes its
//! episode (the arms, the objects, `cam_high` while a client watches it, the status with
//! the trial) and paces it to the wall clock so that a person can follow it; the other
//! workers run as fast as they do without the view. Lockstep keeps the episodes
//! bit-identical either way: pacing only waits between steps.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use record::log_messages::SessionStatus;
use sim_twin::render::{Camera, Renderer};
use sim_twin::{Station, Twin};

use crate::cameras::{png_bytes, render};

/// The view and whether an episode holds it.
pub struct Watch {
    view: live::LiveView,
    busy: AtomicBool,
    /// How long the first episode waits for a client to subscribe (once).
    wait: Duration,
    waited: std::sync::Once,
}

impl std::fmt::Debug for Watch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Watch").field("port", &self.view.port()).finish()
    }
}

impl Watch {
    /// Starts the live view on `bind` for `station`'s arms; the first episode shown waits
    /// up to `wait` for a client to subscribe (`--live-wait`: time to open Foxglove).
    pub fn start(bind: std::net::SocketAddr, station: &Station, wait: Duration) -> Result<Watch> {
        let view = live::LiveView::start(bind, 50.0, Some(station.clone()))?;
        eprintln!(
            "live view: ws://{}:{} (Foxglove: Open connection, Foxglove WebSocket; one episode at a time, in real time)",
            bind.ip(),
            view.port()
        );
        Ok(Watch { view, busy: AtomicBool::new(false), wait, waited: std::sync::Once::new() })
    }

    /// The view for the episode `trial` (`S1-2 #3`), unless another episode has it.
    pub fn claim(&self, trial: String) -> Option<Watched<'_>> {
        self.busy.compare_exchange(false, true, Ordering::AcqRel, Ordering::Acquire).ok()?;
        self.waited.call_once(|| {
            if !self.wait.is_zero() && !self.view.wait_for_client(self.wait) {
                eprintln!("live view: no client after {:.0} s; the episodes go on", self.wait.as_secs_f64());
            }
        });
        Some(Watched {
            watch: self,
            trial,
            renderer: None,
            cam: Camera::default_rig(320, 240)[0],
            started: Instant::now(),
        })
    }

    /// The port the view listens on.
    pub fn port(&self) -> u16 {
        self.view.port()
    }

    /// What the view did.
    pub fn stats(&self) -> live::LiveStats {
        self.view.stats()
    }
}

/// An episode on the view; dropping it frees the view for the next.
pub struct Watched<'a> {
    watch: &'a Watch,
    trial: String,
    renderer: Option<Renderer>,
    cam: Camera,
    started: Instant,
}

impl Watched<'_> {
    /// After 50 Hz step `step` under `source` (`policy`, `recovery`): the arms and
    /// objects, the camera every third step while watched, the status every 25th; then
    /// waits until the wall clock catches up.
    pub fn observe(&mut self, step: u64, twin: &Twin, source: &str) {
        let time_ns = step * control::POLICY_STEP_NS;
        let view = &self.watch.view;
        view.arms(time_ns, &twin.measured_state().position);
        view.objects(time_ns, twin.named_object_poses());
        if step.is_multiple_of(3) && view.wants_image(self.cam.name.as_str()) {
            let renderer = self.renderer.get_or_insert_with(|| Renderer::new(twin));
            // A frame that fails to render is left out: the view never stops the episode.
            if let Ok(png) = render(twin, renderer, &self.cam).and_then(|f| png_bytes(&f)) {
                view.image(self.cam.name.as_str(), time_ns, "png", &png);
            }
        }
        if step.is_multiple_of(25) {
            view.status(SessionStatus {
                time_ns,
                source: source.into(),
                tick: step,
                elapsed_s: time_ns as f64 * 1e-9,
                faults: "none".into(),
                trial: self.trial.clone(),
                ..Default::default()
            });
        }
        let ahead = Duration::from_nanos(time_ns).saturating_sub(self.started.elapsed());
        if ahead > Duration::from_millis(2) {
            std::thread::sleep(ahead);
        }
    }
}

impl Drop for Watched<'_> {
    fn drop(&mut self) {
        self.watch.busy.store(false, Ordering::Release);
    }
}

/// Runs `f` with the view for `trial` when `watch` is given and free: `f` gets the
/// observer to hand to [`super::rollout::rollout_observed`], or none.
pub fn with_view<T>(
    watch: Option<&Watch>,
    trial: impl FnOnce() -> String,
    f: impl FnOnce(Option<&mut dyn FnMut(u64, &Twin)>) -> T,
) -> T {
    match watch.and_then(|w| w.claim(trial())) {
        Some(mut watched) => f(Some(&mut |step, twin| watched.observe(step, twin, "policy"))),
        None => f(None),
    }
}
