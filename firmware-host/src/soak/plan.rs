//! The soak's seeded schedule: per session, disturbances the station must ride out and
//! one fault that must end in the controlled stop, each at a time of the session.

use serde::Serialize;

use crate::emulator::Rng;

/// A fault that must stop the arms, and how it is caused.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "by", content = "what")]
pub enum StopFault {
    /// A run-time emulator command (`estop left`, `silent_motor right 3`,
    /// `camera_silent 1`, ...).
    Emulator(String),
    /// The policy process is killed (SIGKILL): a crash.
    PolicyCrash,
    /// The policy process is frozen (SIGSTOP): a hang; its socket stays open.
    PolicyHang,
    /// The operator's e-stop key.
    OperatorEstop,
}

impl StopFault {
    /// A short name for tables (`estop`, `policy_crash`, ...).
    pub fn kind(&self) -> String {
        match self {
            StopFault::Emulator(c) => c.split_whitespace().next().unwrap_or("emulator").to_string(),
            StopFault::PolicyCrash => "policy_crash".into(),
            StopFault::PolicyHang => "policy_hang".into(),
            StopFault::OperatorEstop => "operator_estop".into(),
        }
    }

    /// The `stop_cause` the robot process must report.
    pub fn expected_stop_cause(&self) -> &'static str {
        match self {
            StopFault::Emulator(_) => "fault",
            StopFault::PolicyCrash | StopFault::PolicyHang => "watchdog",
            StopFault::OperatorEstop => "estop",
        }
    }
}

/// Something done during a session that the station must ride out.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "by", content = "what")]
pub enum Disturbance {
    /// An emulator command, undone `for_s` later (`drop 0.03` then `drop 0`).
    Emulator {
        /// The command.
        command: String,
        /// The command that undoes it.
        undo: String,
        /// How long it lasts, s.
        for_s: f64,
    },
    /// The operator takes over (key `t`) and hands back (`r`) `for_s` later.
    Takeover {
        /// How long the operator holds the arms, s.
        for_s: f64,
    },
    /// The operator marks the episode (key `s` or `f`), which commits it.
    Mark {
        /// The key.
        key: char,
    },
}

impl Disturbance {
    /// A short name for tables.
    pub fn kind(&self) -> String {
        match self {
            Disturbance::Emulator { command, .. } => command.split_whitespace().next().unwrap_or("emulator").into(),
            Disturbance::Takeover { .. } => "takeover_release".into(),
            Disturbance::Mark { .. } => "mark".into(),
        }
    }

    /// How long it lasts, s (a mark: an instant).
    pub fn duration_s(&self) -> f64 {
        match self {
            Disturbance::Emulator { for_s, .. } | Disturbance::Takeover { for_s } => *for_s,
            Disturbance::Mark { .. } => 0.0,
        }
    }
}

/// One session of the soak.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SessionPlan {
    /// Session number from 0.
    pub index: usize,
    /// Disturbances, each with its start (s after the session's loop started), in order.
    pub disturbances: Vec<(f64, Disturbance)>,
    /// When the stopping fault comes, s after the session's loop started.
    pub stop_at_s: f64,
    /// The stopping fault.
    pub stop: StopFault,
}

/// The stopping faults a session draws from, in turn: every kind comes up once per
/// this many sessions. Feedback is delayed past the driver's staleness deadline
/// (`stale_after_ms`) by 60 ms.
pub fn stop_faults(rng: &mut Rng, stale_after_ms: f64) -> Vec<StopFault> {
    let arm = |rng: &mut Rng| if rng.below(2) == 0 { "left" } else { "right" };
    let motor = |rng: &mut Rng| 1 + rng.below(6);
    let bits = [0x01, 0x02, 0x04];
    vec![
        StopFault::Emulator(format!("estop {}", arm(rng))),
        StopFault::Emulator(format!("collision {}", arm(rng))),
        StopFault::Emulator(format!("motor_error {} {} {:#04x}", arm(rng), motor(rng), bits[rng.below(3)])),
        StopFault::Emulator(format!("silent_motor {} {}", arm(rng), motor(rng))),
        StopFault::Emulator(format!("silent_arm {}", arm(rng))),
        StopFault::Emulator(format!("drive_off {} {}", arm(rng), motor(rng))),
        StopFault::Emulator(format!("bus_off {} 300", arm(rng))),
        StopFault::Emulator(format!("error_passive {}", arm(rng))),
        StopFault::Emulator(format!("camera_silent {}", rng.below(3))),
        StopFault::Emulator(format!("delay {:.0}", stale_after_ms + 60.0)),
        StopFault::PolicyCrash,
        StopFault::PolicyHang,
        StopFault::OperatorEstop,
    ]
}

/// Seconds the loop runs before the first disturbance (startup, the first chunks).
pub const SETTLE_S: f64 = 3.0;

/// The schedule of session `index` of `session_s` seconds (>= 20), from `seed`, for a
/// driver whose feedback goes stale after `stale_after_ms`: the same seed gives the
/// same soak.
pub fn session(seed: u64, index: usize, session_s: f64, stale_after_ms: f64) -> SessionPlan {
    let mut rng = Rng(seed ^ (index as u64).wrapping_mul(0xA076_1D64_78BD_642F));
    let faults = stop_faults(&mut rng, stale_after_ms);
    // The kinds in a seeded order, a fresh order every cycle through them.
    let cycle = index / faults.len();
    let mut order: Vec<usize> = (0..faults.len()).collect();
    let mut shuffle = Rng(seed ^ (cycle as u64).wrapping_mul(0xE703_7ED1_A0B4_28DB));
    for k in (1..order.len()).rev() {
        order.swap(k, shuffle.below(k + 1));
    }
    let stop = faults[order[index % faults.len()]].clone();
    let stop_at_s = rng.range(0.75 * session_s, 0.9 * session_s);
    let mut disturbances = Vec::new();
    let mut t = SETTLE_S;
    // One after another, each over before the next starts, all over before the stop.
    loop {
        t += rng.range(1.0, 4.0);
        let d = match rng.below(6) {
            0 => Disturbance::Emulator {
                command: format!("drop {:.2}", rng.range(0.01, 0.05)),
                undo: "drop 0".into(),
                for_s: rng.range(1.0, 4.0),
            },
            1 => Disturbance::Emulator {
                command: format!("delay {:.0}", rng.range(2.0, 8.0)),
                undo: "delay 0".into(),
                for_s: rng.range(1.0, 4.0),
            },
            2 => Disturbance::Emulator {
                command: format!("garbage {:.0}", rng.range(50.0, 400.0)),
                undo: "garbage 0".into(),
                for_s: rng.range(1.0, 4.0),
            },
            3 | 4 => Disturbance::Takeover { for_s: rng.range(1.0, 3.0) },
            _ => Disturbance::Mark { key: if rng.below(2) == 0 { 's' } else { 'f' } },
        };
        if t + d.duration_s() + 1.0 > stop_at_s {
            break;
        }
        let end = t + d.duration_s();
        disturbances.push((t, d));
        t = end;
    }
    SessionPlan { index, disturbances, stop_at_s, stop }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_soak_and_every_stop_fault_comes_up_each_cycle() {
        let n = stop_faults(&mut Rng(0), 25.0).len();
        let plans: Vec<SessionPlan> = (0..2 * n).map(|i| session(7, i, 60.0, 25.0)).collect();
        assert_eq!(plans, (0..2 * n).map(|i| session(7, i, 60.0, 25.0)).collect::<Vec<_>>());
        assert_ne!(plans[0], session(8, 0, 60.0, 25.0));
        for cycle in plans.chunks(n) {
            let mut kinds: Vec<String> = cycle.iter().map(|p| p.stop.kind()).collect();
            kinds.sort();
            kinds.dedup();
            assert_eq!(kinds.len(), n, "{kinds:?}");
        }
        for p in &plans {
            assert!(p.stop_at_s >= 45.0 && p.stop_at_s < 54.0);
            assert!(!p.disturbances.is_empty());
            let mut end = SETTLE_S;
            for (at, d) in &p.disturbances {
                assert!(*at >= end, "disturbances overlap: {p:?}");
                end = at + d.duration_s();
            }
            assert!(end + 1.0 <= p.stop_at_s);
        }
    }
}
