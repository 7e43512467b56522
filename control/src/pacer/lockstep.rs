//! Lockstep pacing: time is the tick count times the period; the loop, not the wall, advances it.

use super::{Pacer, TickStart};

/// Pacer for the simulation twin: tick `k` starts at `k * period` ns of simulated
/// time, at once. Nothing waits, so runs are as fast as the work and deterministic.
#[derive(Clone, Debug)]
pub struct LockstepPacer {
    period_ns: u64,
    next_tick: u64,
}

impl LockstepPacer {
    /// A pacer with the given period (ns, > 0); the first tick starts at time 0.
    pub fn new(period_ns: u64) -> Self {
        LockstepPacer { period_ns: period_ns.max(1), next_tick: 0 }
    }
}

impl Pacer for LockstepPacer {
    fn period_ns(&self) -> u64 {
        self.period_ns
    }

    fn wait_next(&mut self) -> TickStart {
        let tick = self.next_tick;
        self.next_tick += 1;
        let t = tick * self.period_ns;
        TickStart { tick, deadline_ns: t, start_ns: t, skipped: 0 }
    }

    fn now_ns(&self) -> u64 {
        self.next_tick.saturating_sub(1) * self.period_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lockstep_time_is_tick_times_period() {
        let mut p = LockstepPacer::new(2_000_000);
        assert_eq!(p.wait_next().start_ns, 0);
        assert_eq!(p.wait_next().start_ns, 2_000_000);
        let t = p.wait_next();
        assert_eq!((t.tick, t.deadline_ns), (2, 4_000_000));
    }
}
