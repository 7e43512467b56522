//! What the robot process sees: the rig's cameras (opened before the drives are
//! enabled), the images each observation carries to the policy, the camera frames each
//! recorded dataset frame holds, and camera faults. All on the session's worker
//! thread; the control tick never touches a camera.

use std::sync::Arc;
use std::time::Duration;

use cameras::capture::CameraSet;
use cameras::decode::FrameDecoder;
use cameras::{CameraError, CameraFault, CameraHealth, Frame, FrameSlot, PixelFormat, Rig};
use record::CameraImage;
use serde::Serialize;

/// Images by camera name, in the rig's order, as an observation carries them.
pub type NamedImages = Vec<(String, policy_bridge::Image)>;

/// Faults the report lists; later ones are counted.
pub const MAX_LISTED_FAULTS: usize = 100;

/// The cameras of a run.
pub struct RobotCameras {
    rig: Rig,
    slots: Vec<Arc<FrameSlot>>,
    /// Where the log follows each camera: its JPEG frames (the camera's own, or an RGB
    /// camera's encoded branch), else its frames as they come.
    log_slots: Vec<Arc<FrameSlot>>,
    decoders: Vec<FrameDecoder>,
    policy_size: usize,
    _capture: Option<CameraSet>,
    fault: Option<CameraFault>,
    stats: CameraStats,
}

/// What the cameras did in a run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CameraStats {
    /// Each camera's frames, gaps and end.
    pub health: Vec<CameraHealth>,
    /// Faults as they began (the first [`MAX_LISTED_FAULTS`]).
    pub faults: Vec<String>,
    /// Faults beyond those listed.
    pub faults_not_listed: u64,
    /// Observations sent with images.
    pub observations: u64,
    /// Per observation and camera, the age of the frame used at the tick it was taken
    /// for (capture to policy request), ms: p50, p99 and the largest.
    pub observation_age_ms: Option<[f64; 3]>,
    /// Recorded frames with images.
    pub recorded_frames: u64,
    #[serde(skip)]
    ages_ms: Vec<f64>,
}

/// Which frame of each camera a recorded frame or an observation used, and its age.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct FrameUse {
    /// The frame's sequence number.
    pub seq: u64,
    /// Its age at the tick, ms.
    pub age_ms: f64,
}

impl RobotCameras {
    /// Opens every camera of `rig`: each must give a frame of the rig's format and size
    /// within `first_frame`. `policy_size` is the side of the square images the policy
    /// gets (openpi: 224).
    /// Emulated cameras are found through `emulated_dir` (the emulated bus's folder).
    /// With `jpeg_log` (a run that logs to MCAP), RGB cameras also encode their frames
    /// to JPEG in their pipelines, for [`Self::follower`].
    pub fn open(
        rig: Rig,
        policy_size: usize,
        first_frame: Duration,
        emulated_dir: Option<&std::path::Path>,
        jpeg_log: bool,
    ) -> Result<RobotCameras, CameraError> {
        let set = CameraSet::open_with_log(&rig, first_frame, emulated_dir, jpeg_log)?;
        let slots = set.slots.clone();
        let log_slots = set.log_slots.iter().zip(&slots).map(|(l, s)| l.as_ref().unwrap_or(s).clone()).collect();
        Ok(RobotCameras::assemble(rig, slots, log_slots, policy_size, Some(set)))
    }

    /// Cameras whose frames arrive in `slots` from elsewhere (in the rig's order).
    pub fn from_slots(rig: Rig, slots: Vec<Arc<FrameSlot>>, policy_size: usize) -> RobotCameras {
        RobotCameras::assemble(rig, slots.clone(), slots, policy_size, None)
    }

    fn assemble(
        rig: Rig,
        slots: Vec<Arc<FrameSlot>>,
        log_slots: Vec<Arc<FrameSlot>>,
        policy_size: usize,
        set: Option<CameraSet>,
    ) -> RobotCameras {
        let decoders = rig.cameras.iter().map(|c| FrameDecoder::new(&c.name)).collect();
        RobotCameras {
            rig,
            log_slots,
            slots,
            decoders,
            policy_size,
            _capture: set,
            fault: None,
            stats: CameraStats::default(),
        }
    }

    /// The rig.
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    /// The dataset's camera features: name, height, width.
    pub fn dataset_cameras(&self) -> Vec<(String, usize, usize)> {
        self.rig.cameras.iter().map(|c| (c.name.clone(), c.height, c.width)).collect()
    }

    /// The newest frame of every camera if each is usable at `now_ns`
    /// (`CLOCK_MONOTONIC`), or the first camera's fault.
    fn fresh(&self, now_ns: u64) -> Result<Vec<Arc<Frame>>, CameraFault> {
        self.slots.iter().zip(&self.rig.cameras).map(|(slot, spec)| slot.fresh(now_ns, spec.stale_after_ns)).collect()
    }

    /// Checks every camera at `now_ns`; returns a fault when one begins (once per
    /// fault: `None` while it lasts and once every camera is fresh again).
    /// Called for every tick record, so it scans the slots without collecting them.
    pub fn check(&mut self, now_ns: u64) -> Option<CameraFault> {
        let first = self
            .slots
            .iter()
            .zip(&self.rig.cameras)
            .find_map(|(slot, spec)| slot.fresh(now_ns, spec.stale_after_ns).err());
        match first {
            None => {
                self.fault = None;
                None
            }
            Some(f) if self.fault.is_some() => {
                self.fault = Some(f);
                None
            }
            Some(f) => {
                if self.stats.faults.len() < MAX_LISTED_FAULTS {
                    self.stats.faults.push(f.to_string());
                } else {
                    self.stats.faults_not_listed += 1;
                }
                self.fault = Some(f.clone());
                Some(f)
            }
        }
    }

    /// The fault in force, if a camera is not usable.
    pub fn fault(&self) -> Option<&CameraFault> {
        self.fault.as_ref()
    }

    /// The images an observation for the tick at `tick_ns` carries: every camera's
    /// newest frame, decoded and resized with padding to the policy's size; with the
    /// frame each used.
    pub fn policy_images(&mut self, tick_ns: u64) -> Result<(NamedImages, Vec<FrameUse>), String> {
        let frames = self.fresh(cameras::monotonic_ns()).map_err(|f| f.to_string())?;
        let mut images = Vec::with_capacity(frames.len());
        let mut used = Vec::with_capacity(frames.len());
        for ((frame, decoder), spec) in frames.iter().zip(&mut self.decoders).zip(&self.rig.cameras) {
            let rgb = decoder.resized_with_pad(frame, self.policy_size).map_err(|e| e.to_string())?;
            let age_ms = frame.age_ns(tick_ns) as f64 * 1e-6;
            self.stats.ages_ms.push(age_ms);
            used.push(FrameUse { seq: frame.seq, age_ms });
            let image = policy_bridge::Image { height: rgb.height, width: rgb.width, rgb: rgb.rgb };
            images.push((spec.name.clone(), image));
        }
        self.stats.observations += 1;
        Ok((images, used))
    }

    /// The images a dataset frame for the tick at `tick_ns` holds (a camera's JPEG as it
    /// came, RGB otherwise; shared, not copied), with the frame each used.
    pub fn dataset_images(&mut self, tick_ns: u64) -> Result<(Vec<CameraImage>, Vec<FrameUse>), CameraFault> {
        let frames = self.fresh(cameras::monotonic_ns())?;
        let mut images = Vec::with_capacity(frames.len());
        let mut used = Vec::with_capacity(frames.len());
        for f in &frames {
            images.push(match f.format {
                PixelFormat::Jpeg => CameraImage::from_jpeg(f.width, f.height, f.data.clone()),
                PixelFormat::Rgb8 => CameraImage::from_rgb(f.width, f.height, f.data.to_vec()),
            });
            used.push(FrameUse { seq: f.seq, age_ms: f.age_ns(tick_ns) as f64 * 1e-6 });
        }
        self.stats.recorded_frames += 1;
        Ok((images, used))
    }

    /// A follower of every camera's new frames for the MCAP log (as JPEG where the
    /// camera sends JPEG or was opened with a JPEG log).
    pub fn follower(&self) -> FrameFollower {
        FrameFollower { slots: self.log_slots.clone(), last: vec![None; self.log_slots.len()] }
    }

    /// What the cameras did.
    pub fn stats(&self) -> CameraStats {
        let mut s = self.stats.clone();
        s.health = self.slots.iter().map(|slot| slot.health()).collect();
        let mut ages = std::mem::take(&mut s.ages_ms);
        if !ages.is_empty() {
            ages.sort_by(f64::total_cmp);
            let at = |q: f64| ages[((ages.len() - 1) as f64 * q).round() as usize];
            s.observation_age_ms = Some([at(0.5), at(0.99), at(1.0)]);
        }
        s
    }
}

/// Hands out each camera's frames once: the newest of each that it has not handed out
/// before (a reader slower than a camera skips frames; it never waits for one).
pub struct FrameFollower {
    slots: Vec<Arc<FrameSlot>>,
    last: Vec<Option<u64>>,
}

impl FrameFollower {
    /// The new frames since the last call, with their camera's name.
    pub fn new_frames(&mut self) -> Vec<(&str, Arc<Frame>)> {
        let mut out = Vec::new();
        for (slot, last) in self.slots.iter().zip(&mut self.last) {
            if let Some(f) = slot.latest()
                && *last != Some(f.seq)
            {
                *last = Some(f.seq);
                out.push((slot.name(), f));
            }
        }
        out
    }
}
