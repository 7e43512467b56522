//! One autonomous episode: the policy alone drives the twin through the control loop
//! in lockstep (`RunMode::Evaluation`: no recovery, no operator), asking again from the
//! three cameras and the joint state when a chunk is spent (or after
//! [`RolloutOptions::replan_steps`]), until the task's success predicate holds or the time
//! runs out.

use anyhow::{Context, Result};
use control::{LockstepSession, LoopChannels, LoopConfig, POLICY_RATE_HZ, RunMode};
use policy_bridge::protocol::{ActionReply, Observation};
use policy_bridge::runner::PolicyTransport;
use sim_twin::render::{Camera, Renderer};
use sim_twin::scene::TaskSpec;
use sim_twin::{Scene, Station, Twin};

/// Anything that answers an observation with an action chunk: an in-process policy or
/// a policy process across the bridge.
pub trait ChunkSource {
    /// The chunk for `obs`, starting at `obs.step`.
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply>;

    /// [`ChunkSource::chunk`], asked in the twin `twin`: the same for every policy but
    /// the upper-bound diagnostic ([`super::oracle`]), which reads the true object poses.
    fn chunk_in_twin(&mut self, obs: &Observation, _twin: &Twin) -> Result<ActionReply> {
        self.chunk(obs)
    }
}

/// A policy in this process (e.g. the built-in one).
pub struct InProcess<P: policy_bridge::Policy>(pub P);

impl<P: policy_bridge::Policy> ChunkSource for InProcess<P> {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        let t0 = std::time::Instant::now();
        let actions = self.0.infer(&obs.view()).map_err(|e| anyhow::anyhow!("the policy: {e}"))?;
        Ok(ActionReply { start_step: obs.step, actions, infer_ms: t0.elapsed().as_secs_f64() * 1e3, server_ms: None })
    }
}

impl ChunkSource for Box<dyn PolicyTransport> {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        Ok(self.infer(obs)?)
    }
}

/// How an episode runs.
#[derive(Clone, Debug)]
pub struct RolloutOptions {
    /// Give up after this much simulated time, s.
    pub max_seconds: f64,
    /// Camera image side, px.
    pub image_size: usize,
    /// Policy steps executed from each chunk before the next request; `None`: the whole
    /// chunk the reply holds. Without [`RolloutOptions::temporal_ensemble`] a closer
    /// re-query switches between the multimodal planner paths of the built-in policy's
    /// demonstrations; with it, every 10 steps does best (docs/results/learner.md).
    /// openpi's ALOHA runtime replans every 25 steps of a 50-step chunk.
    pub replan_steps: Option<u64>,
    /// Also put the positive condition into the prompt as text (" Advantage: positive"),
    /// for a VLA trained on `embodirsi dataset export`'s text-conditioned instructions.
    pub advantage_text: bool,
    /// Temporal ensembling of the replies (ACT), with this weight decay per 50 Hz step
    /// ([`super::ensemble`]); `None`: each reply is executed as it came.
    pub temporal_ensemble: Option<f64>,
    /// 50 Hz steps between an observation and its reply reaching the loop, as on the
    /// robot, where the reply comes back after the round trip and the loop starts it at
    /// the step it arrives (the steps before are skipped); 0: at once (lockstep).
    pub latency_steps: u64,
}

impl RolloutOptions {
    /// Steps to execute of a chunk of `len` steps before asking again (at least 1, at
    /// most `len`).
    pub fn steps_to_execute(&self, len: usize) -> u64 {
        let len = len.max(1) as u64;
        self.replan_steps.unwrap_or(len).clamp(1, len)
    }
}

impl Default for RolloutOptions {
    fn default() -> Self {
        RolloutOptions {
            max_seconds: 20.0,
            image_size: 224,
            replan_steps: None,
            advantage_text: false,
            temporal_ensemble: None,
            latency_steps: 0,
        }
    }
}

/// What an episode came to.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutOutcome {
    /// The success predicate held (object at rest in its goal relation).
    pub success: bool,
    /// Simulated seconds until success or the time limit.
    pub seconds: f64,
    /// The predicate's last reason (empty on success).
    pub reason: String,
    /// The source object's centre in the target's frame at the last check, m.
    pub source_in_target: [f64; 3],
    /// The reset drawn: per group `[dx m, dy m, dyaw rad]` from the nominal pose.
    pub reset: std::collections::BTreeMap<String, [f64; 3]>,
    /// Policy requests made.
    pub requests: u64,
    /// Ticks commanded by recovery or the operator (evaluation mode forbids both;
    /// `evaluate` refuses a trial where this is not 0).
    pub interventions: u64,
    /// How far the episode got toward the goal ([`super::progress`]).
    pub reached: Option<record::evaluation::Reached>,
}

/// One policy request at 50 Hz step `step`: the cameras rendered now, the measured
/// joints, the instruction, and the positive advantage condition of test time (paper
/// sec. 3.3; also in the prompt with [`RolloutOptions::advantage_text`]).
#[allow(clippy::too_many_arguments)] // the observation's parts, each from elsewhere
pub(crate) fn ask(
    policy: &mut dyn ChunkSource,
    twin: &Twin,
    renderer: &Renderer,
    cams: &[Camera],
    measured: &control::JointVector,
    instruction: &str,
    step: u64,
    options: &RolloutOptions,
) -> Result<ActionReply> {
    let mut obs = crate::cameras::observation(twin, renderer, cams, measured, instruction, step)?;
    obs.advantage = Some(true);
    if options.advantage_text {
        obs.prompt = learner::export::conditioned(&obs.prompt, Some(true));
    }
    policy.chunk_in_twin(&obs, twin).with_context(|| format!("policy request at step {step}"))
}

/// Runs `task` from the reset drawn with `seed`, the policy alone.
pub fn rollout(
    scene: &Scene,
    station: &Station,
    task: &TaskSpec,
    seed: u64,
    policy: &mut dyn ChunkSource,
    options: &RolloutOptions,
) -> Result<RolloutOutcome> {
    rollout_observed(scene, station, task, seed, policy, options, &mut |_, _| {})
}

/// [`rollout`], with `observe(step, twin)` called after every 50 Hz step: for tools that
/// watch what the policy does to the scene (object poses, link poses), e.g.
/// `rsi/examples/trace_rollout.rs`. The observer only reads the twin.
pub fn rollout_observed(
    scene: &Scene,
    station: &Station,
    task: &TaskSpec,
    seed: u64,
    policy: &mut dyn ChunkSource,
    options: &RolloutOptions,
    observe: &mut dyn FnMut(u64, &Twin),
) -> Result<RolloutOutcome> {
    let mut twin = Twin::with_ranges(scene.clone(), station.clone(), seed, &Default::default())?;
    let reset = twin.reset_sample().offsets();
    let mut ensemble = options.temporal_ensemble.map(super::ensemble::TemporalEnsemble::new).transpose()?;
    let config = LoopConfig { mode: RunMode::Evaluation, ..LoopConfig::default() };
    let settings = config.validate().context("loop configuration")?;
    let mut channels = Box::new(LoopChannels::new());
    let (mut session, initial) =
        LockstepSession::start(&mut twin, settings, &mut channels).map_err(|e| anyhow::anyhow!("{e}"))?;
    let renderer = Renderer::new(&twin);
    let cams = Camera::default_rig(options.image_size, options.image_size);
    session.start_policy();
    let steps = (options.max_seconds * POLICY_RATE_HZ).ceil() as u64;
    let mut measured = initial.position;
    let (mut requests, mut interventions) = (0, 0);
    let mut last = sim_twin::success::check(&twin, task);
    let mut reach = super::progress::ReachTracker::new(&twin, task);
    let mut next_request = 0;
    // Replies on their way to the loop: (the step they arrive at, the chunk).
    let mut in_flight = std::collections::VecDeque::new();
    for step in 0..steps {
        if step >= next_request {
            let mut reply = ask(policy, &twin, &renderer, &cams, &measured, &task.instruction, step, options)?;
            if let Some(e) = ensemble.as_mut() {
                reply = e.combine(reply);
            }
            in_flight.push_back((step + options.latency_steps, reply.to_chunk()?));
            next_request = step + options.steps_to_execute(reply.actions.len());
            requests += 1;
        }
        while in_flight.front().is_some_and(|(due, _)| *due <= step) {
            if let Some((_, chunk)) = in_flight.pop_front() {
                let _ = session.client.policy_chunks.enqueue(chunk);
            }
        }
        session.step(&mut twin, |_, record, _| {
            measured = record.state.position;
            if matches!(record.source, control::Source::Recovery | control::Source::Operator) {
                interventions += 1;
            }
            Ok::<_, std::convert::Infallible>(true)
        })?;
        session.discard_output();
        observe(step, &twin);
        if let Some(r) = reach.as_mut() {
            r.observe(&twin, task);
        }
        // The predicate needs the object at rest: checking at 5 Hz is enough.
        if step % 10 == 9 {
            last = sim_twin::success::check(&twin, task);
            if last.success {
                return Ok(RolloutOutcome {
                    success: true,
                    seconds: (step + 1) as f64 / POLICY_RATE_HZ,
                    reason: String::new(),
                    source_in_target: last.source_in_target,
                    reset,
                    requests,
                    interventions,
                    reached: reach.as_ref().map(|r| r.reached()),
                });
            }
        }
    }
    Ok(RolloutOutcome {
        success: false,
        seconds: options.max_seconds,
        reason: last.reason,
        source_in_target: last.source_in_target,
        reset,
        requests,
        interventions,
        reached: reach.as_ref().map(|r| r.reached()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chunk_is_executed_whole_unless_replan_steps_says_less() {
        let whole = RolloutOptions::default();
        assert_eq!((whole.steps_to_execute(50), whole.steps_to_execute(10)), (50, 10));
        let half = RolloutOptions { replan_steps: Some(25), ..Default::default() };
        assert_eq!((half.steps_to_execute(50), half.steps_to_execute(10)), (25, 10));
        let zero = RolloutOptions { replan_steps: Some(0), ..Default::default() };
        assert_eq!((zero.steps_to_execute(50), zero.steps_to_execute(0)), (1, 1));
    }
}
