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
}

/// Policy steps between chunks (the policy's re-planning interval).
pub const RESEND_STEPS: usize = 25;

impl ActiveCorrection {
    /// The part of `program` that `mode` executes.
    pub fn new(program: &TimedProgram, mode: CorrectionMode, probed: usize) -> ActiveCorrection {
        let end = match mode {
            CorrectionMode::Continue => program.steps.len(),
            // Through the closing of the gripper, plus the lift so the grasp is proven.
            CorrectionMode::EntryToGrasp => program
                .segment(Segment::Lift)
                .or_else(|| program.segment(Segment::Close))
                .map_or(program.steps.len(), |s| s.steps.1 + 1),
        };
        ActiveCorrection { steps: program.steps[..end.min(program.steps.len())].to_vec(), probed }
    }

    /// 50 Hz steps it lasts.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// True for a plan without steps.
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// The chunk to send at correction step `r` (every [`RESEND_STEPS`]), steps counted
    /// from the accepted gate; past the end it holds the last target.
    pub fn chunk_at(&self, r: usize) -> Option<ActionChunk> {
        if r % RESEND_STEPS != 0 || r >= self.steps.len() {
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
