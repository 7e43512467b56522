//! Motion for EmbodiRSI (paper sec. 3.2, appendix B.2): the trajectory agent's tools,
//! from a subtask to validated expert demonstrations.
//!
//! - [`kinematics`]: the arm models' FK and IK (`sim_twin::model`) with planning
//!   tolerances and seeds.
//! - [`collision`]: a collision world built from the twin's scene and the robot's own
//!   collision geometry, posed at any joint configuration by forward kinematics.
//! - [`tasks`]: task compilation: the ordered subtasks, each with its arm.
//! - [`grasps`]: grasp candidates per object shape, screened (quality, reach, clearance).
//! - [`routes`]: object routes (lift, bypass, pre-place, place), densified; the grasp
//!   projected along them; bounded place adjustments.
//! - [`program`]: the stored waypoint program of a subtask and its re-grounding;
//!   [`authoring`] makes one on the nominal scene.
//! - [`planner`]: RRT-Connect in joint space, shortcut smoothing, time parameterization.
//! - [`sequencer`]: sequential planning of a re-grounded program into 50 Hz targets.
//! - [`validate`]: the planning validators of eq. accept (swept mesh, route review,
//!   sequential motion); [`execute`] the fourth (execution in the twin through the
//!   control loop).
//! - [`perturb`]: DART-style detours of a demonstration's reach (clean labels).
//! - [`demo`]: attempts: reset, re-ground, plan, validate, repair, execute; replay.
//!
//! Frames: world (z up, table top at z = 0) unless a name says otherwise; object frames
//! sit at the centre of the object's bottom face; tool frames have z along the approach
//! and x along the finger travel. Units: m, rad, s.
//!
//! Left out: the second arm is not a moving obstacle (it holds its home pose, folded
//! away from the table, during a single-arm subtask), and the collision world is the
//! scene as measured when the attempt starts.
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod authoring;
pub mod collision;
pub mod demo;
pub mod execute;
pub mod grasps;
pub mod kinematics;
pub mod perturb;
pub mod planner;
pub mod program;
pub mod routes;
pub mod sequencer;
pub mod tasks;
pub mod validate;
