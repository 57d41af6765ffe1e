//! The identification experiment's plan: what the loop adds to its outputs
//! on every cycle of an `IDENTIFY` run (issue 16).
//!
//! # Why this signal
//! The fit (`flexlink identify`, off-line) estimates frequency responses
//! from the torque and every plate voltage to θ and the sensor voltages.
//! It needs every input excited over the band the synthesis uses, with the
//! inputs separable, and a steady state it can average over periods. So the
//! excitation is one **zippered random-phase multisine**:
//! - the DFT lines k/P (P = `identify.period_seconds`) of the band
//!   [`f_min_hz`, min(`f_max_hz`, 0.4·rate)] are dealt **round-robin** to
//!   the inputs (input 0 the joint torque, input 1 + j plate j's voltage):
//!   no line is shared, so one experiment gives every input's response on
//!   its own lines (an H1 estimate per input, no matrix inversion);
//! - flat amplitude on an input's lines and phases drawn from
//!   `identify.seed`, scaled so that each input's **peak equals its
//!   amplitude** (`torque_amplitude`, `voltage_amplitude`): the amplitude
//!   keys are the bounds an operator sets against the drive and the
//!   amplifiers;
//! - **one continuous periodic signal** for the whole experiment, so there
//!   is one transient at the start and none between inputs; the amplitude
//!   ramps in over `ramp_periods` (a raised cosine from 0) to soften that
//!   one; then `transient_periods` periods that the fit discards and
//!   `periods` that it averages. With a whole number of control periods in
//!   P the signal is exactly periodic, so the averaged periods have no
//!   leakage.
//!
//! Before the signal, `hold_seconds` of nothing (the hub held by the joint
//! PD): the supervisor tares the force sensor there.
//!
//! # Cycle numbering
//! Cycle `n` counts from the first `IDENTIFY` cycle (the first command with
//! `mode::IDENTIFY` in a recording). The signal starts at
//! [`Plan::hold_cycles`]; the first measured (averaged) period starts at
//! `hold + (ramp + transient)·period`; after [`Plan::total_cycles`] the
//! experiment is over and the excitation is zero.
//!
//! # Cost
//! [`Plan::new`] allocates and fills one period of every input (one table
//! of `inputs × period_cycles` samples: 5 × 10 000 at the defaults, 400 kB;
//! the rules bound it). [`Plan::excitation`] is a table look-up and a
//! multiply, with no allocation, for the RT loop.

use std::f64::consts::PI;
use std::fmt;

use crate::config::IdentifyConfig;
use flexlink_protocol::MAX_CHANNELS;

/// The largest plan table: `inputs × period_cycles` samples (8 MB).
pub const MAX_TABLE_SAMPLES: u64 = 1 << 20;
/// The largest work of building the table: lines × period cycles
/// multiply-adds (about a second on a slow core).
pub const MAX_TABLE_WORK: u64 = 1_000_000_000;
/// The longest experiment [s] (one hour of plant time).
pub const MAX_EXPERIMENT_SECONDS: f64 = 3600.0;
/// The highest excited frequency as a share of the control rate: lines
/// above are cut (the anti-alias margin of a zero-order hold).
pub const BAND_TOP_SHARE: f64 = 0.4;

/// A rule of `[identify]` that the configuration broke. Each names its key.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanError {
    /// A value broke a rule.
    Invalid {
        /// Key path, e.g. `identify.period_seconds`.
        key: &'static str,
        /// The value as written.
        value: String,
        /// The rule.
        rule: String,
    },
}

impl PlanError {
    fn invalid(key: &'static str, value: impl fmt::Debug, rule: impl Into<String>) -> Self {
        Self::Invalid {
            key,
            value: format!("{value:?}"),
            rule: rule.into(),
        }
    }

    /// The key path the error is about.
    pub fn key(&self) -> &'static str {
        match self {
            Self::Invalid { key, .. } => key,
        }
    }
}

impl fmt::Display for PlanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Invalid { key, value, rule } => write!(f, "{key} = {value}: {rule}"),
        }
    }
}

impl std::error::Error for PlanError {}

/// What the plan adds on one cycle: the joint torque [N·m] (added to the
/// hold law's torque, same sign convention as `Command.torque`) and each
/// plate's voltage [V] (`Command.v_pa`; the plates run open loop). Channels
/// past the plan's are zero.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Excitation {
    /// Joint torque [N·m].
    pub torque: f64,
    /// Plate voltages v_pa,j [V].
    pub v_pa: [f64; MAX_CHANNELS],
}

/// Where a cycle lies in the experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// The hub held, no excitation (the force tare runs here).
    Hold,
    /// The amplitude ramping in.
    Ramp,
    /// Full amplitude, periods the fit discards.
    Transient,
    /// Full amplitude, periods the fit averages.
    Measured,
    /// After the last measured period: the experiment is over.
    Done,
}

/// The cycle counts of a valid `[identify]` at a rate, shared by
/// [`check`] and [`Plan::new`].
struct Counts {
    hold: u64,
    period: u64,
    k_min: u64,
    k_max: u64,
}

/// Every rule of `[identify]` that the plan itself needs, at `rate_hz`
/// (a valid `control.rate_hz`) with `channels` plates; empty if the
/// section is valid. The bounds that depend on other sections (the
/// amplitudes against `control.limits`, the guard against
/// `supervisor.force_limit`) are checked by `Config::validate`.
pub fn check(cfg: &IdentifyConfig, rate_hz: f64, channels: usize) -> Vec<PlanError> {
    counts(cfg, rate_hz, channels).err().unwrap_or_default()
}

/// The cycles of the experiment [`Plan::new`] would build
/// (`total_cycles`), without building its table; the first error if the
/// section is invalid.
pub fn total_cycles(cfg: &IdentifyConfig, rate_hz: f64, channels: usize) -> Result<u64, PlanError> {
    let c = counts(cfg, rate_hz, channels).map_err(|mut e| e.swap_remove(0))?;
    let periods =
        u64::from(cfg.ramp_periods) + u64::from(cfg.transient_periods) + u64::from(cfg.periods);
    Ok(c.hold + periods * c.period)
}

fn counts(cfg: &IdentifyConfig, rate_hz: f64, channels: usize) -> Result<Counts, Vec<PlanError>> {
    let mut e = Vec::new();
    let mut range = |key: &'static str, x: f64, lo: f64, hi: f64, unit: &str| {
        if !(x.is_finite() && x >= lo && x <= hi) {
            e.push(PlanError::invalid(
                key,
                x,
                format!("must be in [{lo:e}, {hi:e}] {unit}"),
            ));
            false
        } else {
            true
        }
    };
    let rate_ok = range("control.rate_hz", rate_hz, 1.0, 1e6, "Hz");
    let hold_ok = range("identify.hold_seconds", cfg.hold_seconds, 0.0, 600.0, "s");
    let period_ok = range(
        "identify.period_seconds",
        cfg.period_seconds,
        0.01,
        100.0,
        "s",
    );
    let fmin_ok = range("identify.f_min_hz", cfg.f_min_hz, 1e-3, 1e5, "Hz");
    let fmax_ok = range("identify.f_max_hz", cfg.f_max_hz, 1e-3, 1e5, "Hz");
    range(
        "identify.torque_amplitude",
        cfg.torque_amplitude,
        0.0,
        crate::config::MAX_TORQUE,
        "N·m",
    );
    range(
        "identify.voltage_amplitude",
        cfg.voltage_amplitude,
        0.0,
        crate::config::MAX_VOLTAGE,
        "V",
    );
    range(
        "identify.force_guard",
        cfg.force_guard,
        crate::config::MIN_FORCE,
        crate::config::MAX_FORCE,
        "N",
    );
    if cfg.ramp_periods > 100 {
        e.push(PlanError::invalid(
            "identify.ramp_periods",
            cfg.ramp_periods,
            "must be <= 100",
        ));
    }
    if cfg.transient_periods > 10_000 {
        e.push(PlanError::invalid(
            "identify.transient_periods",
            cfg.transient_periods,
            "must be <= 10000",
        ));
    }
    if !(1..=10_000).contains(&cfg.periods) {
        e.push(PlanError::invalid(
            "identify.periods",
            cfg.periods,
            "must be in 1..=10000",
        ));
    }
    if channels > MAX_CHANNELS {
        e.push(PlanError::invalid(
            "piezo.stations",
            channels,
            format!("at most {MAX_CHANNELS} channels"),
        ));
    }
    if !(rate_ok && hold_ok && period_ok && fmin_ok && fmax_ok && e.is_empty()) {
        return Err(e);
    }
    let inputs = 1 + channels as u64;
    let cycles = cfg.period_seconds * rate_hz;
    let period = cycles.round();
    if (cycles - period).abs() > 1e-6 * period.max(1.0) || period < 2.0 {
        e.push(PlanError::invalid(
            "identify.period_seconds",
            cfg.period_seconds,
            format!(
                "must be a whole number (>= 2) of control periods at control.rate_hz = {rate_hz} \
                 ({cycles} cycles), so that the signal is exactly periodic"
            ),
        ));
        return Err(e);
    }
    let period = period as u64;
    if inputs * period > MAX_TABLE_SAMPLES {
        e.push(PlanError::invalid(
            "identify.period_seconds",
            cfg.period_seconds,
            format!(
                "makes a table of {inputs} inputs × {period} cycles; at most {MAX_TABLE_SAMPLES} samples"
            ),
        ));
    }
    let top = cfg.f_max_hz.min(BAND_TOP_SHARE * rate_hz);
    let k_min = ((cfg.f_min_hz * cfg.period_seconds - 1e-9).ceil() as u64).max(1);
    let k_max = (top * cfg.period_seconds + 1e-9).floor() as u64;
    let lines = (k_max + 1).saturating_sub(k_min);
    if cfg.f_max_hz <= cfg.f_min_hz {
        e.push(PlanError::invalid(
            "identify.f_max_hz",
            cfg.f_max_hz,
            format!("must be > identify.f_min_hz ({})", cfg.f_min_hz),
        ));
    } else if lines < inputs {
        e.push(PlanError::invalid(
            "identify.f_max_hz",
            cfg.f_max_hz,
            format!(
                "the band [{} Hz, {} Hz] (f_max cut to {BAND_TOP_SHARE}·control.rate_hz) holds {lines} \
                 lines at 1/period_seconds spacing; need at least one per input ({inputs}): \
                 widen the band or lengthen identify.period_seconds",
                cfg.f_min_hz, top
            ),
        ));
    } else if lines.saturating_mul(period) > MAX_TABLE_WORK {
        e.push(PlanError::invalid(
            "identify.f_max_hz",
            cfg.f_max_hz,
            format!(
                "{lines} lines × {period} cycles per period is more than {MAX_TABLE_WORK} \
                 multiply-adds to build the plan: narrow the band or shorten identify.period_seconds"
            ),
        ));
    }
    let hold = (cfg.hold_seconds * rate_hz).round() as u64;
    let periods =
        u64::from(cfg.ramp_periods) + u64::from(cfg.transient_periods) + u64::from(cfg.periods);
    let seconds = (hold + periods * period) as f64 / rate_hz;
    if seconds > MAX_EXPERIMENT_SECONDS {
        e.push(PlanError::invalid(
            "identify.periods",
            cfg.periods,
            format!(
                "the experiment would last {seconds} s (hold + (ramp + transient + periods)·period); \
                 at most {MAX_EXPERIMENT_SECONDS} s"
            ),
        ));
    }
    if e.is_empty() {
        Ok(Counts {
            hold,
            period,
            k_min,
            k_max,
        })
    } else {
        Err(e)
    }
}

/// SplitMix64: small and the same sequence everywhere (the phases must
/// follow from the seed alone, for the fitter to rebuild them).
struct SplitMix(u64);

impl SplitMix {
    fn next_unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// One identification experiment at one rate and channel count (see the
/// module docs). Built once, before the loop; read every cycle.
#[derive(Clone, PartialEq)]
pub struct Plan {
    hold: u64,
    period: u64,
    ramp_periods: u32,
    transient_periods: u32,
    measured_periods: u32,
    channels: usize,
    /// Per input: its DFT bins, ascending.
    bins: Vec<Vec<usize>>,
    /// Per input: the phase of each of its bins [rad] (cosine phase).
    phases: Vec<Vec<f64>>,
    /// Per input: the amplitude (peak) [N·m or V].
    amplitude: Vec<f64>,
    /// One period of every input, unit peak: `table[i·period + m]`.
    table: Vec<f64>,
    names: Vec<String>,
    rate_hz: f64,
}

impl fmt::Debug for Plan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // The table is 10⁴–10⁶ samples: its shape, not its contents.
        f.debug_struct("Plan")
            .field("hold", &self.hold)
            .field("period", &self.period)
            .field("ramp_periods", &self.ramp_periods)
            .field("transient_periods", &self.transient_periods)
            .field("measured_periods", &self.measured_periods)
            .field("channels", &self.channels)
            .field("lines", &self.bins.iter().map(Vec::len).sum::<usize>())
            .field("amplitude", &self.amplitude)
            .field("rate_hz", &self.rate_hz)
            .finish_non_exhaustive()
    }
}

impl Plan {
    /// The plan of `cfg` at `rate_hz` with `channels` plates. Allocates
    /// and fills one period of every input; refuses a section that breaks
    /// a rule with the first error (naming its key; [`check`] lists them
    /// all).
    pub fn new(cfg: &IdentifyConfig, rate_hz: f64, channels: usize) -> Result<Plan, PlanError> {
        let c = counts(cfg, rate_hz, channels).map_err(|mut e| e.swap_remove(0))?;
        let inputs = 1 + channels;
        let n = c.period as usize;
        let mut bins = vec![Vec::new(); inputs];
        let mut phases = vec![Vec::new(); inputs];
        let mut rng = SplitMix(cfg.seed);
        for (j, k) in (c.k_min..=c.k_max).enumerate() {
            bins[j % inputs].push(k as usize);
            phases[j % inputs].push(2.0 * PI * rng.next_unit());
        }
        // cos(2π k m/N + φ) = cos(2π km/N)·cos φ − sin(2π km/N)·sin φ, with
        // km taken modulo N: exact indices, no growing phase error.
        let cos: Vec<f64> = (0..n)
            .map(|m| (2.0 * PI * m as f64 / n as f64).cos())
            .collect();
        let sin: Vec<f64> = (0..n)
            .map(|m| (2.0 * PI * m as f64 / n as f64).sin())
            .collect();
        let mut table = vec![0.0; inputs * n];
        for i in 0..inputs {
            let row = &mut table[i * n..(i + 1) * n];
            for (&k, &phi) in bins[i].iter().zip(&phases[i]) {
                let (cp, sp) = (phi.cos(), phi.sin());
                let mut idx = 0usize;
                for x in row.iter_mut() {
                    *x += cos[idx] * cp - sin[idx] * sp;
                    idx += k;
                    if idx >= n {
                        idx -= n;
                    }
                }
            }
            let peak = row.iter().fold(0.0f64, |a, &x| a.max(x.abs()));
            // A sum of lines below Nyquist is never zero at every sample.
            if peak > 0.0 {
                row.iter_mut().for_each(|x| *x /= peak);
            }
        }
        let mut amplitude = vec![cfg.voltage_amplitude; inputs];
        amplitude[0] = cfg.torque_amplitude;
        let names = std::iter::once("torque".to_string())
            .chain((0..channels).map(|j| format!("v_pa[{j}]")))
            .collect();
        Ok(Plan {
            hold: c.hold,
            period: c.period,
            ramp_periods: cfg.ramp_periods,
            transient_periods: cfg.transient_periods,
            measured_periods: cfg.periods,
            channels,
            bins,
            phases,
            amplitude,
            table,
            names,
            rate_hz,
        })
    }

    /// Cycles of the whole experiment, hold included; cycle
    /// `total_cycles()` is the first after it.
    pub fn total_cycles(&self) -> u64 {
        self.hold
            + (u64::from(self.ramp_periods)
                + u64::from(self.transient_periods)
                + u64::from(self.measured_periods))
                * self.period
    }

    /// Cycles of the hold before the signal starts.
    pub fn hold_cycles(&self) -> u64 {
        self.hold
    }

    /// Cycles of one period of the signal.
    pub fn period_cycles(&self) -> u64 {
        self.period
    }

    /// Periods of the amplitude ramp.
    pub fn ramp_periods(&self) -> u32 {
        self.ramp_periods
    }

    /// Periods after the ramp that the fit discards.
    pub fn transient_periods(&self) -> u32 {
        self.transient_periods
    }

    /// Periods that the fit averages.
    pub fn measured_periods(&self) -> u32 {
        self.measured_periods
    }

    /// The first cycle of the first measured period:
    /// `hold + (ramp + transient)·period`.
    pub fn first_measured_cycle(&self) -> u64 {
        self.hold + (u64::from(self.ramp_periods) + u64::from(self.transient_periods)) * self.period
    }

    /// Inputs: the torque and one per plate.
    pub fn inputs(&self) -> usize {
        1 + self.channels
    }

    /// The plate channels.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// The control rate the plan was built for [Hz].
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// The DFT bins excited on `input` (bin k is the frequency
    /// k/`period_seconds`, and bin k of a DFT over one period of
    /// `period_cycles` samples), ascending. Empty for an input past
    /// [`Plan::inputs`].
    pub fn bins(&self, input: usize) -> &[usize] {
        self.bins.get(input).map_or(&[], Vec::as_slice)
    }

    /// The cosine phase of each of `input`'s bins [rad], in the order of
    /// [`Plan::bins`]: the signal on `input` is, after the ramp,
    /// `amplitude · Σ cos(2π k m/N + φ_k) / peak` with m the cycle since
    /// the hold.
    pub fn phases(&self, input: usize) -> &[f64] {
        self.phases.get(input).map_or(&[], Vec::as_slice)
    }

    /// The peak of `input`'s excitation (its configured amplitude) [N·m or
    /// V]; 0 past [`Plan::inputs`].
    pub fn amplitude(&self, input: usize) -> f64 {
        self.amplitude.get(input).copied().unwrap_or(0.0)
    }

    /// The name of `input`: `torque`, then `v_pa[0]`, `v_pa[1]`, …; empty
    /// past [`Plan::inputs`].
    pub fn input_name(&self, input: usize) -> &str {
        self.names.get(input).map_or("", String::as_str)
    }

    /// Where cycle `n` (counted from the first IDENTIFY cycle) lies.
    pub fn phase(&self, n: u64) -> Phase {
        if n < self.hold {
            return Phase::Hold;
        }
        let p = (n - self.hold) / self.period;
        let ramp = u64::from(self.ramp_periods);
        let transient = ramp + u64::from(self.transient_periods);
        if p < ramp {
            Phase::Ramp
        } else if p < transient {
            Phase::Transient
        } else if n < self.total_cycles() {
            Phase::Measured
        } else {
            Phase::Done
        }
    }

    /// The excitation of cycle `n` (counted from the first IDENTIFY cycle)
    /// into `out`: zero during the hold and from [`Plan::total_cycles`]
    /// on. No allocation.
    pub fn excitation(&self, n: u64, out: &mut Excitation) {
        *out = Excitation::default();
        if n < self.hold || n >= self.total_cycles() {
            return;
        }
        let m = n - self.hold;
        let at = (m % self.period) as usize;
        let ramp = u64::from(self.ramp_periods) * self.period;
        let w = if m < ramp {
            0.5 * (1.0 - (PI * m as f64 / ramp as f64).cos())
        } else {
            1.0
        };
        let n = self.period as usize;
        out.torque = w * self.amplitude[0] * self.table[at];
        for (j, v) in out.v_pa.iter_mut().take(self.channels).enumerate() {
            *v = w * self.amplitude[1 + j] * self.table[(1 + j) * n + at];
        }
    }
}

#[cfg(test)]
mod tests;
