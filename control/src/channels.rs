//! The bounded lock-free SPSC queues between the loop and everything else, sized once at start-up.

use heapless::spsc::{Consumer, Producer, Queue};
use serde::{Deserialize, Serialize};

use crate::chunk_scheduler::ActionChunk;
use crate::events::{ControlInput, TickRecord, TimedEvent};
use crate::gates::MonitorDecision;
use crate::joint::JointVector;

/// Tick records the loop can queue before a slow recorder makes it drop (1 s at 500 Hz).
pub const TICK_QUEUE_CAPACITY: usize = 511;
/// Events the loop can queue.
pub const EVENT_QUEUE_CAPACITY: usize = 255;
/// Chunks waiting per chunk source (policy, recovery).
pub const CHUNK_QUEUE_CAPACITY: usize = 3;
/// Operator targets waiting.
pub const OPERATOR_QUEUE_CAPACITY: usize = 15;
/// Monitor decisions waiting.
pub const DECISION_QUEUE_CAPACITY: usize = 31;
/// Control inputs waiting.
pub const INPUT_QUEUE_CAPACITY: usize = 31;

/// One operator (leader-arm) sample: the target and when it was read.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OperatorTarget {
    /// Loop time the leader arms were read, ns; the target is fresh from then.
    pub time_ns: u64,
    /// Joint targets (rad; grippers normalized).
    pub position: JointVector,
}

/// Storage of every queue. Build once (for example in a `Box` or a `static`),
/// then [`LoopChannels::split`] it into the loop's ports and the clients' ports.
pub struct LoopChannels {
    records: Queue<TickRecord, { TICK_QUEUE_CAPACITY + 1 }>,
    events: Queue<TimedEvent, { EVENT_QUEUE_CAPACITY + 1 }>,
    policy_chunks: Queue<ActionChunk, { CHUNK_QUEUE_CAPACITY + 1 }>,
    recovery_chunks: Queue<ActionChunk, { CHUNK_QUEUE_CAPACITY + 1 }>,
    operator: Queue<OperatorTarget, { OPERATOR_QUEUE_CAPACITY + 1 }>,
    decisions: Queue<MonitorDecision, { DECISION_QUEUE_CAPACITY + 1 }>,
    inputs: Queue<ControlInput, { INPUT_QUEUE_CAPACITY + 1 }>,
}

/// The loop's ends: it produces records and events and consumes everything else.
#[allow(missing_docs)] // each field is the end of the queue of the same name
pub struct LoopPorts<'q> {
    pub records: Producer<'q, TickRecord>,
    pub events: Producer<'q, TimedEvent>,
    pub policy_chunks: Consumer<'q, ActionChunk>,
    pub recovery_chunks: Consumer<'q, ActionChunk>,
    pub operator: Consumer<'q, OperatorTarget>,
    pub decisions: Consumer<'q, MonitorDecision>,
    pub inputs: Consumer<'q, ControlInput>,
}

/// The other ends, one per client thread (recorder, monitor, policy bridge, planner, operator console).
#[allow(missing_docs)] // each field is the end of the queue of the same name
pub struct ClientPorts<'q> {
    pub records: Consumer<'q, TickRecord>,
    pub events: Consumer<'q, TimedEvent>,
    pub policy_chunks: Producer<'q, ActionChunk>,
    pub recovery_chunks: Producer<'q, ActionChunk>,
    pub operator: Producer<'q, OperatorTarget>,
    pub decisions: Producer<'q, MonitorDecision>,
    pub inputs: Producer<'q, ControlInput>,
}

impl LoopChannels {
    /// Empty queues.
    pub const fn new() -> Self {
        LoopChannels {
            records: Queue::new(),
            events: Queue::new(),
            policy_chunks: Queue::new(),
            recovery_chunks: Queue::new(),
            operator: Queue::new(),
            decisions: Queue::new(),
            inputs: Queue::new(),
        }
    }

    /// Splits into the loop's ports and the clients' ports.
    pub fn split(&mut self) -> (LoopPorts<'_>, ClientPorts<'_>) {
        let (rp, rc) = self.records.split();
        let (ep, ec) = self.events.split();
        let (pp, pc) = self.policy_chunks.split();
        let (cp, cc) = self.recovery_chunks.split();
        let (op, oc) = self.operator.split();
        let (dp, dc) = self.decisions.split();
        let (ip, ic) = self.inputs.split();
        (
            LoopPorts {
                records: rp,
                events: ep,
                policy_chunks: pc,
                recovery_chunks: cc,
                operator: oc,
                decisions: dc,
                inputs: ic,
            },
            ClientPorts {
                records: rc,
                events: ec,
                policy_chunks: pp,
                recovery_chunks: cp,
                operator: op,
                decisions: dp,
                inputs: ip,
            },
        )
    }
}

impl Default for LoopChannels {
    fn default() -> Self {
        Self::new()
    }
}
