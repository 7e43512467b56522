//! Failure attribution (paper sec. 3.3.3, appendix si-sec:grid_attribution): after a
//! collection round every final failure of a monitored rollout is attributed to the
//! source-object reset, the target-anchor reset, or neither. The records
//! ([`RolloutRecord`], one JSON line each in a round's `rollouts.jsonl`) keep the reset
//! draw, the final outcome and the attribution, so a rerun reuses stored attributions
//! instead of asking again.
//!
//! [`grid`] turns the records into eq. grid_attribution's cells and selects the weak
//! ones; [`distribution`] mixes them into the next round's collection distribution.

pub mod distribution;
pub mod grid;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::diagnosis::Failure;

pub use crate::diagnosis::Subject;

/// One attribution of a final failure.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attribution {
    /// To what.
    pub subject: Subject,
    /// In [0, 1]; below the grid's threshold it does not count.
    pub confidence: f32,
    /// `programmatic` or `judge`.
    pub by: String,
    /// Why.
    pub reason: String,
}

/// One monitored training rollout, as the round stores it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutRecord {
    /// Task id.
    pub task: String,
    /// Rollout number within the task and round.
    pub number: u64,
    /// Reset seed.
    pub seed: u64,
    /// Reset draw per group: dx, dy (m), dyaw (rad).
    pub reset: BTreeMap<String, [f64; 3]>,
    /// The reset group of the task's source object (none: it does not move on reset).
    pub source_group: Option<String>,
    /// The reset group of the task's target anchor.
    pub target_group: Option<String>,
    /// The episode ran to its end (success or time limit), not cut short by an error.
    pub completed: bool,
    /// The final outcome: the success predicate at the end.
    pub success: bool,
    /// Recovery requests the gates accepted.
    pub recoveries_requested: u32,
    /// Corrections actually executed.
    pub corrections_executed: u32,
    /// Why accepted recoveries could not be planned, in order.
    #[serde(default)]
    pub correction_failures: Vec<String>,
    /// The monitor's last failure diagnosis.
    pub failure: Option<Failure>,
    /// The source was held at some point.
    pub ever_held: bool,
    /// Simulated seconds.
    pub seconds: f64,
    /// Episode index in the round's rollout dataset, when retained.
    pub episode_index: Option<u64>,
    /// The attribution of a final failure (none for successes).
    pub attribution: Option<Attribution>,
}

impl RolloutRecord {
    /// A final failure: completed and not successful. Episodes that succeed after a
    /// recovery are successes.
    pub fn final_failure(&self) -> bool {
        self.completed && !self.success
    }
}

/// The programmatic attributor (the default; a judge can replace it): a failure of the
/// grasp or of the transport, or a stall before anything was held, points at where the
/// source object was; a release off target, or a stall with the object held once,
/// points at the target anchor; a failure the monitor never diagnosed at neither.
pub fn attribute(record: &RolloutRecord) -> Option<Attribution> {
    if !record.final_failure() {
        return None;
    }
    let (subject, confidence, reason) = match record.failure {
        Some(Failure::MissedGrasp) => (Subject::Source, 0.8, "the grasp missed the object"),
        Some(Failure::Slip) => (Subject::Source, 0.7, "the object slipped from the grasp"),
        Some(Failure::WrongObject) => (Subject::Source, 0.7, "another object was handled"),
        Some(Failure::ReleaseOffTarget) => (Subject::Target, 0.8, "released beside the target"),
        Some(Failure::Stall) if record.ever_held => (Subject::Target, 0.6, "stalled after holding the object"),
        Some(Failure::Stall) => (Subject::Source, 0.6, "stalled before reaching the object"),
        None => (Subject::Neither, 0.5, "no failure was diagnosed before the time limit"),
    };
    Some(Attribution { subject, confidence, by: "programmatic".into(), reason: reason.into() })
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn record(task: &str, success: bool, failure: Option<Failure>) -> RolloutRecord {
        RolloutRecord {
            task: task.into(),
            number: 0,
            seed: 0,
            reset: BTreeMap::new(),
            source_group: Some("src".into()),
            target_group: Some("dst".into()),
            completed: true,
            success,
            recoveries_requested: 0,
            corrections_executed: 0,
            correction_failures: Vec::new(),
            failure,
            ever_held: false,
            seconds: 1.0,
            episode_index: None,
            attribution: None,
        }
    }

    #[test]
    fn successes_are_never_attributed_and_failures_follow_the_diagnosis() {
        let mut recovered = record("T", true, Some(Failure::Slip));
        recovered.corrections_executed = 1;
        assert_eq!(attribute(&recovered), None);
        let a = attribute(&record("T", false, Some(Failure::MissedGrasp))).unwrap();
        assert_eq!(a.subject, Subject::Source);
        let a = attribute(&record("T", false, Some(Failure::ReleaseOffTarget))).unwrap();
        assert_eq!(a.subject, Subject::Target);
        assert_eq!(attribute(&record("T", false, None)).unwrap().subject, Subject::Neither);
        let mut aborted = record("T", false, Some(Failure::Slip));
        aborted.completed = false;
        assert_eq!(attribute(&aborted), None);
    }
}
