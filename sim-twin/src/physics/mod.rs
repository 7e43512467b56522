//! The rapier world of the twin: arms as multibodies with PD motors, objects, the table, stepping.

pub mod arm;
pub mod convert;
pub mod hull;
pub mod objects;

use rapier3d::prelude::*;

/// Collision groups: the table, the objects, each arm. An arm never collides with itself.
pub mod groups {
    use rapier3d::prelude::Group;
    /// The table.
    pub const TABLE: Group = Group::GROUP_1;
    /// Scene objects.
    pub const OBJECTS: Group = Group::GROUP_2;
    /// Left arm links.
    pub const LEFT_ARM: Group = Group::GROUP_3;
    /// Right arm links.
    pub const RIGHT_ARM: Group = Group::GROUP_4;
}

/// Everything rapier needs to continue a simulation, and nothing else: cloning it is a snapshot.
#[derive(Clone)]
pub struct PhysicsState {
    /// Gravity, m/s^2 (world z up).
    pub gravity: Vector,
    /// Step size and solver settings.
    pub params: IntegrationParameters,
    /// Islands.
    pub islands: IslandManager,
    /// Broad phase.
    pub broad_phase: DefaultBroadPhase,
    /// Narrow phase (contacts).
    pub narrow_phase: NarrowPhase,
    /// Bodies.
    pub bodies: RigidBodySet,
    /// Colliders.
    pub colliders: ColliderSet,
    /// Impulse joints (unused by the twin; kept for completeness of the state).
    pub impulse_joints: ImpulseJointSet,
    /// The two arms.
    pub multibody_joints: MultibodyJointSet,
    /// Soft bodies (unused).
    pub soft_bodies: SoftBodySet,
}

impl PhysicsState {
    /// An empty world stepping `dt_s` seconds with `solver_iterations` velocity iterations
    /// and `stabilization_iterations` stabilization passes (see
    /// [`crate::station::Station::solver_iterations`] and
    /// [`crate::station::Station::stabilization_iterations`]), z up, sized for table-top objects.
    pub fn new(dt_s: f32, solver_iterations: usize, stabilization_iterations: usize) -> Self {
        let params = IntegrationParameters {
            dt: dt_s,
            // Objects are centimetres to decimetres: tolerances scale with this.
            length_unit: 0.1,
            num_solver_iterations: solver_iterations.max(1),
            num_internal_stabilization_iterations: stabilization_iterations,
            // Stiffer contacts than rapier's 60 Hz-step defaults: at a 2 ms step they hold,
            // and light objects squeezed between the fingers are not pressed out.
            contact_softness: SpringCoefficients { natural_frequency: 100.0, damping_ratio: 10.0 },
            static_contact_softness: SpringCoefficients { natural_frequency: 150.0, damping_ratio: 10.0 },
            // No continuous collision detection: at a 2 ms step nothing in a table-top scene
            // moves a body's thickness per step (a part dropped from 20 cm lands at 2 m/s, 4 mm
            // per step, against a table and shelf boards of 1.5 cm and more), and rapier's
            // automatic CCD pass costs ~4 % of every step checking for it.
            max_ccd_substeps: 0,
            ..IntegrationParameters::default()
        };
        PhysicsState {
            gravity: Vector::new(0.0, 0.0, -9.81),
            params,
            islands: IslandManager::new(),
            broad_phase: DefaultBroadPhase::new(),
            narrow_phase: NarrowPhase::new(),
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
        }
    }
}

/// The pipeline's scratch space: not part of the state (rapier restores exactly without it).
pub struct Workspace {
    pipeline: PhysicsPipeline,
    ccd: CCDSolver,
}

impl Default for Workspace {
    fn default() -> Self {
        Workspace { pipeline: PhysicsPipeline::new(), ccd: CCDSolver::new() }
    }
}

impl Workspace {
    /// Advances `state` by one step of `state.params.dt`.
    pub fn step(&mut self, state: &mut PhysicsState) {
        self.pipeline.step(
            state.gravity,
            &state.params,
            &mut state.islands,
            &mut state.broad_phase,
            &mut state.narrow_phase,
            &mut state.bodies,
            &mut state.colliders,
            &mut state.impulse_joints,
            &mut state.multibody_joints,
            &mut state.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }
}
