//! Both arms as one [`control::Robot`].

use control::{ARM_DOF, Arm, FaultSet, JointCommand, Robot, RobotState};

use super::arm::{BusCounters, PiperArm};
use super::{DriverConfig, DriverEvent};
use crate::can::{CanBus, monotonic_ns};

/// Where the driver's time comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DriverClock {
    /// CLOCK_MONOTONIC (the robot; the loop's wall-clock pacer uses the same clock).
    Monotonic,
    /// Advanced by [`Robot::advance_time`] only (lockstep tests against the emulator).
    Lockstep {
        /// Current time, ns.
        now_ns: u64,
    },
}

/// Why a tick's read failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum DriverError {
    /// An arm has not sent all of its joint feedback yet.
    #[error("no joint feedback yet from the {0:?} arm")]
    NoFeedback(Arm),
}

/// Why the station could not start, in words for the person at the robot.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StartupError {
    /// No feedback at all.
    #[error(
        "the {arm} arm on {bus} sends no feedback: check that the arm is powered, its CAN adapter is plugged in \
         and `ip link show {bus}` says UP (bitrate 1000000)"
    )]
    NoFeedback {
        /// Arm name.
        arm: &'static str,
        /// Bus name.
        bus: String,
    },
    /// Feedback, but the drives did not confirm the enable.
    #[error(
        "the {arm} arm on {bus} did not confirm the enable within {seconds:.1} s (not enabled: {motors}); check the \
         arm's e-stop button and power"
    )]
    NotEnabled {
        /// Arm name.
        arm: &'static str,
        /// Bus name.
        bus: String,
        /// Seconds waited.
        seconds: f64,
        /// Motors not enabled (1..6 joints, 7 gripper).
        motors: String,
    },
    /// The arm reports a fault before the start.
    #[error("the {arm} arm on {bus} reports {faults} before the start; clear it at the arm first")]
    Faulted {
        /// Arm name.
        arm: &'static str,
        /// Bus name.
        bus: String,
        /// The faults.
        faults: FaultSet,
    },
}

/// Events kept for the logging thread; the oldest go first when it falls behind.
const EVENT_CAPACITY: usize = 64;

/// The dual-arm station over two buses (left arm first).
pub struct PiperStation<B: CanBus> {
    arms: [PiperArm<B>; 2],
    cfg: DriverConfig,
    clock: DriverClock,
    events: heapless::Deque<DriverEvent, EVENT_CAPACITY>,
    events_dropped: u64,
}

fn arm_word(arm: Arm) -> &'static str {
    match arm {
        Arm::Left => "left",
        Arm::Right => "right",
    }
}

impl<B: CanBus> PiperStation<B> {
    /// A station with the left arm on `left` and the right arm on `right`.
    pub fn new(left: B, right: B, cfg: DriverConfig, clock: DriverClock) -> PiperStation<B> {
        PiperStation {
            arms: [PiperArm::new(Arm::Left, left), PiperArm::new(Arm::Right, right)],
            cfg,
            clock,
            events: heapless::Deque::new(),
            events_dropped: 0,
        }
    }

    /// The driver's time, ns.
    pub fn now_ns(&self) -> u64 {
        match self.clock {
            DriverClock::Monotonic => monotonic_ns(),
            DriverClock::Lockstep { now_ns } => now_ns,
        }
    }

    /// One arm.
    pub fn arm(&self, arm: Arm) -> &PiperArm<B> {
        &self.arms[arm as usize]
    }

    /// Settings.
    pub fn config(&self) -> &DriverConfig {
        &self.cfg
    }

    /// Bus counters, left then right.
    pub fn counters(&self) -> [BusCounters; 2] {
        [self.arms[0].counters(), self.arms[1].counters()]
    }

    /// Hands every pending event to `f` (from a non-real-time thread); returns how many
    /// were dropped since the last call because nobody drained them.
    pub fn drain_events(&mut self, mut f: impl FnMut(DriverEvent)) -> u64 {
        while let Some(e) = self.events.pop_front() {
            f(e);
        }
        std::mem::take(&mut self.events_dropped)
    }

    /// The leader arms' pose as one 14-d target (grippers normalized), when both leaders
    /// were heard from within `max_age_ns`: what the follower follows during takeover.
    pub fn leader_target(&self, max_age_ns: u64) -> Option<control::JointVector> {
        let now = self.now_ns();
        let mut v = control::JointVector::ZERO;
        for a in &self.arms {
            let (q, g) = a.feedback.leader(now, max_age_ns)?;
            let o = a.arm.offset();
            v.0[o..o + 6].copy_from_slice(&q);
            v.0[o + ARM_DOF - 1] = (g / self.cfg.gripper_stroke_mm).clamp(0.0, 1.0);
        }
        Some(v)
    }

    /// Clears latched e-stops and collisions after a person checked the arms; false when
    /// an arm still reports one (then nothing is cleared on that arm).
    pub fn acknowledge(&mut self) -> bool {
        let a = self.arms[0].acknowledge();
        let b = self.arms[1].acknowledge();
        a && b
    }

    fn poll(&mut self) {
        let now = self.now_ns();
        let (events, dropped) = (&mut self.events, &mut self.events_dropped);
        let mut push = |e| {
            if events.is_full() {
                events.pop_front();
                *dropped += 1;
            }
            let _ = events.push_back(e);
        };
        for arm in &mut self.arms {
            arm.poll(now, &self.cfg, &mut push);
        }
    }

    /// Starts the station (not real-time; blocks up to `timeout_ns` of driver time):
    /// waits for feedback from both arms, checks they report no fault, then sends the
    /// mode and enable frames every 10 ms until every drive confirms (the vendor needs
    /// at least two enable frames). `idle` runs between polls: sleep on the robot, step
    /// the emulator in lockstep tests.
    pub fn startup_with(&mut self, timeout_ns: u64, mut idle: impl FnMut(&mut Self)) -> Result<(), StartupError> {
        let t0 = self.now_ns();
        let mut sent = 0u32;
        let mut last_sent = None;
        loop {
            self.poll();
            let now = self.now_ns();
            let heard = self.arms.iter().all(|a| a.feedback.has_joints() && a.feedback.status_at != 0);
            if heard {
                for a in &self.arms {
                    let f = FaultSet(a.feedback.reported_faults().0 & !FaultSet::NOT_ENABLED.0).union(a.latched);
                    if !f.is_empty() {
                        return Err(StartupError::Faulted {
                            arm: arm_word(a.arm),
                            bus: a.bus_name().into(),
                            faults: f,
                        });
                    }
                }
                if sent >= 2 && self.arms.iter().all(|a| a.feedback.all_enabled()) {
                    return Ok(());
                }
                if last_sent.is_none_or(|t| now.saturating_sub(t) >= 10_000_000) {
                    for a in &mut self.arms {
                        a.send_enable(now, &self.cfg);
                    }
                    sent += 1;
                    last_sent = Some(now);
                }
            }
            if now.saturating_sub(t0) > timeout_ns {
                let seconds = timeout_ns as f64 * 1e-9;
                for a in &self.arms {
                    if !a.feedback.has_joints() || a.feedback.status_at == 0 {
                        return Err(StartupError::NoFeedback { arm: arm_word(a.arm), bus: a.bus_name().into() });
                    }
                }
                for a in &self.arms {
                    let (arm, bus) = (arm_word(a.arm), a.bus_name().to_string());
                    if !a.feedback.all_enabled() {
                        let motors =
                            a.feedback.not_enabled().iter().map(|m| m.to_string()).collect::<Vec<_>>().join(", ");
                        return Err(StartupError::NotEnabled { arm, bus, seconds, motors });
                    }
                }
                return Err(StartupError::NoFeedback { arm: "left", bus: self.arms[0].bus_name().into() });
            }
            idle(self);
        }
    }

    /// [`Self::startup_with`] on the robot: sleeps 1 ms between polls.
    pub fn startup(&mut self, timeout_ns: u64) -> Result<(), StartupError> {
        self.startup_with(timeout_ns, |_| std::thread::sleep(std::time::Duration::from_millis(1)))
    }
}

impl<B: CanBus> Robot for PiperStation<B> {
    type Error = DriverError;

    fn read_state(&mut self) -> Result<RobotState, DriverError> {
        self.poll();
        let mut s = RobotState { time_ns: self.now_ns(), ..RobotState::default() };
        for a in &self.arms {
            let fb = &a.feedback;
            if !fb.has_joints() {
                return Err(DriverError::NoFeedback(a.arm));
            }
            let o = a.arm.offset();
            let efforts = fb.efforts();
            s.position.0[o..o + 6].copy_from_slice(&fb.joints);
            s.velocity.0[o..o + 6].copy_from_slice(&fb.speeds);
            s.effort.0[o..o + 6].copy_from_slice(&efforts);
            let g = o + ARM_DOF - 1;
            s.position[g] = fb.gripper_mm / self.cfg.gripper_stroke_mm;
            s.velocity[g] = fb.gripper_rate_mm_s / self.cfg.gripper_stroke_mm;
            s.effort[g] = fb.gripper_torque;
        }
        Ok(s)
    }

    fn write_command(&mut self, command: &JointCommand) -> Result<(), DriverError> {
        for a in &mut self.arms {
            let o = a.arm.offset();
            let gains =
                command.gains.map(|g| (std::array::from_fn(|k| g.kp[o + k]), std::array::from_fn(|k| g.kd[o + k])));
            a.send_command(&command.position.0[o..o + ARM_DOF], gains, &self.cfg);
        }
        Ok(())
    }

    fn enable(&mut self) -> Result<(), DriverError> {
        let now = self.now_ns();
        for a in &mut self.arms {
            a.send_enable(now, &self.cfg);
        }
        Ok(())
    }

    fn disable(&mut self) -> Result<(), DriverError> {
        for a in &mut self.arms {
            a.send_disable();
        }
        Ok(())
    }

    fn faults(&self) -> FaultSet {
        let now = self.now_ns();
        self.arms[0].faults(now, &self.cfg).union(self.arms[1].faults(now, &self.cfg))
    }

    fn advance_time(&mut self, dt_ns: u64) {
        if let DriverClock::Lockstep { now_ns } = &mut self.clock {
            *now_ns += dt_ns;
        }
    }
}
