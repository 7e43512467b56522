//! `firmware-host bench`: the robot process's figures, each printing a table and, last,
//! a JSON line.
//!
//! - [`can`] (`firmware-host bench`): the CAN path's latency and the loop rates both
//!   arms sustain;
//! - [`cameras`] (`firmware-host bench cameras`): the camera path's latency, dropped
//!   frames and CPU, with the recorder and the policy bridge on;
//! - [`live`] (`firmware-host bench live`): the loop's period error without the live
//!   view, with it, with a reading and with a stalled Foxglove client.

pub mod cameras;
pub mod can;
pub mod live;

/// The value at quantile `p` of sorted `values` (nearest rank; 0 when empty).
pub(crate) fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}
