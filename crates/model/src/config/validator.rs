//! The collector of rule violations that every section's rules write to,
//! with the checks they share (finite, > 0, a range, a physical bound).

use std::fmt;

use super::{Compact, ConfigError, ConfigErrors};

/// The unit of a force key in a range message.
pub(super) const N: &str = "N";
/// The unit of a torque key in a range message.
pub(super) const NM: &str = "N·m";
/// The unit of a voltage key in a range message.
pub(super) const V: &str = "V";
/// Why a force key has its range.
pub(super) const SENSOR: &str = "within the force sensor's range";

/// Collects rule violations.
#[derive(Default)]
pub(super) struct Validator(pub(super) Vec<ConfigError>);

impl Validator {
    pub(super) fn fail(&mut self, key: &str, value: impl fmt::Debug, rule: impl Into<String>) {
        self.0.push(ConfigError::invalid(key, value, rule));
    }
    pub(super) fn finite(&mut self, key: &str, x: f64) {
        if !x.is_finite() {
            self.fail(key, x, "must be finite");
        }
    }
    pub(super) fn positive(&mut self, key: &str, x: f64) {
        if !(x.is_finite() && x > 0.0) {
            self.fail(key, x, "must be > 0");
        }
    }
    pub(super) fn non_negative(&mut self, key: &str, x: f64) {
        if !(x.is_finite() && x >= 0.0) {
            self.fail(key, x, "must be >= 0");
        }
    }
    pub(super) fn finite_nonzero(&mut self, key: &str, x: f64) {
        if !(x.is_finite() && x != 0.0) {
            self.fail(key, x, "must be finite and non-zero");
        }
    }
    /// `x` in [lo, hi] (`unit`, `what` for the message), unless an earlier
    /// rule already refused `key`.
    pub(super) fn bounded(&mut self, key: &str, x: f64, lo: f64, hi: f64, unit: &str, what: &str) {
        if self.0.iter().any(|e| e.key() == key) || (x.is_finite() && x >= lo && x <= hi) {
            return;
        }
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        self.fail(
            key,
            x,
            format!(
                "must be in [{}, {}]{unit} ({what})",
                Compact(lo),
                Compact(hi)
            ),
        );
    }
    pub(super) fn range(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x >= lo && x <= hi) {
            self.fail(key, x, format!("must be in [{lo}, {hi}]"));
        }
    }
    pub(super) fn finish(self) -> Result<(), ConfigErrors> {
        if self.0.is_empty() {
            Ok(())
        } else {
            Err(ConfigErrors(self.0))
        }
    }
}
