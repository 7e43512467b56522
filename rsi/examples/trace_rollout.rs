//! Traces autonomous evaluation episodes of a built-in checkpoint: at every policy
//! request, each arm's measured gripper and how far its joints travel over the chunk
//! it gets, then the outcome. Shows which arm a policy moves and whether it closes a
//! gripper, for diagnosing a subtask it fails. Uses the evaluation's own reset seeds.
//!
//! `cargo run --release -p rsi --example trace_rollout -- CKPT s3 S3-1 [episodes] [eval seed]`

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use policy_bridge::protocol::{ActionReply, Observation};
use rsi::eval::rollout::{ChunkSource, InProcess, RolloutOptions, rollout};
use rsi::learner::model::BuiltinPolicy;
use sim_twin::{ArmKind, Scene, Station};

/// Prints each request's state and the chunk's joint travel per arm.
struct Traced(InProcess<BuiltinPolicy>);

impl ChunkSource for Traced {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        let reply = self.0.chunk(obs)?;
        let travel = |from: usize| -> f32 {
            let mut prev = &obs.state;
            let mut sum = 0.0;
            for a in &reply.actions {
                sum += (from..from + 6).map(|j| (a[j] - prev[j]).abs()).sum::<f32>();
                prev = a;
            }
            sum
        };
        let last = reply.actions.last().copied().unwrap_or(obs.state);
        println!(
            "  step {:4}  left: grip {:.3} -> {:.3} travel {:.2} rad   right: grip {:.3} -> {:.3} travel {:.2} rad",
            obs.step,
            obs.state[6],
            last[6],
            travel(0),
            obs.state[13],
            last[13],
            travel(7)
        );
        Ok(reply)
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [ckpt, scene, task, rest @ ..] = args.as_slice() else {
        bail!("usage: trace_rollout CKPT SCENE TASK [episodes] [eval seed]");
    };
    let episodes: u64 = rest.first().map_or(Ok(3), |s| s.parse()).context("episodes")?;
    let seed: u64 = rest.get(1).map_or(Ok(0), |s| s.parse()).context("eval seed")?;
    let scene = Scene::load(scene)?;
    let station = Station::new(ArmKind::Piper)?;
    let Some(spec) = scene.spec.tasks.iter().find(|t| &t.id == task) else { bail!("no task {task} in the scene") };
    let mut policy = Traced(InProcess(BuiltinPolicy::load(&PathBuf::from(ckpt))?));
    let options = RolloutOptions { image_size: 96, ..Default::default() };
    for k in 0..episodes {
        let reset = rsi::eval::eval_seed(seed, task, k);
        println!("episode {k} (reset seed {reset})");
        let out = rollout(&scene, &station, spec, reset, &mut policy, &options)?;
        println!("  -> success {} after {:.1} s: {}", out.success, out.seconds, out.reason);
    }
    Ok(())
}
