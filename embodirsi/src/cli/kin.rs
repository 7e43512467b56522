//! `embodirsi kin fk`.

use anyhow::{Result, bail};
use clap::Subcommand;

use super::emit;

#[derive(Subcommand, Debug)]
pub enum Kin {
    /// Prints the gripper pose (tool point between the finger pads) and the flange pose
    /// in the arm's base frame as JSON: position in metres, quaternion (w, x, y, z).
    Fk(FkArgs),
}

#[derive(clap::Args, Debug)]
pub struct FkArgs {
    /// Arm model: piper (AgileX Piper) or vx300s (ViperX 300 6DoF).
    #[arg(long, default_value = "piper")]
    pub(crate) arm: String,
    /// Six joint angles in rad, waist to wrist_rotate, comma separated (e.g. 0,1.2,-1,0,0.3,0).
    #[arg(long, value_delimiter = ',', required = true, allow_negative_numbers = true)]
    pub(crate) joints: Vec<f64>,
    /// Gripper opening, 0 = closed .. 1 = open.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) gripper: f64,
}

pub fn kin_fk(args: &FkArgs) -> Result<bool> {
    let model = sim_twin::ArmKind::from_name(&args.arm)?.load()?;
    let q: [f64; 6] =
        args.joints.as_slice().try_into().map_err(|_| {
            anyhow::anyhow!("--joints: expected 6 angles (waist..wrist_rotate), got {}", args.joints.len())
        })?;
    for (i, (angle, joint)) in q.iter().zip(&model.joints).enumerate() {
        if !angle.is_finite() {
            bail!("--joints: angle {} ({}) is not a number", i + 1, joint.name);
        }
        if *angle < joint.lower || *angle > joint.upper {
            eprintln!("warning: {} = {angle} rad is outside its limits [{}, {}]", joint.name, joint.lower, joint.upper);
        }
    }
    if !(0.0..=1.0).contains(&args.gripper) {
        bail!("--gripper: {} is invalid, expected an opening in [0, 1]", args.gripper);
    }
    let pose = model.forward_kinematics(&q, args.gripper);
    let frame = |p: &nalgebra::Isometry3<f64>| {
        let t = p.translation.vector;
        let r = p.rotation;
        serde_json::json!({"position_m": [t.x, t.y, t.z], "quaternion_wxyz": [r.w, r.i, r.j, r.k]})
    };
    let out = serde_json::json!({
        "arm": args.arm,
        "frame": "base",
        "joints_rad": q,
        "gripper": args.gripper,
        "tcp": frame(&pose.tcp),
        "flange": frame(&pose.links[6]),
    });
    emit(&serde_json::to_string(&out)?);
    Ok(true)
}
