//! rapier3d simulation twin of a dual-arm ALOHA station.
//!
//! The twin ([`Twin`]) implements [`control::Robot`], so the control loop drives it
//! exactly as it drives the CAN arms; in lockstep the loop's ticks advance its
//! physics. Arm models come from URDF ([`model`]), scenes from TOML ([`scene`]),
//! resets are seeded draws inside each reset group's ranges ([`reset_sampler`]), and
//! [`success`] holds the task predicates. Object poses and contacts are for
//! training tools only, never for the policy.
#![warn(missing_docs)]
#![forbid(unsafe_code)]

pub mod bench;
pub mod error;
pub mod model;
pub mod physics;
pub mod real2sim;
pub mod render;
pub mod reset_sampler;
pub mod scene;
pub mod station;
pub mod success;
pub mod twin;

pub use error::{Result, TwinError};
pub use model::{ArmKind, ArmModel};
pub use scene::Scene;
pub use station::Station;
pub use twin::{Twin, TwinSnapshot};

/// Revision of the twin's physics, bumped whenever a change to the simulation (solver
/// settings, contact, joint or shape models) changes what an episode does with the same
/// seed and commands. Results stored on disk and keyed on it (the RSI loop's stages) are
/// redone when it changes, rather than mixed with episodes of another physics.
/// 2: 3 substeps, no CCD pass, boxed faceted hulls, gated finger stops.
pub const PHYSICS_REVISION: u32 = 2;
