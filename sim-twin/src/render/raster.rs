//! A small z-buffered triangle rasterizer: flat shading, near-plane clipping, RGB and depth.

use rapier3d::math::{Pose, Vector};

/// One rendered image.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// RGB, 3 bytes per pixel, row-major from the top-left.
    pub rgb: Vec<u8>,
    /// Depth along the optical axis, m (`f32::INFINITY` where nothing was hit).
    pub depth: Vec<f32>,
}

impl Frame {
    /// A frame of the given size, cleared.
    pub fn new(width: usize, height: usize) -> Frame {
        Frame { width, height, rgb: vec![0; 3 * width * height], depth: vec![f32::INFINITY; width * height] }
    }

    /// Fills with the background colour; the depth buffer is set up for drawing (1/z = 0).
    pub fn clear(&mut self, background: [u8; 3]) {
        for px in self.rgb.chunks_exact_mut(3) {
            px.copy_from_slice(&background);
        }
        self.depth.fill(0.0);
    }

    /// Turns the drawing buffer (1/z) into depth in metres (infinity where nothing was hit).
    pub fn finish_depth(&mut self) {
        for d in &mut self.depth {
            *d = if *d > 0.0 { 1.0 / *d } else { f32::INFINITY };
        }
    }
}

/// Distance of the near plane, m.
const NEAR: f32 = 0.01;
/// Direction towards the light (world), normalized at use.
const LIGHT: Vector = Vector::new(0.3, 0.2, 1.0);

/// Projection parameters of a pinhole camera.
#[derive(Clone, Copy, Debug)]
pub struct Intrinsics {
    /// Focal length, px.
    pub f: f32,
    /// Principal point x, px.
    pub cx: f32,
    /// Principal point y, px.
    pub cy: f32,
}

/// Draws the triangles of a body (body frame, posed by `body`) in one colour into `frame`.
pub fn draw(
    frame: &mut Frame,
    camera_from_world: &Pose,
    k: &Intrinsics,
    triangles: &[[Vector; 3]],
    body: &Pose,
    color: [f32; 3],
) {
    let light = LIGHT.normalize();
    let eye = camera_from_world.inverse().translation;
    for t in triangles {
        let w = t.map(|v| body.transform_point(v));
        let normal = (w[1] - w[0]).cross(w[2] - w[0]);
        // Back faces of closed convex parts are never visible.
        if normal.dot(eye - w[0]) <= 0.0 {
            continue;
        }
        let n = normal.normalize_or_zero();
        let shade = 0.35 + 0.65 * n.dot(light).max(0.0);
        let rgb = color.map(|c| (c * shade * 255.0).clamp(0.0, 255.0) as u8);
        let c = w.map(|v| camera_from_world.transform_point(v));
        clip_and_fill(frame, k, &c, rgb);
    }
}

fn clip_and_fill(frame: &mut Frame, k: &Intrinsics, c: &[Vector; 3], rgb: [u8; 3]) {
    let inside = c.map(|v| v.z >= NEAR);
    match inside.iter().filter(|x| **x).count() {
        3 => fill(frame, k, c, rgb),
        0 => {}
        _ => {
            // Sutherland-Hodgman against z = NEAR: a triangle becomes one or two.
            let mut poly: Vec<Vector> = Vec::with_capacity(4);
            for i in 0..3 {
                let (a, b) = (c[i], c[(i + 1) % 3]);
                if a.z >= NEAR {
                    poly.push(a);
                }
                if (a.z >= NEAR) != (b.z >= NEAR) {
                    let s = (NEAR - a.z) / (b.z - a.z);
                    poly.push(a + (b - a) * s);
                }
            }
            for i in 1..poly.len().saturating_sub(1) {
                fill(frame, k, &[poly[0], poly[i], poly[i + 1]], rgb);
            }
        }
    }
}

fn fill(frame: &mut Frame, k: &Intrinsics, c: &[Vector; 3], rgb: [u8; 3]) {
    let p = c.map(|v| (k.f * v.x / v.z + k.cx, k.f * v.y / v.z + k.cy, 1.0 / v.z));
    let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[1].1 - p[0].1) * (p[2].0 - p[0].0);
    if area.abs() < 1e-9 {
        return;
    }
    let (w, h) = (frame.width as f32, frame.height as f32);
    let min_x = p.iter().map(|q| q.0).fold(f32::INFINITY, f32::min).max(0.0).floor() as usize;
    let max_x = p.iter().map(|q| q.0).fold(f32::NEG_INFINITY, f32::max).min(w - 1.0).ceil() as isize;
    let min_y = p.iter().map(|q| q.1).fold(f32::INFINITY, f32::min).max(0.0).floor() as usize;
    let max_y = p.iter().map(|q| q.1).fold(f32::NEG_INFINITY, f32::max).min(h - 1.0).ceil() as isize;
    if max_x < 0 || max_y < 0 || min_x as isize > max_x || min_y as isize > max_y {
        return;
    }
    let inv_area = 1.0 / area;
    // Edge functions, evaluated at pixel centres and stepped incrementally.
    let edge =
        |a: (f32, f32, f32), b: (f32, f32, f32), x: f32, y: f32| (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
    let steps =
        [(p[1], p[2]), (p[2], p[0]), (p[0], p[1])].map(|(a, b)| (-(b.1 - a.1) * inv_area, (b.0 - a.0) * inv_area));
    for y in min_y..=max_y as usize {
        let py = y as f32 + 0.5;
        let px0 = min_x as f32 + 0.5;
        let start = [
            edge(p[1], p[2], px0, py) * inv_area,
            edge(p[2], p[0], px0, py) * inv_area,
            edge(p[0], p[1], px0, py) * inv_area,
        ];
        // The span of this row inside all three edges, solved from the edge equations
        // (one pixel of slack each way; the per-pixel test below stays exact).
        let (mut lo, mut hi) = (0.0f32, (max_x as usize - min_x) as f32);
        for e in 0..3 {
            let (v, step) = (start[e], steps[e].0);
            if step > 0.0 {
                lo = lo.max(-v / step - 1.0);
            } else if step < 0.0 {
                hi = hi.min(-v / step + 1.0);
            } else if v < 0.0 {
                hi = -1.0;
            }
        }
        if lo > hi {
            continue;
        }
        let (x_lo, x_hi) = (lo.max(0.0).floor() as usize, hi.floor() as usize);
        let mut l = [0.0f32; 3];
        for e in 0..3 {
            l[e] = start[e] + steps[e].0 * x_lo as f32;
        }
        // 1/z along the row is linear in x: step it instead of re-evaluating per pixel.
        let dz_dx = steps[0].0 * p[0].2 + steps[1].0 * p[1].2 + steps[2].0 * p[2].2;
        let mut inv_z = l[0] * p[0].2 + l[1] * p[1].2 + l[2] * p[2].2;
        // Pixels more than one pixel inside the solved span need no edge test.
        let (sure_lo, sure_hi) = ((lo + 2.0).max(0.0) as usize, (hi - 2.0).max(-1.0));
        let row = y * frame.width + min_x;
        let depth = &mut frame.depth[row + x_lo..=row + x_hi];
        let rgb_row = &mut frame.rgb[3 * (row + x_lo)..3 * (row + x_hi + 1)];
        for (dx, (d, px)) in depth.iter_mut().zip(rgb_row.chunks_exact_mut(3)).enumerate() {
            let x = x_lo + dx;
            let inside = (x >= sure_lo && (x as f32) <= sure_hi) || (l[0] >= 0.0 && l[1] >= 0.0 && l[2] >= 0.0);
            // The buffer holds 1/z while drawing (nearer is larger): no division per pixel.
            if inside && inv_z > *d {
                *d = inv_z;
                px[0] = rgb[0];
                px[1] = rgb[1];
                px[2] = rgb[2];
            }
            for e in 0..3 {
                l[e] += steps[e].0;
            }
            inv_z += dz_dx;
        }
    }
}
