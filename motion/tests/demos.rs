//! Demonstrations: the stored program re-grounds to a moved object exactly, a carried
//! object that would sweep through another object is rejected by the swept check, the
//! timed program keeps the limits and clears the scene (checked densely, not by the
//! planner), and an accepted attempt is reproducible and solves its subtask in the twin.

use std::collections::BTreeMap;

use motion::authoring::Approach;
use motion::collision::CollisionWorld;
use motion::demo::DemoGenerator;
use motion::program::Role;
use motion::sequencer::Segment;
use motion::validate::{self, Validator};
use nalgebra::{Isometry3, Translation3, Vector3};
use sim_twin::reset_sampler::ResetRange;
use sim_twin::{ArmKind, Scene, Station};

fn generator(scene: &str, task: &str) -> DemoGenerator {
    let settings = control::LoopConfig::default().validate().unwrap();
    DemoGenerator::for_task(Scene::load(scene).unwrap(), Station::new(ArmKind::Piper).unwrap(), settings, Some(task))
        .unwrap()
}

#[test]
fn the_stored_program_follows_a_reset_object_exactly() {
    let g = generator("s1", "S1-4");
    let index = g.task_index("S1-4").unwrap();
    let program = g.program(index).as_ref().unwrap();
    let task = &g.tasks()[index];
    // A reset moves and turns the mouse; the grasp waypoint moves with it.
    let twin = g.twin(3, &BTreeMap::new()).unwrap();
    let now = twin.object_pose(task.source);
    let grasp = program.waypoint(Role::Grasp).unwrap();
    assert!((now.translation.vector - grasp.anchor_pose.translation.vector).norm() > 1e-3, "the reset moved the mouse");
    let regrounded = grasp.reground(&now);
    let before = grasp.anchor_pose.inverse() * grasp.tcp;
    let after = now.inverse() * regrounded;
    assert!((before.translation.vector - after.translation.vector).norm() < 1e-12);
    assert!(before.rotation.angle_to(&after.rotation) < 1e-12);
    // Place-side waypoints follow the target instead.
    let place = program.waypoint(Role::Place).unwrap();
    let target_now = twin.object_pose(task.target);
    let rel_before = place.anchor_pose.inverse() * place.tcp;
    let rel_after = target_now.inverse() * place.reground(&target_now);
    assert!((rel_before.translation.vector - rel_after.translation.vector).norm() < 1e-12);
}

/// The dense check of `program` that shares no code with `motion::validate`: each
/// joint's position and velocity against its own limit at every 50 Hz step, and the
/// moving arm's exact clearance to the scene every 2 mrad between steps, positive
/// throughout (`source` ignored from the approach on, where the hand closes on it).
#[allow(clippy::needless_range_loop)] // joints are addressed by index, as in the limits
fn independently_clear_and_within_limits(
    world: &CollisionWorld,
    program: &motion::sequencer::TimedProgram,
    limits: &control::JointLimits,
    source: &str,
) {
    let dt = 1.0 / motion::sequencer::RATE_HZ;
    for (k, w) in program.steps.windows(2).enumerate() {
        for j in 0..control::DOF {
            let l = limits.joint(j);
            assert!(w[1][j] >= l.min - 1e-9 && w[1][j] <= l.max + 1e-9, "step {}: joint {j} at {}", k + 1, w[1][j]);
            let rate = (w[1][j] - w[0][j]).abs() / dt;
            assert!(rate <= l.velocity * 1.02, "step {}: joint {j} at {rate} rad/s, limit {}", k + 1, l.velocity);
        }
    }
    let o = program.arm.offset();
    let approach = program.segment(Segment::Approach).map_or(0, |s| s.steps.0);
    for s in &program.segments {
        if matches!(s.segment, Segment::Retreat | Segment::StandAside) {
            continue; // they start in the contact they lead out of
        }
        for k in s.steps.0.max(1)..=s.steps.1 {
            let (a, b) = (&program.steps[k - 1], &program.steps[k]);
            let qa: [f64; 6] = std::array::from_fn(|j| a[o + j]);
            let qb: [f64; 6] = std::array::from_fn(|j| b[o + j]);
            let ignore: &[&str] = if k > approach { &[source] } else { &[] };
            let c = world.segment_clearance(program.arm, &qa, &qb, a[o + 6].min(b[o + 6]), ignore, 0.002);
            assert!(c > 0.0, "{:?} step {k}: the arm touches the scene (clearance {c} m)", s.segment);
        }
    }
}

#[test]
fn accepted_demonstrations_are_reproducible_clear_and_solve_their_subtask() {
    // Over a range of resets, not a chosen one: S1-4 accepts nearly every attempt, and
    // each accepted one must pass the check below.
    let g = generator("s1", "S1-4");
    let index = g.task_index("S1-4").unwrap();
    let mut accepted = 0;
    for seed in 0..5 {
        let a = g.attempt(index, seed, &BTreeMap::new()).unwrap();
        let Ok(report) = a.outcome.as_ref() else { continue };
        accepted += 1;
        assert!(report.success.success, "seed {seed}");
        let program = a.program.as_ref().unwrap();
        // Independently of the planner and of the validator that accepted it: every
        // 50 Hz step within each joint's own position and velocity limits, and the arm
        // clear of the scene between steps by exact distances every 2 mrad (the validator
        // tests freedom every 20 mrad); the mouse may touch the hand from the approach
        // on, as it is grasped.
        let twin = g.twin(seed, &BTreeMap::new()).unwrap();
        let world = CollisionWorld::from_twin(&twin);
        independently_clear_and_within_limits(&world, program, &g.settings().limits, "mouse");
        // The second run of the same attempt is the same, bit for bit.
        let b = g.attempt(index, seed, &BTreeMap::new()).unwrap();
        assert_eq!(a.program, b.program);
        let (twin_a, ra) = g.replay(&a, &BTreeMap::new(), &mut ()).unwrap();
        let (twin_b, rb) = g.replay(&b, &BTreeMap::new(), &mut ()).unwrap();
        assert!(ra.is_ok() && rb.is_ok());
        assert_eq!(twin_a.state_hash(), twin_b.state_hash());
    }
    assert!(accepted >= 4, "{accepted} of 5 S1-4 attempts accepted");
}

/// The dense check can fail: with the basket stood where the hand passes mid-transport,
/// the same accepted program touches the scene.
#[test]
#[should_panic(expected = "the arm touches the scene")]
fn the_dense_check_fails_where_the_scene_is_in_the_way() {
    let g = generator("s1", "S1-4");
    let index = g.task_index("S1-4").unwrap();
    let a = g.attempt(index, 5, &BTreeMap::new()).unwrap();
    let program = a.program.as_ref().unwrap();
    let twin = g.twin(5, &BTreeMap::new()).unwrap();
    let transport = program.segment(Segment::Transport).unwrap();
    let mid = &program.steps[(transport.steps.0 + transport.steps.1) / 2];
    let q = Station::arm_joints(mid, program.arm);
    let hand = twin.station().mount(program.arm) * twin.station().model.forward_kinematics(&q, 0.0).tcp;
    let basket = twin.scene().object_index("basket").unwrap();
    let from = twin.object_pose(basket);
    let to = Isometry3::from_parts(Translation3::from(hand.translation.vector), from.rotation);
    let blocked = CollisionWorld::from_twin(&twin).with_moved("basket", &from, &to);
    independently_clear_and_within_limits(&blocked, program, &g.settings().limits, "mouse");
}

#[test]
fn a_carried_object_that_would_sweep_through_another_is_rejected() {
    let g = generator("s1", "S1-4");
    let index = g.task_index("S1-4").unwrap();
    let task = g.tasks()[index].clone();
    let a = g.attempt(index, 5, &BTreeMap::new()).unwrap();
    let program = a.program.as_ref().unwrap();
    let twin = g.twin(5, &BTreeMap::new()).unwrap();
    let world = CollisionWorld::from_twin(&twin);
    // As planned, the mouse's swept shape is clear.
    validate::swept_object(&twin, &world, program, task.source, task.target).unwrap();
    // Stand the basket where the mouse passes mid-transport: now it would sweep through it.
    let carried = validate::carried_poses(&twin, program);
    let mid = carried.iter().filter(|(s, _)| *s == Segment::Transport).nth(10).map(|(_, p)| *p).unwrap();
    let basket = twin.scene().object_index("basket").unwrap();
    let from = twin.object_pose(basket);
    let to =
        Isometry3::from_parts(Translation3::from(mid.translation.vector - Vector3::new(0.0, 0.0, 0.02)), from.rotation);
    let blocked = world.with_moved("basket", &from, &to);
    let rejection = validate::swept_object(&twin, &blocked, program, task.source, task.target).unwrap_err();
    assert_eq!(rejection.validator, Validator::Mesh);
    assert!(rejection.detail.contains("basket"), "{}", rejection.detail);
}

#[test]
fn a_place_at_the_edge_of_reach_comes_down_from_a_lowered_pre_place() {
    // S3-4: the candy wrapper into the can, 44 cm in front of the right arm. No grasp of
    // the wrapper reaches both the place over the can and 8 cm above it with either arm;
    // the stored program comes down from a lower pre-place, straight over the opening.
    let g = generator("s3", "S3-4");
    let index = g.task_index("S3-4").unwrap();
    let program = g.program(index).as_ref().unwrap_or_else(|e| panic!("no stored program: {e}"));
    let scene = Scene::load("s3").unwrap();
    let station = Station::new(ArmKind::Piper).unwrap();
    let nominal =
        sim_twin::Twin::with_ranges(scene.clone(), station.clone(), 0, &motion::demo::nominal_ranges(&scene)).unwrap();
    let model = motion::authoring::planning_model(&station.model, &g.settings().limits);
    let world = CollisionWorld::from_twin(&nominal);
    for arm in [control::Arm::Left, control::Arm::Right] {
        let task = motion::tasks::CompiledTask { arm, ..g.tasks()[index].clone() };
        let nominal_only = motion::authoring::make_program(&nominal, &model, &world, &task, &[Approach::Nominal]);
        assert!(nominal_only.is_err(), "{arm:?} reaches the nominal pre-place");
    }
    let place = program.waypoint(Role::Place).unwrap().tcp;
    let pre = program.waypoint(Role::PrePlace).unwrap().tcp;
    let rise = pre.translation.vector - place.translation.vector;
    assert!(rise.xy().norm() < 1e-9, "straight above: {rise:?}");
    assert!(
        motion::routes::LOWER_PRE_PLACES_M.iter().any(|h| (rise.z - h).abs() < 1e-9),
        "a lowered pre-place: {} m",
        rise.z
    );
    // And it makes demonstrations: attempts over a range of resets pass every validator
    // and solve the task.
    for seed in 0..3 {
        let a = g.attempt(index, seed, &BTreeMap::new()).unwrap();
        let report = a.outcome.as_ref().unwrap_or_else(|r| panic!("seed {seed} rejected: {r}"));
        assert!(report.success.success, "seed {seed}");
    }
}

/// The largest tilt (rad from the world vertical) object `source` reaches in a run.
struct Tilt {
    source: usize,
    max: f64,
}

impl motion::execute::TickObserver for Tilt {
    fn observe(
        &mut self,
        twin: &sim_twin::Twin,
        _: &control::TickRecord,
        _: usize,
    ) -> Result<(), motion::execute::ObserverError> {
        let up = twin.object_pose(self.source).rotation * Vector3::z();
        self.max = self.max.max(up.angle(&Vector3::z()));
        Ok(())
    }
}

#[test]
fn a_bottle_is_carried_and_set_down_upright() {
    // S3-1: the soda bottle (13 cm tall) onto the shelf. The left arm reaches its middle
    // only from the side at a steep downward tilt, where the palm meets the bottle's upper
    // edge before the pads close and tips it; carried tilted, it fell over on the shelf.
    // Screening keeps the palm clear of the part, so the bottle is held near its top.
    let g = generator("s3", "S3-1");
    let index = g.task_index("S3-1").unwrap();
    let source = g.tasks()[index].source;
    for seed in [12, 13] {
        let a = g.attempt(index, seed, &BTreeMap::new()).unwrap();
        assert!(a.accepted(), "seed {seed}: {:?}", a.outcome.as_ref().err());
        let mut tilt = Tilt { source, max: 0.0 };
        let (twin, outcome) = g.replay(&a, &BTreeMap::new(), &mut tilt).unwrap();
        assert!(outcome.is_ok());
        assert!(tilt.max < 0.3, "seed {seed}: the bottle tilted {:.2} rad on the way", tilt.max);
        let up = twin.object_pose(source).rotation * Vector3::z();
        assert!(up.angle(&Vector3::z()) < 0.15, "seed {seed}: it ends {:.2} rad from upright", up.angle(&Vector3::z()));
    }
}

#[test]
fn a_bottle_beyond_the_task_arms_reach_is_repaired_with_the_other_arm() {
    // S3-1's stored program is the right arm's: the left arm, nearer, reaches the bottle
    // only from above, and that program plans on the nominal scene but tips the bottle
    // over on the shelf, so it is not the one stored (a stored program must execute).
    let g = generator("s3", "S3-1");
    let index = g.task_index("S3-1").unwrap();
    assert_eq!(g.tasks()[index].arm, control::Arm::Right);
    let scene = Scene::load("s3").unwrap();
    // The ranges below fix each reset (nominal, then the corner), so the seed draws nothing.
    let nominal = g.attempt(index, 0, &motion::demo::nominal_ranges(&scene)).unwrap();
    assert!(nominal.accepted() && !nominal.repaired, "{:?}", nominal.outcome.err());
    // At the far corner of the bottle's reset range the right arm no longer reaches it:
    // the repair plans it with the left arm, and that demonstration is accepted.
    let corner = ResetRange { x: [0.03, 0.03], y: [0.02, 0.02], yaw: [0.0, 0.0] };
    let ranges = BTreeMap::from([("bottle".to_string(), corner)]);
    let a = g.attempt(index, 0, &ranges).unwrap();
    let stored = a.stored_rejection.as_ref().expect("the stored program fails at the corner");
    assert_eq!(stored.validator, Validator::Planning, "{stored}");
    assert!(a.repaired);
    assert_eq!(a.program.as_ref().unwrap().arm, control::Arm::Left);
    assert!(a.accepted(), "{:?}", a.outcome.err());
    // Without repair the same attempt is rejected by the planning validator, unrepaired.
    let g = g.without_repair();
    let b = g.attempt(index, 0, &ranges).unwrap();
    assert!(!b.repaired && !b.accepted() && b.program.is_none());
    assert_eq!(b.outcome.as_ref().unwrap_err().validator, Validator::Planning);
    assert!(g.attempt(index, 0, &motion::demo::nominal_ranges(&scene)).unwrap().accepted());
}

#[test]
fn a_correction_picks_a_knocked_over_bottle_up_from_above_and_sets_it_on_the_shelf() {
    // A policy that knocks the soda bottle over leaves it lying beside the left arm. The
    // stored grasp, from above near its top, carried to the lying bottle (eq.
    // recovery_grasp), would come at it from below the table; the correction instead grasps it across its middle from above with the
    // nearer arm and puts it on the shelf lying down, which the predicate accepts.
    let g = generator("s3", "S3-1");
    let index = g.task_index("S3-1").unwrap();
    let task = g.tasks()[index].clone();
    let mut twin = g.twin(1, &BTreeMap::new()).unwrap();
    let lying = Isometry3::from_parts(
        Translation3::new(0.3, 0.276, 0.028),
        nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_4)
            * nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2),
    );
    twin.place_object(task.source, &lying);
    for _ in 0..100 {
        twin.step();
    }
    let pose = twin.object_pose(task.source);
    assert!((pose.rotation * Vector3::z()).z.abs() < 0.05, "it lies on its side: {pose:?}");
    let stored = g.program(index).as_ref().unwrap();
    let carried = (pose * stored.grasp.tcp_in_object).rotation * Vector3::z();
    assert!(carried.z > 0.0, "the stored grasp, carried along, approaches upwards: {carried:?}");
    let (plan, probed) = g.plan_correction(&twin, index, 1, true).unwrap();
    assert!(probed > 1, "the stored grasp, re-grounded, does not plan");
    assert_eq!(plan.arm, control::Arm::Left);
    let approach = (pose * plan.tcp_in_object).rotation * Vector3::z();
    assert!(approach.z < -0.8, "from above: {approach:?}");
    let spec = twin.scene().spec.tasks[index].clone();
    let settings = control::LoopConfig::default().validate().unwrap();
    let report = motion::execute::execute(&mut twin, &settings, &plan, &spec, task.source, &mut ()).unwrap();
    assert!(report.success.success, "{}", report.success.reason);
    let up = twin.object_pose(task.source).rotation * Vector3::z();
    assert!(up.z.abs() < 0.3, "it lies on the shelf: {up:?}");
}

#[test]
fn a_correction_holds_the_other_arm_where_the_policy_left_it_and_plans_around_it() {
    // The policy left the left arm raised over the table; S3-1's correction is the right
    // arm's. The left arm holds the pose it was told (no unplanned jump home), the right
    // arm's motion keeps clear of it, and the task completes.
    use control::Robot;
    let g = generator("s3", "S3-1");
    let index = g.task_index("S3-1").unwrap();
    let task = g.tasks()[index].clone();
    assert_eq!(task.arm, control::Arm::Right);
    let mut twin = g.twin(1, &BTreeMap::new()).unwrap();
    // The same reset left alone for as long: the objects settle a little either way.
    let mut alone = g.twin(1, &BTreeMap::new()).unwrap();
    let home = twin.station().home;
    let mut raised = home;
    raised.0[..6].copy_from_slice(&[0.4, 0.8, -0.6, 0.0, 0.3, 0.0]);
    for k in 1..=1000 {
        twin.write_command(&control::JointCommand::position(home.lerp(&raised, k as f64 / 1000.0))).unwrap();
        twin.step();
        alone.step();
    }
    for i in 0..twin.scene().spec.objects.len() {
        let moved = (twin.object_pose(i).translation.vector - alone.object_pose(i).translation.vector).norm();
        assert!(moved < 1e-4, "object {i} moved {moved} m as the left arm rose");
    }
    let (plan, _) = g.plan_correction(&twin, index, 1, true).unwrap();
    assert_eq!(plan.arm, control::Arm::Right);
    assert!(plan.steps.iter().all(|v| v.0[..7] == raised.0[..7]), "the left arm holds where it was told");
    let world = CollisionWorld::from_twin(&twin);
    let scene: Vec<&str> = twin.scene().spec.objects.iter().map(|o| o.name.as_str()).chain(["table"]).collect();
    let o = control::Arm::Right.offset();
    let nearest = plan
        .steps
        .iter()
        .map(|v| world.clearance(control::Arm::Right, &v.0[o..o + 6].try_into().unwrap(), v[o + 6], &scene))
        .fold(f64::INFINITY, f64::min);
    assert!(nearest > 0.01, "the right arm passes {nearest} m from the left");
    let spec = twin.scene().spec.tasks[index].clone();
    let settings = control::LoopConfig::default().validate().unwrap();
    let report = motion::execute::execute(&mut twin, &settings, &plan, &spec, task.source, &mut ()).unwrap();
    assert!(report.success.success, "{}", report.success.reason);
}

/// The moving arm's measured joints at every step's first tick.
struct Joints(Vec<control::JointVector>);

impl motion::execute::TickObserver for Joints {
    fn observe(
        &mut self,
        _: &sim_twin::Twin,
        record: &control::TickRecord,
        step: usize,
    ) -> Result<(), motion::execute::ObserverError> {
        if self.0.len() == step {
            self.0.push(record.state.position);
        }
        Ok(())
    }
}

#[test]
fn a_perturbed_demonstration_detours_its_reach_only_and_keeps_the_clean_targets() {
    let clean = generator("s1", "S1-4");
    let index = clean.task_index("S1-4").unwrap();
    let sigma = 0.03;
    let perturbed = generator("s1", "S1-4").with_perturbation(motion::perturb::ReachPerturbation { sigma_rad: sigma });
    let seed = 6;
    let a = clean.attempt(index, seed, &BTreeMap::new()).unwrap();
    let b = perturbed.attempt(index, seed, &BTreeMap::new()).unwrap();
    assert!(a.accepted() && b.accepted(), "{:?} {:?}", a.outcome.err(), b.outcome.as_ref().err());
    let (pa, pb) = (a.program.as_ref().unwrap(), b.program.as_ref().unwrap());
    // The labels are the same program; only the executed offsets differ.
    assert_eq!(pa.steps, pb.steps);
    assert!(pa.perturbation.is_empty());
    assert_eq!(pb.perturbation.len(), pb.steps.len());
    let reach = (pb.segment(Segment::ToPreGrasp).unwrap().steps.0, pb.segment(Segment::Approach).unwrap().steps.1);
    let o = pb.arm.offset();
    let mut peak: f64 = 0.0;
    for (s, v) in pb.perturbation.iter().enumerate() {
        for j in 0..control::DOF {
            let moving_joint = (o..o + 6).contains(&j);
            if !moving_joint || s <= reach.0 || s >= reach.1 {
                assert!(v[j].abs() < 1e-9, "step {s} joint {j}: {} outside the reach's arm joints", v[j]);
            }
            peak = peak.max(v[j].abs());
        }
    }
    assert!(peak > 0.2 * sigma && peak < 5.0 * sigma, "peak offset {peak} rad for sigma {sigma}");
    // The arm ran off the clean path mid-reach and is back by the grasp.
    let (mut ja, mut jb) = (Joints(Vec::new()), Joints(Vec::new()));
    let (_, ra) = clean.replay(&a, &BTreeMap::new(), &mut ja).unwrap();
    let (twin_b, rb) = perturbed.replay(&b, &BTreeMap::new(), &mut jb).unwrap();
    assert!(ra.is_ok() && rb.is_ok());
    let mid = (reach.0 + reach.1) / 2;
    assert!(ja.0[mid].max_abs_diff(&jb.0[mid]) > 0.1 * peak, "the detour did not move the arm");
    let after_close = pb.segment(Segment::Close).unwrap().steps.1;
    let arm_off = (o..o + 6).map(|j| (ja.0[after_close][j] - jb.0[after_close][j]).abs()).fold(0.0, f64::max);
    assert!(arm_off < 0.005, "the arm is {arm_off} rad off the clean run after the close");
    // And it replays bit for bit, like any attempt.
    let (twin_c, _) = perturbed.replay(&b, &BTreeMap::new(), &mut ()).unwrap();
    assert_eq!(twin_b.state_hash(), twin_c.state_hash());
}

#[test]
fn a_detour_that_moves_an_object_before_the_grasp_is_rejected() {
    // S3-3's snack bag lies beside the soda bottle; this attempt's wide detour (0.1 rad
    // per joint) knocks the bottle aside on its way to the grasp. Its clean
    // labels would no longer match the scene the cameras saw, so execution rejects it.
    let perturbed = generator("s3", "S3-3").with_perturbation(motion::perturb::ReachPerturbation { sigma_rad: 0.1 });
    let index = perturbed.task_index("S3-3").unwrap();
    // The seed is one found by searching attempts for a detour that meets the bottle: a
    // reset where the defect shows, not a typical one.
    let a = perturbed.attempt(index, 7_936_369_698_846_276_615, &BTreeMap::new()).unwrap();
    let why = a.outcome.as_ref().expect_err("a detour that moved the bottle was accepted");
    assert!(why.validator == Validator::Exec && why.detail.starts_with("detour:"), "{why}");
    assert!(why.detail.contains("soda_bottle"), "{why}");
    // Without the detour the same reset is a demonstration.
    let clean = generator("s3", "S3-3");
    assert!(clean.attempt(index, 7_936_369_698_846_276_615, &BTreeMap::new()).unwrap().accepted());
}

/// S3-1 with the bottle reset to (`dx`, `dy`) from nominal and the right arm driven, as a
/// policy might, from home to step `at` of the nominal program: the generator, the task's
/// index, the twin there and how far, m, the bottle moved meanwhile.
fn s3_1_right_hand_left_at(
    dx: f64,
    dy: f64,
    at: impl Fn(&motion::sequencer::TimedProgram) -> usize,
) -> (DemoGenerator, usize, sim_twin::Twin, f64) {
    use control::Robot;
    let g = generator("s3", "S3-1");
    let index = g.task_index("S3-1").unwrap();
    let source = g.tasks()[index].source;
    assert_eq!(g.tasks()[index].arm, control::Arm::Right);
    let scene = g.twin(0, &BTreeMap::new()).unwrap().scene().clone();
    let nominal = g.attempt(index, 0, &motion::demo::nominal_ranges(&scene)).unwrap().program.unwrap();
    let target = nominal.steps[at(&nominal)];
    let far = ResetRange { x: [dx, dx], y: [dy, dy], yaw: [0.0, 0.0] };
    let mut twin = g.twin(0, &BTreeMap::from([("bottle".to_string(), far)])).unwrap();
    let start = twin.object_pose(source);
    let home = twin.station().home;
    for k in 1..=600 {
        twin.write_command(&control::JointCommand::position(home.lerp(&target, (k as f64 / 500.0).min(1.0)))).unwrap();
        twin.step();
    }
    let moved = (twin.object_pose(source).translation.vector - start.translation.vector).norm();
    (g, index, twin, moved)
}

#[test]
fn a_correction_moves_the_arm_the_policy_left_in_the_way_home_first() {
    // The bottle stands beyond the right arm's reach (x +3 cm); the policy's right hand
    // came in on its nominal path, pushed the bottle along and stayed beside it. Neither
    // arm's programs plan with the right arm held there, so the correction first takes
    // the right arm up and home (a planned motion, the left arm still), then the left arm
    // grasps the bottle and sets it on the shelf.
    let (g, index, mut twin, pushed) =
        s3_1_right_hand_left_at(0.03, -0.01, |p| p.segment(Segment::Approach).unwrap().steps.1 + 40);
    let task = g.tasks()[index].clone();
    let home = twin.station().home;
    assert!(pushed > 0.02, "the hand pushed the bottle {pushed} m");

    let (plan, probed) = g.plan_correction(&twin, index, 1, true).unwrap();
    assert_eq!(plan.arm, control::Arm::Left);
    let aside = &plan.segments[0];
    assert_eq!(aside.segment, Segment::StandAside, "only the last resort plans here");
    assert!(probed > 1, "the stored program alone did not do");
    let (l, r) = (control::Arm::Left.offset(), control::Arm::Right.offset());
    let held = plan.steps[0];
    for v in &plan.steps[..=aside.steps.1] {
        assert_eq!(v.0[l..l + 6], held.0[l..l + 6], "the left arm holds while the right one moves");
    }
    let after = plan.steps[aside.steps.1];
    for j in 0..6 {
        assert!((after[r + j] - home[r + j]).abs() < 1e-9, "the right arm is home before the left arm moves");
    }
    assert!(plan.steps[aside.steps.1 + 1..].iter().all(|v| v.0[r..r + 6] == home.0[r..r + 6]));
    let spec = twin.scene().spec.tasks[index].clone();
    let settings = control::LoopConfig::default().validate().unwrap();
    let report = motion::execute::execute(&mut twin, &settings, &plan, &spec, task.source, &mut ()).unwrap();
    assert!(report.success.success, "{}", report.success.reason);
}

#[test]
fn a_correction_moves_an_arm_touching_the_object_aside_before_the_other_grasps_it() {
    // The right hand stopped short of the bottle beyond its reach, within a centimetre of
    // it. Held there, it would hold the bottle back as the left arm lifts it, which no
    // validator models; so it stands aside first, and the left arm completes the task.
    let (g, index, mut twin, moved) = s3_1_right_hand_left_at(0.03, 0.02, |p| {
        (p.segment(Segment::ToPreGrasp).unwrap().steps.1 + p.segment(Segment::Approach).unwrap().steps.1) / 2
    });
    let task = g.tasks()[index].clone();
    assert!(moved < 0.002, "the bottle still stands where it was put ({moved} m)");
    let m = twin.measured_state().position;
    let right: [f64; 6] = std::array::from_fn(|j| m[control::Arm::Right.offset() + j]);
    let gap = CollisionWorld::from_twin(&twin).clearance_to(control::Arm::Right, &right, m[13], "soda_bottle");
    assert!(gap < motion::demo::HOLD_CLEAR_M, "the right hand is {gap} m from the bottle");

    let (plan, _) = g.plan_correction(&twin, index, 1, true).unwrap();
    assert_eq!((plan.arm, plan.segments[0].segment), (control::Arm::Left, Segment::StandAside));
    let spec = twin.scene().spec.tasks[index].clone();
    let settings = control::LoopConfig::default().validate().unwrap();
    let report = motion::execute::execute(&mut twin, &settings, &plan, &spec, task.source, &mut ()).unwrap();
    assert!(report.success.success, "{}", report.success.reason);
}
