//! The driver against the motor emulator through real Piper frames on the emulated
//! bus, in lockstep: scripted motion, every injected fault, and the same episode run
//! directly on the twin and through CAN.

use std::sync::atomic::AtomicBool;

use control::{ControlLoop, FaultSet, JointVector, LockstepPacer, LoopChannels, LoopConfig, Robot, Source};
use firmware_host::driver::{DriverConfig, DriverEvent};
use firmware_host::emulator::lockstep::LockstepRig;
use firmware_host::emulator::{EmulatorSettings, Fault, ScheduledFault, Side};
use firmware_host::session::{self, SessionParts, SessionReport, Waypoint, WaypointScript};
use sim_twin::{ArmKind, Scene, Station, Twin};

fn rig(name: &str, settings: EmulatorSettings) -> LockstepRig {
    let dir = std::env::temp_dir().join(format!("fh-lockstep-{name}-{}", std::process::id()));
    let twin = Twin::new(Scene::load("s1").unwrap(), Station::new(ArmKind::Piper).unwrap(), 0).unwrap();
    let mut rig = LockstepRig::new(twin, &dir, DriverConfig::default(), settings).unwrap();
    rig.startup(2_000_000_000).unwrap();
    rig
}

fn script(home: &JointVector) -> WaypointScript {
    let mut a = *home;
    for base in [0, 7] {
        a[base] += 0.3;
        a[base + 1] += 0.25;
        a[base + 2] -= 0.2;
        a[base + 4] += 0.3;
        a[base + 6] = 0.3;
    }
    WaypointScript { waypoints: vec![Waypoint { at_s: 1.5, position: a.0 }, Waypoint { at_s: 2.5, position: a.0 }] }
}

/// Runs the loop for `seconds` on `rig`; checks that no command ever steps faster than
/// the joint's velocity limit.
fn run(rig: &mut LockstepRig, seconds: f64) -> SessionReport {
    let settings = LoopConfig::default().validate().unwrap();
    let mut channels = Box::new(LoopChannels::new());
    let (ports, mut client) = channels.split();
    let start = rig.read_state().unwrap();
    let mut cl = ControlLoop::new(settings.clone(), ports, &start);
    let mut pacer = LockstepPacer::new(settings.period_ns);
    let script = script(&start.position);
    let dt = settings.period_ns as f64 * 1e-9;
    let mut previous: Option<JointVector> = None;
    let mut worst = 0.0f64;
    let ticks = (seconds / dt).round() as u64;
    let parts = SessionParts { cl: &mut cl, client: &mut client, robot: rig, pacer: &mut pacer };
    let report = session::run(parts, &script, start.position, ticks, &AtomicBool::new(false), |r, _| {
        if let Some(p) = previous {
            for j in 0..14 {
                let v = (r.command.position[j] - p[j]).abs() / dt;
                worst = worst.max(v / settings.limits.joint(j).velocity);
            }
        }
        previous = Some(r.command.position);
    });
    assert!(worst <= 1.0 + 1e-9, "a command stepped at {worst:.3}x the velocity limit");
    report
}

#[test]
fn scripted_motion_through_can_frames_ends_within_tolerance() {
    let mut rig = rig("motion", EmulatorSettings::default());
    let r = run(&mut rig, 3.0);
    assert_eq!(r.faults_seen, "none", "{:?}", r.events);
    assert!(r.final_error < 0.01, "final joint error {} rad", r.final_error);
    let [left, right] = rig.station.counters();
    // ~2850 feedback frames/s per arm arrive; 4 command frames per tick leave.
    assert!(left.rx_frames > 8000 && right.rx_frames > 8000, "{left:?}");
    assert_eq!((left.malformed, left.unknown_ids, left.tx_no_ack, left.tx_full), (0, 0, 0, 0));
    assert!(rig.emulator.arm(Side::Left).frames_rx > 4 * 1400);
    assert_eq!(rig.emulator.arm(Side::Right).malformed_rx, 0);
    assert_eq!(rig.emulator.stats().targets_beyond_range, [0, 0]);
}

#[test]
fn the_emulator_counts_joint_targets_beyond_the_arms_range() {
    let mut rig = rig("range", EmulatorSettings::default());
    let mut command = rig.read_state().unwrap().position;
    let (_, upper) = rig.emulator.twin().station().model.joint_ranges()[2];
    // The driver sends what it is given: the loop's limiter is what keeps it in range,
    // and the emulator checks what reached the bus.
    command[7 + 2] = upper + 0.05;
    rig.write_command(&control::JointCommand::position(command)).unwrap();
    rig.advance_time(2_000_000);
    let stats = rig.emulator.stats();
    assert_eq!(stats.targets_beyond_range[0], 0);
    assert!(stats.targets_beyond_range[1] > 0, "{stats:?}");
    assert!((stats.worst_beyond_range_rad[1] - 0.05).abs() < 1e-3, "{stats:?}");
}

fn with_fault(fault: Fault) -> EmulatorSettings {
    EmulatorSettings { faults: vec![ScheduledFault { at_s: 1.0, fault }], ..EmulatorSettings::default() }
}

#[test]
fn benign_faults_cost_nothing_but_are_counted() {
    for (name, fault) in [
        ("drop", Fault::Drop { probability: 0.03 }),
        ("delay", Fault::Delay { ms: 6.0 }),
        ("garbage", Fault::Garbage { per_s: 300.0 }),
    ] {
        let mut rig = rig(name, with_fault(fault));
        let r = run(&mut rig, 3.0);
        assert_eq!(r.faults_seen, "none", "{name}: {:?}", r.events);
        assert!(r.final_error < 0.01, "{name}: {}", r.final_error);
        let s = rig.emulator.stats();
        let c = rig.station.counters()[0];
        match name {
            "drop" => assert!(s.dropped[0] > 100),
            "delay" => assert!(s.delayed[0] > 1000),
            _ => assert!(c.malformed > 100 && c.unknown_ids > 50, "{c:?}"),
        }
    }
}

#[test]
fn every_harmful_fault_stops_the_arms_with_its_typed_fault() {
    let cases = [
        ("motor-overcurrent", Fault::MotorError { arm: Side::Left, motor: 2, bits: 0x04 }, FaultSet::MOTOR),
        ("over-temperature", Fault::MotorError { arm: Side::Right, motor: 1, bits: 0x02 }, FaultSet::OVER_TEMPERATURE),
        ("low-voltage", Fault::MotorError { arm: Side::Left, motor: 5, bits: 0x01 }, FaultSet::LOW_VOLTAGE),
        ("estop", Fault::Estop { arm: Side::Left }, FaultSet::ARM_ESTOP),
        ("collision", Fault::Collision { arm: Side::Right }, FaultSet::COLLISION),
        ("silent-motor", Fault::SilentMotor { arm: Side::Left, motor: 4 }, FaultSet::COMMUNICATION),
        ("silent-arm", Fault::SilentArm { arm: Side::Right }, FaultSet::COMMUNICATION),
        ("bus-off", Fault::BusOff { arm: Side::Left, off_ms: 200.0 }, FaultSet::COMMUNICATION),
        ("error-passive", Fault::ErrorPassive { arm: Side::Right }, FaultSet::COMMUNICATION),
        ("long-delay", Fault::Delay { ms: 60.0 }, FaultSet::COMMUNICATION),
        ("drive-off", Fault::DriveOff { arm: Side::Left, motor: 6 }, FaultSet::NOT_ENABLED),
    ];
    for (name, fault, expected) in cases {
        let mut rig = rig(name, with_fault(fault));
        // The emulator's clock ran during the startup: the injection at its 1.0 s is
        // this many ticks into the session.
        let injected = (1_000_000_000 - rig.emulator.time_ns()) / 2_000_000;
        let r = run(&mut rig, 2.0);
        assert!(FaultSet(r.fault_bits).contains(expected), "{name}: saw {}", r.faults_seen);
        // Detected within 80 ms of the injection.
        let first = r.first_fault_tick.unwrap();
        assert!((injected..injected + 40).contains(&first), "{name}: first fault at tick {first}, injected {injected}");
        assert_eq!(r.final_source, "stopped", "{name}");
        assert_eq!(r.stop_cause.as_deref(), Some("fault"), "{name}");
        if name == "bus-off" {
            let mut events = Vec::new();
            rig.station.drain_events(|e| events.push(e));
            assert!(
                events.iter().any(|e| matches!(e, DriverEvent::BusReopened { reason: "bus-off", attempt: 1, .. })),
                "{events:?}"
            );
        }
    }
}

#[test]
fn an_arm_estop_stays_latched_until_a_person_acknowledges_it() {
    let mut rig = rig("latch", with_fault(Fault::Estop { arm: Side::Left }));
    let _ = run(&mut rig, 1.5);
    assert!(rig.station.faults().contains(FaultSet::ARM_ESTOP));
    // The arm's e-stop is released at the arm; the driver still reports it ...
    rig.emulator.arm_mut(Side::Left).estop = false;
    for _ in 0..100 {
        let _ = rig.read_state();
        rig.advance_time(2_000_000);
    }
    assert!(rig.station.faults().contains(FaultSet::ARM_ESTOP), "cleared automatically");
    // ... until a person acknowledges it.
    assert!(rig.station.acknowledge());
    assert!(!rig.station.faults().contains(FaultSet::ARM_ESTOP));
}

#[test]
fn a_missing_arm_is_a_startup_error_a_technician_understands() {
    let dir = std::env::temp_dir().join(format!("fh-lockstep-missing-{}", std::process::id()));
    let twin = Twin::new(Scene::load("s1").unwrap(), Station::new(ArmKind::Piper).unwrap(), 0).unwrap();
    let settings = with_fault(Fault::SilentArm { arm: Side::Right });
    let mut settings = settings;
    settings.faults[0].at_s = 0.0;
    let mut rig = LockstepRig::new(twin, &dir, DriverConfig::default(), settings).unwrap();
    let e = rig.startup(500_000_000).unwrap_err().to_string();
    assert!(e.contains("right arm on can1 sends no feedback") && e.contains("ip link show can1"), "{e}");
    assert_eq!(rig.station.arm(control::Arm::Right).feedback().joints_at, [0; 3]);
    let _ = Source::Stopped;
}

#[test]
fn bus_off_again_and_again_is_reopened_three_times_then_the_bus_is_lost() {
    let faults = [0.5, 0.8, 1.1, 1.4]
        .iter()
        .map(|t| ScheduledFault { at_s: *t, fault: Fault::BusOff { arm: Side::Right, off_ms: 50.0 } })
        .collect();
    let mut rig = rig("bus-lost", EmulatorSettings { faults, ..EmulatorSettings::default() });
    let r = run(&mut rig, 2.0);
    assert!(FaultSet(r.fault_bits).contains(FaultSet::COMMUNICATION));
    let mut events = Vec::new();
    rig.station.drain_events(|e| events.push(e));
    let reopened = events.iter().filter(|e| matches!(e, DriverEvent::BusReopened { .. })).count();
    assert_eq!(reopened, 3, "{events:?}");
    assert!(events.iter().any(|e| matches!(e, DriverEvent::BusLost { reopens: 3, .. })), "{events:?}");
    assert_eq!(rig.station.counters()[1].reopens, 3);
    // A lost bus stays a communication fault.
    assert!(rig.station.faults().contains(FaultSet::COMMUNICATION));
}
