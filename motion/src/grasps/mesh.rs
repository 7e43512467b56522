//! Grasps on a mesh's real shape (a reconstruction), not its bounding box: the jaws'
//! span and the grip point come from the mesh's cross-sections over the height the
//! finger pads reach, within the band the pads cover.

use nalgebra::Vector3;
use sim_twin::scene::spec::MeshData;

use super::{Base, GraspKind, MAX_SPAN_M, PAD_DEPTH_M};

/// Half the pads' width across the finger travel, m: the band of the part between them.
pub const PAD_HALF_WIDTH_M: f64 = 0.01;
/// Cross-sections taken over the pads' height.
const LEVELS: usize = 6;

/// The extent along `travel` (0: x, 1: y) of the mesh's cross-sections at heights
/// `z_lo ..= z_hi` (object frame, m), within `|long - at| <= half_width` on the other
/// horizontal axis: `(min, max)` in m, or none when nothing of the mesh is there.
pub fn section_extent(
    mesh: &MeshData,
    travel: usize,
    at: f64,
    half_width: f64,
    z_lo: f64,
    z_hi: f64,
) -> Option<(f64, f64)> {
    let long = 1 - travel;
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let mut take = |p: [f64; 3]| {
        lo = lo.min(p[travel]);
        hi = hi.max(p[travel]);
    };
    for k in 0..LEVELS {
        let z = z_lo + (z_hi - z_lo) * k as f64 / (LEVELS - 1) as f64;
        for t in &mesh.triangles {
            let v = t.map(|i| mesh.vertices[i as usize]);
            // The triangle's edges that cross the plane z, as points.
            let mut points = [[0.0; 3]; 3];
            let mut n = 0;
            for (a, b) in [(v[0], v[1]), (v[1], v[2]), (v[2], v[0])] {
                if (a[2] - z) * (b[2] - z) <= 0.0 && a[2] != b[2] {
                    let s = (z - a[2]) / (b[2] - a[2]);
                    points[n] = [a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), z];
                    n += 1;
                }
            }
            if n < 2 {
                continue;
            }
            // A vertex on the plane is met by two edges: keep the two points furthest apart.
            let d = |a: [f64; 3], b: [f64; 3]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
            let (p, q) = match n {
                3 if d(points[0], points[2]) > d(points[0], points[1]).max(d(points[1], points[2])) => {
                    (points[0], points[2])
                }
                3 if d(points[1], points[2]) > d(points[0], points[1]) => (points[1], points[2]),
                _ => (points[0], points[1]),
            };
            // The section's segment, clipped to the band.
            let (pl, ql) = (p[long] - at, q[long] - at);
            let (mut s0, mut s1) = (0.0f64, 1.0f64);
            if (pl - ql).abs() < 1e-12 {
                if pl.abs() > half_width {
                    continue;
                }
            } else {
                let (a, b) = ((-half_width - pl) / (ql - pl), (half_width - pl) / (ql - pl));
                s0 = s0.max(a.min(b));
                s1 = s1.min(a.max(b));
                if s0 > s1 {
                    continue;
                }
            }
            for s in [s0, s1] {
                take([p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1]), z]);
            }
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// The untilted grasps of a mesh part standing as it is: from above (from the side when
/// taller than 14 cm) at the height `grip_z` gives, the jaws across the narrower
/// cross-section first, centred on the section (and 2 cm to either side along a long
/// part); a section wider than the jaws open has no grasp.
pub(super) fn bases(mesh: &MeshData, grip_z: impl Fn(f64) -> f64) -> Vec<Base> {
    let h = mesh.max[2];
    let side = h > 0.14;
    let z = grip_z(h);
    let kind = if side { GraspKind::Side } else { GraspKind::TopDown };
    // The pads reach PAD_DEPTH_M below the tool point from above; from the side they
    // cover that much of the height around it.
    let (z_lo, z_hi) = match side {
        true => (z - PAD_DEPTH_M / 2.0, z + PAD_DEPTH_M / 2.0),
        false => ((z - PAD_DEPTH_M).max(1e-4), z),
    };
    let along = |k: usize| if k == 0 { Vector3::x() } else { Vector3::y() };
    let centre = |axis: usize| (mesh.min[axis] + mesh.max[axis]) / 2.0;
    let width = |travel: usize| {
        section_extent(mesh, travel, centre(1 - travel), f64::INFINITY, z_lo, z_hi)
            .map_or(f64::INFINITY, |(a, b)| b - a)
    };
    let narrow = if width(0) <= width(1) { 0 } else { 1 };
    let mut out = Vec::new();
    for (rank, travel) in [narrow, 1 - narrow].into_iter().enumerate() {
        let long = 1 - travel;
        let half_long = (mesh.max[long] - mesh.min[long]) / 2.0;
        let slide = if half_long > 0.06 { vec![0.0, 0.02, -0.02] } else { vec![0.0] };
        for (i, s) in slide.into_iter().enumerate() {
            let at = centre(long) + s;
            let Some((lo, hi)) = section_extent(mesh, travel, at, PAD_HALF_WIDTH_M, z_lo, z_hi) else { continue };
            let span = hi - lo;
            if span > MAX_SPAN_M {
                continue;
            }
            out.push(Base {
                kind,
                point: along(travel) * ((lo + hi) / 2.0) + along(long) * at + Vector3::z() * z,
                travel: along(travel),
                span,
                centred: 1.0 - 0.1 * rank as f64 - 0.05 * i as f64,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Boxes (min, max corners) as one mesh.
    pub(crate) fn boxes(parts: &[([f64; 3], [f64; 3])]) -> MeshData {
        let (mut vertices, mut triangles) = (Vec::new(), Vec::new());
        for (lo, hi) in parts {
            let base = vertices.len() as u32;
            for k in 0..8 {
                vertices.push([
                    if k & 1 == 0 { lo[0] } else { hi[0] },
                    if k & 2 == 0 { lo[1] } else { hi[1] },
                    if k & 4 == 0 { lo[2] } else { hi[2] },
                ]);
            }
            for f in [
                [0, 1, 3],
                [0, 3, 2],
                [4, 6, 7],
                [4, 7, 5],
                [0, 4, 5],
                [0, 5, 1],
                [2, 3, 7],
                [2, 7, 6],
                [0, 2, 6],
                [0, 6, 4],
                [1, 5, 7],
                [1, 7, 3],
            ] {
                triangles.push(f.map(|i: u32| base + i));
            }
        }
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        for v in &vertices {
            for a in 0..3 {
                min[a] = min[a].min(v[a]);
                max[a] = max[a].max(v[a]);
            }
        }
        MeshData { vertices, triangles, min, max }
    }

    #[test]
    fn a_box_mesh_has_the_box_extent_and_a_band_outside_it_none() {
        let m = boxes(&[([-0.02, -0.05, 0.0], [0.02, 0.05, 0.04])]);
        let (lo, hi) = section_extent(&m, 0, 0.0, 0.01, 0.01, 0.03).unwrap();
        assert!((lo + 0.02).abs() < 1e-12 && (hi - 0.02).abs() < 1e-12, "{lo} {hi}");
        assert_eq!(section_extent(&m, 0, 0.2, 0.01, 0.01, 0.03), None);
        assert_eq!(section_extent(&m, 0, 0.0, 0.01, 0.05, 0.06), None, "above the part");
    }

    #[test]
    fn a_stem_on_a_wide_foot_is_grasped_across_the_stem_though_its_box_is_too_wide() {
        // A 12 cm foot, 1 cm thick, under a 3 x 3 cm stem 7 cm tall: its bounding box
        // (12 cm) is wider than the jaws open; the stem, where the pads reach, is not.
        let m = boxes(&[([-0.06, -0.06, 0.0], [0.06, 0.06, 0.01]), ([-0.015, -0.015, 0.01], [0.015, 0.015, 0.08])]);
        let boxed = sim_twin::scene::ShapeSpec::Box { size: [0.12, 0.12, 0.08] };
        assert!(super::super::candidates(&boxed, &nalgebra::Isometry3::identity()).is_empty());
        let shape = sim_twin::scene::ShapeSpec::Mesh {
            file: "stem.obj".into(),
            scale: 1.0,
            data: Some(std::sync::Arc::new(m)),
        };
        let c = super::super::candidates(&shape, &nalgebra::Isometry3::identity());
        assert!(!c.is_empty());
        assert!(c.iter().all(|g| (g.span - 0.03).abs() < 1e-9), "{:?}", c.iter().map(|g| g.span).collect::<Vec<_>>());
        // Held 3 cm below the top, the pads' lower edges 2.5 cm lower: above the foot.
        assert!((c[0].tcp_in_object.translation.vector.z - 0.05).abs() < 1e-9);
    }

    #[test]
    fn the_section_between_the_pads_is_measured_not_the_whole_footprint() {
        // A mug-like part: a 5 cm body with a handle out along +x at mid height.
        let m = boxes(&[([-0.025, -0.025, 0.0], [0.025, 0.025, 0.09]), ([0.025, -0.005, 0.03], [0.055, 0.005, 0.07])]);
        // Across y at x = 0: the body only.
        let (lo, hi) = section_extent(&m, 1, 0.0, 0.01, 0.04, 0.06).unwrap();
        assert!((hi - lo - 0.05).abs() < 1e-12);
        // Across x through the handle's band: body and handle.
        let (lo, hi) = section_extent(&m, 0, 0.0, 0.01, 0.04, 0.06).unwrap();
        assert!((lo + 0.025).abs() < 1e-12 && (hi - 0.055).abs() < 1e-12, "{lo} {hi}");
    }
}
