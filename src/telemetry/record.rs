//! The per-cycle record the RT loop hands to the recorder.

use crate::protocol::{Command, Measurement};

use super::schema;
pub use super::schema::CycleTiming;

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

    /// Equality of everything a recording keeps, comparing floats by
    /// their bits, so that NaN payloads, signed zeros and infinities must
    /// match exactly (`==` says NaN ≠ NaN). This is the equality of a
    /// bit-exact replay. It compares the fields of the message tables
    /// ([`super::schema`]), which decide on every field of the record.
    pub fn bit_eq(&self, other: &Self) -> bool {
        schema::MESSAGES.iter().all(|m| {
            m.fields
                .iter()
                .all(|f| f.value(self).bit_eq(&f.value(other)))
        })
    }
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
        let mut w = CycleRecord::default();
        w.measurement.watchdog_trips = 1;
        assert!(!w.bit_eq(&CycleRecord::default()));
    }
}
