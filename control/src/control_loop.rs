//! The fixed-rate control loop: one allocation-free tick that reads, arbitrates, limits and writes.

use core::sync::atomic::{AtomicBool, Ordering};

use crate::arbiter::{Arbiter, Desired, Transition};
use crate::channels::LoopPorts;
use crate::chunk_scheduler::ChunkScheduler;
use crate::command::JointCommand;
use crate::config::LoopSettings;
use crate::events::{ControlInput, Event, RejectReason, TickFlags, TickRecord, TimedEvent};
use crate::gates::{GateVerdict, Gates};
use crate::joint::JointVector;
use crate::limiter::{InterventionCounts, Limiter};
use crate::pacer::{Pacer, TickStart};
use crate::robot::{FaultSet, Robot};
use crate::source::{Source, StopCause};
use crate::state::RobotState;
use crate::timing::LoopTiming;
use crate::watchdog::{Staleness, Watchdog};

/// The control loop. Everything it touches per tick is sized at construction:
/// a tick allocates nothing, takes no lock and never blocks; it talks to other
/// threads only through the [`LoopPorts`] queues, and a full queue is counted.
pub struct ControlLoop<'q> {
    settings: LoopSettings,
    ports: LoopPorts<'q>,
    limiter: Limiter,
    arbiter: Arbiter,
    gates: Gates,
    watchdog: Watchdog,
    policy: ChunkScheduler,
    recovery: ChunkScheduler,
    operator_target: Option<JointVector>,
    stale_hold: bool,
    robot_faults: FaultSet,
    last_state: RobotState,
    tick: u64,
    now_ns: u64,
    records_dropped: u64,
    events_dropped: u64,
    events_dropped_unreported: u64,
}

impl<'q> ControlLoop<'q> {
    /// A loop in [`Source::Hold`] starting from the measured `initial` state.
    pub fn new(settings: LoopSettings, ports: LoopPorts<'q>, initial: &RobotState) -> Self {
        let dt_s = settings.period_ns as f64 * 1e-9;
        ControlLoop {
            limiter: Limiter::new(settings.limits, dt_s, initial.position, initial.velocity),
            arbiter: Arbiter::new(settings.mode, settings.handover_blend_ns),
            gates: Gates::new(settings.gates),
            watchdog: Watchdog::new(settings.policy_budget, settings.recovery_budget, settings.operator_budget),
            policy: ChunkScheduler::new(settings.chunk_step_ns, settings.chunk_blend_ns),
            recovery: ChunkScheduler::new(settings.chunk_step_ns, settings.chunk_blend_ns),
            operator_target: None,
            stale_hold: false,
            robot_faults: FaultSet::NONE,
            last_state: *initial,
            tick: 0,
            now_ns: initial.time_ns,
            records_dropped: 0,
            events_dropped: 0,
            events_dropped_unreported: 0,
            settings,
            ports,
        }
    }

    /// The validated settings.
    pub fn settings(&self) -> &LoopSettings {
        &self.settings
    }

    /// Whether the policy may be given the arms (re-armed since the last controlled stop).
    pub fn armed(&self) -> bool {
        self.arbiter.armed()
    }

    /// Active source.
    pub fn source(&self) -> Source {
        self.arbiter.source()
    }

    /// Why the arms are stopped, when they are.
    pub fn stop_cause(&self) -> Option<StopCause> {
        self.arbiter.stop_cause()
    }

    /// Limiter interventions so far.
    pub fn limiter_counts(&self) -> &InterventionCounts {
        self.limiter.counts()
    }

    /// Tick records dropped because the record queue was full.
    pub fn records_dropped(&self) -> u64 {
        self.records_dropped
    }

    /// Events dropped because the event queue was full.
    pub fn events_dropped(&self) -> u64 {
        self.events_dropped
    }

    /// Recoveries accepted in the current episode.
    pub fn recoveries_this_episode(&self) -> u32 {
        self.gates.recoveries_this_episode()
    }

    fn emit(&mut self, event: Event) {
        let e = TimedEvent { tick: self.tick, time_ns: self.now_ns, event };
        if self.ports.events.enqueue(e).is_err() {
            self.events_dropped += 1;
            self.events_dropped_unreported += 1;
        }
    }

    /// One tick at `start`: read state, take inputs, arbitrate, limit, write, record.
    pub fn tick<R: Robot>(&mut self, robot: &mut R, start: &TickStart) -> TickRecord {
        self.tick = start.tick;
        self.now_ns = start.start_ns;
        let now = self.now_ns;
        let mut flags = TickFlags::default();

        self.read_robot(robot);
        self.take_inputs();
        self.take_policy_chunks();
        self.take_recovery_chunks();
        self.take_operator_targets();
        self.take_decisions();
        self.check_watchdog();

        let source = self.arbiter.source();
        let live = if self.stale_hold {
            Some(*self.limiter.last_safe_target())
        } else {
            match source {
                Source::Policy => self.policy.target_at(now),
                Source::Recovery => self.recovery.target_at(now),
                Source::Operator => self.operator_target,
                Source::Hold | Source::Stopped => None,
            }
        };
        let (command, interventions) = match self.arbiter.desired(now, live) {
            Desired::Brake => self.limiter.brake(),
            Desired::Target(t) => self.limiter.limit(&JointCommand::position(t)),
        };
        if !interventions.is_empty() {
            flags.insert(TickFlags::LIMITED);
            self.emit(Event::Limited(interventions));
        }

        if robot.write_command(&command).is_err() {
            self.on_fault(FaultSet::NONE, true);
        }
        robot.advance_time(self.settings.period_ns);

        if self.stale_hold {
            flags.insert(TickFlags::STALE_HOLD);
        }
        let chunk_blend = match source {
            Source::Policy => self.policy.is_blending(now),
            Source::Recovery => self.recovery.is_blending(now),
            _ => false,
        };
        if self.arbiter.is_blending(now) || chunk_blend {
            flags.insert(TickFlags::BLENDING);
        }
        match source {
            Source::Operator => flags.insert(TickFlags::INTERVENTION),
            Source::Recovery => flags.insert(TickFlags::RECOVERY),
            _ => {}
        }
        if self.arbiter.estop_latched() {
            flags.insert(TickFlags::ESTOP);
        }
        if !self.robot_faults.is_empty() || self.arbiter.stop_cause() == Some(StopCause::Fault) {
            flags.insert(TickFlags::FAULT);
        }

        if self.events_dropped_unreported > 0 {
            let report = TimedEvent {
                tick: self.tick,
                time_ns: now,
                event: Event::EventsDropped { count: self.events_dropped_unreported },
            };
            if self.ports.events.enqueue(report).is_ok() {
                self.events_dropped_unreported = 0;
            }
        }
        let record = TickRecord {
            tick: self.tick,
            time_ns: now,
            policy_step: self.policy.step_at(now),
            state: self.last_state,
            command,
            source,
            flags,
            records_dropped: self.records_dropped,
            events_dropped: self.events_dropped,
        };
        if self.ports.records.enqueue(record).is_err() {
            self.records_dropped += 1;
        }
        record
    }

    fn read_robot<R: Robot>(&mut self, robot: &mut R) {
        let read_failed = match robot.read_state() {
            Ok(s) if s.is_finite() => {
                self.last_state = s;
                false
            }
            _ => true,
        };
        let faults = robot.faults();
        let newly = FaultSet(faults.0 & !self.robot_faults.0);
        self.robot_faults = faults;
        if read_failed || !newly.is_empty() {
            self.on_fault(faults, read_failed);
        }
    }

    fn on_fault(&mut self, faults: FaultSet, robot_error: bool) {
        self.emit(Event::Fault { faults, robot_error });
        let position = *self.limiter.position();
        if let Some(t) = self.arbiter.fault(self.now_ns, &position) {
            self.on_transition(t, None);
        }
    }

    fn take_inputs(&mut self) {
        while let Some(input) = self.ports.inputs.dequeue() {
            if input == ControlInput::SensorFault {
                self.on_fault(FaultSet::SENSOR, false);
                continue;
            }
            let position = *self.limiter.position();
            let faulted = !self.robot_faults.is_empty();
            let handled = self.arbiter.handle(input, self.now_ns, &position, faulted);
            if input == ControlInput::Rearm && handled.is_ok() {
                self.emit(Event::Rearmed);
            }
            match handled {
                Ok(Some(t)) => self.on_transition(t, Some(input)),
                Ok(None) => {}
                Err(reason) => self.emit(Event::InputRejected { input, reason }),
            }
        }
    }

    fn take_policy_chunks(&mut self) {
        while let Some(chunk) = self.ports.policy_chunks.dequeue() {
            if self.arbiter.source() != Source::Policy {
                self.emit(Event::TargetRejected { source: Source::Policy, reason: RejectReason::WrongState });
                continue;
            }
            match self.policy.accept(&chunk, self.now_ns) {
                Ok(until) => self.watchdog.feed(Source::Policy, until),
                Err(reason) => self.emit(Event::TargetRejected { source: Source::Policy, reason }),
            }
        }
    }

    fn take_recovery_chunks(&mut self) {
        while let Some(chunk) = self.ports.recovery_chunks.dequeue() {
            if self.arbiter.source() != Source::Recovery {
                self.emit(Event::TargetRejected { source: Source::Recovery, reason: RejectReason::WrongState });
                continue;
            }
            match self.recovery.accept(&chunk, self.now_ns) {
                Ok(until) => self.watchdog.feed(Source::Recovery, until),
                Err(reason) => self.emit(Event::TargetRejected { source: Source::Recovery, reason }),
            }
        }
    }

    fn take_operator_targets(&mut self) {
        // The leader arms stream all the time; the latest sample is kept so a
        // takeover blends towards where the leader is now.
        while let Some(sample) = self.ports.operator.dequeue() {
            if !sample.position.is_finite() {
                self.emit(Event::TargetRejected { source: Source::Operator, reason: RejectReason::NonFinite });
                continue;
            }
            self.operator_target = Some(sample.position);
            self.watchdog.feed(Source::Operator, sample.time_ns);
        }
    }

    fn take_decisions(&mut self) {
        while let Some(decision) = self.ports.decisions.dequeue() {
            let verdict = self.gates.evaluate(
                &decision,
                self.now_ns,
                self.arbiter.source(),
                self.arbiter.mode().allows_recovery(),
            );
            self.emit(Event::Gate { decision, verdict });
            let position = *self.limiter.position();
            match verdict {
                GateVerdict::RecoverAccepted => {
                    if let Some(t) = self.arbiter.begin_recovery(self.now_ns, &position) {
                        self.on_transition(t, None);
                    }
                }
                GateVerdict::CompleteAccepted => {
                    self.emit(Event::EpisodeComplete);
                    let faulted = !self.robot_faults.is_empty();
                    if let Ok(Some(t)) = self.arbiter.handle(ControlInput::EndEpisode, self.now_ns, &position, faulted)
                    {
                        self.on_transition(t, Some(ControlInput::EndEpisode));
                    }
                }
                GateVerdict::Continue | GateVerdict::Rejected(_) => {}
            }
        }
    }

    fn check_watchdog(&mut self) {
        let source = self.arbiter.source();
        let staleness = self.watchdog.check(source, self.now_ns);
        let hold = staleness == Staleness::Hold;
        if hold && !self.stale_hold {
            self.emit(Event::WatchdogHold { source });
        } else if !hold && self.stale_hold && staleness == Staleness::Fresh {
            self.emit(Event::WatchdogResumed { source });
        }
        self.stale_hold = hold;
        if staleness == Staleness::Stop {
            let position = *self.limiter.position();
            if let Some(t) = self.arbiter.watchdog_stop(self.now_ns, &position) {
                self.on_transition(t, None);
            }
        }
    }

    /// Side effects of a change of source.
    fn on_transition(&mut self, t: Transition, input: Option<ControlInput>) {
        let now = self.now_ns;
        self.emit(Event::SourceChanged { from: t.from, to: t.to, stop_cause: t.stop_cause });
        if t.stop_cause == Some(StopCause::EStop) {
            self.emit(Event::EStopLatched);
        }
        if input == Some(ControlInput::ResetEStop) {
            self.emit(Event::EStopReset);
        }
        if t.from == Source::Stopped && matches!(input, Some(ControlInput::ResetEStop | ControlInput::ClearFault)) {
            // The arm may have moved while stopped (a drive's own e-stop lets it sag):
            // restart the limiter from where it is, not from the last command.
            self.limiter.reset(self.last_state.position, self.last_state.velocity);
        }
        if t.from == Source::Recovery {
            self.gates.recovery_ended(now);
        }
        match (t.from, t.to) {
            (Source::Hold | Source::Stopped, Source::Policy) => {
                self.policy.restart(now);
                self.gates.reset_episode();
            }
            (_, Source::Policy) => self.policy.clear(),
            (_, Source::Recovery) => self.recovery.restart(now),
            (_, Source::Hold) if input == Some(ControlInput::EndEpisode) => self.gates.reset_episode(),
            _ => {}
        }
        self.watchdog.restart(t.to, now);
        self.stale_hold = false;
    }

    /// Runs ticks paced by `pacer` until `stop` is set or `max_ticks` ticks ran,
    /// recording timing into `timing`.
    pub fn run<R: Robot, P: Pacer>(
        &mut self,
        robot: &mut R,
        pacer: &mut P,
        stop: &AtomicBool,
        max_ticks: Option<u64>,
        timing: &mut LoopTiming,
    ) {
        let period = pacer.period_ns();
        let mut ran = 0u64;
        while !stop.load(Ordering::Relaxed) && max_ticks.is_none_or(|m| ran < m) {
            let start = pacer.wait_next();
            self.tick(robot, &start);
            timing.record(&start, period, pacer.now_ns());
            ran += 1;
        }
    }
}
