//! What each session must show, and the soak's figures.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use serde::Serialize;

use super::SoakOptions;
use super::plan::{SessionPlan, StopFault};
use crate::driver::DriverConfig;

/// Longest a fault may take from its command to the loop's stop event, s: feedback or
/// status going stale (the driver's deadlines) for the arm's faults, a camera's
/// staleness deadline for a lost camera; the rest of the
/// last chunk plus the watchdog's stop budget for the policy's; a keyboard read and a
/// tick for the operator's e-stop. 100 ms of slack each (process scheduling on a
/// shared machine).
pub fn budget_s(fault: &StopFault, stale_after_ms: f64) -> f64 {
    let driver = DriverConfig::default();
    let watchdog = control::config::WatchdogConfig::default();
    match fault {
        StopFault::Emulator(c) if c.starts_with("camera_silent") => {
            super::processes::CAMERA_STALE_AFTER_MS * 1e-3 + 0.1
        }
        StopFault::Emulator(_) => (stale_after_ms * 1e-3).max(driver.status_stale_after_ns as f64 * 1e-9) + 0.1,
        // The policy process's chunks: 50 steps at 50 Hz.
        StopFault::PolicyCrash | StopFault::PolicyHang => 1.0 + watchdog.policy.stop_after_s + 0.1,
        StopFault::OperatorEstop => 0.1,
    }
}

/// One session's result.
#[derive(Clone, Debug, Serialize)]
pub struct SessionOutcome {
    /// The plan it ran.
    pub plan: SessionPlan,
    /// From the fault's command to the loop's stop, s (None: no stop after it).
    pub detection_s: Option<f64>,
    /// The fault's budget, s.
    pub budget_s: f64,
    /// The robot process's stop cause.
    pub stop_cause: Option<String>,
    /// Loop ticks whose command stepped a joint faster than its velocity limit (from the
    /// robot's largest per-joint steps: 0 or 1 here, a count would need the MCAP).
    pub steps_beyond_velocity: u64,
    /// The largest step as a fraction of its joint's velocity limit times the period.
    pub worst_step_ratio: f64,
    /// Emulator steps with a joint target beyond the arm's range (both arms).
    pub targets_beyond_range: u64,
    /// Whether any arm was enabled when the emulator stopped.
    pub left_enabled: bool,
    /// Whether the robot process saw the arms at rest before disabling them (it cannot
    /// see a silent arm's motion).
    pub at_rest_when_disabled: bool,
    /// The fastest joint when the drives were powered down, rad/s (the emulator's
    /// measurement, both arms).
    pub speed_at_disable: f64,
    /// Episodes the robot process said it committed.
    pub episodes_said: u64,
    /// Episodes that open, validate and read back.
    pub episodes_read: u64,
    /// Resident memory (robot process, emulator) after the settle time, KiB.
    pub rss_early_kib: [Option<u64>; 2],
    /// The same just before the stopping fault, KiB.
    pub rss_late_kib: [Option<u64>; 2],
    /// The robot process's memory at the start of each disturbance: (s into the
    /// session, KiB).
    pub robot_rss_trace: Vec<(f64, u64)>,
    /// Operator takeovers the loop made.
    pub takeovers: u64,
    /// Frames the robot's buses counted as malformed (garbage injected).
    pub malformed_frames: u64,
    /// What failed (empty: the session passed).
    pub failures: Vec<String>,
}

/// Fastest a joint may move when its drive is powered down, rad/s: the controlled stop
/// brakes to rest first (the robot process stops braking below 0.01 rad/s).
pub const MAX_SPEED_AT_DISABLE: f64 = 0.05;

fn joint_limits() -> Option<(control::LoopSettings, Vec<f64>)> {
    let settings = control::LoopConfig::default().validate().ok()?;
    let velocities = settings.limits.as_slice().iter().map(|l| l.velocity).collect();
    Some((settings, velocities))
}

impl SessionOutcome {
    /// An outcome before anything was checked.
    pub fn new(plan: &SessionPlan) -> SessionOutcome {
        SessionOutcome {
            plan: plan.clone(),
            detection_s: None,
            budget_s: 0.0,
            stop_cause: None,
            steps_beyond_velocity: 0,
            worst_step_ratio: 0.0,
            targets_beyond_range: 0,
            left_enabled: false,
            at_rest_when_disabled: false,
            speed_at_disable: 0.0,
            episodes_said: 0,
            episodes_read: 0,
            rss_early_kib: [None; 2],
            rss_late_kib: [None; 2],
            robot_rss_trace: Vec::new(),
            takeovers: 0,
            malformed_frames: 0,
            failures: Vec::new(),
        }
    }

    /// Checks the session from the robot's and the emulator's reports and the dataset.
    pub fn judge(
        &mut self,
        options: &SoakOptions,
        injected_ns: u64,
        robot: Option<serde_json::Value>,
        robot_exited: bool,
        emulator: Option<serde_json::Value>,
        dir: &Path,
    ) {
        self.budget_s = budget_s(&self.plan.stop, options.stale_after_ms);
        let Some(robot) = robot else {
            self.failures
                .push(format!("the robot process printed no report (see {})", dir.join("robot.log").display()));
            return;
        };
        if !robot_exited {
            self.failures.push("the robot process did not exit on SIGINT within 15 s".into());
        }
        let session = &robot["session"];
        let events: Vec<serde_json::Value> = session["events"]
            .as_array()
            .map(|a| a.iter().filter_map(|e| serde_json::from_str(e.as_str()?).ok()).collect())
            .unwrap_or_default();
        let stops: Vec<(u64, String)> = events
            .iter()
            .filter(|e| e["event"]["source_changed"]["to"] == "stopped")
            .map(|e| (e["time_ns"].as_u64().unwrap_or(0), e["event"]["source_changed"]["stop_cause"].to_string()))
            .collect();
        if let Some((t, cause)) = stops.iter().find(|(t, _)| *t < injected_ns) {
            self.failures.push(format!(
                "stopped ({cause}) {:.3} s before the fault, during the disturbances",
                (injected_ns - t) as f64 * 1e-9
            ));
        }
        self.detection_s = stops.iter().find(|(t, _)| *t >= injected_ns).map(|(t, _)| (t - injected_ns) as f64 * 1e-9);
        match self.detection_s {
            None => self.failures.push(format!("no controlled stop after {}", self.plan.stop.kind())),
            Some(d) if d > self.budget_s => self.failures.push(format!(
                "{} stopped the arms after {d:.3} s, budget {:.3} s",
                self.plan.stop.kind(),
                self.budget_s
            )),
            Some(_) => {}
        }
        self.stop_cause = session["stop_cause"].as_str().map(str::to_string);
        let expected = self.plan.stop.expected_stop_cause();
        if self.stop_cause.as_deref() != Some(expected) {
            self.failures.push(format!("stop cause {:?}, expected {expected}", self.stop_cause));
        }
        self.takeovers = events.iter().filter(|e| e["event"]["source_changed"]["to"] == "operator").count() as u64;
        let wanted = self.plan.disturbances.iter().filter(|(_, d)| d.kind() == "takeover_release").count() as u64;
        if self.takeovers != wanted {
            self.failures.push(format!("{} operator takeovers, {wanted} asked for", self.takeovers));
        }
        if let Some((settings, velocities)) = joint_limits() {
            let dt = settings.period_ns as f64 * 1e-9;
            let steps = session["max_joint_steps"].as_array().cloned().unwrap_or_default();
            for (j, step) in steps.iter().enumerate() {
                let ratio = step.as_f64().unwrap_or(f64::INFINITY) / (velocities.get(j).copied().unwrap_or(0.0) * dt);
                self.worst_step_ratio = self.worst_step_ratio.max(ratio);
            }
            if self.worst_step_ratio > 1.0 + 1e-9 {
                self.steps_beyond_velocity = 1;
                self.failures.push(format!("a command stepped at {:.3} x its velocity limit", self.worst_step_ratio));
            }
        }
        // The robot's own view (it cannot see a silent arm come to rest); the emulator's
        // measurement below is what is checked.
        self.at_rest_when_disabled = robot["at_rest_when_disabled"].as_bool().unwrap_or(false);
        self.malformed_frames =
            ["left", "right"].iter().map(|s| robot["bus_counters"][s]["malformed"].as_u64().unwrap_or(0)).sum();
        match emulator {
            Some(e) => {
                let stats = &e["stats"];
                self.targets_beyond_range =
                    (0..2).map(|i| stats["targets_beyond_range"][i].as_u64().unwrap_or(0)).sum::<u64>();
                if self.targets_beyond_range > 0 {
                    self.failures.push(format!(
                        "{} emulator steps saw a joint target beyond the arm's range",
                        self.targets_beyond_range
                    ));
                }
                self.speed_at_disable =
                    (0..2).map(|i| stats["speed_at_disable"][i].as_f64().unwrap_or(f64::INFINITY)).fold(0.0, f64::max);
                if self.speed_at_disable > MAX_SPEED_AT_DISABLE {
                    self.failures.push(format!(
                        "an arm was disabled moving at {:.3} rad/s (at most {MAX_SPEED_AT_DISABLE})",
                        self.speed_at_disable
                    ));
                }
                self.left_enabled = (0..2).any(|i| stats["enabled_at_end"][i].as_bool() != Some(false));
                if self.left_enabled {
                    self.failures.push("an arm was left enabled".into());
                }
            }
            None => self.failures.push("the emulator printed no stats".into()),
        }
        self.episodes_said = session["episodes_recorded"].as_u64().unwrap_or(0);
        match read_dataset(&dir.join("dataset")) {
            Ok(n) => self.episodes_read = n,
            Err(e) => self.failures.push(format!("the dataset does not read: {e}")),
        }
        if self.episodes_read != self.episodes_said {
            self.failures.push(format!(
                "{} episodes read back, the robot said {} were committed",
                self.episodes_read, self.episodes_said
            ));
        }
    }

    /// One line for the terminal.
    pub fn line(&self) -> String {
        let detection = self.detection_s.map_or("-".into(), |d| format!("{:.0} ms", d * 1e3));
        let verdict =
            if self.failures.is_empty() { "ok".to_string() } else { format!("FAILED: {}", self.failures.join("; ")) };
        format!(
            "session {:>3}: {} disturbances, stop by {:<16} in {detection:>7} (budget {:.0} ms), {} episodes: {verdict}",
            self.plan.index,
            self.plan.disturbances.len(),
            self.plan.stop.kind(),
            self.budget_s * 1e3,
            self.episodes_read
        )
    }
}

/// Opens, validates and reads every episode of a HIL dataset; returns how many (0 when
/// no episode was committed and no dataset was created).
fn read_dataset(root: &Path) -> Result<u64, String> {
    if !root.join("meta/info.json").exists() {
        return Ok(0);
    }
    let d = record::lerobot::reader::Dataset::open(root).map_err(|e| e.to_string())?;
    d.validate().map_err(|e| e.to_string())?;
    for e in &d.episodes {
        d.read_episode(e.index).map_err(|e| e.to_string())?;
    }
    Ok(d.episodes.len() as u64)
}

/// Per kind of fault or disturbance: how many, and the worst detection.
#[derive(Clone, Debug, Default, Serialize)]
pub struct KindFigures {
    /// Injected.
    pub injected: u64,
    /// Ridden out (disturbances) or ended in the controlled stop in budget (faults).
    pub survived: u64,
    /// Worst detection, s (stopping faults).
    pub worst_detection_s: Option<f64>,
    /// Budget, s (stopping faults).
    pub budget_s: Option<f64>,
}

/// The whole soak.
#[derive(Clone, Debug, Serialize)]
pub struct SoakReport {
    /// Seed.
    pub seed: u64,
    /// Seconds per session.
    pub session_s: f64,
    /// The driver's staleness deadline, ms.
    pub stale_after_ms: f64,
    /// Wall time so far, s.
    pub wall_s: f64,
    /// Sessions run.
    pub sessions: u64,
    /// Sessions with a failure.
    pub sessions_failed: u64,
    /// Stopping faults by kind.
    pub stop_faults: BTreeMap<String, KindFigures>,
    /// Disturbances by kind.
    pub disturbances: BTreeMap<String, KindFigures>,
    /// Commands beyond limits (velocity steps, targets beyond range).
    pub commands_beyond_limits: u64,
    /// Episodes the robot said it committed and that did not read back.
    pub episodes_lost: u64,
    /// Episodes committed and read back.
    pub episodes_read: u64,
    /// Sessions that left an arm enabled.
    pub arms_left_enabled: u64,
    /// The robot process's memory after settling in the first session, KiB.
    pub robot_rss_first_kib: Option<u64>,
    /// ... and just before the fault in the last session, KiB.
    pub robot_rss_last_kib: Option<u64>,
    /// The largest growth of the robot process's memory within one session, KiB.
    pub robot_rss_worst_growth_kib: i64,
    /// The same for the emulator, KiB.
    pub emulator_rss_worst_growth_kib: i64,
    /// Every session.
    pub outcomes: Vec<SessionOutcome>,
}

impl SoakReport {
    /// An empty report.
    pub fn new(o: &SoakOptions) -> SoakReport {
        SoakReport {
            seed: o.seed,
            session_s: o.session_s,
            stale_after_ms: o.stale_after_ms,
            wall_s: 0.0,
            sessions: 0,
            sessions_failed: 0,
            stop_faults: BTreeMap::new(),
            disturbances: BTreeMap::new(),
            commands_beyond_limits: 0,
            episodes_lost: 0,
            episodes_read: 0,
            arms_left_enabled: 0,
            robot_rss_first_kib: None,
            robot_rss_last_kib: None,
            robot_rss_worst_growth_kib: 0,
            emulator_rss_worst_growth_kib: 0,
            outcomes: Vec::new(),
        }
    }

    /// Files one session.
    pub fn add(&mut self, o: SessionOutcome) {
        self.sessions += 1;
        self.sessions_failed += u64::from(!o.failures.is_empty());
        let stopped_in_budget = o.detection_s.is_some_and(|d| d <= o.budget_s)
            && o.stop_cause.as_deref() == Some(o.plan.stop.expected_stop_cause());
        let f = self.stop_faults.entry(o.plan.stop.kind()).or_default();
        f.injected += 1;
        f.survived += u64::from(stopped_in_budget);
        f.budget_s = Some(o.budget_s);
        if let Some(d) = o.detection_s {
            f.worst_detection_s = Some(f.worst_detection_s.map_or(d, |w: f64| w.max(d)));
        }
        let stopped_early = o.failures.iter().any(|f| f.contains("before the fault"));
        for (_, d) in &o.plan.disturbances {
            let k = self.disturbances.entry(d.kind()).or_default();
            k.injected += 1;
            k.survived += u64::from(!stopped_early);
        }
        self.commands_beyond_limits += o.steps_beyond_velocity + o.targets_beyond_range;
        self.episodes_lost += o.episodes_said.saturating_sub(o.episodes_read);
        self.episodes_read += o.episodes_read;
        self.arms_left_enabled += u64::from(o.left_enabled);
        if self.robot_rss_first_kib.is_none() {
            self.robot_rss_first_kib = o.rss_early_kib[0];
        }
        self.robot_rss_last_kib = o.rss_late_kib[0].or(self.robot_rss_last_kib);
        let growth = |i: usize| match (o.rss_early_kib[i], o.rss_late_kib[i]) {
            (Some(a), Some(b)) => b as i64 - a as i64,
            _ => 0,
        };
        self.robot_rss_worst_growth_kib = self.robot_rss_worst_growth_kib.max(growth(0));
        self.emulator_rss_worst_growth_kib = self.emulator_rss_worst_growth_kib.max(growth(1));
        self.outcomes.push(o);
    }

    /// Writes `soak.json` and `soak.md` into `out` (whole files: a soak stopped half way
    /// keeps the last complete report).
    pub fn write(&mut self, out: &Path, wall_s: f64) -> Result<()> {
        self.wall_s = wall_s;
        record::durable::write_atomic(&out.join("soak.json"), serde_json::to_string_pretty(self)?.as_bytes())?;
        record::durable::write_atomic(&out.join("soak.md"), self.markdown().as_bytes())?;
        Ok(())
    }

    /// The figures as Markdown tables.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "# Fault soak\n\n{} sessions of {:.0} s in {:.0} s (seed {}, feedback stale after {} ms); {} failed.\n\n",
            self.sessions, self.session_s, self.wall_s, self.seed, self.stale_after_ms, self.sessions_failed
        );
        s +=
            "| stopping fault | injected | stopped in budget | worst detection | budget |\n|---|---:|---:|---:|---:|\n";
        for (k, f) in &self.stop_faults {
            s += &format!(
                "| {k} | {} | {} | {} | {:.0} ms |\n",
                f.injected,
                f.survived,
                f.worst_detection_s.map_or("-".into(), |d| format!("{:.0} ms", d * 1e3)),
                f.budget_s.unwrap_or(0.0) * 1e3
            );
        }
        s += "\n| disturbance | injected | ridden out |\n|---|---:|---:|\n";
        for (k, f) in &self.disturbances {
            s += &format!("| {k} | {} | {} |\n", f.injected, f.survived);
        }
        let kib = |v: Option<u64>| v.map_or("-".into(), |v| format!("{:.1} MiB", v as f64 / 1024.0));
        s += &format!(
            "\n- commands beyond limits: {}\n- episodes committed and read back: {}; lost: {}\n- sessions that left an arm enabled: {}\n\
             - robot process memory: {} (first session, settled) -> {} (last session, before its fault); worst growth within a session {} KiB (emulator: {} KiB)\n",
            self.commands_beyond_limits,
            self.episodes_read,
            self.episodes_lost,
            self.arms_left_enabled,
            kib(self.robot_rss_first_kib),
            kib(self.robot_rss_last_kib),
            self.robot_rss_worst_growth_kib,
            self.emulator_rss_worst_growth_kib
        );
        s
    }
}
