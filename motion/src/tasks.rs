//! Task compilation (paper eq. task_compilation): the scene's ordered subtasks, each
//! with its source object, target anchor and relation resolved to the objects of the
//! twin, and the arm that does it, chosen by reachability: the arm on the source's side
//! if it reaches a top-down pose above both the source and the target, else the other.

use control::Arm;
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sim_twin::Twin;
use sim_twin::scene::Relation;

use crate::kinematics;

/// One subtask, ready for planning.
#[derive(Clone, Debug, PartialEq)]
pub struct CompiledTask {
    /// Paper id (`S1-2`).
    pub id: String,
    /// Instruction.
    pub instruction: String,
    /// Index of the object to move.
    pub source: usize,
    /// Index of the target anchor.
    pub target: usize,
    /// Goal relation.
    pub relation: Relation,
    /// The arm that does it.
    pub arm: Arm,
}

/// Why a task cannot be compiled.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CompileError {
    /// The scene names an object it does not have.
    #[error("task {task}: no object {name:?} in the scene")]
    UnknownObject {
        /// Task id.
        task: String,
        /// The missing name.
        name: String,
    },
    /// Neither arm reaches both ends.
    #[error("task {0}: neither arm reaches above both the source and the target")]
    Unreachable(String),
}

/// A tool pose at `p` (world) looking straight down, the fingers travelling along the
/// horizontal direction at `yaw` rad from world x.
pub fn top_down(p: Vector3<f64>, yaw: f64) -> Isometry3<f64> {
    // Tool z (approach) = world -z, tool x (finger travel) horizontal at `yaw`.
    let x = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let z = -Vector3::z();
    let r = Rotation3::from_basis_unchecked(&[x, z.cross(&x), z]);
    Isometry3::from_parts(Translation3::from(p), UnitQuaternion::from_rotation_matrix(&r))
}

/// Approach tilts about the finger travel, rad: straight down first, towards a side
/// approach last (the Piper reaches far objects only tilted).
pub const TILTS: [f64; 11] = [0.0, 0.25, -0.25, 0.5, -0.5, 0.75, -0.75, 1.0, -1.0, 1.25, -1.25];

/// True when `arm` reaches the tool point `height` m above the top of object `index`
/// with some approach: eight finger directions, each straight down or tilted.
pub fn reaches_above(twin: &Twin, arm: Arm, index: usize, height: f64) -> bool {
    let (lo, hi) = twin.object_aabb(index);
    let c = 0.5 * (lo + hi);
    let model = &twin.station().model;
    // Reachability to a millimetre from a dozen seeds: quick, and as sure as the planner
    // needs before it solves the poses it uses precisely.
    let seeds = &kinematics::seeds(model, &[0.0, 1.2, -1.0, 0.0, 0.5, 0.0])[..12];
    let rough = sim_twin::model::IkOptions {
        position_tolerance: 1e-3,
        rotation_tolerance: 1e-2,
        max_iterations: 150,
        ..Default::default()
    };
    TILTS.iter().any(|tilt| {
        (0..8).any(|k| {
            let down = top_down(Vector3::new(c.x, c.y, hi.z + height), k as f64 * std::f64::consts::PI / 8.0);
            let world = down * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), *tilt);
            let local = twin.station().mount(arm).inverse() * world;
            model.inverse_kinematics(&local, seeds, &rough).is_some()
        })
    })
}

/// The scene's subtasks in order, each with its arm.
pub fn compile(twin: &Twin) -> Result<Vec<CompiledTask>, CompileError> {
    let scene = twin.scene();
    scene
        .spec
        .tasks
        .iter()
        .map(|t| {
            let index = |name: &str| {
                scene
                    .object_index(name)
                    .ok_or_else(|| CompileError::UnknownObject { task: t.id.clone(), name: name.into() })
            };
            let (source, target) = (index(&t.source)?, index(&t.target)?);
            let y = twin.object_pose(source).translation.vector.y;
            // Mounts are at y = +-0.3: the left arm on +y.
            let first = if y >= 0.0 { Arm::Left } else { Arm::Right };
            let other = first.other();
            let arm = [first, other]
                .into_iter()
                .find(|a| reaches_above(twin, *a, source, 0.08) && reaches_above(twin, *a, target, 0.10))
                .ok_or_else(|| CompileError::Unreachable(t.id.clone()))?;
            Ok(CompiledTask {
                id: t.id.clone(),
                instruction: t.instruction.clone(),
                source,
                target,
                relation: t.relation,
                arm,
            })
        })
        .collect()
}
