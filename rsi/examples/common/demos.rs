//! A collection's accepted demonstrations of one subtask, for the diagnostic examples
//! (`#[path]`-included: an example is its own crate).

use std::path::Path;

use anyhow::{Context, Result, bail};
use control::Arm;
use nalgebra::Vector3;
use record::RecordedFrame;
use record::lerobot::Dataset;
use sim_twin::Station;

/// One accepted demonstration and where its reach ends.
pub struct Demonstration {
    /// Episode index in the dataset.
    pub index: u64,
    /// The reset group's offset, (x, y) m, world frame.
    pub offset: [f64; 2],
    /// Its frames, images included.
    pub frames: Vec<RecordedFrame>,
    /// The first frame whose action commands a gripper shut.
    pub close: usize,
    /// The arm of that gripper.
    pub arm: Arm,
}

/// Visits the demonstrations of `task` in `data` (opened from `root`) in the order of
/// its `attempts.jsonl`, each with the offset of reset group `group`; one that never
/// closes a gripper is left out. `visit` returns false to stop.
pub fn for_each_demonstration(
    data: &Dataset,
    root: &Path,
    task: &str,
    group: &str,
    mut visit: impl FnMut(Demonstration) -> Result<bool>,
) -> Result<()> {
    let attempts = std::fs::read_to_string(root.join("attempts.jsonl")).context("attempts.jsonl")?;
    for line in attempts.lines() {
        let a: serde_json::Value = serde_json::from_str(line)?;
        let (Some(index), true) = (a["episode_index"].as_u64(), a["task"] == task) else { continue };
        let offset = &a["reset"][group];
        let (Some(dx), Some(dy)) = (offset[0].as_f64(), offset[1].as_f64()) else { bail!("no reset {group}") };
        let frames = data.read_episode(index)?;
        let Some((close, arm)) = frames.iter().enumerate().find_map(|(k, f)| {
            if f.action[13] < 0.5 {
                Some((k, Arm::Right))
            } else if f.action[6] < 0.5 {
                Some((k, Arm::Left))
            } else {
                None
            }
        }) else {
            continue;
        };
        if !visit(Demonstration { index, offset: [dx, dy], frames, close, arm })? {
            break;
        }
    }
    Ok(())
}

/// Where the tool point of `arm` is with the joint state `q` (rad), world frame, m.
pub fn tool_point(station: &Station, q: &[f32; 14], arm: Arm) -> Vector3<f64> {
    let q = control::JointVector(q.map(f64::from));
    (station.mount(arm) * station.model.forward_kinematics(&Station::arm_joints(&q, arm), 0.0).tcp).translation.vector
}
