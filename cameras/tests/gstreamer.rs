//! Capture through a real GStreamer pipeline (`videotestsrc`, live): frames, their
//! timestamps and sequence numbers, JPEG frames kept as sent, and the errors a camera
//! that is missing, offers another size, or stops gives.

#![cfg(feature = "gstreamer")]

use std::path::Path;
use std::time::Duration;

use cameras::capture::CameraSet;
use cameras::capture::gst::GstCamera;
use cameras::decode::FrameDecoder;
use cameras::{CameraFault, PixelFormat, Rig, monotonic_ns};

fn rig(source: &str, width: usize, height: usize) -> Rig {
    let text = format!(
        r#"
[[camera]]
name = "cam_high"
width = {width}
height = {height}
fps = 30
{source}
stale_after_ms = 150
fov_y_deg = 55
mount = {{ world = {{ eye = [0.0, 0.0, 0.6], look_at = [0.4, 0.0, 0.0] }} }}
"#
    );
    Rig::parse(&text, "test rig", Path::new(".")).unwrap()
}

fn test_pipeline(caps: &str, extra: &str) -> String {
    format!(r#"pipeline = "videotestsrc is-live=true pattern=ball {extra} ! {caps}""#)
}

#[test]
fn frames_arrive_in_order_stamped_on_the_monotonic_clock() {
    let caps = "video/x-raw,format=RGB,width=160,height=120,framerate=30/1";
    let rig = rig(&test_pipeline(caps, ""), 160, 120);
    let start = monotonic_ns();
    let set = CameraSet::open(&rig, Duration::from_secs(5), None).unwrap();
    std::thread::sleep(Duration::from_millis(400));
    let slot = &set.slots[0];
    let frame = slot.fresh(monotonic_ns(), rig.cameras[0].stale_after_ns).unwrap();
    assert_eq!(
        (frame.width, frame.height, frame.format, frame.data.len()),
        (160, 120, PixelFormat::Rgb8, 160 * 120 * 3)
    );
    assert!(frame.capture_ns > start && frame.capture_ns <= monotonic_ns());
    let device = frame.device_ns.expect("a live source's buffers carry their time");
    assert!(
        device <= frame.capture_ns && frame.capture_ns - device < 50_000_000,
        "device {device} capture {}",
        frame.capture_ns
    );
    assert!(frame.seq >= 8, "about 12 frames in 0.4 s at 30 Hz, got {}", frame.seq);
    let mut last = frame;
    for _ in 0..5 {
        std::thread::sleep(Duration::from_millis(40));
        let f = slot.latest().unwrap();
        assert!(f.seq > last.seq && f.capture_ns > last.capture_ns && f.taken_ns() > last.taken_ns());
        last = f;
    }
    let h = slot.health();
    assert_eq!((h.gaps, h.stopped, h.error), (0, false, None));
}

#[test]
fn mjpeg_frames_are_kept_as_sent_and_decode_to_the_rigs_size() {
    let caps = "video/x-raw,width=320,height=240,framerate=30/1 ! jpegenc";
    let rig = rig(&format!("{}\nformat = \"jpeg\"", test_pipeline(caps, "")), 320, 240);
    let camera = GstCamera::open(0, &rig.cameras[0], Duration::from_secs(5), None, false).unwrap();
    let frame = camera.slot().latest().unwrap();
    assert_eq!(frame.format, PixelFormat::Jpeg);
    assert_eq!(&frame.data[..2], [0xFF, 0xD8], "a JPEG starts with SOI");
    let mut decoder = FrameDecoder::new("cam_high");
    let rgb = decoder.rgb(&frame).unwrap();
    assert_eq!((rgb.width, rgb.height, rgb.rgb.len()), (320, 240, 320 * 240 * 3));
    let small = decoder.resized_with_pad(&frame, 224).unwrap();
    assert_eq!((small.width, small.height), (224, 224));
    // 320x240 in 224x224: 224x168, 28 rows of black padding above and below.
    assert!(small.rgb[..224 * 3 * 27].iter().all(|&b| b == 0));
    assert!(small.rgb[224 * 3 * 28..224 * 3 * 196].iter().any(|&b| b != 0));
    // The same frame asked for again is the same image (decoded once).
    assert_eq!(decoder.resized_with_pad(&frame, 224).unwrap(), small);
}

#[test]
fn a_source_of_another_size_is_a_startup_error_that_says_what_it_offers() {
    let caps = "video/x-raw,format=RGB,width=320,height=240,framerate=30/1";
    let rig = rig(&test_pipeline(caps, ""), 640, 480);
    let e = CameraSet::open(&rig, Duration::from_secs(5), None).err().expect("must fail").to_string();
    assert!(e.starts_with("camera cam_high:"), "{e}");
    assert!(e.contains("offers") && e.contains("320"), "{e}");
}

#[test]
fn a_missing_device_is_a_startup_error_naming_it() {
    let rig = rig("device = \"/dev/embodirsi-no-such-camera\"\nformat = \"mjpeg\"", 640, 480);
    let e = CameraSet::open(&rig, Duration::from_secs(5), None).err().expect("must fail").to_string();
    assert!(e.contains("cam_high") && e.contains("/dev/embodirsi-no-such-camera"), "{e}");
}

#[test]
fn a_source_that_stops_is_a_typed_fault_within_its_budget() {
    let caps = "video/x-raw,format=RGB,width=160,height=120,framerate=30/1";
    let rig = rig(&test_pipeline(caps, "num-buffers=10"), 160, 120);
    let budget = rig.cameras[0].stale_after_ns;
    let set = CameraSet::open(&rig, Duration::from_secs(5), None).unwrap();
    let slot = &set.slots[0];
    let t0 = std::time::Instant::now();
    let fault = loop {
        match slot.fresh(monotonic_ns(), budget) {
            Ok(_) => std::thread::sleep(Duration::from_millis(5)),
            Err(f) => break f,
        }
        assert!(t0.elapsed() < Duration::from_secs(3), "no fault");
    };
    assert!(
        matches!(&fault, CameraFault::Stopped { camera, error } if camera == "cam_high" && error.contains("end of stream")),
        "{fault}"
    );
    assert_eq!(slot.health().frames, 10);
}

#[test]
fn a_jpeg_source_of_another_size_is_a_startup_error_naming_both_sizes() {
    let caps = "video/x-raw,width=320,height=240,framerate=30/1 ! jpegenc";
    let rig = rig(&format!("{}\nformat = \"jpeg\"", test_pipeline(caps, "")), 640, 480);
    let e = CameraSet::open(&rig, Duration::from_secs(5), None).err().expect("must fail").to_string();
    assert!(e.contains("cam_high") && e.contains("320x240") && e.contains("640x480"), "{e}");
}

#[test]
fn an_emulated_camera_is_captured_from_the_emulators_stream_like_any_other() {
    let dir = std::env::temp_dir().join(format!("cameras-emulated-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rig = rig("emulated = true", 160, 120);
    let e = CameraSet::open(&rig, Duration::from_secs(5), Some(&dir)).err().expect("no emulator yet").to_string();
    assert!(e.contains("no emulator serves it"), "{e}");

    let server = cameras::emulated::EmulatedCameraServer::start(&dir, &rig.cameras[0]).unwrap();
    let (w, h) = (160, 120);
    let pusher = {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let t = std::thread::spawn(move || {
            // A red frame with a white square that moves: what the twin would render.
            let mut k = 0usize;
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                let mut rgb = vec![0u8; w * h * 3];
                for p in rgb.chunks_exact_mut(3) {
                    p[0] = 200;
                }
                for y in 40..60 {
                    for x in (k % 100)..(k % 100 + 20) {
                        rgb[3 * (y * w + x)..3 * (y * w + x) + 3].fill(255);
                    }
                }
                server.push(&rgb).unwrap();
                k += 1;
                std::thread::sleep(Duration::from_millis(33));
            }
            server
        });
        (stop, t)
    };
    let set = CameraSet::open(&rig, Duration::from_secs(5), Some(&dir)).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let frame = set.slots[0].fresh(monotonic_ns(), rig.cameras[0].stale_after_ns).unwrap();
    assert_eq!(frame.format, PixelFormat::Jpeg);
    let rgb = FrameDecoder::new("cam_high").rgb(&frame).unwrap();
    let centre = &rgb.rgb[3 * (10 * w + 150)..3 * (10 * w + 150) + 3];
    assert!(centre[0] > 150 && centre[1] < 60 && centre[2] < 60, "a red background: {centre:?}");
    assert!(frame.seq >= 3, "frames keep coming: {}", frame.seq);
    pusher.0.store(true, std::sync::atomic::Ordering::Relaxed);
    drop(pusher.1.join().unwrap());
    assert!(!cameras::emulated::port_file(&dir, "cam_high").exists(), "the port file goes with the server");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// An RGB camera opened with a JPEG log also delivers its frames as JPEG (encoded in the
/// pipeline) into a log slot, frame for frame with its RGB ones; without the log it has
/// none, and a JPEG camera's log slot is its own.
#[test]
fn an_rgb_camera_logs_its_frames_as_jpeg_encoded_in_the_pipeline() {
    let caps = "video/x-raw,format=RGB,width=160,height=120,framerate=30/1";
    let rgb = rig(&test_pipeline(caps, ""), 160, 120);
    let set = CameraSet::open_with_log(&rgb, Duration::from_secs(5), None, true).unwrap();
    std::thread::sleep(Duration::from_millis(400));
    let log = set.log_slots[0].as_ref().expect("an RGB camera with a JPEG log");
    let jpeg = log.latest().expect("log frames arrive");
    assert_eq!((jpeg.format, jpeg.width, jpeg.height), (PixelFormat::Jpeg, 160, 120));
    let decoded = cameras::decode::decode_jpeg(&jpeg.data, 160, 120).unwrap();
    assert_eq!(decoded.rgb.len(), 160 * 120 * 3);
    let rgb_frame = set.slots[0].latest().unwrap();
    assert_eq!(rgb_frame.format, PixelFormat::Rgb8);
    assert!(jpeg.seq.abs_diff(rgb_frame.seq) <= 2, "log {} frames {}", jpeg.seq, rgb_frame.seq);
    // The two branches see the same picture (the ball): JPEG loses little of it.
    let f = set.slots[0].latest().unwrap();
    let j = log.latest().unwrap();
    if f.seq == j.seq {
        let d = cameras::decode::decode_jpeg(&j.data, 160, 120).unwrap();
        let diff = d.rgb.iter().zip(f.data.iter()).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>()
            / d.rgb.len() as f64;
        assert!(diff < 8.0, "JPEG of the same frame differs by {diff}");
    }
    drop(set);
    let plain = CameraSet::open(&rgb, Duration::from_secs(5), None).unwrap();
    assert!(plain.log_slots[0].is_none());
    let jpeg_caps = "video/x-raw,width=160,height=120,framerate=30/1 ! jpegenc";
    let jpeg_rig = rig(&format!("{}\nformat = \"jpeg\"", test_pipeline(jpeg_caps, "")), 160, 120);
    let own = CameraSet::open_with_log(&jpeg_rig, Duration::from_secs(5), None, true).unwrap();
    assert!(std::sync::Arc::ptr_eq(own.log_slots[0].as_ref().unwrap(), &own.slots[0]));
}
