//! Triangle meshes of the convex primitives that make up objects, links and the table.

use rapier3d::math::{Pose, Vector};

/// A triangle mesh in its body's frame, with one colour (linear RGB, 0..1).
#[derive(Clone, Debug)]
pub struct Mesh {
    /// Triangles as vertex triples, counter-clockwise seen from outside.
    pub triangles: Vec<[Vector; 3]>,
    /// Colour.
    pub color: [f32; 3],
    /// Bounding sphere in the body frame: centre and radius, for frustum culling.
    pub bounds: (Vector, f32),
}

impl Mesh {
    /// A mesh of these triangles and colour, with its bounding sphere.
    pub fn new(triangles: Vec<[Vector; 3]>, color: [f32; 3]) -> Mesh {
        let n = (3 * triangles.len()).max(1) as f32;
        let center = triangles.iter().flatten().copied().sum::<Vector>() / n;
        let radius = triangles.iter().flatten().map(|v| (*v - center).length()).fold(0.0, f32::max);
        Mesh { triangles, color, bounds: (center, radius) }
    }
}

/// Orients every triangle of a convex part outwards (away from `center`).
fn outward(mut tris: Vec<[Vector; 3]>, center: Vector) -> Vec<[Vector; 3]> {
    for t in &mut tris {
        let n = (t[1] - t[0]).cross(t[2] - t[0]);
        let c = (t[0] + t[1] + t[2]) / 3.0;
        if n.dot(c - center) < 0.0 {
            t.swap(1, 2);
        }
    }
    tris
}

fn placed(tris: Vec<[Vector; 3]>, pose: &Pose) -> Vec<[Vector; 3]> {
    tris.into_iter().map(|t| t.map(|v| pose.transform_point(v))).collect()
}

/// A box with half extents `h`, centred at `pose`.
pub fn cuboid(h: Vector, pose: &Pose) -> Vec<[Vector; 3]> {
    let c = |x: f32, y: f32, z: f32| Vector::new(x * h.x, y * h.y, z * h.z);
    let quads = [
        [c(1., -1., -1.), c(1., 1., -1.), c(1., 1., 1.), c(1., -1., 1.)],
        [c(-1., -1., -1.), c(-1., 1., -1.), c(-1., 1., 1.), c(-1., -1., 1.)],
        [c(-1., 1., -1.), c(1., 1., -1.), c(1., 1., 1.), c(-1., 1., 1.)],
        [c(-1., -1., -1.), c(1., -1., -1.), c(1., -1., 1.), c(-1., -1., 1.)],
        [c(-1., -1., 1.), c(1., -1., 1.), c(1., 1., 1.), c(-1., 1., 1.)],
        [c(-1., -1., -1.), c(1., -1., -1.), c(1., 1., -1.), c(-1., 1., -1.)],
    ];
    let tris = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
    placed(outward(tris, Vector::ZERO), pose)
}

/// A prism of `sides` sides standing in for a cylinder along z, centred at `pose`.
pub fn prism(radius: f32, half_height: f32, sides: usize, pose: &Pose) -> Vec<[Vector; 3]> {
    let ring = |z: f32| -> Vec<Vector> {
        (0..sides)
            .map(|k| {
                let a = k as f32 * std::f32::consts::TAU / sides as f32;
                Vector::new(radius * a.cos(), radius * a.sin(), z)
            })
            .collect()
    };
    let (bottom, top) = (ring(-half_height), ring(half_height));
    let mut tris = Vec::with_capacity(4 * sides);
    for k in 0..sides {
        let n = (k + 1) % sides;
        tris.push([bottom[k], bottom[n], top[n]]);
        tris.push([bottom[k], top[n], top[k]]);
        if k > 0 && n > 0 {
            tris.push([top[0], top[k], top[n]]);
            tris.push([bottom[0], bottom[k], bottom[n]]);
        }
    }
    placed(outward(tris, Vector::ZERO), pose)
}

/// A UV sphere of radius `r` at `center`.
pub fn sphere(r: f32, center: Vector) -> Vec<[Vector; 3]> {
    let (rings, segments) = (3usize, 6usize);
    let point = |i: usize, j: usize| {
        let theta = std::f32::consts::PI * i as f32 / rings as f32;
        let phi = std::f32::consts::TAU * j as f32 / segments as f32;
        center + Vector::new(r * theta.sin() * phi.cos(), r * theta.sin() * phi.sin(), r * theta.cos())
    };
    let mut tris = Vec::new();
    for i in 0..rings {
        for j in 0..segments {
            let (a, b, c, d) = (point(i, j), point(i, j + 1), point(i + 1, j + 1), point(i + 1, j));
            if i > 0 {
                tris.push([a, b, c]);
            }
            if i + 1 < rings {
                tris.push([a, c, d]);
            }
        }
    }
    outward(tris, center)
}

/// A capsule between `a` and `b`: an 8-sided prism and two coarse spheres (small on screen).
pub fn capsule(a: Vector, b: Vector, r: f32) -> Vec<[Vector; 3]> {
    let axis = b - a;
    let len = axis.length();
    let rotation = rapier3d::math::Rotation::from_rotation_arc(Vector::Z, axis / len.max(1e-9));
    let pose = Pose::from_parts((a + b) / 2.0, rotation);
    let mut tris = prism(r, len / 2.0, 8, &pose);
    tris.extend(sphere(r, a));
    tris.extend(sphere(r, b));
    tris
}

/// Triangles of a loaded mesh, oriented away from its vertex centroid (right for convex and
/// star-shaped reconstructions, whatever the file's winding).
pub fn from_triangles(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> Vec<[Vector; 3]> {
    let v: Vec<Vector> = vertices.iter().map(|p| Vector::new(p[0] as f32, p[1] as f32, p[2] as f32)).collect();
    let center = v.iter().copied().sum::<Vector>() / v.len().max(1) as f32;
    let tris = triangles
        .iter()
        .filter(|t| t.iter().all(|i| (*i as usize) < v.len()))
        .map(|t| [v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]])
        .collect();
    outward(tris, center)
}

/// An open-top cup (outer wall, inner wall, rim, floor, base) of `sides` sides, frame at
/// the base centre: fewer triangles than its collision parts (one box per wall segment).
pub fn cup(radius: f32, height: f32, wall: f32, sides: usize) -> Vec<[Vector; 3]> {
    let inner = radius - wall;
    let at = |r: f32, k: usize, z: f32| {
        let a = (k % sides) as f32 * std::f32::consts::TAU / sides as f32;
        Vector::new(r * a.cos(), r * a.sin(), z)
    };
    let (floor, base) = (Vector::new(0.0, 0.0, wall), Vector::ZERO);
    let mut tris = Vec::with_capacity(8 * sides);
    for k in 0..sides {
        let n = k + 1;
        let (ob_k, ob_n, ot_k, ot_n) =
            (at(radius, k, 0.0), at(radius, n, 0.0), at(radius, k, height), at(radius, n, height));
        let (ib_k, ib_n, it_k, it_n) =
            (at(inner, k, wall), at(inner, n, wall), at(inner, k, height), at(inner, n, height));
        // Winding is explicit (the cup is not convex): counter-clockwise seen from the side it faces.
        tris.push([ob_k, ob_n, ot_n]);
        tris.push([ob_k, ot_n, ot_k]);
        tris.push([ib_k, it_n, ib_n]);
        tris.push([ib_k, it_k, it_n]);
        tris.push([ot_k, ot_n, it_n]);
        tris.push([ot_k, it_n, it_k]);
        tris.push([floor, ib_k, ib_n]);
        tris.push([base, ob_n, ob_k]);
    }
    tris
}
