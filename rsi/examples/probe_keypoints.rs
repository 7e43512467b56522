//! Asks what a built-in checkpoint's perception resolves: for the evaluation resets of
//! one subtask it runs the policy (asked every 10 steps and ensembled, as `eval` does)
//! up to the request at 50 Hz step `step` (0: the first observation, arms at home),
//! takes the network's soft-argmax keypoints there and fits a ridge-regression *probe* from them to where the
//! source object was put, scored by 5-fold cross-validation. A probe whose predictions
//! follow the object (slope near 1, error well under the hand's tolerance) says the
//! keypoints hold where the object is and the head loses it; one that does not says the
//! perception does not resolve it. Also prints, per axis, the single keypoint
//! coordinate that correlates best with the object's.
//!
//! `cargo run --release -p rsi --example probe_keypoints -- CKPT s3 S3-1 [episodes] [eval seed] [step]`

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use learner::model::BuiltinPolicy;
use nalgebra::{DMatrix, DVector};
use policy_bridge::protocol::{ActionReply, Observation};
use rsi::eval::rollout::{ChunkSource, InProcess, RolloutOptions, rollout_observed};
use sim_twin::{ArmKind, Scene, Station};

#[path = "common/fit.rs"]
mod fit;
use fit::slope;

/// The policy, keeping the keypoints of its request at step `at`.
struct Probed {
    policy: InProcess<BuiltinPolicy>,
    at: u64,
    keypoints: Option<Vec<f32>>,
}

impl ChunkSource for Probed {
    fn chunk(&mut self, obs: &Observation) -> Result<ActionReply> {
        if obs.step == self.at {
            self.keypoints = Some(self.policy.0.keypoints(&obs.view())?);
        }
        self.policy.chunk(obs)
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [ckpt, scene, task, rest @ ..] = args.as_slice() else {
        bail!("usage: probe_keypoints CKPT SCENE TASK [episodes] [eval seed] [step]");
    };
    let episodes: u64 = rest.first().map_or(Ok(200), |s| s.parse()).context("episodes")?;
    let seed: u64 = rest.get(1).map_or(Ok(0), |s| s.parse()).context("eval seed")?;
    let at: u64 = rest.get(2).map_or(Ok(0), |s| s.parse()).context("step")?;
    if !at.is_multiple_of(10) {
        bail!("step: {at} is not a request step, expected a multiple of 10");
    }
    if episodes < 10 {
        bail!("episodes: {episodes} is too few for a 5-fold probe, expected 10 or more");
    }
    let scene = Scene::load(scene)?;
    let station = Station::new(ArmKind::Piper)?;
    let Some(spec) = scene.spec.tasks.iter().find(|t| &t.id == task) else { bail!("no task {task} in the scene") };
    let source = scene.object_index(&spec.source).context("the task's source object")?;
    let mut policy = Probed { policy: InProcess(BuiltinPolicy::load(&PathBuf::from(ckpt))?), at, keypoints: None };
    let options = RolloutOptions {
        image_size: 96,
        replan_steps: Some(10),
        temporal_ensemble: Some(0.01),
        max_seconds: (at + 1) as f64 / 50.0,
        ..Default::default()
    };
    let (mut features, mut where_put) = (Vec::new(), Vec::new());
    for k in 0..episodes {
        let mut put = None;
        let mut watch = |_, twin: &sim_twin::Twin| {
            put.get_or_insert(twin.object_pose(source).translation.vector);
        };
        rollout_observed(
            &scene,
            &station,
            spec,
            rsi::eval::eval_seed(seed, task, k),
            &mut policy,
            &options,
            &mut watch,
        )?;
        // An episode that succeeds before the step has no request there.
        let (Some(f), Some(at)) = (policy.keypoints.take(), put) else { continue };
        features.push(f);
        where_put.push([at.x, at.y]);
    }
    if features.len() < 10 {
        bail!("only {} episodes reached step {at}, expected 10 or more", features.len());
    }
    let n = features.len();
    let dim = features[0].len();
    println!("{task} at step {at}: {n} resets, {dim} keypoint coordinates, ridge probe, 5-fold cross-validation");
    for (axis, name) in ["x", "y"].iter().enumerate() {
        let truth: Vec<f64> = where_put.iter().map(|p| p[axis]).collect();
        let spread = sd(&truth);
        let (lambda, predicted) = [1e-4, 1e-3, 1e-2, 1e-1, 1.0]
            .iter()
            .map(|&l| (l, cross_validated(&features, &truth, l)))
            .min_by(|a, b| rmse(&a.1, &truth).total_cmp(&rmse(&b.1, &truth)))
            .context("no ridge strength")?;
        let (best, r) = (0..dim)
            .map(|d| (d, correlation(&features.iter().map(|f| f64::from(f[d])).collect::<Vec<_>>(), &truth)))
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
            .context("no keypoints")?;
        let column: Vec<f64> = features.iter().map(|f| f64::from(f[best])).collect();
        println!(
            "  {name}: reset sd {:.2} cm; probe error {:.2} cm (rmse, lambda {lambda}), slope {:.2}, r^2 {:.2}; \
             best single coordinate #{best} r {r:+.2}, moves {:+.4} per cm (sd {:.4})",
            spread * 1e2,
            rmse(&predicted, &truth) * 1e2,
            slope(&truth, &predicted),
            1.0 - (rmse(&predicted, &truth) / spread).powi(2),
            slope(&truth, &column) / 1e2,
            sd(&column),
        );
    }
    Ok(())
}

/// Out-of-fold predictions of a ridge regression (intercept unpenalised: features and
/// target centred on the training folds) with strength `lambda`, 5 folds by index.
fn cross_validated(features: &[Vec<f32>], truth: &[f64], lambda: f64) -> Vec<f64> {
    let (n, dim) = (features.len(), features[0].len());
    let mut predicted = vec![0.0; n];
    for fold in 0..5 {
        let train: Vec<usize> = (0..n).filter(|i| i % 5 != fold).collect();
        let mean_x: Vec<f64> = (0..dim)
            .map(|d| train.iter().map(|&i| f64::from(features[i][d])).sum::<f64>() / train.len() as f64)
            .collect();
        let mean_y = train.iter().map(|&i| truth[i]).sum::<f64>() / train.len() as f64;
        let x = DMatrix::from_fn(train.len(), dim, |r, d| f64::from(features[train[r]][d]) - mean_x[d]);
        let y = DVector::from_iterator(train.len(), train.iter().map(|&i| truth[i] - mean_y));
        let gram = x.transpose() * &x + DMatrix::identity(dim, dim) * lambda;
        let Some(w) = gram.cholesky().map(|c| c.solve(&(x.transpose() * y))) else { continue };
        for i in (0..n).filter(|i| i % 5 == fold) {
            predicted[i] = mean_y + (0..dim).map(|d| (f64::from(features[i][d]) - mean_x[d]) * w[d]).sum::<f64>();
        }
    }
    predicted
}

fn rmse(a: &[f64], b: &[f64]) -> f64 {
    (a.iter().zip(b).map(|(p, t)| (p - t).powi(2)).sum::<f64>() / a.len() as f64).sqrt()
}

fn sd(x: &[f64]) -> f64 {
    let m = x.iter().sum::<f64>() / x.len() as f64;
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
}

fn correlation(x: &[f64], y: &[f64]) -> f64 {
    slope(x, y) * sd(x) / sd(y)
}
