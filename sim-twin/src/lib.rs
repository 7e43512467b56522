//! rapier3d simulation twin of a dual-arm ALOHA station.
//!
//! The twin implements [`control::Robot`], so the control loop drives it exactly
//! as it drives the CAN arms. Arm models come from URDF ([`model`]).
#![warn(missing_docs)]

pub mod error;
pub mod model;
pub mod scene;

pub use error::{Result, TwinError};
pub use model::{ArmKind, ArmModel};
