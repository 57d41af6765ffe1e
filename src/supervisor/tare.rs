//! The force sensor's tare: its offset and noise, measured in free motion
//! before contact detection is armed.
//!
//! A load cell reads an offset (its zero drifts with temperature, preload
//! and mounting) and noise. Before this module, contact was declared on the
//! first raw sample above `control.force.contact_threshold` (0.05 N), so an
//! ordinary 0.1 N offset or a 0.02 N-σ noise spike started the force law in
//! free space, and Eq. 9's feed-forward then drove the arm into the surface
//! at 3.5× the uncontrolled impact force. So the first
//! `control.force.tare_seconds` of every approach (the arm is in free
//! motion; the ramp starts from rest, so the tip moves only millimetres)
//! are a tare:
//!
//! - the offset b̂ is the sample mean of the raw force and σ̂ its sample
//!   standard deviation (Welford's update, exact in one pass, O(1) per
//!   sample, no allocation);
//! - while the tare runs, the force handed on is `raw − b̂` with the
//!   running mean, which moves by ≈ σ/n per sample, so that no law sees a
//!   step when the offset is fixed at the end;
//! - from then on `raw − b̂` with the final b̂, and the contact detector's
//!   thresholds scale with σ̂ ([`super::contact`]).
//!
//! A tare is refused (the supervisor latches [`crate::protocol::fault::FORCE_SENSOR`])
//! when |b̂| exceeds `control.force.max_tare_offset` (a cell that reads that
//! much in free space is broken or loaded) or when the contact threshold
//! that σ̂ implies would be more than half the desired force (no usable
//! contact detection is possible).
//!
//! A contact during the tare (the surface closer than the ramp travels in
//! `tare_seconds`) is caught by [`ForceTare::push`]: once at least
//! [`GUARD_MIN_SAMPLES`] have been seen, `debounce` samples in a row above
//! the running mean by more than max([`GUARD_SIGMAS`]·σ̂, 2·floor) end the
//! tare early with the statistics of the samples before the rise.
//!
//! Signs and units: forces in N, + in compression (the wire's `force`).

/// The running σ̂ multiple above the running mean that counts as a contact
/// during the tare. 8σ: a Gaussian sample exceeds it with probability
/// 6·10⁻¹⁶, and `debounce` of them in a row never.
pub const GUARD_SIGMAS: f64 = 8.0;

/// Samples the tare needs before its contact guard trusts σ̂ (the relative
/// error of σ̂ over n samples is ≈ 1/√(2n), 12 % at 32).
pub const GUARD_MIN_SAMPLES: u32 = 32;

/// The tare's parameters (from `[control.force]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TareParams {
    /// Samples in a full tare: `tare_seconds`·`rate_hz`, ≥ 1.
    pub samples: u32,
    /// Largest |offset| accepted [N] (`control.force.max_tare_offset`).
    pub max_offset: f64,
    /// The contact threshold's floor [N] (`control.force.contact_threshold`).
    pub floor: f64,
    /// The contact threshold in σ̂ (`control.force.contact_sigmas`).
    pub sigmas: f64,
    /// Samples in a row that make a detection (`control.force.contact_debounce`).
    pub debounce: u32,
}

/// A finished tare.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tare {
    /// The offset b̂ subtracted from every raw force from now on [N].
    pub offset: f64,
    /// The noise σ̂ [N] (0 from a single sample).
    pub sigma: f64,
    /// Samples it used.
    pub samples: u32,
    /// True if it ended early at a contact ([`ForceTare::push`]).
    pub cut_by_contact: bool,
}

impl Tare {
    /// The contact threshold this tare gives: max(floor, sigmas·σ̂) [N].
    pub fn threshold(&self, p: &TareParams) -> f64 {
        p.floor.max(p.sigmas * self.sigma)
    }
}

/// Why a tare was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TareRefusal {
    /// |offset| > `control.force.max_tare_offset`.
    Offset {
        /// The offset measured [N].
        offset: f64,
        /// The limit [N].
        limit: f64,
    },
    /// sigmas·σ̂ > half the desired force.
    Noise {
        /// The noise measured [N].
        sigma: f64,
        /// The threshold it implies [N].
        threshold: f64,
        /// The largest usable threshold [N].
        limit: f64,
    },
}

impl core::fmt::Display for TareRefusal {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Offset { offset, limit } => write!(
                f,
                "force sensor: the tare measured an offset of {offset:.4} N in free motion, \
                 expected |offset| <= control.force.max_tare_offset = {limit} N \
                 (is the tip touching something, or the cell loaded or broken?)"
            ),
            Self::Noise {
                sigma,
                threshold,
                limit,
            } => write!(
                f,
                "force sensor: the tare measured noise sigma = {sigma:.4} N, which needs a \
                 contact threshold of {threshold:.4} N (control.force.contact_sigmas x sigma), \
                 expected at most {limit:.4} N (half of control.force.desired): \
                 no usable contact detection"
            ),
        }
    }
}

/// What one tare sample did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TareStep {
    /// Still collecting.
    Collecting,
    /// The tare finished with this sample (`Ok`) or was refused (`Err`).
    Finished(Result<Tare, TareRefusal>),
}

/// The tare's state machine: [`ForceTare::push`] per accepted sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceTare {
    params: TareParams,
    n: u32,
    mean: f64,
    m2: f64,
    /// Samples in a row above the guard.
    rising: u32,
    /// (n, mean, m2) before the current rise began.
    before_rise: (u32, f64, f64),
    done: Option<Tare>,
}

impl ForceTare {
    /// A tare that has seen nothing.
    pub const fn new(params: TareParams) -> Self {
        Self {
            params,
            n: 0,
            mean: 0.0,
            m2: 0.0,
            rising: 0,
            before_rise: (0, 0.0, 0.0),
            done: None,
        }
    }

    /// Forgets everything (a new approach tares again).
    pub fn reset(&mut self) {
        *self = Self::new(self.params);
    }

    /// The finished tare, if any.
    pub fn result(&self) -> Option<Tare> {
        self.done
    }

    /// The offset to subtract now [N]: the final one once done, the running
    /// mean while collecting, 0 before the first sample.
    pub fn offset(&self) -> f64 {
        self.done.map_or(self.mean, |t| t.offset)
    }

    /// Samples in the statistics so far.
    pub fn samples(&self) -> u32 {
        self.n
    }

    /// σ̂ so far [N] (0 below two samples).
    pub fn sigma(&self) -> f64 {
        self.done
            .map_or_else(|| sigma_of(self.n, self.m2), |t| t.sigma)
    }

    /// Adds one accepted raw force sample [N]. `max_threshold` is the
    /// largest usable contact threshold [N], half the desired force in
    /// effect (the supervisor's f_d, which a live change moves): a tare
    /// whose threshold exceeds it is refused. Once finished, further
    /// samples are ignored and `Finished` is not repeated.
    pub fn push(&mut self, raw: f64, max_threshold: f64) -> TareStep {
        if self.done.is_some() {
            return TareStep::Collecting;
        }
        let p = self.params;
        // The contact guard, on the statistics before this sample.
        if self.n >= GUARD_MIN_SAMPLES {
            let guard = (GUARD_SIGMAS * sigma_of(self.n, self.m2)).max(2.0 * p.floor);
            if raw - self.mean > guard {
                if self.rising == 0 {
                    self.before_rise = (self.n, self.mean, self.m2);
                }
                self.rising += 1;
                if self.rising >= p.debounce.max(1) {
                    let (n, mean, m2) = self.before_rise;
                    return self.finish(n, mean, m2, true, max_threshold);
                }
                // A sample of the (possible) rise stays out of the
                // statistics until it is known to be noise.
                return TareStep::Collecting;
            }
            self.rising = 0;
        }
        self.n += 1;
        let d = raw - self.mean;
        self.mean += d / f64::from(self.n);
        self.m2 += d * (raw - self.mean);
        if self.n >= p.samples.max(1) {
            return self.finish(self.n, self.mean, self.m2, false, max_threshold);
        }
        TareStep::Collecting
    }

    fn finish(&mut self, n: u32, mean: f64, m2: f64, cut: bool, max_threshold: f64) -> TareStep {
        let p = self.params;
        let tare = Tare {
            offset: mean,
            sigma: sigma_of(n, m2),
            samples: n,
            cut_by_contact: cut,
        };
        self.n = n;
        self.mean = mean;
        self.m2 = m2;
        self.done = Some(tare);
        // NaN statistics fail this test too (is_finite).
        if !tare.offset.is_finite() || tare.offset.abs() > p.max_offset {
            return TareStep::Finished(Err(TareRefusal::Offset {
                offset: tare.offset,
                limit: p.max_offset,
            }));
        }
        let threshold = tare.threshold(&p);
        if !threshold.is_finite() || threshold > max_threshold {
            return TareStep::Finished(Err(TareRefusal::Noise {
                sigma: tare.sigma,
                threshold,
                limit: max_threshold,
            }));
        }
        TareStep::Finished(Ok(tare))
    }
}

/// The sample standard deviation from Welford's M2 over n samples.
fn sigma_of(n: u32, m2: f64) -> f64 {
    if n < 2 {
        0.0
    } else {
        (m2 / f64::from(n - 1)).max(0.0).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: TareParams = TareParams {
        samples: 4,
        max_offset: 5.0,
        floor: 0.05,
        sigmas: 5.0,
        debounce: 3,
    };

    /// The largest usable threshold of these cases [N] (f_d = 2 N).
    const LIMIT: f64 = 1.0;

    #[test]
    fn mean_and_sigma_by_hand() {
        // 0.1, 0.3, 0.2, 0.4: mean 0.25; deviations −0.15, 0.05, −0.05,
        // 0.15; Σd² = 0.05; s² = 0.05/3; s = 0.129099444873581.
        let mut t = ForceTare::new(P);
        assert_eq!(t.offset(), 0.0);
        for x in [0.1, 0.3, 0.2] {
            assert_eq!(t.push(x, LIMIT), TareStep::Collecting);
        }
        assert!((t.offset() - 0.2).abs() < 1e-15, "running mean");
        let TareStep::Finished(Ok(r)) = t.push(0.4, LIMIT) else {
            panic!("a full tare finishes");
        };
        assert!((r.offset - 0.25).abs() < 1e-15);
        assert!((r.sigma - 0.129_099_444_873_581).abs() < 1e-12);
        assert_eq!((r.samples, r.cut_by_contact), (4, false));
        // Threshold: max(0.05, 5·0.1291) = 0.6455.
        assert!((r.threshold(&P) - 0.645_497_224_367_903).abs() < 1e-12);
        // Done: later samples change nothing.
        assert_eq!(t.push(100.0, LIMIT), TareStep::Collecting);
        assert_eq!(t.offset(), r.offset);
    }

    #[test]
    fn a_quiet_cell_gets_the_floor() {
        let mut t = ForceTare::new(P);
        for _ in 0..3 {
            t.push(-0.1, LIMIT);
        }
        let TareStep::Finished(Ok(r)) = t.push(-0.1, LIMIT) else {
            panic!()
        };
        assert!((r.offset + 0.1).abs() < 1e-15);
        assert_eq!(r.sigma, 0.0);
        assert_eq!(r.threshold(&P), 0.05);
    }

    #[test]
    fn refuses_a_large_offset_and_a_noisy_cell() {
        let mut t = ForceTare::new(P);
        for _ in 0..3 {
            t.push(6.0, LIMIT);
        }
        assert!(matches!(
            t.push(6.0, LIMIT),
            TareStep::Finished(Err(TareRefusal::Offset { .. }))
        ));
        // σ = 0.2582 (twice the first test's): 5σ = 1.29 > 1.0.
        let mut t = ForceTare::new(P);
        for x in [0.2, 0.6, 0.4] {
            t.push(x, LIMIT);
        }
        let TareStep::Finished(Err(e)) = t.push(0.8, LIMIT) else {
            panic!()
        };
        assert!(matches!(e, TareRefusal::Noise { .. }));
        let msg = e.to_string();
        assert!(
            msg.starts_with("force sensor:") && msg.contains("contact_sigmas"),
            "{msg}"
        );
    }

    #[test]
    fn non_finite_statistics_are_refused() {
        let mut t = ForceTare::new(TareParams { samples: 1, ..P });
        assert!(matches!(
            t.push(f64::NAN, LIMIT),
            TareStep::Finished(Err(TareRefusal::Offset { .. }))
        ));
    }

    #[test]
    fn a_contact_during_the_tare_ends_it_with_the_samples_before() {
        let p = TareParams { samples: 1000, ..P };
        let mut t = ForceTare::new(p);
        // 40 samples alternating 0.09/0.11 (mean 0.1, σ ≈ 0.0101), then a
        // rise: guard = max(8·0.0101, 0.1) = 0.1 above the mean.
        for k in 0..40 {
            assert_eq!(
                t.push(if k % 2 == 0 { 0.09 } else { 0.11 }, LIMIT),
                TareStep::Collecting
            );
        }
        // One sample above, then back: noise, kept out, nothing ends.
        assert_eq!(t.push(0.25, LIMIT), TareStep::Collecting);
        assert_eq!(t.push(0.1, LIMIT), TareStep::Collecting);
        // Three in a row: a contact; the tare is the 41 quiet samples.
        assert_eq!(t.push(0.3, LIMIT), TareStep::Collecting);
        assert_eq!(t.push(0.6, LIMIT), TareStep::Collecting);
        let TareStep::Finished(Ok(r)) = t.push(1.2, LIMIT) else {
            panic!("a rise ends the tare")
        };
        assert!(r.cut_by_contact);
        assert_eq!(r.samples, 41);
        assert!((r.offset - 0.1).abs() < 1e-3, "{}", r.offset);
    }

    #[test]
    fn the_guard_waits_for_enough_samples() {
        let mut t = ForceTare::new(TareParams { samples: 1000, ..P });
        // Fewer than GUARD_MIN_SAMPLES: a rise is just statistics.
        for _ in 0..(GUARD_MIN_SAMPLES - 1) {
            t.push(0.0, LIMIT);
        }
        for _ in 0..3 {
            assert_eq!(t.push(5.0, LIMIT), TareStep::Collecting);
        }
        assert!(t.result().is_none());
    }
}
