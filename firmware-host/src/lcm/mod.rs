//! LCM: message types wire-compatible with `lcm-gen` ([`types`]). The UDP multicast
//! transport and the publisher (issue "firmware-host: LCM interface and real-time HIL
//! operator takeover") are still to come.

pub mod types;
