//! Reports shaped like the paper's: task-level success per round with scene mean +- SD
//! and the scene-balanced mean (table si-tab:sim_tasks), static against adaptive at
//! matched budgets with per-task differences (table si-tab:ablation_sim_tasks), a PNG of
//! success per round per subtask with the scene mean and its SD (figure
//! fig:sim_evolution), and JSON with every number. Figures keep full precision; only the
//! display rounds half up to one decimal.

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;
use record::evaluation::{mean_sd, paired_differences, round_half_up, scene_balanced};
use serde::Serialize;

use crate::rounds::RsiReport;

fn pct(x: f64) -> String {
    format!("{:.1}", round_half_up(x, 1))
}

fn mean_sd_text(rates: &[f64]) -> String {
    match mean_sd(rates) {
        (m, Some(sd)) => format!("{} ± {}", pct(m), pct(sd)),
        (m, None) => pct(m),
    }
}

fn rates(r: &RsiReport, round: usize) -> Vec<(String, f64)> {
    r.rounds
        .get(round)
        .map(|x| x.evaluation.tasks.iter().map(|t| (t.task.clone(), t.success_percent)).collect())
        .unwrap_or_default()
}

/// Task-level success per round, one block per scene, then the scene-balanced mean.
pub fn rounds_table(reports: &[RsiReport]) -> String {
    let Some(first) = reports.first() else { return String::new() };
    let n = first.rounds.len();
    let mut out = String::from("| Task |");
    for r in &first.rounds {
        out += &format!(" R{} ({}) |", r.round, r.cumulative_per_task);
    }
    out += "\n|---|";
    out += &"---:|".repeat(n);
    out += "\n";
    let mut means = vec![Vec::new(); n];
    for rep in reports {
        out += &format!("| **{}** |{}\n", rep.scene, " |".repeat(n));
        let tasks = rates(rep, 0);
        for (i, (task, _)) in tasks.iter().enumerate() {
            out += &format!("| {task} |");
            for k in 0..n {
                out += &format!(" {} |", rates(rep, k).get(i).map_or("-".into(), |t| pct(t.1)));
            }
            out += "\n";
        }
        out += "| Mean ± SD |";
        for (k, m) in means.iter_mut().enumerate() {
            let v: Vec<f64> = rates(rep, k).iter().map(|t| t.1).collect();
            m.push(mean_sd(&v).0);
            out += &format!(" {} |", mean_sd_text(&v));
        }
        out += "\n";
    }
    out += "| **Scene-balanced mean** |";
    for m in &means {
        out += &format!(" {} |", pct(scene_balanced(m)));
    }
    out + "\n"
}

/// One scene's comparison at one budget.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    /// Scene id.
    pub scene: String,
    /// Round.
    pub round: usize,
    /// Cumulative episodes per subtask.
    pub budget: usize,
    /// Per task: (task, static %, adaptive %).
    pub tasks: Vec<(String, f64, f64)>,
    /// Scene means.
    pub static_mean: f64,
    /// Scene means.
    pub adaptive_mean: f64,
    /// Mean of the per-task differences, pp, and their sample SD.
    pub difference_mean: f64,
    /// Sample SD of the differences, pp.
    pub difference_sd: Option<f64>,
}

/// Static against adaptive per scene and budget (pairs of reports of the same scene).
pub fn comparisons(pairs: &[(RsiReport, RsiReport)]) -> Vec<Comparison> {
    let mut out = Vec::new();
    for (stat, adap) in pairs {
        for k in 1..stat.rounds.len().min(adap.rounds.len()) {
            let (s, a) = (rates(stat, k), rates(adap, k));
            let tasks: Vec<(String, f64, f64)> = s.iter().zip(&a).map(|(x, y)| (x.0.clone(), x.1, y.1)).collect();
            let sv: Vec<f64> = tasks.iter().map(|t| t.1).collect();
            let av: Vec<f64> = tasks.iter().map(|t| t.2).collect();
            let Some((_, dm, dsd)) = paired_differences(&av, &sv) else { continue };
            out.push(Comparison {
                scene: stat.scene.clone(),
                round: k,
                budget: adap.rounds[k].cumulative_per_task,
                static_mean: mean_sd(&sv).0,
                adaptive_mean: mean_sd(&av).0,
                difference_mean: dm,
                difference_sd: dsd,
                tasks,
            });
        }
    }
    out
}

/// The comparison table (paper table si-tab:ablation_sim_tasks, with a difference column).
pub fn comparison_table(pairs: &[(RsiReport, RsiReport)]) -> String {
    let cs = comparisons(pairs);
    let mut out = String::from(
        "| Scene | Budget | Static | Adaptive | Δ per task (mean ± SD, pp) |\n|---|---:|---:|---:|---:|\n",
    );
    for c in &cs {
        let s: Vec<f64> = c.tasks.iter().map(|t| t.1).collect();
        let a: Vec<f64> = c.tasks.iter().map(|t| t.2).collect();
        let d =
            c.difference_sd.map_or(pct(c.difference_mean), |sd| format!("{} ± {}", pct(c.difference_mean), pct(sd)));
        out += &format!("| {} | {} | {} | {} | {d} |\n", c.scene, c.budget, mean_sd_text(&s), mean_sd_text(&a));
    }
    let mut budgets: Vec<usize> = cs.iter().map(|c| c.budget).collect();
    budgets.dedup();
    for b in budgets {
        let at: Vec<&Comparison> = cs.iter().filter(|c| c.budget == b).collect();
        let s = scene_balanced(&at.iter().map(|c| c.static_mean).collect::<Vec<_>>());
        let a = scene_balanced(&at.iter().map(|c| c.adaptive_mean).collect::<Vec<_>>());
        out += &format!(
            "| **Scene-balanced** | {b} | {} | {} | {} |\n",
            pct(s),
            pct(a),
            format_args!("{:+.1}", round_half_up(a - s, 1))
        );
    }
    out
}

/// Success per round per subtask (thin lines) and the scene mean +- SD (thick, with
/// bars), one colour per scene, like figure fig:sim_evolution.
pub fn plot(reports: &[RsiReport], path: &Path) -> Result<()> {
    const SIZE: (u32, u32) = (760, 440);
    batch::plot::register_font();
    let mut rgb = vec![255u8; (SIZE.0 * SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, SIZE).into_drawing_area();
        let n = reports.iter().map(|r| r.rounds.len()).max().unwrap_or(1).max(1);
        let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("plot: {e}");
        let mut chart = ChartBuilder::on(&root)
            .caption("autonomous success per round (twin)", ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(-0.3f64..(n as f64 - 0.7), 0f64..100f64)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("round")
            .y_desc("success (%)")
            .x_labels(n)
            .x_label_formatter(&|x| format!("R{}", x.round() as i64))
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| err(&e))?;
        let colours = [BLUE, RED, GREEN, MAGENTA, CYAN];
        for (s, rep) in reports.iter().enumerate() {
            let colour = colours[s % colours.len()];
            let tasks = rates(rep, 0).len();
            for i in 0..tasks {
                let line: Vec<(f64, f64)> =
                    (0..rep.rounds.len()).filter_map(|k| rates(rep, k).get(i).map(|t| (k as f64, t.1))).collect();
                chart.draw_series(LineSeries::new(line, colour.mix(0.3).stroke_width(1))).map_err(|e| err(&e))?;
            }
            let stats: Vec<(f64, f64, f64)> = (0..rep.rounds.len())
                .map(|k| {
                    let v: Vec<f64> = rates(rep, k).iter().map(|t| t.1).collect();
                    let (m, sd) = mean_sd(&v);
                    (k as f64, m, sd.unwrap_or(0.0))
                })
                .collect();
            chart
                .draw_series(LineSeries::new(stats.iter().map(|p| (p.0, p.1)), colour.stroke_width(3)))
                .map_err(|e| err(&e))?
                .label(format!("{} mean ± SD", rep.scene))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(3)));
            chart
                .draw_series(stats.iter().map(|&(x, m, sd)| {
                    PathElement::new(vec![(x, (m - sd).max(0.0)), (x, (m + sd).min(100.0))], colour.stroke_width(2))
                }))
                .map_err(|e| err(&e))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    batch::plot::write_png(path, &rgb, SIZE)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rounds::{Collection, RoundResult};
    use record::evaluation::{Trial, summarize};

    fn report(scene: &str, per_round: &[&[u32]]) -> RsiReport {
        let rounds = per_round
            .iter()
            .enumerate()
            .map(|(k, succ)| {
                let trials = succ
                    .iter()
                    .enumerate()
                    .flat_map(|(j, &s)| {
                        (0..10).map(move |i| Trial {
                            scene: scene.into(),
                            task: format!("T{j}"),
                            trial: i,
                            success: i < s,
                            duration_s: 1.0,
                            seed: None,
                            note: String::new(),
                            source_in_target_m: None,
                            reset: Default::default(),
                            reached: None,
                        })
                    })
                    .collect();
                RoundResult {
                    round: k,
                    collection: Collection::Adaptive,
                    cumulative_per_task: [5, 20, 40][k],
                    checkpoint: "c".into(),
                    evaluation: summarize("p", "sim", trials),
                }
            })
            .collect();
        RsiReport { scene: scene.into(), rounds }
    }

    #[test]
    fn tables_carry_the_papers_statistics_and_the_plot_is_written() {
        let a = report("s1", &[&[2, 4], &[6, 8], &[9, 9]]);
        let t = rounds_table(std::slice::from_ref(&a));
        assert!(t.contains("| T0 | 20.0 | 60.0 | 90.0 |"), "{t}");
        // (20, 40): mean 30, SD 14.1.
        assert!(t.contains("| Mean ± SD | 30.0 ± 14.1 |"), "{t}");
        let s = report("s1", &[&[2, 4], &[3, 4], &[5, 5]]);
        let c = comparison_table(&[(s, a.clone())]);
        // R2: adaptive (90, 90), static (50, 50): +40 pp each.
        assert!(c.contains("| s1 | 40 | 50.0 ± 0.0 | 90.0 ± 0.0 | 40.0 ± 0.0 |"), "{c}");
        assert!(c.contains("| **Scene-balanced** | 40 | 50.0 | 90.0 | +40.0 |"), "{c}");
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("r.png");
        plot(&[a], &png).unwrap();
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    }
}
