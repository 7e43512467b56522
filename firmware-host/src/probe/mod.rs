//! `firmware-host probe`: the bring-up check of a station, which never enables or moves
//! a drive. It opens both arms' buses through [`ListenOnly`] (the only frame it can
//! send is the firmware query), listens for a window and reports per arm, in a table:
//!
//! - **interface**: up, 1 Mbit/s, `restart-ms` set, error-active (what Linux reports;
//!   the emulated bus has no OS interface to read);
//! - **feedback**: every feedback frame kind arrives, and its worst gap is within the
//!   driver's staleness budget (`[driver] stale_after_ns` / `status_stale_after_ns`):
//!   what `firmware-host run` would fault on;
//! - **firmware**: the version the arm reports to the query (a warning if none);
//! - **joints**: every joint and the gripper within the configured limits (`[loop.limits]`);
//! - **status**: no e-stop, collision, error code or driver fault bits, and the drives
//!   not already enabled by something else;
//! - **leader**: with `[operator] leader_arms`, the leader's frames within their budget;
//! - **bus**: no error frames, malformed or unknown frames.
//!
//! The station is ready when no row is "not ready"; warnings do not block.

pub mod interface;
pub mod listen;

use std::time::{Duration, Instant};

use control::joint::ARM_JOINT_NAMES;
use control::{Arm, FaultSet};
use serde::Serialize;

use crate::can::{BusHealth, CanBus};
use crate::config::RunConfig;
use crate::protocol::{CanFrame, arm_status, driver_status};
pub use interface::InterfaceState;
pub use listen::{Capture, FrameKind, ListenOnly};

/// How a check came out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Readiness {
    /// Fine.
    Ready,
    /// Worth a look; does not block.
    Warning,
    /// The station must not run like this.
    NotReady,
}

impl Readiness {
    fn word(self) -> &'static str {
        match self {
            Readiness::Ready => "ready",
            Readiness::Warning => "warning",
            Readiness::NotReady => "NOT READY",
        }
    }
}

/// One row of the table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Check {
    /// `left` or `right`.
    pub arm: &'static str,
    /// What was checked (`feedback`, `joints`, ...).
    pub check: &'static str,
    /// How it came out.
    pub status: Readiness,
    /// What was seen, and for a problem what to do.
    pub detail: String,
}

/// What the probe found.
#[derive(Clone, Debug, Serialize)]
pub struct ProbeReport {
    /// No check is "not ready".
    pub ready: bool,
    /// Length of the listening window, s.
    pub window_s: f64,
    /// The rows, left arm first.
    pub checks: Vec<Check>,
    /// Firmware version per arm (left, right), where the arm told it.
    pub firmware: [Option<String>; 2],
    /// Frames the probe sent per arm: firmware queries only.
    pub queries_sent: [u64; 2],
}

impl ProbeReport {
    /// The readiness table (plain text, one row per check) and the verdict.
    pub fn table(&self) -> String {
        let mut out = format!("{:<6} {:<10} {:<10} detail\n", "arm", "check", "status");
        for c in &self.checks {
            out.push_str(&format!("{:<6} {:<10} {:<10} {}\n", c.arm, c.check, c.status.word(), c.detail));
        }
        let verdict = match self.ready {
            true => "station ready: nothing was enabled or moved".to_string(),
            false => {
                let names: Vec<String> = self
                    .checks
                    .iter()
                    .filter(|c| c.status == Readiness::NotReady)
                    .map(|c| format!("{} {}", c.arm, c.check))
                    .collect();
                format!("station NOT READY ({}); nothing was enabled or moved", names.join(", "))
            }
        };
        out.push_str(&verdict);
        out.push('\n');
        out
    }
}

/// Every frame heard or sent, with its wall-clock time (s since the Unix epoch) and bus:
/// what `--record` writes as a candump log.
pub type Traffic = Vec<(f64, String, CanFrame)>;

/// Most frames kept for `--record` (about 20 s of two busy buses).
pub const MAX_RECORDED: usize = 200_000;

/// Listens on both buses for `seconds`, one thread per bus so that every frame is
/// stamped as it arrives, querying each arm's firmware at the start (and again half way
/// if it has not answered). With `traffic`, keeps every frame (both buses, in time order).
pub fn listen<B: CanBus>(
    buses: &mut [ListenOnly<B>; 2],
    seconds: f64,
    traffic: Option<&mut Traffic>,
) -> ([Capture; 2], [u64; 2]) {
    let t0 = Instant::now();
    let epoch = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64());
    let window = Duration::from_secs_f64(seconds);
    let keep = traffic.is_some();
    let [left, right] = buses;
    let (a, b) = std::thread::scope(|s| {
        let l = s.spawn(|| listen_one(left, t0, window, keep.then_some(epoch)));
        let r = s.spawn(|| listen_one(right, t0, window, keep.then_some(epoch)));
        (l.join(), r.join())
    });
    // A listener cannot panic (it only files frames), but if one did, its arm reads as
    // silent rather than taking the probe down.
    let fallback = || (Capture::default(), 0, Traffic::new());
    let ((mut ca, qa, ta), (mut cb, qb, tb)) = (a.unwrap_or_else(|_| fallback()), b.unwrap_or_else(|_| fallback()));
    let end = t0.elapsed().as_nanos() as u64;
    ca.close(end);
    cb.close(end);
    if let Some(t) = traffic {
        t.extend(ta.into_iter().chain(tb));
        t.sort_by(|x, y| x.0.total_cmp(&y.0));
        t.truncate(MAX_RECORDED);
    }
    ([ca, cb], [qa, qb])
}

/// One bus's listener: its capture, the queries it sent and (with `epoch`, the wall
/// clock at `t0`) its traffic.
fn listen_one<B: CanBus>(
    bus: &mut ListenOnly<B>,
    t0: Instant,
    window: Duration,
    epoch: Option<f64>,
) -> (Capture, u64, Traffic) {
    let mut capture = Capture::default();
    let mut traffic = Traffic::new();
    let mut queries = 0;
    let keep = |traffic: &mut Traffic, name: &str, frame: CanFrame| {
        if let Some(epoch) = epoch
            && traffic.len() < MAX_RECORDED
        {
            traffic.push((epoch + t0.elapsed().as_secs_f64(), name.to_string(), frame));
        }
    };
    let mut query = |bus: &mut ListenOnly<B>, capture: &mut Capture, traffic: &mut Traffic| match bus.query_firmware() {
        Ok(frame) => {
            queries += 1;
            capture.query_sent = Some(Ok(()));
            keep(traffic, bus.name(), frame);
        }
        Err(e) => capture.query_sent = Some(Err(e.to_string())),
    };
    query(bus, &mut capture, &mut traffic);
    let mut asked_again = false;
    while let Some(left) = window.checked_sub(t0.elapsed()) {
        if !asked_again && t0.elapsed() >= window / 2 {
            asked_again = true;
            if capture.firmware_version().is_none() {
                query(bus, &mut capture, &mut traffic);
            }
        }
        match bus.recv_timeout(left.min(Duration::from_millis(5)).max(Duration::from_micros(100))) {
            Ok(Some(item)) => {
                if let crate::can::Incoming::Data(frame) = item {
                    keep(&mut traffic, bus.name(), frame);
                }
                capture.file(item, t0.elapsed().as_nanos() as u64);
            }
            Ok(None) => {}
            Err(_) => {
                capture.receive_errors += 1;
                // A failing socket would otherwise spin.
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
    (capture, queries, traffic)
}

/// The rows of both arms from what was heard: `interfaces` holds what the OS said of
/// each bus (`None`: an emulated bus, which has no OS interface).
pub fn assess(
    captures: &[Capture; 2],
    queries: [u64; 2],
    interfaces: [Option<Result<InterfaceState, String>>; 2],
    names: [&str; 2],
    config: &RunConfig,
) -> Result<ProbeReport, control::ConfigError> {
    let limits = config.control.limits.to_joint_limits().map_err(control::ConfigError::from)?;
    let mut checks = Vec::new();
    for (i, arm) in [Arm::Left, Arm::Right].into_iter().enumerate() {
        let side = if i == 0 { "left" } else { "right" };
        let c = &captures[i];
        let mut row = |check, status, detail: String| checks.push(Check { arm: side, check, status, detail });
        let (status, detail) = interface_row(names[i], interfaces[i].as_ref());
        row("interface", status, detail);
        let (status, detail) = feedback_row(c, config);
        row("feedback", status, detail);
        let (status, detail) = match (c.firmware_version(), &c.query_sent) {
            (Some(v), _) => (Readiness::Ready, v),
            (None, Some(Err(e))) => (Readiness::Warning, format!("the firmware query could not be sent: {e}")),
            (None, _) => (Readiness::Warning, "no reply to the firmware query (0x4AF)".into()),
        };
        row("firmware", status, detail);
        let (status, detail) = joints_row(c, arm, &limits, config.driver.gripper_stroke_mm);
        row("joints", status, detail);
        let (status, detail) = status_row(c);
        row("status", status, detail);
        if config.operator.leader_arms {
            let (status, detail) = leader_row(c);
            row("leader", status, detail);
        }
        let (status, detail) = bus_row(c);
        row("bus", status, detail);
    }
    let ready = checks.iter().all(|c| c.status != Readiness::NotReady);
    let window_s = captures[0].window_s();
    Ok(ProbeReport {
        ready,
        window_s,
        checks,
        firmware: [captures[0].firmware_version(), captures[1].firmware_version()],
        queries_sent: queries,
    })
}

fn interface_row(name: &str, state: Option<&Result<InterfaceState, String>>) -> (Readiness, String) {
    match state {
        None => (Readiness::Ready, format!("{name}: emulated bus (no OS interface to read)")),
        Some(Err(e)) => (Readiness::Warning, format!("{name}: could not read its settings: {e}")),
        Some(Ok(s)) => {
            let problems = interface::problems(name, s);
            if problems.is_empty() {
                let (tx, rx) = s.berr_counter.unwrap_or((0, 0));
                let detail = format!(
                    "{name}: up, {} bit/s, restart-ms {}, error counters tx {tx} rx {rx}, {} bus-off since up",
                    s.bitrate.unwrap_or(0),
                    s.restart_ms.unwrap_or(0),
                    s.bus_off.unwrap_or(0)
                );
                (Readiness::Ready, detail)
            } else {
                (Readiness::NotReady, format!("{name} {}", problems.join("; ")))
            }
        }
    }
}

fn feedback_row(c: &Capture, config: &RunConfig) -> (Readiness, String) {
    if c.frames == 0 {
        return (
            Readiness::NotReady,
            format!("no frames in {:.1} s: is the arm powered, and its CAN cable on this interface?", c.window_s()),
        );
    }
    let mut parts = Vec::new();
    let mut problems = Vec::new();
    for kind in FrameKind::ALL.into_iter().filter(|k| *k != FrameKind::Leader) {
        let budget_ms = match kind {
            FrameKind::MotorsSlow | FrameKind::ArmStatus => config.driver.status_stale_after_ns,
            _ => config.driver.stale_after_ns,
        } as f64
            * 1e-6;
        match c.stream(kind) {
            None if c.heard(kind) => problems.push(format!("{}: some frames missing", kind.name())),
            None => problems.push(format!("{}: none", kind.name())),
            Some(s) => {
                parts.push(format!("{} {:.0} Hz", kind.name(), c.rate_hz(kind, &s)));
                if s.worst_gap_ms > budget_ms {
                    problems.push(format!(
                        "{}: a {:.0} ms gap, beyond the driver's {budget_ms:.0} ms",
                        kind.name(),
                        s.worst_gap_ms
                    ));
                }
            }
        }
    }
    match problems.is_empty() {
        true => (Readiness::Ready, parts.join(", ")),
        false => (Readiness::NotReady, problems.join("; ")),
    }
}

fn joints_row(c: &Capture, arm: Arm, limits: &control::JointLimits, stroke_mm: f64) -> (Readiness, String) {
    let fb = &c.feedback;
    if !fb.has_joints() || fb.gripper_at == 0 {
        return (Readiness::NotReady, "no joint readings".into());
    }
    let mut readings: Vec<f64> = fb.joints.to_vec();
    readings.push(fb.gripper_mm / stroke_mm);
    let outside: Vec<String> = readings
        .iter()
        .enumerate()
        .filter_map(|(k, &q)| {
            let l = limits.joint(arm.offset() + k);
            (q < l.min || q > l.max)
                .then(|| format!("{} {q:.3} outside [{:.3}, {:.3}]", ARM_JOINT_NAMES[k], l.min, l.max))
        })
        .collect();
    match outside.is_empty() {
        true => (Readiness::Ready, "all 7 readings within the limits".into()),
        false => (
            Readiness::NotReady,
            format!(
                "{}: move it back by hand with the drives off, or check the encoder / the limits",
                outside.join("; ")
            ),
        ),
    }
}

fn status_row(c: &Capture) -> (Readiness, String) {
    let fb = &c.feedback;
    if fb.status_at == 0 {
        return (Readiness::NotReady, "no arm status frame (0x2A1)".into());
    }
    let mut problems = Vec::new();
    match fb.arm_status {
        arm_status::NORMAL => {}
        arm_status::EMERGENCY_STOP => problems.push("e-stop engaged: release it, then resume the arm".to_string()),
        arm_status::COLLISION => problems.push("collision reported: check the arm, then resume it".into()),
        s => problems.push(format!("arm status {s:#04x} (not normal)")),
    }
    if fb.err_code != 0 {
        problems.push(format!("error code {:#06x} (bits 0-5: joint limit, 8-13: joint communication)", fb.err_code));
    }
    let faults = FaultSet(fb.reported_faults().0 & !(FaultSet::ARM_ESTOP.0 | FaultSet::COLLISION.0));
    if faults != FaultSet::NONE {
        problems.push(format!("driver faults {faults:?}"));
    }
    let enabled = (0..6).filter(|k| fb.motor_status[*k] & driver_status::ENABLED != 0).count();
    if enabled > 0 {
        problems
            .push(format!("{enabled} joint drives already enabled: another controller has this arm (stop it first)"));
    }
    match problems.is_empty() {
        true => (Readiness::Ready, "normal, no fault bits, drives off".into()),
        false => (Readiness::NotReady, problems.join("; ")),
    }
}

fn leader_row(c: &Capture) -> (Readiness, String) {
    let budget_ms = crate::operator::LEADER_MAX_AGE_NS as f64 * 1e-6;
    match c.stream(FrameKind::Leader) {
        None => (
            Readiness::NotReady,
            "no leader frames (0x155..0x157): is the leader arm powered, in teaching mode, on this bus?".into(),
        ),
        Some(s) if s.worst_gap_ms > budget_ms => (
            Readiness::NotReady,
            format!("leader frames with a {:.0} ms gap, beyond the takeover's {budget_ms:.0} ms", s.worst_gap_ms),
        ),
        Some(s) => (Readiness::Ready, format!("leader {:.0} Hz", c.rate_hz(FrameKind::Leader, &s))),
    }
}

fn bus_row(c: &Capture) -> (Readiness, String) {
    let counts = format!(
        "{} error frames, {} malformed, {} unknown IDs, {} receive errors",
        c.error_frames, c.malformed, c.unknown, c.receive_errors
    );
    match c.worst_health {
        Some(BusHealth::Off) | Some(BusHealth::Passive) => {
            (Readiness::NotReady, format!("controller went {:?}: {counts}", c.worst_health.unwrap_or(BusHealth::Off)))
        }
        _ if c.error_frames + c.malformed + c.receive_errors > 0 => (Readiness::Warning, counts),
        _ => (Readiness::Ready, counts),
    }
}
