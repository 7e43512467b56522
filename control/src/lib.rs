//! Real-time control core of the EmbodiRSI runtime for a 14-DoF dual-arm ALOHA.
//!
//! The [`Robot`] trait is the seam that the CAN driver and the simulation twin
//! both implement; a [`Pacer`] decides when ticks start (wall clock on hardware,
//! lockstep in the twin); [`ControlLoop::tick`] reads the robot, takes inputs from
//! bounded lock-free queues ([`LoopChannels`]), arbitrates between sources
//! ([`Arbiter`]), applies the monitor [`Gates`] and the [`Watchdog`], limits the
//! command ([`Limiter`]) and writes it. A tick allocates nothing and never panics.
//!
//! Units are SI (rad, rad/s, N*m, ns for loop time); grippers are normalized
//! opening, 0 = closed .. 1 = open. Joint order is ALOHA's: left
//! `[waist, shoulder, elbow, forearm_roll, wrist_angle, wrist_rotate, gripper]`, then right.
//!
//! Without the default `std` feature the crate is `no_std` (no wall-clock pacer,
//! no real-time thread setup, no TOML parsing).
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]

#[cfg(all(test, not(feature = "std")))]
extern crate std;

pub mod arbiter;
#[cfg(feature = "std")]
pub mod bench;
pub mod channels;
pub mod chunk_scheduler;
pub mod command;
pub mod config;
pub mod control_loop;
#[cfg(feature = "std")]
pub mod cpu_time;
pub mod events;
pub mod gates;
pub mod ideal_robot;
pub mod joint;
pub mod limiter;
pub mod limits;
pub mod lockstep;
pub mod pacer;
pub mod robot;
#[cfg(feature = "std")]
pub mod rt_setup;
pub mod source;
pub mod state;
pub mod timing;
pub mod watchdog;

pub use arbiter::{Arbiter, RunMode};
pub use channels::{ClientPorts, LoopChannels, LoopPorts, OperatorTarget};
pub use chunk_scheduler::{ActionChunk, ChunkScheduler, MAX_CHUNK_LEN};
pub use command::{Gains, JointCommand};
pub use config::{ConfigError, LoopConfig, LoopSettings};
pub use control_loop::ControlLoop;
pub use events::{ControlInput, Event, RejectReason, TickFlags, TickRecord, TimedEvent};
pub use gates::{DecisionKind, GateReason, GateVerdict, Gates, MonitorDecision};
pub use ideal_robot::IdealRobot;
pub use joint::{ARM_DOF, Arm, DOF, JOINT_NAMES, JointMask, JointVector};
pub use limiter::{Interventions, Limiter};
pub use limits::{ArmLimits, JointLimit, JointLimits, StationLimits};
pub use lockstep::{LockstepSession, POLICY_RATE_HZ, POLICY_STEP_NS};
#[cfg(feature = "std")]
pub use pacer::WallClockPacer;
pub use pacer::{LockstepPacer, Pacer, TickStart};
pub use robot::{FaultSet, Robot};
pub use source::{Source, StopCause};
pub use state::RobotState;
pub use timing::{DurationHistogram, LoopTiming};
pub use watchdog::{Staleness, Watchdog};
