//! The bridge driving the real-time loop: chunks requested early enough from a policy
//! process, stitched without exceeding the limits; a policy process killed mid-episode
//! leads to the watchdog's hold, then its stop, within the budgets.

use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use control::{
    ControlInput, ControlLoop, Event, IdealRobot, JointVector, LoopChannels, LoopConfig, Robot, Source, StopCause,
    TimedEvent, WallClockPacer,
};
use policy_bridge::runner::{ChunkRequester, connect};
use policy_bridge::{Image, Observation};

/// One wall-clock loop at a time (a small CI machine runs the tests of a file in parallel).
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

struct Outcome {
    events: Vec<TimedEvent>,
    commands: Vec<(u64, JointVector)>,
    chunks: u64,
    late: u64,
    errors: u64,
    origin_ns: u64,
}

/// Runs the loop at 500 Hz for `seconds` against an ideal robot, chunks from policy
/// `spec`; `kill` runs once at `kill_at_s`.
fn run(spec: &str, seconds: f64, kill_at_s: f64, mut kill: impl FnMut() + Send) -> Outcome {
    let settings = LoopConfig::default().validate().unwrap();
    let start = JointVector::from_arms([0.0, 0.6, -0.6, 0.0, 0.0, 0.0, 0.5], [0.0, 0.6, -0.6, 0.0, 0.0, 0.0, 0.5]);
    let mut robot = IdealRobot::new(start);
    robot.enable().unwrap();
    let mut channels = Box::new(LoopChannels::new());
    let (ports, mut client) = channels.split();
    let mut cl = ControlLoop::new(settings.clone(), ports, &robot.read_state().unwrap());
    let mut pacer = WallClockPacer::new(settings.period_ns, 300_000);
    let ticks = (seconds * 500.0) as u64;
    let done = AtomicBool::new(false);
    let mut requester = ChunkRequester::start(connect(spec, None, Duration::from_millis(300)).unwrap(), 0.02);
    // Re-plan every half chunk, as openpi's ALOHA runtime does (25 of 50 steps).
    requester.margin_steps = 25;
    let _ = client.inputs.enqueue(ControlInput::StartPolicy);
    std::thread::scope(|s| {
        let done = &done;
        let side = s.spawn(move || {
            let (mut events, mut commands, mut killed) = (Vec::new(), Vec::new(), false);
            let mut origin = None;
            while !done.load(Ordering::Acquire) {
                while let Some(r) = client.records.dequeue() {
                    commands.push((r.tick, r.command.position));
                    let t0 = *origin.get_or_insert(r.time_ns);
                    if !killed && (r.time_ns - t0) as f64 * 1e-9 >= kill_at_s {
                        kill();
                        killed = true;
                    }
                    if r.source == Source::Policy && requester.wants_observation(r.policy_step) {
                        requester.send(Observation {
                            state: r.state.position.0.map(|x| x as f32),
                            images: vec![("cam_high".into(), Image { height: 8, width: 8, rgb: vec![0; 192] })],
                            prompt: "sway".into(),
                            advantage: None,
                            episode: 0,
                            step: r.policy_step,
                            timestamp_ns: r.time_ns,
                        });
                    }
                    if let Some(Ok(chunk)) = requester.poll(r.policy_step) {
                        let _ = client.policy_chunks.enqueue(chunk);
                    }
                }
                while let Some(e) = client.events.dequeue() {
                    events.push(e);
                }
                std::thread::sleep(Duration::from_micros(200));
            }
            let stats = requester.stats().clone();
            Outcome {
                events,
                commands,
                chunks: stats.chunks,
                late: stats.late,
                errors: stats.errors,
                origin_ns: origin.unwrap_or(0),
            }
        });
        for _ in 0..ticks {
            let t = control::Pacer::wait_next(&mut pacer);
            cl.tick(&mut robot, &t);
        }
        done.store(true, Ordering::Release);
        side.join().unwrap()
    })
}

fn check_limits(commands: &[(u64, JointVector)]) {
    let limits = LoopConfig::default().validate().unwrap().limits;
    let dt = 0.002;
    for w in commands.windows(3) {
        for j in 0..14 {
            let l = limits.joint(j);
            let v = (w[2].1[j] - w[1].1[j]) / dt;
            let a = (w[2].1[j] - 2.0 * w[1].1[j] + w[0].1[j]) / (dt * dt);
            assert!(v.abs() <= l.velocity * (1.0 + 1e-9), "joint {j} at tick {}: {v} rad/s", w[2].0);
            assert!(a.abs() <= l.acceleration * (1.0 + 1e-6), "joint {j} at tick {}: {a} rad/s^2", w[2].0);
        }
    }
}

#[test]
fn chunks_from_a_policy_process_are_stitched_within_the_limits_and_its_death_holds_then_stops() {
    let _serial = serial();
    let name = format!("runner-{}", std::process::id());
    let mut child = Command::new(env!("CARGO_BIN_EXE_embodirsi-policy"))
        .args(["--shm", &name, "--policy", "sway"])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let pid = child.id();
    let out = run(&format!("shm:{name}"), 3.5, 1.5, || {
        let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
    });
    let _ = child.wait();
    // While alive, the policy kept the loop fed: chunk after chunk, none late.
    assert!(out.chunks >= 3, "{} chunks", out.chunks);
    assert_eq!(out.late, 0);
    check_limits(&out.commands);
    // After the kill at 1.5 s: hold at +0.1 s past the last chunk's end, stop at +1.0 s.
    let hold = out.events.iter().find(|e| matches!(e.event, Event::WatchdogHold { source: Source::Policy }));
    let stop = out.events.iter().find(|e| {
        matches!(e.event, Event::SourceChanged { to: Source::Stopped, stop_cause: Some(StopCause::Watchdog), .. })
    });
    let (hold, stop) = (hold.expect("a watchdog hold"), stop.expect("a watchdog stop"));
    let at = |ns: u64| (ns - out.origin_ns) as f64 * 1e-9;
    let (h, s) = (at(hold.time_ns), at(stop.time_ns));
    // The last chunk (1 s, asked for half a chunk ahead) ran out 0.5 to 1 s after the kill.
    assert!(h > 1.9 && h < 2.7, "hold at {h} s");
    assert!((s - h - 0.9).abs() < 0.01, "stop {s} s, hold {h} s: the stop comes 0.9 s after the hold");
}

#[test]
fn nan_actions_are_refused_and_the_watchdog_takes_over() {
    let _serial = serial();
    let name = format!("runner-nan-{}", std::process::id());
    let mut child = Command::new(env!("CARGO_BIN_EXE_embodirsi-policy"))
        .args(["--shm", &name, "--policy", "sway", "--nan-at", "3"])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let out = run(&format!("shm:{name}"), 2.5, 99.0, || {});
    let _ = child.kill();
    let _ = child.wait();
    assert_eq!(out.chunks, 2, "only the two good chunks are used");
    assert!(out.errors > 0, "the NaN chunks are refused as errors");
    check_limits(&out.commands);
    assert!(out.events.iter().any(|e| matches!(e.event, Event::WatchdogHold { .. })));
}
