//! Demonstrations: the stored program re-grounds to a moved object exactly, a carried
//! object that would sweep through another object is rejected by the swept check, the
//! timed program keeps the limits and clears the scene (checked densely, not by the
//! planner), and an accepted attempt is reproducible and solves its subtask in the twin.

use std::collections::BTreeMap;

use motion::collision::CollisionWorld;
use motion::demo::DemoGenerator;
use motion::program::{Approach, Role};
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

#[test]
fn an_accepted_demonstration_is_reproducible_clear_and_solves_its_subtask() {
    let g = generator("s1", "S1-4");
    let index = g.task_index("S1-4").unwrap();
    let a = g.attempt(index, 5, &BTreeMap::new()).unwrap();
    let report = a.outcome.as_ref().unwrap_or_else(|r| panic!("rejected: {r}"));
    assert!(report.success.success);
    let program = a.program.as_ref().unwrap();
    // Independently of the planner: every 50 Hz step within the limits, the arm clear of
    // the scene between steps (the carried mouse excepted).
    let twin = g.twin(5, &BTreeMap::new()).unwrap();
    let world = CollisionWorld::from_twin(&twin);
    validate::motion(&world, program, &g.settings().limits, "mouse").unwrap();
    // The second run of the same attempt is the same, bit for bit.
    let b = g.attempt(index, 5, &BTreeMap::new()).unwrap();
    assert_eq!(a.program, b.program);
    let (twin_a, ra) = g.replay(&a, &BTreeMap::new(), &mut ()).unwrap();
    let (twin_b, rb) = g.replay(&b, &BTreeMap::new(), &mut ()).unwrap();
    assert!(ra.is_ok() && rb.is_ok());
    assert_eq!(twin_a.state_hash(), twin_b.state_hash());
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
    let model = motion::program::planning_model(&station.model, &g.settings().limits);
    let world = CollisionWorld::from_twin(&nominal);
    for arm in [control::Arm::Left, control::Arm::Right] {
        let task = motion::tasks::CompiledTask { arm, ..g.tasks()[index].clone() };
        let nominal_only = motion::program::make_program(&nominal, &model, &world, &task, &[Approach::Nominal]);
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
    // And it is a demonstration: the attempt passes every validator and solves the task.
    let a = g.attempt(index, 3, &BTreeMap::new()).unwrap();
    let report = a.outcome.as_ref().unwrap_or_else(|r| panic!("rejected: {r}"));
    assert!(report.success.success);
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
