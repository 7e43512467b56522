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
//! With a checkpoint that has an object head (`train --object-head`) it also asks once
//! with only the predicted object poses swapped for the partner demonstration's (the
//! images and the state as recorded): an action head that acts on its object poses
//! moves the tool with the poses' reset (coefficient near 1). And it reports the object
//! head's error against the dataset's privileged poses at the frames asked.
//!
//! `cargo run --release -p rsi --example state_or_image -- DATASET S3-1 bottle CKPT [episodes] [lead steps]`

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use control::Arm;
use learner::model::BuiltinPolicy;
use learner::objects::{OBJECT_LABELS, ObjectLabel};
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
    /// The task's source x, y in the table frame (m), from the privileged poses.
    truth: Option<[f32; 2]>,
}

/// `a`'s images as an observation's, named by `cameras`.
fn view<'a>(cameras: &'a [String], a: &'a Asked) -> Vec<(&'a str, ImageView<'a>)> {
    cameras
        .iter()
        .zip(&a.images)
        .map(|(c, (h, w, rgb))| (c.as_str(), ImageView { height: *h, width: *w, rgb }))
        .collect()
}

/// The source's position in `poses` (a frame's privileged poses) for `task`.
fn source_position(data: &Dataset, episode: u64, task: &str, poses: &[f32]) -> Option<[f32; 2]> {
    let objects = data.privileged_objects().ok()?;
    let scene = data.episodes.iter().find(|e| e.index == episode)?.meta.scene.clone();
    let found = learner::objects::TaskObjectResolver::default().resolve(&scene, task, &objects)?;
    let at = found.source * record::OBJECT_POSE_LEN;
    Some([*poses.get(at)?, *poses.get(at + 1)?])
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
        let Some(k) = demo.close.checked_sub(lead) else { return Ok(true) };
        let f = &demo.frames[k];
        let prompt = data.frame_tasks(demo.index)?.into_iter().next().unwrap_or_default();
        let images = f.images.iter().map(|i| (i.height, i.width, i.rgb.clone())).collect();
        let truth = source_position(&data, demo.index, &prompt, &f.privileged_object_poses);
        asked.push(Asked { offset: demo.offset, arm: demo.arm, state: f.state, images, prompt, step: k as u64, truth });
        Ok(true)
    })?;
    // Only the arm most demonstrations close (the stored program's: S3-1's right, S3-3's
    // left): a reach by the other arm is another path.
    let right = asked.iter().filter(|a| a.arm == Arm::Right).count();
    let arm = if 2 * right >= asked.len() { Arm::Right } else { Arm::Left };
    asked.retain(|a| a.arm == arm);
    asked.truncate(most);
    let n = asked.len();
    if n < 4 {
        bail!("only {n} demonstrations of {task} by the {arm:?} arm with {lead} steps before the close");
    }
    let object_head = policy.model().config.shape.object_head;
    // The object head's own poses at each asked frame, and their error against the truth.
    let mut predicted = Vec::with_capacity(n);
    for a in &asked {
        if !object_head {
            break;
        }
        let obs = ObservationView {
            state: a.state,
            images: view(&cameras, a),
            prompt: &a.prompt,
            advantage: Some(true),
            episode: 0,
            step: a.step,
            timestamp_ns: 0,
        };
        predicted.push(policy.objects(&obs)?);
    }
    if object_head {
        let errors: Vec<f64> = predicted
            .iter()
            .zip(&asked)
            .filter_map(|(p, a)| a.truth.map(|t| f64::from((p[0] - t[0]).hypot(p[1] - t[1]))))
            .collect();
        if !errors.is_empty() {
            let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
            let worst = errors.iter().copied().fold(0.0, f64::max);
            println!(
                "object head: source position {:.2} cm rms, worst {:.2} cm, over {} frames",
                100.0 * rms,
                100.0 * worst,
                errors.len()
            );
        }
    }
    let mut ask = |image_of: &Asked, state_of: &Asked, objects: Option<&ObjectLabel>| -> Result<[f64; 3]> {
        let obs = ObservationView {
            state: state_of.state,
            images: view(&cameras, image_of),
            prompt: &image_of.prompt,
            advantage: Some(true),
            episode: 0,
            step: image_of.step,
            timestamp_ns: 0,
        };
        let chunk = policy.chunk_with_objects(&obs, objects)?;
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
    let mut objects_swapped = Vec::with_capacity(n);
    for i in 0..n {
        own.push(ask(&asked[i], &asked[i], None)?);
        swapped.push(ask(&asked[i], &asked[partner(i)], None)?);
        if object_head {
            // Every value of the partner's prediction replaces this frame's.
            let partners = (predicted[partner(i)], [1.0; OBJECT_LABELS]);
            objects_swapped.push(ask(&asked[i], &asked[i], Some(&partners))?);
        }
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
        if object_head {
            let y: Vec<f64> = objects_swapped.iter().map(|t| t[axis]).collect();
            let (own_reset, poses_reset) = two_slopes(&image, &state, &y);
            println!(
                "{name}: predicted object poses swapped (images and state as recorded): on the poses' reset \
                 {poses_reset:.2}, on the images' and state's own {own_reset:.2}"
            );
        }
    }
    Ok(())
}
