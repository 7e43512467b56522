//! The TOML form of a scene: objects, tasks, reset groups and success tolerances.

use serde::{Deserialize, Serialize};

/// A scene file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    /// Short id (`s1_office`).
    pub name: String,
    /// Human title.
    #[serde(default)]
    pub title: String,
    /// Objects on the table.
    pub objects: Vec<ObjectSpec>,
    /// The subtasks of the scene (paper table si-tab:task_definitions).
    #[serde(default)]
    pub tasks: Vec<TaskSpec>,
    /// Reset groups with their admissible ranges (paper appendix A.1).
    #[serde(default)]
    pub reset_groups: Vec<ResetGroupSpec>,
    /// Tolerances of the success predicates.
    #[serde(default)]
    pub success: SuccessTolerances,
}

/// One object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Unique name (`green_cup`).
    pub name: String,
    /// Category (`cup`, `marker`), for attribution and reports.
    #[serde(default)]
    pub category: String,
    /// Collision (and rendering) shape.
    pub shape: ShapeSpec,
    /// Mass, kg (ignored when `fixed`).
    #[serde(default = "default_mass")]
    pub mass: f64,
    /// Coulomb friction coefficient.
    #[serde(default = "default_friction")]
    pub friction: f64,
    /// Linear RGB colour in [0, 1].
    #[serde(default = "default_color")]
    pub color: [f64; 3],
    /// Initial pose: the object's frame sits at the centre of its bottom face.
    pub pose: PoseSpec,
    /// True for furniture that never moves (shelf).
    #[serde(default)]
    pub fixed: bool,
}

fn default_mass() -> f64 {
    0.1
}
fn default_friction() -> f64 {
    0.8
}
fn default_color() -> [f64; 3] {
    [0.6, 0.6, 0.6]
}

/// A pose on the table: position of the bottom-face centre (m, world frame) and yaw (rad, about z).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    /// Position, m.
    pub xyz: [f64; 3],
    /// Rotation about z, rad.
    #[serde(default)]
    pub yaw: f64,
}

/// Axis of an elongated shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// Along x (lying on the table).
    X,
    /// Along y (lying on the table).
    Y,
    /// Along z (upright).
    #[default]
    Z,
}

/// Shapes, all with their frame at the centre of the bottom face (m).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ShapeSpec {
    /// A box of full size x, y, z.
    Box {
        /// Full extents.
        size: [f64; 3],
    },
    /// An upright cylinder.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Height.
        height: f64,
    },
    /// A sphere.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// A capsule (pens, markers, carrots), total length including the caps.
    Capsule {
        /// Radius.
        radius: f64,
        /// Total length.
        length: f64,
        /// Axis of the capsule.
        #[serde(default)]
        axis: Axis,
    },
    /// An open-top cylindrical container (cup, pen holder, can, bowl).
    Cup {
        /// Outer radius.
        radius: f64,
        /// Outer height.
        height: f64,
        /// Wall and bottom thickness.
        wall: f64,
    },
    /// An open-top box container (basket, green box, metal box).
    Tray {
        /// Outer full extents.
        size: [f64; 3],
        /// Wall and bottom thickness.
        wall: f64,
    },
    /// A triangle mesh from an OBJ file (a reconstruction), relative to the scene file;
    /// its frame is the object frame. Collides by convex decomposition.
    Mesh {
        /// OBJ file.
        file: String,
        /// Uniform scale applied to the vertices.
        #[serde(default = "unit_scale")]
        scale: f64,
        /// The loaded mesh (filled when the scene is loaded).
        #[serde(skip)]
        data: Option<std::sync::Arc<MeshData>>,
    },
}

fn unit_scale() -> f64 {
    1.0
}

/// A loaded triangle mesh, scaled, in the object frame (m).
#[derive(Clone, Debug, PartialEq)]
pub struct MeshData {
    /// Vertices.
    pub vertices: Vec<[f64; 3]>,
    /// Triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
    /// Bounding box corners.
    pub min: [f64; 3],
    /// Bounding box corners.
    pub max: [f64; 3],
}

/// Most vertices a scene mesh may have (a decimated reconstruction has a few thousand).
pub const MAX_MESH_VERTICES: usize = 200_000;

/// Most triangles a scene mesh may have.
pub const MAX_MESH_TRIANGLES: usize = 400_000;

/// Thinnest a mesh may be across its narrowest direction, m: a flat or degenerate mesh
/// has no volume to collide with (and parry's decomposition fails on it).
pub const MIN_MESH_THICKNESS_M: f64 = 5e-4;

impl MeshData {
    /// Loads an OBJ file, triangulated and scaled; its counts and indices are checked
    /// before the mesh is built (see [`MeshData::check_size`] for its extent).
    pub fn load_obj(path: &std::path::Path, scale: f64) -> Result<MeshData, String> {
        let at = |m: String| format!("{}: {m}", path.display());
        let options = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
        let (models, _) = tobj::load_obj(path, &options).map_err(|e| at(e.to_string()))?;
        let vertex_count: usize = models.iter().map(|m| m.mesh.positions.len() / 3).sum();
        let triangle_count: usize = models.iter().map(|m| m.mesh.indices.len() / 3).sum();
        if vertex_count > MAX_MESH_VERTICES || triangle_count > MAX_MESH_TRIANGLES {
            return Err(at(format!(
                "{vertex_count} vertices and {triangle_count} triangles: at most {MAX_MESH_VERTICES} and \
                 {MAX_MESH_TRIANGLES} (decimate the reconstruction)"
            )));
        }
        let mut vertices = Vec::with_capacity(vertex_count);
        let mut triangles = Vec::with_capacity(triangle_count);
        for m in &models {
            let base = vertices.len();
            let count = m.mesh.positions.len() / 3;
            vertices.extend(
                m.mesh
                    .positions
                    .chunks_exact(3)
                    .map(|p| [p[0] as f64 * scale, p[1] as f64 * scale, p[2] as f64 * scale]),
            );
            for t in m.mesh.indices.chunks_exact(3) {
                if t.iter().any(|&i| i as usize >= count) {
                    return Err(at(format!("a face refers to vertex {t:?} of {count}")));
                }
                // Within MAX_MESH_VERTICES: the sum fits u32.
                triangles.push([t[0], t[1], t[2]].map(|i| (base + i as usize) as u32));
            }
        }
        if vertices.len() < 4 || triangles.is_empty() || vertices.iter().flatten().any(|v| !v.is_finite()) {
            return Err(at("needs at least 4 finite vertices and one face".into()));
        }
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        for v in &vertices {
            for k in 0..3 {
                min[k] = min[k].min(v[k]);
                max[k] = max[k].max(v[k]);
            }
        }
        let mesh = MeshData { vertices, triangles, min, max };
        mesh.check_size().map_err(at)?;
        Ok(mesh)
    }

    /// Checks the scaled mesh's extent: at most [`super::shapes::MAX_OBJECT_SIZE_M`] along
    /// every axis, and at least [`MIN_MESH_THICKNESS_M`] thick across its flattest direction
    /// (the smallest spread of its vertices about their centre).
    pub fn check_size(&self) -> Result<(), String> {
        let most = super::shapes::MAX_OBJECT_SIZE_M;
        let extent: [f64; 3] = std::array::from_fn(|k| self.max[k] - self.min[k]);
        if extent.iter().any(|e| !(e.is_finite() && *e <= most)) {
            return Err(format!("scaled, the mesh spans {extent:?} m: at most {most} m a side (is `scale` right?)"));
        }
        let n = self.vertices.len() as f64;
        let centre = self.vertices.iter().fold(nalgebra::Vector3::zeros(), |c, v| c + nalgebra::Vector3::from(*v) / n);
        let spread = self.vertices.iter().fold(nalgebra::Matrix3::zeros(), |m, v| {
            let d = nalgebra::Vector3::from(*v) - centre;
            m + d * d.transpose() / n
        });
        // The standard deviation across the flattest direction; a box of thickness t has t / sqrt(12).
        let thinnest = spread.symmetric_eigenvalues().min().max(0.0).sqrt() * 12f64.sqrt();
        if thinnest < MIN_MESH_THICKNESS_M {
            return Err(format!(
                "the mesh is flat or degenerate ({:.2e} m thick across its flattest direction, at least \
                 {MIN_MESH_THICKNESS_M} m)",
                thinnest
            ));
        }
        Ok(())
    }
}

/// Spatial relation of a task's goal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Relation {
    /// Resting on the target's top, within its footprint.
    OnTopOf,
    /// Resting within the target container's interior.
    Inside,
}

/// One subtask.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Id as in the paper (`S1-2`).
    pub id: String,
    /// Language instruction.
    pub instruction: String,
    /// Object to move.
    pub source: String,
    /// Anchor of the goal.
    pub target: String,
    /// Goal relation.
    pub relation: Relation,
}

/// Members that share one sampled planar transform on reset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResetGroupSpec {
    /// Group name.
    pub name: String,
    /// Object names.
    pub members: Vec<String>,
    /// Admissible x offset range, m.
    pub x: [f64; 2],
    /// Admissible y offset range, m.
    pub y: [f64; 2],
    /// Admissible yaw range about the group's centre, rad.
    #[serde(default)]
    pub yaw: [f64; 2],
}

/// Tolerances of the success predicates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuccessTolerances {
    /// Inside: how far (m) the source's centre may lie beyond the container's inner walls.
    pub inside_margin: f64,
    /// On top: how far (m) the source's centre may lie beyond the target's footprint.
    pub footprint_margin: f64,
    /// On top: largest gap (m) between the source's bottom and the target's top.
    pub support_gap: f64,
    /// Both: largest speed (m/s) of a source that counts as resting.
    pub rest_speed: f64,
}

impl Default for SuccessTolerances {
    fn default() -> Self {
        SuccessTolerances { inside_margin: 0.005, footprint_margin: 0.0, support_gap: 0.01, rest_speed: 0.05 }
    }
}
