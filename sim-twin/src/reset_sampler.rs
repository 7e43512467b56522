//! Seeded reset sampling: one planar transform per reset group, inside its admissible ranges.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TwinError};
use crate::physics::objects::object_pose;
use crate::scene::Scene;

/// Admissible offsets of one reset group: x, y (m) and yaw about the group's centre (rad).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResetRange {
    /// x offset range, m.
    pub x: [f64; 2],
    /// y offset range, m.
    pub y: [f64; 2],
    /// yaw range, rad.
    pub yaw: [f64; 2],
}

/// The offsets drawn for one group.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupOffset {
    /// x offset, m.
    pub dx: f64,
    /// y offset, m.
    pub dy: f64,
    /// yaw, rad.
    pub dyaw: f64,
}

/// The result of one reset draw: what was drawn, and every object's nominal-to-reset pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResetSample {
    /// The seed.
    pub seed: u64,
    /// Offsets per group name.
    pub groups: BTreeMap<String, GroupOffset>,
}

impl ResetSample {
    /// The offsets as `[dx m, dy m, dyaw rad]` per group name (how records store them).
    pub fn offsets(&self) -> BTreeMap<String, [f64; 3]> {
        self.groups.iter().map(|(g, o)| (g.clone(), [o.dx, o.dy, o.dyaw])).collect()
    }
}

/// The seed of attempt `k` of task `task` in a collection seeded `seed` (SplitMix64 of
/// the three, so neighbouring attempts get unrelated resets).
pub fn attempt_seed(seed: u64, task: &str, k: u64) -> u64 {
    let mut h = seed ^ 0x9e37_79b9_7f4a_7c15;
    for b in task.bytes() {
        h = h.rotate_left(5) ^ u64::from(b);
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    let mut z = h.wrapping_add(k.wrapping_mul(0x9e37_79b9_7f4a_7c15));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Salt of the evaluation seed stream: collection draws `attempt_seed(seed, task, k)`,
/// evaluation `attempt_seed(seed ^ EVAL_SALT, task, k)`, so the two never share resets
/// for the same seed (a collision of two 64-bit hashes aside).
pub const EVAL_SALT: u64 = 0x45_56_41_4c_u64 << 32;

/// The reset seed of evaluation trial `k` of `task` (`embodirsi eval --seed`, and the
/// emulator's evaluation sessions).
pub fn eval_seed(seed: u64, task: &str, k: u64) -> u64 {
    attempt_seed(seed ^ EVAL_SALT, task, k)
}

fn uniform(rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]) -> f64 {
    // 53 random bits to [0, 1): the same numbers on every platform.
    let u = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    lo + (hi - lo) * u
}

/// Draws one offset per group, in scene order. `restricted` narrows named groups
/// (the adaptive collector's revised ranges); each must lie inside the scene's range.
pub fn sample(scene: &Scene, seed: u64, restricted: &BTreeMap<String, ResetRange>) -> Result<ResetSample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut groups = BTreeMap::new();
    for name in restricted.keys() {
        if !scene.spec.reset_groups.iter().any(|g| &g.name == name) {
            let known: Vec<&str> = scene.spec.reset_groups.iter().map(|g| g.name.as_str()).collect();
            return Err(TwinError::unknown("reset group", name, &known));
        }
    }
    for g in &scene.spec.reset_groups {
        let full = ResetRange { x: g.x, y: g.y, yaw: g.yaw };
        let range = match restricted.get(&g.name) {
            Some(r) => {
                let inside = |[a, b]: [f64; 2], [lo, hi]: [f64; 2]| a <= b && a >= lo && b <= hi;
                if !(inside(r.x, full.x) && inside(r.y, full.y) && inside(r.yaw, full.yaw)) {
                    return Err(TwinError::invalid(
                        &scene.path,
                        format!("reset_groups.{}", g.name),
                        format!("restricted range {r:?} must lie inside the admissible {full:?}"),
                    ));
                }
                *r
            }
            None => full,
        };
        let offset = GroupOffset {
            dx: uniform(&mut rng, range.x),
            dy: uniform(&mut rng, range.y),
            dyaw: uniform(&mut rng, range.yaw),
        };
        groups.insert(g.name.clone(), offset);
    }
    Ok(ResetSample { seed, groups })
}

impl ResetSample {
    /// World pose of every object after the reset (bottom-face centre), in scene order.
    /// Members of a group turn about the group's centre, then shift, as one rigid body.
    pub fn object_poses(&self, scene: &Scene) -> Vec<Isometry3<f64>> {
        let mut poses: Vec<Isometry3<f64>> = scene.spec.objects.iter().map(|o| object_pose(&o.pose)).collect();
        for g in &scene.spec.reset_groups {
            let Some(off) = self.groups.get(&g.name) else { continue };
            let idx: Vec<usize> = g.members.iter().filter_map(|m| scene.object_index(m)).collect();
            let center = idx.iter().map(|i| poses[*i].translation.vector).sum::<Vector3<f64>>() / idx.len() as f64;
            let center = Vector3::new(center.x, center.y, 0.0);
            let about = Translation3::from(center);
            let transform = Translation3::new(off.dx, off.dy, 0.0)
                * about
                * UnitQuaternion::from_euler_angles(0.0, 0.0, off.dyaw)
                * about.inverse();
            for i in idx {
                poses[i] = transform * poses[i];
            }
        }
        poses
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_seeded_and_inside_the_ranges() {
        let scene = Scene::load("s1").unwrap();
        let a = sample(&scene, 7, &BTreeMap::new()).unwrap();
        assert_eq!(a, sample(&scene, 7, &BTreeMap::new()).unwrap());
        assert_ne!(a, sample(&scene, 8, &BTreeMap::new()).unwrap());
        for g in &scene.spec.reset_groups {
            let o = a.groups[&g.name];
            assert!(o.dx >= g.x[0] && o.dx <= g.x[1] && o.dy >= g.y[0] && o.dy <= g.y[1]);
        }
    }

    #[test]
    fn group_members_share_one_transform() {
        let scene = Scene::load("s1").unwrap();
        let s = sample(&scene, 3, &BTreeMap::new()).unwrap();
        let poses = s.object_poses(&scene);
        let (a, b) = (scene.object_index("black_pen").unwrap(), scene.object_index("red_pen").unwrap());
        let nominal = |i: usize| object_pose(&scene.spec.objects[i].pose);
        // The pens keep their relative pose.
        let before = nominal(a).inverse() * nominal(b);
        let after = poses[a].inverse() * poses[b];
        assert!((before.translation.vector - after.translation.vector).norm() < 1e-12);
    }

    #[test]
    fn restricted_ranges_must_lie_inside() {
        let scene = Scene::load("s2").unwrap();
        let mut r = BTreeMap::new();
        r.insert("bowl".to_string(), ResetRange { x: [0.0, 0.01], y: [0.0, 0.0], yaw: [0.0, 0.0] });
        let s = sample(&scene, 1, &r).unwrap();
        assert!(s.groups["bowl"].dx >= 0.0 && s.groups["bowl"].dy == 0.0);
        r.insert("bowl".to_string(), ResetRange { x: [0.0, 0.5], y: [0.0, 0.0], yaw: [0.0, 0.0] });
        assert!(sample(&scene, 1, &r).is_err());
        let mut unknown = BTreeMap::new();
        unknown.insert("sink".to_string(), ResetRange { x: [0.0, 0.0], y: [0.0, 0.0], yaw: [0.0, 0.0] });
        assert!(sample(&scene, 1, &unknown).unwrap_err().to_string().contains("sink"));
    }
}
