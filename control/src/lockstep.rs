//! A lockstep session: the control loop, a [`LockstepPacer`] and the queue ends of
//! its clients, set up once, stepping a robot (the twin, an emulated station) tick by
//! tick or a whole policy step at a time.
//!
//! In lockstep nothing waits for the wall: a tick runs when the caller asks for it,
//! so whatever the caller does between ticks (render, ask a policy, plan a
//! correction) happens with the simulation paused, and a run repeats bit for bit.

use crate::channels::{ClientPorts, LoopChannels};
use crate::config::LoopSettings;
use crate::control_loop::ControlLoop;
use crate::events::{ControlInput, TickRecord};
use crate::pacer::{LockstepPacer, Pacer};
use crate::robot::Robot;
use crate::state::RobotState;

/// The policy step of ALOHA and pi0 / pi0.5 (50 Hz), ns: the rate of action chunks,
/// observations and recorded frames ([`crate::config::ChunkConfig`]'s default).
pub const POLICY_STEP_NS: u64 = 20_000_000;

/// Policy steps per second at [`POLICY_STEP_NS`], Hz.
pub const POLICY_RATE_HZ: f64 = 1e9 / POLICY_STEP_NS as f64;

/// The loop driving one robot in simulated time. The caller owns the queues' storage
/// ([`LoopChannels`], allocated once) and the robot; the session borrows the one and
/// is handed the other at every tick.
pub struct LockstepSession<'q> {
    control: ControlLoop<'q>,
    /// The clients' ends of the loop's queues: chunks, inputs and decisions go in,
    /// tick records and events come out.
    pub client: ClientPorts<'q>,
    pacer: LockstepPacer,
    ticks_per_step: u64,
    ticks: u64,
}

impl<'q> LockstepSession<'q> {
    /// Enables `robot`, reads its state and starts a loop in `Hold` from it at time 0.
    /// Returns the session and the state it started from.
    pub fn start<R: Robot>(
        robot: &mut R,
        settings: LoopSettings,
        channels: &'q mut LoopChannels,
    ) -> Result<(Self, RobotState), R::Error> {
        robot.enable()?;
        let initial = robot.read_state()?;
        Ok((Self::from_state(settings, channels, &initial), initial))
    }

    /// A session from a state read elsewhere (the robot already enabled).
    pub fn from_state(settings: LoopSettings, channels: &'q mut LoopChannels, initial: &RobotState) -> Self {
        let (ports, client) = channels.split();
        let period = settings.period_ns.max(1);
        let ticks_per_step = (settings.chunk_step_ns / period).max(1);
        LockstepSession {
            control: ControlLoop::new(settings, ports, initial),
            client,
            pacer: LockstepPacer::new(period),
            ticks_per_step,
            ticks: 0,
        }
    }

    /// Asks the loop to hand control to the policy port (as a console would).
    /// Returns false when the input queue was full.
    pub fn start_policy(&mut self) -> bool {
        self.client.inputs.enqueue(ControlInput::StartPolicy).is_ok()
    }

    /// One tick: the pacer's next start, then the loop's tick against `robot`.
    pub fn tick<R: Robot>(&mut self, robot: &mut R) -> TickRecord {
        let start = self.pacer.wait_next();
        self.ticks += 1;
        self.control.tick(robot, &start)
    }

    /// The ticks of one policy step, `on_tick(robot, record, client)` after each; stops
    /// early (and returns `Ok(false)`) when `on_tick` returns `Ok(false)`, or at its
    /// first error.
    pub fn step<R: Robot, E>(
        &mut self,
        robot: &mut R,
        mut on_tick: impl FnMut(&mut R, &TickRecord, &mut ClientPorts<'q>) -> Result<bool, E>,
    ) -> Result<bool, E> {
        for _ in 0..self.ticks_per_step {
            let record = self.tick(robot);
            if !on_tick(robot, &record, &mut self.client)? {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Discards the tick records and events queued so far (for runs that keep neither).
    pub fn discard_output(&mut self) {
        while self.client.records.dequeue().is_some() {}
        while self.client.events.dequeue().is_some() {}
    }

    /// Control ticks per policy step (10 at 500 Hz).
    pub fn ticks_per_step(&self) -> u64 {
        self.ticks_per_step
    }

    /// Ticks run so far.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Simulated time at which the next tick starts, ns.
    pub fn next_tick_ns(&self) -> u64 {
        self.ticks * self.pacer.period_ns()
    }

    /// The policy step the next tick belongs to.
    pub fn next_step(&self) -> u64 {
        self.next_tick_ns() / self.control.settings().chunk_step_ns.max(1)
    }

    /// The loop's settings.
    pub fn settings(&self) -> &LoopSettings {
        self.control.settings()
    }

    /// The loop itself (its source, stop cause and counters).
    pub fn control(&self) -> &ControlLoop<'q> {
        &self.control
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::LoopConfig;
    use crate::ideal_robot::IdealRobot;
    use crate::joint::JointVector;
    use crate::source::Source;

    #[test]
    fn a_session_steps_ten_ticks_per_policy_step_at_500_hz() {
        let settings = LoopConfig::default().validate().unwrap();
        assert_eq!(settings.chunk_step_ns, POLICY_STEP_NS);
        let mut channels = LoopChannels::new();
        let mut robot = IdealRobot::new(JointVector::default());
        let (mut session, _) = LockstepSession::start(&mut robot, settings, &mut channels).unwrap();
        assert_eq!(session.ticks_per_step(), 10);
        assert!(session.start_policy());
        let mut seen = 0;
        let done = session
            .step(&mut robot, |_, r, client| {
                seen += 1;
                assert!(client.records.dequeue().is_some(), "each tick queues its record");
                Ok::<_, ()>(r.source != Source::Stopped)
            })
            .unwrap();
        assert!(done);
        assert_eq!((seen, session.ticks(), session.next_step()), (10, 10, 1));
        assert_eq!(session.next_tick_ns(), POLICY_STEP_NS);
        // A callback that says stop ends the step at that tick.
        let stopped = session.step(&mut robot, |_, _, _| Ok::<_, ()>(false)).unwrap();
        assert!(!stopped);
        assert_eq!(session.ticks(), 11);
    }
}
