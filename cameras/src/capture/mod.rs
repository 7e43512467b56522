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
        #[cfg(feature = "gstreamer")]
        {
            let mut cameras = Vec::with_capacity(rig.cameras.len());
            for (i, spec) in rig.cameras.iter().enumerate() {
                cameras.push(gst::GstCamera::open(i, spec, first_frame, emulated_dir)?);
            }
            Ok(CameraSet { slots: cameras.iter().map(|c| c.slot().clone()).collect(), _cameras: cameras })
        }
        #[cfg(not(feature = "gstreamer"))]
        {
            let _ = (first_frame, emulated_dir);
            Err(CameraError::Open {
                camera: rig.cameras.first().map_or_else(String::new, |c| c.name.clone()),
                message: "built without the `gstreamer` feature: no capture backend".into(),
            })
        }
    }
}
