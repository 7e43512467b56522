//! Command arbitration: an explicit state machine over Hold, Policy, Recovery, Operator and Stopped.
//!
//! Ranks: the e-stop latch and robot faults outrank everything (a drive that
//! reports a fault cannot follow anyone, operator included); the operator outranks
//! policy, recovery, hold and watchdog stops; recovery is entered only from the
//! policy and only where the run mode permits it. Every change of source starts a
//! handover blend from the last commanded position to the incoming target.

use serde::{Deserialize, Serialize};

use crate::events::{ControlInput, RejectReason};
use crate::joint::JointVector;
use crate::source::{Source, StopCause};

/// What the loop is for; decides which sources may take control.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RunMode {
    /// Data collection in the twin: the policy runs, recovery may correct it.
    #[default]
    SimCollection,
    /// HIL collection on the robot: the operator may take over; no automatic recovery.
    HilCollection,
    /// Autonomous evaluation: policy only, no recovery, no takeover.
    Evaluation,
}

impl RunMode {
    /// True where corrections may take control (sim collection only).
    pub fn allows_recovery(self) -> bool {
        self == RunMode::SimCollection
    }

    /// True where the operator may take over (HIL collection only).
    pub fn allows_operator(self) -> bool {
        self == RunMode::HilCollection
    }
}

/// A change of source.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Transition {
    /// Source before.
    pub from: Source,
    /// Source after.
    pub to: Source,
    /// Why, when `to` is [`Source::Stopped`].
    pub stop_cause: Option<StopCause>,
}

/// What the active source asks for this tick, before the limiter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Desired {
    /// Decelerate to rest as fast as allowed and stay (hold, stops).
    Brake,
    /// Track this position target.
    Target(JointVector),
}

/// The arbitration state machine.
#[derive(Clone, Debug)]
pub struct Arbiter {
    mode: RunMode,
    blend_ns: u64,
    source: Source,
    stop_cause: Option<StopCause>,
    estop_latched: bool,
    /// Whether the policy may be given the arms: false from any controlled stop until
    /// a person re-arms it ([`ControlInput::Rearm`]).
    armed: bool,
    resume_after_operator: Source,
    blend_from: JointVector,
    switched_ns: u64,
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

impl Arbiter {
    /// Starts in [`Source::Hold`] with handover blends of `blend_ns`.
    pub fn new(mode: RunMode, blend_ns: u64) -> Self {
        Arbiter {
            mode,
            blend_ns,
            source: Source::Hold,
            stop_cause: None,
            estop_latched: false,
            armed: true,
            resume_after_operator: Source::Hold,
            blend_from: JointVector::ZERO,
            switched_ns: 0,
        }
    }

    /// The run mode.
    pub fn mode(&self) -> RunMode {
        self.mode
    }

    /// Active source.
    pub fn source(&self) -> Source {
        self.source
    }

    /// Why the arms are stopped, when they are.
    pub fn stop_cause(&self) -> Option<StopCause> {
        self.stop_cause
    }

    /// True while the e-stop latch is set.
    pub fn estop_latched(&self) -> bool {
        self.estop_latched
    }

    /// True while the policy may be given the arms (see [`ControlInput::Rearm`]).
    pub fn armed(&self) -> bool {
        self.armed
    }

    fn switch(&mut self, to: Source, cause: Option<StopCause>, now_ns: u64, position: &JointVector) -> Transition {
        let t = Transition { from: self.source, to, stop_cause: cause };
        if to == Source::Stopped {
            self.armed = false;
        }
        self.source = to;
        self.stop_cause = cause;
        self.blend_from = *position;
        self.switched_ns = now_ns;
        t
    }

    fn fault_stopped(&self) -> bool {
        self.stop_cause == Some(StopCause::Fault)
    }

    /// Applies an input at loop time `now_ns`. `position` is the last commanded
    /// position (the blend starts there); `robot_faulted` whether the robot reports
    /// faults now. Returns the transition, `Ok(None)` when nothing changes.
    pub fn handle(
        &mut self,
        input: ControlInput,
        now_ns: u64,
        position: &JointVector,
        robot_faulted: bool,
    ) -> Result<Option<Transition>, RejectReason> {
        use ControlInput as I;
        use Source as S;
        match input {
            I::EStop => {
                if self.estop_latched {
                    return Ok(None);
                }
                self.estop_latched = true;
                Ok(Some(self.switch(S::Stopped, Some(StopCause::EStop), now_ns, position)))
            }
            I::ResetEStop => {
                if !self.estop_latched {
                    return Err(RejectReason::WrongState);
                }
                if robot_faulted {
                    return Err(RejectReason::FaultActive);
                }
                self.estop_latched = false;
                Ok(Some(self.switch(S::Hold, None, now_ns, position)))
            }
            _ if self.estop_latched => Err(RejectReason::EStopLatched),
            I::ClearFault => {
                if !self.fault_stopped() {
                    return Err(RejectReason::WrongState);
                }
                if robot_faulted {
                    return Err(RejectReason::FaultActive);
                }
                Ok(Some(self.switch(S::Hold, None, now_ns, position)))
            }
            _ if self.fault_stopped() => Err(RejectReason::FaultActive),
            I::Rearm => {
                if self.armed {
                    return Err(RejectReason::WrongState);
                }
                self.armed = true;
                // From a watchdog stop the arms hold until the policy is started.
                match self.source {
                    S::Stopped => Ok(Some(self.switch(S::Hold, None, now_ns, position))),
                    _ => Ok(None),
                }
            }
            I::OperatorTakeover => {
                if !self.mode.allows_operator() {
                    return Err(RejectReason::NotPermittedInMode);
                }
                if self.source == S::Operator {
                    return Ok(None);
                }
                self.resume_after_operator = match self.source {
                    S::Policy | S::Recovery => S::Policy,
                    _ => S::Hold,
                };
                Ok(Some(self.switch(S::Operator, None, now_ns, position)))
            }
            I::OperatorRelease => {
                if self.source != S::Operator {
                    return Err(RejectReason::WrongState);
                }
                // Back to the policy only if it is armed: after a stop during the
                // takeover the arms hold until a person re-arms and starts it.
                let to = if self.resume_after_operator == S::Policy && !self.armed {
                    S::Hold
                } else {
                    self.resume_after_operator
                };
                Ok(Some(self.switch(to, None, now_ns, position)))
            }
            _ if self.source == S::Operator && input != I::EndEpisode => Err(RejectReason::OperatorActive),
            I::StartPolicy => match self.source {
                _ if !self.armed => Err(RejectReason::NotArmed),
                S::Hold | S::Stopped => Ok(Some(self.switch(S::Policy, None, now_ns, position))),
                _ => Err(RejectReason::WrongState),
            },
            I::EndEpisode => {
                if self.source == S::Hold {
                    return Ok(None);
                }
                Ok(Some(self.switch(S::Hold, None, now_ns, position)))
            }
            // The loop turns it into a fault stop before the arbiter sees it.
            I::SensorFault => Ok(self.fault(now_ns, position)),
            I::RecoveryDone | I::RecoveryFailed => {
                if self.source != S::Recovery {
                    return Err(RejectReason::WrongState);
                }
                Ok(Some(self.switch(S::Policy, None, now_ns, position)))
            }
        }
    }

    /// The gates accepted a recovery: Policy -> Recovery. `None` if the mode or the
    /// current source does not allow it (the gates check the same).
    pub fn begin_recovery(&mut self, now_ns: u64, position: &JointVector) -> Option<Transition> {
        if !self.mode.allows_recovery() || self.source != Source::Policy {
            return None;
        }
        Some(self.switch(Source::Recovery, None, now_ns, position))
    }

    /// The robot faulted (or a read / write failed): controlled stop until cleared.
    pub fn fault(&mut self, now_ns: u64, position: &JointVector) -> Option<Transition> {
        if self.estop_latched || self.fault_stopped() {
            return None;
        }
        Some(self.switch(Source::Stopped, Some(StopCause::Fault), now_ns, position))
    }

    /// The active source went stale past its stop budget: controlled stop.
    pub fn watchdog_stop(&mut self, now_ns: u64, position: &JointVector) -> Option<Transition> {
        match self.source {
            Source::Policy | Source::Recovery | Source::Operator => {
                Some(self.switch(Source::Stopped, Some(StopCause::Watchdog), now_ns, position))
            }
            _ => None,
        }
    }

    /// Combines the active source's target with the handover blend. `live` is the
    /// active source's target for now (None when it has none yet).
    pub fn desired(&self, now_ns: u64, live: Option<JointVector>) -> Desired {
        match (self.source, live) {
            (Source::Hold | Source::Stopped, _) | (_, None) => Desired::Brake,
            (_, Some(target)) => {
                let elapsed = now_ns.saturating_sub(self.switched_ns);
                if elapsed >= self.blend_ns {
                    Desired::Target(target)
                } else {
                    let alpha = smoothstep(elapsed as f64 / self.blend_ns as f64);
                    Desired::Target(self.blend_from.lerp(&target, alpha))
                }
            }
        }
    }

    /// True while a handover blend is in progress.
    pub fn is_blending(&self, now_ns: u64) -> bool {
        !matches!(self.source, Source::Hold | Source::Stopped)
            && now_ns.saturating_sub(self.switched_ns) < self.blend_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ControlInput as I;

    const Z: JointVector = JointVector::ZERO;

    #[test]
    fn after_any_controlled_stop_the_policy_needs_an_explicit_rearm() {
        // A watchdog stop: neither a start nor an operator's hand-back gives the policy
        // the arms until a person re-arms it.
        let mut a = Arbiter::new(RunMode::HilCollection, 0);
        a.handle(I::StartPolicy, 0, &Z, false).unwrap();
        a.handle(I::OperatorTakeover, 1, &Z, false).unwrap();
        assert_eq!(a.watchdog_stop(2, &Z).unwrap().stop_cause, Some(StopCause::Watchdog));
        assert!(!a.armed());
        assert_eq!(a.handle(I::StartPolicy, 3, &Z, false), Err(RejectReason::NotArmed));
        a.handle(I::OperatorTakeover, 4, &Z, false).unwrap();
        assert_eq!(a.handle(I::OperatorRelease, 5, &Z, false).unwrap().unwrap().to, Source::Hold);
        assert_eq!(a.handle(I::StartPolicy, 6, &Z, false), Err(RejectReason::NotArmed));
        assert_eq!(a.handle(I::Rearm, 7, &Z, false), Ok(None), "from hold: armed, no transition");
        assert_eq!(a.handle(I::Rearm, 7, &Z, false), Err(RejectReason::WrongState), "armed already");
        assert_eq!(a.handle(I::StartPolicy, 8, &Z, false).unwrap().unwrap().to, Source::Policy);
        // Straight from the watchdog stop, a re-arm holds the arms.
        a.watchdog_stop(9, &Z).unwrap();
        assert_eq!(a.handle(I::Rearm, 10, &Z, false).unwrap().unwrap().to, Source::Hold);
        // A fault stop: cleared first, then re-armed; a re-arm cannot clear the fault.
        a.handle(I::StartPolicy, 11, &Z, false).unwrap();
        a.fault(12, &Z).unwrap();
        assert_eq!(a.handle(I::Rearm, 13, &Z, true), Err(RejectReason::FaultActive));
        a.handle(I::ClearFault, 14, &Z, false).unwrap();
        assert_eq!(a.handle(I::StartPolicy, 15, &Z, false), Err(RejectReason::NotArmed));
        a.handle(I::Rearm, 16, &Z, false).unwrap();
        a.handle(I::StartPolicy, 17, &Z, false).unwrap();
        // The e-stop likewise: reset, then re-armed.
        a.handle(I::EStop, 18, &Z, false).unwrap();
        assert_eq!(a.handle(I::Rearm, 19, &Z, false), Err(RejectReason::EStopLatched));
        a.handle(I::ResetEStop, 20, &Z, false).unwrap();
        assert_eq!(a.handle(I::StartPolicy, 21, &Z, false), Err(RejectReason::NotArmed));
        a.handle(I::Rearm, 22, &Z, false).unwrap();
        assert_eq!(a.handle(I::StartPolicy, 23, &Z, false).unwrap().unwrap().to, Source::Policy);
    }

    #[test]
    fn operator_outranks_policy_and_recovery_but_not_estop() {
        let mut a = Arbiter::new(RunMode::HilCollection, 0);
        a.handle(I::StartPolicy, 0, &Z, false).unwrap();
        assert_eq!(a.handle(I::OperatorTakeover, 1, &Z, false).unwrap().unwrap().to, Source::Operator);
        assert_eq!(a.handle(I::StartPolicy, 2, &Z, false), Err(RejectReason::OperatorActive));
        assert!(a.begin_recovery(3, &Z).is_none());
        assert_eq!(a.handle(I::OperatorRelease, 4, &Z, false).unwrap().unwrap().to, Source::Policy);
        a.handle(I::EStop, 5, &Z, false).unwrap();
        assert_eq!(a.handle(I::OperatorTakeover, 6, &Z, false), Err(RejectReason::EStopLatched));
    }

    #[test]
    fn estop_latches_until_a_person_resets_it() {
        let mut a = Arbiter::new(RunMode::SimCollection, 0);
        a.handle(I::StartPolicy, 0, &Z, false).unwrap();
        a.handle(I::EStop, 1, &Z, false).unwrap();
        for input in [I::StartPolicy, I::EndEpisode, I::ClearFault, I::RecoveryDone] {
            assert_eq!(a.handle(input, 2, &Z, false), Err(RejectReason::EStopLatched));
        }
        assert!(a.fault(3, &Z).is_none());
        assert_eq!(a.source(), Source::Stopped);
        assert_eq!(a.handle(I::ResetEStop, 4, &Z, true), Err(RejectReason::FaultActive));
        assert_eq!(a.handle(I::ResetEStop, 4, &Z, false).unwrap().unwrap().to, Source::Hold);
    }

    #[test]
    fn recovery_only_where_the_mode_permits() {
        for (mode, ok) in
            [(RunMode::SimCollection, true), (RunMode::Evaluation, false), (RunMode::HilCollection, false)]
        {
            let mut a = Arbiter::new(mode, 0);
            a.handle(I::StartPolicy, 0, &Z, false).unwrap();
            assert_eq!(a.begin_recovery(1, &Z).is_some(), ok, "{mode:?}");
        }
        let mut eval = Arbiter::new(RunMode::Evaluation, 0);
        assert_eq!(eval.handle(I::OperatorTakeover, 0, &Z, false), Err(RejectReason::NotPermittedInMode));
    }

    #[test]
    fn a_fault_stop_needs_an_explicit_clear_after_the_fault_is_gone() {
        let mut a = Arbiter::new(RunMode::HilCollection, 0);
        a.handle(I::StartPolicy, 0, &Z, false).unwrap();
        assert_eq!(a.fault(1, &Z).unwrap().stop_cause, Some(StopCause::Fault));
        assert_eq!(a.handle(I::OperatorTakeover, 2, &Z, true), Err(RejectReason::FaultActive));
        assert_eq!(a.handle(I::ClearFault, 3, &Z, true), Err(RejectReason::FaultActive));
        assert_eq!(a.handle(I::ClearFault, 3, &Z, false).unwrap().unwrap().to, Source::Hold);
    }

    #[test]
    fn handover_blends_from_the_last_position() {
        let mut a = Arbiter::new(RunMode::SimCollection, 100);
        a.handle(I::StartPolicy, 0, &JointVector::splat(1.0), false).unwrap();
        let live = Some(JointVector::splat(3.0));
        assert_eq!(a.desired(0, live), Desired::Target(JointVector::splat(1.0)));
        assert_eq!(a.desired(50, live), Desired::Target(JointVector::splat(2.0)));
        assert_eq!(a.desired(100, live), Desired::Target(JointVector::splat(3.0)));
        assert_eq!(a.desired(100, None), Desired::Brake);
    }
}
