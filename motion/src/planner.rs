//! Joint-space planning for one arm (appendix eq. si-eq:sequential_planning): RRT-Connect
//! between two configurations with every edge checked against the collision world,
//! shortcut smoothing, and a time parameterization within the joint velocity and
//! acceleration limits. Seeded: the same seed gives the same path.

use control::Arm;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

use crate::collision::CollisionWorld;

/// Settings.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannerOptions {
    /// Required clearance, m.
    pub margin: f64,
    /// Edge check resolution: largest joint change between checked configurations, rad.
    pub check_step: f64,
    /// Longest tree extension, rad (largest joint change).
    pub extend_step: f64,
    /// Tree growth iterations before giving up.
    pub max_iterations: usize,
    /// Shortcut attempts.
    pub shortcuts: usize,
    /// Seed.
    pub seed: u64,
    /// Gripper opening during the motion.
    pub opening: f64,
    /// Obstacles to ignore (a grasped object).
    pub ignore: Vec<String>,
}

impl Default for PlannerOptions {
    fn default() -> Self {
        PlannerOptions {
            margin: 0.005,
            check_step: 0.02,
            extend_step: 0.3,
            max_iterations: 4000,
            shortcuts: 100,
            seed: 0,
            opening: 1.0,
            ignore: Vec::new(),
        }
    }
}

/// Why no path.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The start is in collision or outside the limits.
    #[error("the start configuration is not free (clearance {0:.4} m)")]
    StartBlocked(f64),
    /// The goal is in collision or outside the limits.
    #[error("the goal configuration is not free (clearance {0:.4} m)")]
    GoalBlocked(f64),
    /// The trees did not meet.
    #[error("no path found in {0} iterations")]
    NotFound(usize),
}

type Q = [f64; 6];

struct Problem<'a> {
    world: &'a CollisionWorld,
    arm: Arm,
    ranges: [(f64, f64); 6],
    options: &'a PlannerOptions,
}

fn span(a: &Q, b: &Q) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

impl Problem<'_> {
    fn ignore(&self) -> Vec<&str> {
        self.options.ignore.iter().map(String::as_str).collect()
    }

    fn clearance(&self, q: &Q) -> f64 {
        if q.iter().zip(&self.ranges).any(|(v, (lo, hi))| v < lo || v > hi) {
            return 0.0;
        }
        self.world.clearance(self.arm, q, self.options.opening, &self.ignore())
    }

    fn edge_free(&self, a: &Q, b: &Q) -> bool {
        let o = self.options;
        self.world.segment_free(self.arm, a, b, o.opening, &self.ignore(), o.margin, o.check_step)
    }

    fn free(&self, q: &Q) -> bool {
        q.iter().zip(&self.ranges).all(|(v, (lo, hi))| v >= lo && v <= hi)
            && self.world.is_free(self.arm, q, self.options.opening, &self.ignore(), self.options.margin)
    }

    fn steer(&self, from: &Q, to: &Q) -> Q {
        let d = span(from, to);
        if d <= self.options.extend_step {
            return *to;
        }
        let s = self.options.extend_step / d;
        std::array::from_fn(|j| from[j] + s * (to[j] - from[j]))
    }
}

struct Tree {
    nodes: Vec<Q>,
    parent: Vec<usize>,
}

impl Tree {
    fn nearest(&self, q: &Q) -> usize {
        let mut best = (0, f64::INFINITY);
        for (i, n) in self.nodes.iter().enumerate() {
            let d: f64 = n.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum();
            if d < best.1 {
                best = (i, d);
            }
        }
        best.0
    }

    fn path_to_root(&self, mut i: usize) -> Vec<Q> {
        let mut out = vec![self.nodes[i]];
        while i != 0 {
            i = self.parent[i];
            out.push(self.nodes[i]);
        }
        out
    }
}

fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// A collision-free joint path for `arm` from `start` to `goal` (both included).
pub fn plan(
    world: &CollisionWorld,
    arm: Arm,
    start: &Q,
    goal: &Q,
    options: &PlannerOptions,
) -> Result<Vec<Q>, PlanError> {
    let p = Problem { world, arm, ranges: world.joint_ranges(), options };
    let (cs, cg) = (p.clearance(start), p.clearance(goal));
    if cs <= options.margin {
        return Err(PlanError::StartBlocked(cs));
    }
    if cg <= options.margin {
        return Err(PlanError::GoalBlocked(cg));
    }
    if p.edge_free(start, goal) {
        return Ok(vec![*start, *goal]);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut trees = [Tree { nodes: vec![*start], parent: vec![0] }, Tree { nodes: vec![*goal], parent: vec![0] }];
    for it in 0..options.max_iterations {
        let (a, b) = if it % 2 == 0 { (0, 1) } else { (1, 0) };
        let sample: Q = std::array::from_fn(|j| {
            let (lo, hi) = p.ranges[j];
            lo + unit(&mut rng) * (hi - lo)
        });
        // Extend tree a towards the sample.
        let near = trees[a].nearest(&sample);
        let new = p.steer(&trees[a].nodes[near], &sample);
        if !p.free(&new) || !p.edge_free(&trees[a].nodes[near], &new) {
            continue;
        }
        trees[a].nodes.push(new);
        trees[a].parent.push(near);
        let new_a = trees[a].nodes.len() - 1;
        // Connect tree b to the new node, greedily.
        let mut at = trees[b].nearest(&new);
        loop {
            let from = trees[b].nodes[at];
            let next = p.steer(&from, &new);
            if !p.free(&next) || !p.edge_free(&from, &next) {
                break;
            }
            trees[b].nodes.push(next);
            trees[b].parent.push(at);
            at = trees[b].nodes.len() - 1;
            if next == new {
                let mut half_a = trees[a].path_to_root(new_a);
                let mut half_b = trees[b].path_to_root(at);
                half_a.reverse();
                half_b.remove(0);
                half_a.extend(half_b);
                if a == 1 {
                    half_a.reverse();
                }
                return Ok(shortcut(&p, half_a, &mut rng));
            }
        }
    }
    Err(PlanError::NotFound(options.max_iterations))
}

/// Random shortcuts: replace a stretch by a straight edge where it is free.
fn shortcut(p: &Problem<'_>, mut path: Vec<Q>, rng: &mut ChaCha8Rng) -> Vec<Q> {
    for _ in 0..p.options.shortcuts {
        if path.len() < 3 {
            break;
        }
        let i = (unit(rng) * (path.len() - 2) as f64) as usize;
        let j = i + 2 + (unit(rng) * (path.len() - i - 2) as f64) as usize;
        let j = j.min(path.len() - 1);
        if p.edge_free(&path[i], &path[j]) {
            path.drain(i + 1..j);
        }
    }
    path
}

/// A rest-to-rest trapezoidal (or, when too short to reach `velocity`, triangular)
/// profile over `length`: accelerate, cruise, decelerate.
struct Trapezoid {
    length: f64,
    acceleration: f64,
    peak: f64,
    ramp: f64,
    cruise: f64,
    duration: f64,
}

impl Trapezoid {
    fn new(length: f64, velocity: f64, acceleration: f64) -> Trapezoid {
        let ramp = velocity / acceleration;
        let (ramp, cruise, peak) = if acceleration * ramp * ramp >= length {
            let ramp = (length / acceleration).sqrt();
            (ramp, 0.0, acceleration * ramp)
        } else {
            (ramp, (length - acceleration * ramp * ramp) / velocity, velocity)
        };
        Trapezoid { length, acceleration, peak, ramp, cruise, duration: 2.0 * ramp + cruise }
    }

    /// Distance covered at time `t`.
    fn at(&self, t: f64) -> f64 {
        let (a, ramp) = (self.acceleration, self.ramp);
        if t < ramp {
            0.5 * a * t * t
        } else if t < ramp + self.cruise {
            0.5 * a * ramp * ramp + self.peak * (t - ramp)
        } else {
            let r = (self.duration - t).max(0.0);
            self.length - 0.5 * a * r * r
        }
    }
}

/// Samples of a path timed within per-joint velocity and acceleration limits: each
/// segment is a synchronized trapezoid (all joints start and stop together), at rest at
/// every waypoint. Returns (time s, configuration) every `dt_s`.
pub fn time_parameterize(path: &[Q], velocity: &[f64; 6], acceleration: &[f64; 6], dt_s: f64) -> Vec<(f64, Q)> {
    let mut out = Vec::new();
    let mut t0 = 0.0;
    if let Some(first) = path.first() {
        out.push((0.0, *first));
    }
    for w in path.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        // The slowest joint sets the segment's duration; the profile of s in [0, 1] is a
        // trapezoid whose peak rate and acceleration no joint exceeds.
        let (mut vmax, mut amax) = (f64::INFINITY, f64::INFINITY);
        for j in 0..6 {
            let d = (b[j] - a[j]).abs();
            if d > 1e-12 {
                vmax = vmax.min(velocity[j] / d);
                amax = amax.min(acceleration[j] / d);
            }
        }
        if !vmax.is_finite() {
            continue;
        }
        let profile = Trapezoid::new(1.0, vmax, amax);
        let total = profile.duration;
        let s_at = |t: f64| profile.at(t);
        let n = (total / dt_s).ceil() as usize;
        for k in 1..=n {
            let t = (k as f64 * dt_s).min(total);
            let q = if k == n { *b } else { std::array::from_fn(|j| a[j] + s_at(t).clamp(0.0, 1.0) * (b[j] - a[j])) };
            out.push((t0 + t, q));
        }
        t0 += total;
    }
    out
}

/// Samples of a dense path (small steps, as a densified route gives) timed as one
/// motion: a single trapezoid in arc length (the largest joint change, rad) whose rate
/// and acceleration no joint exceeds, without stopping at the intermediate points.
/// Returns configurations every `dt_s`, the last one `path`'s end.
pub fn time_parameterize_path(path: &[Q], velocity: f64, acceleration: f64, dt_s: f64) -> Vec<Q> {
    let Some(first) = path.first() else { return Vec::new() };
    let mut arc = vec![0.0];
    for w in path.windows(2) {
        let last = arc[arc.len() - 1];
        arc.push(last + span(&w[0], &w[1]));
    }
    let total = arc[arc.len() - 1];
    if total < 1e-12 {
        return vec![*first];
    }
    let profile = Trapezoid::new(total, velocity, acceleration);
    let duration = profile.duration;
    let s_at = |t: f64| profile.at(t);
    let n = (duration / dt_s).ceil().max(1.0) as usize;
    let mut out = Vec::with_capacity(n + 1);
    let mut seg = 0;
    for k in 0..=n {
        let s = s_at((k as f64 * dt_s).min(duration)).clamp(0.0, total);
        while seg + 2 < arc.len() && arc[seg + 1] < s {
            seg += 1;
        }
        let (a, b) = (arc[seg], arc[seg + 1]);
        let u = if b - a > 1e-12 { ((s - a) / (b - a)).clamp(0.0, 1.0) } else { 1.0 };
        out.push(std::array::from_fn(|j| path[seg][j] + u * (path[seg + 1][j] - path[seg][j])));
    }
    if let (Some(last), Some(end)) = (out.last_mut(), path.last()) {
        *last = *end;
    }
    out
}
