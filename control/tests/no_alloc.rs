//! A tick allocates nothing: a counting global allocator watches thousands of ticks
//! that exercise chunks, handovers, gates, the limiter, the watchdog, faults, e-stop and full queues.

use std::collections::HashSet;

use control::{
    ActionChunk, ControlInput, ControlLoop, DecisionKind, FaultSet, IdealRobot, JointVector, LockstepPacer,
    LoopChannels, LoopConfig, MonitorDecision, OperatorTarget, Pacer, Robot, RunMode, Source, StopCause,
};
use counting_alloc::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn chunk(start_step: u64, amplitude: f64) -> ActionChunk {
    let mut targets = [JointVector::splat(0.3); 50];
    for (i, t) in targets.iter_mut().enumerate() {
        t[0] = amplitude * ((start_step as usize + i) as f64 * 0.1).sin();
        t[2] = -0.5;
        t[8] = 2.0; // beyond no limit; shoulder range is 0..3.14
    }
    ActionChunk::from_slice(start_step, &targets).unwrap()
}

#[test]
fn ticks_allocate_nothing() {
    for mode in [RunMode::SimCollection, RunMode::HilCollection] {
        let mut config = LoopConfig { rate_hz: 1000.0, mode, ..LoopConfig::default() };
        config.gates.cooldown_s = 0.2;
        let settings = config.validate().unwrap();
        let mut channels = Box::new(LoopChannels::new());
        let (ports, mut client) = channels.split();
        let mut robot = IdealRobot::new(JointVector::splat(0.3));
        robot.enable().unwrap();
        let mut cl = ControlLoop::new(settings, ports, &robot.read_state().unwrap());
        let mut pacer = LockstepPacer::new(cl.settings().period_ns);
        let mut total = 0;
        let mut ticks = 0;
        // What the counted ticks did, so that "allocates nothing" covers every path.
        let mut sources = HashSet::new();
        let mut stops = HashSet::new();
        for k in 0..20_000u64 {
            // Inputs are pushed outside the counted window, as other threads would.
            let step = k / 20;
            match k % 2000 {
                0 => client.inputs.enqueue(ControlInput::StartPolicy).unwrap(),
                1 => client.policy_chunks.enqueue(chunk(step, 1.5)).unwrap(),
                300 => {
                    let mut nan = chunk(step, 1.0);
                    nan.targets[3][1] = f64::NAN;
                    client.policy_chunks.enqueue(nan).unwrap();
                }
                400 => client.policy_chunks.enqueue(chunk(step, 2.5)).unwrap(),
                500 => client
                    .decisions
                    .enqueue(MonitorDecision {
                        kind: DecisionKind::Recover,
                        confidence: 0.95,
                        geometric_success: false,
                        valid_transport: false,
                        observed_ns: 0,
                    })
                    .unwrap(),
                501 => client.recovery_chunks.enqueue(chunk(0, -1.0)).unwrap(),
                700 => client.inputs.enqueue(ControlInput::RecoveryDone).unwrap(),
                800 => client.inputs.enqueue(ControlInput::OperatorTakeover).unwrap(),
                1000 => client.inputs.enqueue(ControlInput::OperatorRelease).unwrap(),
                1100 => robot.inject_faults(FaultSet::MOTOR),
                1200 => {
                    robot.inject_faults(FaultSet::NONE);
                    client.inputs.enqueue(ControlInput::ClearFault).unwrap();
                }
                1300 => client.inputs.enqueue(ControlInput::EStop).unwrap(),
                1500 => client.inputs.enqueue(ControlInput::ResetEStop).unwrap(),
                1550 => client.inputs.enqueue(ControlInput::Rearm).unwrap(),
                1600 => client.inputs.enqueue(ControlInput::EndEpisode).unwrap(),
                _ => {}
            }
            if k % 5 == 0 {
                let mut position = JointVector::splat(0.4);
                position[0] = (k as f64 * 1e-3).sin();
                let _ = client.operator.enqueue(OperatorTarget { time_ns: pacer.now_ns(), position });
            }
            let start = pacer.wait_next();
            let (record, n) = counted(|| cl.tick(&mut robot, &start));
            total += n;
            ticks += 1;
            sources.insert(record.source);
            stops.extend(cl.stop_cause());
            // Records are drained only now and then, so the queues also run full.
            if k % 3000 == 0 {
                while client.records.dequeue().is_some() {}
                while client.events.dequeue().is_some() {}
            }
        }
        assert!(cl.records_dropped() > 0, "the full-queue path was exercised");
        assert_eq!(total, 0, "{mode:?}: {total} allocations in {ticks} ticks");
        let handover = if mode == RunMode::SimCollection { Source::Recovery } else { Source::Operator };
        for source in [Source::Hold, Source::Policy, handover, Source::Stopped] {
            assert!(sources.contains(&source), "{mode:?}: no counted tick ran {source:?} ({sources:?})");
        }
        for cause in [StopCause::Fault, StopCause::EStop] {
            assert!(stops.contains(&cause), "{mode:?}: no counted tick stopped for {cause:?} ({stops:?})");
        }
    }
}

#[test]
fn the_counter_sees_allocations() {
    let (_, n) = counted(|| std::hint::black_box(vec![1u8; 64]));
    assert!(n >= 1);
}
