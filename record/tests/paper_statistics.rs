//! The statistics of appendix si-sec:statistics reproduce the paper's own summary numbers
//! from its task-level tables (si-tab:sim_tasks, si-tab:real_tasks,
//! si-tab:ablation_sim_tasks): scene mean and sample SD, the scene-balanced mean, pooled
//! counts, Wilson intervals and per-task differences, rounded half up at display only.

use record::evaluation::{Trial, mean_sd, paired_differences, round_half_up, scene_balanced, summarize, wilson};

/// Task-level simulation success (%), si-tab:sim_tasks, columns R0 / R1 / R2.
const S1_SIM: [[f64; 3]; 6] = [
    [44.5, 64.9, 80.7],
    [34.0, 50.1, 75.3],
    [26.1, 30.9, 57.0],
    [33.3, 70.1, 85.1],
    [17.5, 36.0, 72.0],
    [14.0, 42.2, 76.5],
];
const S2_SIM: [[f64; 3]; 4] = [[75.0, 84.0, 86.0], [90.0, 94.0, 98.6], [32.3, 74.0, 82.5], [84.0, 86.0, 96.2]];
const S3_SIM: [[f64; 3]; 4] = [[62.0, 76.0, 88.0], [72.0, 94.0, 96.0], [28.6, 68.0, 75.5], [48.0, 76.0, 82.0]];

fn column<const N: usize>(rows: &[[f64; 3]; N], c: usize) -> Vec<f64> {
    rows.iter().map(|r| r[c]).collect()
}

fn shown(x: f64) -> f64 {
    round_half_up(x, 1)
}

#[test]
fn simulation_scene_means_sds_and_the_scene_balanced_mean() {
    // (mean, SD) per scene and round as printed in si-tab:sim_tasks.
    let expected = [
        [(28.2, 11.4), (49.0, 15.8), (74.4, 9.7)],
        [(70.3, 26.1), (84.5, 8.2), (90.8, 7.8)],
        [(52.7, 18.8), (78.5, 11.0), (85.4, 8.7)],
    ];
    let balanced = [50.4, 70.7, 83.5];
    for round in 0..3 {
        let scenes = [column(&S1_SIM, round), column(&S2_SIM, round), column(&S3_SIM, round)];
        let mut means = Vec::new();
        for (s, rates) in scenes.iter().enumerate() {
            let (mean, sd) = mean_sd(rates);
            assert_eq!((shown(mean), shown(sd.unwrap())), expected[s][round], "scene {s} round {round}");
            means.push(mean);
        }
        // Full precision is kept until display: the balanced mean is of unrounded means.
        assert_eq!(shown(scene_balanced(&means)), balanced[round], "round {round}");
    }
}

/// R2+10 of si-tab:real_tasks, successes out of ten per task.
const R2_PLUS_10: [(&str, &[u32]); 3] = [("s1", &[10, 7, 9, 9, 7, 7]), ("s2", &[10, 7, 8, 9]), ("s3", &[8, 9, 9, 7])];

fn trials(counts: &[(&str, &[u32])]) -> Vec<Trial> {
    let mut out = Vec::new();
    for (scene, tasks) in counts {
        for (j, &succ) in tasks.iter().enumerate() {
            for k in 0..10 {
                out.push(Trial {
                    scene: scene.to_string(),
                    task: format!("{scene}-{j}"),
                    trial: k,
                    success: k < succ,
                    duration_s: 1.0,
                    seed: None,
                    note: String::new(),
                    source_in_target_m: None,
                    reset: Default::default(),
                    reached: None,
                });
            }
        }
    }
    out
}

#[test]
fn real_world_pooled_counts_differ_from_the_scene_balanced_mean() {
    let r = summarize("R2+10", "robot", trials(&R2_PLUS_10));
    let scene: Vec<(f64, f64)> =
        r.scenes.iter().map(|s| (shown(s.mean_percent), shown(s.sd_percent.unwrap()))).collect();
    assert_eq!(scene, [(81.7, 13.3), (85.0, 12.9), (82.5, 9.6)]);
    assert_eq!(shown(r.scene_balanced_percent), 83.1);
    assert_eq!((r.pooled_successes, r.pooled_trials), (116, 140));
    // 116/140 = 82.857...: a different weighting, a different number.
    assert_eq!(shown(100.0 * 116.0 / 140.0), 82.9);
}

#[test]
fn the_wilson_interval_of_7_of_10() {
    // By hand with z = 1.959964: centre 0.89208 / 1.384146, half width
    // 1.959964 sqrt(0.021 + 0.009604) / 1.384146.
    let [lo, hi] = wilson(7, 10);
    assert!((lo - 0.396774).abs() < 1e-5, "{lo}");
    assert!((hi - 0.892210).abs() < 1e-5, "{hi}");
    assert_eq!((shown(100.0 * lo), shown(100.0 * hi)), (39.7, 89.2));
    let r = summarize("R2+10", "robot", trials(&R2_PLUS_10));
    let red_cap = r.tasks.iter().find(|t| t.task == "s1-1").unwrap();
    assert_eq!(red_cap.successes, 7);
    assert!((red_cap.wilson95_percent[0] - 100.0 * lo).abs() < 1e-9);
}

/// si-tab:ablation_sim_tasks: Static 200, R1, Static 400, R2 for S1 and S3.
const S1_ABLATION: [[f64; 4]; 6] = [
    [32.6, 64.9, 41.4, 80.7],
    [47.2, 50.1, 59.7, 75.3],
    [30.0, 30.9, 38.6, 57.0],
    [67.6, 70.1, 59.1, 85.1],
    [35.3, 36.0, 48.2, 72.0],
    [31.5, 42.2, 62.5, 76.5],
];
const S3_ABLATION: [[f64; 4]; 4] =
    [[64.0, 76.0, 72.0, 88.0], [94.8, 94.0, 97.2, 96.0], [30.9, 68.0, 54.2, 75.5], [42.5, 76.0, 44.4, 82.0]];

#[test]
fn static_versus_adaptive_at_matched_budgets() {
    let col = |rows: &[[f64; 4]], c: usize| rows.iter().map(|r| r[c]).collect::<Vec<f64>>();
    let mean = |v: &[f64]| mean_sd(v).0;
    // (Static, adaptive) at 200 and 400 per subtask: scene rows and the S1/S3 balance.
    let s1 = [(40.7, 14.6), (49.0, 15.8), (51.6, 10.2), (74.4, 9.7)];
    let s3 = [(58.1, 28.1), (78.5, 11.0), (67.0, 23.2), (85.4, 8.7)];
    for c in 0..4 {
        let (m1, sd1) = mean_sd(&col(&S1_ABLATION, c));
        let (m3, sd3) = mean_sd(&col(&S3_ABLATION, c));
        assert_eq!((shown(m1), shown(sd1.unwrap())), s1[c], "S1 column {c}");
        assert_eq!((shown(m3), shown(sd3.unwrap())), s3[c], "S3 column {c}");
    }
    let balanced = |c: usize| scene_balanced(&[mean(&col(&S1_ABLATION, c)), mean(&col(&S3_ABLATION, c))]);
    assert_eq!([shown(balanced(0)), shown(balanced(1))], [49.4, 63.8]);
    assert_eq!([shown(balanced(2)), shown(balanced(3))], [59.3, 79.9]);
    // The headline gain at 400: 20.6 points, from unrounded means.
    assert_eq!(shown(balanced(3) - balanced(2)), 20.6);
    // Per-task differences are formed before summarizing (d = adaptive - static).
    let (d, dm, dsd) = paired_differences(&col(&S1_ABLATION, 3), &col(&S1_ABLATION, 2)).unwrap();
    assert_eq!(d.len(), 6);
    assert!((d[0] - 39.3).abs() < 1e-9);
    assert!((dm - (mean(&col(&S1_ABLATION, 3)) - mean(&col(&S1_ABLATION, 2)))).abs() < 1e-9);
    assert!(dsd.unwrap() > 0.0);
    assert!(paired_differences(&[1.0], &[1.0, 2.0]).is_none());
}
