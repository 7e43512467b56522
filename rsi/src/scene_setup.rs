//! The scene's preparation before any demonstration, as the paper's skills `config`,
//! `grasp` and `capture` (appendix "Supervisor scheduling and output validation"): the
//! task and reset-group configuration as the planner compiles it (which arm does each
//! subtask), the grasp candidates of each subtask's source object screened for quality,
//! reach and clearance on the scene as placed, and each camera's view with its settings.
//! `collect` recomputes the same from the same code, so these records are what a person
//! or an agent inspects, and the gate the supervisor holds the demonstrations behind.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use control::LoopSettings;
use motion::collision::CollisionWorld;
use motion::demo::DemoGenerator;
use motion::grasps::{self, GraspKind};
use motion::tasks::CompiledTask;
use serde::{Deserialize, Serialize};
use sim_twin::render::{Camera, CameraMount, Renderer};
use sim_twin::scene::spec::Relation;
use sim_twin::{Scene, Station, Twin};

/// One subtask as the planner compiles it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskConfig {
    /// Task id (`S3-2`).
    pub task: String,
    /// Its instruction.
    pub instruction: String,
    /// The object moved.
    pub source: String,
    /// The goal's anchor.
    pub target: String,
    /// The goal relation.
    pub relation: Relation,
    /// The arm of the subtask's stored program, which every demonstration starts from:
    /// the planner's pick, or the other arm when that one misses the place on the
    /// nominal scene. A reset's repair may still take the other arm or another grasp.
    pub arm: control::Arm,
}

/// One reset group: the objects that move together and their ranges about the
/// nominal placement (world frame).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResetGroupConfig {
    /// Group name.
    pub name: String,
    /// Its objects.
    pub members: Vec<String>,
    /// x offset range, m.
    pub x: [f64; 2],
    /// y offset range, m.
    pub y: [f64; 2],
    /// Yaw range about the group's centre, rad.
    pub yaw: [f64; 2],
}

/// The `config` skill's record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneConfig {
    /// Scene name.
    pub scene: String,
    /// Per subtask, in the scene's order.
    pub tasks: Vec<TaskConfig>,
    /// Every reset group.
    pub reset_groups: Vec<ResetGroupConfig>,
}

/// The subtasks as `collect` makes them, each with the arm of its stored program.
fn stored_tasks(scene: &Scene, station: &Station, settings: &LoopSettings) -> Result<Vec<CompiledTask>> {
    Ok(DemoGenerator::new(scene.clone(), station.clone(), settings.clone())?.tasks().to_vec())
}

/// The task and reset-group configuration of `scene` on `station` with the loop's
/// `settings`; an error naming the subtask or object when a subtask does not compile.
pub fn config(scene: &Scene, station: &Station, settings: &LoopSettings) -> Result<SceneConfig> {
    let objects = &scene.spec.objects;
    let tasks = stored_tasks(scene, station, settings)?
        .into_iter()
        .map(|t| TaskConfig {
            task: t.id,
            instruction: t.instruction,
            source: objects[t.source].name.clone(),
            target: objects[t.target].name.clone(),
            relation: t.relation,
            arm: t.arm,
        })
        .collect();
    let reset_groups = scene
        .spec
        .reset_groups
        .iter()
        .map(|g| ResetGroupConfig { name: g.name.clone(), members: g.members.clone(), x: g.x, y: g.y, yaw: g.yaw })
        .collect();
    Ok(SceneConfig { scene: scene.spec.name.clone(), tasks, reset_groups })
}

/// One screened grasp that passed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspRecord {
    /// Top-down, side or rim.
    pub kind: String,
    /// Score in (0, 1].
    pub quality: f64,
    /// Width the jaws close on, m.
    pub span_m: f64,
    /// Tool point in the object's frame (bottom-face centre), m.
    pub tcp_in_object_m: [f64; 3],
}

/// One subtask's grasps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskGrasps {
    /// Task id.
    pub task: String,
    /// The object grasped.
    pub source: String,
    /// The arm screened for.
    pub arm: control::Arm,
    /// Candidates generated for the object's shape.
    pub candidates: usize,
    /// The best that passed, best first (at most [`MAX_GRASPS`]).
    pub passed: Vec<GraspRecord>,
    /// Candidates screened out before the last one kept (all of them when fewer than
    /// [`MAX_GRASPS`] pass), per reason (`unreachable`, `collides`, `pads_below_table`).
    pub rejected: BTreeMap<String, usize>,
}

/// The `grasp` skill's record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneGrasps {
    /// Scene name.
    pub scene: String,
    /// Per subtask, in the scene's order.
    pub tasks: Vec<TaskGrasps>,
}

impl SceneGrasps {
    /// The subtasks no grasp of which passed.
    pub fn graspless(&self) -> Vec<&str> {
        self.tasks.iter().filter(|t| t.passed.is_empty()).map(|t| t.task.as_str()).collect()
    }
}

/// Grasps kept per subtask in the record.
pub const MAX_GRASPS: usize = 12;

/// The screened grasps of each subtask's source object on `scene` as placed, for the arm
/// of its stored program, with the planning model `collect` uses.
pub fn grasps(scene: &Scene, station: &Station, settings: &LoopSettings) -> Result<SceneGrasps> {
    let nominal = nominal_twin(scene, station)?;
    let model = motion::authoring::planning_model(&station.model, &settings.limits);
    let world = CollisionWorld::from_twin(&nominal);
    // Where `collect`'s programs screen from (motion::authoring).
    let near = [0.0, 1.5, -1.5, 0.0, 0.8, 0.0];
    let mut tasks = Vec::new();
    for t in stored_tasks(scene, station, settings)? {
        let object = &scene.spec.objects[t.source];
        let pose = nominal.object_pose(t.source);
        let candidates = grasps::candidates(&object.shape, &pose).len();
        let (passed, reasons) = grasps::screen(&nominal, &model, &world, t.arm, t.source, &near, MAX_GRASPS);
        let mut rejected = BTreeMap::new();
        for r in reasons {
            *rejected.entry(r.as_str().to_string()).or_default() += 1;
        }
        let passed = passed
            .iter()
            .map(|s| {
                let p = s.grasp.tcp_in_object.translation.vector;
                GraspRecord {
                    kind: match s.grasp.kind {
                        GraspKind::TopDown => "top_down",
                        GraspKind::Side => "side",
                        GraspKind::Rim => "rim",
                    }
                    .into(),
                    quality: s.grasp.quality,
                    span_m: s.grasp.span,
                    tcp_in_object_m: [p.x, p.y, p.z],
                }
            })
            .collect();
        tasks.push(TaskGrasps { task: t.id, source: object.name.clone(), arm: t.arm, candidates, passed, rejected });
    }
    Ok(SceneGrasps { scene: scene.spec.name.clone(), tasks })
}

/// One camera's view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraView {
    /// `cam_high`, `cam_left_wrist`, `cam_right_wrist`.
    pub camera: String,
    /// The PNG, in the capture's folder.
    pub file: PathBuf,
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Vertical field of view, rad.
    pub fov_y_rad: f32,
    /// `world` or the arm whose wrist carries it.
    pub mount: String,
}

/// The `capture` skill's record (`cameras.json` beside the PNGs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneCapture {
    /// Scene name.
    pub scene: String,
    /// Every camera of the rig.
    pub cameras: Vec<CameraView>,
}

/// The record `capture` writes beside the views.
pub const CAPTURE_FILE: &str = "cameras.json";

/// Each camera of the default rig on `scene` at its reset of seed 0, as PNGs of `size`
/// px into `dir`, and their record.
pub fn capture(scene: &Scene, station: &Station, size: usize, dir: &Path) -> Result<SceneCapture> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let twin = Twin::new(scene.clone(), station.clone(), 0)?;
    let renderer = Renderer::new(&twin);
    let mut cameras = Vec::new();
    for camera in Camera::default_rig(size, size) {
        let frame = crate::cameras::render(&twin, &renderer, &camera)?;
        let file = PathBuf::from(format!("{}.png", camera.name.as_str()));
        let path = dir.join(&file);
        frame.write_png(&path).with_context(|| format!("writing {}", path.display()))?;
        let mount = match camera.mount {
            CameraMount::World(_) => "world".to_string(),
            CameraMount::Wrist(arm, _) => format!("{arm:?}_wrist").to_lowercase(),
        };
        let (width, height, fov_y_rad) = (camera.width, camera.height, camera.fov_y);
        cameras.push(CameraView { camera: camera.name.as_str().into(), file, width, height, fov_y_rad, mount });
    }
    Ok(SceneCapture { scene: scene.spec.name.clone(), cameras })
}

/// The scene with every reset group at its nominal placement.
fn nominal_twin(scene: &Scene, station: &Station) -> Result<Twin> {
    Ok(Twin::with_ranges(scene.clone(), station.clone(), 0, &motion::demo::nominal_ranges(scene))?)
}
