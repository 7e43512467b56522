//! Loop configuration: the one place every default is written down, and its validation.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::arbiter::RunMode;
use crate::gates::GateSettings;
use crate::limits::{JointLimits, LimitsError, StationLimits};
use crate::watchdog::StalenessBudget;

/// Highest control rate the loop accepts, Hz.
pub const MAX_RATE_HZ: f64 = 4000.0;

/// Configuration of the control loop, as read from TOML (every field optional).
///
/// ```toml
/// rate_hz = 500.0            # control tick rate, Hz (1 kHz holds)
/// mode = "sim_collection"    # sim_collection | hil_collection | evaluation
/// [chunks]
/// rate_hz = 50.0             # policy step rate of action chunks, Hz
/// blend_s = 0.06             # cross-fade when a new chunk takes over, s
/// [handover]
/// blend_s = 0.3              # blend between sources, s
/// [watchdog.policy]
/// hold_after_s = 0.1         # stale for this long: hold at the last safe target
/// stop_after_s = 1.0         # stale for this long: controlled stop
/// [gates]
/// recover_confidence = 0.7
/// complete_confidence = 0.7
/// cooldown_s = 2.0
/// max_recoveries_per_episode = 3
/// [limits.left.elbow]        # per joint: min, max, velocity, acceleration, optional jerk
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopConfig {
    /// Control tick rate, Hz. Default 500.
    pub rate_hz: f64,
    /// What the loop is for. Default sim collection.
    pub mode: RunMode,
    /// Action-chunk execution.
    pub chunks: ChunkConfig,
    /// Handover between sources.
    pub handover: HandoverConfig,
    /// Staleness budgets.
    pub watchdog: WatchdogConfig,
    /// Monitor gates.
    pub gates: GateConfig,
    /// Joint limits. Default: AgileX Piper on both arms.
    pub limits: StationLimits,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            rate_hz: 500.0,
            mode: RunMode::SimCollection,
            chunks: ChunkConfig::default(),
            handover: HandoverConfig::default(),
            watchdog: WatchdogConfig::default(),
            gates: GateConfig::default(),
            limits: StationLimits::default(),
        }
    }
}

/// Action-chunk execution settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChunkConfig {
    /// Policy step rate, Hz (ALOHA: 50).
    pub rate_hz: f64,
    /// Cross-fade from the old chunk to a new one, s.
    pub blend_s: f64,
}

impl Default for ChunkConfig {
    fn default() -> Self {
        ChunkConfig { rate_hz: crate::lockstep::POLICY_RATE_HZ, blend_s: 0.06 }
    }
}

/// Handover settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HandoverConfig {
    /// Blend window from the outgoing to the incoming command, s.
    pub blend_s: f64,
}

impl Default for HandoverConfig {
    fn default() -> Self {
        HandoverConfig { blend_s: 0.3 }
    }
}

/// Staleness budgets of one source, s, from the end of its last valid target.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BudgetConfig {
    /// Hold at the last safe target after this long.
    pub hold_after_s: f64,
    /// Controlled stop after this long (> `hold_after_s`).
    pub stop_after_s: f64,
}

/// Staleness budgets per source.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogConfig {
    /// Policy chunks. Default hold 0.1 s, stop 1.0 s.
    pub policy: BudgetConfig,
    /// Recovery chunks. Default hold 0.1 s, stop 1.0 s.
    pub recovery: BudgetConfig,
    /// Operator samples. Default hold 0.05 s, stop 0.5 s.
    pub operator: BudgetConfig,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        WatchdogConfig {
            policy: BudgetConfig { hold_after_s: 0.1, stop_after_s: 1.0 },
            recovery: BudgetConfig { hold_after_s: 0.1, stop_after_s: 1.0 },
            operator: BudgetConfig { hold_after_s: 0.05, stop_after_s: 0.5 },
        }
    }
}

/// Monitor gate settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GateConfig {
    /// Least confidence in [0, 1] for a recover decision.
    pub recover_confidence: f32,
    /// Least confidence in [0, 1] for a complete decision.
    pub complete_confidence: f32,
    /// Least time from the end of one recovery to the next, s.
    pub cooldown_s: f64,
    /// Most recoveries per episode.
    pub max_recoveries_per_episode: u32,
}

impl Default for GateConfig {
    fn default() -> Self {
        GateConfig { recover_confidence: 0.7, complete_confidence: 0.7, cooldown_s: 2.0, max_recoveries_per_episode: 3 }
    }
}

/// A configuration that failed validation.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A field has a value outside its range.
    #[error("{field}: {value} is invalid, expected {expected}")]
    Field {
        /// Dotted config path of the field.
        field: &'static str,
        /// The value given.
        value: f64,
        /// What is allowed.
        expected: &'static str,
    },
    /// A joint limit is invalid.
    #[error(transparent)]
    Limits(#[from] LimitsError),
    /// The TOML text did not parse or has unknown fields.
    #[cfg(feature = "std")]
    #[error("{0}")]
    Toml(std::string::String),
}

/// The validated loop settings, times in ns.
#[derive(Clone, Debug)]
pub struct LoopSettings {
    /// Tick period, ns.
    pub period_ns: u64,
    /// Run mode.
    pub mode: RunMode,
    /// Policy step period, ns.
    pub chunk_step_ns: u64,
    /// Chunk cross-fade, ns.
    pub chunk_blend_ns: u64,
    /// Handover blend, ns.
    pub handover_blend_ns: u64,
    /// Policy staleness budget.
    pub policy_budget: StalenessBudget,
    /// Recovery staleness budget.
    pub recovery_budget: StalenessBudget,
    /// Operator staleness budget.
    pub operator_budget: StalenessBudget,
    /// Gates.
    pub gates: GateSettings,
    /// Joint limits.
    pub limits: JointLimits,
}

fn seconds_to_ns(field: &'static str, s: f64, expected: &'static str, allow_zero: bool) -> Result<u64, ConfigError> {
    if !s.is_finite() || s < 0.0 || (!allow_zero && s == 0.0) || s > 1e6 {
        return Err(ConfigError::Field { field, value: s, expected });
    }
    Ok(libm::round(s * 1e9) as u64)
}

fn budget(name: [&'static str; 2], b: &BudgetConfig) -> Result<StalenessBudget, ConfigError> {
    let hold_after_ns = seconds_to_ns(name[0], b.hold_after_s, "a time in s > 0", false)?;
    let stop_after_ns = seconds_to_ns(name[1], b.stop_after_s, "a time in s > 0", false)?;
    if stop_after_ns <= hold_after_ns {
        return Err(ConfigError::Field {
            field: name[1],
            value: b.stop_after_s,
            expected: "greater than hold_after_s",
        });
    }
    Ok(StalenessBudget { hold_after_ns, stop_after_ns })
}

impl LoopConfig {
    /// Parses TOML text; unknown fields and wrong types are errors that name the field.
    #[cfg(feature = "std")]
    pub fn from_toml_str(text: &str) -> Result<LoopConfig, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Toml(std::string::ToString::to_string(&e)))
    }

    /// Checks every field and converts to the loop's settings.
    pub fn validate(&self) -> Result<LoopSettings, ConfigError> {
        let rate = self.rate_hz;
        if !(1.0..=MAX_RATE_HZ).contains(&rate) {
            return Err(ConfigError::Field { field: "rate_hz", value: rate, expected: "a rate in 1..=4000 Hz" });
        }
        let chunk_rate = self.chunks.rate_hz;
        if !chunk_rate.is_finite() || chunk_rate < 1.0 || chunk_rate > rate {
            return Err(ConfigError::Field {
                field: "chunks.rate_hz",
                value: chunk_rate,
                expected: "a rate >= 1 Hz and <= rate_hz",
            });
        }
        let g = &self.gates;
        for (field, c) in
            [("gates.recover_confidence", g.recover_confidence), ("gates.complete_confidence", g.complete_confidence)]
        {
            if !(0.0..=1.0).contains(&c) {
                return Err(ConfigError::Field { field, value: c as f64, expected: "a confidence in [0, 1]" });
            }
        }
        let w = &self.watchdog;
        Ok(LoopSettings {
            period_ns: libm::round(1e9 / rate) as u64,
            mode: self.mode,
            chunk_step_ns: libm::round(1e9 / chunk_rate) as u64,
            chunk_blend_ns: seconds_to_ns("chunks.blend_s", self.chunks.blend_s, "a time in s >= 0", true)?,
            handover_blend_ns: seconds_to_ns("handover.blend_s", self.handover.blend_s, "a time in s >= 0", true)?,
            policy_budget: budget(["watchdog.policy.hold_after_s", "watchdog.policy.stop_after_s"], &w.policy)?,
            recovery_budget: budget(["watchdog.recovery.hold_after_s", "watchdog.recovery.stop_after_s"], &w.recovery)?,
            operator_budget: budget(["watchdog.operator.hold_after_s", "watchdog.operator.stop_after_s"], &w.operator)?,
            gates: GateSettings {
                recover_confidence: g.recover_confidence,
                complete_confidence: g.complete_confidence,
                cooldown_ns: seconds_to_ns("gates.cooldown_s", g.cooldown_s, "a time in s >= 0", true)?,
                max_recoveries_per_episode: g.max_recoveries_per_episode,
            },
            limits: self.limits.to_joint_limits()?,
        })
    }
}

impl fmt::Display for LoopSettings {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} Hz, {:?}", 1e9 / self.period_ns as f64, self.mode)
    }
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;
    use std::string::ToString;

    #[test]
    fn defaults_validate() {
        let s = LoopConfig::default().validate().unwrap();
        assert_eq!(s.period_ns, 2_000_000);
        assert_eq!(s.chunk_step_ns, crate::POLICY_STEP_NS);
    }

    #[test]
    fn an_unknown_field_is_named() {
        let err = LoopConfig::from_toml_str("rate_hz = 1000.0\n[gates]\ncooldown = 1.0\n").unwrap_err();
        let text = err.to_string();
        assert!(text.contains("cooldown"), "{text}");
    }

    #[test]
    fn an_invalid_rate_is_named() {
        let cfg = LoopConfig::from_toml_str("rate_hz = 0.0").unwrap();
        let text = cfg.validate().unwrap_err().to_string();
        assert!(text.starts_with("rate_hz: 0 is invalid"), "{text}");
    }

    #[test]
    fn limits_with_min_above_max_are_named() {
        let text = "[limits.left.shoulder]\nmin = 1.0\nmax = 0.0\nvelocity = 1.0\nacceleration = 1.0\n";
        let err = LoopConfig::from_toml_str(text).unwrap().validate().unwrap_err().to_string();
        assert_eq!(err, "limits.left.shoulder: min (1) is greater than max (0)");
    }

    #[test]
    fn stop_budget_must_exceed_hold_budget() {
        let text = "[watchdog.policy]\nhold_after_s = 0.5\nstop_after_s = 0.2\n";
        let err = LoopConfig::from_toml_str(text).unwrap().validate().unwrap_err().to_string();
        assert!(err.starts_with("watchdog.policy.stop_after_s"), "{err}");
    }
}
