//! Cameras: head and wrist RGB and depth, rasterized on the CPU from the twin's state.
//!
//! The same state renders the same image, bit for bit: the rasterizer is plain f32
//! arithmetic in a fixed order, with no threads.

pub mod camera;
pub mod mesh;
pub mod raster;

use control::Arm;
use rapier3d::math::Pose;
use rapier3d::prelude::RigidBodyHandle;

pub use camera::{Camera, CameraMount, CameraName};
use mesh::Mesh;
pub use raster::Frame;
use raster::Intrinsics;

use crate::error::{Result, TwinError};
use crate::model::Primitive;
use crate::physics::convert::{to_pose, to_vector};
use crate::scene::shapes::Part;
use crate::twin::Twin;

/// Background (floor and walls far away).
const BACKGROUND: [u8; 3] = [52, 56, 64];
const TABLE_COLOR: [f32; 3] = [0.72, 0.6, 0.45];
const LINK_COLOR: [f32; 3] = [0.78, 0.8, 0.82];
const FINGER_COLOR: [f32; 3] = [0.15, 0.15, 0.17];

/// Meshes of everything visible, each attached to a rapier body.
pub struct Renderer {
    items: Vec<(RigidBodyHandle, Mesh)>,
}

fn part_triangles(part: &Part) -> Vec<[rapier3d::math::Vector; 3]> {
    match *part {
        Part::Cuboid { pose, half } => mesh::cuboid(to_vector(&half), &to_pose(&pose)),
        Part::Cylinder { pose, radius, half_height } => {
            mesh::prism(radius as f32, half_height as f32, 16, &to_pose(&pose))
        }
        Part::Sphere { center, radius } => mesh::sphere(radius as f32, to_vector(&center)),
        Part::Capsule { a, b, radius } => mesh::capsule(to_vector(&a), to_vector(&b), radius as f32),
        Part::Mesh { ref data } => mesh::from_triangles(&data.vertices, &data.triangles),
    }
}

fn primitive_triangles(p: &Primitive, pose: &Pose) -> Vec<[rapier3d::math::Vector; 3]> {
    match *p {
        Primitive::Cuboid { half } => mesh::cuboid(to_vector(&half), pose),
        Primitive::Cylinder { radius, half_length } => mesh::prism(radius as f32, half_length as f32, 12, pose),
        Primitive::Capsule { radius, half_length } => {
            let a = pose.transform_point(rapier3d::math::Vector::new(0.0, 0.0, -half_length as f32));
            let b = pose.transform_point(rapier3d::math::Vector::new(0.0, 0.0, half_length as f32));
            mesh::capsule(a, b, radius as f32)
        }
        Primitive::Sphere { radius } => mesh::sphere(radius as f32, pose.translation),
    }
}

impl Renderer {
    /// Meshes of the twin's table, objects and arm links.
    pub fn new(twin: &Twin) -> Renderer {
        let mut items = Vec::new();
        for (i, o) in twin.scene().spec.objects.iter().enumerate() {
            let triangles = match o.shape {
                crate::scene::ShapeSpec::Cup { radius, height, wall } => {
                    mesh::cup(radius as f32, height as f32, wall as f32, 16)
                }
                _ => o.shape.parts().iter().flat_map(part_triangles).collect(),
            };
            let color = o.color.map(|c| c as f32);
            items.push((twin.object_body(i), Mesh::new(triangles, color)));
        }
        let model = &twin.station().model;
        for arm in Arm::BOTH {
            let bodies = twin.arm_bodies(arm);
            let handles = std::iter::once(bodies.base).chain(bodies.links.iter().copied());
            for (k, h) in handles.enumerate() {
                let link = &model.links[k];
                let triangles = link
                    .collisions
                    .iter()
                    .flat_map(|c| primitive_triangles(&c.primitive, &to_pose(&c.origin)))
                    .collect();
                let color = if k >= 7 { FINGER_COLOR } else { LINK_COLOR };
                items.push((h, Mesh::new(triangles, color)));
            }
        }
        // The table last: most of its pixels behind objects then fail the depth test unwritten.
        let half = nalgebra::Vector3::from(twin.station().table.half_extents_m);
        let table = mesh::cuboid(to_vector(&half), &Pose::IDENTITY);
        items.push((twin.table_body(), Mesh::new(table, TABLE_COLOR)));
        Renderer { items }
    }

    /// Triangles in the scene (before back-face culling).
    pub fn triangle_count(&self) -> usize {
        self.items.iter().map(|(_, m)| m.triangles.len()).sum()
    }

    /// World pose of a camera (OpenCV axes) in the twin's current state.
    pub fn camera_pose(twin: &Twin, camera: &Camera) -> Pose {
        match camera.mount {
            CameraMount::World(p) => p,
            CameraMount::Wrist(arm, local) => {
                let links = twin.link_poses(arm);
                let tool = to_pose(&(links[6] * twin.station().model.tcp));
                tool * local
            }
        }
    }

    /// Renders one camera into `frame` (resized if needed).
    pub fn render(&self, twin: &Twin, camera: &Camera, frame: &mut Frame) -> Result<()> {
        camera.check()?;
        if frame.width != camera.width || frame.height != camera.height {
            *frame = Frame::new(camera.width, camera.height);
        }
        frame.clear(BACKGROUND);
        let camera_from_world = Self::camera_pose(twin, camera).inverse();
        let f = camera.height as f32 / 2.0 / (camera.fov_y / 2.0).tan();
        let k = Intrinsics { f, cx: camera.width as f32 / 2.0, cy: camera.height as f32 / 2.0 };
        let bodies = &twin.physics().bodies;
        // Half-extents of the view per unit depth, for culling whole bodies outside the frustum.
        let (tan_x, tan_y) = (camera.width as f32 / 2.0 / f, camera.height as f32 / 2.0 / f);
        for (h, mesh) in &self.items {
            let Some(body) = bodies.get(*h) else { continue };
            let (center, r) = mesh.bounds;
            let c = camera_from_world.transform_point(body.position().transform_point(center));
            let outside = c.z + r < 0.0
                || c.x - r > (c.z + r) * tan_x
                || -c.x - r > (c.z + r) * tan_x
                || c.y - r > (c.z + r) * tan_y
                || -c.y - r > (c.z + r) * tan_y;
            if outside {
                continue;
            }
            raster::draw(frame, &camera_from_world, &k, &mesh.triangles, body.position(), mesh.color);
        }
        frame.finish_depth();
        Ok(())
    }
}

impl Frame {
    /// Writes the RGB image as PNG.
    pub fn write_png(&self, path: &std::path::Path) -> Result<()> {
        let file = std::fs::File::create(path).map_err(|cause| TwinError::Io { path: path.into(), cause })?;
        let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), self.width as u32, self.height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder
            .write_header()
            .map_err(|e| TwinError::Parse { path: path.into(), message: format!("writing PNG: {e}") })?;
        writer
            .write_image_data(&self.rgb)
            .map_err(|e| TwinError::Parse { path: path.into(), message: format!("writing PNG: {e}") })?;
        Ok(())
    }
}
