//! The robot process of a dual-arm Piper ALOHA station.
//!
//! - [`protocol`]: every Piper protocol-v2 CAN frame the driver and the emulator use,
//!   encoded and decoded with exact units; malformed frames are errors, never panics.
//! - [`can`]: the bus seam ([`can::CanBus`]), with the Linux `socketcan` backend for the
//!   robot, an emulated bus over Unix datagram sockets for tests and emulation, and
//!   candump log replay.
//! - [`driver`]: the arm driver implementing [`control::Robot`] over two buses.
//! - [`emulator`]: both arms emulated frame for frame, moving like the twin, with fault
//!   injection.
//! - [`hil_recording`]: HIL episodes (policy and operator segments, marks) as LeRobot datasets.
//! - [`operator`]: keyboard and foot-pedal input, and the trials of an evaluation run.
//! - [`campaign`]: a scene's subtasks x trials (or a HIL quota) as one resumable plan.
//! - [`session`]: the loop driving the station from a waypoint script, with its report.
//! - [`probe`]: the bring-up check that never enables or moves a drive.
//! - [`lcm`]: LCM message types wire-compatible with lcm-gen.
//! - [`config`]: the TOML files of `firmware-host run` and `firmware-host emulate`.
#![warn(missing_docs)]

pub mod campaign;
pub mod can;
pub mod config;
pub mod driver;
pub mod emulator;
pub mod hil_recording;
pub mod lcm;
pub mod operator;
pub mod probe;
pub mod protocol;
pub mod session;
pub mod soak;
pub mod vision;
