//! Loop timing statistics: overruns, worst lateness and fixed-bin histograms of period error and compute time.

use crate::pacer::TickStart;

// Three linear tiers, so resolution stays ~1 % of the value from 1 us to 100 ms.
const TIERS: [(u64, usize); 3] = [(10, 1000), (1_000, 990), (100_000, 990)]; // (bin width ns, bins)
const BINS: usize = 1000 + 990 + 990 + 1; // last bin: >= 100 ms

/// When a decimated stream (one message every `every_ns` of the loop's ticks) is next
/// due, after one was sent at `now_ns` that was due at `due_ns`: on the grid of the first,
/// so that a tick a little late does not push every later message back, and one period
/// after `now_ns` when the stream fell more than a period behind (no burst to catch up).
pub const fn next_on_grid(due_ns: u64, every_ns: u64, now_ns: u64) -> u64 {
    let next = due_ns.saturating_add(every_ns);
    if next > now_ns { next } else { now_ns.saturating_add(every_ns) }
}

/// A fixed-size histogram of durations (ns): 10 ns bins up to 10 us, 1 us bins up
/// to 1 ms, 100 us bins up to 100 ms, one overflow bin. Recording allocates nothing; the exact maximum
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
        DurationHistogram { bins: [0; BINS], count: 0, max_ns: 0, sum_ns: 0 }
    }
}

impl DurationHistogram {
    fn bin_of(ns: u64) -> usize {
        let (mut first_bin, mut tier_start) = (0usize, 0u64);
        for (width, bins) in TIERS {
            let tier_end = tier_start + width * bins as u64;
            if ns < tier_end {
                return first_bin + ((ns - tier_start) / width) as usize;
            }
            first_bin += bins;
            tier_start = tier_end;
        }
        BINS - 1
    }

    fn upper_edge(bin: usize) -> u64 {
        let (mut first_bin, mut tier_start) = (0usize, 0u64);
        for (width, bins) in TIERS {
            if bin < first_bin + bins {
                return tier_start + (bin - first_bin + 1) as u64 * width;
            }
            first_bin += bins;
            tier_start += width * bins as u64;
        }
        u64::MAX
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
        if self.count == 0 { 0.0 } else { self.sum_ns as f64 / self.count as f64 }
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
        self.bins.iter().enumerate().filter(|(_, n)| **n > 0).map(|(bin, n)| {
            let lower = if bin == 0 { 0 } else { Self::upper_edge(bin - 1) };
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
        self.lateness.record(start.start_ns.saturating_sub(start.deadline_ns));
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
    #[test]
    fn a_decimated_stream_keeps_its_grid_and_never_bursts() {
        use super::next_on_grid;
        // 2 ms ticks with jitter, one message per 20 ms: ten ticks apart, none skipped.
        // (No Vec: these tests also run against the no_std build.)
        let (mut due, mut sent, mut n) = (0, [0u64; 10], 0);
        for k in 0..100u64 {
            let now = k * 2_000_000 + if k % 3 == 0 { 150_000 } else { 0 };
            if now >= due {
                assert!(n < sent.len(), "more than ten sent");
                sent[n] = k;
                n += 1;
                due = next_on_grid(due, 20_000_000, now);
            }
        }
        assert_eq!((n, sent), (10, [0, 10, 20, 30, 40, 50, 60, 70, 80, 90]));
        // After a stall of 1 s the next is one period on, not a burst of fifty.
        assert_eq!(next_on_grid(20_000_000, 20_000_000, 1_000_000_000), 1_020_000_000);
    }

    use super::*;

    #[test]
    fn quantiles_come_from_the_bins_and_never_exceed_the_max() {
        let mut h = DurationHistogram::default();
        for ns in 1..=1000u64 {
            h.record(ns * 100); // 100 ns .. 100 us
        }
        assert_eq!(h.count(), 1000);
        // 50 us lies in the bin [50 us, 51 us): quantiles report the bin's upper edge.
        assert_eq!(h.quantile_ns(0.5), 51_000);
        assert_eq!(h.quantile_ns(0.99), 99_000 + 1_000);
        assert_eq!(h.quantile_ns(1.0), 100_000);
        assert_eq!(h.quantile_ns(0.01), 1_010);
        h.record(20_000_000);
        assert_eq!(h.max_ns(), 20_000_000);
        assert_eq!(h.quantile_ns(1.0), 20_000_000);
    }

    #[test]
    fn an_overrun_is_counted() {
        let mut t = LoopTiming::default();
        let p = 1_000_000;
        t.record(&TickStart { tick: 0, deadline_ns: 0, start_ns: 10, skipped: 0 }, p, 500_000);
        t.record(&TickStart { tick: 1, deadline_ns: p, start_ns: p + 20, skipped: 0 }, p, 3 * p);
        t.record(&TickStart { tick: 3, deadline_ns: 3 * p, start_ns: 3 * p, skipped: 1 }, p, 3 * p + 5);
        assert_eq!(t.overruns, 1);
        assert_eq!(t.skipped_ticks, 1);
        assert_eq!(t.worst_lateness_ns(), 20);
        assert_eq!(t.period_error.max_ns(), p - 20);
    }
}
