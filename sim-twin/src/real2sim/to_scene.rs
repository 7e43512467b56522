//! A rectified manifest as a twin scene: each reconstructed object becomes a mesh object.

use std::path::Path;

use crate::error::{Result, TwinError};
use crate::scene::spec::{ResetGroupSpec, TaskSpec};
use crate::scene::{ObjectSpec, PoseSpec, SceneSpec, ShapeSpec, SuccessTolerances};

use super::manifest::Manifest;

/// Mass given to reconstructed objects, kg: a reconstruction carries no mass, so the
/// scene file says this explicitly and a user edits it.
pub const DEFAULT_MASS: f64 = 0.1;

/// A colour per category, stable across runs (a small palette indexed by a hash of the name).
fn category_color(category: &str) -> [f64; 3] {
    const PALETTE: [[f64; 3]; 8] = [
        [0.85, 0.25, 0.2],
        [0.2, 0.55, 0.85],
        [0.25, 0.7, 0.3],
        [0.9, 0.75, 0.2],
        [0.6, 0.35, 0.75],
        [0.95, 0.55, 0.15],
        [0.4, 0.4, 0.45],
        [0.2, 0.75, 0.75],
    ];
    let h = category.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    PALETTE[(h % PALETTE.len() as u64) as usize]
}

/// What a reconstruction cannot know: a scene's subtasks and its reset groups, as a TOML
/// file of `[[tasks]]` and `[[reset_groups]]` written as in a scene file.
#[derive(Clone, Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskList {
    /// The subtasks.
    #[serde(default)]
    pub tasks: Vec<TaskSpec>,
    /// The reset groups.
    #[serde(default)]
    pub reset_groups: Vec<ResetGroupSpec>,
}

impl TaskList {
    /// Reads a task list (its names are checked when the scene loads).
    pub fn load(path: &Path) -> Result<TaskList> {
        let text = std::fs::read_to_string(path).map_err(|cause| TwinError::Io { path: path.into(), cause })?;
        toml::from_str(&text).map_err(|e| TwinError::Parse { path: path.into(), message: e.to_string() })
    }

    /// Puts the subtasks and reset groups into `spec`.
    pub fn apply(self, spec: &mut SceneSpec) {
        spec.tasks = self.tasks;
        spec.reset_groups = self.reset_groups;
    }
}

/// The scene of a manifest whose meshes live in `mesh_dir` (paths are written absolute, so
/// the scene file can be saved anywhere). No tasks or reset groups: a [`TaskList`] adds
/// them.
pub fn to_scene(manifest: &Manifest, mesh_dir: &Path) -> SceneSpec {
    let objects = manifest
        .objects
        .iter()
        .map(|o| {
            let file = mesh_dir.join(&o.mesh);
            let file = std::fs::canonicalize(&file).unwrap_or(file);
            ObjectSpec {
                name: o.name.clone(),
                category: o.category.clone(),
                shape: ShapeSpec::Mesh { file: file.display().to_string(), scale: 1.0, data: None },
                mass: DEFAULT_MASS,
                friction: 0.8,
                color: category_color(&o.category),
                pose: PoseSpec { xyz: o.pose.xyz, yaw: o.pose.yaw },
                fixed: false,
            }
        })
        .collect();
    SceneSpec {
        name: manifest.name.clone(),
        title: format!("{} (reconstructed)", manifest.name),
        objects,
        tasks: Vec::new(),
        reset_groups: Vec::new(),
        success: SuccessTolerances::default(),
    }
}
