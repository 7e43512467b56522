//! The upper-bound diagnostic of the object bottleneck: the built-in policy's action
//! head fed the task's true object poses from the twin in place of its object head's
//! prediction. It says how well the policy would do with perfect perception, so that a
//! small gap between two data sets under it points at the data and the loop, not at the
//! perception. Never a default and never a policy result: reports name it as the oracle.

use anyhow::{Context, Result, bail};
use learner::model::BuiltinPolicy;
use learner::objects::{ObjectLabel, TaskObjects, frame_label};
use policy_bridge::protocol::{ActionReply, Observation};
use sim_twin::Twin;

use super::rollout::ChunkSource;

/// The name evaluation reports give this diagnostic's runs.
pub const ORACLE_NAME: &str = "oracle objects (true poses: an upper bound, not a policy result)";

/// The task's true object label in the twin at each request of an episode, kept with
/// the episode's first poses (for "the source still stands where it was put").
#[derive(Default)]
pub struct TrueObjects {
    start: Option<Vec<f32>>,
}

impl TrueObjects {
    /// The true label (and its weights) of `obs`'s task in `twin` now; a request at step
    /// 0 starts a new episode.
    pub fn label(&mut self, obs: &Observation, twin: &Twin) -> Result<ObjectLabel> {
        let names: Vec<String> = twin.scene().spec.objects.iter().map(|o| o.name.clone()).collect();
        let task = TaskObjects::find(twin.scene(), &obs.prompt, &names)
            .with_context(|| format!("the scene has no task {:?} to take true poses for", obs.prompt))?;
        let poses = crate::cameras::object_poses(twin);
        if obs.step == 0 || self.start.is_none() {
            self.start = Some(poses.clone());
        }
        Ok(frame_label(&poses, self.start.as_deref().unwrap_or(&poses), &task))
    }
}

/// A built-in checkpoint with an object head, asked with the true object poses.
pub struct OracleObjects {
    policy: BuiltinPolicy,
    truth: TrueObjects,
}

impl OracleObjects {
    /// Loads `dir`, which must have an object head.
    pub fn load(dir: &std::path::Path) -> Result<OracleObjects> {
        let policy = BuiltinPolicy::load(dir)?;
        if !policy.model().config.shape.object_head {
            bail!("{}: --oracle-objects needs a checkpoint with an object head (train --object-head)", dir.display());
        }
        Ok(OracleObjects { policy, truth: TrueObjects::default() })
    }
}

impl ChunkSource for OracleObjects {
    fn chunk(&mut self, _obs: &Observation) -> Result<ActionReply> {
        bail!("the oracle diagnostic runs only in the twin (it reads the true object poses)")
    }

    fn chunk_in_twin(&mut self, obs: &Observation, twin: &Twin) -> Result<ActionReply> {
        let t0 = std::time::Instant::now();
        let truth = self.truth.label(obs, twin)?;
        let actions = self.policy.chunk_with_objects(&obs.view(), Some(&truth))?;
        Ok(ActionReply { start_step: obs.step, actions, infer_ms: t0.elapsed().as_secs_f64() * 1e3, server_ms: None })
    }
}
