//! LCM: message types wire-compatible with `lcm-gen` ([`types`]) and the UDP multicast
//! transport ([`udpm`]). Publishing the robot from `firmware-host run` and the HIL
//! operator takeover come with the issue "firmware-host: LCM interface and real-time HIL
//! operator takeover".

pub mod types;
pub mod udpm;
