//! Behaviour of the whole loop in lockstep against the ideal in-memory robot.
#![allow(clippy::needless_range_loop)] // joints are addressed by index, as in the limits

use control::{
    ActionChunk, ControlInput, ControlLoop, DecisionKind, Event, GateReason, GateVerdict, IdealRobot, JointVector,
    LockstepPacer, LoopChannels, LoopConfig, MonitorDecision, Pacer, Robot, RunMode, Source, StopCause, TickFlags,
    TickRecord,
};

fn home() -> JointVector {
    JointVector::from_arms([0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5], [0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5])
}

/// A chunk whose targets sway around home, deterministic in `seed` and `start_step`.
fn sway_chunk(start_step: u64, seed: u64) -> ActionChunk {
    let mut t = Vec::with_capacity(50);
    for i in 0..50u64 {
        let phase = (start_step + i) as f64 * 0.05 + seed as f64;
        let mut v = home();
        for j in 0..14 {
            v[j] += 0.2 * (phase + j as f64).sin();
        }
        v[6] = 0.5 + 0.4 * phase.sin();
        v[13] = 0.5 + 0.4 * phase.cos();
        t.push(v);
    }
    ActionChunk::from_slice(start_step, &t).unwrap()
}

/// A loop, its client ports, an ideal robot at home and a lockstep pacer.
struct Setup<'q> {
    cl: ControlLoop<'q>,
    client: control::ClientPorts<'q>,
    robot: IdealRobot,
    pacer: LockstepPacer,
}

fn setup(channels: &mut LoopChannels, settings: control::LoopSettings) -> Setup<'_> {
    let (ports, client) = channels.split();
    let mut robot = IdealRobot::new(home());
    robot.enable().unwrap();
    let cl = ControlLoop::new(settings, ports, &robot.read_state().unwrap());
    let pacer = LockstepPacer::new(cl.settings().period_ns);
    Setup { cl, client, robot, pacer }
}

impl Setup<'_> {
    /// Runs one tick.
    fn tick(&mut self) -> TickRecord {
        let start = self.pacer.wait_next();
        self.cl.tick(&mut self.robot, &start)
    }

    /// Runs `n` ticks.
    fn run(&mut self, n: usize) {
        for _ in 0..n {
            self.tick();
        }
    }
}

struct Rig {
    channels: Box<LoopChannels>,
    config: LoopConfig,
}

impl Rig {
    fn new(config: LoopConfig) -> Self {
        Rig { channels: Box::new(LoopChannels::new()), config }
    }
}

/// Runs a scripted episode: start the policy, a new chunk every 25 policy steps
/// until `chunks_until_step`, then nothing. Returns every tick record and event.
fn scripted_run(rig: &mut Rig, ticks: u64, chunks_until_step: u64) -> (Vec<TickRecord>, Vec<control::TimedEvent>) {
    let settings = rig.config.validate().unwrap();
    let period = settings.period_ns;
    let (ports, mut client) = rig.channels.split();
    let mut robot = IdealRobot::new(home());
    robot.enable().unwrap();
    let initial = robot.read_state().unwrap();
    let mut cl = ControlLoop::new(settings, ports, &initial);
    let mut pacer = LockstepPacer::new(period);
    client.inputs.enqueue(ControlInput::StartPolicy).unwrap();
    let mut records = Vec::new();
    let mut events = Vec::new();
    let mut next_chunk_step = 0;
    for _ in 0..ticks {
        let start = pacer.wait_next();
        let step = start.start_ns / 20_000_000;
        if step >= next_chunk_step && next_chunk_step <= chunks_until_step {
            client.policy_chunks.enqueue(sway_chunk(next_chunk_step, 7)).unwrap();
            next_chunk_step += 25;
        }
        cl.tick(&mut robot, &start);
        while let Some(r) = client.records.dequeue() {
            records.push(r);
        }
        while let Some(e) = client.events.dequeue() {
            events.push(e);
        }
    }
    (records, events)
}

#[test]
fn same_inputs_give_bit_identical_tick_records() {
    let (a, ea) = scripted_run(&mut Rig::new(LoopConfig::default()), 3000, 100);
    let (b, eb) = scripted_run(&mut Rig::new(LoopConfig::default()), 3000, 100);
    assert_eq!(a.len(), 3000);
    let bits = |r: &[TickRecord]| -> Vec<u64> {
        r.iter()
            .flat_map(|x| x.command.position.0.iter().chain(x.state.position.0.iter()).map(|f| f.to_bits()))
            .collect()
    };
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a, b);
    assert_eq!(ea, eb);
    assert!(a.iter().any(|r| r.source == Source::Policy));
}

#[test]
fn stale_policy_holds_then_stops_at_the_budgets_to_the_tick() {
    let mut config = LoopConfig::default(); // 500 Hz, hold after 0.1 s, stop after 1.0 s
    config.watchdog.policy.hold_after_s = 0.1;
    config.watchdog.policy.stop_after_s = 0.5;
    // One chunk at step 0 (50 steps): valid until step 49 = 0.98 s = tick 490.
    let (records, events) = scripted_run(&mut Rig::new(config), 1000, 0);
    let hold_tick = events.iter().find(|e| matches!(e.event, Event::WatchdogHold { .. })).unwrap().tick;
    let stop = events.iter().find(|e| matches!(e.event, Event::SourceChanged { to: Source::Stopped, .. })).unwrap();
    assert_eq!(hold_tick, 490 + 50, "hold 0.1 s (50 ticks) after the last valid step");
    assert_eq!(stop.tick, 490 + 250, "stop 0.5 s (250 ticks) after the last valid step");
    assert!(matches!(stop.event, Event::SourceChanged { stop_cause: Some(StopCause::Watchdog), .. }));
    assert!(!records[539].flags.contains(TickFlags::STALE_HOLD));
    assert!(records[540].flags.contains(TickFlags::STALE_HOLD));
    assert_eq!(records[740].source, Source::Stopped);
    // Drives stay powered and the arm comes to rest.
    let last = records.last().unwrap();
    assert!(last.state.velocity.0.iter().all(|v| v.abs() < 1e-9));
}

#[test]
fn a_new_chunk_and_the_handover_never_jump() {
    let (records, _) = scripted_run(&mut Rig::new(LoopConfig::default()), 3000, 120);
    let limits = control::JointLimits::default();
    let dt = 0.002;
    for w in records.windows(2) {
        for j in 0..14 {
            let v = (w[1].command.position[j] - w[0].command.position[j]) / dt;
            assert!(v.abs() <= limits.joint(j).velocity * (1.0 + 1e-9) + 1e-9, "joint {j} tick {}", w[1].tick);
        }
    }
    // The policy's targets are smooth, so between the first handover and the end
    // of the last chunk (step 149, tick 1490) the limiter has nothing to do.
    let late_limited = records[500..1490].iter().filter(|r| r.flags.contains(TickFlags::LIMITED)).count();
    assert_eq!(late_limited, 0, "chunk changes should be absorbed by the cross-fade");
}

#[test]
fn estop_latches_through_everything_until_reset() {
    let settings = LoopConfig::default().validate().unwrap();
    let mut channels = Box::new(LoopChannels::new());
    let mut t = setup(&mut channels, settings);
    t.client.inputs.enqueue(ControlInput::StartPolicy).unwrap();
    t.client.policy_chunks.enqueue(sway_chunk(0, 1)).unwrap();
    t.run(100);
    t.client.inputs.enqueue(ControlInput::EStop).unwrap();
    t.run(10);
    assert_eq!(t.cl.stop_cause(), Some(StopCause::EStop));
    for input in [ControlInput::StartPolicy, ControlInput::EndEpisode, ControlInput::ClearFault] {
        t.client.inputs.enqueue(input).unwrap();
    }
    t.run(5000);
    assert_eq!(t.cl.stop_cause(), Some(StopCause::EStop), "nothing resets the e-stop automatically");
    t.client.inputs.enqueue(ControlInput::ResetEStop).unwrap();
    t.run(1);
    assert_eq!(t.cl.source(), Source::Hold);
}

#[test]
fn recovery_is_gated_executed_and_handed_back() {
    let mut config = LoopConfig::default();
    config.gates.cooldown_s = 1.0;
    config.gates.max_recoveries_per_episode = 2;
    let settings = config.validate().unwrap();
    let mut channels = Box::new(LoopChannels::new());
    let mut t = setup(&mut channels, settings);
    let recover = MonitorDecision {
        kind: DecisionKind::Recover,
        confidence: 0.9,
        geometric_success: false,
        valid_transport: false,
        observed_ns: 0,
    };
    t.client.inputs.enqueue(ControlInput::StartPolicy).unwrap();
    t.client.policy_chunks.enqueue(sway_chunk(0, 1)).unwrap();
    let mut verdicts = Vec::new();
    for k in 0..1500u64 {
        match k {
            100 => t.client.decisions.enqueue(recover).unwrap(),
            101 => t.client.recovery_chunks.enqueue(sway_chunk(0, 3)).unwrap(),
            300 => t.client.inputs.enqueue(ControlInput::RecoveryDone).unwrap(),
            301 => t.client.policy_chunks.enqueue(sway_chunk(cl_step(k), 1)).unwrap(),
            400 => t.client.decisions.enqueue(recover).unwrap(), // inside the 1 s cooldown
            1000 => t.client.decisions.enqueue(recover).unwrap(), // cooldown over: second recovery
            1001 => t.client.recovery_chunks.enqueue(sway_chunk(0, 3)).unwrap(),
            1100 => t.client.inputs.enqueue(ControlInput::RecoveryFailed).unwrap(),
            1101 => t.client.policy_chunks.enqueue(sway_chunk(cl_step(k), 1)).unwrap(),
            1400 => t.client.decisions.enqueue(recover).unwrap(), // budget of 2 spent
            _ => {}
        }
        let r = t.tick();
        if (102..300).contains(&k) {
            assert_eq!(r.source, Source::Recovery);
            assert!(r.flags.contains(TickFlags::RECOVERY));
        }
        while let Some(e) = t.client.events.dequeue() {
            if let Event::Gate { verdict, .. } = e.event {
                verdicts.push(verdict);
            }
        }
    }
    assert_eq!(
        verdicts,
        vec![
            GateVerdict::RecoverAccepted,
            GateVerdict::Rejected(GateReason::Cooldown),
            GateVerdict::RecoverAccepted,
            GateVerdict::Rejected(GateReason::BudgetSpent)
        ]
    );
}

fn cl_step(tick: u64) -> u64 {
    tick * 2_000_000 / 20_000_000
}

#[test]
fn evaluation_mode_rejects_recovery_and_takeover() {
    let config = LoopConfig { mode: RunMode::Evaluation, ..LoopConfig::default() };
    let settings = config.validate().unwrap();
    let mut channels = Box::new(LoopChannels::new());
    let mut t = setup(&mut channels, settings);
    t.client.inputs.enqueue(ControlInput::StartPolicy).unwrap();
    t.client.policy_chunks.enqueue(sway_chunk(0, 1)).unwrap();
    t.client.inputs.enqueue(ControlInput::OperatorTakeover).unwrap();
    t.client
        .decisions
        .enqueue(MonitorDecision {
            kind: DecisionKind::Recover,
            confidence: 1.0,
            geometric_success: false,
            valid_transport: false,
            observed_ns: 0,
        })
        .unwrap();
    for _ in 0..10 {
        t.tick();
    }
    assert_eq!(t.cl.source(), Source::Policy);
    let events: Vec<_> = std::iter::from_fn(|| t.client.events.dequeue()).collect();
    assert!(events.iter().any(|e| matches!(
        e.event,
        Event::InputRejected {
            input: ControlInput::OperatorTakeover,
            reason: control::RejectReason::NotPermittedInMode
        }
    )));
    assert!(events.iter().any(|e| matches!(
        e.event,
        Event::Gate { verdict: GateVerdict::Rejected(GateReason::NotPermittedInMode), .. }
    )));
}

#[test]
fn a_robot_fault_stops_and_needs_an_explicit_clear() {
    let settings = LoopConfig::default().validate().unwrap();
    let mut channels = Box::new(LoopChannels::new());
    let mut t = setup(&mut channels, settings);
    t.client.inputs.enqueue(ControlInput::StartPolicy).unwrap();
    t.client.policy_chunks.enqueue(sway_chunk(0, 1)).unwrap();
    for k in 0..400 {
        if k == 50 {
            t.robot.inject_faults(control::FaultSet::COLLISION);
        }
        if k == 100 {
            t.client.inputs.enqueue(ControlInput::ClearFault).unwrap(); // still faulted: refused
        }
        if k == 200 {
            t.robot.inject_faults(control::FaultSet::NONE);
            t.client.inputs.enqueue(ControlInput::ClearFault).unwrap();
        }
        let r = t.tick();
        if (51..200).contains(&k) {
            assert_eq!(r.source, Source::Stopped, "tick {k}");
        }
    }
    assert_eq!(t.cl.source(), Source::Hold);
}

#[test]
fn operator_takeover_blends_in_and_hands_back_to_the_policy() {
    let config = LoopConfig { mode: RunMode::HilCollection, ..LoopConfig::default() };
    let settings = config.validate().unwrap();
    let limits = settings.limits;
    let mut channels = Box::new(LoopChannels::new());
    let mut t = setup(&mut channels, settings);
    t.client.inputs.enqueue(ControlInput::StartPolicy).unwrap();
    t.client.policy_chunks.enqueue(sway_chunk(0, 1)).unwrap();
    // The leader is 0.8 rad away from the follower on every arm joint.
    let mut leader = home();
    for j in [0, 3, 7, 10] {
        leader[j] += 0.8;
    }
    let mut records = Vec::new();
    for k in 0..1500u64 {
        let now = t.pacer.now_ns();
        t.client.operator.enqueue(control::OperatorTarget { time_ns: now, position: leader }).unwrap();
        match k {
            200 => t.client.inputs.enqueue(ControlInput::OperatorTakeover).unwrap(),
            1000 => t.client.inputs.enqueue(ControlInput::OperatorRelease).unwrap(),
            1001 => t.client.policy_chunks.enqueue(sway_chunk(cl_step(k), 1)).unwrap(),
            _ => {}
        }
        records.push(t.tick());
    }
    assert!(
        records[201..1000].iter().all(|r| r.source == Source::Operator && r.flags.contains(TickFlags::INTERVENTION))
    );
    assert!(records[1001..].iter().all(|r| r.source == Source::Policy && !r.flags.contains(TickFlags::INTERVENTION)));
    assert!(
        records[999].command.position.max_abs_diff(&leader) < 1e-9,
        "the follower reached the leader: {:?} vs {:?}, {:?}",
        records[999].command.position,
        leader,
        records[999].flags
    );
    for w in records.windows(2) {
        for j in 0..14 {
            let v = (w[1].command.position[j] - w[0].command.position[j]) / 0.002;
            assert!(v.abs() <= limits.joint(j).velocity * (1.0 + 1e-9), "jump at tick {}", w[1].tick);
        }
    }
}

#[test]
fn a_sensor_fault_stops_the_policy_at_the_next_tick_like_a_robot_fault() {
    let settings = LoopConfig::default().validate().unwrap();
    let mut channels = Box::new(LoopChannels::new());
    let mut t = setup(&mut channels, settings);
    t.client.inputs.enqueue(ControlInput::StartPolicy).unwrap();
    t.client.policy_chunks.enqueue(sway_chunk(0, 1)).unwrap();
    t.run(50);
    t.client.inputs.enqueue(ControlInput::SensorFault).unwrap();
    let r = t.tick();
    assert_eq!(r.source, Source::Stopped, "the tick that takes the input stops");
    let events: Vec<_> = std::iter::from_fn(|| t.client.events.dequeue()).map(|e| e.event).collect();
    assert!(events.contains(&control::Event::Fault { faults: control::FaultSet::SENSOR, robot_error: false }));
    assert_eq!(control::FaultSet::SENSOR.to_string(), "sensor");
    t.client.inputs.enqueue(ControlInput::StartPolicy).unwrap();
    t.run(5);
    assert_eq!(t.cl.source(), Source::Stopped, "a start is refused until the fault is cleared and re-armed");
    t.client.inputs.enqueue(ControlInput::ClearFault).unwrap();
    t.client.inputs.enqueue(ControlInput::Rearm).unwrap();
    t.client.inputs.enqueue(ControlInput::StartPolicy).unwrap();
    t.run(1);
    assert_eq!(t.cl.source(), Source::Policy);
}
