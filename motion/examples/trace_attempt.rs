//! Traces one demonstration attempt: the stored program, then every 25th step of its
//! execution (object and tool position, finger contact). For tuning grasps and routes.
//!
//! `cargo run -p motion --example trace_attempt -- s3 S3-1 [seed]`

use std::collections::BTreeMap;

use motion::demo::DemoGenerator;
use motion::execute::{ObserverError, TickObserver};
use sim_twin::{ArmKind, Scene, Station, Twin};

struct Trace {
    source: usize,
    arm: control::Arm,
}

impl TickObserver for Trace {
    fn observe(&mut self, twin: &Twin, record: &control::TickRecord, step: usize) -> Result<(), ObserverError> {
        if step.is_multiple_of(25) && record.state.time_ns.is_multiple_of(20_000_000) {
            let o = twin.object_pose(self.source).translation.vector;
            let q = sim_twin::Station::arm_joints(&record.state.position, self.arm);
            let tcp = twin.station().mount(self.arm) * twin.station().model.forward_kinematics(&q, 0.0).tcp;
            let t = tcp.translation.vector;
            let g = record.state.position[self.arm.offset() + 6];
            let c = record.command.position[self.arm.offset() + 6];
            println!(
                "step {step:4}  object ({:.3} {:.3} {:.3})  hand ({:.3} {:.3} {:.3})  gripper {g:.2} cmd {c:.2} {:?} touch {} v {:.3} tilt {:.3}",
                o.x,
                o.y,
                o.z,
                t.x,
                t.y,
                t.z,
                record.source,
                twin.fingers_touch(self.arm, self.source),
                twin.object_velocity(self.source).norm(),
                (twin.object_pose(self.source).rotation * nalgebra::Vector3::z()).angle(&nalgebra::Vector3::z())
            );
        }
        Ok(())
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let scene = Scene::load(args.get(1).map_or("s1", |s| s.as_str()))?;
    let task = args.get(2).cloned().unwrap_or_else(|| "S1-1".into());
    // A seed, or `kN` for attempt N of a collection seeded 0 (as `bench collect` runs them).
    let seed: u64 = match args.get(3) {
        Some(a) if a.starts_with('k') => motion::demo::attempt_seed(0, &task, a[1..].parse()?),
        Some(a) => a.parse()?,
        None => 0,
    };
    let settings = control::LoopConfig::default().validate()?;
    let generator = DemoGenerator::new(scene, Station::new(ArmKind::Piper)?, settings)?;
    let index = generator.task_index(&task)?;
    match generator.program(index) {
        Ok(p) => {
            println!(
                "program: arm {:?}, grasp {:?} span {:.3} quality {:.2}, upright {}",
                p.arm, p.grasp.kind, p.grasp.span, p.grasp.quality, p.upright
            );
            let t = p.grasp.tcp_in_object;
            println!("  tcp in object {:?} rpy {:?}", t.translation.vector.as_slice(), t.rotation.euler_angles());
        }
        Err(e) => println!("no stored program: {e}"),
    }
    {
        let t = generator.tasks()[index].clone();
        let twin = generator.twin(seed, &BTreeMap::new())?;
        let world = motion::collision::CollisionWorld::from_twin(&twin);
        let model = motion::authoring::planning_model(&twin.station().model, &generator.settings().limits);
        // Screening starts from the pose `make_programs` uses.
        let near = [0.0, 1.5, -1.5, 0.0, 0.8, 0.0];
        // The other arm's screen too: a task's arm is the one whose program was stored.
        let other = t.arm.other();
        let (passed, rejected) = motion::grasps::screen(&twin, &model, &world, other, t.source, &near, 3);
        let mut reasons = BTreeMap::new();
        for r in &rejected {
            *reasons.entry(r.as_str()).or_insert(0) += 1;
        }
        println!("task arm {:?}; other arm {other:?}: {} passed, rejected {reasons:?}", t.arm, passed.len());
        let (ok, rejected) = motion::grasps::screen(&twin, &model, &world, t.arm, t.source, &near, 3);
        println!(
            "screen: {} passed (qualities {:?}); rejected in order: {:?}",
            ok.len(),
            ok.iter().map(|g| g.grasp.quality).collect::<Vec<_>>(),
            &rejected[..rejected.len().min(30)]
        );
        match motion::authoring::make_programs(&twin, &model, &world, &t, 8) {
            Ok(v) => println!("fresh programs on this reset: {}", v.len()),
            Err(e) => println!("fresh programs on this reset: none ({e})"),
        }
    }
    let attempt = generator.attempt(index, seed, &BTreeMap::new())?;
    println!(
        "attempt: repaired {} (stored: {:?}), outcome {:?}",
        attempt.repaired,
        attempt.stored_rejection,
        attempt.outcome.as_ref().map(|r| &r.success.reason)
    );
    if let Some(p) = &attempt.program {
        for s in &p.segments {
            println!("  {:?} steps {:?} joint_space {}", s.segment, s.steps, s.joint_space);
        }
        let source = generator.tasks()[index].source;
        let mut trace = Trace { source, arm: p.arm };
        let _ = generator.replay(&attempt, &BTreeMap::new(), &mut trace)?;
    }
    Ok(())
}
