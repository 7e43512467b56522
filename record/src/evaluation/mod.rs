//! The evaluation report (paper appendix si-sec:evaluation and si-sec:statistics), one
//! format for the twin (`embodirsi eval`) and the robot (`firmware-host run` in
//! evaluation mode): every trial, then per task the success rate
//! `r = 100 N_succ / N_test` with its 95 % Wilson interval (eq. si-eq:wilson,
//! z = 1.959964), per scene the mean over its tasks and their sample SD, and the
//! scene-balanced mean over scenes (without an overall SD, as the paper keeps it).
//! Figures keep full precision; [`round_half_up`] to one decimal is for display only.

pub mod pool;
pub mod shards;

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// z_{.975} of the paper.
pub const Z_975: f64 = 1.959964;

/// One evaluation trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    /// Scene id (`s1_office`).
    pub scene: String,
    /// Task id (`S1-2`) or, on the robot, the task text.
    pub task: String,
    /// Trial number within the task, from 0.
    pub trial: u32,
    /// Scored against the task definition.
    pub success: bool,
    /// Trial length, s.
    pub duration_s: f64,
    /// Reset seed (simulation) or `None` (robot).
    pub seed: Option<u64>,
    /// Why (the success predicate's reason, or the operator's note).
    pub note: String,
    /// Where the task's source object ended, its centre in the target's frame, m
    /// (simulation; `None` on the robot): how far a miss missed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_in_target_m: Option<[f64; 3]>,
    /// The reset drawn for the trial (simulation; empty on the robot): per reset group,
    /// its offset from the nominal pose `[dx m, dy m, dyaw rad]` in the world frame, so
    /// that failures can be read against where the objects were.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub reset: BTreeMap<String, [f64; 3]>,
    /// How far the trial got toward its goal (simulation, where the source object can
    /// be followed; `None` on the robot and in reports from before it was recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reached: Option<Reached>,
}

/// How far a trial got toward its goal, each stage implying the ones before: what a
/// failure table alone ("the wrapper is outside the can's walls") does not say, and what
/// tells a missed grasp from a drop in transport from a release off target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reached {
    /// The source object never moved (less than 1 cm) and was never lifted.
    Untouched,
    /// It was moved on the table (pushed, knocked over) but never lifted.
    Moved,
    /// It was lifted (its lowest point 2 cm or more above where it lay) but never
    /// carried over the target.
    Lifted,
    /// It was carried over the target (within its footprint or opening) while lifted.
    OverTarget,
}

impl Reached {
    /// Every stage, in order.
    pub const ALL: [Reached; 4] = [Reached::Untouched, Reached::Moved, Reached::Lifted, Reached::OverTarget];

    /// The column heading of [`reach_table`].
    pub fn heading(self) -> &'static str {
        match self {
            Reached::Untouched => "untouched",
            Reached::Moved => "moved",
            Reached::Lifted => "lifted",
            Reached::OverTarget => "over target",
        }
    }
}

/// Per task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    /// Scene id.
    pub scene: String,
    /// Task id.
    pub task: String,
    /// Trials.
    pub trials: u32,
    /// Successes.
    pub successes: u32,
    /// 100 N_succ / N_test.
    pub success_percent: f64,
    /// 95 % Wilson interval, percent.
    pub wilson95_percent: [f64; 2],
}

/// Per scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneResult {
    /// Scene id.
    pub scene: String,
    /// Tasks evaluated.
    pub tasks: u32,
    /// Mean of the task rates, percent.
    pub mean_percent: f64,
    /// Sample SD of the task rates, percentage points (`None` with one task).
    pub sd_percent: Option<f64>,
}

/// The whole report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvaluationReport {
    /// What was evaluated (a checkpoint, a policy spec).
    pub policy: String,
    /// `sim` or `robot`.
    pub setting: String,
    /// Every trial.
    pub trials: Vec<Trial>,
    /// Per task, in first-seen order.
    pub tasks: Vec<TaskResult>,
    /// Per scene.
    pub scenes: Vec<SceneResult>,
    /// Mean of the scene means, percent.
    pub scene_balanced_percent: f64,
    /// Successes over every trial (pooled counts weight tasks by their trials, unlike
    /// the scene-balanced mean).
    #[serde(default)]
    pub pooled_successes: u32,
    /// Trials in all.
    #[serde(default)]
    pub pooled_trials: u32,
    /// The slice of a sharded evaluation this report holds (none: the whole of it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<shards::ShardInfo>,
}

/// The 95 % Wilson interval of `successes` in `n` trials, as fractions (eq. si-eq:wilson).
pub fn wilson(successes: u32, n: u32) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (n, p, z) = (n as f64, successes as f64 / n as f64, Z_975);
    let centre = p + z * z / (2.0 * n);
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    let d = 1.0 + z * z / n;
    [((centre - half) / d).max(0.0), ((centre + half) / d).min(1.0)]
}

/// Round half up to `decimals` (83.05 -> 83.1), for displayed figures. Binary floating
/// point holds 83.05 as 83.04999..., so the value is first rounded to 9 decimals.
pub fn round_half_up(x: f64, decimals: i32) -> f64 {
    let f = 10f64.powi(decimals);
    let clean = (x * 1e9).round() / 1e9;
    (clean * f + 0.5).floor() / f
}

/// Mean and sample SD (n - 1 in the denominator) of task success rates, percent; the
/// SD is `None` for fewer than two rates. The scene summary of appendix si-sec:statistics.
pub fn mean_sd(rates: &[f64]) -> (f64, Option<f64>) {
    if rates.is_empty() {
        return (0.0, None);
    }
    let m = rates.len() as f64;
    let mean = rates.iter().sum::<f64>() / m;
    let sd = (rates.len() > 1).then(|| (rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (m - 1.0)).sqrt());
    (mean, sd)
}

/// The scene-balanced mean: every scene weighs the same, whatever its number of tasks.
pub fn scene_balanced(scene_means: &[f64]) -> f64 {
    if scene_means.is_empty() { 0.0 } else { scene_means.iter().sum::<f64>() / scene_means.len() as f64 }
}

/// Per-task differences `d_j = a_j - b_j` (adaptive - static), then their mean and
/// sample SD in percentage points; `None` when the two lists do not pair up.
pub fn paired_differences(a: &[f64], b: &[f64]) -> Option<(Vec<f64>, f64, Option<f64>)> {
    if a.len() != b.len() || a.is_empty() {
        return None;
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let (mean, sd) = mean_sd(&d);
    Some((d, mean, sd))
}

/// Summarizes `trials` (see the module docs).
pub fn summarize(policy: &str, setting: &str, trials: Vec<Trial>) -> EvaluationReport {
    let mut order: Vec<(String, String)> = Vec::new();
    let mut counts: BTreeMap<(String, String), (u32, u32)> = BTreeMap::new();
    for t in &trials {
        let key = (t.scene.clone(), t.task.clone());
        if !counts.contains_key(&key) {
            order.push(key.clone());
        }
        let c = counts.entry(key).or_insert((0, 0));
        c.0 += 1;
        c.1 += u32::from(t.success);
    }
    let tasks: Vec<TaskResult> = order
        .iter()
        .map(|key| {
            let (n, s) = counts[key];
            let w = wilson(s, n);
            TaskResult {
                scene: key.0.clone(),
                task: key.1.clone(),
                trials: n,
                successes: s,
                success_percent: 100.0 * s as f64 / n as f64,
                wilson95_percent: [100.0 * w[0], 100.0 * w[1]],
            }
        })
        .collect();
    let mut scene_order: Vec<String> = Vec::new();
    for t in &tasks {
        if !scene_order.contains(&t.scene) {
            scene_order.push(t.scene.clone());
        }
    }
    let scenes: Vec<SceneResult> = scene_order
        .iter()
        .map(|scene| {
            let rates: Vec<f64> = tasks.iter().filter(|t| &t.scene == scene).map(|t| t.success_percent).collect();
            let (mean, sd) = mean_sd(&rates);
            SceneResult { scene: scene.clone(), tasks: rates.len() as u32, mean_percent: mean, sd_percent: sd }
        })
        .collect();
    let scene_balanced_percent = scene_balanced(&scenes.iter().map(|s| s.mean_percent).collect::<Vec<_>>());
    let pooled_successes = tasks.iter().map(|t| t.successes).sum();
    let pooled_trials = tasks.iter().map(|t| t.trials).sum();
    EvaluationReport {
        policy: policy.into(),
        setting: setting.into(),
        trials,
        tasks,
        scenes,
        scene_balanced_percent,
        pooled_successes,
        pooled_trials,
        shard: None,
    }
}

/// The report as a table, percentages rounded half up to one decimal.
pub fn table(r: &EvaluationReport) -> String {
    let mut out = format!("evaluation of {} ({}), {} trials\n", r.policy, r.setting, r.trials.len());
    out += &format!("{:<14}{:<10}{:>8}{:>10}{:>20}\n", "scene", "task", "trials", "success", "Wilson 95 %");
    for t in &r.tasks {
        out += &format!(
            "{:<14}{:<10}{:>8}{:>9.1}%{:>11.1} - {:.1}%\n",
            t.scene,
            t.task,
            t.trials,
            round_half_up(t.success_percent, 1),
            round_half_up(t.wilson95_percent[0], 1),
            round_half_up(t.wilson95_percent[1], 1)
        );
    }
    for s in &r.scenes {
        let sd = s.sd_percent.map_or("-".to_string(), |v| format!("{:.1}", round_half_up(v, 1)));
        out +=
            &format!("{:<14}mean {:.1}% (SD {sd}) over {} tasks\n", s.scene, round_half_up(s.mean_percent, 1), s.tasks);
    }
    out += &format!(
        "scene-balanced mean {:.1}%; pooled {}/{}\n",
        round_half_up(r.scene_balanced_percent, 1),
        r.pooled_successes,
        r.pooled_trials
    );
    out
}

/// How the failures ended, per task: each distinct note with its count, most frequent
/// first, as `task, count, note` rows. Figures are left out so that one way of failing
/// counts once: a parenthesised tail (a speed) is dropped and any other number reads
/// `…` ("the bag is … m from the shelf's top"). Trials without a note count as "no
/// reason given".
pub fn failure_reasons(r: &EvaluationReport) -> Vec<(String, u32, String)> {
    let mut counts: BTreeMap<(String, String), u32> = BTreeMap::new();
    for t in r.trials.iter().filter(|t| !t.success) {
        let head = t.note.split(" (").next().unwrap_or_default();
        let words: Vec<&str> =
            head.split_whitespace().map(|w| if w.parse::<f64>().is_ok() { "…" } else { w }).collect();
        let note = if words.is_empty() { "no reason given".to_string() } else { words.join(" ") };
        *counts.entry((t.task.clone(), note)).or_default() += 1;
    }
    let mut rows: Vec<_> = counts.into_iter().map(|((task, note), n)| (task, n, note)).collect();
    // Task order as in the report, then the most frequent first.
    let rank = |task: &str| r.tasks.iter().position(|t| t.task == task).unwrap_or(usize::MAX);
    rows.sort_by(|a, b| rank(&a.0).cmp(&rank(&b.0)).then(b.1.cmp(&a.1)).then(a.2.cmp(&b.2)));
    rows
}

/// The report as Markdown: [`table`], then [`failure_table`] and [`reach_table`] where
/// something failed, each in a code block (what `report.md` holds).
pub fn markdown(r: &EvaluationReport) -> String {
    let mut md = format!("```\n{}```\n", table(r));
    for part in [failure_table(r), reach_table(r)] {
        if !part.is_empty() {
            md += &format!("\n```\n{part}```\n");
        }
    }
    md
}

/// How far the failed trials got, per task: a count per [`Reached`] stage, in the
/// report's task order (empty when no failed trial recorded it).
pub fn reach_table(r: &EvaluationReport) -> String {
    let mut rows: Vec<(String, [u32; 4], u32)> = Vec::new();
    for t in r.trials.iter().filter(|t| !t.success) {
        let Some(reached) = t.reached else { continue };
        let i = match rows.iter().position(|row| row.0 == t.task) {
            Some(i) => i,
            None => {
                rows.push((t.task.clone(), [0; 4], 0));
                rows.len() - 1
            }
        };
        rows[i].1[reached as usize] += 1;
        rows[i].2 += 1;
    }
    if rows.is_empty() {
        return String::new();
    }
    let rank = |task: &str| r.tasks.iter().position(|t| t.task == task).unwrap_or(usize::MAX);
    rows.sort_by_key(|row| rank(&row.0));
    let mut out = format!("{:<10}{:>9}", "task", "failures");
    for stage in Reached::ALL {
        out += &format!("{:>13}", stage.heading());
    }
    out += "   (how far the failed trials got)\n";
    for (task, counts, n) in rows {
        out += &format!("{task:<10}{n:>9}");
        for c in counts {
            out += &format!("{c:>13}");
        }
        out += "\n";
    }
    out
}

/// [`failure_reasons`] as a table (empty when every trial succeeded).
pub fn failure_table(r: &EvaluationReport) -> String {
    let rows = failure_reasons(r);
    if rows.is_empty() {
        return String::new();
    }
    let mut out = format!("{:<10}{:>6}  how the failures ended\n", "task", "count");
    for (task, n, note) in rows {
        out += &format!("{task:<10}{n:>6}  {note}\n");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(scene: &str, task: &str, success: bool) -> Trial {
        Trial {
            scene: scene.into(),
            task: task.into(),
            trial: 0,
            success,
            duration_s: 1.0,
            seed: None,
            note: String::new(),
            source_in_target_m: None,
            reset: BTreeMap::new(),
            reached: None,
        }
    }

    #[test]
    fn failures_are_counted_by_how_they_ended() {
        let failed = |task: &str, note: &str| Trial { note: note.into(), ..trial("s3", task, false) };
        let trials = vec![
            failed("S3-2", "the case is still moving (0.211 m/s)"),
            failed("S3-1", "the bottle is beyond the shelf's footprint"),
            failed("S3-2", "the case is still moving (0.115 m/s)"),
            failed("S3-2", "the case fell off the table"),
            failed("S3-3", "the bag is 0.031 m from the shelf's top"),
            failed("S3-3", "the bag is -0.012 m from the shelf's top"),
            trial("s3", "S3-1", true),
            failed("S3-1", ""),
        ];
        let r = summarize("p", "autonomous", trials);
        let rows = failure_reasons(&r);
        let row = |task: &str, n: u32, note: &str| (task.to_string(), n, note.to_string());
        assert_eq!(
            rows,
            // The report's task order (as the trials came), the most frequent first.
            vec![
                row("S3-2", 2, "the case is still moving"),
                row("S3-2", 1, "the case fell off the table"),
                row("S3-1", 1, "no reason given"),
                row("S3-1", 1, "the bottle is beyond the shelf's footprint"),
                row("S3-3", 2, "the bag is … m from the shelf's top"),
            ]
        );
        assert!(failure_table(&r).contains("S3-2           2  the case is still moving\n"), "{}", failure_table(&r));
        assert!(markdown(&r).ends_with("the bag is … m from the shelf's top\n```\n"), "{}", markdown(&r));
        // No trial recorded how far it got: no reach table.
        assert_eq!(reach_table(&r), "");
        let all_good = summarize("p", "autonomous", vec![trial("s3", "S3-1", true)]);
        assert_eq!(failure_table(&all_good), "");
        assert_eq!(markdown(&all_good), format!("```\n{}```\n", table(&all_good)));
    }

    #[test]
    fn failed_trials_are_counted_by_how_far_they_got() {
        let failed = |task: &str, reached: Reached| Trial { reached: Some(reached), ..trial("s3", task, false) };
        let trials = vec![
            failed("S3-4", Reached::OverTarget),
            failed("S3-1", Reached::Moved),
            failed("S3-4", Reached::Lifted),
            failed("S3-4", Reached::OverTarget),
            Trial { reached: Some(Reached::OverTarget), ..trial("s3", "S3-1", true) },
            trial("s3", "S3-2", false),
            failed("S3-1", Reached::Untouched),
        ];
        let r = summarize("p", "autonomous", trials);
        let t = reach_table(&r);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 3, "{t}");
        assert!(lines[0].starts_with("task       failures    untouched        moved       lifted  over target"), "{t}");
        // The report's task order; successes and trials without a stage are left out.
        assert_eq!(lines[1], "S3-4              3            0            0            1            2", "{t}");
        assert_eq!(lines[2], "S3-1              2            1            1            0            0", "{t}");
        assert!(markdown(&r).ends_with(&format!("\n```\n{t}```\n")), "{}", markdown(&r));
        // The stage round-trips through the report's JSON; reports without it still read.
        let json = serde_json::to_string(&r.trials[0]).unwrap();
        assert!(json.contains(r#""reached":"over_target""#), "{json}");
        assert_eq!(serde_json::from_str::<Trial>(&json).unwrap(), r.trials[0]);
        let old = serde_json::to_string(&trial("s3", "S3-1", false)).unwrap();
        assert!(!old.contains("reached"), "{old}");
        assert_eq!(serde_json::from_str::<Trial>(&old).unwrap().reached, None);
    }

    #[test]
    fn wilson_matches_the_papers_formula_at_n_10() {
        // 8 of 10: p = 0.8; by hand: (0.8 + 0.19208)/1.38415 -+ 1.959964 sqrt(0.016 + 0.0096040)/1.38415.
        let [lo, hi] = wilson(8, 10);
        assert!((lo - 0.4901625).abs() < 1e-6, "{lo}");
        assert!((hi - 0.9433178).abs() < 1e-6, "{hi}");
        assert_eq!(wilson(0, 10)[0], 0.0);
        assert!((wilson(10, 10)[1] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rounding_is_half_up_at_one_decimal() {
        assert_eq!(round_half_up(83.05, 1), 83.1);
        assert_eq!(round_half_up(83.04, 1), 83.0);
        assert_eq!(round_half_up(50.45, 1), 50.5);
    }

    #[test]
    fn the_scene_balanced_mean_weights_scenes_equally() {
        // S1: two tasks at 100 % and 50 %; S2: one task at 0 %. Scene means 75 and 0.
        let mut t =
            vec![trial("s1", "a", true), trial("s1", "a", true), trial("s1", "b", true), trial("s1", "b", false)];
        t.extend([trial("s2", "c", false), trial("s2", "c", false)]);
        let r = summarize("ckpt", "sim", t);
        assert_eq!(r.tasks.len(), 3);
        assert_eq!(r.scenes[0].mean_percent, 75.0);
        // Sample SD of (100, 50): 35.355...
        assert!((r.scenes[0].sd_percent.unwrap() - 35.355339).abs() < 1e-5);
        assert_eq!(r.scenes[1].sd_percent, None);
        assert_eq!(r.scene_balanced_percent, 37.5);
        assert!(table(&r).contains("scene-balanced mean 37.5%"));
    }
}
