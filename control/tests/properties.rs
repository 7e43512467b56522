//! Property tests: the limiter, the arbitration and the gates hold their guarantees for arbitrary inputs.
#![allow(clippy::needless_range_loop)] // joints are addressed by index, as in the limits

use control::gates::GateSettings;
use control::{
    ActionChunk, ControlInput, ControlLoop, DecisionKind, FaultSet, GateVerdict, Gates, IdealRobot, JointCommand,
    JointLimits, JointVector, Limiter, LockstepPacer, LoopChannels, LoopConfig, MonitorDecision, OperatorTarget,
    POLICY_STEP_NS, Pacer, Robot, RunMode, Source,
};
use std::collections::{HashMap, HashSet};

use proptest::prelude::*;

const DT: f64 = 0.002;

/// Any f64 a buggy policy could send: ordinary values, huge values, NaN, infinities.
fn wild_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -4.0f64..4.0,
        1 => -1e6f64..1e6,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
    ]
}

fn wild_vector() -> impl Strategy<Value = JointVector> {
    proptest::array::uniform14(wild_value()).prop_map(JointVector)
}

/// Finite targets, some far outside every joint range.
fn finite_vector() -> impl Strategy<Value = JointVector> {
    proptest::array::uniform14(prop_oneof![9 => -4.0f64..4.0, 1 => -1e6f64..1e6]).prop_map(JointVector)
}

fn inside_limits(limits: &JointLimits) -> impl Strategy<Value = JointVector> {
    let ranges: Vec<_> = limits.as_slice().iter().map(|l| l.min..=l.max).collect();
    ranges.prop_map(|v| {
        let mut out = JointVector::ZERO;
        out.0.copy_from_slice(&v);
        out
    })
}

/// Checks consecutive commanded positions against the limits by finite differences.
fn assert_within_limits(limits: &JointLimits, dt: f64, positions: &[JointVector]) -> Result<(), TestCaseError> {
    for (k, w) in positions.windows(3).enumerate() {
        for j in 0..14 {
            let l = limits.joint(j);
            let (q0, q1, q2) = (w[0][j], w[1][j], w[2][j]);
            prop_assert!(q2.is_finite(), "tick {k} joint {j}: not finite");
            prop_assert!(q2 >= l.min - 1e-12 && q2 <= l.max + 1e-12, "tick {k} joint {j}: position {q2}");
            let (v1, v2) = ((q1 - q0) / dt, (q2 - q1) / dt);
            prop_assert!(v2.abs() <= l.velocity * (1.0 + 1e-9) + 1e-9, "tick {k} joint {j}: velocity {v2}");
            let a = (v2 - v1) / dt;
            prop_assert!(a.abs() <= l.acceleration * (1.0 + 1e-6) + 1e-6, "tick {k} joint {j}: acceleration {a}");
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn limiter_output_never_violates_limits(
        start in inside_limits(&JointLimits::default()),
        commands in proptest::collection::vec((wild_vector(), 0u8..10), 1..400),
    ) {
        let limits = JointLimits::default();
        let mut limiter = Limiter::new(limits, DT, start, JointVector::ZERO);
        // Two copies of the start: the limiter begins at rest.
        let mut out = vec![start, start];
        for (target, pick) in &commands {
            let (cmd, _) = if *pick == 0 { limiter.brake() } else { limiter.limit(&JointCommand::position(*target)) };
            out.push(cmd.position);
        }
        assert_within_limits(&limits, DT, &out)?;
    }
}

/// One thing that can happen between two ticks.
#[derive(Clone, Debug)]
enum Stimulus {
    Input(ControlInput),
    Chunk { recovery: bool, start_back: u64, targets: Vec<JointVector> },
    Operator(JointVector),
    Decision(DecisionKind, f32, bool, bool),
    Fault(bool),
    Idle(u16),
}

fn stimulus() -> impl Strategy<Value = Stimulus> {
    let input = prop_oneof![
        Just(ControlInput::StartPolicy),
        Just(ControlInput::EndEpisode),
        Just(ControlInput::OperatorTakeover),
        Just(ControlInput::OperatorRelease),
        Just(ControlInput::RecoveryDone),
        Just(ControlInput::RecoveryFailed),
        Just(ControlInput::EStop),
        Just(ControlInput::ResetEStop),
        Just(ControlInput::ClearFault),
        Just(ControlInput::Rearm),
    ];
    let kind = prop_oneof![Just(DecisionKind::Continue), Just(DecisionKind::Recover), Just(DecisionKind::Complete)];
    prop_oneof![
        3 => input.prop_map(Stimulus::Input),
        3 => (any::<bool>(), 0u64..30, proptest::collection::vec(finite_vector(), 1..50))
            .prop_map(|(recovery, start_back, targets)| Stimulus::Chunk { recovery, start_back, targets }),
        2 => prop_oneof![9 => finite_vector(), 1 => wild_vector()].prop_map(Stimulus::Operator),
        2 => (kind, 0.0f32..1.0, any::<bool>(), any::<bool>()).prop_map(|(k, c, g, t)| Stimulus::Decision(k, c, g, t)),
        1 => any::<bool>().prop_map(Stimulus::Fault),
        4 => (1u16..300).prop_map(Stimulus::Idle),
    ]
}

/// How a script opens: as it comes, or with a handover the random stimuli would
/// rarely line up by themselves (a started policy, then an accepted recovery with its
/// chunk, or an operator takeover with a target).
#[derive(Clone, Copy, Debug)]
enum Opening {
    AsItComes,
    Recovery,
    Takeover,
}

impl Opening {
    fn stimuli(self) -> Vec<Stimulus> {
        let chunk = |recovery| Stimulus::Chunk { recovery, start_back: 0, targets: vec![JointVector::splat(0.4); 50] };
        let policy = [Stimulus::Input(ControlInput::StartPolicy), chunk(false), Stimulus::Idle(5)];
        match self {
            Opening::AsItComes => Vec::new(),
            Opening::Recovery => {
                let recover = Stimulus::Decision(DecisionKind::Recover, 0.95, false, false);
                [&policy[..], &[recover, chunk(true), Stimulus::Idle(30)]].concat()
            }
            Opening::Takeover => {
                let takeover = Stimulus::Input(ControlInput::OperatorTakeover);
                [&policy[..], &[takeover, Stimulus::Operator(JointVector::splat(0.2)), Stimulus::Idle(30)]].concat()
            }
        }
    }
}

/// An opening, then up to 60 random stimuli.
fn script() -> impl Strategy<Value = Vec<Stimulus>> {
    let opening =
        prop_oneof![2 => Just(Opening::AsItComes), 1 => Just(Opening::Recovery), 1 => Just(Opening::Takeover)];
    (opening, proptest::collection::vec(stimulus(), 1..60))
        .prop_map(|(opening, rest)| opening.stimuli().into_iter().chain(rest).collect())
}

fn mode() -> impl Strategy<Value = RunMode> {
    prop_oneof![Just(RunMode::SimCollection), Just(RunMode::HilCollection), Just(RunMode::Evaluation)]
}

/// Runs `script` through the whole loop in `mode`: every command stays within the
/// limits, evaluation never hands the arms to recovery or the operator. Returns the
/// sources the loop reached.
fn run_script(mode: RunMode, script: &[Stimulus]) -> Result<HashSet<Source>, TestCaseError> {
    let config = LoopConfig { mode, ..LoopConfig::default() };
    let settings = config.validate().unwrap();
    let limits = settings.limits;
    let dt = settings.period_ns as f64 * 1e-9;
    let mut channels = Box::new(LoopChannels::new());
    let (ports, mut client) = channels.split();
    let home = JointVector::from_arms([0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5], [0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.5]);
    let mut robot = IdealRobot::new(home);
    robot.enable().unwrap();
    let mut cl = ControlLoop::new(settings, ports, &robot.read_state().unwrap());
    let mut pacer = LockstepPacer::new(cl.settings().period_ns);
    let mut positions = vec![home, home];
    let mut sources = HashSet::new();
    for s in script {
        let mut idle = 1;
        let step = pacer.now_ns() / POLICY_STEP_NS;
        match s {
            Stimulus::Input(i) => {
                let _ = client.inputs.enqueue(*i);
            }
            Stimulus::Chunk { recovery, start_back, targets } => {
                let chunk = ActionChunk::from_slice(step.saturating_sub(*start_back), targets).unwrap();
                let q = if *recovery { &mut client.recovery_chunks } else { &mut client.policy_chunks };
                let _ = q.enqueue(chunk);
            }
            Stimulus::Operator(p) => {
                let _ = client.operator.enqueue(OperatorTarget { time_ns: pacer.now_ns(), position: *p });
            }
            Stimulus::Decision(kind, confidence, geometric_success, valid_transport) => {
                let _ = client.decisions.enqueue(MonitorDecision {
                    kind: *kind,
                    confidence: *confidence,
                    geometric_success: *geometric_success,
                    valid_transport: *valid_transport,
                    observed_ns: pacer.now_ns(),
                });
            }
            Stimulus::Fault(on) => robot.inject_faults(if *on { FaultSet::COLLISION } else { FaultSet::NONE }),
            Stimulus::Idle(n) => idle = *n as usize,
        }
        for _ in 0..idle {
            let start = pacer.wait_next();
            let r = cl.tick(&mut robot, &start);
            positions.push(r.command.position);
            sources.insert(r.source);
            while client.records.dequeue().is_some() {}
            while client.events.dequeue().is_some() {}
        }
        if mode == RunMode::Evaluation {
            prop_assert!(cl.source() != Source::Recovery && cl.source() != Source::Operator);
        }
    }
    assert_within_limits(&limits, dt, &positions)?;
    Ok(sources)
}

/// Cases of the arbitration property.
const ARBITRATION_CASES: u32 = 48;

proptest! {
    #![proptest_config(ProptestConfig { cases: ARBITRATION_CASES, ..ProptestConfig::default() })]

    #[test]
    fn arbitration_never_steps_beyond_limits(
        mode in mode(),
        script in script(),
    ) {
        run_script(mode, &script)?;
    }

    #[test]
    fn gates_honour_cooldown_budget_and_holding_test(
        decisions in proptest::collection::vec((0.0f32..1.0, any::<bool>(), 1u64..3_000, 0u64..2_000), 1..80),
        budget in 0u32..5,
    ) {
        let settings = GateSettings {
            recover_confidence: 0.6,
            complete_confidence: 0.6,
            cooldown_ns: 1_000_000_000,
            max_recoveries_per_episode: budget,
        };
        let mut gates = Gates::new(settings);
        let mut now = 0u64;
        let mut accepted = 0;
        let mut last_end: Option<u64> = None;
        for (confidence, valid_transport, gap_ms, recovery_ms) in decisions {
            now += gap_ms * 1_000_000;
            let d = MonitorDecision { kind: DecisionKind::Recover, confidence, geometric_success: false, valid_transport, observed_ns: now };
            if gates.evaluate(&d, now, Source::Policy, true) == GateVerdict::RecoverAccepted {
                accepted += 1;
                prop_assert!(confidence >= 0.6);
                prop_assert!(!valid_transport, "interrupted a valid transport");
                prop_assert!(accepted <= budget, "budget exceeded");
                if let Some(end) = last_end {
                    prop_assert!(now >= end + 1_000_000_000, "cooldown violated");
                }
                now += recovery_ms * 1_000_000;
                gates.recovery_ended(now);
                last_end = Some(now);
            }
        }
    }
}

/// The arbitration property is only as good as the sources its scripts reach: over as
/// many cases as the property runs (from a fixed seed, so the check is reproducible),
/// every mode reaches each source it allows (hold, policy, recovery in sim collection,
/// the operator in HIL collection, the controlled stop), and the limits hold throughout.
/// (Without the scripts' openings, random stimuli never reached recovery.)
#[test]
fn the_arbitration_property_reaches_every_source_each_mode_allows() {
    let config = ProptestConfig { cases: ARBITRATION_CASES, failure_persistence: None, ..ProptestConfig::default() };
    let rng = proptest::test_runner::TestRng::deterministic_rng(proptest::test_runner::RngAlgorithm::ChaCha);
    let mut runner = proptest::test_runner::TestRunner::new_with_rng(config, rng);
    let reached = std::cell::RefCell::new(HashMap::<RunMode, HashSet<Source>>::new());
    let strategy = (mode(), script());
    runner
        .run(&strategy, |(mode, script)| {
            let sources = run_script(mode, &script)?;
            reached.borrow_mut().entry(mode).or_default().extend(sources);
            Ok(())
        })
        .unwrap();
    let reached = reached.into_inner();
    for (mode, allowed) in [
        (RunMode::SimCollection, &[Source::Hold, Source::Policy, Source::Recovery, Source::Stopped][..]),
        (RunMode::HilCollection, &[Source::Hold, Source::Policy, Source::Operator, Source::Stopped][..]),
        (RunMode::Evaluation, &[Source::Hold, Source::Policy, Source::Stopped][..]),
    ] {
        let got = reached.get(&mode).cloned().unwrap_or_default();
        for source in allowed {
            assert!(got.contains(source), "{mode:?}: the scripts never reached {source:?} (reached {got:?})");
        }
    }
}
