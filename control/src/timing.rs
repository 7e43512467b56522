//! Loop timing statistics: overruns, worst lateness and fixed-bin histograms of period error and compute time.

use crate::pacer::TickStart;

const FINE_BINS: usize = 1000; // 100 ns wide: 0 .. 100 us
const FINE_WIDTH_NS: u64 = 100;
const COARSE_BINS: usize = 990; // 10 us wide: 100 us .. 10 ms
const COARSE_WIDTH_NS: u64 = 10_000;
const FINE_END_NS: u64 = FINE_BINS as u64 * FINE_WIDTH_NS;
const COARSE_END_NS: u64 = FINE_END_NS + COARSE_BINS as u64 * COARSE_WIDTH_NS;
const BINS: usize = FINE_BINS + COARSE_BINS + 1; // last bin: >= 10 ms

/// A fixed-size histogram of durations (ns): 100 ns bins up to 100 us, 10 us bins
/// up to 10 ms, one overflow bin. Recording allocates nothing; the exact maximum
/// is kept beside the bins.
#[derive(Clone, Debug)]
pub struct DurationHistogram {
    bins: [u64; BINS],
    count: u64,
    max_ns: u64,
    sum_ns: u128,
}

impl Default for DurationHistogram {
    fn default() -> Self {
        DurationHistogram {
            bins: [0; BINS],
            count: 0,
            max_ns: 0,
            sum_ns: 0,
        }
    }
}

impl DurationHistogram {
    fn bin_of(ns: u64) -> usize {
        if ns < FINE_END_NS {
            (ns / FINE_WIDTH_NS) as usize
        } else if ns < COARSE_END_NS {
            FINE_BINS + ((ns - FINE_END_NS) / COARSE_WIDTH_NS) as usize
        } else {
            BINS - 1
        }
    }

    fn upper_edge(bin: usize) -> u64 {
        if bin < FINE_BINS {
            (bin as u64 + 1) * FINE_WIDTH_NS
        } else if bin < BINS - 1 {
            FINE_END_NS + (bin - FINE_BINS) as u64 * COARSE_WIDTH_NS + COARSE_WIDTH_NS
        } else {
            u64::MAX
        }
    }

    /// Adds one sample, ns.
    pub fn record(&mut self, ns: u64) {
        self.bins[Self::bin_of(ns)] += 1;
        self.count += 1;
        self.sum_ns += ns as u128;
        self.max_ns = self.max_ns.max(ns);
    }

    /// Number of samples.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Largest sample, ns (exact).
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// Mean sample, ns (0 when empty).
    pub fn mean_ns(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum_ns as f64 / self.count as f64
        }
    }

    /// Quantile `q` in [0, 1], ns: the upper edge of the bin holding it, capped by the
    /// exact maximum (so it never over-reports past the largest sample). 0 when empty.
    pub fn quantile_ns(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = libm::ceil(q.clamp(0.0, 1.0) * self.count as f64).max(1.0) as u64;
        let mut seen = 0;
        for (bin, n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return Self::upper_edge(bin).min(self.max_ns);
            }
        }
        self.max_ns
    }

    /// Non-empty bins as (lower edge ns, upper edge ns, count), for plots and reports.
    pub fn nonzero_bins(&self) -> impl Iterator<Item = (u64, u64, u64)> + '_ {
        self.bins
            .iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(bin, n)| {
                let lower = if bin == 0 {
                    0
                } else {
                    Self::upper_edge(bin - 1)
                };
                (lower, Self::upper_edge(bin), *n)
            })
    }
}

/// Timing of a running loop. Overruns are counted, never hidden.
#[derive(Clone, Debug, Default)]
pub struct LoopTiming {
    /// |actual period - nominal period| between consecutive tick starts, ns.
    pub period_error: DurationHistogram,
    /// Start of tick minus its deadline, ns.
    pub lateness: DurationHistogram,
    /// Time from tick start to the end of its work, ns.
    pub compute: DurationHistogram,
    /// Ticks whose work ended after the next tick's deadline.
    pub overruns: u64,
    /// Deadlines skipped by the pacer after an overrun.
    pub skipped_ticks: u64,
    last_start_ns: Option<u64>,
}

impl LoopTiming {
    /// Records one tick: when it started and when its work ended (ns, pacer clock).
    pub fn record(&mut self, start: &TickStart, period_ns: u64, end_ns: u64) {
        if let Some(prev) = self.last_start_ns {
            let actual = start.start_ns.saturating_sub(prev);
            self.period_error.record(actual.abs_diff(period_ns));
        }
        self.last_start_ns = Some(start.start_ns);
        self.lateness
            .record(start.start_ns.saturating_sub(start.deadline_ns));
        self.compute.record(end_ns.saturating_sub(start.start_ns));
        if end_ns > start.deadline_ns + period_ns {
            self.overruns += 1;
        }
        self.skipped_ticks += start.skipped;
    }

    /// Worst lateness of a tick start past its deadline, ns.
    pub fn worst_lateness_ns(&self) -> u64 {
        self.lateness.max_ns()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_come_from_the_bins_and_never_exceed_the_max() {
        let mut h = DurationHistogram::default();
        for ns in 1..=1000u64 {
            h.record(ns * 10); // 10 ns .. 10 us
        }
        assert_eq!(h.count(), 1000);
        // 5000 ns lies in the bin [5000, 5100): quantiles report the bin's upper edge.
        assert_eq!(h.quantile_ns(0.5), 5_100);
        assert_eq!(h.quantile_ns(0.99), 10_000);
        assert_eq!(h.quantile_ns(1.0), 10_000);
        h.record(20_000_000);
        assert_eq!(h.max_ns(), 20_000_000);
        assert_eq!(h.quantile_ns(1.0), 20_000_000);
    }

    #[test]
    fn an_overrun_is_counted() {
        let mut t = LoopTiming::default();
        let p = 1_000_000;
        t.record(
            &TickStart {
                tick: 0,
                deadline_ns: 0,
                start_ns: 10,
                skipped: 0,
            },
            p,
            500_000,
        );
        t.record(
            &TickStart {
                tick: 1,
                deadline_ns: p,
                start_ns: p + 20,
                skipped: 0,
            },
            p,
            3 * p,
        );
        t.record(
            &TickStart {
                tick: 3,
                deadline_ns: 3 * p,
                start_ns: 3 * p,
                skipped: 1,
            },
            p,
            3 * p + 5,
        );
        assert_eq!(t.overruns, 1);
        assert_eq!(t.skipped_ticks, 1);
        assert_eq!(t.worst_lateness_ns(), 20);
        assert_eq!(t.period_error.max_ns(), p - 20);
    }
}
