//! Monitor gates (paper eq. monitor): when a continue / recover / complete decision may act.
//!
//! A recover decision passes only if its confidence reaches the threshold, the
//! cooldown since the last recovery has elapsed, the per-episode attempt budget is
//! not spent and the object-holding test does not report a valid transport under
//! way. Completion needs a complete decision *and* geometric success.

use serde::{Deserialize, Serialize};

use crate::source::Source;

/// What a monitor proposes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DecisionKind {
    /// Let the policy go on.
    Continue,
    /// Hand over to a correction.
    Recover,
    /// The task looks done.
    Complete,
}

/// One decision of a non-real-time monitor, sent to the loop through a bounded queue.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MonitorDecision {
    /// The proposal.
    pub kind: DecisionKind,
    /// Monitor confidence in [0, 1].
    pub confidence: f32,
    /// Programmatic success check (task predicate on the scene) at decision time.
    pub geometric_success: bool,
    /// Object-holding test: the object is held and moving along a valid transport.
    pub valid_transport: bool,
    /// Loop time (ns) of the observation the decision is based on.
    pub observed_ns: u64,
}

/// Why a decision was gated out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GateReason {
    /// Confidence below the threshold.
    LowConfidence,
    /// Too soon after the last recovery.
    Cooldown,
    /// The per-episode recovery budget is spent.
    BudgetSpent,
    /// The object-holding test says a valid transport is under way.
    TransportUnderWay,
    /// The run mode forbids recovery (evaluation, hardware).
    NotPermittedInMode,
    /// The policy is not the active source (recovery, operator, hold or stop).
    PolicyNotActive,
    /// A complete decision without geometric success.
    NoGeometricSuccess,
    /// The confidence is not a number in [0, 1].
    InvalidConfidence,
}

/// The gates' answer to one decision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GateVerdict {
    /// Continue: nothing to do.
    Continue,
    /// Recovery accepted: hand over to the correction.
    RecoverAccepted,
    /// Completion accepted: end the episode as a success.
    CompleteAccepted,
    /// Gated out.
    Rejected(GateReason),
}

/// Gate thresholds (validated; times in ns).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GateSettings {
    /// Least confidence for a recover decision.
    pub recover_confidence: f32,
    /// Least confidence for a complete decision.
    pub complete_confidence: f32,
    /// Least time between the end of one recovery and the next request, ns.
    pub cooldown_ns: u64,
    /// Most recoveries accepted per episode.
    pub max_recoveries_per_episode: u32,
}

/// Gate state for one episode.
#[derive(Clone, Debug)]
pub struct Gates {
    settings: GateSettings,
    recoveries_this_episode: u32,
    last_recovery_end_ns: Option<u64>,
}

impl Gates {
    /// Gates with fresh episode state.
    pub fn new(settings: GateSettings) -> Self {
        Gates { settings, recoveries_this_episode: 0, last_recovery_end_ns: None }
    }

    /// Recoveries accepted in this episode.
    pub fn recoveries_this_episode(&self) -> u32 {
        self.recoveries_this_episode
    }

    /// Starts a new episode: the attempt budget and cooldown start afresh.
    pub fn reset_episode(&mut self) {
        self.recoveries_this_episode = 0;
        self.last_recovery_end_ns = None;
    }

    /// Notes that control returned from a recovery at `now_ns` (done or failed); the cooldown starts here.
    pub fn recovery_ended(&mut self, now_ns: u64) {
        self.last_recovery_end_ns = Some(now_ns);
    }

    /// Judges one decision at loop time `now_ns`, with `active` the source in command and
    /// `recovery_permitted` whether the run mode allows recovery. An accepted recovery is
    /// counted against the budget at once.
    pub fn evaluate(
        &mut self,
        decision: &MonitorDecision,
        now_ns: u64,
        active: Source,
        recovery_permitted: bool,
    ) -> GateVerdict {
        let c = decision.confidence;
        if !(0.0..=1.0).contains(&c) {
            return GateVerdict::Rejected(GateReason::InvalidConfidence);
        }
        match decision.kind {
            DecisionKind::Continue => GateVerdict::Continue,
            DecisionKind::Complete => {
                if active != Source::Policy && active != Source::Recovery {
                    GateVerdict::Rejected(GateReason::PolicyNotActive)
                } else if c < self.settings.complete_confidence {
                    GateVerdict::Rejected(GateReason::LowConfidence)
                } else if !decision.geometric_success {
                    GateVerdict::Rejected(GateReason::NoGeometricSuccess)
                } else {
                    GateVerdict::CompleteAccepted
                }
            }
            DecisionKind::Recover => {
                let reason = if !recovery_permitted {
                    Some(GateReason::NotPermittedInMode)
                } else if active != Source::Policy {
                    Some(GateReason::PolicyNotActive)
                } else if c < self.settings.recover_confidence {
                    Some(GateReason::LowConfidence)
                } else if self.recoveries_this_episode >= self.settings.max_recoveries_per_episode {
                    Some(GateReason::BudgetSpent)
                } else if self
                    .last_recovery_end_ns
                    .is_some_and(|end| now_ns < end.saturating_add(self.settings.cooldown_ns))
                {
                    Some(GateReason::Cooldown)
                } else if decision.valid_transport {
                    Some(GateReason::TransportUnderWay)
                } else {
                    None
                };
                match reason {
                    Some(r) => GateVerdict::Rejected(r),
                    None => {
                        self.recoveries_this_episode += 1;
                        GateVerdict::RecoverAccepted
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gates() -> Gates {
        Gates::new(GateSettings {
            recover_confidence: 0.7,
            complete_confidence: 0.8,
            cooldown_ns: 1_000_000_000,
            max_recoveries_per_episode: 2,
        })
    }

    fn recover(confidence: f32) -> MonitorDecision {
        MonitorDecision {
            kind: DecisionKind::Recover,
            confidence,
            geometric_success: false,
            valid_transport: false,
            observed_ns: 0,
        }
    }

    #[test]
    fn recovery_needs_confidence_cooldown_budget_and_no_transport() {
        let mut g = gates();
        let p = Source::Policy;
        assert_eq!(g.evaluate(&recover(0.5), 0, p, true), GateVerdict::Rejected(GateReason::LowConfidence));
        let mut holding = recover(0.9);
        holding.valid_transport = true;
        assert_eq!(g.evaluate(&holding, 0, p, true), GateVerdict::Rejected(GateReason::TransportUnderWay));
        assert_eq!(g.evaluate(&recover(0.9), 0, p, true), GateVerdict::RecoverAccepted);
        g.recovery_ended(10);
        assert_eq!(g.evaluate(&recover(0.9), 500_000_000, p, true), GateVerdict::Rejected(GateReason::Cooldown));
        assert_eq!(g.evaluate(&recover(0.9), 1_000_000_010, p, true), GateVerdict::RecoverAccepted);
        g.recovery_ended(2_000_000_000);
        assert_eq!(g.evaluate(&recover(0.9), 9_000_000_000, p, true), GateVerdict::Rejected(GateReason::BudgetSpent));
        g.reset_episode();
        assert_eq!(g.evaluate(&recover(0.9), 9_000_000_000, p, true), GateVerdict::RecoverAccepted);
    }

    #[test]
    fn evaluation_mode_never_recovers() {
        let mut g = gates();
        assert_eq!(
            g.evaluate(&recover(1.0), 0, Source::Policy, false),
            GateVerdict::Rejected(GateReason::NotPermittedInMode)
        );
    }

    #[test]
    fn completion_needs_geometric_success() {
        let mut g = gates();
        let mut d = recover(0.9);
        d.kind = DecisionKind::Complete;
        assert_eq!(g.evaluate(&d, 0, Source::Policy, true), GateVerdict::Rejected(GateReason::NoGeometricSuccess));
        d.geometric_success = true;
        assert_eq!(g.evaluate(&d, 0, Source::Policy, true), GateVerdict::CompleteAccepted);
        d.confidence = f32::NAN;
        assert_eq!(g.evaluate(&d, 0, Source::Policy, true), GateVerdict::Rejected(GateReason::InvalidConfidence));
    }
}
