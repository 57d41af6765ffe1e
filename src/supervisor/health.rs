//! The health monitor: a sustained oscillation or limit cycle in an active
//! mode becomes a named alarm, never a silent state.
//!
//! A plant with less structural damping than the controller was
//! configured for, or gains run outside the plants they were synthesised
//! for, can settle into a saturated limit cycle that no interlock sees:
//! every sample is in range, no request exceeds a fault limit, the mode
//! stays Regulate, and the arm buzzes at 161 V. The monitor judges the loop
//! over windows of `supervisor.health.window` seconds and raises an
//! [`Alarm`] when one of these holds for `supervisor.health.windows`
//! windows in a row (`saturation_windows` for saturation):
//!
//! - [`Symptom::Saturation`] (any active mode): more than
//!   `saturation_share` of the window's cycles had an output clamped, for
//!   `saturation_windows` (5: 0.5 s) windows in a row. A design expects
//!   saturation around an impact (37 ms in the default run; 0.2 s of
//!   clipped plates for the paper's gains on a 4-mode plant, which then
//!   settle), not for half a second on end;
//! - [`Symptom::ForceBand`] (Regulate): more than `band_share` of the
//!   window's accepted samples had |f − f_d| > `settle_band`·f_d, the band
//!   the controller declared settled in;
//! - [`Symptom::PiezoRms`] (Regulate): the RMS of the commanded plate
//!   voltage over the window exceeded `voltage_rms` [V]. In steady contact
//!   the plates only answer sensor noise (`flexlink design` reports the
//!   RMS that noise makes), so a large RMS is an oscillation.
//!
//! The supervisor degrades on an alarm in a fixed order: first structural
//! control off (Eq. 9 alone, the law with the fewest assumptions), then,
//! if the loop is still unhealthy after another `windows` windows, a safe
//! stop ([`crate::protocol::fault::LIMIT_CYCLE`]: zero torque, zero
//! voltage, latched until `reset`). Detection takes between `windows` and
//! `windows` + 1 windows after an oscillation starts (its start need not
//! align with a window): 0.2–0.3 s with the defaults.
//!
//! Pure and allocation-free: counters per window, fed once per cycle.

/// What made a window unhealthy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Symptom {
    /// Share of cycles with a clamped output [-].
    Saturation(f64),
    /// Share of accepted samples outside the settle band, in Regulate [-].
    ForceBand(f64),
    /// RMS of the commanded plate voltages (all channels), in Regulate [V].
    PiezoRms(f64),
}

impl Symptom {
    /// A short name for logs and status.
    pub const fn name(&self) -> &'static str {
        match self {
            Self::Saturation(_) => "saturation",
            Self::ForceBand(_) => "force outside the settle band",
            Self::PiezoRms(_) => "piezo voltage RMS",
        }
    }

    /// Its value (a share, or volts).
    pub const fn value(&self) -> f64 {
        match self {
            Self::Saturation(x) | Self::ForceBand(x) | Self::PiezoRms(x) => *x,
        }
    }

    /// The wire code in `ControllerStatus::health` (1, 2, 3; 0 is healthy).
    pub const fn code(&self) -> u32 {
        match self {
            Self::Saturation(_) => 1,
            Self::ForceBand(_) => 2,
            Self::PiezoRms(_) => 3,
        }
    }
}

/// A sustained symptom: `windows` unhealthy windows in a row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alarm {
    /// The symptom of the last window.
    pub symptom: Symptom,
}

/// The monitor's limits (`[supervisor.health]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthParams {
    /// Cycles per window, ≥ 1.
    pub window_cycles: u32,
    /// Unhealthy windows in a row that raise an alarm, ≥ 1.
    pub windows: u32,
    /// Saturated windows in a row that raise an alarm, ≥ 1.
    pub saturation_windows: u32,
    /// Largest healthy share of saturated cycles [-].
    pub saturation_share: f64,
    /// Largest healthy share of out-of-band samples in Regulate [-].
    pub band_share: f64,
    /// Largest healthy plate-voltage RMS in Regulate [V].
    pub voltage_rms: f64,
}

/// The window counters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HealthMonitor {
    params: HealthParams,
    cycles: u32,
    saturated: u32,
    regulate_cycles: u32,
    regulate_samples: u32,
    out_of_band: u32,
    v_sq: f64,
    bad_windows: u32,
    saturated_windows: u32,
    last: Option<Symptom>,
}

impl HealthMonitor {
    /// A monitor with empty windows.
    pub const fn new(params: HealthParams) -> Self {
        Self {
            params,
            cycles: 0,
            saturated: 0,
            regulate_cycles: 0,
            regulate_samples: 0,
            out_of_band: 0,
            v_sq: 0.0,
            bad_windows: 0,
            saturated_windows: 0,
            last: None,
        }
    }

    /// Forgets the current window and the run of bad ones (mode left, or
    /// a degrade step taken).
    pub fn reset(&mut self) {
        *self = Self {
            last: self.last,
            ..Self::new(self.params)
        };
    }

    /// The symptom of the last unhealthy window, if the last window was.
    pub fn symptom(&self) -> Option<Symptom> {
        self.last
    }

    /// Unhealthy windows in a row so far (saturated ones counted apart).
    pub fn bad_windows(&self) -> u32 {
        self.bad_windows.max(self.saturated_windows)
    }

    /// Notes one accepted sample in Regulate: `out_of_band` if |f − f_d|
    /// exceeded the settle band.
    pub fn sample_in_regulate(&mut self, out_of_band: bool) {
        self.regulate_samples += 1;
        if out_of_band {
            self.out_of_band += 1;
        }
    }

    /// Notes one active cycle: `saturated` if any output was clamped,
    /// `regulate` if the mode was Regulate, `v_sq` = Σᵢ v_pa,i² of the
    /// commanded plate voltages [V²]. Returns an alarm when this cycle
    /// closed the `windows`-th unhealthy window in a row.
    pub fn cycle(&mut self, saturated: bool, regulate: bool, v_sq: f64) -> Option<Alarm> {
        self.cycles += 1;
        if saturated {
            self.saturated += 1;
        }
        if regulate {
            self.regulate_cycles += 1;
            self.v_sq += v_sq;
        }
        if self.cycles < self.params.window_cycles.max(1) {
            return None;
        }
        let symptom = self.judge();
        let saturated = matches!(symptom, Some(Symptom::Saturation(_)));
        let other = symptom.is_some() && !saturated;
        let (bad, sat) = (self.bad_windows, self.saturated_windows);
        *self = Self {
            bad_windows: if other { bad + 1 } else { 0 },
            saturated_windows: if saturated { sat + 1 } else { 0 },
            last: symptom,
            ..Self::new(self.params)
        };
        let p = self.params;
        let due = (other && self.bad_windows >= p.windows.max(1))
            || (saturated && self.saturated_windows >= p.saturation_windows.max(1));
        match symptom {
            Some(s) if due => {
                self.bad_windows = 0;
                self.saturated_windows = 0;
                Some(Alarm { symptom: s })
            }
            _ => None,
        }
    }

    /// The window's worst symptom, if any.
    fn judge(&self) -> Option<Symptom> {
        let p = &self.params;
        let share = |k: u32, n: u32| f64::from(k) / f64::from(n.max(1));
        let sat = share(self.saturated, self.cycles);
        if sat > p.saturation_share {
            return Some(Symptom::Saturation(sat));
        }
        // The Regulate criteria need most of the window in Regulate: a
        // window that only starts it has transients of the settling.
        if self.regulate_cycles * 2 < self.cycles {
            return None;
        }
        let band = share(self.out_of_band, self.regulate_samples);
        if self.regulate_samples > 0 && band > p.band_share {
            return Some(Symptom::ForceBand(band));
        }
        let rms = (self.v_sq / f64::from(self.regulate_cycles.max(1))).sqrt();
        if rms > p.voltage_rms {
            return Some(Symptom::PiezoRms(rms));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: HealthParams = HealthParams {
        window_cycles: 10,
        windows: 2,
        saturation_windows: 3,
        saturation_share: 0.5,
        band_share: 0.5,
        voltage_rms: 50.0,
    };

    /// Runs one window of `n` cycles; `sat(k)`, `oob(k)` per cycle.
    fn window(
        h: &mut HealthMonitor,
        regulate: bool,
        sat: impl Fn(u32) -> bool,
        oob: impl Fn(u32) -> bool,
        v: f64,
    ) -> Option<Alarm> {
        let mut out = None;
        for k in 0..P.window_cycles {
            if regulate {
                h.sample_in_regulate(oob(k));
            }
            if let Some(a) = h.cycle(sat(k), regulate, v * v) {
                out = Some(a);
            }
        }
        out
    }

    #[test]
    fn healthy_windows_raise_nothing() {
        let mut h = HealthMonitor::new(P);
        for _ in 0..100 {
            // 5 of 10 saturated is exactly the share: healthy (> is unhealthy).
            assert_eq!(window(&mut h, true, |k| k < 5, |k| k < 5, 50.0), None);
        }
        assert_eq!(h.symptom(), None);
    }

    #[test]
    fn three_saturated_windows_in_a_row_alarm_once() {
        let mut h = HealthMonitor::new(P);
        for _ in 0..2 {
            assert_eq!(window(&mut h, false, |k| k < 6, |_| false, 0.0), None);
        }
        assert_eq!(h.symptom(), Some(Symptom::Saturation(0.6)));
        assert_eq!(h.bad_windows(), 2);
        let a = window(&mut h, false, |k| k < 6, |_| false, 0.0).unwrap();
        assert_eq!(a.symptom, Symptom::Saturation(0.6));
        // The run starts again: the next alarm needs three more windows.
        for _ in 0..2 {
            assert_eq!(window(&mut h, false, |_| true, |_| false, 0.0), None);
        }
        assert!(window(&mut h, false, |_| true, |_| false, 0.0).is_some());
    }

    #[test]
    fn a_good_window_breaks_the_run() {
        let mut h = HealthMonitor::new(P);
        window(&mut h, false, |_| true, |_| false, 0.0);
        window(&mut h, false, |_| true, |_| false, 0.0);
        assert_eq!(window(&mut h, false, |_| false, |_| false, 0.0), None);
        assert_eq!(window(&mut h, false, |_| true, |_| false, 0.0), None);
        assert_eq!(window(&mut h, false, |_| true, |_| false, 0.0), None);
    }

    #[test]
    fn regulate_band_and_rms() {
        let mut h = HealthMonitor::new(P);
        // 7 of 10 samples out of band in Regulate.
        window(&mut h, true, |_| false, |k| k < 7, 0.0);
        let a = window(&mut h, true, |_| false, |k| k < 7, 0.0).unwrap();
        assert_eq!(a.symptom, Symptom::ForceBand(0.7));
        // RMS of a constant 60 V on one channel is 60 V > 50 V.
        window(&mut h, true, |_| false, |_| false, 60.0);
        let a = window(&mut h, true, |_| false, |_| false, 60.0).unwrap();
        assert!(matches!(a.symptom, Symptom::PiezoRms(r) if (r - 60.0).abs() < 1e-12));
        // The same outside Regulate is not judged.
        let mut h = HealthMonitor::new(P);
        for _ in 0..10 {
            assert_eq!(window(&mut h, false, |_| false, |_| true, 60.0), None);
        }
    }
}
