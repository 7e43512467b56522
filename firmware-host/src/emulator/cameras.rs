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
    /// Frames due, per camera (streamed, or withheld while the camera is silent).
    pub frames: Vec<u64>,
    /// Frames withheld while the camera was silent, per camera.
    pub withheld: Vec<u64>,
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
        let (frames, withheld) = (vec![0; cameras.len()], vec![0; cameras.len()]);
        Ok(EmulatedCameras { renderer: Renderer::new(twin), cameras, frame: Frame::new(1, 1), frames, withheld })
    }

    /// Renders and streams each camera whose next frame is due at emulator time `now_ns`;
    /// the cameras in the `silent` mask (bit k: camera k) skip their frames (a camera lost).
    pub fn on_step(&mut self, twin: &Twin, now_ns: u64, silent: u32) -> anyhow::Result<()> {
        for (k, (camera, server, interval)) in self.cameras.iter().enumerate() {
            if now_ns < self.frames[k] * interval {
                continue;
            }
            self.frames[k] += 1;
            if silent & (1 << k.min(31)) != 0 {
                self.withheld[k] += 1;
                continue;
            }
            self.renderer.render(twin, camera, &mut self.frame)?;
            server.push(&self.frame.rgb)?;
        }
        Ok(())
    }
}
