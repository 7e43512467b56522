//! PNG encoding of camera images on worker threads, so that the thread feeding the
//! dataset writer only moves frames and never spends its time compressing.
//!
//! Each worker also computes the image's statistics (per channel, on a grid thinned to
//! about 150 px per side, as LeRobot's `auto_downsample_height_width` does), so that
//! `meta/stats.json` costs the writer nothing either.

use std::thread::JoinHandle;

use crossbeam_channel::{Receiver, Sender};

use super::stats::Stat;
use crate::episode::CameraImage;

/// Which image a job is: episode generation, frame in the episode, camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ImageTag {
    pub generation: u64,
    pub frame: usize,
    pub camera: usize,
}

/// One finished job.
pub(crate) struct Encoded {
    pub tag: ImageTag,
    pub png: Result<Vec<u8>, String>,
    pub stat: Stat,
}

/// A pool of PNG encoders.
pub(crate) struct EncoderPool {
    jobs: Option<Sender<(ImageTag, CameraImage)>>,
    results: Receiver<Encoded>,
    workers: Vec<JoinHandle<()>>,
}

/// Encodes one RGB image as PNG with fdeflate's fast setting (the `png` crate's `Fast`):
/// several hundred MB/s per core on camera images, at a ratio near zlib's level 1.
pub(crate) fn encode_png(image: &CameraImage) -> Result<Vec<u8>, String> {
    let mut out = Vec::with_capacity(image.rgb.len() / 2);
    let mut enc = png::Encoder::new(&mut out, image.width as u32, image.height as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header().map_err(|e| format!("PNG: {e}"))?;
    w.write_image_data(&image.rgb).map_err(|e| format!("PNG: {e}"))?;
    w.finish().map_err(|e| format!("PNG: {e}"))?;
    Ok(out)
}

/// Of a camera's JPEG frames, every this many feed the image statistics (LeRobot, too,
/// computes image statistics from a sample of an episode's frames).
pub(crate) const JPEG_STATS_EVERY: usize = 5;

/// One job: a PNG of an RGB image, or a camera's JPEG as it is; with the statistics
/// (of a JPEG: from every [`JPEG_STATS_EVERY`]th frame, decoded in full, which
/// zune-jpeg does faster than at a reduced scale; the rest add nothing to them).
fn encode(tag: ImageTag, image: &CameraImage) -> Encoded {
    let Some(jpeg) = &image.jpeg else {
        return Encoded { tag, png: encode_png(image), stat: image_stat(image) };
    };
    if !tag.frame.is_multiple_of(JPEG_STATS_EVERY) {
        return Encoded { tag, png: Ok(jpeg.to_vec()), stat: Stat::new(3) };
    }
    match super::jpeg::decode(jpeg, image.width, image.height) {
        Ok(rgb) => Encoded { tag, png: Ok(jpeg.to_vec()), stat: image_stat(&rgb) },
        Err(e) => Encoded { tag, png: Err(e), stat: Stat::new(3) },
    }
}

/// Per-channel statistics in [0, 1] on a grid with a stride that leaves about 150 px
/// along the longer side (every pixel below 300 px, as LeRobot does).
pub(crate) fn image_stat(image: &CameraImage) -> Stat {
    let longest = image.width.max(image.height);
    let stride = if longest < 300 { 1 } else { longest / 150 };
    let mut s = Stat::new(3);
    for y in (0..image.height).step_by(stride) {
        for x in (0..image.width).step_by(stride) {
            let p = 3 * (y * image.width + x);
            let px = &image.rgb[p..p + 3];
            s.add(&[px[0] as f64 / 255.0, px[1] as f64 / 255.0, px[2] as f64 / 255.0]);
        }
    }
    s
}

impl EncoderPool {
    /// Starts `threads` workers (at least one); at most `queue` images wait for one.
    pub fn new(threads: usize, queue: usize) -> std::io::Result<EncoderPool> {
        let (jobs, job_rx) = crossbeam_channel::bounded::<(ImageTag, CameraImage)>(queue.max(1));
        let (result_tx, results) = crossbeam_channel::unbounded();
        let workers = (0..threads.max(1))
            .map(|k| -> std::io::Result<JoinHandle<()>> {
                let (job_rx, result_tx) = (job_rx.clone(), result_tx.clone());
                std::thread::Builder::new().name(format!("png-encoder-{k}")).spawn(move || {
                    for (tag, image) in job_rx {
                        let done = encode(tag, &image);
                        if result_tx.send(done).is_err() {
                            return;
                        }
                    }
                })
            })
            .collect::<std::io::Result<Vec<_>>>()?;
        Ok(EncoderPool { jobs: Some(jobs), results, workers })
    }

    /// Worker threads.
    pub fn threads(&self) -> usize {
        self.workers.len()
    }

    /// Queues an image; blocks while the queue is full (backpressure on the writer thread).
    pub fn submit(&self, tag: ImageTag, image: CameraImage) {
        if let Some(jobs) = &self.jobs {
            // Workers outlive the sender, so a send can only fail after drop.
            let _ = jobs.send((tag, image));
        }
    }

    /// The next finished image, waiting for one.
    pub fn recv(&self) -> Option<Encoded> {
        self.results.recv().ok()
    }

    /// A finished image if one is ready.
    pub fn try_recv(&self) -> Option<Encoded> {
        self.results.try_recv().ok()
    }
}

impl Drop for EncoderPool {
    fn drop(&mut self) {
        self.jobs = None;
        // Drain so that no worker blocks on a full result channel (it is unbounded, but
        // keep the order of shutdown obvious), then join.
        while self.results.try_recv().is_ok() {}
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}
