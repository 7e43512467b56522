//! When ticks start: wall-clock pacing with absolute deadlines on hardware, lockstep in simulation.

mod lockstep;
#[cfg(feature = "std")]
mod wall_clock;

pub use lockstep::LockstepPacer;
#[cfg(feature = "std")]
pub use wall_clock::{WallClockPacer, monotonic_now_ns};

/// When one tick starts, on the loop's clock (ns).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TickStart {
    /// Tick number since the pacer started (counts skipped ticks too).
    pub tick: u64,
    /// Absolute deadline of this tick, ns.
    pub deadline_ns: u64,
    /// When the tick actually started, ns (>= `deadline_ns`).
    pub start_ns: u64,
    /// Deadlines skipped before this tick because the previous tick ran past them.
    pub skipped: u64,
}

/// Decides when the next tick starts. Deadlines are absolute (`origin + k * period`),
/// so lateness of one tick never shifts the next: no drift.
pub trait Pacer {
    /// Nominal tick period, ns.
    fn period_ns(&self) -> u64;

    /// Waits for the next deadline (wall clock) or returns at once (lockstep).
    fn wait_next(&mut self) -> TickStart;

    /// Current time on the pacer's clock, ns.
    fn now_ns(&self) -> u64;
}
