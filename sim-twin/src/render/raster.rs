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
        // One row by hand, the rest as block copies.
        let row = 3 * self.width;
        for px in self.rgb[..row].chunks_exact_mut(3) {
            px.copy_from_slice(&background);
        }
        for y in 1..self.height {
            self.rgb.copy_within(0..row, y * row);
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
    // Everything happens in camera space: one transform per vertex, the eye at the origin.
    let camera_from_body = *camera_from_world * *body;
    let light = camera_from_world.rotation * LIGHT.normalize();
    for t in triangles {
        let c = [
            camera_from_body.transform_point(t[0]),
            camera_from_body.transform_point(t[1]),
            camera_from_body.transform_point(t[2]),
        ];
        let normal = (c[1] - c[0]).cross(c[2] - c[0]);
        // Back faces of closed convex parts are never visible.
        if normal.dot(c[0]) >= 0.0 {
            continue;
        }
        let shade = 0.35 + 0.65 * (normal.dot(light) / normal.length()).max(0.0);
        let rgb = [
            (color[0] * shade * 255.0).clamp(0.0, 255.0) as u8,
            (color[1] * shade * 255.0).clamp(0.0, 255.0) as u8,
            (color[2] * shade * 255.0).clamp(0.0, 255.0) as u8,
        ];
        clip_and_fill(frame, k, &c, rgb);
    }
}

fn clip_and_fill(frame: &mut Frame, k: &Intrinsics, c: &[Vector; 3], rgb: [u8; 3]) {
    let inside = [c[0].z >= NEAR, c[1].z >= NEAR, c[2].z >= NEAR];
    match inside.iter().filter(|x| **x).count() {
        3 => fill(frame, k, c, rgb),
        0 => {}
        _ => {
            // Sutherland-Hodgman against z = NEAR: a triangle becomes one or two.
            let mut poly = [Vector::ZERO; 4];
            let mut n = 0;
            for i in 0..3 {
                let (a, b) = (c[i], c[(i + 1) % 3]);
                if a.z >= NEAR {
                    poly[n] = a;
                    n += 1;
                }
                if (a.z >= NEAR) != (b.z >= NEAR) {
                    let s = (NEAR - a.z) / (b.z - a.z);
                    poly[n] = a + (b - a) * s;
                    n += 1;
                }
            }
            for i in 1..n.saturating_sub(1) {
                fill(frame, k, &[poly[0], poly[i], poly[i + 1]], rgb);
            }
        }
    }
}

fn fill(frame: &mut Frame, k: &Intrinsics, c: &[Vector; 3], rgb: [u8; 3]) {
    let project = |v: Vector| {
        let iz = 1.0 / v.z;
        (k.f * v.x * iz + k.cx, k.f * v.y * iz + k.cy, iz)
    };
    let p = [project(c[0]), project(c[1]), project(c[2])];
    let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[1].1 - p[0].1) * (p[2].0 - p[0].0);
    if area.abs() < 1e-9 {
        return;
    }
    let (w, h) = (frame.width as f32, frame.height as f32);
    let (x0, x1) = (p[0].0.min(p[1].0).min(p[2].0), p[0].0.max(p[1].0).max(p[2].0));
    let (y0, y1) = (p[0].1.min(p[1].1).min(p[2].1), p[0].1.max(p[1].1).max(p[2].1));
    if x1 < 0.0 || y1 < 0.0 || x0 >= w || y0 >= h {
        return;
    }
    // Truncation is floor here: every value is clamped to >= 0 first.
    let (min_x, max_x) = (x0.max(0.0) as usize, x1.min(w - 1.0) as usize);
    let (min_y, max_y) = (y0.max(0.0) as usize, y1.min(h - 1.0) as usize);
    let inv_area = 1.0 / area;
    // Edge functions (barycentric weights), evaluated at pixel centres and stepped along x.
    let edge = |a: (f32, f32, f32), b: (f32, f32, f32), x: f32, y: f32| {
        ((b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0)) * inv_area
    };
    let pairs = [(p[1], p[2]), (p[2], p[0]), (p[0], p[1])];
    let dx = [
        -(pairs[0].1.1 - pairs[0].0.1) * inv_area,
        -(pairs[1].1.1 - pairs[1].0.1) * inv_area,
        -(pairs[2].1.1 - pairs[2].0.1) * inv_area,
    ];
    let inv_dx = dx.map(|d| if d != 0.0 { 1.0 / d } else { 0.0 });
    let dz_dx = dx[0] * p[0].2 + dx[1] * p[1].2 + dx[2] * p[2].2;
    let span_last = (max_x - min_x) as f32;
    let px0 = min_x as f32 + 0.5;
    // Edge values at the row's first pixel centre, stepped down the rows.
    let dy = [
        (pairs[0].1.0 - pairs[0].0.0) * inv_area,
        (pairs[1].1.0 - pairs[1].0.0) * inv_area,
        (pairs[2].1.0 - pairs[2].0.0) * inv_area,
    ];
    let py0 = min_y as f32 + 0.5;
    let mut start = [edge(p[1], p[2], px0, py0), edge(p[2], p[0], px0, py0), edge(p[0], p[1], px0, py0)];
    for y in min_y..=max_y {
        if y > min_y {
            start[0] += dy[0];
            start[1] += dy[1];
            start[2] += dy[2];
        }
        // The span of this row inside all three edges, solved from the edge equations
        // (one pixel of slack each way; the per-pixel test below stays exact).
        let (mut lo, mut hi) = (0.0f32, span_last);
        for e in 0..3 {
            let cross = -start[e] * inv_dx[e];
            if dx[e] > 0.0 {
                lo = lo.max(cross - 1.0);
            } else if dx[e] < 0.0 {
                hi = hi.min(cross + 1.0);
            } else if start[e] < 0.0 {
                hi = -1.0;
            }
        }
        if lo > hi {
            continue;
        }
        let (x_lo, x_hi) = (lo.max(0.0) as usize, hi as usize);
        let xf = x_lo as f32;
        let mut l = [start[0] + dx[0] * xf, start[1] + dx[1] * xf, start[2] + dx[2] * xf];
        // 1/z along the row is linear in x: step it instead of re-evaluating per pixel.
        let mut inv_z = l[0] * p[0].2 + l[1] * p[1].2 + l[2] * p[2].2;
        // Pixels more than one pixel inside the solved span need no edge test.
        let (sure_lo, sure_hi) = (lo + 2.0, hi - 2.0);
        let row = y * frame.width + min_x;
        let depth = &mut frame.depth[row + x_lo..=row + x_hi];
        let rgb_row = &mut frame.rgb[3 * (row + x_lo)..3 * (row + x_hi + 1)];
        let mut x = xf;
        for (d, px) in depth.iter_mut().zip(rgb_row.chunks_exact_mut(3)) {
            let inside = (x >= sure_lo && x <= sure_hi) || (l[0] >= 0.0 && l[1] >= 0.0 && l[2] >= 0.0);
            // The buffer holds 1/z while drawing (nearer is larger): no division per pixel.
            if inside && inv_z > *d {
                *d = inv_z;
                px[0] = rgb[0];
                px[1] = rgb[1];
                px[2] = rgb[2];
            }
            l[0] += dx[0];
            l[1] += dx[1];
            l[2] += dx[2];
            inv_z += dz_dx;
            x += 1.0;
        }
    }
}
