//! Optional real-time setup of the loop thread: mlockall, SCHED_FIFO, CPU affinity, timer slack.

use core::fmt;

use serde::{Deserialize, Serialize};

/// What real-time setup to ask for. Each item is applied when the OS permits it
/// and reported plainly when it does not; the loop runs either way.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct RtConfig {
    /// Lock all current and future pages in RAM (`mlockall`), so no tick page-faults.
    #[serde(default)]
    pub lock_memory: bool,
    /// SCHED_FIFO priority 1..=99 for the loop thread; `None` keeps the normal scheduler.
    #[serde(default)]
    pub fifo_priority: Option<i32>,
    /// Pin the loop thread to this CPU; `None` leaves it unpinned.
    #[serde(default)]
    pub cpu: Option<usize>,
}

/// Outcome of one setup item.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "status", content = "detail")]
pub enum RtOutcome {
    /// Not asked for.
    NotRequested,
    /// Applied.
    Applied,
    /// Asked for, refused by the OS (the reason, e.g. "Operation not permitted").
    Refused(std::string::String),
}

impl fmt::Display for RtOutcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RtOutcome::NotRequested => write!(f, "not requested"),
            RtOutcome::Applied => write!(f, "applied"),
            RtOutcome::Refused(why) => write!(f, "refused: {why}"),
        }
    }
}

/// What [`apply`] achieved, item by item.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct RtReport {
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`.
    pub lock_memory: RtOutcome,
    /// `sched_setscheduler(SCHED_FIFO)`.
    pub fifo_priority: RtOutcome,
    /// `sched_setaffinity`.
    pub cpu: RtOutcome,
    /// `prctl(PR_SET_TIMERSLACK, 1)`: always attempted, sleeps overshoot ~50 us without it.
    pub timer_slack: RtOutcome,
}

impl fmt::Display for RtReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "mlockall: {}; SCHED_FIFO: {}; CPU affinity: {}; timer slack 1 ns: {}",
            self.lock_memory, self.fifo_priority, self.cpu, self.timer_slack
        )
    }
}

fn last_os_error() -> RtOutcome {
    RtOutcome::Refused(std::io::Error::last_os_error().to_string())
}

/// Applies `config` to the calling thread (call it from the loop thread before the first tick).
pub fn apply(config: &RtConfig) -> RtReport {
    // SAFETY: prctl with PR_SET_TIMERSLACK takes an integer argument and touches no memory.
    let timer_slack = if unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) } == 0 {
        RtOutcome::Applied
    } else {
        last_os_error()
    };

    let lock_memory = if !config.lock_memory {
        RtOutcome::NotRequested
    } else {
        // SAFETY: mlockall takes flags only.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            RtOutcome::Applied
        } else {
            last_os_error()
        }
    };

    let fifo_priority = match config.fifo_priority {
        None => RtOutcome::NotRequested,
        Some(p) if !(1..=99).contains(&p) => RtOutcome::Refused(std::format!("priority {p} is outside 1..=99")),
        Some(p) => {
            let param = libc::sched_param { sched_priority: p };
            // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
            if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
                RtOutcome::Applied
            } else {
                last_os_error()
            }
        }
    };

    let cpu = match config.cpu {
        None => RtOutcome::NotRequested,
        Some(c) if c >= libc::CPU_SETSIZE as usize => RtOutcome::Refused(std::format!("cpu {c} is beyond CPU_SETSIZE")),
        Some(c) => {
            // SAFETY: cpu_set_t is plain data; zeroed is the empty set; CPU_SET stays in bounds (checked above).
            let ok = unsafe {
                let mut set: libc::cpu_set_t = core::mem::zeroed();
                libc::CPU_SET(c, &mut set);
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) == 0
            };
            if ok { RtOutcome::Applied } else { last_os_error() }
        }
    };

    RtReport { lock_memory, fifo_priority, cpu, timer_slack }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_requests_are_refused_with_a_reason() {
        let report = std::thread::spawn(|| {
            apply(&RtConfig { lock_memory: false, fifo_priority: Some(120), cpu: Some(1 << 20) })
        })
        .join()
        .unwrap();
        assert_eq!(report.lock_memory, RtOutcome::NotRequested);
        assert!(matches!(report.fifo_priority, RtOutcome::Refused(ref why) if why.contains("1..=99")));
        assert!(matches!(report.cpu, RtOutcome::Refused(ref why) if why.contains("CPU_SETSIZE")));
        assert_eq!(report.timer_slack, RtOutcome::Applied);
    }
}
