//! Sequential planning (appendix eq. si-eq:sequential_planning) of a re-grounded
//! program: each transition is planned from the terminal joint state of the one before,
//! starting at the measured joint state, and the whole is timed at the policy rate
//! (50 Hz) within the joint velocity and acceleration limits.
//!
//! Straight tool motions (approach, lift, carry along the object route, descend,
//! retract) are solved pose by pose along the densified route, each from the previous
//! solution; transit motions (to the pre-grasp, back home) are planned by RRT-Connect.
//! If the carried route has no continuous IK solution the transport falls back to a
//! joint-space plan; the carried object's swept check (`validate`) then judges it.
//! Grasp and place get tight planar fallbacks (a few mm) so that the task relation
//! holds; transit waypoints a broader search (seeds over the joint ranges, 2 cm).

use control::{Arm, JointVector};
use nalgebra::{Isometry3, Translation3, Vector3};
use sim_twin::Twin;
use sim_twin::model::ArmModel;

use crate::collision::CollisionWorld;
use crate::kinematics;
use crate::planner::{self, PlannerOptions};
use crate::program::{Anchor, Program, Role};
use crate::routes;

/// Policy (and recording) rate of the timed program, Hz.
pub const RATE_HZ: f64 = control::POLICY_RATE_HZ;
/// Joint rate (largest joint, rad/s) and acceleration (rad/s^2) of transit motions.
pub const TRANSIT: (f64, f64) = (1.2, 3.0);
/// Of straight tool motions near the objects.
pub const CAREFUL: (f64, f64) = (0.6, 2.0);
/// Of carrying the object.
pub const CARRY: (f64, f64) = (0.9, 2.0);

/// Fractions of a straight approach or lift tried when the whole one has no continuous
/// joint path (route contraction, paper appendix B.2).
pub const CONTRACTIONS: [f64; 3] = [1.0, 0.6, 0.35];

/// One planned motion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Segment {
    /// Home (or wherever the arm is) to the pre-grasp.
    ToPreGrasp,
    /// Pre-grasp to grasp, straight.
    Approach,
    /// The gripper closes.
    Close,
    /// Straight up.
    Lift,
    /// Along the object route to the pre-place.
    Transport,
    /// Straight down to the place pose.
    Descend,
    /// The gripper opens.
    Release,
    /// Straight up from the release.
    Retract,
    /// Back to the home pose.
    Home,
    /// Holding still while the object settles.
    Settle,
    /// Straight up, gripper open, out of the contact a policy left the arm in (a
    /// correction's first motion; never in a demonstration, which starts free). Last in
    /// the list so the other segments keep their planner seeds.
    Retreat,
    /// The arm that does not do the task moves out of the way, up out of contact and
    /// home, while the task's arm holds (a correction's, when a policy left that arm
    /// touching the object or where the task's motion meets it). The one segment whose
    /// path is the other arm's ([`TimedProgram::after_standing_aside`]).
    StandAside,
}

/// A planned segment: the joint path of the moving arm (rad) and what it carries.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedSegment {
    /// Which.
    pub segment: Segment,
    /// Joint configurations along it (dense for straight motions, RRT nodes for transit).
    pub path: Vec<[f64; 6]>,
    /// Gripper opening during it (0 closed .. 1 open).
    pub opening: f64,
    /// True while the object is in the hand.
    pub carrying: bool,
    /// True when the transport fell back to a joint-space plan.
    pub joint_space: bool,
    /// First and last step of the segment in `TimedProgram::steps`.
    pub steps: (usize, usize),
}

/// The program timed at [`RATE_HZ`]: the 14-joint targets a policy would send.
#[derive(Clone, Debug, PartialEq)]
pub struct TimedProgram {
    /// The moving arm.
    pub arm: Arm,
    /// Targets at 50 Hz (ALOHA order; the other arm holds its pose).
    pub steps: Vec<JointVector>,
    /// The segments, in order.
    pub segments: Vec<PlannedSegment>,
    /// The tool-to-object transform while carrying (grasp, object frame).
    pub tcp_in_object: Isometry3<f64>,
    /// Where the object should come to rest (world, re-grounded to the target).
    pub place_pose: Isometry3<f64>,
    /// How far the lift raises the object, m (the grasp's [`crate::grasps::GraspCandidate::lift`]).
    pub lift_m: f64,
    /// Offsets added to `steps` when executed, one per step, or empty for none (a
    /// DART-perturbed demonstration, [`crate::perturb`]: the arm runs `steps + offset`,
    /// the recorded action is `steps`).
    pub perturbation: Vec<JointVector>,
}

impl TimedProgram {
    /// The segment of a kind.
    pub fn segment(&self, which: Segment) -> Option<&PlannedSegment> {
        self.segments.iter().find(|s| s.segment == which)
    }

    /// The perturbation's offset at `step` (zero where there is none).
    pub fn offset_at(&self, step: usize) -> JointVector {
        self.perturbation.get(step).copied().unwrap_or(JointVector::ZERO)
    }

    /// `self` run after `aside` ([`Sequencer::stand_aside`], the other arm's motion out
    /// of the way): `aside`'s steps first, as one [`Segment::StandAside`] whose path is
    /// the other arm's, then this program's segments with their steps shifted.
    pub fn after_standing_aside(mut self, aside: TimedProgram) -> TimedProgram {
        let n = aside.steps.len();
        let path: Vec<[f64; 6]> = aside.segments.iter().flat_map(|s| s.path.iter().copied()).collect();
        for s in &mut self.segments {
            s.steps = (s.steps.0 + n, s.steps.1 + n);
        }
        let first = PlannedSegment {
            segment: Segment::StandAside,
            path,
            opening: 1.0,
            carrying: false,
            joint_space: true,
            steps: (0, n.saturating_sub(1)),
        };
        self.segments.insert(0, first);
        let mut steps = aside.steps;
        steps.extend(self.steps);
        self.steps = steps;
        if !self.perturbation.is_empty() {
            let mut offsets = vec![JointVector::ZERO; n];
            offsets.extend(self.perturbation);
            self.perturbation = offsets;
        }
        self
    }

    /// Duration, s.
    pub fn duration_s(&self) -> f64 {
        self.steps.len() as f64 / RATE_HZ
    }
}

/// Why a re-grounded program could not be planned (the sequential-motion validator).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SequenceError {
    /// A waypoint has no IK solution, even with its fallbacks.
    #[error("the {0:?} waypoint is unreachable after re-grounding")]
    Unreachable(Role),
    /// A straight tool motion has no continuous joint path.
    #[error("no straight joint path for {0:?}")]
    NotStraight(Segment),
    /// The planner found no collision-free transit.
    #[error("{0:?}: {1}")]
    Transit(Segment, planner::PlanError),
}

/// Tight planar fallbacks (grasp, place: 3 and 6 mm) or broader ones (transit: 1, 2 cm).
fn fallbacks(pose: &Isometry3<f64>, broad: bool) -> Vec<Isometry3<f64>> {
    let steps: &[f64] = if broad { &[0.01, 0.02] } else { &[0.003, 0.006] };
    let mut out = vec![*pose];
    for s in steps {
        for (dx, dy) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let t = pose.translation.vector + Vector3::new(dx * s, dy * s, 0.0);
            out.push(Isometry3::from_parts(Translation3::from(t), pose.rotation));
        }
    }
    out
}

/// A segment before timing: which, joint path, gripper opening, carrying, joint-space.
type Draft = (Segment, Vec<[f64; 6]>, f64, bool, bool);

/// A program's waypoints re-grounded to where its objects are now.
struct Regrounded<'p> {
    program: &'p Program,
    source_now: Isometry3<f64>,
    target_now: Isometry3<f64>,
    source_name: String,
}

impl Regrounded<'_> {
    /// The tool pose of waypoint `role`, on the object it is anchored to.
    fn tool(&self, role: Role) -> Option<Isometry3<f64>> {
        self.program
            .waypoint(role)
            .map(|w| w.reground(if w.anchor == Anchor::Source { &self.source_now } else { &self.target_now }))
    }

    /// [`Self::tool`], or unreachable when the program has no such waypoint.
    fn need(&self, role: Role) -> Result<Isometry3<f64>, SequenceError> {
        self.tool(role).ok_or(SequenceError::Unreachable(role))
    }

    /// Where the object is when the tool is at `tcp` with the program's grasp.
    fn object_at(&self, tcp: &Isometry3<f64>) -> Isometry3<f64> {
        tcp * self.program.grasp.tcp_in_object.inverse()
    }
}

/// What sequencing needs of the world.
pub struct Sequencer<'a> {
    /// Planning model (loop joint limits).
    pub model: &'a ArmModel,
    /// The collision world of the scene as measured now.
    pub world: &'a CollisionWorld,
    /// Base pose of the moving arm (world).
    pub mount: Isometry3<f64>,
    /// The 14 joints the program is timed against: the moving arm's entries are the home
    /// it returns to, the other arm's where that arm holds throughout
    /// ([`Sequencer::start_pose`]).
    pub home: JointVector,
    /// Planner seed (per episode).
    pub seed: u64,
}

impl Sequencer<'_> {
    /// [`Sequencer::home`] for a program of `arm` on `twin`: the station's home for `arm`,
    /// the targets in force for the other arm, which holds where it was told to be (after
    /// a reset that is its home; in a correction, where the policy left it). Never a
    /// jump home that no planner checked.
    pub fn start_pose(twin: &Twin, arm: Arm) -> JointVector {
        let mut out = twin.targets();
        let o = arm.offset();
        let n = control::joint::ARM_DOF;
        out.0[o..o + n].copy_from_slice(&twin.station().home.0[o..o + n]);
        out
    }

    fn solve(&self, pose: &Isometry3<f64>, near: &[f64; 6], role: Role) -> Result<[f64; 6], SequenceError> {
        let broad = matches!(role, Role::PreGrasp | Role::Bypass | Role::Retract);
        let to_base = self.mount.inverse();
        fallbacks(pose, broad)
            .iter()
            .find_map(|p| kinematics::solve_quick(self.model, &(to_base * p), near))
            .ok_or(SequenceError::Unreachable(role))
    }

    /// Joint path along tool poses, each solved from the last (`None` on a branch jump).
    fn straight(&self, poses: &[Isometry3<f64>], from: &[f64; 6]) -> Option<Vec<[f64; 6]>> {
        let to_base = self.mount.inverse();
        let mut q = *from;
        let mut out = vec![q];
        for p in poses.iter().skip(1) {
            q = kinematics::solve_continuing(self.model, &(to_base * p), &q, 0.3)?;
            out.push(q);
        }
        Some(out)
    }

    #[allow(clippy::too_many_arguments)]
    fn transit(
        &self,
        world: &CollisionWorld,
        arm: Arm,
        from: &[f64; 6],
        to: &[f64; 6],
        which: Segment,
        opening: f64,
        ignore: &[&str],
    ) -> Result<Vec<[f64; 6]>, SequenceError> {
        let options = PlannerOptions {
            seed: self.seed ^ (which as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
            opening,
            ignore: ignore.iter().map(|s| s.to_string()).collect(),
            ..PlannerOptions::default()
        };
        planner::plan(world, arm, from, to, &options).map_err(|e| SequenceError::Transit(which, e))
    }

    /// Highest the tool rises to get out of contact, m.
    pub const RETREAT_MAX_M: f64 = 0.15;

    /// Where the arm starts from: `q_now` when it is free; else a straight rise of the tool
    /// in 1 cm steps, gripper open, until the arm clears the scene by the planner's
    /// margin (up to [`Self::RETREAT_MAX_M`]).
    fn retreat(&self, arm: Arm, q_now: &[f64; 6]) -> Result<Option<Vec<[f64; 6]>>, SequenceError> {
        let margin = PlannerOptions::default().margin;
        if self.world.clearance(arm, q_now, 1.0, &[]) > margin {
            return Ok(None);
        }
        let start = self.model.forward_kinematics(q_now, 1.0).tcp;
        let mut path = vec![*q_now];
        let mut q = *q_now;
        for cm in 1..=(Self::RETREAT_MAX_M * 100.0).round() as usize {
            let mut up = start;
            // Straight up in the world: the mount's z is the world's (arms stand upright).
            let world_up = self.mount.rotation.inverse() * Vector3::z();
            up.translation.vector += world_up * (cm as f64 * 0.01);
            q = kinematics::solve_continuing(self.model, &up, &q, 0.3)
                .ok_or(SequenceError::NotStraight(Segment::Retreat))?;
            path.push(q);
            if self.world.clearance(arm, &q, 1.0, &[]) > 2.0 * margin {
                return Ok(Some(path));
            }
        }
        Err(SequenceError::NotStraight(Segment::Retreat))
    }

    /// `arm` out of the other arm's way, from its measured joints `q_now` to `to` (rad,
    /// its home): straight up out of any contact, gripper open, then a planned transit
    /// through [`Self::world`] (the other arm an obstacle where it stands). The other
    /// arm holds [`Self::home`]'s entries throughout. `None` when `arm` is within 0.05
    /// rad of `to` in every joint already: there is nothing to stand aside from.
    pub fn stand_aside(
        &self,
        arm: Arm,
        q_now: &[f64; 6],
        to: &[f64; 6],
    ) -> Result<Option<TimedProgram>, SequenceError> {
        if q_now.iter().zip(to).all(|(a, b)| (a - b).abs() < 0.05) {
            return Ok(None);
        }
        let mut segments = Vec::new();
        let retreat = self.retreat(arm, q_now)?;
        let from = retreat.as_ref().and_then(|p| p.last().copied()).unwrap_or(*q_now);
        if let Some(path) = retreat {
            segments.push((Segment::Retreat, path, 1.0, false, false));
        }
        let path = self.transit(self.world, arm, &from, to, Segment::StandAside, 1.0, &[])?;
        segments.push((Segment::Home, path, 1.0, false, false));
        Ok(Some(self.time(arm, segments, Isometry3::identity(), Isometry3::identity())))
    }

    /// Plans `program` re-grounded to the objects' poses in `twin`, from the arm's
    /// measured joints `q_now` (rad); when the arm starts in contact (a correction from
    /// where a policy left it), first straight up out of it.
    pub fn sequence(&self, twin: &Twin, program: &Program, q_now: &[f64; 6]) -> Result<TimedProgram, SequenceError> {
        let arm = program.arm;
        let mut segments = Vec::new();
        let retreat = self.retreat(arm, q_now)?;
        let q_now = &retreat.as_ref().and_then(|p| p.last().copied()).unwrap_or(*q_now);
        if let Some(path) = retreat {
            segments.push((Segment::Retreat, path, 1.0, false, false));
        }
        let scene = Regrounded {
            program,
            source_now: twin.object_pose(program.task.source),
            target_now: twin.object_pose(program.task.target),
            source_name: twin.scene().spec.objects[program.task.source].name.clone(),
        };
        let q_grasp = self.pick(&scene, q_now, &mut segments)?;
        let q_place = self.carry(&scene, &q_grasp, &mut segments)?;
        let place_tcp = scene.need(Role::Place)?;
        self.retract_and_home(&scene, &place_tcp, &q_place, &mut segments)?;
        let place_pose = scene.object_at(&place_tcp);
        let mut timed = self.time(arm, segments, program.grasp.tcp_in_object, place_pose);
        timed.lift_m = program.grasp.lift;
        Ok(timed)
    }

    /// Pick side, anchored at the source: to the pre-grasp, the straight approach and
    /// the close. Returns the joints at the grasp.
    fn pick(
        &self,
        scene: &Regrounded<'_>,
        q_now: &[f64; 6],
        segments: &mut Vec<Draft>,
    ) -> Result<[f64; 6], SequenceError> {
        let grasp = scene.need(Role::Grasp)?;
        // Route contraction: when the straight approach has no continuous joint path, a
        // shorter one (the pre-grasp moved towards the grasp) may.
        // Said as unreachable when no contraction's pre-grasp has an IK solution (a grasp
        // re-grounded to a toppled object), not as a crooked approach.
        let stored_pre = scene.need(Role::PreGrasp)?;
        let mut reached = false;
        let (q_pre, down) = CONTRACTIONS
            .iter()
            .find_map(|f| {
                let pre = grasp.lerp_slerp(&stored_pre, *f);
                let q_pre = self.solve(&pre, q_now, Role::PreGrasp).ok()?;
                reached = true;
                Some((q_pre, self.straight(&routes::densify_segment(&pre, &grasp), &q_pre)?))
            })
            .ok_or(if reached {
                SequenceError::NotStraight(Segment::Approach)
            } else {
                SequenceError::Unreachable(Role::PreGrasp)
            })?;
        let q_grasp = *down.last().unwrap_or(&q_pre);
        let arm = scene.program.arm;
        segments.push((
            Segment::ToPreGrasp,
            self.transit(self.world, arm, q_now, &q_pre, Segment::ToPreGrasp, 1.0, &[])?,
            1.0,
            false,
            false,
        ));
        segments.push((Segment::Approach, down, 1.0, false, false));
        segments.push((Segment::Close, vec![q_grasp], 0.0, true, false));
        Ok(q_grasp)
    }

    /// The object route, from the grasp (the object where it is now) to the place
    /// (re-grounded to the target): lift, transport to the pre-place, descent and
    /// release, each contracted where the stored one has no straight path. Returns the
    /// joints at the place.
    fn carry(
        &self,
        scene: &Regrounded<'_>,
        q_grasp: &[f64; 6],
        segments: &mut Vec<Draft>,
    ) -> Result<[f64; 6], SequenceError> {
        let (program, arm) = (scene.program, scene.program.arm);
        let own = [scene.source_name.as_str()];
        let mut keys = vec![(Role::Grasp, scene.object_at(&scene.need(Role::Grasp)?))];
        for role in [Role::Lift, Role::Bypass, Role::PrePlace, Role::Place] {
            if let Some(t) = scene.tool(role) {
                keys.push((role, scene.object_at(&t)));
            }
        }
        let dense = |keys: &[(Role, Isometry3<f64>)], a: usize, b: usize| -> Vec<Isometry3<f64>> {
            let mut out = vec![keys[a].1];
            for w in keys[a..=b].windows(2) {
                out.extend(routes::densify_segment(&w[0].1, &w[1].1).into_iter().skip(1));
            }
            routes::project_grasp(&out, &program.grasp.tcp_in_object)
        };
        let index = |role: Role| keys.iter().position(|(r, _)| *r == role).ok_or(SequenceError::Unreachable(role));
        let (i_lift, i_pre, i_place) = (index(Role::Lift)?, index(Role::PrePlace)?, index(Role::Place)?);
        // Contraction of the lift likewise: a lower lift pose, the transport from there.
        let stored_lift = keys[i_lift].1;
        let (lift_pose, up) = CONTRACTIONS
            .iter()
            .find_map(|f| {
                let lift = keys[0].1.lerp_slerp(&stored_lift, *f);
                let tools =
                    routes::project_grasp(&routes::densify_segment(&keys[0].1, &lift), &program.grasp.tcp_in_object);
                Some((lift, self.straight(&tools, q_grasp)?))
            })
            .ok_or(SequenceError::NotStraight(Segment::Lift))?;
        keys[i_lift].1 = lift_pose;
        let q_lift = *up.last().unwrap_or(q_grasp);
        segments.push((Segment::Lift, up, 0.0, true, false));
        // A lower pre-place when the carry to the stored one has no straight path.
        let stored_pre_place = keys[i_pre].1;
        let place_object = keys[i_place].1;
        if let Some(f) = CONTRACTIONS.iter().find(|f| {
            let mut k = keys.clone();
            k[i_pre].1 = place_object.lerp_slerp(&stored_pre_place, **f);
            self.straight(&dense(&k, i_lift, i_pre), &q_lift).is_some()
        }) {
            keys[i_pre].1 = place_object.lerp_slerp(&stored_pre_place, *f);
        }
        let (carry, joint_space) = match self.straight(&dense(&keys, i_lift, i_pre), &q_lift) {
            Some(path) => (path, false),
            None => {
                let q_pre_place = self.solve(&scene.need(Role::PrePlace)?, &q_lift, Role::PrePlace)?;
                (self.transit(self.world, arm, &q_lift, &q_pre_place, Segment::Transport, 0.0, &own)?, true)
            }
        };
        let q_pre_place = *carry.last().unwrap_or(&q_lift);
        segments.push((Segment::Transport, carry, 0.0, true, joint_space));
        let place_path = match self.straight(&dense(&keys, i_pre, i_place), &q_pre_place) {
            Some(p) => p,
            None => {
                // Tight planar fallback for the place: the descent from a shifted pre-place.
                let place = scene.need(Role::Place)?;
                let q_place = self.solve(&place, &q_pre_place, Role::Place)?;
                self.straight(&[scene.need(Role::PrePlace)?, place], &q_place)
                    .filter(|p| p.len() == 2)
                    .map(|_| vec![q_pre_place, q_place])
                    .ok_or(SequenceError::NotStraight(Segment::Descend))?
            }
        };
        let q_place = *place_path.last().unwrap_or(&q_pre_place);
        segments.push((Segment::Descend, place_path, 0.0, true, false));
        segments.push((Segment::Release, vec![q_place], 1.0, false, false));
        Ok(q_place)
    }

    /// Straight up from the place if the arm can (contracted if need be), else any free
    /// way there; then home through the scene with the object where it was put.
    fn retract_and_home(
        &self,
        scene: &Regrounded<'_>,
        place_tcp: &Isometry3<f64>,
        q_place: &[f64; 6],
        segments: &mut Vec<Draft>,
    ) -> Result<(), SequenceError> {
        let arm = scene.program.arm;
        let own = [scene.source_name.as_str()];
        let stored_retract = scene.need(Role::Retract)?;
        let straight_up = CONTRACTIONS.iter().find_map(|f| {
            let up = place_tcp.lerp_slerp(&stored_retract, *f);
            self.straight(&routes::densify_segment(place_tcp, &up), q_place)
        });
        let (back, joint_space) = match straight_up {
            Some(path) => (path, false),
            None => {
                let q_up = self.solve(&stored_retract, q_place, Role::Retract)?;
                (self.transit(self.world, arm, q_place, &q_up, Segment::Retract, 1.0, &own)?, true)
            }
        };
        let q_retract = *back.last().unwrap_or(q_place);
        segments.push((Segment::Retract, back, 1.0, false, joint_space));
        let home_q: [f64; 6] = sim_twin::Station::arm_joints(&self.home, arm);
        let placed = self.world.with_moved(&scene.source_name, &scene.source_now, &scene.object_at(place_tcp));
        segments.push((
            Segment::Home,
            self.transit(&placed, arm, &q_retract, &home_q, Segment::Home, 1.0, &[])?,
            1.0,
            false,
            false,
        ));
        segments.push((Segment::Settle, vec![home_q], 1.0, false, false));
        Ok(())
    }

    /// Samples every segment at 50 Hz into 14-joint targets.
    fn time(
        &self,
        arm: Arm,
        segments: Vec<Draft>,
        tcp_in_object: Isometry3<f64>,
        place_pose: Isometry3<f64>,
    ) -> TimedProgram {
        let dt = 1.0 / RATE_HZ;
        let o = arm.offset();
        let mut steps: Vec<JointVector> = Vec::new();
        let mut opening = 1.0;
        let mut planned = Vec::new();
        for (segment, path, open, carrying, joint_space) in segments {
            let first = steps.len();
            let put = |steps: &mut Vec<JointVector>, q: &[f64; 6], g: f64| {
                let mut v = self.home;
                v.0[o..o + 6].copy_from_slice(q);
                v[o + 6] = g;
                steps.push(v);
            };
            match segment {
                Segment::Close | Segment::Release => {
                    // Ramp the gripper within its rate limit, then hold for the contact to settle.
                    let q = path[0];
                    let (ramp, hold) = if segment == Segment::Close { (30, 15) } else { (30, 10) };
                    for k in 1..=ramp {
                        put(&mut steps, &q, opening + (open - opening) * k as f64 / ramp as f64);
                    }
                    for _ in 0..hold {
                        put(&mut steps, &q, open);
                    }
                }
                Segment::Settle => {
                    for _ in 0..50 {
                        put(&mut steps, &path[0], open);
                    }
                }
                Segment::ToPreGrasp | Segment::Home => {
                    let timed = planner::time_parameterize(&path, &[TRANSIT.0; 6], &[TRANSIT.1; 6], dt);
                    for (_, q) in timed.iter().skip(1) {
                        put(&mut steps, q, open);
                    }
                }
                _ => {
                    let (v, a) = if carrying && segment == Segment::Transport { CARRY } else { CAREFUL };
                    let timed = if joint_space {
                        planner::time_parameterize(&path, &[v; 6], &[a; 6], dt).into_iter().map(|(_, q)| q).collect()
                    } else {
                        planner::time_parameterize_path(&path, v, a, dt)
                    };
                    for q in timed.iter().skip(1) {
                        put(&mut steps, q, open);
                    }
                }
            }
            opening = open;
            let last = steps.len().saturating_sub(1).max(first);
            planned.push(PlannedSegment { segment, path, opening: open, carrying, joint_space, steps: (first, last) });
        }
        TimedProgram {
            arm,
            steps,
            segments: planned,
            tcp_in_object,
            place_pose,
            lift_m: crate::routes::LIFT_M,
            perturbation: Vec::new(),
        }
    }
}
