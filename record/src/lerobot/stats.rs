//! Feature statistics as LeRobot keeps them (`meta/stats.json`, per-episode `stats/...` columns).

use serde_json::json;

/// Per-dimension statistics of one feature over one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Stat {
    pub(crate) min: Vec<f64>,
    pub(crate) max: Vec<f64>,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
    pub(crate) count: u64,
}

impl Stat {
    pub fn new(dim: usize) -> Stat {
        Stat {
            min: vec![f64::INFINITY; dim],
            max: vec![f64::NEG_INFINITY; dim],
            sum: vec![0.0; dim],
            sum_sq: vec![0.0; dim],
            count: 0,
        }
    }

    pub fn add(&mut self, v: &[f64]) {
        for (k, x) in v.iter().enumerate() {
            self.min[k] = self.min[k].min(*x);
            self.max[k] = self.max[k].max(*x);
            self.sum[k] += x;
            self.sum_sq[k] += x * x;
        }
        self.count += 1;
    }

    pub fn merge(&mut self, o: &Stat) {
        for k in 0..self.min.len() {
            self.min[k] = self.min[k].min(o.min[k]);
            self.max[k] = self.max[k].max(o.max[k]);
            self.sum[k] += o.sum[k];
            self.sum_sq[k] += o.sum_sq[k];
        }
        self.count += o.count;
    }

    pub fn mean(&self) -> Vec<f64> {
        self.sum.iter().map(|s| s / self.count.max(1) as f64).collect()
    }

    pub fn std(&self) -> Vec<f64> {
        let n = self.count.max(1) as f64;
        self.sum.iter().zip(&self.sum_sq).map(|(s, q)| (q / n - (s / n) * (s / n)).max(0.0).sqrt()).collect()
    }

    /// LeRobot's layout: images as `[channels, 1, 1]`, other features flat.
    pub fn to_json(&self, image: bool) -> serde_json::Value {
        let shape =
            |v: Vec<f64>| if image { json!(v.iter().map(|x| json!([[x]])).collect::<Vec<_>>()) } else { json!(v) };
        json!({
            "min": shape(self.min.clone()),
            "max": shape(self.max.clone()),
            "mean": shape(self.mean()),
            "std": shape(self.std()),
            "count": [self.count],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_episode_stats_equal_stats_over_all_frames() {
        let (a, b): (Vec<f64>, Vec<f64>) =
            ((0..10).map(|i| i as f64 * 0.3).collect(), (0..7).map(|i| 5.0 - i as f64).collect());
        let (mut sa, mut sb, mut all) = (Stat::new(1), Stat::new(1), Stat::new(1));
        a.iter().for_each(|x| sa.add(&[*x]));
        b.iter().for_each(|x| sb.add(&[*x]));
        a.iter().chain(&b).for_each(|x| all.add(&[*x]));
        sa.merge(&sb);
        assert_eq!((sa.min[0], sa.max[0], sa.count), (all.min[0], all.max[0], 17));
        assert!((sa.mean()[0] - all.mean()[0]).abs() < 1e-12);
        assert!((sa.std()[0] - all.std()[0]).abs() < 1e-12);
        // Images keep LeRobot's [channels, 1, 1] layout.
        assert_eq!(Stat::new(3).to_json(true)["mean"].as_array().unwrap()[0], serde_json::json!([[0.0]]));
    }
}
