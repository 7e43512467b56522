//! `embodirsi bench sim`: physics steps per second of a scene, servo-driven arms against the
//! multibody-motor arms (the direct rapier formulation) in the same run.

use std::time::Instant;

use anyhow::Result;
use control::{JointCommand, Robot};
use serde::Serialize;
use sim_twin::physics::arm::ArmDrive;
use sim_twin::twin::PHYSICS_DT_S;
use sim_twin::{ArmKind, Scene, Station, Twin};

/// Figures of one drive.
#[derive(Clone, Debug, Serialize)]
pub struct SimFigures {
    /// Arm drive.
    pub drive: ArmDrive,
    /// Physics steps run.
    pub steps: u64,
    /// Physics steps per wall second (one core).
    pub steps_per_s: f64,
    /// Simulated seconds per wall second.
    pub real_time_factor: f64,
    /// Mean wall time of one step, us.
    pub mean_step_us: f64,
}

/// Result of the benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct SimBenchReport {
    /// Scene id.
    pub scene: String,
    /// Arm model.
    pub arm: ArmKind,
    /// Physics step, ms.
    pub step_ms: f64,
    /// Bodies and colliders in the world.
    pub bodies: usize,
    /// Colliders in the world.
    pub colliders: usize,
    /// The servo drive (default).
    pub servo: SimFigures,
    /// The multibody-motor drive.
    pub motors: SimFigures,
    /// servo steps/s over motors steps/s.
    pub speedup: f64,
}

/// Runs `seconds` of simulated time per drive, both arms swaying so contacts and
/// joints are exercised; sleeping is off for every body.
pub fn run(scene: &Scene, arm: ArmKind, seed: u64, seconds: f64) -> Result<SimBenchReport> {
    let mut figures = Vec::new();
    let mut sizes = (0, 0);
    for drive in [ArmDrive::Servo, ArmDrive::Motors] {
        let mut station = Station::new(arm)?;
        station.drive = drive;
        let mut twin = Twin::new(scene.clone(), station, seed)?;
        sizes = (twin.physics().bodies.len(), twin.physics().colliders.len());
        let steps = (seconds / PHYSICS_DT_S).ceil() as u64;
        let home = twin.station().home;
        let t0 = Instant::now();
        for k in 0..steps {
            let t = k as f64 * PHYSICS_DT_S;
            let mut target = home;
            for base in [0, 7] {
                target[base + 1] = home[base + 1] + 0.5 + 0.3 * (t * 1.3).sin();
                target[base + 2] = home[base + 2] - 0.5 - 0.3 * (t * 1.1).sin();
                target[base + 6] = 0.5 + 0.5 * (t * 2.0).cos();
            }
            twin.write_command(&JointCommand::position(target)).map_err(|e| anyhow::anyhow!("{e}"))?;
            twin.step();
        }
        let wall = t0.elapsed().as_secs_f64();
        figures.push(SimFigures {
            drive,
            steps,
            steps_per_s: steps as f64 / wall,
            real_time_factor: steps as f64 * PHYSICS_DT_S / wall,
            mean_step_us: wall * 1e6 / steps as f64,
        });
    }
    let motors = figures.pop().ok_or_else(|| anyhow::anyhow!("no motor run"))?;
    let servo = figures.pop().ok_or_else(|| anyhow::anyhow!("no servo run"))?;
    Ok(SimBenchReport {
        scene: scene.spec.name.clone(),
        arm,
        step_ms: PHYSICS_DT_S * 1e3,
        bodies: sizes.0,
        colliders: sizes.1,
        speedup: servo.steps_per_s / motors.steps_per_s,
        servo,
        motors,
    })
}

/// The readable table.
pub fn table(r: &SimBenchReport) -> String {
    let mut out = format!(
        "scene {} with two {} arms: {} bodies, {} colliders, {:.0} ms steps, sleeping off\n\n",
        r.scene,
        r.arm.name(),
        r.bodies,
        r.colliders,
        r.step_ms
    );
    out += &format!("{:<24}{:>16}{:>18}\n", "", "servo arms", "multibody motors");
    out += &format!("{:<24}{:>16}{:>18}\n", "steps", r.servo.steps, r.motors.steps);
    out += &format!("{:<24}{:>16.0}{:>18.0}\n", "physics steps / s", r.servo.steps_per_s, r.motors.steps_per_s);
    out +=
        &format!("{:<24}{:>16.1}{:>18.1}\n", "real-time factor", r.servo.real_time_factor, r.motors.real_time_factor);
    out += &format!("{:<24}{:>16.1}{:>18.1}\n", "mean step (us)", r.servo.mean_step_us, r.motors.mean_step_us);
    out += &format!(
        "\nservo / multibody motors = {:.1}x steps/s (target: >= 30000 steps/s on one core for S1)\n",
        r.speedup
    );
    out
}
