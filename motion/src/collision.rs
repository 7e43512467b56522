//! The collision world: the table and the objects where the twin has them, and each
//! arm's link shapes (exactly the twin's colliders, in their link frames) placed by
//! forward kinematics at a configuration to test. Each arm is also an obstacle to the
//! other, where the twin has it now: a program moves one arm while the other holds its
//! pose ([`crate::sequencer::Sequencer::start_pose`]), and the twin's arms collide.

use control::Arm;
use nalgebra::Isometry3;
use rapier3d::geometry::SharedShape;
use rapier3d::math::Pose;
use rapier3d::parry::bounding_volume::{Aabb, BoundingVolume};
use rapier3d::parry::query;
use sim_twin::Twin;
use sim_twin::physics::convert::{to_isometry, to_pose};

/// A shape fixed in the world.
#[derive(Clone)]
pub struct Obstacle {
    /// `table`, the object's name, or `left_arm` / `right_arm` (an arm's links).
    pub name: String,
    /// World pose.
    pub pose: Pose,
    /// Shape.
    pub shape: SharedShape,
}

#[derive(Clone)]
struct LinkShape {
    /// Index into the forward-kinematics links (0 = base).
    link: usize,
    /// Pose in the link frame.
    local: Pose,
    shape: SharedShape,
}

/// See the module docs.
#[derive(Clone)]
pub struct CollisionWorld {
    obstacles: Vec<Obstacle>,
    /// World bounding boxes of the obstacles (same order).
    obstacle_aabbs: Vec<Aabb>,
    /// Each arm's links (base included) where the twin has them, as obstacles to the
    /// other arm, with their bounding boxes.
    arm_obstacles: [(Vec<Obstacle>, Vec<Aabb>); 2],
    arms: [Vec<LinkShape>; 2],
    model: sim_twin::model::ArmModel,
    mounts: [Isometry3<f64>; 2],
}

/// Index of the first finger among an arm's links (base 0, joints 1..=6, fingers 7 and 8).
const FIRST_FINGER_LINK: usize = 7;

/// The obstacle name of an arm's links.
fn arm_obstacle_name(arm: Arm) -> &'static str {
    match arm {
        Arm::Left => "left_arm",
        Arm::Right => "right_arm",
    }
}

fn arm_index(arm: Arm) -> usize {
    match arm {
        Arm::Left => 0,
        Arm::Right => 1,
    }
}

impl CollisionWorld {
    /// The world of `twin` as it is now (objects at their current poses).
    pub fn from_twin(twin: &Twin) -> CollisionWorld {
        let p = twin.physics();
        let mut obstacles = Vec::new();
        let mut add = |name: &str, body: rapier3d::dynamics::RigidBodyHandle| {
            for h in p.bodies[body].colliders() {
                let c = &p.colliders[*h];
                obstacles.push(Obstacle { name: name.into(), pose: *c.position(), shape: c.shared_shape().clone() });
            }
        };
        add("table", twin.table_body());
        for (i, o) in twin.scene().spec.objects.iter().enumerate() {
            add(&o.name, twin.object_body(i));
        }
        let arms = Arm::BOTH.map(|arm| {
            let bodies = twin.arm_bodies(arm);
            std::iter::once(bodies.base)
                .chain(bodies.links.iter().copied())
                .enumerate()
                .flat_map(|(link, body)| {
                    p.bodies[body].colliders().iter().map(move |h| {
                        let c = &p.colliders[*h];
                        LinkShape {
                            link,
                            local: c.position_wrt_parent().copied().unwrap_or(Pose::IDENTITY),
                            shape: c.shared_shape().clone(),
                        }
                    })
                })
                .collect::<Vec<_>>()
        });
        let arm_obstacles = Arm::BOTH.map(|arm| {
            let bodies = twin.arm_bodies(arm);
            let name = arm_obstacle_name(arm);
            let links: Vec<Obstacle> = std::iter::once(bodies.base)
                .chain(bodies.links.iter().copied())
                .flat_map(|body| p.bodies[body].colliders().iter())
                .map(|h| {
                    let c = &p.colliders[*h];
                    Obstacle { name: name.into(), pose: *c.position(), shape: c.shared_shape().clone() }
                })
                .collect();
            let boxes = links.iter().map(|o| o.shape.compute_aabb(&o.pose)).collect();
            (links, boxes)
        });
        let station = twin.station();
        let obstacle_aabbs = obstacles.iter().map(|o| o.shape.compute_aabb(&o.pose)).collect();
        CollisionWorld {
            obstacles,
            obstacle_aabbs,
            arm_obstacles,
            arms,
            model: station.model.clone(),
            mounts: [*station.mount(Arm::Left), *station.mount(Arm::Right)],
        }
    }

    /// Joint limits (lower, upper) of the arm model, rad.
    pub fn joint_ranges(&self) -> [(f64, f64); 6] {
        self.model.joint_ranges()
    }

    /// This world with object `name` moved from pose `from` to pose `to` (world; after
    /// a placement, for the motions that follow it).
    pub fn with_moved(&self, name: &str, from: &Isometry3<f64>, to: &Isometry3<f64>) -> CollisionWorld {
        let mut out = self.clone();
        let delta = to_pose(&(to * from.inverse()));
        for (o, aabb) in out.obstacles.iter_mut().zip(out.obstacle_aabbs.iter_mut()).filter(|(o, _)| o.name == name) {
            o.pose = delta * o.pose;
            *aabb = o.shape.compute_aabb(&o.pose);
        }
        out
    }

    /// This world with `arm`'s links, as an obstacle to the other arm, placed at joints
    /// `q` (rad) and gripper `opening` instead of where the twin has them: the world a
    /// correction plans in once that arm has moved out of the way
    /// (`motion::demo::DemoGenerator::plan_correction`).
    pub fn with_arm_at(&self, arm: Arm, q: &[f64; 6], opening: f64) -> CollisionWorld {
        let mut out = self.clone();
        let name = arm_obstacle_name(arm);
        let links: Vec<Obstacle> = self
            .placed(arm, q, opening)
            .into_iter()
            .map(|(pose, shape)| Obstacle { name: name.into(), pose, shape: shape.clone() })
            .collect();
        let boxes = links.iter().map(|o| o.shape.compute_aabb(&o.pose)).collect();
        out.arm_obstacles[arm_index(arm)] = (links, boxes);
        out
    }

    /// The scene's obstacles: the table and the objects.
    pub fn obstacles(&self) -> &[Obstacle] {
        &self.obstacles
    }

    /// What `arm` can hit: the scene's obstacles and the other arm's links, each with
    /// its world bounding box.
    pub fn obstacles_against(&self, arm: Arm) -> impl Iterator<Item = (&Obstacle, &Aabb)> {
        let (links, boxes) = &self.arm_obstacles[arm_index(arm.other())];
        self.obstacles.iter().zip(&self.obstacle_aabbs).chain(links.iter().zip(boxes))
    }

    /// World poses of `arm`'s link shapes at joint angles `q` (rad) and gripper `opening`.
    fn placed(&self, arm: Arm, q: &[f64; 6], opening: f64) -> Vec<(Pose, &SharedShape)> {
        let i = arm_index(arm);
        let fk = self.model.forward_kinematics(q, opening);
        self.arms[i]
            .iter()
            .filter_map(|s| {
                let link = fk.links.get(s.link)?;
                Some((to_pose(&(self.mounts[i] * link)) * s.local, &s.shape))
            })
            .collect()
    }

    /// Smallest distance, m, between `arm` at (`q`, `opening`) and every obstacle it can
    /// hit ([`Self::obstacles_against`]) whose name is not in `ignore` (an object being
    /// grasped, say); 0 when touching or penetrating. The base is left out (it stands on
    /// the table).
    pub fn clearance(&self, arm: Arm, q: &[f64; 6], opening: f64, ignore: &[&str]) -> f64 {
        let mut best = f64::INFINITY;
        let links = self.placed(arm, q, opening);
        let base_shapes = self.arms[arm_index(arm)].iter().filter(|s| s.link == 0).count();
        for (pose, shape) in links.iter().skip(base_shapes) {
            for (o, _) in self.obstacles_against(arm).filter(|(o, _)| !ignore.contains(&o.name.as_str())) {
                if let Ok(d) = query::distance(pose, shape.as_ref(), &o.pose, o.shape.as_ref()) {
                    best = best.min(d.distance as f64);
                }
            }
        }
        best.max(0.0)
    }

    /// The obstacle nearest to `arm` at (`q`, `opening`) among those it can hit and
    /// `ignore` does not name (base left out), with its distance, m (0 when touching):
    /// what a rejection names when a motion touches the scene.
    pub fn nearest_obstacle(&self, arm: Arm, q: &[f64; 6], opening: f64, ignore: &[&str]) -> Option<(&str, f64)> {
        let links = self.placed(arm, q, opening);
        let base_shapes = self.arms[arm_index(arm)].iter().filter(|s| s.link == 0).count();
        let mut best: Option<(&str, f64)> = None;
        for (pose, shape) in links.iter().skip(base_shapes) {
            for (o, _) in self.obstacles_against(arm).filter(|(o, _)| !ignore.contains(&o.name.as_str())) {
                if let Ok(d) = query::distance(pose, shape.as_ref(), &o.pose, o.shape.as_ref()) {
                    let d = (d.distance as f64).max(0.0);
                    if best.is_none_or(|(_, b)| d < b) {
                        best = Some((o.name.as_str(), d));
                    }
                }
            }
        }
        best
    }

    /// Smallest distance, m, between `arm` at (`q`, `opening`), base left out, and
    /// obstacle `name` (0 when touching; infinite when there is no such obstacle).
    pub fn clearance_to(&self, arm: Arm, q: &[f64; 6], opening: f64, name: &str) -> f64 {
        let links = self.placed(arm, q, opening);
        let base_shapes = self.arms[arm_index(arm)].iter().filter(|s| s.link == 0).count();
        let mut best = f64::INFINITY;
        for (pose, shape) in links.iter().skip(base_shapes) {
            for o in self.obstacles.iter().filter(|o| o.name == name) {
                if let Ok(d) = query::distance(pose, shape.as_ref(), &o.pose, o.shape.as_ref()) {
                    best = best.min(d.distance as f64);
                }
            }
        }
        best.max(0.0)
    }

    /// Smallest distance, m, between `arm`'s links short of its fingers (wrist and palm,
    /// the base left out) at (`q`, `opening`) and obstacle `name`; infinite when there is
    /// no such obstacle. At a grasp the part may touch the pads, never the palm: a palm
    /// that meets it on the way in tips it over before the fingers close.
    pub fn palm_clearance(&self, arm: Arm, q: &[f64; 6], opening: f64, name: &str) -> f64 {
        let i = arm_index(arm);
        let fk = self.model.forward_kinematics(q, opening);
        let mut best = f64::INFINITY;
        for s in self.arms[i].iter().filter(|s| s.link > 0 && s.link < FIRST_FINGER_LINK) {
            let Some(link) = fk.links.get(s.link) else { continue };
            let pose = to_pose(&(self.mounts[i] * link)) * s.local;
            for o in self.obstacles.iter().filter(|o| o.name == name) {
                if let Ok(d) = query::distance(&pose, s.shape.as_ref(), &o.pose, o.shape.as_ref()) {
                    best = best.min(d.distance as f64);
                }
            }
        }
        best.max(0.0)
    }

    /// True when `arm` at (`q`, `opening`) keeps more than `margin` m from every obstacle
    /// it can hit that is not in `ignore` (base left out). The same verdict as `clearance(..) > margin`,
    /// faster: pairs whose bounding boxes are farther apart than the margin are skipped.
    pub fn is_free(&self, arm: Arm, q: &[f64; 6], opening: f64, ignore: &[&str], margin: f64) -> bool {
        let links = self.placed(arm, q, opening);
        let base_shapes = self.arms[arm_index(arm)].iter().filter(|s| s.link == 0).count();
        let m = margin as f32;
        for (pose, shape) in links.iter().skip(base_shapes) {
            let link_box = shape.compute_aabb(pose).loosened(m);
            for (o, obstacle_box) in self.obstacles_against(arm) {
                if ignore.contains(&o.name.as_str()) || !link_box.intersects(obstacle_box) {
                    continue;
                }
                match query::distance(pose, shape.as_ref(), &o.pose, o.shape.as_ref()) {
                    Ok(d) if d.distance > m => {}
                    _ => return false,
                }
            }
        }
        true
    }

    /// True when the straight joint-space segment `from` -> `to` is free by
    /// [`CollisionWorld::is_free`], checked every `max_step` rad of the largest joint
    /// change (endpoints included).
    #[allow(clippy::too_many_arguments)]
    pub fn segment_free(
        &self,
        arm: Arm,
        from: &[f64; 6],
        to: &[f64; 6],
        opening: f64,
        ignore: &[&str],
        margin: f64,
        max_step: f64,
    ) -> bool {
        segment_samples(from, to, max_step).all(|q| self.is_free(arm, &q, opening, ignore, margin))
    }

    /// Smallest clearance along the straight joint-space segment `from` -> `to`, checked
    /// every `max_step` rad of the largest joint change (endpoints included).
    pub fn segment_clearance(
        &self,
        arm: Arm,
        from: &[f64; 6],
        to: &[f64; 6],
        opening: f64,
        ignore: &[&str],
        max_step: f64,
    ) -> f64 {
        segment_samples(from, to, max_step)
            .map(|q| self.clearance(arm, &q, opening, ignore))
            .fold(f64::INFINITY, f64::min)
    }

    /// World poses of `arm`'s links at `q` (base first), as the twin would place them.
    pub fn link_poses(&self, arm: Arm, q: &[f64; 6], opening: f64) -> Vec<Isometry3<f64>> {
        let i = arm_index(arm);
        self.model.forward_kinematics(q, opening).links.iter().map(|l| self.mounts[i] * l).collect()
    }
}

/// Configurations along the joint-space line `from` -> `to`, both ends included, at
/// most `max_step` rad apart in any joint.
fn segment_samples(from: &[f64; 6], to: &[f64; 6], max_step: f64) -> impl Iterator<Item = [f64; 6]> {
    let (from, to) = (*from, *to);
    let span = from.iter().zip(&to).map(|(a, b)| (b - a).abs()).fold(0.0, f64::max);
    let n = ((span / max_step.max(1e-4)).ceil() as usize).max(1);
    (0..=n).map(move |k| {
        let s = k as f64 / n as f64;
        std::array::from_fn(|j| from[j] + s * (to[j] - from[j]))
    })
}

/// Pose conversion for callers that hold nalgebra poses.
pub fn isometry(p: &Pose) -> Isometry3<f64> {
    to_isometry(p)
}
