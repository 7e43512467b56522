//! Which input a policy's reach follows: the camera images or the joint state. For each
//! accepted demonstration of a subtask (its reset from the collection's `attempts.jsonl`),
//! the policy is asked at the demonstration's own frame a lead before the gripper first
//! closes, once as recorded and once with the joint state of another demonstration's same
//! frame (a different reset); the tool position its chunk reaches at the close is then
//! fitted on both demonstrations' reset offsets. A policy that reads the object from the
//! images follows the image's reset (coefficient near 1, the state's near 0); one that
//! copies the demonstrated path from the state follows the state's. This is the test of
//! "copycat" behaviour cloning behind the closed-loop slopes of `trace_rollout`.
//!
//! `cargo run --release -p rsi --example state_or_image -- DATASET S3-1 bottle CKPT [episodes] [lead steps]`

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
use demos::{for_each_demonstration, tool_point};
use fit::slope;

/// One demonstration's frame a lead before its close.
struct Asked {
    offset: [f64; 2],
    arm: Arm,
    state: [f32; 14],
    images: Vec<(usize, usize, Vec<u8>)>,
    prompt: String,
    step: u64,
}

/// Least-squares coefficients of `y` on two centred regressors.
fn two_slopes(a: &[f64], b: &[f64], y: &[f64]) -> (f64, f64) {
    let n = y.len() as f64;
    let m = |v: &[f64]| v.iter().sum::<f64>() / n;
    let (ma, mb, my) = (m(a), m(b), m(y));
    let dot = |u: &[f64], mu: f64, v: &[f64], mv: f64| u.iter().zip(v).map(|(x, z)| (x - mu) * (z - mv)).sum::<f64>();
    let (saa, sbb, sab) = (dot(a, ma, a, ma), dot(b, mb, b, mb), dot(a, ma, b, mb));
    let (say, sby) = (dot(a, ma, y, my), dot(b, mb, y, my));
    let det = saa * sbb - sab * sab;
    ((sbb * say - sab * sby) / det, (saa * sby - sab * say) / det)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [dataset, task, group, ckpt, rest @ ..] = args.as_slice() else {
        bail!("usage: state_or_image DATASET TASK RESET_GROUP CKPT [episodes] [lead steps]");
    };
    let most: usize = rest.first().map_or(Ok(50), |s| s.parse()).context("episodes")?;
    let lead: usize = rest.get(1).map_or(Ok(50), |s| s.parse()).context("lead steps")?;
    let root = PathBuf::from(dataset);
    let station = Station::new(ArmKind::Piper)?;
    let data = Dataset::open(&root)?;
    let mut policy = BuiltinPolicy::load(&PathBuf::from(ckpt))?;
    let cameras: Vec<String> = data.cameras().into_iter().map(|c| c.0).collect();
    let tool = |q: &[f32; 14], arm: Arm| tool_point(&station, q, arm);
    let mut asked = Vec::new();
    for_each_demonstration(&data, &root, task, group, |demo| {
        // Only the stored program's arm: a reach by the other arm is another path.
        let (true, Some(k)) = (demo.arm == Arm::Right, demo.close.checked_sub(lead)) else { return Ok(true) };
        let f = &demo.frames[k];
        let prompt = data.frame_tasks(demo.index)?.into_iter().next().unwrap_or_default();
        let images = f.images.iter().map(|i| (i.height, i.width, i.rgb.clone())).collect();
        asked.push(Asked { offset: demo.offset, arm: demo.arm, state: f.state, images, prompt, step: k as u64 });
        Ok(asked.len() < most)
    })?;
    let n = asked.len();
    if n < 4 {
        bail!("only {n} demonstrations of {task} by the right arm with {lead} steps before the close");
    }
    let mut ask = |image_of: &Asked, state_of: &Asked| -> Result<[f64; 3]> {
        let images = cameras
            .iter()
            .zip(&image_of.images)
            .map(|(c, (h, w, rgb))| (c.as_str(), ImageView { height: *h, width: *w, rgb }))
            .collect();
        let obs = ObservationView {
            state: state_of.state,
            images,
            prompt: &image_of.prompt,
            advantage: Some(true),
            episode: 0,
            step: image_of.step,
            timestamp_ns: 0,
        };
        let chunk = policy.chunk(&obs)?;
        // Step h of a chunk is the target h steps on; a lead of the whole chunk takes its
        // last step, 20 ms short of the close (as `demo_approach` does). Past it, no step
        // reaches the close.
        if lead > chunk.len() {
            bail!("a lead of {lead} steps is past the checkpoint's {}-step chunks", chunk.len());
        }
        let at = tool(&chunk[lead.min(chunk.len() - 1)], image_of.arm);
        Ok([at.x, at.y, at.z])
    };
    // Pair each demonstration with the one half the list away: resets are drawn
    // independently, so the two regressors are nearly uncorrelated (pairing by the
    // largest difference would make them collinear).
    let partner = |i: usize| (i + n / 2) % n;
    let mut own = Vec::with_capacity(n);
    let mut swapped = Vec::with_capacity(n);
    for i in 0..n {
        own.push(ask(&asked[i], &asked[i])?);
        swapped.push(ask(&asked[i], &asked[partner(i)])?);
    }
    for (axis, name) in ["x", "y"].iter().enumerate() {
        let image: Vec<f64> = asked.iter().map(|a| a.offset[axis]).collect();
        let state: Vec<f64> = (0..n).map(|i| asked[partner(i)].offset[axis]).collect();
        let y_own: Vec<f64> = own.iter().map(|t| t[axis]).collect();
        let y_swapped: Vec<f64> = swapped.iter().map(|t| t[axis]).collect();
        let ai = slope(&image, &y_own);
        let (si, ss) = two_slopes(&image, &state, &y_swapped);
        println!(
            "{name}: {n} demonstrations, asked {:.1} s before the close: as recorded, tool on reset slope {ai:.2}; \
             state swapped: on the image's reset {si:.2}, on the state's reset {ss:.2}",
            lead as f64 / 50.0
        );
    }
    Ok(())
}
