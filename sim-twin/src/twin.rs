//! The twin: a scene and a dual-arm station in rapier, driven through [`control::Robot`] in lockstep.

use std::collections::BTreeMap;

use control::{Arm, FaultSet, JointCommand, JointVector, Robot, RobotState};
use nalgebra::{Isometry3, Vector3};
use rapier3d::prelude::*;

use crate::error::Result;
use crate::physics::arm::{ArmBodies, ArmDrive, build_arm};
use crate::physics::convert::{from_vector, to_isometry, to_pose};
use crate::physics::hull::BoxedHull;
use crate::physics::objects::{build_object, build_table};
use crate::physics::{PhysicsState, Workspace, groups};
use crate::reset_sampler::{ResetRange, ResetSample, sample};
use crate::scene::Scene;
use crate::station::Station;

/// Physics step of the twin, s (the control loop's default tick).
pub const PHYSICS_DT_S: f64 = 0.002;
/// Time objects settle after a reset before the episode starts, s.
pub const SETTLE_S: f64 = 0.3;

/// Everything needed to continue the twin exactly: restore it to probe candidates
/// without advancing the simulation (paper sec. 3.3.2).
#[derive(Clone)]
pub struct TwinSnapshot {
    state: PhysicsState,
    arms: [ArmBodies; 2],
    time_ns: u64,
    pending_ns: u64,
    targets: JointVector,
    enabled: bool,
}

/// The simulation twin.
pub struct Twin {
    scene: Scene,
    station: Station,
    state: PhysicsState,
    workspace: Workspace,
    arms: [ArmBodies; 2],
    objects: Vec<RigidBodyHandle>,
    table: RigidBodyHandle,
    dt_ns: u64,
    time_ns: u64,
    pending_ns: u64,
    targets: JointVector,
    enabled: bool,
    reset: ResetSample,
    /// Targets in force at each physics step, while logging (see [`Twin::log_commands`]).
    command_log: Option<Vec<JointVector>>,
}

/// Errors of the twin as a robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TwinRobotError {
    /// A command arrived while the drives were disabled.
    #[error("command while the drives are disabled")]
    Disabled,
}

fn arm_groups(arm: Arm) -> InteractionGroups {
    let (own, other) = match arm {
        Arm::Left => (groups::LEFT_ARM, groups::RIGHT_ARM),
        Arm::Right => (groups::RIGHT_ARM, groups::LEFT_ARM),
    };
    InteractionGroups::new(own, groups::TABLE | groups::OBJECTS | other, InteractionTestMode::And)
}

impl Twin {
    /// A twin of `scene` with `station`, reset with `seed` inside the scene's ranges and settled.
    pub fn new(scene: Scene, station: Station, seed: u64) -> Result<Twin> {
        Self::with_ranges(scene, station, seed, &BTreeMap::new())
    }

    /// As [`Twin::new`], with restricted reset ranges for some groups.
    pub fn with_ranges(
        scene: Scene,
        station: Station,
        seed: u64,
        ranges: &BTreeMap<String, ResetRange>,
    ) -> Result<Twin> {
        let reset = sample(&scene, seed, ranges)?;
        let (state, arms, objects, table) = Self::build(&scene, &station, &reset);
        let mut twin = Twin {
            targets: station.home,
            scene,
            station,
            state,
            workspace: Workspace::default(),
            arms,
            objects,
            table,
            dt_ns: (PHYSICS_DT_S * 1e9) as u64,
            time_ns: 0,
            pending_ns: 0,
            enabled: true,
            reset,
            command_log: None,
        };
        twin.settle();
        Ok(twin)
    }

    fn build(
        scene: &Scene,
        station: &Station,
        reset: &ResetSample,
    ) -> (PhysicsState, [ArmBodies; 2], Vec<RigidBodyHandle>, RigidBodyHandle) {
        let mut state =
            PhysicsState::new(PHYSICS_DT_S as f32, station.solver_iterations, station.stabilization_iterations);
        let table = build_table(&mut state, &station.table);
        let poses = reset.object_poses(scene);
        let objects = scene
            .spec
            .objects
            .iter()
            .zip(&poses)
            .enumerate()
            .map(|(i, (o, p))| build_object(&mut state, o, p, i))
            .collect();
        let opening = station.home[control::joint::GRIPPERS[0]];
        let fingers = station.finger_coordinates(opening);
        let arms = Arm::BOTH.map(|arm| {
            let q = Station::arm_joints(&station.home, arm);
            build_arm(
                &mut state,
                &station.model,
                station.mount(arm),
                arm_groups(arm),
                &q,
                fingers,
                &station.gains,
                station.drive,
            )
        });
        (state, arms, objects, table)
    }

    /// Lets objects come to rest with the arms holding their pose; the clock restarts at 0.
    fn settle(&mut self) {
        let steps = (SETTLE_S / PHYSICS_DT_S).round() as usize;
        for _ in 0..steps {
            self.step();
        }
        self.time_ns = 0;
        self.pending_ns = 0;
    }

    /// The joint state a read would return now (positions, velocities, efforts), without
    /// the `&mut` of [`Robot::read_state`]: for planners and checks between ticks.
    pub fn measured_state(&self) -> RobotState {
        let mut s = RobotState { time_ns: self.time_ns, ..RobotState::default() };
        let g = &self.station.gains;
        for arm in Arm::BOTH {
            let r = self.arms[arm_index(arm)].read(&self.state, &self.station.model);
            let o = arm.offset();
            for k in 0..6 {
                s.position[o + k] = r.q[k];
                s.velocity[o + k] = r.dq[k];
                // The PD motor's torque: what a current sensor on the drive would report.
                let tau = g.joint_kp as f64 * (self.targets[o + k] - r.q[k]) - g.joint_kd as f64 * r.dq[k];
                s.effort[o + k] = tau.clamp(-(g.joint_max_torque as f64), g.joint_max_torque as f64);
            }
            let finger = &self.station.model.fingers[0];
            let gi = o + control::joint::GRIPPER_IN_ARM;
            s.position[gi] = finger.opening(r.fingers[0]);
            s.velocity[gi] = r.finger_velocities[0] / (finger.open - finger.closed);
            let target = finger.coordinate(self.targets[gi]);
            let force = g.finger_kp as f64 * (target - r.fingers[0]) - g.finger_kd as f64 * r.finger_velocities[0];
            // Squeeze force (N) of the finger motor; positive when closing on something.
            s.effort[gi] = -(force * (finger.open - finger.closed).signum())
                .clamp(-(g.finger_max_force as f64), g.finger_max_force as f64);
        }
        s
    }

    /// The joint targets in force (ALOHA order, rad and gripper 0..1): the last command,
    /// or the station's home after a reset. Where each arm holds when nothing else is sent.
    pub fn targets(&self) -> JointVector {
        self.targets
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// The station.
    pub fn station(&self) -> &Station {
        &self.station
    }

    /// What the last reset drew.
    pub fn reset_sample(&self) -> &ResetSample {
        &self.reset
    }

    /// Simulated time since the reset, ns.
    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    /// The rapier state (read-only), for cameras and training tools.
    pub fn physics(&self) -> &PhysicsState {
        &self.state
    }

    /// Advances one physics step.
    pub fn step(&mut self) {
        if self.station.drive == ArmDrive::Servo {
            for arm in Arm::BOTH {
                // A disabled servo holds still, as a braked drive.
                let i = arm_index(arm);
                let target = if self.enabled {
                    Station::arm_joints(&self.targets, arm)
                } else {
                    self.arms[i].read(&self.state, &self.station.model).q
                };
                self.arms[i].servo_step(
                    &mut self.state,
                    &self.station.model,
                    &target,
                    &self.station.servo,
                    PHYSICS_DT_S,
                );
                self.arms[i].gate_finger_stops(&mut self.state, &self.station.model, PHYSICS_DT_S);
            }
        }
        if let Some(log) = &mut self.command_log {
            log.push(self.targets);
        }
        self.workspace.step(&mut self.state);
        self.time_ns += self.dt_ns;
    }

    /// Starts logging the joint targets in force at every physics step, so that an
    /// episode driven here can be replayed through another path (the CAN emulator) step
    /// for step. Not for the real-time loop: the log grows by one vector per step.
    pub fn log_commands(&mut self) {
        self.command_log = Some(Vec::new());
    }

    /// The targets logged since [`Twin::log_commands`] (logging stops).
    pub fn take_command_log(&mut self) -> Vec<JointVector> {
        self.command_log.take().unwrap_or_default()
    }

    /// World pose of object `index` (its frame at the bottom-face centre). Training tools only.
    pub fn object_pose(&self, index: usize) -> Isometry3<f64> {
        to_isometry(self.state.bodies[self.objects[index]].position())
    }

    /// Every object's world pose, named (position m, quaternion x, y, z, w): what a log's
    /// or a live view's `/tf` shows of the scene.
    pub fn named_object_poses(&self) -> Vec<(String, [f64; 3], [f64; 4])> {
        (0..self.objects.len())
            .map(|i| {
                let p = self.object_pose(i);
                let (t, q) = (p.translation.vector, p.rotation);
                (self.scene().spec.objects[i].name.clone(), [t.x, t.y, t.z], [q.i, q.j, q.k, q.w])
            })
            .collect()
    }

    /// Puts object `index` at `pose` (world frame, its bottom-face centre), at rest:
    /// for what-if probes of the planners and for tests that need an object where no
    /// reset puts it (lying on its side, say). Training tools only; a real scene is never
    /// rearranged this way.
    pub fn place_object(&mut self, index: usize, pose: &Isometry3<f64>) {
        let body = &mut self.state.bodies[self.objects[index]];
        body.set_position(to_pose(pose), true);
        body.set_linvel(Vector::ZERO, true);
        body.set_angvel(Vector::ZERO, true);
    }

    /// Resets the scene's objects (not the arms) to the draw of `seed` inside the scene's
    /// ranges, at rest: what a person does between two trials on the robot, and what
    /// the emulator does for them. Returns the draw; [`Twin::reset_sample`] is it after.
    pub fn reset_objects(&mut self, seed: u64) -> Result<&ResetSample> {
        let reset = sample(&self.scene, seed, &BTreeMap::new())?;
        for (i, pose) in reset.object_poses(&self.scene).iter().enumerate() {
            self.place_object(i, pose);
        }
        self.reset = reset;
        Ok(&self.reset)
    }

    /// Linear velocity of object `index`, m/s.
    pub fn object_velocity(&self, index: usize) -> Vector3<f64> {
        from_vector(self.state.bodies[self.objects[index]].linvel())
    }

    /// World-frame bounding box of object `index`: (min, max) corners, m.
    pub fn object_aabb(&self, index: usize) -> (Vector3<f64>, Vector3<f64>) {
        let body = &self.state.bodies[self.objects[index]];
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for c in body.colliders() {
            let collider = &self.state.colliders[*c];
            // The exact box of a boxed hull, not the looser one the broad phase uses.
            let aabb = match collider.shape().as_shape::<BoxedHull>() {
                Some(boxed) => boxed.hull().aabb(collider.position()),
                None => collider.compute_aabb(),
            };
            lo = lo.inf(&from_vector(aabb.mins));
            hi = hi.sup(&from_vector(aabb.maxs));
        }
        (lo, hi)
    }

    fn bodies_touch(&self, a: RigidBodyHandle, b: RigidBodyHandle) -> bool {
        let ca = self.state.bodies[a].colliders();
        let cb = self.state.bodies[b].colliders();
        ca.iter().any(|x| {
            cb.iter().any(|y| self.state.narrow_phase.contact_pair(*x, *y).is_some_and(|p| p.has_any_active_contact()))
        })
    }

    /// True when objects `a` and `b` are in contact.
    pub fn objects_touch(&self, a: usize, b: usize) -> bool {
        self.bodies_touch(self.objects[a], self.objects[b])
    }

    /// True when object `index` touches the table.
    pub fn object_touches_table(&self, index: usize) -> bool {
        self.bodies_touch(self.objects[index], self.table)
    }

    /// True when both fingers of `arm` touch object `index` (a grasp by contact).
    pub fn fingers_touch(&self, arm: Arm, index: usize) -> bool {
        let a = &self.arms[arm_index(arm)];
        a.links[6..8].iter().all(|f| self.bodies_touch(*f, self.objects[index]))
    }

    /// World pose of each link of `arm` (base, six links, two fingers).
    pub fn link_poses(&self, arm: Arm) -> Vec<Isometry3<f64>> {
        let a = &self.arms[arm_index(arm)];
        std::iter::once(a.base)
            .chain(a.links.iter().copied())
            .map(|h| to_isometry(self.state.bodies[h].position()))
            .collect()
    }

    /// The rapier body of object `index`.
    pub fn object_body(&self, index: usize) -> RigidBodyHandle {
        self.objects[index]
    }

    /// The table's body.
    pub fn table_body(&self) -> RigidBodyHandle {
        self.table
    }

    /// The bodies and joints of one arm.
    pub fn arm_bodies(&self, arm: Arm) -> &ArmBodies {
        &self.arms[arm_index(arm)]
    }

    /// Saves the full state.
    pub fn snapshot(&self) -> TwinSnapshot {
        TwinSnapshot {
            state: self.state.clone(),
            arms: self.arms.clone(),
            time_ns: self.time_ns,
            pending_ns: self.pending_ns,
            targets: self.targets,
            enabled: self.enabled,
        }
    }

    /// Restores a state saved by [`Twin::snapshot`] of this twin.
    pub fn restore(&mut self, snapshot: &TwinSnapshot) {
        self.state = snapshot.state.clone();
        self.arms = snapshot.arms.clone();
        self.workspace = Workspace::default();
        self.time_ns = snapshot.time_ns;
        self.pending_ns = snapshot.pending_ns;
        self.targets = snapshot.targets;
        self.enabled = snapshot.enabled;
    }

    /// A hash of every body's pose and velocity and every joint coordinate (FNV-1a over the f32 bits).
    pub fn state_hash(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |x: f32| {
            for b in x.to_bits().to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x100_0000_01b3);
            }
        };
        for (_, body) in self.state.bodies.iter() {
            let p = body.position();
            for v in [
                p.translation.x,
                p.translation.y,
                p.translation.z,
                p.rotation.x,
                p.rotation.y,
                p.rotation.z,
                p.rotation.w,
            ] {
                eat(v);
            }
            let (l, a) = (body.linvel(), body.angvel());
            for v in [l.x, l.y, l.z, a.x, a.y, a.z] {
                eat(v);
            }
        }
        for arm in &self.arms {
            let r = arm.read(&self.state, &self.station.model);
            for v in r.q.iter().chain(&r.fingers) {
                eat(*v as f32);
            }
        }
        eat(self.time_ns as f32);
        h
    }

    fn apply_targets(&mut self) {
        let on = self.station.gains;
        let gains = if self.enabled {
            on
        } else {
            // Drives off: no stiffness, a little damping, as a powered-down joint.
            crate::physics::arm::MotorGains { joint_kp: 0.0, joint_kd: 0.5, finger_kp: 0.0, finger_kd: 0.5, ..on }
        };
        for arm in Arm::BOTH {
            let q = Station::arm_joints(&self.targets, arm);
            let opening = self.targets[arm.offset() + control::joint::GRIPPER_IN_ARM];
            let fingers = self.station.finger_coordinates(opening);
            self.arms[arm_index(arm)].set_targets(&mut self.state, &q, fingers, &gains);
        }
    }
}

fn arm_index(arm: Arm) -> usize {
    match arm {
        Arm::Left => 0,
        Arm::Right => 1,
    }
}

/// The twin as a robot. Positions and velocities are the joints' own; efforts are what a
/// drive's current sensor would show for the configured PD gains (joint torque from the
/// tracking error, clamped to the torque limit; the gripper reports its squeeze force in N).
/// In the servo drive this is a model of the drive, not a physics measurement: contact
/// loads on the links do not show in it (they do with `ArmDrive::Motors`).
impl Robot for Twin {
    type Error = TwinRobotError;

    fn read_state(&mut self) -> std::result::Result<RobotState, Self::Error> {
        Ok(self.measured_state())
    }

    fn write_command(&mut self, command: &JointCommand) -> std::result::Result<(), Self::Error> {
        if !self.enabled {
            return Err(TwinRobotError::Disabled);
        }
        self.targets = command.position;
        self.apply_targets();
        Ok(())
    }

    fn enable(&mut self) -> std::result::Result<(), Self::Error> {
        self.enabled = true;
        self.apply_targets();
        Ok(())
    }

    fn disable(&mut self) -> std::result::Result<(), Self::Error> {
        self.enabled = false;
        self.apply_targets();
        Ok(())
    }

    fn faults(&self) -> FaultSet {
        FaultSet::NONE
    }

    fn advance_time(&mut self, dt_ns: u64) {
        self.pending_ns += dt_ns;
        while self.pending_ns >= self.dt_ns {
            self.pending_ns -= self.dt_ns;
            self.step();
        }
    }
}
