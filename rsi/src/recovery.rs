//! Collaborative Error Correction (paper sec. 3.3.2, appendix A.1), the loop side: an
//! accepted recover gate pauses the simulation (the lockstep loop simply does not tick)
//! while `motion` plans the correction from the state the policy reached
//! ([`motion::demo::DemoGenerator::plan_correction`]: eq. recovery_grasp, candidates
//! probed in a deterministic order on the twin without advancing it, entry motion from
//! the current joint state, targets re-grounded to the current scene). The plan then
//! drives the loop's recovery port as 50-step chunks re-sent every 25 steps, exactly as a
//! policy's would, and hands back to the policy when it ends.

use control::{ActionChunk, JointVector, MAX_CHUNK_LEN};
use motion::sequencer::{Segment, TimedProgram};
use serde::{Deserialize, Serialize};

/// What a correction provides.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum CorrectionMode {
    /// Entry to grasp: the approach and the grasp, then the policy carries on.
    EntryToGrasp,
    /// The remaining program: grasp, transport, place and retract (the default).
    #[default]
    Continue,
}

/// A planned correction being executed.
#[derive(Clone, Debug)]
pub struct ActiveCorrection {
    steps: Vec<JointVector>,
    /// Candidates probed before this plan passed (1: the stored program re-grounded).
    pub probed: usize,
    /// The correction step at which the rest is planned again (see [`Self::new`]).
    replan_at: Option<usize>,
    /// The step the current plan's chunks are counted from (0, or the re-plan's).
    chunks_from: usize,
}

/// Policy steps between chunks (the policy's re-planning interval).
pub const RESEND_STEPS: usize = 25;

/// Steps (50 Hz) an arm that has just moved out of contact holds still before the rest
/// of the correction is planned, for what it leaned on to come to rest.
pub const SETTLE_STEPS: usize = 25;

/// The steps of `program` that `mode` executes.
fn executed_steps(program: &TimedProgram, mode: CorrectionMode) -> &[JointVector] {
    let end = match mode {
        CorrectionMode::Continue => program.steps.len(),
        // Through the closing of the gripper, plus the lift so the grasp is proven.
        CorrectionMode::EntryToGrasp => program
            .segment(Segment::Lift)
            .or_else(|| program.segment(Segment::Close))
            .map_or(program.steps.len(), |s| s.steps.1 + 1),
    };
    &program.steps[..end.min(program.steps.len())]
}

impl ActiveCorrection {
    /// The part of `program` that `mode` executes. A plan that starts by taking the
    /// other arm out of the way ([`Segment::StandAside`]) executes only that, holds
    /// [`SETTLE_STEPS`], and is then planned again ([`Self::replan_due`],
    /// [`Self::continue_with`]): what that arm touched may move once it is let go, and
    /// the rest of the plan was made for where it stood. A plan that starts with the
    /// moving arm's own rise out of contact ([`Segment::Retreat`]) runs whole (planning
    /// again after the rise lost more rollouts than it gained: docs/results/rsi-loop.md).
    pub fn new(program: &TimedProgram, mode: CorrectionMode, probed: usize) -> ActiveCorrection {
        let steps = executed_steps(program, mode);
        let moving_away = program.segments.first().filter(|s| s.segment == Segment::StandAside).map(|s| s.steps.1 + 1);
        match moving_away {
            Some(end) if end < steps.len() => {
                let mut held = steps[..end].to_vec();
                held.extend(std::iter::repeat_n(steps[end - 1], SETTLE_STEPS));
                let replan_at = Some(held.len());
                ActiveCorrection { steps: held, probed, replan_at, chunks_from: 0 }
            }
            _ => ActiveCorrection { steps: steps.to_vec(), probed, replan_at: None, chunks_from: 0 },
        }
    }

    /// True at correction step `r` when the arm has moved away and settled and the rest
    /// must be planned from the scene as it is now.
    pub fn replan_due(&self, r: usize) -> bool {
        self.replan_at == Some(r)
    }

    /// Continues at step `r` (the re-plan point) with `program`, planned there; it runs
    /// whole (no second re-plan).
    pub fn continue_with(&mut self, r: usize, program: &TimedProgram, mode: CorrectionMode, probed: usize) {
        self.steps.truncate(r);
        self.steps.extend_from_slice(executed_steps(program, mode));
        self.probed += probed;
        self.replan_at = None;
        self.chunks_from = r;
    }

    /// 50 Hz steps it lasts.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// True for a plan without steps.
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// The chunk to send at correction step `r` (every [`RESEND_STEPS`] from the start
    /// of the current plan), steps counted from the accepted gate; past the end it
    /// holds the last target.
    pub fn chunk_at(&self, r: usize) -> Option<ActionChunk> {
        if r < self.chunks_from || !(r - self.chunks_from).is_multiple_of(RESEND_STEPS) || r >= self.steps.len() {
            return None;
        }
        let last = *self.steps.last()?;
        let targets = std::array::from_fn(|i| self.steps.get(r + i).copied().unwrap_or(last));
        Some(ActionChunk { start_step: r as u64, len: MAX_CHUNK_LEN as u16, targets })
    }

    /// True once step `r` is past the plan: control goes back to the policy.
    pub fn finished(&self, r: usize) -> bool {
        r >= self.steps.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use motion::sequencer::PlannedSegment;
    use nalgebra::Isometry3;

    /// A program whose step `k` targets joint 0 at `k`, with `segments` as (kind, first, last).
    fn program(segments: &[(Segment, usize, usize)]) -> TimedProgram {
        let len = segments.last().map_or(0, |s| s.2 + 1);
        TimedProgram {
            arm: control::Arm::Right,
            steps: (0..len)
                .map(|k| {
                    let mut v = JointVector::ZERO;
                    v[0] = k as f64;
                    v
                })
                .collect(),
            segments: segments
                .iter()
                .map(|&(segment, a, b)| PlannedSegment {
                    segment,
                    path: Vec::new(),
                    opening: 1.0,
                    carrying: false,
                    joint_space: false,
                    steps: (a, b),
                })
                .collect(),
            tcp_in_object: Isometry3::identity(),
            place_pose: Isometry3::identity(),
            lift_m: 0.1,
            perturbation: Vec::new(),
        }
    }

    #[test]
    fn a_plan_that_moves_the_other_arm_aside_runs_that_settles_and_is_planned_again() {
        let first = program(&[(Segment::StandAside, 0, 9), (Segment::ToPreGrasp, 10, 99)]);
        let mut c = ActiveCorrection::new(&first, CorrectionMode::Continue, 1);
        assert_eq!(c.len(), 10 + SETTLE_STEPS, "the motion aside, then the hold");
        let at = 10 + SETTLE_STEPS;
        assert!((0..at).all(|r| !c.replan_due(r)) && c.replan_due(at));
        assert_eq!(c.chunk_at(25).unwrap().targets[20][0], 9.0, "it holds where the motion aside ended");
        // The rest, planned from there: its chunks start at once and every 25 steps after.
        let rest = program(&[(Segment::ToPreGrasp, 0, 59)]);
        c.continue_with(at, &rest, CorrectionMode::Continue, 3);
        assert_eq!((c.len(), c.probed), (at + 60, 4));
        assert!(!c.replan_due(at) && !c.finished(at));
        let chunk = c.chunk_at(at).expect("a chunk where the new plan starts");
        assert_eq!((chunk.start_step, chunk.targets[0][0]), (at as u64, 0.0));
        assert!(c.chunk_at(50).is_none() && c.chunk_at(at + RESEND_STEPS).is_some());
        assert!(c.finished(at + 60));
    }

    #[test]
    fn a_plan_from_free_joints_or_a_rise_runs_whole_and_entry_to_grasp_stops_after_the_lift() {
        let risen = program(&[(Segment::Retreat, 0, 9), (Segment::ToPreGrasp, 10, 99)]);
        let c = ActiveCorrection::new(&risen, CorrectionMode::Continue, 1);
        assert_eq!(c.len(), 100);
        assert!((0..=100).all(|r| !c.replan_due(r)));
        let p = program(&[
            (Segment::ToPreGrasp, 0, 49),
            (Segment::Close, 50, 59),
            (Segment::Lift, 60, 69),
            (Segment::Transport, 70, 99),
        ]);
        let c = ActiveCorrection::new(&p, CorrectionMode::Continue, 1);
        assert_eq!(c.len(), 100);
        assert!((0..=100).all(|r| !c.replan_due(r)));
        assert!(c.chunk_at(0).is_some() && c.chunk_at(25).is_some() && c.chunk_at(10).is_none());
        assert_eq!(ActiveCorrection::new(&p, CorrectionMode::EntryToGrasp, 1).len(), 70);
        // Standing aside then planned again, also when only the grasp is corrected.
        let aside = program(&[(Segment::StandAside, 0, 39), (Segment::ToPreGrasp, 40, 99), (Segment::Lift, 100, 109)]);
        let c = ActiveCorrection::new(&aside, CorrectionMode::EntryToGrasp, 9);
        assert_eq!(c.len(), 40 + SETTLE_STEPS);
        assert!(c.replan_due(40 + SETTLE_STEPS));
    }
}
