//! The emulator's cameras: `firmware-host emulate` renders the twin's cameras and serves
//! each as an MJPEG stream on loopback TCP (multipart JPEG, as an IP camera streams:
//! GStreamer's `appsrc ! jpegenc ! multipartmux ! tcpserversink`), announcing its port
//! in `<emulated_dir>/camera-<name>.port`. The robot process opens a rig camera with
//! `emulated = true` through the same capture path as any other
//! (`tcpclientsrc ! multipartdemux` into the appsink), so an emulation test exercises
//! capture, staleness, JPEG decode and recording as on the robot.

use std::path::{Path, PathBuf};

use gstreamer as gst;
use gstreamer::prelude::*;
use gstreamer_app as gst_app;

use crate::error::CameraError;
use crate::rig::CameraSpec;

/// Where the emulator announces camera `name`'s port.
pub fn port_file(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("camera-{name}.port"))
}

/// The capture pipeline of an emulated camera served from `dir` (its port read now).
pub(crate) fn client_pipeline(dir: &Path, spec: &CameraSpec) -> Result<String, CameraError> {
    let file = port_file(dir, &spec.name);
    let text = std::fs::read_to_string(&file).map_err(|e| CameraError::Open {
        camera: spec.name.clone(),
        message: format!(
            "no emulator serves it ({}: {e}); is `firmware-host emulate` running with this rig in [cameras]?",
            file.display()
        ),
    })?;
    let port: u16 = text.trim().parse().map_err(|_| CameraError::Open {
        camera: spec.name.clone(),
        message: format!("{}: {text:?} is not a port", file.display()),
    })?;
    Ok(format!("tcpclientsrc host=127.0.0.1 port={port} ! multipartdemux"))
}

/// One emulated camera's stream, until dropped.
pub struct EmulatedCameraServer {
    pipeline: gst::Pipeline,
    src: gst_app::AppSrc,
    width: usize,
    height: usize,
    name: String,
    port_file: PathBuf,
    /// The loopback TCP port it serves on.
    pub port: u16,
}

impl EmulatedCameraServer {
    /// Starts serving camera `spec` (frames pushed with [`Self::push`]) and announces its
    /// port in `dir`.
    pub fn start(dir: &Path, spec: &CameraSpec) -> Result<EmulatedCameraServer, CameraError> {
        let fail = |message: String| CameraError::Open { camera: spec.name.clone(), message };
        gst::init().map_err(|e| fail(format!("GStreamer: {e}")))?;
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| fail(format!("no loopback port: {e}")))?
            .port();
        let description = format!(
            "appsrc name=src is-live=true format=time do-timestamp=true \
             caps=video/x-raw,format=RGB,width={w},height={h},framerate={fps}/1 \
             ! videoconvert ! jpegenc quality=90 ! multipartmux ! tcpserversink host=127.0.0.1 port={port}",
            w = spec.width,
            h = spec.height,
            fps = spec.fps
        );
        let pipeline = gst::parse::launch(&description)
            .map_err(|e| fail(format!("`{description}`: {e}")))?
            .downcast::<gst::Pipeline>()
            .map_err(|_| fail("not a pipeline".into()))?;
        let src = pipeline
            .by_name("src")
            .and_then(|e| e.downcast::<gst_app::AppSrc>().ok())
            .ok_or_else(|| fail("no appsrc".into()))?;
        // A slow encoder drops frames rather than the emulator waiting for it.
        src.set_block(false);
        src.set_max_bytes((spec.width * spec.height * 3 * 2) as u64);
        pipeline.set_state(gst::State::Playing).map_err(|_| fail("the stream would not start".into()))?;
        let file = port_file(dir, &spec.name);
        let tmp = file.with_extension("port.tmp");
        std::fs::write(&tmp, format!("{port}\n"))
            .and_then(|_| std::fs::rename(&tmp, &file))
            .map_err(|e| fail(format!("announcing the port in {}: {e}", file.display())))?;
        Ok(EmulatedCameraServer {
            pipeline,
            src,
            width: spec.width,
            height: spec.height,
            name: spec.name.clone(),
            port_file: file,
            port,
        })
    }

    /// Streams one RGB frame (row-major, `width * height * 3` bytes), stamped now.
    pub fn push(&self, rgb: &[u8]) -> Result<(), CameraError> {
        if rgb.len() != self.width * self.height * 3 {
            return Err(CameraError::Open {
                camera: self.name.clone(),
                message: format!("a frame of {} bytes for {}x{} RGB", rgb.len(), self.width, self.height),
            });
        }
        let buffer = gst::Buffer::from_slice(rgb.to_vec());
        // A full queue (no client keeps up) drops the frame; the stream goes on.
        let _ = self.src.push_buffer(buffer);
        Ok(())
    }
}

impl Drop for EmulatedCameraServer {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.port_file);
        let _ = self.pipeline.set_state(gst::State::Null);
    }
}
