//! One arm in rapier: links as dynamic bodies joined in a multibody, joints driven by PD position motors.

use nalgebra::{Isometry3, UnitQuaternion};
use rapier3d::prelude::*;

use super::PhysicsState;
use super::convert::{from_vector, to_isometry, to_pose, to_vector, x_onto};
use crate::model::{ArmModel, Primitive};

/// Distance from a finger travel stop (m) within which the stop is always solved; see
/// [`ArmBodies::gate_finger_stops`]. Under its force limit a finger gains at most ~1 mm of
/// travel in one 2 ms step.
pub const FINGER_STOP_MARGIN_M: f64 = 0.002;

/// How the six arm joints move.
///
/// `Servo` (default) treats them as stiff position servos: each joint follows a
/// critically damped second-order response to its target, within velocity and
/// acceleration limits, and the links are kinematic bodies posed by forward
/// kinematics, so objects cannot push the arm back (as with a position-controlled
/// arm) and the solver only handles the fingers, which hang on the hand by
/// prismatic impulse joints. `Motors` makes the whole arm one rapier multibody with
/// force-based PD position motors: contact loads then reach the joints, at several
/// times the cost per step (see `embodirsi bench sim`). The fingers are dynamic,
/// force-limited PD motors in both modes, so grasps hold by friction and can slip.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmDrive {
    /// Kinematic position servos (fast).
    #[default]
    Servo,
    /// Dynamic multibody joints with PD motors.
    Motors,
}

/// Response of the servo drive: natural frequency (rad/s) and limits.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoResponse {
    /// Natural frequency of the critically damped response, rad/s.
    pub omega: f64,
    /// Largest joint acceleration, rad/s^2.
    pub max_acceleration: f64,
    /// Largest joint speed, rad/s.
    pub max_velocity: f64,
}

impl Default for ServoResponse {
    fn default() -> Self {
        ServoResponse { omega: 40.0, max_acceleration: 40.0, max_velocity: 3.0 }
    }
}

/// PD gains of the joint motors (force-based: torques in N*m, forces in N).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorGains {
    /// Arm joint stiffness, N*m/rad.
    pub joint_kp: f32,
    /// Arm joint damping, N*m*s/rad.
    pub joint_kd: f32,
    /// Largest arm joint torque, N*m.
    pub joint_max_torque: f32,
    /// Finger stiffness, N/m.
    pub finger_kp: f32,
    /// Finger damping, N*s/m.
    pub finger_kd: f32,
    /// Largest finger force, N: bounds the squeeze, so grasps can slip.
    pub finger_max_force: f32,
}

impl Default for MotorGains {
    fn default() -> Self {
        MotorGains {
            joint_kp: 400.0,
            joint_kd: 12.0,
            joint_max_torque: 30.0,
            finger_kp: 3000.0,
            finger_kd: 30.0,
            finger_max_force: 10.0,
        }
    }
}

/// The joints of one arm, by drive.
#[derive(Clone, Debug)]
pub enum ArmJoints {
    /// Kinematic links; fingers on impulse joints; the servo state (rad, rad/s) per joint.
    Servo {
        /// The two finger joints.
        fingers: [ImpulseJointHandle; 2],
        /// Joint angles, rad.
        q: [f64; 6],
        /// Joint velocities, rad/s.
        v: [f64; 6],
    },
    /// One multibody: six revolute joints then two fingers.
    Motors(Vec<MultibodyJointHandle>),
}

/// Handles of one arm's bodies and joints, and (servo drive) its joint state.
/// `links[0..6]` follow joints 1..6, `links[6..8]` are the fingers.
#[derive(Clone, Debug)]
pub struct ArmBodies {
    /// The fixed base.
    pub base: RigidBodyHandle,
    /// Moving links.
    pub links: Vec<RigidBodyHandle>,
    /// The joints.
    pub joints: ArmJoints,
    /// Mount pose in the world (f64, for forward kinematics of the servo drive).
    pub mount: Isometry3<f64>,
}

/// Joint readings of one arm.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ArmReading {
    /// Joint angles, rad.
    pub q: [f64; 6],
    /// Joint velocities, rad/s.
    pub dq: [f64; 6],
    /// Finger coordinates, m.
    pub fingers: [f64; 2],
    /// Finger velocities, m/s.
    pub finger_velocities: [f64; 2],
}

fn collider_for(p: &Primitive) -> ColliderBuilder {
    match *p {
        Primitive::Cuboid { half } => ColliderBuilder::cuboid(half.x as f32, half.y as f32, half.z as f32),
        // parry cylinders run along y; URDF ones along z (rotated in `origin_fix`).
        Primitive::Cylinder { radius, half_length } => ColliderBuilder::cylinder(half_length as f32, radius as f32),
        Primitive::Capsule { radius, half_length } => ColliderBuilder::capsule_z(half_length as f32, radius as f32),
        Primitive::Sphere { radius } => ColliderBuilder::ball(radius as f32),
    }
}

fn origin_fix(p: &Primitive) -> UnitQuaternion<f64> {
    match p {
        Primitive::Cylinder { .. } => UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0),
        _ => UnitQuaternion::identity(),
    }
}

fn add_link_colliders(
    state: &mut PhysicsState,
    model_link: &crate::model::LinkModel,
    body: RigidBodyHandle,
    groups: InteractionGroups,
    friction: f32,
) {
    for c in &model_link.collisions {
        let local = c.origin * origin_fix(&c.primitive);
        let collider = collider_for(&c.primitive)
            .position(to_pose(&local))
            .density(0.0)
            .friction(friction)
            .collision_groups(groups);
        state.colliders.insert_with_parent(collider, body, &mut state.bodies);
    }
}

fn mass_properties(link: &crate::model::LinkModel) -> MassProperties {
    // Links without inertial data still need some mass for the solver.
    let mass = link.mass.max(1e-3) as f32;
    let inertia = to_vector(&link.inertia.map(|v| v.max(1e-7)));
    MassProperties::new(to_vector(&link.center_of_mass), mass, inertia)
}

fn finger_joint(finger: &crate::model::FingerJoint, target: f64, gains: &MotorGains) -> GenericJoint {
    let align = x_onto(&finger.axis);
    let (lo, hi) = finger.stops();
    GenericJointBuilder::new(JointAxesMask::LOCKED_PRISMATIC_AXES)
        .local_frame1(to_pose(&(finger.origin * align)))
        .local_frame2(to_pose(&Isometry3::from_parts(Default::default(), align)))
        .limits(JointAxis::LinX, [lo as f32, hi as f32])
        .motor_model(JointAxis::LinX, MotorModel::ForceBased)
        .motor_position(JointAxis::LinX, target as f32, gains.finger_kp, gains.finger_kd)
        .motor_max_force(JointAxis::LinX, gains.finger_max_force)
        .build()
}

/// Builds one arm mounted at `mount` (world frame), at rest at joint angles `q` (rad)
/// and finger coordinates `fingers` (m), holding that pose.
#[allow(clippy::too_many_arguments)] // the arm's full description, each used once
pub fn build_arm(
    state: &mut PhysicsState,
    model: &ArmModel,
    mount: &Isometry3<f64>,
    groups: InteractionGroups,
    q: &[f64; 6],
    fingers: [f64; 2],
    gains: &MotorGains,
    drive: ArmDrive,
) -> ArmBodies {
    let opening = model.fingers[0].opening(fingers[0]);
    let fk = model.forward_kinematics(q, opening);
    let base = state.bodies.insert(RigidBodyBuilder::fixed().pose(to_pose(&(mount * fk.links[0]))));
    add_link_colliders(state, &model.links[0], base, groups, 0.8);

    let mut links = Vec::with_capacity(8);
    for (i, link_model) in model.links.iter().enumerate().skip(1) {
        let finger = i >= 7;
        let builder = if drive == ArmDrive::Servo && !finger {
            RigidBodyBuilder::kinematic_position_based()
        } else {
            RigidBodyBuilder::dynamic()
        };
        let body = state.bodies.insert(
            builder
                .pose(to_pose(&(mount * fk.links[i])))
                .additional_mass_properties(mass_properties(link_model))
                .can_sleep(false)
                // A finger's rotation is locked to the hand by its joint: gyroscopic terms
                // change nothing there and cost a share of every substep.
                .gyroscopic_forces_enabled(!finger),
        );
        // Finger pads grip by friction: give them a high coefficient.
        add_link_colliders(state, link_model, body, groups, if finger { 1.5 } else { 0.6 });
        links.push(body);
    }

    let joints = match drive {
        ArmDrive::Servo => {
            let f = [0, 1].map(|k| {
                let joint = finger_joint(&model.fingers[k], fingers[k], gains);
                state.impulse_joints.insert(links[5], links[6 + k], joint, true)
            });
            ArmJoints::Servo { fingers: f, q: *q, v: [0.0; 6] }
        }
        ArmDrive::Motors => {
            let mut handles = Vec::with_capacity(8);
            for k in 0..6 {
                let j = &model.joints[k];
                let align = x_onto(&j.axis);
                let parent = if k == 0 { base } else { links[k - 1] };
                let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                    .local_frame1(to_pose(&(j.origin * align)))
                    .local_frame2(to_pose(&Isometry3::from_parts(Default::default(), align)))
                    .limits(JointAxis::AngX, [j.lower as f32, j.upper as f32])
                    .motor_model(JointAxis::AngX, MotorModel::ForceBased)
                    .motor_position(JointAxis::AngX, q[k] as f32, gains.joint_kp, gains.joint_kd)
                    .motor_max_force(JointAxis::AngX, gains.joint_max_torque)
                    .build();
                handles.push(insert_multibody(state, parent, links[k], joint));
            }
            for k in 0..2 {
                let joint = finger_joint(&model.fingers[k], fingers[k], gains);
                handles.push(insert_multibody(state, links[5], links[6 + k], joint));
            }
            ArmJoints::Motors(handles)
        }
    };

    let arm = ArmBodies { base, links, joints, mount: *mount };
    if drive == ArmDrive::Motors {
        // The multibody starts at zero coordinates: move it to the requested pose.
        let displacement: Vec<f64> = q.iter().copied().chain(fingers).collect();
        arm.set_multibody_coordinates(state, &displacement);
    }
    arm
}

fn insert_multibody(
    state: &mut PhysicsState,
    parent: RigidBodyHandle,
    child: RigidBodyHandle,
    joint: GenericJoint,
) -> MultibodyJointHandle {
    match state.multibody_joints.insert(parent, child, joint, true) {
        Some(h) => h,
        // Only fails for a joint that would close a loop; a URDF chain has none.
        None => unreachable!("a serial chain never closes a loop"),
    }
}

impl ArmBodies {
    /// The drive of this arm.
    pub fn drive(&self) -> ArmDrive {
        match self.joints {
            ArmJoints::Servo { .. } => ArmDrive::Servo,
            ArmJoints::Motors(_) => ArmDrive::Motors,
        }
    }

    fn set_multibody_coordinates(&self, state: &mut PhysicsState, values: &[f64]) {
        let ArmJoints::Motors(handles) = &self.joints else { return };
        for (k, value) in values.iter().enumerate().take(handles.len()) {
            if let Some((mb, link)) = state.multibody_joints.get_mut(handles[k])
                && let Some(l) = mb.link_mut(link)
            {
                let current = if k < 6 { l.joint.coords()[3] } else { l.joint.coords()[0] };
                l.joint.apply_displacement(&[*value as f32 - current]);
            }
        }
        if let Some((mb, _)) = state.multibody_joints.get_mut(handles[0]) {
            mb.generalized_velocity_mut().fill(0.0);
            mb.forward_kinematics(&state.bodies, true);
            mb.update_rigid_bodies(&mut state.bodies, false);
        }
    }

    /// Before each step of the servo drive: advance every joint's critically damped
    /// response towards `q_target` (rad) by `dt` (s) and pose the kinematic links there.
    /// Does nothing for the motor drive.
    pub fn servo_step(
        &mut self,
        state: &mut PhysicsState,
        model: &ArmModel,
        q_target: &[f64; 6],
        response: &ServoResponse,
        dt: f64,
    ) {
        let ArmJoints::Servo { q, v, .. } = &mut self.joints else { return };
        let (kp, kd) = (response.omega * response.omega, 2.0 * response.omega);
        for k in 0..6 {
            let joint = &model.joints[k];
            let a =
                (kp * (q_target[k] - q[k]) - kd * v[k]).clamp(-response.max_acceleration, response.max_acceleration);
            let vmax =
                if joint.velocity > 0.0 { joint.velocity.min(response.max_velocity) } else { response.max_velocity };
            let mut next_v = (v[k] + a * dt).clamp(-vmax, vmax);
            let mut next_q = q[k] + next_v * dt;
            // Stop at the joint limits instead of integrating through them.
            if next_q > joint.upper || next_q < joint.lower {
                next_q = next_q.clamp(joint.lower, joint.upper);
                next_v = 0.0;
            }
            q[k] = next_q;
            v[k] = next_v;
        }
        let fk = model.forward_kinematics(q, 0.0);
        for k in 0..6 {
            if let Some(body) = state.bodies.get_mut(self.links[k]) {
                body.set_next_kinematic_position(to_pose(&(self.mount * fk.links[k + 1])));
            }
        }
    }

    /// Before each step of the servo drive: each finger's travel stops are solved only while
    /// the finger is within reach of one (within [`FINGER_STOP_MARGIN_M`] plus twice its
    /// travel in `dt` s at its present speed), as rapier does for contacts with its
    /// prediction distance. A stop out of reach cannot act within the step, and its
    /// constraint rows cost ~4 % of a step (rapier rebuilds every joint row each substep).
    /// Holding an object, the fingers sit between the stops; fully open or closed, on them.
    pub fn gate_finger_stops(&self, state: &mut PhysicsState, model: &ArmModel, dt: f64) {
        let ArmJoints::Servo { fingers: handles, .. } = &self.joints else { return };
        let reading = self.read(state, model);
        for (k, (finger, handle)) in model.fingers.iter().zip(handles).enumerate() {
            let (lo, hi) = finger.stops();
            let (c, v) = (reading.fingers[k], reading.finger_velocities[k]);
            let reach = FINGER_STOP_MARGIN_M + 2.0 * v.abs() * dt;
            let near = c - lo < reach || hi - c < reach;
            let on =
                state.impulse_joints.get(*handle).is_some_and(|j| j.data.limit_axes.contains(JointAxesMask::LIN_X));
            if near != on
                && let Some(j) = state.impulse_joints.get_mut(*handle, false)
            {
                if near {
                    j.data.limit_axes.insert(JointAxesMask::LIN_X);
                } else {
                    j.data.limit_axes.remove(JointAxesMask::LIN_X);
                }
            }
        }
    }

    /// Motor targets: joint angles (rad) and finger coordinates (m). In the servo drive
    /// only the finger motors take them (the arm joints follow [`ArmBodies::servo_step`]).
    pub fn set_targets(&self, state: &mut PhysicsState, q: &[f64; 6], fingers: [f64; 2], gains: &MotorGains) {
        match &self.joints {
            ArmJoints::Servo { fingers: handles, .. } => {
                for k in 0..2 {
                    if let Some(j) = state.impulse_joints.get_mut(handles[k], true) {
                        j.data.set_motor_position(JointAxis::LinX, fingers[k] as f32, gains.finger_kp, gains.finger_kd);
                    }
                }
            }
            ArmJoints::Motors(handles) => {
                for k in 0..8 {
                    let (axis, target, kp, kd) = if k < 6 {
                        (JointAxis::AngX, q[k], gains.joint_kp, gains.joint_kd)
                    } else {
                        (JointAxis::LinX, fingers[k - 6], gains.finger_kp, gains.finger_kd)
                    };
                    if let Some((mb, link)) = state.multibody_joints.get_mut(handles[k])
                        && let Some(l) = mb.link_mut(link)
                    {
                        l.joint.data.set_motor_position(axis, target as f32, kp, kd);
                    }
                }
            }
        }
    }

    /// Reads joint coordinates and velocities.
    pub fn read(&self, state: &PhysicsState, model: &ArmModel) -> ArmReading {
        let mut r = ArmReading::default();
        match &self.joints {
            ArmJoints::Servo { q, v, .. } => {
                r.q = *q;
                r.dq = *v;
                let hand = to_isometry(state.bodies[self.links[5]].position());
                let hand_vel = from_vector(state.bodies[self.links[5]].linvel());
                for k in 0..2 {
                    let f = &model.fingers[k];
                    let frame = hand * f.origin;
                    let body = &state.bodies[self.links[6 + k]];
                    let offset = to_isometry(body.position()).translation.vector - frame.translation.vector;
                    let axis = frame.rotation * f.axis.into_inner();
                    r.fingers[k] = offset.dot(&axis);
                    r.finger_velocities[k] = (from_vector(body.linvel()) - hand_vel).dot(&axis);
                }
            }
            ArmJoints::Motors(handles) => {
                for (k, h) in handles.iter().enumerate() {
                    let Some((mb, link_id)) = state.multibody_joints.get(*h) else { continue };
                    let Some(link) = mb.link(link_id) else { continue };
                    let v = mb.joint_velocity(link);
                    let vel = if v.is_empty() { 0.0 } else { v[0] as f64 };
                    if k < 6 {
                        r.q[k] = link.joint.coords()[3] as f64;
                        r.dq[k] = vel;
                    } else {
                        r.fingers[k - 6] = link.joint.coords()[0] as f64;
                        r.finger_velocities[k - 6] = vel;
                    }
                }
            }
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::{Workspace, groups};
    use crate::station::{DEFAULT_SOLVER_ITERATIONS, DEFAULT_STABILIZATION_ITERATIONS};

    /// One Piper arm alone, servo drive, fingers at `fingers` (m).
    fn one_arm(fingers: [f64; 2]) -> (PhysicsState, ArmModel, ArmBodies) {
        let model = crate::ArmKind::Piper.load().unwrap();
        let mut state = PhysicsState::new(0.002, DEFAULT_SOLVER_ITERATIONS, DEFAULT_STABILIZATION_ITERATIONS);
        let groups = InteractionGroups::new(groups::LEFT_ARM, Group::ALL, InteractionTestMode::And);
        let q = [0.0, 1.0, -1.0, 0.0, 0.5, 0.0];
        let arm = build_arm(
            &mut state,
            &model,
            &Isometry3::identity(),
            groups,
            &q,
            fingers,
            &MotorGains::default(),
            ArmDrive::Servo,
        );
        (state, model, arm)
    }

    fn stop_on(state: &PhysicsState, arm: &ArmBodies, k: usize) -> bool {
        let ArmJoints::Servo { fingers, .. } = &arm.joints else { unreachable!("servo arm") };
        state.impulse_joints.get(fingers[k]).is_some_and(|j| j.data.limit_axes.contains(JointAxesMask::LIN_X))
    }

    /// Runs `steps` steps with the finger motors aimed at `targets` (m), stops gated.
    fn run(state: &mut PhysicsState, model: &ArmModel, arm: &ArmBodies, targets: [f64; 2], steps: usize) -> f64 {
        let mut workspace = Workspace::default();
        let mut worst_overshoot: f64 = 0.0;
        for _ in 0..steps {
            arm.set_targets(state, &[0.0; 6], targets, &MotorGains::default());
            arm.gate_finger_stops(state, model, 0.002);
            workspace.step(state);
            let r = arm.read(state, model);
            for (k, f) in model.fingers.iter().enumerate() {
                let (lo, hi) = f.stops();
                worst_overshoot = worst_overshoot.max(lo - r.fingers[k]).max(r.fingers[k] - hi);
            }
        }
        worst_overshoot
    }

    #[test]
    fn finger_stops_are_solved_near_them_and_hold_a_finger_driven_past_them() {
        let model = crate::ArmKind::Piper.load().unwrap();
        let mid = [0, 1].map(|k| model.fingers[k].coordinate(0.5));
        let (mut state, model, arm) = one_arm(mid);
        // Half open: both stops out of reach, not solved.
        run(&mut state, &model, &arm, mid, 50);
        assert!(!stop_on(&state, &arm, 0) && !stop_on(&state, &arm, 1));
        // Driven 1 cm past the open stop at full force: the stop engages in time and holds.
        let beyond = [0, 1].map(|k| {
            let f = &model.fingers[k];
            f.open + 0.01 * (f.open - f.closed).signum()
        });
        let overshoot = run(&mut state, &model, &arm, beyond, 500);
        assert!(stop_on(&state, &arm, 0) && stop_on(&state, &arm, 1));
        assert!(overshoot < 5e-4, "a finger passed its stop by {overshoot} m");
    }
}
