//! What leaves the loop: typed events and one record per tick, both plain `Copy` data.

use serde::{Deserialize, Serialize};

use crate::command::JointCommand;
use crate::gates::{GateVerdict, MonitorDecision};
use crate::limiter::Interventions;
use crate::robot::FaultSet;
use crate::source::{Source, StopCause};
use crate::state::RobotState;

/// A request from outside the loop (operator console, episode runner, pedal, HIL tools).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlInput {
    /// Start (or restart) the policy; policy step 0 is the current tick.
    StartPolicy,
    /// End the episode: hold position, reset the per-episode recovery budget.
    EndEpisode,
    /// The operator takes over (outranks everything but e-stop and robot faults).
    OperatorTakeover,
    /// The operator hands back; the policy resumes from the current state.
    OperatorRelease,
    /// The correction finished; control returns to the policy.
    RecoveryDone,
    /// The correction could not be executed; control returns to the policy.
    RecoveryFailed,
    /// Emergency stop: controlled stop, latched.
    EStop,
    /// A person resets the e-stop latch. Never sent automatically.
    ResetEStop,
    /// Clear a fault stop once the robot no longer reports the fault.
    ClearFault,
    /// A sensor the policy acts on (a camera) failed: a fault stop, as for stale joint
    /// feedback ([`crate::FaultSet::SENSOR`]). The sender names the sensor in its own log.
    SensorFault,
    /// A person re-arms the policy after a controlled stop (watchdog, fault, e-stop):
    /// until then neither a start nor an operator's hand-back gives it the arms.
    Rearm,
}

/// Why an input or a chunk was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RejectReason {
    /// The e-stop is latched.
    EStopLatched,
    /// A fault stop is in force or the robot still reports a fault.
    FaultActive,
    /// The run mode forbids it (recovery / takeover in evaluation).
    NotPermittedInMode,
    /// The operator has control.
    OperatorActive,
    /// The input does not apply in the current state.
    WrongState,
    /// A chunk with no step or more than [`crate::MAX_CHUNK_LEN`] steps.
    BadChunkLength,
    /// A chunk or operator target with NaN or infinity.
    NonFinite,
    /// The policy may not start: it has not been re-armed since the last controlled stop.
    NotArmed,
}

/// Something that happened in the loop, in tick order.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Event {
    /// The active source changed.
    SourceChanged {
        /// Previous source.
        from: Source,
        /// New source.
        to: Source,
        /// Set when `to` is [`Source::Stopped`].
        stop_cause: Option<StopCause>,
    },
    /// The policy was re-armed after a controlled stop.
    Rearmed,
    /// An input was refused.
    InputRejected {
        /// The input.
        input: ControlInput,
        /// Why.
        reason: RejectReason,
    },
    /// A chunk or operator target was refused.
    TargetRejected {
        /// Which source sent it.
        source: Source,
        /// Why.
        reason: RejectReason,
    },
    /// The limiter changed the command.
    Limited(Interventions),
    /// The active source went stale: position hold at the last safe target.
    WatchdogHold {
        /// The stale source.
        source: Source,
    },
    /// A fresh target arrived after a watchdog hold.
    WatchdogResumed {
        /// The source that resumed.
        source: Source,
    },
    /// The e-stop latched.
    EStopLatched,
    /// A person reset the e-stop.
    EStopReset,
    /// The robot reported faults, or a read / write failed (`robot_error`).
    Fault {
        /// Faults reported by the robot.
        faults: FaultSet,
        /// True when a read or write of the robot interface failed.
        robot_error: bool,
    },
    /// A monitor decision and what the gates made of it.
    Gate {
        /// The decision as received.
        decision: MonitorDecision,
        /// Accepted or gated out, with the reason.
        verdict: GateVerdict,
    },
    /// Completion accepted: a complete decision with geometric success.
    EpisodeComplete,
    /// Events were dropped because the event queue was full (count since the last report).
    EventsDropped {
        /// How many.
        count: u64,
    },
}

/// An [`Event`] with the tick and time (ns, loop clock) it happened at.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TimedEvent {
    /// Tick number.
    pub tick: u64,
    /// Loop time, ns.
    pub time_ns: u64,
    /// What happened.
    pub event: Event,
}

/// Flags of one tick.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct TickFlags(pub u16);

impl TickFlags {
    /// The limiter changed the command.
    pub const LIMITED: TickFlags = TickFlags(1 << 0);
    /// A watchdog hold is in force.
    pub const STALE_HOLD: TickFlags = TickFlags(1 << 1);
    /// A handover blend is in progress.
    pub const BLENDING: TickFlags = TickFlags(1 << 2);
    /// The operator commands (LeRobot `intervention`).
    pub const INTERVENTION: TickFlags = TickFlags(1 << 3);
    /// A correction commands.
    pub const RECOVERY: TickFlags = TickFlags(1 << 4);
    /// The e-stop is latched.
    pub const ESTOP: TickFlags = TickFlags(1 << 5);
    /// The robot reports a fault.
    pub const FAULT: TickFlags = TickFlags(1 << 6);

    /// Sets `other`'s bits.
    pub fn insert(&mut self, other: TickFlags) {
        self.0 |= other.0;
    }

    /// True when all of `other`'s bits are set.
    pub fn contains(self, other: TickFlags) -> bool {
        self.0 & other.0 == other.0
    }
}

/// Everything about one tick, for recorders and monitors.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TickRecord {
    /// Tick number.
    pub tick: u64,
    /// Loop time at the start of the tick, ns.
    pub time_ns: u64,
    /// Policy step (50 Hz) the tick falls in, counted from the last policy start.
    pub policy_step: u64,
    /// State read at the start of the tick.
    pub state: RobotState,
    /// Command sent (after the limiter).
    pub command: JointCommand,
    /// Source in command.
    pub source: Source,
    /// Flags.
    pub flags: TickFlags,
    /// Tick records dropped so far because the record queue was full.
    pub records_dropped: u64,
    /// Events dropped so far because the event queue was full.
    pub events_dropped: u64,
}
