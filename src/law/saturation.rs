//! The last stage before the wire: a symmetric clamp of the joint torque and
//! of every piezo voltage to what the motor drive and the amplifiers accept
//! (`control.limits`).
//!
//! Saturation is expected (the ±200 V amplifiers saturate at impact) and is
//! counted, not treated as a fault; requests far beyond the limits are the
//! supervisor's business (`supervisor.torque_fault`, `voltage_fault`).
//! A non-finite request is never passed on and never clamped to a rail: NaN
//! and ±∞ map to 0, the safe value, and are flagged so the caller can latch
//! a fault. Channels at index ≥ m are forced to exactly 0.
//!
//! Two clamps of the piezo voltages are offered:
//! - [`Limits::apply`] clamps every channel on its own (the paper profile,
//!   as published);
//! - [`Limits::apply_direction`] scales the whole voltage vector by one
//!   factor so that its largest channel sits at the limit (the flexlink
//!   profile). A multivariable law spreads one modal command over all
//!   channels; clipping one channel alone turns that command into another
//!   that drives modes it was meant to leave alone, and the resulting
//!   saturated limit cycles were measured (amplifiers at ±200 V for 77 %
//!   of a run). Scaling keeps the direction, so a saturated loop is exactly
//!   the same loop at a lower gain, which the synthesis checks.

use super::{ChannelVector, MAX_CHANNELS};

const _: () = assert!(MAX_CHANNELS <= 32, "voltage_mask is a u32 bit set");

/// Symmetric output limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// |τ| ≤ this [N·m], > 0.
    pub torque: f64,
    /// |v_pa,i| ≤ this [V], > 0.
    pub voltage: f64,
}

/// What the clamp did in one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SaturationReport {
    /// The torque request was beyond ±limit and was clamped.
    pub torque: bool,
    /// Bit i set: channel i's voltage was beyond ±limit and was clamped.
    pub voltage_mask: u32,
    /// Some request was NaN or ±∞ and was replaced by 0.
    pub non_finite: bool,
}

impl SaturationReport {
    /// True if any output was clamped or replaced.
    pub fn any(&self) -> bool {
        self.torque || self.voltage_mask != 0 || self.non_finite
    }

    /// The number of voltage channels clamped.
    pub fn voltage_count(&self) -> u32 {
        self.voltage_mask.count_ones()
    }
}

/// The saturated outputs and what happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Saturated {
    /// τ [N·m], within ±limit, finite.
    pub torque: f64,
    /// v_pa [V], within ±limit, finite, zero beyond the channel count.
    pub v_pa: ChannelVector,
    /// What was clamped.
    pub report: SaturationReport,
}

/// Clamps `x` to ±`limit`; NaN and ±∞ become 0.
/// Returns (value, clamped, non-finite).
#[inline]
fn clamp_safe(x: f64, limit: f64) -> (f64, bool, bool) {
    if !x.is_finite() {
        (0.0, false, true)
    } else if x > limit {
        (limit, true, false)
    } else if x < -limit {
        (-limit, true, false)
    } else {
        (x, false, false)
    }
}

impl Limits {
    /// Clamps the torque request `torque` [N·m] and the first `channels`
    /// voltages of `v_pa` [V]; the rest are set to 0.
    #[inline]
    pub fn apply(&self, torque: f64, v_pa: &ChannelVector, channels: usize) -> Saturated {
        let mut report = SaturationReport::default();
        let (t, clamped, bad) = clamp_safe(torque, self.torque);
        report.torque = clamped;
        report.non_finite |= bad;
        let mut out = ChannelVector::zeros();
        for i in 0..channels.min(MAX_CHANNELS) {
            let (v, clamped, bad) = clamp_safe(v_pa[i], self.voltage);
            out[i] = v;
            if clamped {
                report.voltage_mask |= 1 << i;
            }
            report.non_finite |= bad;
        }
        Saturated {
            torque: t,
            v_pa: out,
            report,
        }
    }
}

impl Limits {
    /// As [`Limits::apply`], but the first `channels` voltages are scaled
    /// together by s = min(1, limit / max|v_i|), which keeps the direction
    /// of the voltage vector; every channel at or beyond the limit before
    /// scaling is flagged. A non-finite channel is replaced by 0 (and
    /// flagged) before the scale is taken.
    #[inline]
    pub fn apply_direction(&self, torque: f64, v_pa: &ChannelVector, channels: usize) -> Saturated {
        let mut report = SaturationReport::default();
        let (t, clamped, bad) = clamp_safe(torque, self.torque);
        report.torque = clamped;
        report.non_finite |= bad;
        let m = channels.min(MAX_CHANNELS);
        let mut out = ChannelVector::zeros();
        let mut peak = 0.0f64;
        for i in 0..m {
            let x = v_pa[i];
            if x.is_finite() {
                out[i] = x;
                peak = peak.max(x.abs());
            } else {
                report.non_finite = true;
            }
        }
        if peak > self.voltage {
            let s = self.voltage / peak;
            for i in 0..m {
                if out[i].abs() > self.voltage {
                    report.voltage_mask |= 1 << i;
                }
                // Exactly at the rail for the largest channel, never beyond.
                out[i] = (out[i] * s).clamp(-self.voltage, self.voltage);
            }
        }
        Saturated {
            torque: t,
            v_pa: out,
            report,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: Limits = Limits {
        torque: 5.0,
        voltage: 200.0,
    };

    fn cv(v: &[f64]) -> ChannelVector {
        ChannelVector::from_fn(|i, _| v.get(i).copied().unwrap_or(0.0))
    }

    #[test]
    fn inside_limits_passes_through() {
        let s = LIM.apply(-4.9, &cv(&[199.0, -200.0, 0.0]), 3);
        assert_eq!(s.torque, -4.9);
        assert_eq!(s.v_pa, cv(&[199.0, -200.0, 0.0]));
        assert!(!s.report.any());
    }

    #[test]
    fn clamps_symmetrically_and_flags_channels() {
        // τ = 7 → 5; v = [250, −300, 100, 50] → [200, −200, 100, 50],
        // channels 0 and 1 flagged (mask 0b11).
        let s = LIM.apply(7.0, &cv(&[250.0, -300.0, 100.0, 50.0]), 4);
        assert_eq!(s.torque, 5.0);
        assert_eq!(s.v_pa, cv(&[200.0, -200.0, 100.0, 50.0]));
        assert!(s.report.torque);
        assert_eq!(s.report.voltage_mask, 0b11);
        assert_eq!(s.report.voltage_count(), 2);
        assert!(!s.report.non_finite);
        let s = LIM.apply(-1e9, &cv(&[]), 0);
        assert_eq!(s.torque, -5.0);
    }

    #[test]
    fn nan_and_infinity_map_to_zero() {
        let s = LIM.apply(
            f64::NAN,
            &cv(&[f64::INFINITY, f64::NEG_INFINITY, f64::NAN, 1.0]),
            4,
        );
        assert_eq!(s.torque, 0.0);
        assert_eq!(s.v_pa, cv(&[0.0, 0.0, 0.0, 1.0]));
        assert!(s.report.non_finite);
        assert!(!s.report.torque);
        assert_eq!(s.report.voltage_mask, 0);
        assert!(s.report.any());
    }

    #[test]
    fn unused_channels_are_zeroed() {
        // m = 2: channels 2.. are dropped even if they hold garbage.
        let s = LIM.apply(0.0, &cv(&[1.0, 2.0, 3.0, f64::NAN, 500.0]), 2);
        assert_eq!(s.v_pa, cv(&[1.0, 2.0]));
        assert!(!s.report.any());
    }

    #[test]
    fn direction_clamp_keeps_the_direction() {
        // v = [400, −100, 50, 0]: scale 1/2 → [200, −50, 25, 0], channel 0
        // flagged; the torque is clamped on its own.
        let s = LIM.apply_direction(-9.0, &cv(&[400.0, -100.0, 50.0, 0.0]), 4);
        assert_eq!(s.torque, -5.0);
        assert_eq!(s.v_pa, cv(&[200.0, -50.0, 25.0, 0.0]));
        assert_eq!(s.report.voltage_mask, 0b1);
        assert!(s.report.torque);
        // Inside the limits nothing changes.
        let s = LIM.apply_direction(1.0, &cv(&[199.0, -200.0]), 2);
        assert_eq!(s.v_pa, cv(&[199.0, -200.0]));
        assert!(!s.report.any());
    }

    #[test]
    fn direction_clamp_drops_non_finite_and_unused_channels() {
        let s = LIM.apply_direction(0.0, &cv(&[f64::NAN, 300.0, 150.0, 7.0, 1e9]), 3);
        assert_eq!(s.v_pa, cv(&[0.0, 200.0, 100.0]));
        assert!(s.report.non_finite);
        assert_eq!(s.report.voltage_mask, 0b10);
    }
}
