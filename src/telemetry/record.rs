//! The per-cycle record the RT loop hands to the recorder.

use crate::protocol::{Command, MAX_CHANNELS, Measurement, PlantTruth};

/// How long the phases of one cycle took [ns].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CycleTiming {
    /// Wake-up latency of the cycle, woke − planned [ns].
    pub wake_latency_ns: u64,
    /// Read phase (receive the measurement) [ns].
    pub read_ns: u64,
    /// Compute phase (supervisor and laws) [ns].
    pub compute_ns: u64,
    /// Write phase (send the command) [ns].
    pub write_ns: u64,
}

/// Everything about one control cycle: `Copy`, fixed size
/// ([`CycleRecord::SIZE`] bytes), no heap, so the RT thread can push it by
/// value.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleRecord {
    /// The cycle (tick) number, strictly increasing within a recording.
    pub cycle: u64,
    /// Controller time of the cycle [ns]: `CLOCK_MONOTONIC` in real time,
    /// the plant time in lockstep. It is the MCAP `log_time` of every
    /// message of the cycle.
    pub time_ns: u64,
    /// The measurement the cycle used, including the plant's ground truth
    /// ([`Measurement::truth`], valid with `plant_status::TRUTH_VALID`).
    pub measurement: Measurement,
    /// The command the cycle sent.
    pub command: Command,
    /// The controller mode during the cycle (a `protocol::mode` value).
    pub mode: u32,
    /// Phase timings.
    pub timing: CycleTiming,
}

impl CycleRecord {
    /// `size_of::<CycleRecord>()` [bytes].
    pub const SIZE: usize = core::mem::size_of::<CycleRecord>();

    /// Field-by-field equality comparing floats by their bits, so that NaN
    /// payloads, signed zeros and infinities must match exactly (`==` says
    /// NaN ≠ NaN). This is the equality of a bit-exact replay.
    pub fn bit_eq(&self, other: &Self) -> bool {
        self.cycle == other.cycle
            && self.time_ns == other.time_ns
            && measurement_bit_eq(&self.measurement, &other.measurement)
            && command_bit_eq(&self.command, &other.command)
            && self.mode == other.mode
            && self.timing == other.timing
    }
}

fn f(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits()
}

fn fa(a: &[f64; MAX_CHANNELS], b: &[f64; MAX_CHANNELS]) -> bool {
    a.iter().zip(b).all(|(x, y)| f(*x, *y))
}

fn truth_bit_eq(a: &PlantTruth, b: &PlantTruth) -> bool {
    f(a.tip_y, b.tip_y)
        && f(a.tip_y_dot, b.tip_y_dot)
        && f(a.surface_y, b.surface_y)
        && f(a.contact_force, b.contact_force)
        && f(a.energy, b.energy)
        && f(a.piezo_energy_removed, b.piezo_energy_removed)
        && f(a.applied_torque, b.applied_torque)
        && fa(&a.applied_v_pa, &b.applied_v_pa)
        && a.contact_onsets == b.contact_onsets
        && a.reserved == b.reserved
        && a.last_onset_ns == b.last_onset_ns
}

fn measurement_bit_eq(a: &Measurement, b: &Measurement) -> bool {
    a.seq == b.seq
        && a.stamp_ns == b.stamp_ns
        && a.command_seq == b.command_seq
        && f(a.theta, b.theta)
        && f(a.theta_dot, b.theta_dot)
        && f(a.force, b.force)
        && fa(&a.v_ps, &b.v_ps)
        && a.channels == b.channels
        && a.status == b.status
        && truth_bit_eq(&a.truth, &b.truth)
}

fn command_bit_eq(a: &Command, b: &Command) -> bool {
    a.seq == b.seq
        && a.stamp_ns == b.stamp_ns
        && a.measurement_seq == b.measurement_seq
        && f(a.torque, b.torque)
        && fa(&a.v_pa, &b.v_pa)
        && a.channels == b.channels
        && a.enable == b.enable
        && a.mode == b.mode
        && a.faults == b.faults
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bit_eq_sees_nan_payloads_and_signed_zero() {
        let mut a = CycleRecord::default();
        a.measurement.theta = f64::NAN;
        let b = a;
        assert!(a.bit_eq(&b));
        assert_ne!(a, b); // PartialEq: NaN ≠ NaN
        let mut c = a;
        c.measurement.theta = f64::from_bits(f64::NAN.to_bits() | 1);
        assert!(!a.bit_eq(&c));
        let mut d = CycleRecord::default();
        d.command.v_pa[7] = -0.0;
        assert!(!d.bit_eq(&CycleRecord::default()));
        assert_eq!(d, CycleRecord::default());
        let mut e = CycleRecord::default();
        e.measurement.truth.last_onset_ns = 1;
        assert!(!e.bit_eq(&CycleRecord::default()));
    }
}
