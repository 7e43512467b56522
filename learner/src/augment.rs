//! Training-time image augmentation and the learning-rate schedule.
//!
//! Random shifts (DrQ, Kostrikov et al. 2020; robomimic's crop): each camera image of a
//! training sample is translated by a few pixels, edges replicated, with a shift drawn
//! per (seed, epoch, sample, camera), so an epoch's augmentation does not depend on the
//! batch it falls in or on the thread count. With 50 demonstrations per subtask the
//! policy otherwise fits the exact pixels of the few reset configurations it saw.
//! Inference never shifts.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use super::optim::SplitMix;

/// Translates every camera of one CHW sample (`cameras` x 3 planes of `size` x `size`)
/// by its own `(dx, dy)` px, replicating edge pixels: `out(x, y) = in(x + dx, y + dy)`,
/// clamped to the image.
pub fn shift_cameras(src: &[u8], size: usize, shifts: &[(i32, i32)], out: &mut [u8]) {
    let plane = size * size;
    let last = size as i32 - 1;
    for (k, &(dx, dy)) in shifts.iter().enumerate() {
        for c in 0..3 {
            let base = (k * 3 + c) * plane;
            for y in 0..size {
                let sy = (y as i32 + dy).clamp(0, last) as usize;
                for x in 0..size {
                    let sx = (x as i32 + dx).clamp(0, last) as usize;
                    out[base + y * size + x] = src[base + sy * size + sx];
                }
            }
        }
    }
}

/// The shifts of sample `index` in `epoch`: uniform integers in `-max_px..=max_px`,
/// one pair per camera.
pub fn sample_shifts(seed: u64, epoch: u32, index: usize, cameras: usize, max_px: usize) -> Vec<(i32, i32)> {
    let mut rng = SplitMix(
        seed ^ u64::from(epoch).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (index as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
    );
    let span = 2 * max_px as u64 + 1;
    let mut draw = || (rng.next_u64() % span) as i32 - max_px as i32;
    (0..cameras).map(|_| (draw(), draw())).collect()
}

/// Gaussian noise for the arm joints of sample `index`'s state in `epoch`, in units of
/// each joint's standard deviation (`sigma` of them): 14 values, 0 at the grippers
/// (indices 6 and 13, which say the phase of the task). Drawn per (seed, epoch, sample)
/// like the shifts. Training only: a policy that can read where its demonstrations'
/// arms went copies their path instead of looking at the object (the copycat problem of
/// behaviour cloning with proprioception, Wen et al. 2020); with the targets absolute,
/// noisy states teach it to steer back to the demonstrated path.
pub fn state_noise(seed: u64, epoch: u32, index: usize, sigma: f32) -> [f32; 14] {
    let mut rng = SplitMix(
        seed ^ 0x05EE_D0F5_7A7E
            ^ u64::from(epoch).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ (index as u64).wrapping_mul(0x1656_67B1_9E37_79F9),
    );
    let mut out = [0.0; 14];
    for (j, v) in out.iter_mut().enumerate() {
        // Box-Muller, one normal per pair of draws (the second is not kept: simpler, and
        // the cost is nothing beside the network).
        let (u1, u2) = (rng.unit().max(f64::MIN_POSITIVE), rng.unit());
        let normal = (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos();
        if j != 6 && j != 13 {
            *v = sigma * normal as f32;
        }
    }
    out
}

/// Seeded Gaussian noise of `sigma` (in normalised units) on each value of sample
/// `index`'s teacher object poses in `epoch`: the action head learns to act on poses as
/// imprecise as the object head's will be.
pub fn pose_noise(seed: u64, epoch: u32, index: usize, sigma: f32) -> [f32; crate::objects::OBJECT_LABELS] {
    let mut rng = SplitMix(
        seed ^ 0x0B1E_C7ED_9A5E
            ^ u64::from(epoch).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (index as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9),
    );
    std::array::from_fn(|_| {
        let (u1, u2) = (rng.unit().max(f64::MIN_POSITIVE), rng.unit());
        sigma * ((-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()) as f32
    })
}

/// Which cameras the random shift moves.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ShiftCameras {
    /// Every camera (DrQ / robomimic; checkpoints written before the choice).
    #[default]
    All,
    /// Only the cameras that move with a hand (named `*wrist*`). A fixed camera's
    /// absolute pixel position is where an object is: on S3 the bottle's whole +-3 cm
    /// reset in x spans about 3 px of `cam_high` at 48 px, less than a +-3 px shift.
    Wrist,
}

impl ShiftCameras {
    /// Whether the camera named `name` is shifted.
    pub fn shifts(self, name: &str) -> bool {
        match self {
            ShiftCameras::All => true,
            ShiftCameras::Wrist => name.contains("wrist"),
        }
    }
}

/// The shifts of sample `index` in `epoch` for the named cameras ([`sample_shifts`]'s
/// draws, so a camera that is shifted gets the same shift whichever others are), with
/// `(0, 0)` for each camera `which` leaves alone.
pub fn camera_shifts(
    seed: u64,
    epoch: u32,
    index: usize,
    cameras: &[String],
    max_px: usize,
    which: ShiftCameras,
) -> Vec<(i32, i32)> {
    let mut shifts = sample_shifts(seed, epoch, index, cameras.len(), max_px);
    for (shift, name) in shifts.iter_mut().zip(cameras) {
        if !which.shifts(name) {
            *shift = (0, 0);
        }
    }
    shifts
}

/// How the learning rate moves over a checkpoint's epochs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// The configured rate throughout (checkpoints written before the schedule existed).
    #[default]
    Constant,
    /// Half a cosine from the configured rate down to 5 % of it (`COSINE_FLOOR`) at the last
    /// update of the last epoch (per update, so every batch sees its own rate).
    Cosine,
}

/// The cosine schedule's final fraction of the base rate.
pub const COSINE_FLOOR: f64 = 0.05;

impl LrSchedule {
    /// The rate at `progress` in [0, 1] of the run (0: first update, 1: last).
    pub fn rate(self, base: f64, progress: f64) -> f64 {
        match self {
            LrSchedule::Constant => base,
            LrSchedule::Cosine => {
                let p = progress.clamp(0.0, 1.0);
                base * (COSINE_FLOOR + (1.0 - COSINE_FLOOR) * 0.5 * (1.0 + (PI * p).cos()))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shift_moves_content_and_replicates_the_edge() {
        // One camera, 4 x 4, value = 10 * y + x in every channel.
        let size = 4;
        let src: Vec<u8> = (0..3).flat_map(|_| (0..16).map(|i| (10 * (i / 4) + i % 4) as u8)).collect();
        let mut out = vec![0; src.len()];
        shift_cameras(&src, size, &[(1, -2)], &mut out);
        for c in 0..3 {
            let p = &out[c * 16..(c + 1) * 16];
            // out(x, y) = in(min(x + 1, 3), max(y - 2, 0)).
            assert_eq!(p[0], 1); // (0, 0) <- (1, 0)
            assert_eq!(p[3], 3); // (3, 0) <- (3, 0), replicated edge
            assert_eq!(p[3 * 4], 10 + 1); // (0, 3) <- (1, 1)
            assert_eq!(p[3 * 4 + 3], 10 + 3);
        }
        let mut same = vec![0; src.len()];
        shift_cameras(&src, size, &[(0, 0)], &mut same);
        assert_eq!(same, src);
    }

    #[test]
    fn each_camera_gets_its_own_shift() {
        let size = 2;
        let src: Vec<u8> = (0..2 * 3 * 4).map(|i| i as u8).collect();
        let mut out = vec![0; src.len()];
        shift_cameras(&src, size, &[(0, 0), (1, 0)], &mut out);
        assert_eq!(&out[..12], &src[..12]);
        // Second camera, first plane [12 13; 14 15] -> [13 13; 15 15].
        assert_eq!(&out[12..16], &[13, 13, 15, 15]);
    }

    #[test]
    fn shifts_are_seeded_bounded_and_vary() {
        let a = sample_shifts(3, 1, 17, 3, 3);
        assert_eq!(a, sample_shifts(3, 1, 17, 3, 3));
        assert_ne!(a, sample_shifts(3, 2, 17, 3, 3));
        let all: Vec<(i32, i32)> = (0..500).flat_map(|i| sample_shifts(3, 1, i, 3, 3)).collect();
        assert!(all.iter().all(|&(x, y)| x.abs() <= 3 && y.abs() <= 3));
        for v in -3..=3 {
            assert!(all.iter().any(|&(x, _)| x == v), "shift {v} never drawn");
        }
        assert!(sample_shifts(3, 1, 17, 2, 0).iter().all(|&s| s == (0, 0)));
    }

    #[test]
    fn the_cosine_schedule_runs_from_the_base_rate_to_its_floor() {
        let s = LrSchedule::Cosine;
        assert!((s.rate(1e-3, 0.0) - 1e-3).abs() < 1e-12);
        assert!((s.rate(1e-3, 1.0) - COSINE_FLOOR * 1e-3).abs() < 1e-12);
        assert!((s.rate(1e-3, 0.5) - 1e-3 * (COSINE_FLOOR + (1.0 - COSINE_FLOOR) / 2.0)).abs() < 1e-12);
        assert!(s.rate(1e-3, 0.3) > s.rate(1e-3, 0.6));
        assert_eq!(LrSchedule::Constant.rate(1e-3, 0.9), 1e-3);
    }

    #[test]
    fn wrist_only_shifts_leave_the_fixed_camera_alone() {
        let names: Vec<String> = ["cam_high", "cam_left_wrist", "cam_right_wrist"].map(String::from).to_vec();
        let all = camera_shifts(5, 2, 9, &names, 3, ShiftCameras::All);
        assert_eq!(all, sample_shifts(5, 2, 9, 3, 3));
        let wrist = camera_shifts(5, 2, 9, &names, 3, ShiftCameras::Wrist);
        assert_eq!(wrist[0], (0, 0));
        assert_eq!(&wrist[1..], &all[1..]);
        let moved = (0..200).any(|i| camera_shifts(5, 2, i, &names, 3, ShiftCameras::Wrist)[2] != (0, 0));
        assert!(moved, "the wrist cameras are never shifted");
    }

    #[test]
    fn state_noise_is_seeded_spares_the_grippers_and_has_the_asked_spread() {
        let a = state_noise(4, 2, 11, 0.3);
        assert_eq!(a, state_noise(4, 2, 11, 0.3));
        assert_ne!(a, state_noise(4, 3, 11, 0.3));
        assert_ne!(a, state_noise(4, 2, 12, 0.3));
        let draws: Vec<[f32; 14]> = (0..4000).map(|i| state_noise(4, 1, i, 0.3)).collect();
        for j in 0..14 {
            let col: Vec<f64> = draws.iter().map(|d| f64::from(d[j])).collect();
            let mean = col.iter().sum::<f64>() / col.len() as f64;
            let sd = (col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / col.len() as f64).sqrt();
            if j == 6 || j == 13 {
                assert_eq!(sd, 0.0, "gripper {j} was noised");
            } else {
                assert!(mean.abs() < 0.03 && (sd - 0.3).abs() < 0.02, "joint {j}: mean {mean}, sd {sd}");
            }
        }
    }
}
