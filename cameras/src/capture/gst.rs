//! Capture through GStreamer: `v4l2src` for a V4L2 device (UVC webcams, the colour
//! streams of Orbbec and RealSense cameras), any `gst-launch-1.0` pipeline otherwise,
//! into an `appsink` whose streaming thread is the camera's capture thread.
//!
//! MJPEG frames are kept as the camera encoded them (decoded only where RGB is needed:
//! the policy's input), YUYV is converted to RGB in the pipeline. The sink keeps at most
//! two buffers and drops the oldest, so a slow reader never backs up the camera; the
//! frames it drops show as gaps in the sequence numbers. An RGB camera whose frames are
//! also logged gets a second branch that encodes them to JPEG in the pipeline (GStreamer's
//! `jpegenc` on its own queue thread) into a log slot: MCAP holds compressed images, and
//! no thread of ours encodes.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gstreamer as gst;
use gstreamer::prelude::*;
use gstreamer_app as gst_app;

use crate::error::CameraError;
use crate::frame::{Frame, PixelFormat, monotonic_ns};
use crate::rig::{CameraSpec, DeviceFormat, SourceSpec};
use crate::slot::FrameSlot;

/// The sink's name in the pipeline.
const SINK: &str = "embodirsi_sink";
/// The JPEG log branch's sink (RGB cameras whose frames are logged).
const LOG_SINK: &str = "embodirsi_log";
/// Largest frame accepted from a source, bytes (a 4096 x 4096 RGB image).
const MAX_FRAME_BYTES: usize = 4096 * 4096 * 3;

/// One camera capturing into its slot until dropped.
pub struct GstCamera {
    pipeline: gst::Pipeline,
    slot: Arc<FrameSlot>,
    /// The JPEG frames of an RGB camera, for logs.
    log_slot: Option<Arc<FrameSlot>>,
    /// What its frames are.
    format: PixelFormat,
    stop: Arc<AtomicBool>,
    watcher: Option<JoinHandle<()>>,
    device: bool,
}

/// The pipeline `gst-launch-1.0` would run for `spec` (the sink included), for logs and
/// for a person reproducing a problem by hand.
/// An emulated camera's stream is found through `emulated_dir` (see [`crate::emulated`]).
/// With `jpeg_log`, an RGB camera's frames also go, JPEG-encoded, to a second sink.
pub fn pipeline_description(
    spec: &CameraSpec,
    emulated_dir: Option<&std::path::Path>,
    jpeg_log: bool,
) -> Result<(String, PixelFormat), CameraError> {
    let (w, h, fps) = (spec.width, spec.height, spec.fps);
    let (source, format) = match &spec.source {
        SourceSpec::Device { path, format } => {
            let device = path.display().to_string();
            if device.contains(['"', '!', '\n']) {
                return Err(CameraError::Open {
                    camera: spec.name.clone(),
                    message: format!("device path {device:?}"),
                });
            }
            match format {
                DeviceFormat::Mjpeg => (
                    format!("v4l2src device=\"{device}\" ! image/jpeg,width={w},height={h},framerate={fps}/1"),
                    PixelFormat::Jpeg,
                ),
                DeviceFormat::Yuyv => (
                    format!(
                        "v4l2src device=\"{device}\" ! video/x-raw,format=YUY2,width={w},height={h},framerate={fps}/1 \
                         ! videoconvert ! video/x-raw,format=RGB"
                    ),
                    PixelFormat::Rgb8,
                ),
            }
        }
        SourceSpec::Pipeline { description, format } => (description.clone(), *format),
        SourceSpec::Emulated => match emulated_dir {
            Some(dir) => (crate::emulated::client_pipeline(dir, spec)?, PixelFormat::Jpeg),
            None => {
                return Err(CameraError::Open {
                    camera: spec.name.clone(),
                    message: "an emulated camera needs the emulator's folder (the run's bus.emulated_dir)".into(),
                });
            }
        },
    };
    let sink = if jpeg_log && format == PixelFormat::Rgb8 {
        // Leaky queues: a slow encoder drops log frames, never the policy's.
        format!(
            "tee name=embodirsi_tee ! queue max-size-buffers=2 leaky=downstream ! appsink name={SINK} \
             embodirsi_tee. ! queue max-size-buffers=2 leaky=downstream ! videoconvert ! jpegenc quality=85 \
             ! appsink name={LOG_SINK}"
        )
    } else {
        format!("appsink name={SINK}")
    };
    Ok((format!("{source} ! {sink}"), format))
}

impl GstCamera {
    /// Opens camera `index` of a rig and waits up to `first_frame` for its first frame,
    /// checking that it has the rig's format and size. On failure the error names the
    /// camera, what went wrong and, where the source says, what it offers. Emulated
    /// cameras are found through `emulated_dir`.
    /// With `jpeg_log`, an RGB camera also fills [`Self::log_slot`] with its frames as
    /// JPEG.
    pub fn open(
        index: usize,
        spec: &CameraSpec,
        first_frame: Duration,
        emulated_dir: Option<&std::path::Path>,
        jpeg_log: bool,
    ) -> Result<GstCamera, CameraError> {
        let fail = |message: String| CameraError::Open { camera: spec.name.clone(), message };
        gst::init().map_err(|e| fail(format!("GStreamer: {e}")))?;
        let (description, format) = pipeline_description(spec, emulated_dir, jpeg_log)?;
        let pipeline = gst::parse::launch(&description)
            .map_err(|e| fail(format!("pipeline `{description}`: {e}")))?
            .downcast::<gst::Pipeline>()
            .map_err(|_| fail(format!("`{description}` is not a pipeline")))?;
        let sink = pipeline
            .by_name(SINK)
            .and_then(|e| e.downcast::<gst_app::AppSink>().ok())
            .ok_or_else(|| fail("the pipeline has no appsink".into()))?;
        // JPEG streams without a parser (multipart, RTP, files) carry no size in their
        // caps: each frame's header is checked instead (see `frame_callbacks`).
        let caps = match format {
            PixelFormat::Jpeg => gst::Caps::builder("image/jpeg").build(),
            PixelFormat::Rgb8 => gst::Caps::builder("video/x-raw")
                .field("format", "RGB")
                .field("width", spec.width as i32)
                .field("height", spec.height as i32)
                .build(),
        };
        sink.set_caps(Some(&caps));
        sink.set_max_buffers(2);
        sink.set_drop(true);
        sink.set_property("sync", false);
        let slot = FrameSlot::new(&spec.name);
        sink.set_callbacks(frame_callbacks(index, spec, format, slot.clone(), &pipeline));
        let log_slot = match pipeline.by_name(LOG_SINK).and_then(|e| e.downcast::<gst_app::AppSink>().ok()) {
            Some(log) => {
                log.set_caps(Some(&gst::Caps::builder("image/jpeg").build()));
                log.set_max_buffers(2);
                log.set_drop(true);
                log.set_property("sync", false);
                let log_slot = FrameSlot::new(&spec.name);
                log.set_callbacks(frame_callbacks(index, spec, PixelFormat::Jpeg, log_slot.clone(), &pipeline));
                Some(log_slot)
            }
            None => None,
        };
        let device = matches!(spec.source, SourceSpec::Device { .. });
        let stop = Arc::new(AtomicBool::new(false));
        let camera = GstCamera { pipeline, slot, log_slot, format, stop, watcher: None, device };
        camera.start(spec, first_frame)
    }

    fn start(mut self, spec: &CameraSpec, first_frame: Duration) -> Result<GstCamera, CameraError> {
        let fail = |message: String| CameraError::Open { camera: spec.name.clone(), message };
        let bus = self.pipeline.bus().ok_or_else(|| fail("the pipeline has no bus".into()))?;
        self.pipeline.set_state(gst::State::Playing).map_err(|_| fail(self.startup_error(&bus)))?;
        let deadline = Instant::now() + first_frame;
        while self.slot.latest().is_none() {
            if let Some(error) = self.slot.health().error {
                return Err(fail(error));
            }
            if let Some(message) = pop_failure(&bus, Duration::from_millis(20)) {
                // The frame check's own words say more than the pipeline's error it causes.
                let message = self.slot.health().error.unwrap_or(message);
                return Err(fail(format!("{message}{}", self.offered())));
            }
            if Instant::now() > deadline {
                return Err(fail(format!("no frame within {:.1} s{}", first_frame.as_secs_f64(), self.offered())));
            }
        }
        let (slot, stop) = (self.slot.clone(), self.stop.clone());
        let watcher = std::thread::Builder::new()
            .name(format!("camera-{}", spec.name))
            .spawn(move || {
                while !stop.load(Ordering::Acquire) {
                    if let Some(message) = pop_failure(&bus, Duration::from_millis(50)) {
                        slot.stop(Some(message));
                        return;
                    }
                }
            })
            .map_err(|e| fail(format!("watcher thread: {e}")))?;
        self.watcher = Some(watcher);
        Ok(self)
    }

    /// The slot its frames arrive in.
    pub fn slot(&self) -> &Arc<FrameSlot> {
        &self.slot
    }

    /// The slot its frames arrive in as JPEG, for logs: its own slot for a JPEG camera,
    /// the encoded branch for an RGB camera opened with a JPEG log, else none.
    pub fn log_slot(&self) -> Option<&Arc<FrameSlot>> {
        match self.format {
            PixelFormat::Jpeg => Some(&self.slot),
            PixelFormat::Rgb8 => self.log_slot.as_ref(),
        }
    }

    fn startup_error(&self, bus: &gst::Bus) -> String {
        let message = pop_failure(bus, Duration::from_millis(500)).unwrap_or_else(|| "cannot start".into());
        format!("{message}{}", self.offered())
    }

    /// What the source offers, for an error message: a device's modes (the V4L2
    /// source's caps), or what a pipeline's last element gives.
    fn offered(&self) -> String {
        let pad = if self.device {
            self.pipeline.iterate_sources().into_iter().flatten().next().and_then(|s| s.static_pad("src"))
        } else {
            self.pipeline.by_name(SINK).and_then(|s| s.static_pad("sink")).and_then(|p| p.peer())
        };
        let Some(pad) = pad else { return String::new() };
        let mut caps = pad.query_caps(None).to_string();
        if caps.len() > 2000 {
            // Caps text is ASCII; find a char boundary all the same.
            let cut = (0..=2000).rev().find(|&i| caps.is_char_boundary(i)).unwrap_or(0);
            caps.truncate(cut);
            caps.push_str(" ...");
        }
        let element = pad.parent_element().map(|e| e.name().to_string()).unwrap_or_default();
        format!("; {element} offers: {caps}")
    }
}

impl Drop for GstCamera {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        let _ = self.pipeline.set_state(gst::State::Null);
        if let Some(w) = self.watcher.take() {
            let _ = w.join();
        }
        for slot in std::iter::once(&self.slot).chain(&self.log_slot) {
            if !slot.is_stopped() {
                slot.stop(None);
            }
        }
    }
}

/// The first error or end of stream on `bus` within `wait`, as text.
fn pop_failure(bus: &gst::Bus, wait: Duration) -> Option<String> {
    let timeout = gst::ClockTime::from_nseconds(wait.as_nanos() as u64);
    let message = bus.timed_pop_filtered(timeout, &[gst::MessageType::Error, gst::MessageType::Eos])?;
    Some(match message.view() {
        gst::MessageView::Error(e) => {
            let from = e.src().map(|s| s.path_string().to_string()).unwrap_or_default();
            let debug = e.debug().map(|d| format!(" ({d})")).unwrap_or_default();
            format!("{from}: {}{debug}", e.error())
        }
        _ => "end of stream".into(),
    })
}

/// The sink's callback: each sample becomes a [`Frame`] in `slot`, stamped on arrival.
fn frame_callbacks(
    index: usize,
    spec: &CameraSpec,
    format: PixelFormat,
    slot: Arc<FrameSlot>,
    pipeline: &gst::Pipeline,
) -> gst_app::AppSinkCallbacks {
    let (width, height) = (spec.width, spec.height);
    let pipeline = pipeline.downgrade();
    let mut first_offset: Option<u64> = None;
    let mut count = 0u64;
    gst_app::AppSinkCallbacks::builder()
        .new_sample(move |sink| {
            let capture_ns = monotonic_ns();
            let sample = sink.pull_sample().map_err(|_| gst::FlowError::Eos)?;
            let buffer = sample.buffer().ok_or(gst::FlowError::Error)?;
            let map = buffer.map_readable().map_err(|_| gst::FlowError::Error)?;
            if map.len() > MAX_FRAME_BYTES || (format == PixelFormat::Rgb8 && map.len() != width * height * 3) {
                slot.stop(Some(format!("a frame of {} bytes for {width}x{height} {format:?}", map.len())));
                return Err(gst::FlowError::Error);
            }
            if format == PixelFormat::Jpeg {
                match crate::decode::jpeg_size(map.as_slice()) {
                    Some(size) if size == (width, height) => {}
                    Some((w, h)) => {
                        slot.stop(Some(format!("the source sends {w}x{h} JPEG frames, the rig says {width}x{height}")));
                        return Err(gst::FlowError::NotNegotiated);
                    }
                    None => {
                        slot.stop(Some(format!("a frame of {} bytes is not a JPEG image", map.len())));
                        return Err(gst::FlowError::Error);
                    }
                }
            }
            // V4L2 and live test sources number their buffers; gaps are dropped frames.
            let seq = match buffer.offset() {
                u64::MAX => count,
                offset => offset - *first_offset.get_or_insert(offset),
            };
            count += 1;
            let device_ns = pipeline.upgrade().and_then(|p| device_time_ns(&p, buffer.pts()));
            slot.store(Frame {
                camera: index,
                seq,
                capture_ns,
                device_ns: device_ns.filter(|&t| t <= capture_ns),
                width,
                height,
                format,
                data: Arc::from(map.as_slice()),
            });
            Ok(gst::FlowSuccess::Ok)
        })
        .build()
}

/// A buffer's timestamp on `CLOCK_MONOTONIC`, ns: its running time plus the pipeline's
/// base time, when the pipeline runs on the system clock in its monotonic mode (the
/// default); `v4l2src` stamps buffers with the driver's capture time.
fn device_time_ns(pipeline: &gst::Pipeline, pts: Option<gst::ClockTime>) -> Option<u64> {
    let clock = pipeline.clock()?;
    let system = clock.downcast_ref::<gst::SystemClock>()?;
    if system.property::<gst::ClockType>("clock-type") != gst::ClockType::Monotonic {
        return None;
    }
    Some(pipeline.base_time()?.nseconds() + pts?.nseconds())
}
