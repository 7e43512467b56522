//! `embodirsi real2sim rectify|scene`.

use clap::Subcommand;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};

use super::emit;

#[derive(Subcommand, Debug)]
pub enum Real2Sim {
    /// Removes interpenetration from a manifest: Parallel Horizontal Rectification between
    /// support groups, then Adaptive Intra-group Rectification (vertical and horizontal).
    Rectify(RectifyArgs),
    /// Rectifies a manifest and writes it as a twin scene (TOML, mesh objects), ready for
    /// `embodirsi sim --scene` and `embodirsi render --scene`; with --tasks, a complete
    /// scene (its subtasks and reset groups) for `collect` and `scene check`.
    Scene(ManifestSceneArgs),
}

#[derive(clap::Args, Debug)]
pub struct ManifestSceneArgs {
    /// Reconstruction manifest (JSON; meshes relative to it).
    #[arg(long)]
    pub(crate) manifest: PathBuf,
    /// Scene file to write (TOML).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// The scene's subtasks and reset groups (TOML: `[[tasks]]` with id, instruction,
    /// source, target, relation; `[[reset_groups]]` with name, members and x / y / yaw
    /// ranges, as in a scene file), naming the manifest's objects.
    #[arg(long, value_name = "FILE")]
    pub(crate) tasks: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
pub struct RectifyArgs {
    /// Reconstruction manifest (JSON; meshes relative to it).
    #[arg(long)]
    pub(crate) manifest: PathBuf,
    /// Where to write the rectified manifest (JSON); not written when absent.
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
}

pub fn real2sim_rectify(args: &RectifyArgs) -> Result<bool> {
    let loaded = sim_twin::real2sim::LoadedManifest::load(&args.manifest)?;
    let (rectified, report) = sim_twin::real2sim::rectify(&loaded)?;
    let mut table = format!(
        "{}: {} objects in {} support groups, root `{}`, {} parallel batches\n\
         overlapping pairs: {} before, {} after\n\n{:<12}{:>12}{:>22}{:>28}\n",
        rectified.name,
        report.objects.len(),
        report.groups.len(),
        report.root,
        report.batches.len(),
        report.overlaps_before.len(),
        report.overlaps_after.len(),
        "object",
        "table dz (m)",
        "PHR dx, dy (m)",
        "AIR dx, dy, dz (m)"
    );
    for o in &report.objects {
        table += &format!(
            "{:<12}{:>12.4}{:>11.4}{:>11.4}{:>10.4}{:>9.4}{:>9.4}\n",
            o.name, o.table_dz, o.phr[0], o.phr[1], o.air[0], o.air[1], o.air[2]
        );
    }
    emit(table.trim_end());
    if let Some(out) = &args.out {
        std::fs::write(out, serde_json::to_string_pretty(&rectified)?)
            .with_context(|| format!("writing {}", out.display()))?;
    }
    emit(&serde_json::to_string(&report)?);
    Ok(report.overlaps_after.is_empty())
}

pub fn real2sim_scene(args: &ManifestSceneArgs) -> Result<bool> {
    let loaded = sim_twin::real2sim::LoadedManifest::load(&args.manifest)?;
    let (rectified, report) = sim_twin::real2sim::rectify(&loaded)?;
    if !report.overlaps_after.is_empty() {
        bail!("{}: overlaps remain after rectification: {:?}", args.manifest.display(), report.overlaps_after);
    }
    let dir = args.manifest.parent().unwrap_or(std::path::Path::new("."));
    let mut spec = sim_twin::real2sim::to_scene(&rectified, dir);
    if let Some(path) = &args.tasks {
        sim_twin::real2sim::TaskList::load(path).context("--tasks")?.apply(&mut spec);
    }
    let text = toml::to_string(&spec).context("encoding the scene")?;
    std::fs::write(&args.out, &text).with_context(|| format!("writing {}", args.out.display()))?;
    // Load it back the way `--scene` will: a scene we cannot load is not written silently.
    let scene = sim_twin::Scene::load(&args.out.display().to_string())?;
    emit(&serde_json::to_string(&serde_json::json!({
        "scene": scene.spec.name, "objects": scene.spec.objects.len(), "tasks": scene.spec.tasks.len(),
        "reset_groups": scene.spec.reset_groups.len(), "out": args.out,
        "overlaps_before": report.overlaps_before.len(), "overlaps_after": 0,
    }))?);
    Ok(true)
}
