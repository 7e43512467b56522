//! How well a checkpoint's object head places the task's objects on resets it never
//! trained on, cell by cell of the attribution grid (the source's reset group binned
//! 3 x 3 over its admissible x and y, as `rsi::attribution::grid` bins it). The
//! checkpoint drives evaluation episodes (the evaluation's own reset seeds, asked and
//! ensembled as `eval` asks a built-in checkpoint); at every request while the source
//! still stands where it was put, the head's source and target positions are compared
//! with the twin's. Prints, per subtask, each cell's episodes and rms source error, the
//! source error split by where the arms are (the first request, arms at home; later
//! requests with the nearest tool point farther or nearer than [`NEAR_M`] horizontally
//! from the source), then the worst cell of all. The split separates two causes: a head
//! that cannot interpolate between the demonstrations' resets is off already at the first
//! request; a head that reads the arm's own image (in the demonstrations the hand ends
//! on the object) is off when a hand comes near but not onto it.
//!
//! `cargo run --release -p rsi --example object_error_grid -- CKPT s3 [episodes per subtask] [eval seed] [seconds]`

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use learner::model::BuiltinPolicy;
use learner::objects::ToolKinematics;
use policy_bridge::protocol::{ActionReply, Observation};
use rsi::eval::oracle::TrueObjects;
use rsi::eval::rollout::{ChunkSource, RolloutOptions, rollout};
use sim_twin::{ArmKind, Scene, Station, Twin};

/// Horizontal distance (m) from the source within which a tool point counts as near it.
const NEAR_M: f32 = 0.08;

/// Squared source errors (m^2) by where the arms were: the first request, then later
/// ones with the nearest tool point farther / nearer than [`NEAR_M`].
#[derive(Default)]
struct ByArm {
    first: Vec<f64>,
    far: Vec<f64>,
    near: Vec<f64>,
}

/// The checkpoint, and the squared errors (m^2) of its requests so far.
struct Measured {
    policy: BuiltinPolicy,
    truth: TrueObjects,
    tools: ToolKinematics,
    source: Vec<f64>,
    target: Vec<f64>,
    by_arm: ByArm,
}

impl ChunkSource for Measured {
    fn chunk(&mut self, _obs: &Observation) -> Result<ActionReply> {
        bail!("measured in the twin only")
    }

    fn chunk_in_twin(&mut self, obs: &Observation, twin: &Twin) -> Result<ActionReply> {
        let (truth, _) = self.truth.label(obs, twin)?;
        // Only while the source stands where it was put: once carried, "where it is" is
        // in the hand, which the head is not asked to see.
        if truth[8] > 0.0 {
            let p = self.policy.objects(&obs.view())?;
            let error = f64::from((p[0] - truth[0]).powi(2) + (p[1] - truth[1]).powi(2));
            self.source.push(error);
            let t = self.tools.tools(&obs.state);
            let reach = |k: usize| (t[3 * k] - truth[0]).hypot(t[3 * k + 1] - truth[1]);
            match (obs.step, reach(0).min(reach(1)) < NEAR_M) {
                (0, _) => self.by_arm.first.push(error),
                (_, false) => self.by_arm.far.push(error),
                (_, true) => self.by_arm.near.push(error),
            }
            self.target.push(f64::from((p[4] - truth[4]).powi(2) + (p[5] - truth[5]).powi(2)));
        }
        let t0 = std::time::Instant::now();
        let actions = self.policy.chunk(&obs.view())?;
        Ok(ActionReply { start_step: obs.step, actions, infer_ms: t0.elapsed().as_secs_f64() * 1e3, server_ms: None })
    }
}

fn rms_cm(v: &[f64]) -> f64 {
    100.0 * (v.iter().sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [ckpt, scene, rest @ ..] = args.as_slice() else {
        bail!("usage: object_error_grid CKPT SCENE [episodes per subtask] [eval seed] [seconds]");
    };
    let episodes: u64 = rest.first().map_or(Ok(18), |s| s.parse()).context("episodes")?;
    let seed: u64 = rest.get(1).map_or(Ok(0), |s| s.parse()).context("eval seed")?;
    let seconds: f64 = rest.get(2).map_or(Ok(6.0), |s| s.parse()).context("seconds")?;
    let scene = Scene::load(scene)?;
    let station = Station::new(ArmKind::Piper)?;
    let policy = BuiltinPolicy::load(&PathBuf::from(ckpt))?;
    if !policy.model().config.shape.object_head {
        bail!("{ckpt} has no object head (train --object-head)");
    }
    let options = RolloutOptions {
        image_size: 96,
        replan_steps: Some(10),
        temporal_ensemble: Some(rsi::eval::ensemble::ACT_DECAY_PER_STEP),
        max_seconds: seconds,
        ..Default::default()
    };
    let mut measured = Measured {
        policy,
        truth: TrueObjects::default(),
        tools: ToolKinematics::new(ArmKind::Piper)?,
        source: Vec::new(),
        target: Vec::new(),
        by_arm: ByArm::default(),
    };
    let cells = 3;
    let mut worst: Option<(String, [usize; 2], f64)> = None;
    for task in &scene.spec.tasks {
        let Some(group) = scene.spec.reset_groups.iter().find(|g| g.members.contains(&task.source)) else {
            println!("{}: the source does not move on reset", task.id);
            continue;
        };
        let bin = |v: f64, [lo, hi]: [f64; 2]| {
            if hi - lo <= 1e-12 {
                0
            } else {
                (((v - lo) / (hi - lo)).clamp(0.0, 1.0) * cells as f64).floor().min(cells as f64 - 1.0) as usize
            }
        };
        let mut grid: Vec<(Vec<f64>, Vec<f64>, u32)> = vec![(Vec::new(), Vec::new(), 0); cells * cells];
        measured.by_arm = ByArm::default();
        for k in 0..episodes {
            measured.source.clear();
            measured.target.clear();
            let out =
                rollout(&scene, &station, task, rsi::eval::eval_seed(seed, &task.id, k), &mut measured, &options)?;
            let Some(&[dx, dy, _]) = out.reset.get(&group.name) else { continue };
            let b = bin(dy, group.y) * cells + bin(dx, group.x);
            grid[b].0.extend(&measured.source);
            grid[b].1.extend(&measured.target);
            grid[b].2 += 1;
        }
        println!("{} ({} episodes, source group {}; rows: y bins, columns: x bins):", task.id, episodes, group.name);
        for row in 0..cells {
            let line: Vec<String> = (0..cells)
                .map(|col| {
                    let (s, t, n) = &grid[row * cells + col];
                    if s.is_empty() {
                        format!("{n:>2} ep      -      ")
                    } else {
                        format!("{n:>2} ep {:.2} / {:.2} cm", rms_cm(s), rms_cm(t))
                    }
                })
                .collect();
            println!("  {}", line.join("   "));
        }
        let b = &measured.by_arm;
        println!(
            "  source by arm: first request {:.2} cm ({} requests), tools farther than {:.0} cm {:.2} cm ({}), nearer {:.2} cm ({})",
            rms_cm(&b.first),
            b.first.len(),
            100.0 * NEAR_M,
            rms_cm(&b.far),
            b.far.len(),
            rms_cm(&b.near),
            b.near.len()
        );
        for (i, (s, _, _)) in grid.iter().enumerate().filter(|(_, c)| !c.0.is_empty()) {
            let e = rms_cm(s);
            if worst.as_ref().is_none_or(|w| e > w.2) {
                worst = Some((task.id.clone(), [i % cells, i / cells], e));
            }
        }
    }
    if let Some((task, [x, y], e)) = worst {
        println!("worst cell: {task} x bin {x}, y bin {y}: source {e:.2} cm rms (source / target rms per cell above)");
    }
    Ok(())
}
