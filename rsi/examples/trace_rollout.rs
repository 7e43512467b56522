//! Traces autonomous evaluation episodes of a built-in checkpoint: at every policy
//! request, each arm's measured gripper and how far its joints travel over the chunk
//! it gets, and, every half second, where the source object is (its tilt from upright)
//! and where each gripper's finger midpoint is relative to it; then the outcome. Shows
//! which arm a policy moves, whether it closes a gripper and when and how it knocks the
//! object, for diagnosing a subtask it fails. Each episode's *nearest approach* is where a
//! finger midpoint comes horizontally nearest to where the source was put, before a
//! gripper first closes; the last line fits its x and y against the source's (slope 1:
//! the hand goes where the object was put, 0: to the same place whatever the reset).
//! Asks and ensembles as `eval` does for a built-in checkpoint, and uses the
//! evaluation's own reset seeds.
//!
//! `cargo run --release -p rsi --example trace_rollout -- CKPT s3 S3-1 [episodes] [eval seed | DATASET/attempts.jsonl] [first episode] [--oracle-objects]`
//!
//! With `--oracle-objects` (a checkpoint with an object head) the action head is fed the
//! true object poses (`rsi::eval::oracle`): the upper-bound diagnostic, traced.
//!
//! Given a collection's `attempts.jsonl` instead of an evaluation seed, it traces the
//! resets of the task's accepted attempts (the ones a checkpoint trained on).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use control::Arm;
use learner::model::BuiltinPolicy;
use nalgebra::Vector3;
use policy_bridge::protocol::{ActionReply, Observation};
use rsi::eval::oracle::OracleObjects;
use rsi::eval::rollout::{ChunkSource, InProcess, RolloutOptions, rollout_observed};
use sim_twin::{ArmKind, Scene, Station, Twin};

#[path = "common/fit.rs"]
mod fit;
use fit::slope;

/// Prints each request's state and the chunk's joint travel per arm.
struct Traced(Box<dyn ChunkSource>);

impl ChunkSource for Traced {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        let reply = self.0.chunk(obs)?;
        print_request(obs, &reply);
        Ok(reply)
    }

    fn chunk_in_twin(&mut self, obs: &Observation, twin: &Twin) -> Result<ActionReply> {
        let reply = self.0.chunk_in_twin(obs, twin)?;
        print_request(obs, &reply);
        Ok(reply)
    }
}

/// One line per request: each arm's measured gripper, the chunk's last gripper command
/// and its joint travel.
fn print_request(obs: &Observation, reply: &ActionReply) {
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
}

fn main() -> Result<()> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let oracle = args.iter().any(|a| a == "--oracle-objects");
    args.retain(|a| a != "--oracle-objects");
    let [ckpt, scene, task, rest @ ..] = args.as_slice() else {
        bail!("usage: trace_rollout CKPT SCENE TASK [episodes] [eval seed | DATASET/attempts.jsonl] [first episode]");
    };
    let episodes: u64 = rest.first().map_or(Ok(3), |s| s.parse()).context("episodes")?;
    // An evaluation seed, or a dataset's `attempts.jsonl`: then its accepted attempts of
    // the task give the resets, so a checkpoint can be traced on resets it trained on.
    let resets = match rest.get(1) {
        Some(arg) if arg.parse::<u64>().is_err() => Resets::Trained(accepted_seeds(arg, task)?),
        arg => Resets::Eval(arg.map_or(Ok(0), |s| s.parse()).context("eval seed")?),
    };
    let first: u64 = rest.get(2).map_or(Ok(0), |s| s.parse()).context("first episode")?;
    let scene = Scene::load(scene)?;
    let station = Station::new(ArmKind::Piper)?;
    let Some(spec) = scene.spec.tasks.iter().find(|t| &t.id == task) else { bail!("no task {task} in the scene") };
    let dir = PathBuf::from(ckpt);
    let mut policy = Traced(match oracle {
        true => Box::new(OracleObjects::load(&dir)?),
        false => Box::new(InProcess(BuiltinPolicy::load(&dir)?)),
    });
    let options =
        RolloutOptions { image_size: 96, replan_steps: Some(10), temporal_ensemble: Some(0.01), ..Default::default() };
    // (source's reset x, y; hand x, y) at each episode's nearest approach, m.
    let mut approaches: Vec<[f64; 4]> = Vec::new();
    let source = scene.object_index(&spec.source).context("the task's source object")?;
    for k in first..first + episodes {
        let reset = match &resets {
            Resets::Eval(seed) => rsi::eval::eval_seed(*seed, task, k),
            Resets::Trained(seeds) => *seeds.get(k as usize).context("fewer accepted attempts than episodes")?,
        };
        println!("episode {k} (reset seed {reset})");
        let mut tipped = false;
        let mut start: Option<Vector3<f64>> = None;
        // The hand's nearest horizontal approach to the source's reset position before a
        // gripper first closes: (source x, y; hand x, y), m.
        let mut nearest: Option<[f64; 4]> = None;
        let mut nearest_m = f64::INFINITY;
        let mut closed = false;
        let mut watch = |step: u64, twin: &Twin| {
            let at = *start.get_or_insert(twin.object_pose(source).translation.vector);
            let q = twin.measured_state().position;
            if !closed && (q[6] < 0.5 || q[13] < 0.5) {
                closed = true;
                println!("    t {:5.2} s  a gripper closes", step as f64 / 50.0);
            }
            for arm in [Arm::Left, Arm::Right] {
                let (mid, _) = fingers(twin, arm);
                let d = (mid - at).xy().norm();
                if !closed && d < nearest_m {
                    nearest_m = d;
                    nearest = Some([at.x, at.y, mid.x, mid.y]);
                }
            }
            let pose = twin.object_pose(source);
            let tilt = (pose.rotation * Vector3::z()).z.clamp(-1.0, 1.0).acos().to_degrees();
            let just_tipped = tilt > 10.0 && !tipped;
            tipped |= tilt > 10.0;
            if step.is_multiple_of(25) || just_tipped {
                println!("    t {:5.2} s  {}", step as f64 / 50.0, where_things_are(twin, source, tilt));
            }
        };
        let out = rollout_observed(&scene, &station, spec, reset, &mut policy, &options, &mut watch)?;
        println!("  -> success {} after {:.1} s: {}", out.success, out.seconds, out.reason);
        match nearest {
            Some(a) => {
                println!(
                    "  nearest approach: source was at ({:.1}, {:.1}) cm, hand off by ({:+.1}, {:+.1}) cm",
                    a[0] * 1e2,
                    a[1] * 1e2,
                    (a[2] - a[0]) * 1e2,
                    (a[3] - a[1]) * 1e2
                );
                approaches.push(a);
            }
            None => println!("  nearest approach: none"),
        }
    }
    if approaches.len() >= 3 {
        let (sx, sy): (Vec<f64>, Vec<f64>) = approaches.iter().map(|a| (a[0], a[1])).unzip();
        let (hx, hy): (Vec<f64>, Vec<f64>) = approaches.iter().map(|a| (a[2], a[3])).unzip();
        println!(
            "hand's nearest approach on the source's reset over {} episodes: x slope {:.2}, y slope {:.2}",
            approaches.len(),
            slope(&sx, &hx),
            slope(&sy, &hy)
        );
    }
    Ok(())
}

/// The source's centre, tilt and which fingers touch it, and each gripper's finger
/// midpoint relative to the source's bottom-face centre (world axes, cm).
fn where_things_are(twin: &Twin, source: usize, tilt: f64) -> String {
    let pose = twin.object_pose(source);
    let at = pose.translation.vector;
    let mut line =
        format!("source at ({:5.1}, {:5.1}, {:4.1}) cm tilt {:5.1} deg", at.x * 1e2, at.y * 1e2, at.z * 1e2, tilt);
    for (name, arm) in [("left", Arm::Left), ("right", Arm::Right)] {
        let (mid, gap) = fingers(twin, arm);
        let (d, gap) = ((mid - at) * 1e2, gap * 1e2);
        let touch = if twin.fingers_touch(arm, source) { " GRASP" } else { "" };
        line += &format!("  {name} fingers at ({:5.1}, {:5.1}, {:5.1}) gap {:4.1}{touch}", d.x, d.y, d.z, gap);
    }
    line
}

/// The midpoint of `arm`'s two finger links (world frame, m) and the distance between
/// them, m.
fn fingers(twin: &Twin, arm: Arm) -> (Vector3<f64>, f64) {
    let links = twin.link_poses(arm);
    let (a, b) = (links[7].translation.vector, links[8].translation.vector);
    ((a + b) / 2.0, (a - b).norm())
}

/// Where the traced episodes are reset.
enum Resets {
    /// The evaluation's own resets under this evaluation seed.
    Eval(u64),
    /// These twin seeds (a dataset's accepted attempts).
    Trained(Vec<u64>),
}

/// The twin seeds of `task`'s accepted attempts in a collection's `attempts.jsonl`, in
/// the order collected (a `--per-task N` training takes the first N).
fn accepted_seeds(path: &str, task: &str) -> Result<Vec<u64>> {
    let text = std::fs::read_to_string(path).with_context(|| path.to_string())?;
    let mut seeds = Vec::new();
    for line in text.lines() {
        let a: serde_json::Value = serde_json::from_str(line).with_context(|| path.to_string())?;
        if a["task"] == task && a["accepted"] == true {
            seeds.push(a["seed"].as_u64().context("an attempt without a seed")?);
        }
    }
    Ok(seeds)
}
