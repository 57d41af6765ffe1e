//! Impact metrics of one run: the numbers DESIGN.md §3 asks for, computed
//! from recorded columns by one function, [`impact_metrics`].
//!
//! The demo, the report and the tests all call this one function, so that a
//! number printed on the terminal, written into `report.md` and asserted in a
//! test can never disagree. It works on plain columns ([`RunTrace`]) rather
//! than on a recording format, so it is equally usable on an MCAP recording,
//! an in-process test run or an analytic trace.
//!
//! # Definitions
//!
//! All times are in the trace's own time base [s] (the first sample need not
//! be at 0); forces are the *measured* contact force [N], + in compression.
//!
//! * **Contact in the measured force** is detected with a Schmitt trigger
//!   (hysteresis), not a single threshold: contact *begins* at the first
//!   sample with f > `on` and *ends* at the first later sample with
//!   f ≤ `off`. A single threshold counts every noise excursion across it
//!   as a new impact; with the hysteresis, a false impact needs the noise
//!   to span the whole gap `on − off` within a dwell near the threshold.
//!   The thresholds are tied to the noise the trace itself shows:
//!   `on = max(contact_on, 8·σ̂)` and `off = max(contact_off, 4·σ̂)`
//!   (by default `contact_off = contact_on / 2`), where σ̂ is
//!   **force_noise_n**, the force noise estimated from the sample-to-sample
//!   differences ([`force_noise`]: their first-quartile absolute deviation,
//!   scaled for Gaussian noise, which the samples of real impacts and
//!   bounces do not move as long as they are under three quarters of the
//!   trace). The configured
//!   threshold is what the controller uses; with a noisy sensor it is a
//!   few σ, where white noise alone crosses it hundreds of times in a run
//!   (a load cell of σ = 0.02 N against the default 0.05 N). At 8σ̂ a false
//!   onset is improbable even for noise low-passed below the sampling rate,
//!   whose differences under-estimate σ by up to a third. An ideal sensor
//!   has σ̂ ≈ 0 and the configured thresholds. Between real bounces a Hertz
//!   contact force is exactly zero, so real contact losses always cross
//!   `off`.
//! * **impacts**: the number of contact onsets, as **impacts_counted_by**
//!   says: `"plant"` when the trace carries the plant's own count of
//!   located onsets (a simulator's ground truth, [`RunTrace::with_truth_onsets`]),
//!   else `"measured_force"`, the Schmitt trigger above. A trace that
//!   *starts* in contact counts that as an onset at the first sample's
//!   time (by the plant: its exact contact force is > 0 there).
//! * **contact_losses**: the number of contact ends, from the same count as
//!   `impacts`. A trace that ends in contact does not count a loss at its
//!   end, so `impacts − contact_losses` is 1 when it ends in contact, else 0.
//! * **measured_impacts**: the onsets in the measured force (the Schmitt
//!   trigger), always; beside a plant count it shows what a sensor of this
//!   noise would report.
//! * **Which force.** With the plant's ground truth (`"plant"` above) every
//!   force metric below (peaks, settling) is of the plant's exact contact
//!   force; a cell's offset or noise is the sensor's error, not the
//!   contact's force (a +0.1 N offset would otherwise never "settle" in a
//!   ±0.1 N band). Without it they are of the measured force.
//! * **peak_force_n**: the largest force sample.
//! * **first_impact_peak_n**: the largest force sample of the first contact
//!   (from its onset to its end, or to the end of the trace); `None`
//!   without contact.
//! * **later_impact_peak_n**: the largest force sample of any later
//!   contact; `None` if there is at most one. A good transition has
//!   `later_impact_peak_n ≤ first_impact_peak_n`: no bounce hits harder
//!   than the arrival.
//! * **first_contact_s**: the time of the first onset, linearly interpolated
//!   to where f crosses `contact_on` between the two samples around it.
//! * **settle_s**: the time from which |f − f_d| ≤ band·f_d holds up to the
//!   last sample, interpolated to the band crossing; the first sample's time
//!   if the whole trace is in the band; `None` if the last sample is outside.
//! * **peak_voltage_v**: max |v_pa,i| over all samples and channels.
//! * **saturated_s**: the time during which at least one channel is at its
//!   limit, |v| ≥ limit·(1 − 1e-9). Commands are held between samples
//!   (zero-order hold), so sample i counts for t\[i+1\] − t\[i\] and the last
//!   sample counts for nothing.
//! * **piezo_energy_j**: the increase of the plant's cumulative
//!   "energy removed by the piezo loop" over the trace (last − first sample,
//!   so a recording that starts mid-run counts only its own window);
//!   `None` without that ground-truth column.
//! * **truth_impacts**: the plant's own count of located contact onsets, if
//!   given (then equal to `impacts`); serialised only when present, so that
//!   without ground truth the JSON holds exactly the thirteen keys above.
//!
//! The peak forces of the first and the later impacts, and the first
//! contact time, split the measured force at the Schmitt trigger's onsets.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::protocol::MAX_CHANNELS;
use flexlink_model::config::Config;

/// Relative tolerance below the voltage limit that still counts as saturated.
pub const SATURATION_TOLERANCE: f64 = 1e-9;

/// The contact threshold is at least this many σ̂ of the measured force
/// noise (module docs).
pub const ONSET_NOISE_SIGMAS: f64 = 8.0;

/// The release threshold is at least this many σ̂ (module docs).
pub const RELEASE_NOISE_SIGMAS: f64 = 4.0;

/// The first quartile of |Z| for a standard normal Z: Φ⁻¹(0.625).
const NORMAL_ABS_Q25: f64 = 0.318_639_363_964_375;

/// The force noise σ̂ of a measured force trace [N], from the
/// sample-to-sample differences d (white noise of σ gives differences of
/// √2·σ): the first quartile of |d − median(d)|, divided by
/// [`NORMAL_ABS_Q25`]·√2. A quartile rather than the median, so that the
/// large differences of real impacts and bounces do not move it unless
/// they are three quarters of the trace (a short trace of spikes); the
/// price is a little more scatter than the median's. 0 for fewer than 3
/// samples.
pub fn force_noise(force: &[f64]) -> f64 {
    if force.len() < 3 {
        return 0.0;
    }
    let mut d: Vec<f64> = force.windows(2).map(|w| w[1] - w[0]).collect();
    let med = quantile(&mut d, 0.5);
    for x in &mut d {
        *x = (*x - med).abs();
    }
    quantile(&mut d, 0.25) / (NORMAL_ABS_Q25 * std::f64::consts::SQRT_2)
}

/// The `q` quantile of `v` (the element at rank ⌊q·len⌋, reordered in
/// place); `v` is non-empty.
fn quantile(v: &mut [f64], q: f64) -> f64 {
    let k = ((v.len() as f64 * q) as usize).min(v.len() - 1);
    let (_, m, _) = v.select_nth_unstable_by(k, f64::total_cmp);
    *m
}

/// Who counted the impacts of [`ImpactMetrics`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ImpactCount {
    /// The plant's own count of located contact onsets (ground truth).
    Plant,
    /// The Schmitt trigger on the measured force (module docs).
    #[default]
    MeasuredForce,
    /// An ensemble whose members were counted differently.
    Mixed,
}

impl ImpactCount {
    /// How a table names it.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Plant => "counted by the plant",
            Self::MeasuredForce => "in the measured force",
            Self::Mixed => "counted by the plant or in the measured force",
        }
    }
}

/// Why a trace or a parameter set was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum MetricsError {
    /// The trace has no samples.
    EmptyTrace,
    /// A column's length differs from the time column's.
    LengthMismatch {
        /// The column, e.g. `force` or `v_pa[2]`.
        column: String,
        /// Samples in the time column.
        expected: usize,
        /// Samples in this column.
        found: usize,
    },
    /// A sample is NaN or infinite.
    NonFinite {
        /// The column, e.g. `t` or `v_pa[0]`.
        column: String,
        /// Sample index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// Time does not strictly increase.
    TimeNotIncreasing {
        /// Index of the sample whose time is not after its predecessor's.
        index: usize,
        /// t\[index − 1\] [s].
        previous: f64,
        /// t\[index\] [s].
        found: f64,
    },
    /// More piezo channels than the protocol carries.
    TooManyChannels {
        /// Channels given.
        found: usize,
        /// [`MAX_CHANNELS`].
        max: usize,
    },
    /// A metric parameter breaks its rule.
    InvalidParam {
        /// The parameter, e.g. `settle_band`.
        field: &'static str,
        /// The value given.
        value: f64,
        /// What was expected.
        rule: &'static str,
    },
}

impl fmt::Display for MetricsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::EmptyTrace => write!(f, "run trace: expected at least one sample, found none"),
            Self::LengthMismatch {
                column,
                expected,
                found,
            } => write!(
                f,
                "run trace column {column}: expected {expected} samples (as many as t), found {found}"
            ),
            Self::NonFinite {
                column,
                index,
                value,
            } => write!(
                f,
                "run trace column {column}[{index}]: expected a finite number, found {value}"
            ),
            Self::TimeNotIncreasing {
                index,
                previous,
                found,
            } => write!(
                f,
                "run trace column t[{index}]: expected a time after t[{}] = {previous} s, found {found} s",
                index - 1
            ),
            Self::TooManyChannels { found, max } => write!(
                f,
                "run trace column v_pa: expected at most {max} channels, found {found}"
            ),
            Self::InvalidParam { field, value, rule } => {
                write!(f, "metric parameter {field} = {value}: {rule}")
            }
        }
    }
}

impl std::error::Error for MetricsError {}

/// The recorded columns of one run, checked on construction: equal lengths,
/// finite values, strictly increasing time, at most [`MAX_CHANNELS`]
/// channels. Borrowed, so building one costs nothing.
#[derive(Debug, Clone, Copy)]
pub struct RunTrace<'a> {
    t: &'a [f64],
    force: &'a [f64],
    v_pa: &'a [Vec<f64>],
    piezo_energy: Option<&'a [f64]>,
    truth_onsets: Option<(u32, &'a [f64])>,
}

/// Checks that `col` has `n` samples, all finite; `name` names it in errors.
pub(crate) fn check_column(
    name: impl Fn() -> String,
    col: &[f64],
    n: usize,
) -> Result<(), MetricsError> {
    if col.len() != n {
        return Err(MetricsError::LengthMismatch {
            column: name(),
            expected: n,
            found: col.len(),
        });
    }
    match col.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(MetricsError::NonFinite {
            column: name(),
            index,
            value: col[index],
        }),
        None => Ok(()),
    }
}

impl<'a> RunTrace<'a> {
    /// A trace from its time column `t` [s] (strictly increasing), the
    /// measured contact force `force` [N] (+ in compression) and the piezo
    /// voltages actually commanded, one column per channel `v_pa[i]` [V]
    /// (0..=[`MAX_CHANNELS`] channels).
    pub fn new(t: &'a [f64], force: &'a [f64], v_pa: &'a [Vec<f64>]) -> Result<Self, MetricsError> {
        let n = t.len();
        if n == 0 {
            return Err(MetricsError::EmptyTrace);
        }
        check_column(|| "t".into(), t, n)?;
        if let Some(i) = (1..n).find(|&i| t[i] <= t[i - 1]) {
            return Err(MetricsError::TimeNotIncreasing {
                index: i,
                previous: t[i - 1],
                found: t[i],
            });
        }
        check_column(|| "force".into(), force, n)?;
        if v_pa.len() > MAX_CHANNELS {
            return Err(MetricsError::TooManyChannels {
                found: v_pa.len(),
                max: MAX_CHANNELS,
            });
        }
        for (i, ch) in v_pa.iter().enumerate() {
            check_column(|| format!("v_pa[{i}]"), ch, n)?;
        }
        Ok(Self {
            t,
            force,
            v_pa,
            piezo_energy: None,
            truth_onsets: None,
        })
    }

    /// Adds the plant's cumulative energy removed by the piezo loop [J]
    /// (`PlantTruth::piezo_energy_removed`, ground truth), one per sample.
    pub fn with_piezo_energy(mut self, energy_j: &'a [f64]) -> Result<Self, MetricsError> {
        check_column(|| "piezo_energy".into(), energy_j, self.t.len())?;
        self.piezo_energy = Some(energy_j);
        Ok(self)
    }

    /// Adds the plant's count of located contact onsets over the trace
    /// (`PlantTruth::contact_onsets` at the last sample minus at the first)
    /// and its exact contact force, one per sample
    /// (`PlantTruth::contact_force` [N], > 0 exactly in contact): the
    /// impacts are then the plant's count (module docs).
    pub fn with_truth_onsets(
        mut self,
        onsets: u32,
        contact_force_n: &'a [f64],
    ) -> Result<Self, MetricsError> {
        check_column(
            || "truth_contact_force".into(),
            contact_force_n,
            self.t.len(),
        )?;
        self.truth_onsets = Some((onsets, contact_force_n));
        Ok(self)
    }

    /// Number of samples (≥ 1).
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Always false: a trace has at least one sample.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The time column [s].
    pub fn t(&self) -> &'a [f64] {
        self.t
    }

    /// The measured contact force [N].
    pub fn force(&self) -> &'a [f64] {
        self.force
    }

    /// The commanded piezo voltages, per channel [V].
    pub fn v_pa(&self) -> &'a [Vec<f64>] {
        self.v_pa
    }
}

/// Parameters of the metrics, validated on construction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricParams {
    f_desired: f64,
    settle_band: f64,
    contact_on: f64,
    contact_off: f64,
    voltage_limit: f64,
}

fn param(
    field: &'static str,
    value: f64,
    ok: bool,
    rule: &'static str,
) -> Result<(), MetricsError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(MetricsError::InvalidParam { field, value, rule })
    }
}

impl MetricParams {
    /// Parameters from the desired force f_d [N] (> 0), the relative settle
    /// band (0.05 is ±5 % of f_d, in (0, 1)), the contact threshold [N]
    /// (> 0; contact begins above it and ends at or below half of it), and
    /// the amplifier voltage limit [V] (> 0).
    pub fn new(
        f_desired_n: f64,
        settle_band: f64,
        contact_threshold_n: f64,
        voltage_limit_v: f64,
    ) -> Result<Self, MetricsError> {
        param(
            "f_desired_n",
            f_desired_n,
            f_desired_n > 0.0,
            "expected a force > 0 N",
        )?;
        param(
            "settle_band",
            settle_band,
            settle_band > 0.0 && settle_band < 1.0,
            "expected a relative band in (0, 1)",
        )?;
        param(
            "contact_threshold_n",
            contact_threshold_n,
            contact_threshold_n > 0.0,
            "expected a force > 0 N",
        )?;
        param(
            "voltage_limit_v",
            voltage_limit_v,
            voltage_limit_v > 0.0,
            "expected a voltage > 0 V",
        )?;
        Ok(Self {
            f_desired: f_desired_n,
            settle_band,
            contact_on: contact_threshold_n,
            contact_off: 0.5 * contact_threshold_n,
            voltage_limit: voltage_limit_v,
        })
    }

    /// Replaces the release threshold (default: half the contact threshold)
    /// [N]; it must lie in [0, contact threshold).
    pub fn with_release_threshold(mut self, contact_off_n: f64) -> Result<Self, MetricsError> {
        param(
            "contact_release_n",
            contact_off_n,
            contact_off_n >= 0.0 && contact_off_n < self.contact_on,
            "expected a force in [0, contact threshold) N",
        )?;
        self.contact_off = contact_off_n;
        Ok(self)
    }

    /// Parameters from a configuration: `control.force.desired`,
    /// `control.force.settle_band`, `control.force.contact_threshold` and
    /// `control.limits.voltage`.
    pub fn from_config(cfg: &Config) -> Result<Self, MetricsError> {
        let f = &cfg.control.force;
        Self::new(
            f.desired,
            f.settle_band,
            f.contact_threshold,
            cfg.control.limits.voltage,
        )
    }

    /// f_d [N].
    pub fn f_desired(&self) -> f64 {
        self.f_desired
    }

    /// Relative settle band [-].
    pub fn settle_band(&self) -> f64 {
        self.settle_band
    }

    /// Contact begins when f exceeds this [N].
    pub fn contact_on(&self) -> f64 {
        self.contact_on
    }

    /// Contact ends when f falls to or below this [N].
    pub fn contact_off(&self) -> f64 {
        self.contact_off
    }

    /// Amplifier voltage limit [V].
    pub fn voltage_limit(&self) -> f64 {
        self.voltage_limit
    }

    /// The Schmitt trigger's (onset, release) thresholds on a measured
    /// force of noise σ̂ = `noise_n` [N] (module docs).
    pub fn thresholds_for_noise(&self, noise_n: f64) -> (f64, f64) {
        (
            self.contact_on.max(ONSET_NOISE_SIGMAS * noise_n),
            self.contact_off.max(RELEASE_NOISE_SIGMAS * noise_n),
        )
    }
}

/// The DESIGN.md §3 metrics of one run; see the module docs for the exact
/// definitions. Serialises with the JSON keys named by the fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImpactMetrics {
    /// Number of contact onsets [-], counted as `impacts_counted_by` says.
    pub impacts: u32,
    /// Who counted `impacts` and `contact_losses`.
    #[serde(default)]
    pub impacts_counted_by: ImpactCount,
    /// Number of contact losses [-], from the same count.
    pub contact_losses: u32,
    /// Contact onsets in the measured force (the Schmitt trigger) [-].
    #[serde(default)]
    pub measured_impacts: u32,
    /// The measured force's noise σ̂ that sets the trigger's thresholds [N].
    #[serde(default)]
    pub force_noise_n: f64,
    /// Largest measured contact force [N].
    pub peak_force_n: f64,
    /// Largest force of the first contact [N]; `None` without contact.
    #[serde(default)]
    pub first_impact_peak_n: Option<f64>,
    /// Largest force of any later contact [N]; `None` with at most one.
    #[serde(default)]
    pub later_impact_peak_n: Option<f64>,
    /// Time of the first contact onset [s]; `None` if there is none.
    pub first_contact_s: Option<f64>,
    /// Time from which the force stays within ±band·f_d to the end [s];
    /// `None` if it does not end inside the band.
    pub settle_s: Option<f64>,
    /// Largest |v_pa,i| over all channels [V].
    pub peak_voltage_v: f64,
    /// Time during which any channel is at the voltage limit [s].
    pub saturated_s: f64,
    /// Energy the piezo loop removed from the structure over the trace [J];
    /// `None` without the ground-truth column.
    pub piezo_energy_j: Option<f64>,
    /// The plant's own count of contact onsets (ground truth) [-]; omitted
    /// from JSON when unknown.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth_impacts: Option<u32>,
}

/// Time at which a straight line from (t0, y0) to (t1, y1) reaches `level`,
/// clamped to [t0, t1].
fn crossing(t0: f64, y0: f64, t1: f64, y1: f64, level: f64) -> f64 {
    let dy = y1 - y0;
    if dy == 0.0 {
        return t1;
    }
    let s = ((level - y0) / dy).clamp(0.0, 1.0);
    t0 + s * (t1 - t0)
}

/// Computes every metric of DESIGN.md §3 for one run. The single source of
/// these numbers for the demo, the report and the tests.
pub fn impact_metrics(run: &RunTrace<'_>, p: &MetricParams) -> ImpactMetrics {
    let t = run.t;
    let f = run.force;
    let n = t.len();
    // The force metrics (peaks, settling) are of the plant's true contact
    // force when the trace carries it: a biased or noisy cell would report
    // its own error as force (a +0.1 N offset never "settles" in a ±0.1 N
    // band). Onsets by the measured force still come from `f` below.
    let ff = run.truth_onsets.map_or(f, |(_, cf)| cf);

    // Contact onsets and losses: Schmitt trigger with thresholds tied to
    // the measured noise (module docs); with the plant's ground truth the
    // onsets, first contact and peaks are of its exact force (> 0 is
    // contact: a Hertz force is exactly zero out of contact).
    let noise = force_noise(f);
    let (contact_on, contact_off) = p.thresholds_for_noise(noise);
    let measured = schmitt(t, f, contact_on, contact_off);
    let events = match run.truth_onsets {
        Some((_, cf)) => schmitt(t, cf, 0.0, 0.0),
        None => measured,
    };
    let (impacts, losses) = (measured.impacts, measured.losses);
    let (first_contact, first_peak, later_peak) =
        (events.first_contact, events.first_peak, events.later_peak);

    let peak_force = ff.iter().copied().fold(f64::NEG_INFINITY, f64::max);

    // Settling: the last sample outside the band decides.
    let half_width = p.settle_band * p.f_desired;
    let outside = |x: f64| (x - p.f_desired).abs() > half_width;
    let settle = match (0..n).rev().find(|&i| outside(ff[i])) {
        None => Some(t[0]),
        Some(k) if k + 1 == n => None,
        Some(k) => {
            let edge = if ff[k] > p.f_desired {
                p.f_desired + half_width
            } else {
                p.f_desired - half_width
            };
            Some(crossing(t[k], ff[k], t[k + 1], ff[k + 1], edge))
        }
    };

    // Voltages: peak and zero-order-hold time at the limit.
    let at_limit = p.voltage_limit * (1.0 - SATURATION_TOLERANCE);
    let peak_voltage = run
        .v_pa
        .iter()
        .flat_map(|ch| ch.iter())
        .fold(0.0_f64, |m, v| m.max(v.abs()));
    let saturated = (0..n.saturating_sub(1))
        .filter(|&i| run.v_pa.iter().any(|ch| ch[i].abs() >= at_limit))
        .map(|i| t[i + 1] - t[i])
        .fold(0.0, |a, dt| a + dt); // not `sum()`: an empty f64 sum is −0.0

    let piezo_energy = run.piezo_energy.map(|e| e[n - 1] - e[0]);

    // The plant's count, when the trace carries it: its onsets over the
    // trace, plus one if the trace starts in contact; a loss for every
    // onset but one that is still in contact at the end.
    let (shown, shown_losses, counted_by) = match run.truth_onsets {
        Some((onsets, cf)) => {
            let starts = u32::from(cf[0] > 0.0);
            let ends = u32::from(cf[n - 1] > 0.0);
            let onsets = onsets.saturating_add(starts);
            (onsets, onsets.saturating_sub(ends), ImpactCount::Plant)
        }
        None => (impacts, losses, ImpactCount::MeasuredForce),
    };

    ImpactMetrics {
        impacts: shown,
        impacts_counted_by: counted_by,
        contact_losses: shown_losses,
        measured_impacts: impacts,
        force_noise_n: noise,
        peak_force_n: peak_force,
        first_impact_peak_n: first_peak,
        later_impact_peak_n: later_peak,
        first_contact_s: first_contact,
        settle_s: settle,
        peak_voltage_v: peak_voltage,
        saturated_s: saturated,
        piezo_energy_j: piezo_energy,
        truth_impacts: run
            .truth_onsets
            .map(|(onsets, cf)| onsets + u32::from(cf[0] > 0.0)),
    }
}

/// What a Schmitt trigger sees in one force trace.
#[derive(Debug, Clone, Copy)]
struct Contacts {
    impacts: u32,
    losses: u32,
    first_contact: Option<f64>,
    first_peak: Option<f64>,
    later_peak: Option<f64>,
}

/// Onsets above `on`, ends at or below `off` (`off` ≤ `on`) of `f` [N] over
/// `t` [s], with the first onset's interpolated time and the peaks of the
/// first and of any later contact.
fn schmitt(t: &[f64], f: &[f64], on: f64, off: f64) -> Contacts {
    let mut c = Contacts {
        impacts: 0,
        losses: 0,
        first_contact: None,
        first_peak: None,
        later_peak: None,
    };
    let mut in_contact = false;
    for i in 0..f.len() {
        if !in_contact && f[i] > on {
            in_contact = true;
            c.impacts += 1;
            if c.first_contact.is_none() {
                c.first_contact = Some(if i == 0 {
                    t[0]
                } else {
                    crossing(t[i - 1], f[i - 1], t[i], f[i], on)
                });
            }
        } else if in_contact && f[i] <= off {
            in_contact = false;
            c.losses += 1;
        }
        if in_contact {
            let slot = if c.impacts == 1 {
                &mut c.first_peak
            } else {
                &mut c.later_peak
            };
            *slot = Some(slot.map_or(f[i], |x: f64| x.max(f[i])));
        }
    }
    c
}

/// The mean and the worst of every metric over an ensemble of runs of one
/// case (the same controller, the surface at several positions).
///
/// The impact count of a single run is chaotic in the scenario's details
/// (surfaces 0.2 mm apart can give twice the impacts), so designs are
/// judged on ensembles. "Worst" is, per metric: the most impacts (and
/// measured impacts), contact losses, the highest peak forces, the latest
/// first contact and settle (`None` if any member never settles), the
/// highest voltage, the longest saturation, the least energy removed, the
/// largest force noise, and the largest ratio of a later impact's peak to
/// the first impact's peak; its `impacts_counted_by` is the members' if
/// they agree, else [`ImpactCount::Mixed`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnsembleMetrics {
    /// Number of members.
    pub members: usize,
    /// Every member's metrics, in order.
    pub runs: Vec<ImpactMetrics>,
    /// The means; settle only if every member settles.
    pub mean: MeanMetrics,
    /// The worst member value of each metric (see the type docs).
    pub worst: ImpactMetrics,
    /// max over members of later_impact_peak_n / first_impact_peak_n
    /// (`None` if no member has a second impact): ≤ 1 means no bounce hit
    /// harder than the arrival.
    pub worst_later_over_first: Option<f64>,
    /// The longest saturation as a fraction of the run [-].
    pub worst_saturated_fraction: f64,
}

/// The mean of each metric over an ensemble.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeanMetrics {
    /// Mean impacts [-].
    pub impacts: f64,
    /// Mean contact losses [-].
    pub contact_losses: f64,
    /// Mean peak force [N].
    pub peak_force_n: f64,
    /// Mean first-contact time [s], over members with contact.
    pub first_contact_s: Option<f64>,
    /// Mean settle time [s]; `None` unless every member settles.
    pub settle_s: Option<f64>,
    /// Mean peak voltage [V].
    pub peak_voltage_v: f64,
    /// Mean time in saturation [s].
    pub saturated_s: f64,
}

impl EnsembleMetrics {
    /// Summarises `runs` (non-empty), each of `duration_s` [s].
    pub fn of(runs: &[ImpactMetrics], duration_s: f64) -> Option<Self> {
        runs.first()?;
        let n = runs.len() as f64;
        let mean = |f: &dyn Fn(&ImpactMetrics) -> f64| runs.iter().map(f).sum::<f64>() / n;
        let all = |f: &dyn Fn(&ImpactMetrics) -> Option<f64>| -> Option<Vec<f64>> {
            runs.iter().map(f).collect()
        };
        let some = |f: &dyn Fn(&ImpactMetrics) -> Option<f64>| -> Vec<f64> {
            runs.iter().filter_map(f).collect()
        };
        let max_of = |v: Vec<f64>| v.into_iter().reduce(f64::max);
        let ratio = runs
            .iter()
            .filter_map(|m| Some(m.later_impact_peak_n? / m.first_impact_peak_n?))
            .reduce(f64::max);
        let counted_by = if runs
            .iter()
            .all(|m| m.impacts_counted_by == runs[0].impacts_counted_by)
        {
            runs[0].impacts_counted_by
        } else {
            ImpactCount::Mixed
        };
        let worst = ImpactMetrics {
            impacts: runs.iter().map(|m| m.impacts).max().unwrap_or(0),
            impacts_counted_by: counted_by,
            contact_losses: runs.iter().map(|m| m.contact_losses).max().unwrap_or(0),
            measured_impacts: runs.iter().map(|m| m.measured_impacts).max().unwrap_or(0),
            force_noise_n: runs.iter().map(|m| m.force_noise_n).fold(0.0, f64::max),
            peak_force_n: runs
                .iter()
                .map(|m| m.peak_force_n)
                .fold(f64::NEG_INFINITY, f64::max),
            first_impact_peak_n: max_of(some(&|m| m.first_impact_peak_n)),
            later_impact_peak_n: max_of(some(&|m| m.later_impact_peak_n)),
            first_contact_s: max_of(some(&|m| m.first_contact_s)),
            settle_s: all(&|m| m.settle_s).and_then(max_of),
            peak_voltage_v: runs.iter().map(|m| m.peak_voltage_v).fold(0.0, f64::max),
            saturated_s: runs.iter().map(|m| m.saturated_s).fold(0.0, f64::max),
            piezo_energy_j: all(&|m| m.piezo_energy_j).and_then(|v| v.into_iter().reduce(f64::min)),
            truth_impacts: runs.iter().filter_map(|m| m.truth_impacts).max(),
        };
        let firsts = some(&|m| m.first_contact_s);
        Some(Self {
            members: runs.len(),
            mean: MeanMetrics {
                impacts: mean(&|m| f64::from(m.impacts)),
                contact_losses: mean(&|m| f64::from(m.contact_losses)),
                peak_force_n: mean(&|m| m.peak_force_n),
                first_contact_s: (!firsts.is_empty())
                    .then(|| firsts.iter().sum::<f64>() / firsts.len() as f64),
                settle_s: all(&|m| m.settle_s).map(|v| v.iter().sum::<f64>() / n),
                peak_voltage_v: mean(&|m| m.peak_voltage_v),
                saturated_s: mean(&|m| m.saturated_s),
            },
            worst_saturated_fraction: if duration_s > 0.0 {
                worst.saturated_s / duration_s
            } else {
                0.0
            },
            worst,
            worst_later_over_first: ratio,
            runs: runs.to_vec(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    const DT: f64 = 1e-4;
    const FD: f64 = 2.0;

    fn params() -> MetricParams {
        MetricParams::new(FD, 0.05, 0.05, 200.0).unwrap()
    }

    fn time(duration: f64) -> Vec<f64> {
        let n = (duration / DT).round() as usize + 1;
        (0..n).map(|i| i as f64 * DT).collect()
    }

    /// A half-sine bounce of peak `amp` [N] on [start, start + width].
    struct Bounce {
        start: f64,
        width: f64,
        amp: f64,
    }

    impl Bounce {
        fn at(&self, t: f64) -> f64 {
            let s = (t - self.start) / self.width;
            if (0.0..=1.0).contains(&s) {
                self.amp * (PI * s).sin()
            } else {
                0.0
            }
        }
    }

    /// Bounces, then from `t_final` an exponential approach to f_d with
    /// time constant `tau`: f = f_d·(1 − e^(−(t − t_final)/τ)).
    fn bouncing_force(t: &[f64], bounces: &[Bounce], t_final: f64, tau: f64) -> Vec<f64> {
        t.iter()
            .map(|&t| {
                let b: f64 = bounces.iter().map(|b| b.at(t)).sum();
                let settle = if t > t_final {
                    FD * (1.0 - (-(t - t_final) / tau).exp())
                } else {
                    0.0
                };
                b + settle
            })
            .collect()
    }

    fn three_bounces() -> Vec<Bounce> {
        vec![
            Bounce {
                start: 0.6,
                width: 0.004,
                amp: 30.0,
            },
            Bounce {
                start: 0.65,
                width: 0.003,
                amp: 12.0,
            },
            Bounce {
                start: 0.7,
                width: 0.002,
                amp: 5.0,
            },
        ]
    }

    #[test]
    fn bounces_then_settling_give_the_analytic_metrics() {
        let t = time(3.0);
        let (t_final, tau) = (0.8, 0.1);
        let f = bouncing_force(&t, &three_bounces(), t_final, tau);
        let run = RunTrace::new(&t, &f, &[]).unwrap();
        let m = impact_metrics(&run, &params());
        assert_eq!(m.impacts, 4, "three bounces plus the final contact");
        assert_eq!(m.contact_losses, 3);
        assert!((m.peak_force_n - 30.0).abs() < 1e-3, "{}", m.peak_force_n);
        // First bounce crosses 0.05 N where 30·sin(π s) = 0.05.
        let t_fc = 0.6 + 0.004 / PI * (0.05_f64 / 30.0).asin();
        let fc = m.first_contact_s.unwrap();
        assert!((fc - t_fc).abs() < 1e-6, "{fc} vs {t_fc}");
        // f_d(1 − e^(−s/τ)) ≥ 0.95 f_d from s = τ·ln 20.
        let t_settle = t_final + tau * 20.0_f64.ln();
        let ts = m.settle_s.unwrap();
        assert!((ts - t_settle).abs() < 1e-5, "{ts} vs {t_settle}");
        assert_eq!(m.peak_voltage_v, 0.0);
        assert_eq!(m.saturated_s, 0.0);
        assert!(
            m.saturated_s.is_sign_positive(),
            "+0, not −0, in JSON and tables"
        );
        assert_eq!(m.piezo_energy_j, None);
        assert_eq!(m.truth_impacts, None);
    }

    #[test]
    fn settling_from_above_uses_the_upper_band_edge() {
        let t = time(1.0);
        // Starts at 3 f_d and decays to f_d: f = f_d(1 + 2 e^(−t/τ)).
        let tau = 0.05;
        let f: Vec<f64> = t
            .iter()
            .map(|&t| FD * (1.0 + 2.0 * (-t / tau).exp()))
            .collect();
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        assert_eq!((m.impacts, m.contact_losses), (1, 0));
        assert_eq!(m.first_contact_s, Some(0.0), "contact at the first sample");
        // 2 e^(−t/τ) = 0.05 at t = τ ln 40.
        let expected = tau * 40.0_f64.ln();
        assert!((m.settle_s.unwrap() - expected).abs() < 1e-5);
    }

    #[test]
    fn never_in_contact() {
        let t = time(1.0);
        let f = vec![0.0; t.len()];
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        assert_eq!((m.impacts, m.contact_losses), (0, 0));
        assert_eq!(m.first_contact_s, None);
        assert_eq!(m.settle_s, None);
        assert_eq!(m.peak_force_n, 0.0);
    }

    #[test]
    fn never_settles_while_oscillating_outside_the_band() {
        let t = time(2.0);
        // ±10 % around f_d forever: it leaves the ±5 % band every period,
        // and the last sample (a cosine crest) is outside it.
        let f: Vec<f64> = t
            .iter()
            .map(|&t| FD * (1.0 + 0.1 * (2.0 * PI * 7.0 * t).cos()))
            .collect();
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        assert_eq!(m.settle_s, None);
        assert_eq!((m.impacts, m.contact_losses), (1, 0));
    }

    #[test]
    fn ending_with_a_contact_loss_never_settles() {
        let t = time(2.0);
        let f: Vec<f64> = t.iter().map(|&t| if t < 1.5 { FD } else { 0.0 }).collect();
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        assert_eq!(m.settle_s, None);
        assert_eq!((m.impacts, m.contact_losses), (1, 1));
    }

    #[test]
    fn contact_at_the_first_sample_counts_as_an_onset_there() {
        let t: Vec<f64> = time(1.0).iter().map(|x| x + 5.0).collect();
        let f = vec![FD; t.len()];
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        assert_eq!((m.impacts, m.contact_losses), (1, 0));
        assert_eq!(m.first_contact_s, Some(5.0));
        assert_eq!(m.settle_s, Some(5.0), "in the band from the first sample");
    }

    #[test]
    fn noisy_threshold_crossings_are_not_double_counted() {
        let t = time(1.0);
        // A slow ramp through the threshold with ±0.01 N of alternating
        // noise: a single threshold would chatter at every other sample.
        let f: Vec<f64> = t
            .iter()
            .enumerate()
            .map(|(i, &t)| 0.1 * t + if i % 2 == 0 { 0.01 } else { -0.01 })
            .collect();
        let naive = (1..f.len())
            .filter(|&i| f[i] > 0.05 && f[i - 1] <= 0.05)
            .count();
        assert!(naive > 10, "the trace must chatter across 0.05 N: {naive}");
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        assert_eq!((m.impacts, m.contact_losses), (1, 0));
        // The same noise on the way down is one loss.
        let down: Vec<f64> = f.iter().rev().copied().collect();
        let m = impact_metrics(&RunTrace::new(&t, &down, &[]).unwrap(), &params());
        assert_eq!((m.impacts, m.contact_losses), (1, 1));
    }

    #[test]
    fn release_threshold_is_configurable() {
        let t = time(0.01);
        // Up to 1 N, dip to 0.3 N, back to 1 N.
        let f: Vec<f64> = t
            .iter()
            .map(|&t| {
                if (0.004..0.006).contains(&t) {
                    0.3
                } else {
                    1.0
                }
            })
            .collect();
        let p = MetricParams::new(FD, 0.05, 0.5, 200.0).unwrap();
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &p);
        assert_eq!(m.impacts, 1, "0.3 N is above the default release 0.25 N");
        let p = p.with_release_threshold(0.4).unwrap();
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &p);
        assert_eq!((m.impacts, m.contact_losses), (2, 1));
    }

    #[test]
    fn voltage_peak_and_saturation_time() {
        let t = time(0.5); // 5001 samples
        let n = t.len();
        let mut a = vec![0.0; n];
        let mut b = vec![0.0; n];
        let mut c = vec![0.0; n];
        a[1000..2000].fill(200.0);
        b[1500..2500].fill(-200.0 * (1.0 - 1e-12));
        c[3000..4000].fill(199.9); // below the limit: not saturated
        c[4200] = -150.0;
        let v = vec![a, b, c];
        let f = vec![0.0; n];
        let m = impact_metrics(&RunTrace::new(&t, &f, &v).unwrap(), &params());
        assert!(
            (m.saturated_s - 1500.0 * DT).abs() < 1e-9,
            "{}",
            m.saturated_s
        );
        assert_eq!(m.peak_voltage_v, 200.0);
    }

    #[test]
    fn saturation_on_the_last_sample_has_no_duration() {
        let t = time(0.001);
        let n = t.len();
        let mut a = vec![0.0; n];
        a[n - 1] = 300.0;
        let m = impact_metrics(&RunTrace::new(&t, &vec![0.0; n], &[a]).unwrap(), &params());
        assert_eq!(m.saturated_s, 0.0);
        assert_eq!(m.peak_voltage_v, 300.0);
    }

    #[test]
    fn piezo_energy_is_the_increase_of_the_truth_column() {
        let t = time(1.0);
        let f = vec![0.0; t.len()];
        let e: Vec<f64> = t.iter().map(|&t| 0.003 + 0.01 * t * t).collect();
        let run = RunTrace::new(&t, &f, &[])
            .unwrap()
            .with_piezo_energy(&e)
            .unwrap();
        let m = impact_metrics(&run, &params());
        assert!((m.piezo_energy_j.unwrap() - 0.01).abs() < 1e-12);
    }

    /// White Gaussian noise of σ [N] from a fixed seed (Box–Muller).
    fn noise(n: usize, sigma: f64, seed: u64) -> Vec<f64> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let (u, v): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
                sigma * (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
            })
            .collect()
    }

    #[test]
    fn force_noise_estimates_sigma_and_ignores_impacts() {
        let t = time(3.0);
        let e = noise(t.len(), 0.02, 7);
        let sigma = force_noise(&e);
        assert!((sigma - 0.02).abs() < 0.001, "σ̂ {sigma}");
        // The bounces and the settling of a real run barely move it.
        let f: Vec<f64> = bouncing_force(&t, &three_bounces(), 0.8, 0.1)
            .iter()
            .zip(&e)
            .map(|(a, b)| a + b)
            .collect();
        let sigma = force_noise(&f);
        assert!((sigma - 0.02).abs() < 0.0015, "σ̂ {sigma}");
        // An ideal sensor: no noise, the configured thresholds.
        let ideal = bouncing_force(&t, &three_bounces(), 0.8, 0.1);
        assert!(force_noise(&ideal) < 1e-4, "{}", force_noise(&ideal));
        assert_eq!(params().thresholds_for_noise(0.0), (0.05, 0.025));
        assert_eq!(force_noise(&[1.0, 2.0]), 0.0);
    }

    #[test]
    fn noise_does_not_count_as_impacts_in_the_measured_force() {
        // σ = 0.02 N on the default 0.05 N threshold (the load cell of
        // issue 15): the configured threshold alone counts every noise
        // excursion; the noise-tied one counts the four real contacts.
        let t = time(3.0);
        let e = noise(t.len(), 0.02, 11);
        let naive = |f: &[f64]| {
            let mut on = false;
            let mut k = 0;
            for &x in f {
                if !on && x > 0.05 {
                    on = true;
                    k += 1;
                } else if on && x <= 0.025 {
                    on = false;
                }
            }
            k
        };
        assert!(naive(&e) > 100, "{} naive onsets", naive(&e));
        let m = impact_metrics(&RunTrace::new(&t, &e, &[]).unwrap(), &params());
        assert_eq!((m.impacts, m.contact_losses), (0, 0));
        assert_eq!(m.impacts_counted_by, ImpactCount::MeasuredForce);
        assert!((m.force_noise_n - 0.02).abs() < 0.001);
        let f: Vec<f64> = bouncing_force(&t, &three_bounces(), 0.8, 0.1)
            .iter()
            .zip(&e)
            .map(|(a, b)| a + b)
            .collect();
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        assert_eq!((m.impacts, m.contact_losses, m.measured_impacts), (4, 3, 4));
    }

    #[test]
    fn the_plant_s_count_is_shown_when_the_trace_carries_it() {
        let t = time(1.0);
        let n = t.len();
        // The measured force chatters (a biased, noisy sensor); the plant
        // located two onsets over the trace and ends in contact.
        let f: Vec<f64> = (0..n).map(|i| if i % 2 == 0 { 0.3 } else { 0.0 }).collect();
        let mut cf = vec![0.0; n];
        cf[200..300].fill(1.0);
        cf[600..].fill(2.0);
        let run = RunTrace::new(&t, &f, &[])
            .unwrap()
            .with_truth_onsets(2, &cf)
            .unwrap();
        let m = impact_metrics(&run, &params());
        assert_eq!(m.impacts_counted_by, ImpactCount::Plant);
        assert_eq!((m.impacts, m.contact_losses), (2, 1));
        assert_eq!(m.truth_impacts, Some(2));
        assert_ne!(m.measured_impacts, m.impacts);
        // A trace that starts in contact counts that onset, as the
        // measured count does.
        let mut cf0 = cf.clone();
        cf0[0..10].fill(0.5);
        let run = RunTrace::new(&t, &f, &[])
            .unwrap()
            .with_truth_onsets(2, &cf0)
            .unwrap();
        let m = impact_metrics(&run, &params());
        assert_eq!((m.impacts, m.contact_losses), (3, 2));
        // The column is checked.
        let e = RunTrace::new(&t, &f, &[])
            .unwrap()
            .with_truth_onsets(1, &cf[..3])
            .unwrap_err();
        assert!(e.to_string().contains("truth_contact_force"), "{e}");
        // An ensemble of members counted differently says so.
        let measured = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        let e = EnsembleMetrics::of(&[m.clone(), measured], 1.0).unwrap();
        assert_eq!(e.worst.impacts_counted_by, ImpactCount::Mixed);
        let e = EnsembleMetrics::of(&[m.clone(), m], 1.0).unwrap();
        assert_eq!(e.worst.impacts_counted_by, ImpactCount::Plant);
    }

    #[test]
    fn json_has_exactly_the_design_keys() {
        let t = time(0.01);
        let f = vec![0.0; t.len()];
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        let v = serde_json::to_value(&m).unwrap();
        let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "contact_losses",
                "first_contact_s",
                "first_impact_peak_n",
                "force_noise_n",
                "impacts",
                "impacts_counted_by",
                "later_impact_peak_n",
                "measured_impacts",
                "peak_force_n",
                "peak_voltage_v",
                "piezo_energy_j",
                "saturated_s",
                "settle_s"
            ]
        );
        assert_eq!(v["impacts_counted_by"], "measured_force");
        assert!(v["first_contact_s"].is_null());
        assert!(v["settle_s"].is_null());
        assert!(v["piezo_energy_j"].is_null());
        let back: ImpactMetrics = serde_json::from_value(v).unwrap();
        assert_eq!(back, m);
        let with_truth = ImpactMetrics {
            truth_impacts: Some(2),
            ..m
        };
        let v = serde_json::to_value(&with_truth).unwrap();
        assert_eq!(v["truth_impacts"], 2);
    }

    #[test]
    fn traces_are_checked() {
        let t = [0.0, 0.1, 0.2];
        let f = [0.0, 1.0, 2.0];
        assert_eq!(
            RunTrace::new(&[], &[], &[]).unwrap_err(),
            MetricsError::EmptyTrace
        );
        let e = RunTrace::new(&t, &f[..2], &[]).unwrap_err();
        assert_eq!(
            e,
            MetricsError::LengthMismatch {
                column: "force".into(),
                expected: 3,
                found: 2
            }
        );
        assert!(e.to_string().contains("force") && e.to_string().contains("expected 3"));
        let e = RunTrace::new(&[0.0, 0.1, 0.1], &f, &[]).unwrap_err();
        assert!(
            matches!(e, MetricsError::TimeNotIncreasing { index: 2, .. }),
            "{e}"
        );
        let e = RunTrace::new(&t, &[0.0, f64::NAN, 0.0], &[]).unwrap_err();
        assert!(matches!(e, MetricsError::NonFinite { index: 1, .. }), "{e}");
        let v = vec![vec![0.0; 3], vec![0.0, f64::INFINITY, 0.0]];
        let e = RunTrace::new(&t, &f, &v).unwrap_err();
        assert!(e.to_string().contains("v_pa[1][1]"), "{e}");
        let v = vec![vec![0.0; 3]; MAX_CHANNELS + 1];
        assert!(matches!(
            RunTrace::new(&t, &f, &v).unwrap_err(),
            MetricsError::TooManyChannels { found: 9, max: 8 }
        ));
        let run = RunTrace::new(&t, &f, &[]).unwrap();
        assert!(run.with_piezo_energy(&[0.0]).is_err());
    }

    #[test]
    fn params_are_checked() {
        assert!(MetricParams::new(0.0, 0.05, 0.05, 200.0).is_err());
        assert!(MetricParams::new(2.0, 1.0, 0.05, 200.0).is_err());
        assert!(MetricParams::new(2.0, 0.05, -0.1, 200.0).is_err());
        assert!(MetricParams::new(2.0, 0.05, 0.05, f64::NAN).is_err());
        let e = MetricParams::new(2.0, 0.05, 0.05, 200.0)
            .unwrap()
            .with_release_threshold(0.05)
            .unwrap_err();
        assert!(e.to_string().contains("contact_release_n"), "{e}");
        let p = MetricParams::from_config(&Config::embedded_default().unwrap()).unwrap();
        assert_eq!(p.f_desired(), 2.0);
        assert_eq!(p.contact_on(), 0.05);
        assert_eq!(p.contact_off(), 0.025);
        assert_eq!(p.voltage_limit(), 200.0);
        assert_eq!(p.settle_band(), 0.05);
    }

    proptest! {
        /// Onsets and losses alternate: impacts − losses is 1 exactly when
        /// the trace ends in contact, and a settled time lies in the trace.
        #[test]
        fn onsets_and_losses_alternate(f in proptest::collection::vec(-0.5f64..5.0, 1..300)) {
            let t: Vec<f64> = (0..f.len()).map(|i| i as f64 * DT).collect();
            let p = params();
            let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &p);
            let d = m.impacts - m.contact_losses;
            prop_assert!(d <= 1);
            prop_assert_eq!(m.force_noise_n, force_noise(&f));
            // Replay the trigger's final state independently.
            let (on, off) = p.thresholds_for_noise(m.force_noise_n);
            prop_assert!(off < on && on >= p.contact_on());
            let mut state = false;
            for &x in &f {
                if x > on { state = true } else if x <= off { state = false }
            }
            prop_assert_eq!(d == 1, state);
            prop_assert_eq!(m.first_contact_s.is_some(), m.impacts > 0);
            if let Some(s) = m.settle_s {
                prop_assert!(s >= t[0] && s <= t[t.len() - 1]);
                let last = f[f.len() - 1];
                prop_assert!((last - FD).abs() <= 0.05 * FD);
            }
        }
    }

    #[test]
    fn first_and_later_impact_peaks() {
        // Three contacts with peaks 5, 3 and 4 N (one sample each above
        // the threshold between zeros): first 5, later max(3, 4) = 4.
        let t = time(0.001);
        let mut f = vec![0.0; t.len()];
        f[2] = 5.0;
        f[5] = 3.0;
        f[8] = 4.0;
        let m = impact_metrics(&RunTrace::new(&t, &f, &[]).unwrap(), &params());
        assert_eq!(m.impacts, 3);
        assert_eq!(m.first_impact_peak_n, Some(5.0));
        assert_eq!(m.later_impact_peak_n, Some(4.0));
        // One contact only: no later peak.
        let mut g = vec![0.0; t.len()];
        g[3] = 2.0;
        g[4] = 2.5;
        let m1 = impact_metrics(&RunTrace::new(&t, &g, &[]).unwrap(), &params());
        assert_eq!(
            (m1.first_impact_peak_n, m1.later_impact_peak_n),
            (Some(2.5), None)
        );
        // The ensemble: worst impacts 3, worst later/first 4/5, mean
        // impacts 2, settle undefined (neither trace ends in the band).
        let e = EnsembleMetrics::of(&[m.clone(), m1.clone()], 0.01).unwrap();
        assert_eq!(e.members, 2);
        assert_eq!(e.worst.impacts, 3);
        assert_eq!(e.worst.peak_force_n, 5.0);
        assert_eq!(e.worst_later_over_first, Some(0.8));
        assert_eq!(e.mean.impacts, 2.0);
        assert_eq!(e.mean.settle_s, None);
        assert_eq!(e.worst.settle_s, None);
        assert!(EnsembleMetrics::of(&[], 1.0).is_none());
    }
}
