//! Where the evaluation failed (`resets.png`): per subtask, each trial's reset offset of
//! its source object's group (dx, dy from the nominal pose, world frame, cm) over the
//! scene's admissible range, a success green and a failure red. A boundary in the reset
//! space shows at a glance.

use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use record::evaluation::EvaluationReport;
use sim_twin::Scene;

use crate::plot::{register_font, write_png};

/// Side of one subtask's panel, px.
const PANEL: u32 = 300;
/// Panels per row at most.
const COLUMNS: usize = 3;

/// One subtask's panel: its source's reset group, that group's admissible x and y
/// ranges (cm) and every trial as (dx cm, dy cm, success).
pub struct Panel {
    /// Task id.
    pub task: String,
    /// Reset group of the task's source object.
    pub group: String,
    /// Admissible dx range, cm (widened to +-1 cm when the scene does not move it).
    pub x_cm: [f64; 2],
    /// Admissible dy range, cm (same).
    pub y_cm: [f64; 2],
    /// Trials: dx, dy (cm) and the outcome.
    pub trials: Vec<(f64, f64, bool)>,
}

/// The panels of `report`'s tasks whose source object is in a reset group of `scene`
/// (the task order of the report). A trial without that group's offset (not a twin
/// trial) is left out.
pub fn panels(report: &EvaluationReport, scene: &Scene) -> Vec<Panel> {
    let widen = |[lo, hi]: [f64; 2]| {
        if hi - lo < 1e-9 { [lo * 100.0 - 1.0, hi * 100.0 + 1.0] } else { [lo * 100.0, hi * 100.0] }
    };
    report
        .tasks
        .iter()
        .filter_map(|t| {
            let spec = scene.spec.tasks.iter().find(|s| s.id == t.task)?;
            let group = scene.spec.reset_groups.iter().find(|g| g.members.contains(&spec.source))?;
            let trials = report
                .trials
                .iter()
                .filter(|r| r.task == t.task)
                .filter_map(|r| r.reset.get(&group.name).map(|o| (o[0] * 100.0, o[1] * 100.0, r.success)))
                .collect();
            Some(Panel {
                task: t.task.clone(),
                group: group.name.clone(),
                x_cm: widen(group.x),
                y_cm: widen(group.y),
                trials,
            })
        })
        .collect()
}

/// Draws [`panels`] to `path` (PNG). Writes nothing and returns `false` when no task
/// has a panel.
pub fn reset_map(report: &EvaluationReport, scene: &Scene, path: &Path) -> Result<bool> {
    let panels = panels(report, scene);
    if panels.is_empty() {
        return Ok(false);
    }
    register_font();
    let cols = panels.len().min(COLUMNS);
    let rows = panels.len().div_ceil(cols);
    let size = (PANEL * cols as u32, PANEL * rows as u32 + 30);
    let mut rgb = vec![255u8; (size.0 * size.1 * 3) as usize];
    let err = |e: &dyn std::fmt::Display| anyhow!("plot: {e}");
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        let (title, body) = root.split_vertically(30);
        title
            .titled(
                &format!("{}: reset offset of the source (cm), green success, red failure", report.policy),
                ("sans-serif", 14),
            )
            .map_err(|e| err(&e))?;
        for (panel, area) in panels.iter().zip(body.split_evenly((rows, cols))) {
            let ok = panel.trials.iter().filter(|t| t.2).count();
            let mut chart = ChartBuilder::on(&area)
                .caption(format!("{} ({}): {ok} / {}", panel.task, panel.group, panel.trials.len()), ("sans-serif", 14))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(36)
                .build_cartesian_2d(panel.x_cm[0]..panel.x_cm[1], panel.y_cm[0]..panel.y_cm[1])
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .x_desc("dx, cm")
                .y_desc("dy, cm")
                .light_line_style(WHITE)
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(|e| err(&e))?;
            let colour = |success: bool| if success { RGBColor(30, 150, 60) } else { RGBColor(210, 40, 40) };
            chart
                .draw_series(panel.trials.iter().map(|&(x, y, s)| Circle::new((x, y), 4, colour(s).filled())))
                .map_err(|e| err(&e))?;
        }
        root.present().map_err(|e| err(&e))?;
    }
    write_png(path, &rgb, size)?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use record::evaluation::{Trial, summarize};

    fn trial(task: &str, k: u32, reset: &[(&str, [f64; 3])], success: bool) -> Trial {
        Trial {
            scene: "s3_household".into(),
            task: task.into(),
            trial: k,
            success,
            duration_s: 1.0,
            seed: Some(u64::from(k)),
            note: String::new(),
            source_in_target_m: None,
            reset: reset.iter().map(|(g, o)| (g.to_string(), *o)).collect(),
            reached: None,
        }
    }

    #[test]
    fn each_subtask_shows_its_sources_group_over_the_admissible_range() {
        let scene = Scene::load("s3").unwrap();
        let trials = vec![
            trial("S3-1", 0, &[("bottle", [0.02, -0.01, 0.0]), ("can", [0.01, 0.0, 0.0])], false),
            trial("S3-1", 1, &[("bottle", [-0.01, 0.005, 0.0])], true),
            trial("S3-4", 0, &[("trash", [0.0, 0.01, 0.2])], true),
            // A robot trial has no reset: no point.
            trial("S3-4", 1, &[], false),
        ];
        let report = summarize("p", "autonomous", trials);
        let p = panels(&report, &scene);
        assert_eq!(p.len(), 2);
        assert_eq!((p[0].task.as_str(), p[0].group.as_str()), ("S3-1", "bottle"));
        // The scene file's bottle range: x +-3 cm, y +-2 cm.
        assert!((p[0].x_cm[0] + 3.0).abs() < 1e-9 && (p[0].y_cm[1] - 2.0).abs() < 1e-9);
        let close = |a: (f64, f64, bool), b: (f64, f64, bool)| {
            (a.0 - b.0).abs() < 1e-9 && (a.1 - b.1).abs() < 1e-9 && a.2 == b.2
        };
        assert!(close(p[0].trials[0], (2.0, -1.0, false)) && close(p[0].trials[1], (-1.0, 0.5, true)));
        assert_eq!((p[1].group.as_str(), p[1].trials.len()), ("trash", 1));
        let dir = tempfile::tempdir().unwrap();
        assert!(reset_map(&report, &scene, &dir.path().join("r.png")).unwrap());
        let empty = summarize("p", "autonomous", vec![trial("nope", 0, &[], true)]);
        assert!(!reset_map(&empty, &scene, &dir.path().join("none.png")).unwrap());
        assert!(!dir.path().join("none.png").exists());
    }
}
