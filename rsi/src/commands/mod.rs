//! The implementation of each `embodirsi` command; `main.rs` holds the argument definitions.

pub mod bench;
pub mod collect;
pub mod dataset;
pub mod eval;
pub mod kin;
pub mod learn;
pub mod real2sim;
pub mod rsi;
pub mod sim;

use anyhow::{Result, bail};

/// Writes one line to stdout; a closed pipe (`| head`) ends the output quietly instead of panicking.
pub fn emit(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
}

/// Checks a `--seconds`-style duration: finite, in (0, 3600] s.
pub fn check_seconds(flag: &str, seconds: f64) -> Result<()> {
    if !seconds.is_finite() || seconds <= 0.0 || seconds > 3600.0 {
        bail!("{flag}: {seconds} is invalid, expected a duration in (0, 3600] s");
    }
    Ok(())
}
