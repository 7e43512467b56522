//! Where the demonstrations' hands close on the source: for each accepted demonstration
//! of a subtask in a dataset collected by `embodirsi collect` (its `attempts.jsonl` gives
//! each episode's reset), the tool point of the arm whose gripper is first commanded shut
//! (world frame, from the recorded joint state), against the source's reset offset; the
//! last lines fit the tool point's x and y on the offset (slope 1: the demonstrations'
//! grasps follow the object). The counterpart of `trace_rollout`'s nearest approach, for
//! the data a policy learns from.
//!
//! Given a checkpoint as well, it also asks the policy *teacher-forced*: at the
//! demonstration's own observation 1.0, 0.5 and 0.2 s before the close, where its chunk
//! puts the tool at the close, fitted on the reset the same way. A policy that follows
//! the object here but not in closed loop (`trace_rollout`) loses it to its own
//! trajectory; one that does not follow it here has not fitted it.
//!
//! `cargo run --release -p rsi --example demo_approach -- DATASET S3-1 bottle [episodes] [CKPT]`

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use control::Arm;
use learner::model::BuiltinPolicy;
use policy_bridge::protocol::{ImageView, ObservationView};
use record::lerobot::Dataset;
use sim_twin::{ArmKind, Station};

#[path = "common/demos.rs"]
mod demos;
#[path = "common/fit.rs"]
mod fit;
use demos::{Demonstration, for_each_demonstration, tool_point};
use fit::slope;

/// Steps before the close at which the policy is asked (50 Hz).
const LEADS: [usize; 3] = [50, 25, 10];

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [dataset, task, group, rest @ ..] = args.as_slice() else {
        bail!("usage: demo_approach DATASET TASK RESET_GROUP [episodes] [CKPT]");
    };
    let most: usize = rest.first().map_or(Ok(50), |s| s.parse()).context("episodes")?;
    let root = PathBuf::from(dataset);
    let station = Station::new(ArmKind::Piper)?;
    let data = Dataset::open(&root)?;
    let mut policy = rest.get(1).map(|c| BuiltinPolicy::load(&PathBuf::from(c))).transpose()?;
    let cameras: Vec<String> = data.cameras().into_iter().map(|c| c.0).collect();
    let tool = |q: &[f32; 14], arm: Arm| tool_point(&station, q, arm);
    let instruction = data.task_table()?;
    // Teacher-forced tool positions at the close, per lead.
    let mut forced: Vec<Vec<[f64; 3]>> = vec![Vec::new(); LEADS.len()];
    let (mut offsets, mut tools) = (Vec::new(), Vec::new());
    for_each_demonstration(&data, &root, task, group, |demo| {
        let Demonstration { index, offset: [dx, dy], frames, close, arm } = demo;
        let p = tool(&frames[close].state, arm);
        if let Some(policy) = policy.as_mut() {
            let prompt = data
                .frame_tasks(index)?
                .into_iter()
                .next()
                .or_else(|| instruction.first().cloned())
                .unwrap_or_default();
            for (l, lead) in LEADS.iter().enumerate() {
                let Some(k) = close.checked_sub(*lead) else { continue };
                let f = &frames[k];
                let images = cameras
                    .iter()
                    .zip(&f.images)
                    .map(|(n, i)| (n.as_str(), ImageView { height: i.height, width: i.width, rgb: &i.rgb }))
                    .collect();
                let obs = ObservationView {
                    state: f.state,
                    images,
                    prompt: &prompt,
                    advantage: Some(true),
                    episode: 0,
                    step: k as u64,
                    timestamp_ns: 0,
                };
                let chunk = policy.chunk(&obs)?;
                let at = tool(&chunk[(*lead).min(chunk.len() - 1)], arm);
                forced[l].push([at.x, at.y, at.z]);
            }
        }
        println!(
            "episode {index:4} {arm:?}: reset ({:+.1}, {:+.1}) cm, tool at ({:.1}, {:.1}, {:.1}) cm",
            dx * 1e2,
            dy * 1e2,
            p.x * 1e2,
            p.y * 1e2,
            p.z * 1e2
        );
        offsets.push([dx, dy]);
        tools.push([p.x, p.y, p.z]);
        Ok(offsets.len() < most)
    })?;
    for (axis, name) in ["x", "y"].iter().enumerate() {
        let x: Vec<f64> = offsets.iter().map(|o| o[axis]).collect();
        let y: Vec<f64> = tools.iter().map(|t| t[axis]).collect();
        println!("{name}: tool on reset slope {:.2} over {} demonstrations", slope(&x, &y), x.len());
        for (lead, at) in LEADS.iter().zip(&forced) {
            if at.len() == x.len() {
                let y: Vec<f64> = at.iter().map(|t| t[axis]).collect();
                let off = (at.iter().zip(&tools).map(|(a, t)| (a[axis] - t[axis]).powi(2)).sum::<f64>()
                    / x.len() as f64)
                    .sqrt();
                println!(
                    "   asked {:.1} s before the close: slope {:.2}, {:.2} cm rms from the demonstration's",
                    *lead as f64 / 50.0,
                    slope(&x, &y),
                    off * 1e2
                );
            }
        }
    }
    // Height: not fitted on the reset (it does not move in z), but a policy that closes
    // above the part shows here as a mean offset.
    let mean_z = tools.iter().map(|t| t[2]).sum::<f64>() / tools.len().max(1) as f64;
    println!("z: the demonstrations close with the tool at {:.1} cm on average", mean_z * 1e2);
    for (lead, at) in LEADS.iter().zip(&forced) {
        if at.len() == tools.len() && !at.is_empty() {
            let signed = at.iter().zip(&tools).map(|(a, t)| a[2] - t[2]).sum::<f64>() / at.len() as f64;
            println!(
                "   asked {:.1} s before the close: the chunk's tool {:+.2} cm above the demonstration's on average",
                *lead as f64 / 50.0,
                signed * 1e2
            );
        }
    }
    Ok(())
}
