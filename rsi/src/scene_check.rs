//! `embodirsi scene check`: a scene a lab wrote, checked without reading code. The scene
//! compiles (a bad field is an error naming it, before this runs); each subtask's stored
//! program is made and a few demonstration attempts run from the scene's own resets,
//! through the same validators as `collect` (planning: reach and grasp; mesh: the carried
//! object's sweep; view; motion: limits and clearance; exec: the twin's run and its
//! success check), and each camera's view of the scene as placed is written as a PNG.
//! A subtask no attempt of which is accepted is reported with why.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{Context, Result};
use motion::demo::DemoGenerator;
use serde::Serialize;
use sim_twin::{Scene, Station};

/// How to check.
#[derive(Clone, Debug)]
pub struct CheckOptions {
    /// Attempts per subtask (each from its own reset of the scene's ranges).
    pub attempts: usize,
    /// Seed of the resets (attempt k gets the reset `collect --seed` would give it).
    pub seed: u64,
    /// Side of the rendered camera images, px.
    pub image_size: usize,
    /// Folder for the camera PNGs (none: no renders).
    pub out: Option<PathBuf>,
    /// Worker threads.
    pub threads: usize,
}

/// One subtask's verdict.
#[derive(Clone, Debug, Serialize)]
pub struct SubtaskCheck {
    /// Task id.
    pub task: String,
    /// Its instruction.
    pub instruction: String,
    /// Why the stored program (the one every attempt starts from) could not be made,
    /// if it could not (attempts then plan afresh).
    pub stored_program: Option<String>,
    /// Attempts run.
    pub attempts: usize,
    /// Attempts accepted.
    pub accepted: usize,
    /// Rejections per validator.
    pub rejected_by: BTreeMap<String, usize>,
    /// The first rejection: validator and what it saw.
    pub first_rejection: Option<String>,
}

impl SubtaskCheck {
    /// True when some attempt was accepted.
    pub fn ok(&self) -> bool {
        self.accepted > 0
    }
}

/// What `scene check` found.
#[derive(Clone, Debug, Serialize)]
pub struct SceneCheck {
    /// Scene name.
    pub scene: String,
    /// Objects in it.
    pub objects: usize,
    /// Per subtask, in the scene's order.
    pub subtasks: Vec<SubtaskCheck>,
    /// The camera PNGs written.
    pub renders: Vec<PathBuf>,
}

impl SceneCheck {
    /// True when every subtask made a demonstration.
    pub fn ok(&self) -> bool {
        self.subtasks.iter().all(SubtaskCheck::ok)
    }

    /// The report as a table, then the verdict.
    pub fn table(&self) -> String {
        let mut out = format!("scene {} ({} objects, {} subtasks)\n", self.scene, self.objects, self.subtasks.len());
        out += &format!("{:<8}{:>10}  {:<8} why\n", "task", "accepted", "verdict");
        for s in &self.subtasks {
            let verdict = if s.ok() { "ok" } else { "FAILS" };
            let why = match (&s.first_rejection, &s.stored_program) {
                (Some(r), _) if !s.ok() => r.clone(),
                (_, Some(p)) => format!("stored program: {p} (attempts planned afresh)"),
                (Some(r), None) => format!("some rejected; first: {r}"),
                (None, None) => "-".into(),
            };
            out += &format!("{:<8}{:>10}  {verdict:<8} {why}\n", s.task, format!("{}/{}", s.accepted, s.attempts));
        }
        for r in &self.renders {
            out += &format!("camera view: {}\n", r.display());
        }
        let failing: Vec<&str> = self.subtasks.iter().filter(|s| !s.ok()).map(|s| s.task.as_str()).collect();
        out += &match failing.is_empty() {
            true => "every subtask makes demonstrations\n".to_string(),
            false => {
                format!("{} of {} subtasks make none: {}\n", failing.len(), self.subtasks.len(), failing.join(", "))
            }
        };
        out
    }
}

/// Checks `scene` on `station` (see the module docs).
pub fn check(scene: Scene, station: Station, options: &CheckOptions) -> Result<SceneCheck> {
    check_with(scene, station, options, &|| {})
}

/// [`check`], calling `on_attempt` after each attempt (of `attempts` per subtask).
pub fn check_with(
    scene: Scene,
    station: Station,
    options: &CheckOptions,
    on_attempt: &(dyn Fn() + Sync),
) -> Result<SceneCheck> {
    let name = scene.spec.name.clone();
    let objects = scene.spec.objects.len();
    let settings = control::LoopConfig::default().validate().context("loop configuration")?;
    let renders = match &options.out {
        Some(dir) => crate::scene_setup::capture(&scene, &station, options.image_size, dir)?
            .cameras
            .into_iter()
            .map(|c| dir.join(c.file))
            .collect(),
        None => Vec::new(),
    };
    let numbers: Vec<u64> = (0..options.attempts.max(1) as u64).collect();
    let mut subtasks = Vec::new();
    for spec in &scene.spec.tasks {
        // Each subtask compiles on its own (the scene with only it), so that one that
        // cannot (no arm reaches it) is its own row, not the end of the check.
        let mut alone = scene.clone();
        alone.spec.tasks.retain(|t| t.id == spec.id);
        let generator = match DemoGenerator::new(alone, station.clone(), settings.clone()) {
            Ok(g) => g,
            Err(e) => {
                subtasks.push(SubtaskCheck {
                    task: spec.id.clone(),
                    instruction: spec.instruction.clone(),
                    stored_program: None,
                    attempts: 0,
                    accepted: 0,
                    rejected_by: [("compile".to_string(), 1)].into_iter().collect(),
                    first_rejection: Some(format!("compile: {e}")),
                });
                continue;
            }
        };
        let index = generator.task_index(&spec.id)?;
        let task = &generator.tasks()[index];
        let ranges = |_: u64| BTreeMap::new();
        let batch = crate::collect::attempts::run(
            &generator,
            index,
            options.seed,
            &numbers,
            &ranges,
            options.threads,
            &|_| on_attempt(),
        )?;
        let mut check = SubtaskCheck {
            task: task.id.clone(),
            instruction: task.instruction.clone(),
            stored_program: generator.program(index).as_ref().err().map(|e| e.to_string()),
            attempts: batch.len(),
            accepted: 0,
            rejected_by: BTreeMap::new(),
            first_rejection: None,
        };
        for t in &batch {
            match &t.attempt.outcome {
                Ok(_) => check.accepted += 1,
                Err(r) => {
                    *check.rejected_by.entry(r.validator.as_str().to_string()).or_default() += 1;
                    check.first_rejection.get_or_insert_with(|| format!("{}: {}", r.validator.as_str(), r.detail));
                }
            }
        }
        subtasks.push(check);
    }
    Ok(SceneCheck { scene: name, objects, subtasks, renders })
}
