//! Motion for EmbodiRSI (paper sec. 3.2, appendix B.2): the trajectory agent's tools.
//!
//! - [`collision`]: a collision world built from the twin's scene and the robot's own
//!   collision geometry, posed at any joint configuration by the arm model's forward
//!   kinematics: clearance of a configuration and of a joint-space segment.
//!
//! - [`kinematics`]: the arm models' FK and IK with planning tolerances (1e-7 m) and seeds.
//! - [`planner`]: RRT-Connect in joint space, shortcut smoothing, time parameterization
//!   within the joint velocity and acceleration limits.
//!
//! - [`tasks`]: task compilation: the ordered subtasks, resolved, each with its arm.
//!
//! Kinematics (FK, multi-seed damped-least-squares IK within the joint limits) lives
//! beside the arm models in `sim_twin::model`. Grasp candidates,
//! object routes, whole-program sequential planning and validated demonstrations are
//! still to come.
#![warn(missing_docs)]

pub mod collision;
pub mod kinematics;
pub mod planner;
pub mod tasks;
