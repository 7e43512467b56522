//! Compares what the robot process saw at the start of each trial of an emulated
//! evaluation (its `[recording] dataset`: the first frame of each episode) with what the
//! twin shows at the same reset (`eval_seed(seed, task, k)`, arms at home): each camera's
//! image (mean absolute difference, 0..255), the joint state, and the first chunk a
//! built-in checkpoint answers to each, also with the images and the state swapped, to
//! tell an image difference from a state difference; then how far the robot's joints
//! are from the twin's over the trial (the twin's episode asked every `replan` steps
//! (25), its replies `latency` steps late (2)). For explaining why an emulated session's trials end
//! otherwise than `embodirsi eval`'s.
//!
//! `cargo run -p rsi --example emulated_vs_twin -- CKPT DATASET SCENE TASK [eval seed] [image size] [latency steps] [replan steps]`

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use learner::model::BuiltinPolicy;
use policy_bridge::{Image, Observation, Policy};
use sim_twin::render::{Camera, Renderer};
use sim_twin::{ArmKind, Scene, Station, Twin};

fn chunk_gap(a: &[[f32; 14]], b: &[[f32; 14]]) -> f32 {
    a.iter().zip(b).flat_map(|(x, y)| x.iter().zip(y).map(|(p, q)| (p - q).abs())).fold(0.0, f32::max)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 5 {
        bail!("usage: emulated_vs_twin CKPT DATASET SCENE TASK [eval seed] [image size]");
    }
    let mut in_process = rsi::eval::rollout::InProcess(BuiltinPolicy::load(&PathBuf::from(&args[1]))?);
    let ds = record::lerobot::Dataset::open(&PathBuf::from(&args[2]))?;
    let scene = Scene::load(&args[3])?;
    let task = scene.spec.tasks.iter().find(|t| t.id == args[4]).context("no such task")?.clone();
    let seed: u64 = args.get(5).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let size: usize = args.get(6).map(|s| s.parse()).transpose()?.unwrap_or(96);
    let latency: u64 = args.get(7).map(|s| s.parse()).transpose()?.unwrap_or(2);
    let replan: u64 = args.get(8).map(|s| s.parse()).transpose()?.unwrap_or(25);
    let station = Station::new(ArmKind::Piper)?;
    let names: Vec<String> = ds.cameras().into_iter().map(|(n, _, _)| n).collect();
    println!(
        "trial  image diff per camera (0..255)  state diff (rad)  first chunk: robot vs twin, twin images + robot state, robot images + twin state"
    );
    for (k, episode) in ds.episodes.iter().enumerate() {
        let frames = ds.read_episode(episode.index)?;
        let first = frames.first().context("an empty episode")?;
        let twin =
            Twin::new(scene.clone(), station.clone(), sim_twin::reset_sampler::eval_seed(seed, &task.id, k as u64))?;
        let renderer = Renderer::new(&twin);
        let cams = Camera::default_rig(size, size);
        let home = twin.measured_state().position;
        let mut in_twin = rsi::cameras::observation(&twin, &renderer, &cams, &home, &task.instruction, 0)?;
        in_twin.advantage = Some(true);
        let robot_images: Vec<(String, Image)> = names
            .iter()
            .zip(&first.images)
            .map(|(n, i)| (n.clone(), Image { height: i.height, width: i.width, rgb: i.rgb.clone() }))
            .collect();
        let on_robot = Observation {
            state: first.state,
            images: robot_images.clone(),
            prompt: task.instruction.clone(),
            advantage: Some(true),
            episode: 0,
            step: 0,
            timestamp_ns: 0,
        };
        let diffs: Vec<String> = in_twin
            .images
            .iter()
            .map(|(name, t)| {
                let Some((_, r)) = robot_images.iter().find(|(n, _)| n == name) else { return "-".to_string() };
                if r.rgb.len() != t.rgb.len() {
                    return format!("{}x{} vs {}x{}", r.width, r.height, t.width, t.height);
                }
                let d = r.rgb.iter().zip(&t.rgb).map(|(a, b)| (*a as f64 - *b as f64).abs()).sum::<f64>();
                format!("{:.1}", d / t.rgb.len() as f64)
            })
            .collect();
        let state_gap = first.state.iter().zip(&in_twin.state).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        let policy = &mut in_process.0;
        let mut infer = |o: &Observation| policy.infer(&o.view()).map_err(anyhow::Error::msg);
        let twin_chunk = infer(&in_twin)?;
        let robot_chunk = infer(&on_robot)?;
        let twin_images_robot_state = infer(&Observation { state: first.state, ..in_twin.clone() })?;
        let robot_images_twin_state = infer(&Observation { state: in_twin.state, ..on_robot.clone() })?;
        println!(
            "{k:5}  {:30}  {state_gap:16.4}  {:.4} {:.4} {:.4}  ({} frames, success {:?})",
            diffs.join(" "),
            chunk_gap(&robot_chunk, &twin_chunk),
            chunk_gap(&twin_images_robot_state, &twin_chunk),
            chunk_gap(&robot_images_twin_state, &twin_chunk),
            frames.len(),
            episode.meta.success,
        );
        // The twin's episode of this trial, its joints at every 50 Hz step.
        let options = rsi::eval::rollout::RolloutOptions {
            max_seconds: frames.len() as f64 / 50.0,
            image_size: size,
            replan_steps: Some(replan),
            latency_steps: latency,
            ..Default::default()
        };
        let (mut joints, mut targets) = (Vec::new(), Vec::new());
        let seed = sim_twin::reset_sampler::eval_seed(seed, &task.id, k as u64);
        let out = rsi::eval::rollout::rollout_observed(
            &scene,
            &station,
            &task,
            seed,
            &mut in_process,
            &options,
            &mut |_, twin| {
                joints.push(twin.measured_state().position);
                targets.push(twin.targets());
            },
        )?;
        let apart = |t_s: f64| {
            let i = ((t_s * 50.0) as usize).min(frames.len() - 1).min(joints.len().saturating_sub(1));
            (0..14).filter(|j| j % 7 != 6).map(|j| (frames[i].state[j] as f64 - joints[i][j]).abs()).fold(0.0, f64::max)
        };
        // The robot's first 1.5 s against the twin's shifted by s steps: the shift that
        // fits best is how much later the robot moves.
        let fit = |shift: i64| {
            let n = 75.min(frames.len()).min(joints.len()) as i64;
            let pairs: Vec<f64> = (0..n)
                .filter(|i| (0..n).contains(&(i - shift)))
                .map(|i| {
                    let t = (i - shift) as usize;
                    (0..14)
                        .filter(|j| j % 7 != 6)
                        .map(|j| (frames[i as usize].state[j] as f64 - joints[t][j]).abs())
                        .fold(0.0, f64::max)
                })
                .collect();
            pairs.iter().sum::<f64>() / pairs.len().max(1) as f64
        };
        let (best, residual) =
            (-15..10).map(|s| (s, fit(s))).min_by(|a, b| a.1.total_cmp(&b.1)).unwrap_or((0, f64::NAN));
        println!(
            "       first 1.5 s: mean gap {:.3} rad unshifted, {residual:.3} with the robot {best} steps behind",
            fit(0)
        );
        let at = 50.min(frames.len() - 1).min(joints.len().saturating_sub(1));
        let robot_at: Vec<String> = (0..14).map(|j| format!("{:.2}", frames[at].state[j])).collect();
        let twin_at: Vec<String> = (0..14).map(|j| format!("{:.2}", joints[at][j])).collect();
        println!("       at 1 s, robot: {}\n              twin:  {}", robot_at.join(" "), twin_at.join(" "));
        let robot_cmd: Vec<String> = (0..7).map(|j| format!("{:.2}", frames[at].action[j])).collect();
        let twin_cmd: Vec<String> = (0..7).map(|j| format!("{:.2}", targets[at][j])).collect();
        println!("       commanded, robot: {}\n                  twin:  {}", robot_cmd.join(" "), twin_cmd.join(" "));
        println!(
            "       joints apart (rad) at 0.2 / 0.5 / 1 / 2 / 4 s: {:.3} {:.3} {:.3} {:.3} {:.3}; twin {} in {:.1} s",
            apart(0.2),
            apart(0.5),
            apart(1.0),
            apart(2.0),
            apart(4.0),
            if out.success { "succeeds" } else { "fails" },
            out.seconds,
        );
    }
    Ok(())
}
