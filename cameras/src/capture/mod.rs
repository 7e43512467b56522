//! Capture threads: one per camera, each storing the newest frame into its
//! [`FrameSlot`](crate::slot::FrameSlot).

#[cfg(feature = "gstreamer")]
pub mod gst;

use std::sync::Arc;
use std::time::Duration;

use crate::error::CameraError;
use crate::rig::Rig;
use crate::slot::FrameSlot;

/// A rig's cameras, capturing until dropped; `slots` are in the rig's order.
pub struct CameraSet {
    /// Each camera's newest frame, in the rig's order.
    pub slots: Vec<Arc<FrameSlot>>,
    /// Each camera's newest frame as JPEG for logs: a JPEG camera's own slot, an RGB
    /// camera's encoded branch when opened with a JPEG log (else none).
    pub log_slots: Vec<Option<Arc<FrameSlot>>>,
    #[cfg(feature = "gstreamer")]
    _cameras: Vec<gst::GstCamera>,
}

impl CameraSet {
    /// Opens every camera of `rig` (each must give its first frame within
    /// `first_frame`), so a camera that is missing or offers another format or size is
    /// an error before anything else starts. Emulated cameras are found through
    /// `emulated_dir` (the emulator's folder; see [`crate::emulated`]).
    pub fn open(
        rig: &Rig,
        first_frame: Duration,
        emulated_dir: Option<&std::path::Path>,
    ) -> Result<CameraSet, CameraError> {
        Self::open_with_log(rig, first_frame, emulated_dir, false)
    }

    /// As [`Self::open`]; with `jpeg_log`, RGB cameras also encode their frames to JPEG
    /// (in the pipeline) for [`Self::log_slots`].
    pub fn open_with_log(
        rig: &Rig,
        first_frame: Duration,
        emulated_dir: Option<&std::path::Path>,
        jpeg_log: bool,
    ) -> Result<CameraSet, CameraError> {
        #[cfg(feature = "gstreamer")]
        {
            let mut cameras = Vec::with_capacity(rig.cameras.len());
            for (i, spec) in rig.cameras.iter().enumerate() {
                cameras.push(gst::GstCamera::open(i, spec, first_frame, emulated_dir, jpeg_log)?);
            }
            let slots = cameras.iter().map(|c| c.slot().clone()).collect();
            let log_slots = cameras.iter().map(|c| c.log_slot().cloned()).collect();
            Ok(CameraSet { slots, log_slots, _cameras: cameras })
        }
        #[cfg(not(feature = "gstreamer"))]
        {
            let _ = (first_frame, emulated_dir, jpeg_log);
            Err(CameraError::Open {
                camera: rig.cameras.first().map_or_else(String::new, |c| c.name.clone()),
                message: "built without the `gstreamer` feature: no capture backend".into(),
            })
        }
    }
}
