//! Wall-clock pacing: absolute CLOCK_MONOTONIC deadlines, a sleep to just before each, then a short spin.

use super::{Pacer, TickStart};

/// Current CLOCK_MONOTONIC time, ns.
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn sleep_until_ns(t_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (t_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (t_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with TIMER_ABSTIME.
        let rc =
            unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, core::ptr::null_mut()) };
        // Absolute sleeps restart cleanly after a signal: retry on EINTR only.
        if rc != libc::EINTR {
            break;
        }
    }
}

/// Pacer for hardware: tick `k` is due at `origin + k * period` on CLOCK_MONOTONIC.
///
/// It sleeps with `clock_nanosleep(TIMER_ABSTIME)` until `spin_ns` before the
/// deadline, then spins on the clock, so wake-up jitter of the kernel timer is
/// absorbed by the spin. A tick that starts more than one period late makes the
/// pacer skip the missed deadlines (counted in [`TickStart::skipped`]) instead of
/// running a burst of catch-up ticks.
///
/// Call [`crate::rt_setup::apply`] on the loop thread first: it also sets the
/// thread's timer slack to 1 ns, without which sleeps overshoot by ~50 us.
#[derive(Clone, Debug)]
pub struct WallClockPacer {
    period_ns: u64,
    spin_ns: u64,
    origin_ns: u64,
    next_tick: u64,
}

impl WallClockPacer {
    /// A pacer whose first deadline is one period from now. `spin_ns` is the busy-wait
    /// before each deadline (0 disables spinning).
    pub fn new(period_ns: u64, spin_ns: u64) -> Self {
        let period_ns = period_ns.max(1);
        WallClockPacer {
            period_ns,
            spin_ns: spin_ns.min(period_ns),
            origin_ns: monotonic_now_ns() + period_ns,
            next_tick: 0,
        }
    }
}

impl Pacer for WallClockPacer {
    fn period_ns(&self) -> u64 {
        self.period_ns
    }

    fn wait_next(&mut self) -> TickStart {
        let mut deadline = self.origin_ns + self.next_tick * self.period_ns;
        let mut skipped = 0;
        let now = monotonic_now_ns();
        if now >= deadline + self.period_ns {
            // Whole periods were missed: keep the phase, skip to the last due deadline.
            skipped = (now - deadline) / self.period_ns;
            self.next_tick += skipped;
            deadline += skipped * self.period_ns;
        }
        if now + self.spin_ns < deadline {
            sleep_until_ns(deadline - self.spin_ns);
        }
        let mut start = monotonic_now_ns();
        while start < deadline {
            core::hint::spin_loop();
            start = monotonic_now_ns();
        }
        let tick = self.next_tick;
        self.next_tick += 1;
        TickStart { tick, deadline_ns: deadline, start_ns: start, skipped }
    }

    fn now_ns(&self) -> u64 {
        monotonic_now_ns()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_never_start_before_their_deadline_and_keep_phase() {
        let period = 1_000_000;
        let mut p = WallClockPacer::new(period, 50_000);
        let first = p.wait_next();
        for _ in 0..20 {
            let t = p.wait_next();
            assert!(t.start_ns >= t.deadline_ns);
            assert_eq!((t.deadline_ns - first.deadline_ns) % period, 0);
        }
    }

    #[test]
    fn a_long_stall_skips_deadlines_instead_of_bursting() {
        let period = 1_000_000;
        let mut p = WallClockPacer::new(period, 0);
        p.wait_next();
        std::thread::sleep(std::time::Duration::from_millis(5));
        let t = p.wait_next();
        assert!(t.skipped >= 3, "skipped {}", t.skipped);
        assert!(t.start_ns - t.deadline_ns < 3 * period, "no catch-up burst");
    }
}
