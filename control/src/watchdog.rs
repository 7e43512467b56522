//! Watchdog: each command source has a staleness budget; stale means hold, then controlled stop.

use crate::source::Source;

/// How stale a source is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Staleness {
    /// It has a target for now, or is within its hold budget.
    Fresh,
    /// Past the hold budget: position hold at the last safe target.
    Hold,
    /// Past the stop budget: controlled stop.
    Stop,
}

/// Staleness budgets of one source, measured from the end of its last valid target, ns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StalenessBudget {
    /// Hold once this long has passed without a valid target.
    pub hold_after_ns: u64,
    /// Stop once this long has passed (> `hold_after_ns`).
    pub stop_after_ns: u64,
}

/// Per-source freshness. A source is fed with the loop time until which it has
/// supplied targets (the last step of a chunk, the time of an operator sample).
#[derive(Clone, Debug)]
pub struct Watchdog {
    policy: StalenessBudget,
    recovery: StalenessBudget,
    operator: StalenessBudget,
    fresh_until_ns: [u64; 3],
}

fn slot(source: Source) -> Option<usize> {
    match source {
        Source::Policy => Some(0),
        Source::Recovery => Some(1),
        Source::Operator => Some(2),
        Source::Hold | Source::Stopped => None,
    }
}

impl Watchdog {
    /// A watchdog with the budgets of the three streaming sources.
    pub fn new(policy: StalenessBudget, recovery: StalenessBudget, operator: StalenessBudget) -> Self {
        Watchdog { policy, recovery, operator, fresh_until_ns: [0; 3] }
    }

    /// `source` has valid targets until `until_ns` (loop time). Never moves backwards.
    pub fn feed(&mut self, source: Source, until_ns: u64) {
        if let Some(i) = slot(source) {
            self.fresh_until_ns[i] = self.fresh_until_ns[i].max(until_ns);
        }
    }

    /// Restarts the clock of `source` at `now_ns` (when it becomes active).
    pub fn restart(&mut self, source: Source, now_ns: u64) {
        if let Some(i) = slot(source) {
            self.fresh_until_ns[i] = now_ns;
        }
    }

    /// Staleness of `source` at `now_ns`. Hold and Stop begin at the tick whose time
    /// reaches the budget (age >= budget). Hold and Stopped never go stale.
    pub fn check(&self, source: Source, now_ns: u64) -> Staleness {
        let Some(i) = slot(source) else {
            return Staleness::Fresh;
        };
        let budget = match source {
            Source::Policy => self.policy,
            Source::Recovery => self.recovery,
            _ => self.operator,
        };
        let age = now_ns.saturating_sub(self.fresh_until_ns[i]);
        if now_ns <= self.fresh_until_ns[i] || age < budget.hold_after_ns {
            Staleness::Fresh
        } else if age < budget.stop_after_ns {
            Staleness::Hold
        } else {
            Staleness::Stop
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stale_policy_holds_then_stops_at_the_budgets() {
        let b = StalenessBudget { hold_after_ns: 100, stop_after_ns: 300 };
        let mut w = Watchdog::new(b, b, b);
        w.restart(Source::Policy, 1000);
        w.feed(Source::Policy, 2000);
        assert_eq!(w.check(Source::Policy, 2099), Staleness::Fresh);
        assert_eq!(w.check(Source::Policy, 2100), Staleness::Hold);
        assert_eq!(w.check(Source::Policy, 2299), Staleness::Hold);
        assert_eq!(w.check(Source::Policy, 2300), Staleness::Stop);
        assert_eq!(w.check(Source::Hold, 1 << 40), Staleness::Fresh);
    }
}
