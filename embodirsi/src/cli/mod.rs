//! One module per command: each holds its arguments (clap) beside its handler, which
//! checks them and calls the library crates. `main.rs` only parses and dispatches.

pub mod bench;
pub mod collect;
pub mod dataset;
pub mod eval;
pub mod kin;
pub mod learn;
pub mod real2sim;
pub mod report;
pub mod rsi;
pub mod scene;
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

/// `--threads`: the count given (at least 1), or every core.
pub fn threads(requested: Option<usize>) -> Result<usize> {
    match requested {
        Some(0) => bail!("--threads: 0 is invalid, expected at least 1"),
        Some(n) => Ok(n),
        None => Ok(std::thread::available_parallelism().map_or(1, |n| n.get())),
    }
}

/// `--temporal-ensemble`: the weight decay per 50 Hz step, or `off` (`None`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnsembleFlag(pub Option<f64>);

/// Parses `--temporal-ensemble`.
pub(crate) fn parse_ensemble(s: &str) -> Result<EnsembleFlag, String> {
    if s.eq_ignore_ascii_case("off") {
        return Ok(EnsembleFlag(None));
    }
    match s.parse::<f64>() {
        Ok(m) if m.is_finite() && m >= 0.0 => Ok(EnsembleFlag(Some(m))),
        _ => Err(format!("{s:?} is invalid, expected `off` or a decay per step >= 0 (ACT: 0.01)")),
    }
}
