//! `embodirsi bench render`: frames per second of the three cameras on one core.

use std::time::Instant;

use super::BenchResult;
use crate::render::{Camera, Frame, Renderer};
use crate::{ArmKind, Scene, Station, Twin};
use serde::Serialize;

/// Result of the benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct RenderBenchReport {
    /// Scene id.
    pub scene: String,
    /// Image side, px.
    pub size: usize,
    /// Frames rendered (each frame is all three cameras).
    pub frames: usize,
    /// Frames (3 images) per second.
    pub frames_per_s: f64,
    /// Single images per second.
    pub images_per_s: f64,
    /// Mean time of one image, us.
    pub mean_image_us: f64,
    /// Triangles drawn per image (before culling).
    pub triangles: usize,
}

/// Renders `frames` x 3 images while the arms stand still.
pub fn run(scene: Scene, frames: usize, size: usize) -> BenchResult<RenderBenchReport> {
    let twin = Twin::new(scene, Station::new(ArmKind::Piper)?, 0)?;
    let renderer = Renderer::new(&twin);
    let rig = Camera::default_rig(size, size);
    let mut images = [Frame::new(size, size), Frame::new(size, size), Frame::new(size, size)];
    // Warm up caches and page in the buffers.
    for (camera, frame) in rig.iter().zip(images.iter_mut()) {
        renderer.render(&twin, camera, frame)?;
    }
    let t0 = Instant::now();
    for _ in 0..frames {
        for (camera, frame) in rig.iter().zip(images.iter_mut()) {
            renderer.render(&twin, camera, frame)?;
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    Ok(RenderBenchReport {
        scene: twin.scene().spec.name.clone(),
        size,
        frames,
        frames_per_s: frames as f64 / wall,
        images_per_s: 3.0 * frames as f64 / wall,
        mean_image_us: wall * 1e6 / (3 * frames) as f64,
        triangles: renderer.triangle_count(),
    })
}

/// The readable table.
pub fn table(r: &RenderBenchReport) -> String {
    format!(
        "scene {}: cam_high + 2 wrist cameras at {s}x{s}, {} triangles each, one core\n\n\
         {:<26}{:>12}\n{:<26}{:>12.0}\n{:<26}{:>12.0}\n{:<26}{:>12.1}\n\n\
         frames (3 images) per second: {:.0} (target >= 1000 per core)\n",
        r.scene,
        r.triangles,
        "frames",
        r.frames,
        "frames / s",
        r.frames_per_s,
        "images / s",
        r.images_per_s,
        "mean image (us)",
        r.mean_image_us,
        r.frames_per_s,
        s = r.size
    )
}
