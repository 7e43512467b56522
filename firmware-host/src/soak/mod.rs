//! `firmware-host soak`: the robot process against the emulator for a given time, under
//! a seeded schedule of faults, checked as it goes.
//!
//! The soak is a sequence of sessions. Each starts the three processes a lab runs (the
//! emulator, a policy process, `firmware-host run` collecting HIL data), lets the loop
//! settle, then works through its [`plan::SessionPlan`]: disturbances the station must
//! ride out (lost, late and garbage frames, operator takeovers and releases, episode
//! marks) and, last, one fault that must end in the controlled stop (an arm's e-stop or
//! collision, motor errors, a silent motor or arm, a drive powering down, bus-off, an
//! error-passive controller, feedback later than the staleness deadline, a camera that
//! stops sending, the policy process crashing or hanging, the operator's e-stop). A session ends there because
//! after a fault stop the robot process needs a person (its fault cleared at the arm and
//! a re-arm); the next session starts fresh processes, as the person would.
//!
//! Per session it checks ([`verdict`]): the loop did not stop before the fault; it
//! stopped with the expected cause within the fault's budget (from the fault's command
//! to the loop's stop event, both on CLOCK_MONOTONIC); no command stepped faster than
//! its joint's velocity limit (the robot's report) and no joint target on the bus lay
//! beyond the arm's range (the emulator's own check); the drives were disabled at rest
//! and no arm was left enabled; every committed episode opens, validates and reads, as
//! many as the robot said; and the processes' memory, early and late in the session.

pub mod plan;
pub mod processes;
pub mod verdict;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use control::pacer::monotonic_now_ns;

use plan::{Disturbance, SessionPlan, StopFault};
use processes::{Reaped, inject, press, rss_kib};
use verdict::{SessionOutcome, SoakReport};

/// What to soak and for how long.
#[derive(Clone, Debug)]
pub struct SoakOptions {
    /// Total time, s (sessions are started while time is left).
    pub seconds: f64,
    /// Length of one session's loop, s (>= 20).
    pub session_s: f64,
    /// Seed of the schedule.
    pub seed: u64,
    /// Output folder (one sub-folder per session, `soak.json`, `soak.md`).
    pub out: PathBuf,
    /// The driver's feedback staleness deadline, ms (the hardware's is 25).
    pub stale_after_ms: f64,
    /// `firmware-host` (the emulator and the robot process).
    pub firmware_host: PathBuf,
    /// `embodirsi-policy` (the policy process).
    pub policy: PathBuf,
}

/// Runs the soak; the report says what passed (the caller turns failures into the exit
/// status).
pub fn run(options: &SoakOptions) -> Result<SoakReport> {
    if !(options.session_s >= 20.0 && options.session_s.is_finite()) {
        bail!("--session-s: {} is invalid, expected at least 20 s", options.session_s);
    }
    if !(options.seconds > 0.0 && options.seconds.is_finite()) {
        bail!("--minutes must be > 0");
    }
    if !(options.stale_after_ms > 0.0 && options.stale_after_ms <= 1000.0) {
        bail!("--stale-after-ms: {} is invalid, expected (0, 1000]", options.stale_after_ms);
    }
    for exe in [&options.firmware_host, &options.policy] {
        if !exe.is_file() {
            bail!("{} does not exist (build it: cargo build -p firmware-host -p policy-bridge)", exe.display());
        }
    }
    std::fs::create_dir_all(&options.out).with_context(|| format!("creating {}", options.out.display()))?;
    let started = Instant::now();
    let mut report = SoakReport::new(options);
    let mut index = 0;
    let bar = batch::progress::bar(options.seconds as u64, "soak", "s");
    while started.elapsed().as_secs_f64() + options.session_s + 10.0 <= options.seconds || index == 0 {
        let plan = plan::session(options.seed, index, options.session_s, options.stale_after_ms);
        let outcome = run_session(options, &plan)?;
        bar.set_position(started.elapsed().as_secs());
        // Above the bar (a hidden bar, as in a log, prints it plainly).
        if bar.is_hidden() {
            eprintln!("{}", outcome.line());
        } else {
            bar.println(outcome.line());
        }
        report.add(outcome);
        report.write(&options.out, started.elapsed().as_secs_f64())?;
        index += 1;
    }
    bar.finish_and_clear();
    report.write(&options.out, started.elapsed().as_secs_f64())?;
    Ok(report)
}

/// Sleeps until `at_s` after `t0`.
fn sleep_until(t0: Instant, at_s: f64) {
    let due = t0 + Duration::from_secs_f64(at_s.max(0.0));
    let now = Instant::now();
    if due > now {
        std::thread::sleep(due - now);
    }
}

/// Waits until the robot process says its loop starts (it prints the real-time setup
/// just before), or fails with what it said.
fn wait_for_loop(dir: &std::path::Path, robot: &mut Reaped) -> Result<Instant> {
    let log = dir.join("robot.log");
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if text.contains("real-time setup:") {
            return Ok(Instant::now());
        }
        let exited = robot.0.as_mut().and_then(|c| c.try_wait().ok().flatten());
        if exited.is_some() || Instant::now() > deadline {
            bail!("the robot process did not start its loop: {}", text.trim());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// One session: the processes, the plan, the checks.
fn run_session(options: &SoakOptions, plan: &SessionPlan) -> Result<SessionOutcome> {
    let dir = options.out.join(format!("session-{:03}", plan.index));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let mut emulator = processes::start_emulator(&options.firmware_host, &dir)?;
    let (policy, url) = processes::start_policy(&options.policy, &dir)?;
    let config = processes::run_config(&dir, &url, options.session_s + 5.0, options.stale_after_ms)?;
    let (mut robot, mut keys) = processes::start_robot(&options.firmware_host, &dir, &config)?;
    let t0 = wait_for_loop(&dir, &mut robot)?;
    let mut outcome = SessionOutcome::new(plan);
    sleep_until(t0, plan::SETTLE_S);
    outcome.rss_early_kib = [robot.pid().and_then(rss_kib), emulator.pid().and_then(rss_kib)];
    for (at_s, d) in &plan.disturbances {
        sleep_until(t0, *at_s);
        outcome.robot_rss_trace.push((*at_s, robot.pid().and_then(rss_kib).unwrap_or(0)));
        match d {
            Disturbance::Emulator { command, undo, for_s } => {
                inject(&dir, command)?;
                sleep_until(t0, at_s + for_s);
                inject(&dir, undo)?;
            }
            Disturbance::Takeover { for_s } => {
                press(&mut keys, 't')?;
                sleep_until(t0, at_s + for_s);
                press(&mut keys, 'r')?;
            }
            Disturbance::Mark { key } => press(&mut keys, *key)?,
        }
    }
    sleep_until(t0, plan.stop_at_s);
    outcome.rss_late_kib = [robot.pid().and_then(rss_kib), emulator.pid().and_then(rss_kib)];
    let injected_ns = monotonic_now_ns();
    match &plan.stop {
        StopFault::Emulator(command) => inject(&dir, command)?,
        StopFault::PolicyCrash => policy.signal(libc::SIGKILL),
        StopFault::PolicyHang => policy.signal(libc::SIGSTOP),
        StopFault::OperatorEstop => press(&mut keys, 'e')?,
    }
    // Longer than any fault's budget, then the operator ends the run (Ctrl-C).
    std::thread::sleep(Duration::from_secs_f64(verdict::budget_s(&plan.stop, options.stale_after_ms) + 1.0));
    let (robot_out, robot_exited) = robot.interrupt(Duration::from_secs(15));
    let (emulator_out, _) = emulator.interrupt(Duration::from_secs(10));
    policy.signal(libc::SIGCONT);
    drop(policy);
    outcome.judge(
        options,
        injected_ns,
        processes::last_json(&robot_out),
        robot_exited,
        processes::last_json(&emulator_out),
        &dir,
    );
    Ok(outcome)
}
