//! LCM: message types wire-compatible with `lcm-gen` ([`types`], `.lcm` files in
//! `firmware-host/lcm/`), the UDP multicast transport ([`udpm`]), and the station on
//! LCM ([`station`]: state out, operator joint commands and takeover / release / e-stop /
//! episode-mark events in, each admitted by [`auth`] only when signed), which
//! `firmware-host run` starts with `[lcm] enabled = true`.
//! Leader arms on CAN are not read yet.

pub mod auth;
pub mod station;
pub mod types;
pub mod udpm;
