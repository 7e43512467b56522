//! `embodirsi bench sim`: physics steps per second of a scene, servo-driven arms against the
//! multibody-motor arms (the direct rapier formulation) in the same run.

use std::time::Instant;

use super::BenchResult;
use crate::physics::arm::ArmDrive;
use crate::twin::PHYSICS_DT_S;
use crate::{ArmKind, Scene, Station, Twin};
use control::{JointCommand, Robot};
use serde::Serialize;

/// Figures of one configuration.
#[derive(Clone, Debug, Serialize)]
pub struct SimFigures {
    /// Arm drive.
    pub drive: ArmDrive,
    /// Solver velocity iterations per step.
    pub solver_iterations: usize,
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
    /// The servo drive, default solver iterations.
    pub servo: SimFigures,
    /// The servo drive, 2 solver iterations (fast, grasps less firm).
    pub servo_fast: SimFigures,
    /// The multibody-motor drive, default solver iterations (the baseline).
    pub motors: SimFigures,
    /// servo steps/s over motors steps/s.
    pub speedup: f64,
    /// servo_fast steps/s over motors steps/s.
    pub fast_speedup: f64,
}

/// Runs `seconds` of simulated time per drive, both arms swaying so contacts and
/// joints are exercised; sleeping is off for every body.
pub fn run(scene: &Scene, arm: ArmKind, seed: u64, seconds: f64) -> BenchResult<SimBenchReport> {
    let mut figures = Vec::new();
    let mut sizes = (0, 0);
    let defaults = crate::station::DEFAULT_SOLVER_ITERATIONS;
    for (drive, iterations) in [(ArmDrive::Servo, defaults), (ArmDrive::Servo, 2), (ArmDrive::Motors, defaults)] {
        let mut station = Station::new(arm)?;
        station.drive = drive;
        station.solver_iterations = iterations;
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
            twin.write_command(&JointCommand::position(target)).map_err(|e| format!("{e}"))?;
            twin.step();
        }
        let wall = t0.elapsed().as_secs_f64();
        figures.push(SimFigures {
            drive,
            solver_iterations: iterations,
            steps,
            steps_per_s: steps as f64 / wall,
            real_time_factor: steps as f64 * PHYSICS_DT_S / wall,
            mean_step_us: wall * 1e6 / steps as f64,
        });
    }
    let motors = figures.pop().ok_or("no motor run")?;
    let servo_fast = figures.pop().ok_or("no fast servo run")?;
    let servo = figures.pop().ok_or("no servo run")?;
    Ok(SimBenchReport {
        scene: scene.spec.name.clone(),
        arm,
        step_ms: PHYSICS_DT_S * 1e3,
        bodies: sizes.0,
        colliders: sizes.1,
        speedup: servo.steps_per_s / motors.steps_per_s,
        fast_speedup: servo_fast.steps_per_s / motors.steps_per_s,
        servo,
        servo_fast,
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
    let cols = [&r.servo, &r.servo_fast, &r.motors];
    out += &format!("{:<24}{:>16}{:>18}{:>18}\n", "", "servo arms", "servo, 2 iters", "multibody motors");
    out += &format!(
        "{:<24}{:>16}{:>18}{:>18}\n",
        "solver iterations", cols[0].solver_iterations, cols[1].solver_iterations, cols[2].solver_iterations
    );
    out += &format!("{:<24}{:>16}{:>18}{:>18}\n", "steps", cols[0].steps, cols[1].steps, cols[2].steps);
    out += &format!(
        "{:<24}{:>16.0}{:>18.0}{:>18.0}\n",
        "physics steps / s", cols[0].steps_per_s, cols[1].steps_per_s, cols[2].steps_per_s
    );
    out += &format!(
        "{:<24}{:>16.1}{:>18.1}{:>18.1}\n",
        "real-time factor", cols[0].real_time_factor, cols[1].real_time_factor, cols[2].real_time_factor
    );
    out += &format!(
        "{:<24}{:>16.1}{:>18.1}{:>18.1}\n",
        "mean step (us)", cols[0].mean_step_us, cols[1].mean_step_us, cols[2].mean_step_us
    );
    out += &format!(
        "\nover the multibody-motor baseline: servo {:.1}x, servo with 2 iterations {:.1}x steps/s\n(target: >= 30000 steps/s on one core for S1)\n",
        r.speedup, r.fast_speedup
    );
    out
}
