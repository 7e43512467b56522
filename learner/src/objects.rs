//! What the object bottleneck learns and reads besides the images: training-only object
//! labels, made from a twin dataset's privileged pose column, and the tools' positions
//! from the arms' own forward kinematics.
//!
//! The labels exist only while training (the object head's loss, and the
//! `--oracle-objects` upper-bound diagnostic of `rsi::eval`); a policy asked on the
//! robot or through the bridge sees only its images, the joint state, the instruction
//! and the advantage condition, and predicts the poses itself.

use std::collections::BTreeMap;

use control::{Arm, JointVector};
use record::OBJECT_POSE_LEN;
use sim_twin::model::ArmKind;
use sim_twin::scene::ShapeSpec;
use sim_twin::{Scene, Station};

/// Values of one sample's object label, all in the table frame (the twin's world frame,
/// z = 0 on the tabletop): the task's source x, y (m), cos and sin of twice its yaw
/// (yaw modulo 180°; 0 weight for round objects), the same four for the target, and
/// +1 while the source still stands where it started, -1 once it has been moved. The
/// source's four weigh nothing once it has been moved: the reach needs where it was
/// put, and a carried object's place is the hand's (which the state says); so the
/// labels' spread, and the head's precision, is the reset range's.
pub const OBJECT_LABELS: usize = 9;

/// One sample's label and the weight of each of its values ([`frame_label`]).
pub type ObjectLabel = ([f32; OBJECT_LABELS], [f32; OBJECT_LABELS]);

/// Tool-point positions (x, y, z in m, table frame) of the left then the right arm.
pub const TOOL_INPUTS: usize = 6;

/// A source more than this far (m, horizontally) from where it started has been moved.
pub const MOVED_M: f32 = 0.01;

/// A source tilted more than this (cos of the angle between its z axis and up) no longer stands.
const STANDING_COS: f32 = 0.94;

/// Which of a dataset's privileged objects a task moves and places, and whether their
/// yaw can be seen (round objects look alike at every yaw).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskObjects {
    /// Index of the source in the dataset's privileged objects.
    pub source: usize,
    /// Index of the target.
    pub target: usize,
    /// The source's yaw is visible.
    pub source_yaw: bool,
    /// The target's yaw is visible.
    pub target_yaw: bool,
}

/// Finds each episode's [`TaskObjects`] from its scene (by id, as the twin records it,
/// each scene loaded once) and instruction.
#[derive(Default)]
pub struct TaskObjectResolver {
    cache: BTreeMap<String, Option<Scene>>,
}

impl TaskObjectResolver {
    /// The task objects of an episode of `scene` with instruction `task`, as indices
    /// into `objects` (the dataset's privileged objects); `None` when the scene cannot
    /// be loaded by its id (a scene file elsewhere), the instruction is none of its
    /// tasks, or the dataset lacks either object: that episode then trains without labels.
    pub fn resolve(&mut self, scene: &str, task: &str, objects: &[String]) -> Option<TaskObjects> {
        let found = self.cache.entry(scene.to_string()).or_insert_with(|| Scene::load(scene).ok());
        TaskObjects::find(found.as_ref()?, task, objects)
    }
}

impl TaskObjects {
    /// The objects of `scene`'s task with instruction `task`, as indices into `objects`
    /// (the privileged objects, in the order a dataset or the twin lists them).
    pub fn find(scene: &Scene, task: &str, objects: &[String]) -> Option<TaskObjects> {
        let spec = scene.spec.tasks.iter().find(|t| t.instruction == task)?;
        let yaw_visible = |name: &str| {
            scene.spec.objects.iter().find(|o| o.name == name).is_some_and(|o| {
                !matches!(o.shape, ShapeSpec::Cylinder { .. } | ShapeSpec::Sphere { .. } | ShapeSpec::Cup { .. })
            })
        };
        Some(TaskObjects {
            source: objects.iter().position(|o| *o == spec.source)?,
            target: objects.iter().position(|o| *o == spec.target)?,
            source_yaw: yaw_visible(&spec.source),
            target_yaw: yaw_visible(&spec.target),
        })
    }
}

/// One frame's label and per-value weight (0 where a value says nothing), from its
/// privileged poses `poses` and the episode's first frame's `start`.
pub fn frame_label(poses: &[f32], start: &[f32], task: &TaskObjects) -> ([f32; OBJECT_LABELS], [f32; OBJECT_LABELS]) {
    let pose = |all: &[f32], i: usize| -> [f32; OBJECT_POSE_LEN] {
        let mut p = [0.0; OBJECT_POSE_LEN];
        p.copy_from_slice(&all[i * OBJECT_POSE_LEN..(i + 1) * OBJECT_POSE_LEN]);
        p
    };
    let (source, target, source_start) = (pose(poses, task.source), pose(poses, task.target), pose(start, task.source));
    let doubled_yaw = |p: &[f32; OBJECT_POSE_LEN]| {
        let [_, _, _, w, x, y, z] = *p;
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        ((2.0 * yaw).cos(), (2.0 * yaw).sin())
    };
    let [_, _, _, _, qx, qy, _] = source;
    let upright = 1.0 - 2.0 * (qx * qx + qy * qy);
    let moved = (source[0] - source_start[0]).hypot(source[1] - source_start[1]);
    let standing = upright > STANDING_COS && moved < MOVED_M;
    let (sc, ss) = doubled_yaw(&source);
    let (tc, ts) = doubled_yaw(&target);
    let label = [source[0], source[1], sc, ss, target[0], target[1], tc, ts, if standing { 1.0 } else { -1.0 }];
    let (sy, ty) = (f32::from(u8::from(task.source_yaw)), f32::from(u8::from(task.target_yaw)));
    let s = f32::from(u8::from(standing));
    (label, [s, s, s * sy, s * sy, 1.0, 1.0, ty, ty, 1.0])
}

/// The tools' positions from the joint state: the station's forward kinematics.
pub struct ToolKinematics {
    station: Station,
}

impl ToolKinematics {
    /// The kinematics of a station of `arm` arms (its mounts and its URDF model).
    pub fn new(arm: ArmKind) -> anyhow::Result<ToolKinematics> {
        Ok(ToolKinematics { station: Station::new(arm)? })
    }

    /// Tool points of the left then the right arm for joint state `state` (ALOHA order,
    /// rad; grippers 0..1), m, table frame.
    pub fn tools(&self, state: &[f32]) -> [f32; TOOL_INPUTS] {
        let mut v = [0.0f64; control::DOF];
        for (o, s) in v.iter_mut().zip(state) {
            *o = f64::from(*s);
        }
        let joints = JointVector(v);
        let mut out = [0.0; TOOL_INPUTS];
        for (k, arm) in [Arm::Left, Arm::Right].into_iter().enumerate() {
            let q = Station::arm_joints(&joints, arm);
            let opening = joints.arm(arm)[6];
            let tcp = self.station.mount(arm) * self.station.model.forward_kinematics(&q, opening).tcp;
            let p = tcp.translation.vector;
            out[3 * k..3 * k + 3].copy_from_slice(&[p.x as f32, p.y as f32, p.z as f32]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f32, y: f32, yaw: f32) -> [f32; OBJECT_POSE_LEN] {
        [x, y, 0.0, (yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]
    }

    #[test]
    fn labels_hold_the_tasks_two_objects_and_whether_the_source_was_moved() {
        let task = TaskObjects { source: 2, target: 0, source_yaw: false, target_yaw: true };
        let start = [pose(0.5, 0.1, 0.3), pose(0.0, 0.0, 0.0), pose(0.4, -0.1, 1.0)].concat();
        let (label, weight) = frame_label(&start, &start, &task);
        let near = |a: f32, b: f32| (a - b).abs() < 1e-5;
        assert!(near(label[0], 0.4) && near(label[1], -0.1), "{label:?}");
        assert!(near(label[4], 0.5) && near(label[5], 0.1), "{label:?}");
        assert!(near(label[6], 0.6f32.cos()) && near(label[7], 0.6f32.sin()), "{label:?}");
        assert_eq!(label[8], 1.0);
        assert_eq!(weight, [1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        // Carried 2 cm: moved, and its place no longer counts.
        let later = [pose(0.5, 0.1, 0.3), pose(0.0, 0.0, 0.0), pose(0.42, -0.1, 1.0)].concat();
        let (label, weight) = frame_label(&later, &start, &task);
        assert_eq!(label[8], -1.0);
        assert_eq!(weight, [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn tools_sit_where_the_station_mounts_the_arms() {
        let tools = ToolKinematics::new(ArmKind::Piper).unwrap();
        let station = Station::new(ArmKind::Piper).unwrap();
        let home: Vec<f32> = station.home.0.iter().map(|v| *v as f32).collect();
        let p = tools.tools(&home);
        // The same arm at the same joints, mounted 2 x ARM_SPACING_Y apart along y (left at +y).
        let spacing = 2.0 * sim_twin::station::ARM_SPACING_Y as f32;
        assert!(
            (p[0] - p[3]).abs() < 1e-6 && (p[1] - p[4] - spacing).abs() < 1e-6 && (p[2] - p[5]).abs() < 1e-6,
            "{p:?}"
        );
        // In front of the mounts and above the table.
        assert!(p[0] > 0.05 && p[2] > 0.05, "{p:?}");
    }
}
