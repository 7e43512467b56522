//! The emulated station's cameras: the twin's cameras of the rig, rendered at each
//! camera's rate of emulator time and served as MJPEG streams the robot process captures
//! (see `cameras::emulated`).

use std::path::Path;

use cameras::emulated::EmulatedCameraServer;
use sim_twin::Twin;
use sim_twin::render::{Camera, Frame, Renderer};

/// The rig's cameras, rendered and served.
pub struct EmulatedCameras {
    renderer: Renderer,
    cameras: Vec<(Camera, EmulatedCameraServer, u64)>,
    frame: Frame,
    /// Frames rendered and streamed, per camera.
    pub frames: Vec<u64>,
}

impl EmulatedCameras {
    /// Serves every camera of `rig` (ALOHA names: the twin renders them) from `dir`.
    pub fn start(twin: &Twin, rig: &cameras::Rig, dir: &Path) -> anyhow::Result<EmulatedCameras> {
        let mut cameras = Vec::with_capacity(rig.cameras.len());
        for spec in &rig.cameras {
            let camera = Camera::from_spec(spec)?;
            let server = EmulatedCameraServer::start(dir, spec)?;
            cameras.push((camera, server, spec.frame_interval_ns()));
        }
        let frames = vec![0; cameras.len()];
        Ok(EmulatedCameras { renderer: Renderer::new(twin), cameras, frame: Frame::new(1, 1), frames })
    }

    /// Renders and streams each camera whose next frame is due at emulator time `now_ns`.
    pub fn on_step(&mut self, twin: &Twin, now_ns: u64) -> anyhow::Result<()> {
        for (k, (camera, server, interval)) in self.cameras.iter().enumerate() {
            if now_ns < self.frames[k] * interval {
                continue;
            }
            self.renderer.render(twin, camera, &mut self.frame)?;
            server.push(&self.frame.rgb)?;
            self.frames[k] += 1;
        }
        Ok(())
    }
}
