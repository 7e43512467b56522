//! Who commands the arms at a tick, and why they stopped: the arbiter's sources, which
//! the events, the gates and the tick records all name.

use serde::{Deserialize, Serialize};

/// Who commands the arms.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// Position hold at the last safe target (idle, between episodes).
    Hold,
    /// The learned policy's action chunks.
    Policy,
    /// A planned correction (sim collection only, paper sec. 3.3.2).
    Recovery,
    /// A human operator through the leader arms (HIL).
    Operator,
    /// Controlled stop (drives powered); see [`StopCause`].
    Stopped,
}

/// Why the arms are [`Source::Stopped`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopCause {
    /// The active source went stale past its stop budget.
    Watchdog,
    /// The robot reported a fault, or a read / write failed.
    Fault,
    /// The e-stop input latched; only a person can reset it.
    EStop,
}
