//! Eq. grid_attribution: per task and reset subject with a non-degenerate range
//! `[l, h]`, reset offsets are normalized, `u = ((x - l_x)/(h_x - l_x), (y - l_y)/(h_y - l_y))`,
//! and binned on a common `cells x cells` grid. `N_b` counts completed monitored episodes
//! with a valid position in cell `b`, `U_b` only final failures attributed to the subject
//! with at least the minimum confidence (recovered successes, low-confidence and
//! unassigned failures never count). A cell is selected when `N_b` and `U_b` reach their
//! minimums and `U_b / N_b` exceeds the subject's global rate `sum U / sum N`. Selected
//! cells map back to reset ranges (offsets in the world frame, as the sampler takes
//! them), with yaw narrowed to the failures' yaws when enough of them support it.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use sim_twin::reset_sampler::ResetRange;

use super::{RolloutRecord, Subject};

/// Every reset group's whole range in `scene` (what the grids span), by group.
pub fn full_ranges(scene: &sim_twin::Scene) -> BTreeMap<String, ResetRange> {
    scene.spec.reset_groups.iter().map(|g| (g.name.clone(), ResetRange { x: g.x, y: g.y, yaw: g.yaw })).collect()
}

/// Thresholds of the grid (all configurable from the RSI command).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridSettings {
    /// Cells per axis.
    pub cells: usize,
    /// Least `N_b` for a selection.
    pub min_observations: u32,
    /// Least `U_b` for a selection.
    pub min_failures: u32,
    /// Least attribution confidence that counts in `U`.
    pub min_confidence: f32,
    /// Least attributed failures in a selected cell for its yaw range to narrow.
    pub yaw_support: u32,
}

impl Default for GridSettings {
    fn default() -> Self {
        GridSettings { cells: 3, min_observations: 3, min_failures: 2, min_confidence: 0.6, yaw_support: 3 }
    }
}

/// One cell of one subject's grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Column (normalized x bin) and row (y bin).
    pub index: [usize; 2],
    /// Completed episodes with a valid position here.
    pub n: u32,
    /// Attributed final failures here.
    pub u: u32,
    /// `u / n` (0 when empty).
    pub rate: f64,
    /// Selected for the next round's hard distribution.
    pub selected: bool,
    /// The cell as a reset range of its group (offsets, m and rad).
    pub range: ResetRange,
}

/// The grid of one task's reset subject.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SubjectGrid {
    /// Task id.
    pub task: String,
    /// Source or target.
    pub subject: Subject,
    /// Its reset group.
    pub group: String,
    /// `sum N`.
    pub n: u32,
    /// `sum U`.
    pub u: u32,
    /// `sum U / sum N`.
    pub global_rate: f64,
    /// Row-major cells.
    pub cells: Vec<Cell>,
}

impl SubjectGrid {
    /// The selected cells.
    pub fn selected(&self) -> impl Iterator<Item = &Cell> {
        self.cells.iter().filter(|c| c.selected)
    }
}

fn bins(v: f64, [lo, hi]: [f64; 2], cells: usize) -> Option<usize> {
    let tol = 1e-9 + 1e-9 * (hi - lo).abs();
    if !v.is_finite() || v < lo - tol || v > hi + tol {
        return None;
    }
    if hi - lo <= 1e-12 {
        return Some(0);
    }
    let u = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
    Some(((u * cells as f64).floor() as usize).min(cells - 1))
}

fn slice([lo, hi]: [f64; 2], i: usize, cells: usize) -> [f64; 2] {
    if hi - lo <= 1e-12 {
        return [lo, hi];
    }
    let w = (hi - lo) / cells as f64;
    [lo + w * i as f64, if i + 1 == cells { hi } else { lo + w * (i + 1) as f64 }]
}

/// The grids of every task and subject in `records`; `ranges` are the scene's full
/// ranges per reset group. Subjects whose group does not move on reset (degenerate in
/// x and y) have no grid.
pub fn grids(
    records: &[RolloutRecord],
    ranges: &BTreeMap<String, ResetRange>,
    settings: &GridSettings,
) -> Vec<SubjectGrid> {
    let cells = settings.cells.max(1);
    let mut tasks: Vec<&str> = records.iter().map(|r| r.task.as_str()).collect();
    tasks.sort_unstable();
    tasks.dedup();
    let mut out = Vec::new();
    for task in tasks {
        let of_task: Vec<&RolloutRecord> = records.iter().filter(|r| r.task == task).collect();
        for subject in [Subject::Source, Subject::Target] {
            let group = match subject {
                Subject::Source => of_task[0].source_group.clone(),
                _ => of_task[0].target_group.clone(),
            };
            let Some(group) = group else { continue };
            let Some(full) = ranges.get(&group) else { continue };
            let cols = if full.x[1] - full.x[0] > 1e-12 { cells } else { 1 };
            let rows = if full.y[1] - full.y[0] > 1e-12 { cells } else { 1 };
            if cols == 1 && rows == 1 {
                continue;
            }
            let mut n = vec![0u32; cols * rows];
            let mut u = vec![0u32; cols * rows];
            let mut yaws: Vec<Vec<f64>> = vec![Vec::new(); cols * rows];
            for r in &of_task {
                if !r.completed {
                    continue;
                }
                let Some(&[dx, dy, dyaw]) = r.reset.get(&group) else { continue };
                let (Some(ix), Some(iy)) = (bins(dx, full.x, cols), bins(dy, full.y, rows)) else { continue };
                let b = iy * cols + ix;
                n[b] += 1;
                let counts = r.final_failure()
                    && r.attribution
                        .as_ref()
                        .is_some_and(|a| a.subject == subject && a.confidence >= settings.min_confidence);
                if counts {
                    u[b] += 1;
                    yaws[b].push(dyaw);
                }
            }
            let (sum_n, sum_u): (u32, u32) = (n.iter().sum(), u.iter().sum());
            let global = if sum_n == 0 { 0.0 } else { f64::from(sum_u) / f64::from(sum_n) };
            let cells_out = (0..cols * rows)
                .map(|b| {
                    let (ix, iy) = (b % cols, b / cols);
                    let rate = if n[b] == 0 { 0.0 } else { f64::from(u[b]) / f64::from(n[b]) };
                    let selected = n[b] >= settings.min_observations && u[b] >= settings.min_failures && rate > global;
                    let mut yaw = full.yaw;
                    if selected && u[b] >= settings.yaw_support.max(1) {
                        // The failures' yaws, widened by a tenth of the full range each side.
                        let lo = yaws[b].iter().copied().fold(f64::INFINITY, f64::min);
                        let hi = yaws[b].iter().copied().fold(f64::NEG_INFINITY, f64::max);
                        let pad = 0.1 * (full.yaw[1] - full.yaw[0]);
                        yaw = [(lo - pad).max(full.yaw[0]), (hi + pad).min(full.yaw[1])];
                    }
                    let range = ResetRange { x: slice(full.x, ix, cols), y: slice(full.y, iy, rows), yaw };
                    Cell { index: [ix, iy], n: n[b], u: u[b], rate, selected, range }
                })
                .collect();
            out.push(SubjectGrid {
                task: task.into(),
                subject,
                group: group.clone(),
                n: sum_n,
                u: sum_u,
                global_rate: global,
                cells: cells_out,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attribution::Attribution;
    use crate::attribution::tests::record;
    use crate::diagnosis::Failure;

    fn full() -> BTreeMap<String, ResetRange> {
        let r = ResetRange { x: [-0.06, 0.06], y: [-0.03, 0.03], yaw: [-0.3, 0.3] };
        [("src".to_string(), r), ("dst".to_string(), r)].into_iter().collect()
    }

    fn at(dx: f64, dy: f64, success: bool, subject: Option<(Subject, f32)>) -> RolloutRecord {
        let mut r = record("T", success, (!success).then_some(Failure::Slip));
        r.reset.insert("src".into(), [dx, dy, 0.1]);
        r.reset.insert("dst".into(), [0.0, 0.0, 0.0]);
        r.attribution = subject.map(|(subject, confidence)| Attribution {
            subject,
            confidence,
            by: "test".into(),
            reason: String::new(),
        });
        r
    }

    #[test]
    fn selects_exactly_the_cells_with_enough_attributed_failures_above_the_global_rate() {
        let src = Some((Subject::Source, 0.9));
        let mut records = Vec::new();
        // Cell (2, 2) (dx > 0.02, dy > 0.01): 4 episodes, 3 attributed failures -> selected.
        records.extend([at(0.05, 0.02, false, src), at(0.04, 0.025, false, src), at(0.05, 0.015, false, src)]);
        records.push(at(0.05, 0.02, true, None));
        // Cell (0, 0): 4 episodes, 1 attributed failure: too few failures.
        records.extend([at(-0.05, -0.02, false, src), at(-0.05, -0.02, true, None), at(-0.05, -0.02, true, None)]);
        records.push(at(-0.05, -0.02, true, None));
        // Cell (1, 1): 3 failures, but two are low confidence and one is the target's.
        records.extend([
            at(0.0, 0.0, false, Some((Subject::Source, 0.3))),
            at(0.0, 0.0, false, Some((Subject::Source, 0.5))),
            at(0.0, 0.0, false, Some((Subject::Target, 0.9))),
        ]);
        // Cell (2, 0): recovered successes are not failures; three of them and one failure.
        for _ in 0..3 {
            let mut r = at(0.05, -0.02, true, None);
            r.corrections_executed = 1;
            r.failure = Some(Failure::Slip);
            records.push(r);
        }
        records.push(at(0.05, -0.02, false, src));
        // Cell (0, 2): 2 failures in 2 episodes: too few observations.
        records.extend([at(-0.05, 0.02, false, src), at(-0.05, 0.02, false, src)]);
        // An aborted episode counts nowhere.
        let mut aborted = at(-0.05, -0.02, false, src);
        aborted.completed = false;
        records.push(aborted);
        let g = grids(&records, &full(), &GridSettings::default());
        let source = g.iter().find(|g| g.subject == Subject::Source).unwrap();
        assert_eq!(source.n, 17);
        // Attributed with confidence: 3 + 1 + 1 + 2.
        assert_eq!(source.u, 7);
        let picked: Vec<[usize; 2]> = source.selected().map(|c| c.index).collect();
        assert_eq!(picked, [[2, 2]]);
        let cell = source.selected().next().unwrap();
        assert_eq!((cell.n, cell.u), (4, 3));
        assert!((cell.range.x[0] - 0.02).abs() < 1e-12 && cell.range.x[1] == 0.06);
        assert!((cell.range.y[0] - 0.01).abs() < 1e-12 && cell.range.y[1] == 0.03);
        // Three failures at yaw 0.1 support a narrowed yaw: 0.1 -+ 0.06.
        assert!((cell.range.yaw[0] - 0.04).abs() < 1e-12 && (cell.range.yaw[1] - 0.16).abs() < 1e-12);
        let recovered = source.cells.iter().find(|c| c.index == [2, 0]).unwrap();
        assert_eq!((recovered.n, recovered.u), (4, 1));
        // Every target anchor sat at its nominal place: one cell holds all 17 episodes,
        // and its one attributed failure is below the minimum.
        let target = g.iter().find(|g| g.subject == Subject::Target).unwrap();
        assert_eq!((target.u, target.selected().count()), (1, 0));
    }
}
