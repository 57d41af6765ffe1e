//! ID.toml: the config the fit started from, with the fitted values
//! written in, an `[identified]` section, and a robustness set that covers
//! the fit's uncertainty.
//!
//! The text is re-serialised from the parsed tables of C (the workspace
//! has no format-preserving TOML editor), so C's comments do not survive;
//! a header says where the file came from and `config/default.toml`
//! documents every key. Keys C did not write stay unwritten.
//!
//! - Each fitted parameter goes to its key; the structural damping becomes
//!   a per-mode `model.modal_damping` list over the plant's modes. A mode
//!   above the experiment's band was not measured: it gets the least
//!   damping measured on any mode, not the configured guess
//!   ([`written_damping`]), and the list's last entry holds for the modes
//!   beyond it (the robustness set's 16).
//! - `[robustness]`: an axis with a scale (`tip_mass_scale`,
//!   `modal_damping_scale`, `flexural_rigidity_scale`) is widened to
//!   1 ± 3σ (σ the relative standard error, the largest over the modes for
//!   the damping) where 3σ reaches beyond the axis' own range, so that
//!   `flexlink design --config ID.toml` centres on the identified plant and
//!   covers its uncertainty. A widened axis keeps its inner points and
//!   replaces its extremes (a one-point axis becomes [1 − 3σ, 1, 1 + 3σ]);
//!   3σ below [`MIN_WIDENING`] is left to the start-up check of the
//!   configured plant. A set that would exceed the config's plant limit is
//!   not widened, and the note says so.
//! - The gains paths point at files next to ID.toml (`<stem>-gains.toml`,
//!   a copy of C's paper gains, and `<stem>-gains-flexlink.toml`, which
//!   `flexlink design --config ID.toml --out …` writes), never at C's.
//!
//! The result is parsed and validated by the config loader before it is
//! returned, so an ID.toml that `flexlinkd` would refuse is never written.

use core::fmt;

use toml::{Table, Value};

use super::fit::{Estimate, Fit};
use super::frf::Frf;
use super::model::{GreyBox, Param};
use flexlink_model::config::{Config, IdentifiedChannel, IdentifiedConfig, IdentifiedParameter};

/// The smallest 3σ (relative) for which a robustness axis is widened.
pub const MIN_WIDENING: f64 = 0.03;

/// Where the fit came from and where ID.toml goes.
#[derive(Debug, Clone, PartialEq)]
pub struct Provenance {
    /// The recording [path, as given].
    pub recording: String,
    /// The config the fit started from [path, as given].
    pub config: String,
    /// The file stem of ID.toml: the gains files are `<stem>-gains.toml`
    /// and `<stem>-gains-flexlink.toml` beside it.
    pub stem: String,
    /// Whether the fit passed the quality gate.
    pub good: bool,
}

impl Provenance {
    /// The paper-gains file name next to ID.toml.
    pub fn paper_gains(&self) -> String {
        format!("{}-gains.toml", self.stem)
    }

    /// The flexlink-gains file name next to ID.toml.
    pub fn flexlink_gains(&self) -> String {
        format!("{}-gains-flexlink.toml", self.stem)
    }
}

/// ID.toml and what was changed in it.
#[derive(Debug, Clone, PartialEq)]
pub struct IdToml {
    /// The file's text.
    pub text: String,
    /// The parsed, validated config.
    pub config: Config,
    /// One line per robustness axis widened or left (for the report).
    pub notes: Vec<String>,
}

/// Why ID.toml could not be made.
#[derive(Debug, Clone, PartialEq)]
pub enum OutputError {
    /// C's text does not parse as TOML tables.
    Parse(String),
    /// The result breaks a rule of the config (a fitted value out of its
    /// key's bounds): the loader's message, naming the key.
    Invalid(String),
}

impl fmt::Display for OutputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Parse(e) => write!(f, "the config's text: {e}"),
            Self::Invalid(e) => write!(
                f,
                "the identified config breaks a rule of the config (a fitted value out of \
                 bounds?):\n{e}"
            ),
        }
    }
}

impl std::error::Error for OutputError {}

/// Sets `path` (dotted) in `t`, creating tables on the way.
fn set(t: &mut Table, path: &str, v: Value) {
    let mut parts: Vec<&str> = path.split('.').collect();
    let last = parts.pop().unwrap_or(path);
    let mut cur = t;
    for p in parts {
        cur = match cur
            .entry(p.to_string())
            .or_insert_with(|| Value::Table(Table::new()))
        {
            Value::Table(sub) => sub,
            other => {
                *other = Value::Table(Table::new());
                match other {
                    Value::Table(sub) => sub,
                    _ => return,
                }
            }
        };
    }
    cur.insert(last.to_string(), v);
}

/// The relative standard error of an estimate.
fn rel(e: &Estimate) -> f64 {
    if e.value != 0.0 {
        (e.std_error / e.value).abs()
    } else {
        0.0
    }
}

/// `axis` widened to cover 1 ± w, or None if it already does.
pub fn widen(axis: &[f64], w: f64) -> Option<Vec<f64>> {
    let lo = axis.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = axis.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (want_lo, want_hi) = (round4((1.0 - w).max(0.01)), round4((1.0 + w).min(10.0)));
    if w < MIN_WIDENING || (lo <= want_lo && hi >= want_hi) {
        return None;
    }
    let mut out: Vec<f64> = axis.iter().copied().filter(|&x| x > lo && x < hi).collect();
    out.push(lo.min(want_lo));
    out.push(hi.max(want_hi));
    if !out.iter().any(|&x| (x - 1.0).abs() < 1e-12) {
        out.push(1.0);
    }
    out.sort_by(f64::total_cmp);
    out.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
    Some(out)
}

/// Rounds a scale factor to 4 significant digits (a config a person reads).
fn round4(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let e = 10f64.powi(3 - x.abs().log10().floor() as i32);
    (x * e).round() / e
}

/// Builds ID.toml from C's text `base_text`, the grey box and the fit.
pub fn id_toml(
    base_text: &str,
    grey: &GreyBox,
    frf: &Frf,
    fit: &Fit,
    prov: &Provenance,
) -> Result<IdToml, OutputError> {
    let mut t: Table = base_text
        .parse()
        .map_err(|e: toml::de::Error| OutputError::Parse(e.to_string()))?;
    for e in &fit.estimates {
        if !matches!(e.param, Param::ModalDamping(_)) {
            set(&mut t, &e.param.key(), Value::Float(e.value));
        }
    }
    let zeta = written_damping(grey, &fit.x);
    set(
        &mut t,
        "model.modal_damping",
        Value::Array(zeta.iter().map(|&z| Value::Float(z)).collect()),
    );
    set(
        &mut t,
        "control.piezo.gains",
        Value::String(prov.paper_gains()),
    );
    set(
        &mut t,
        "control.flexlink.gains",
        Value::String(prov.flexlink_gains()),
    );

    // The robustness axes with scales.
    let find = |p: Param| fit.estimates.iter().find(|e| e.param == p);
    let damping_sigma = fit
        .estimates
        .iter()
        .filter(|e| matches!(e.param, Param::ModalDamping(_)))
        .map(rel)
        .fold(0.0, f64::max);
    let axes = [
        ("tip_mass_scale", find(Param::TipMass).map(rel)),
        ("modal_damping_scale", Some(damping_sigma)),
        (
            "flexural_rigidity_scale",
            find(Param::FlexuralRigidity).map(rel),
        ),
    ];
    let base = Config::from_toml(base_text).map_err(|e| OutputError::Invalid(e.to_string()))?;
    let r = &base.robustness;
    let current = |name: &str| -> Vec<f64> {
        match name {
            "tip_mass_scale" => r.tip_mass_scale.clone(),
            "modal_damping_scale" => r.modal_damping_scale.clone(),
            _ => r.flexural_rigidity_scale.clone(),
        }
    };
    let size = |axes: &[(String, usize)]| -> usize {
        let len = |n: &str, d: usize| axes.iter().find(|a| a.0 == n).map_or(d, |a| a.1);
        r.modes.len()
            * r.exact_sensor.len()
            * r.contact_stiffness_scale.len()
            * r.output_delay_periods.len()
            * len("tip_mass_scale", r.tip_mass_scale.len())
            * len("modal_damping_scale", r.modal_damping_scale.len())
            * len("flexural_rigidity_scale", r.flexural_rigidity_scale.len())
    };
    let mut widened: Vec<(String, Vec<f64>)> = Vec::new();
    let mut notes = Vec::new();
    for (name, sigma) in axes {
        let Some(s) = sigma else { continue };
        let axis = current(name);
        match widen(&axis, 3.0 * s) {
            Some(new) => {
                let new: Vec<f64> = new.into_iter().map(round4).collect();
                notes.push(format!(
                    "robustness.{name}: {axis:?} -> {new:?} (3σ = {:.2} %)",
                    300.0 * s
                ));
                widened.push((name.to_string(), new));
            }
            None => notes.push(format!(
                "robustness.{name}: {axis:?} kept (3σ = {:.2} % is inside it{})",
                300.0 * s,
                if 3.0 * s < MIN_WIDENING {
                    ", or below 3 %"
                } else {
                    ""
                }
            )),
        }
    }
    let lens: Vec<(String, usize)> = widened.iter().map(|(n, v)| (n.clone(), v.len())).collect();
    let plants = size(&lens);
    if plants > flexlink_model::config::MAX_ROBUST_PLANTS {
        notes.push(format!(
            "the widened set would have {plants} plants (at most {}): [robustness] left as it \
             was; widen it by hand, with fewer points on the other axes",
            flexlink_model::config::MAX_ROBUST_PLANTS
        ));
    } else {
        for (name, v) in widened {
            set(
                &mut t,
                &format!("robustness.{name}"),
                Value::Array(v.into_iter().map(Value::Float).collect()),
            );
        }
    }

    let identified = IdentifiedConfig {
        recording: prov.recording.clone(),
        config: prov.config.clone(),
        verdict: if prov.good { "good" } else { "poor" }.into(),
        periods: frf.periods as u64,
        lines: frf.lines.len() as u64,
        chi2_reduced: fit.chi2_reduced(),
        fit_seconds: fit.seconds,
        channel: fit
            .channels
            .iter()
            .map(|c| IdentifiedChannel {
                name: c.name.clone(),
                residual: c.residual,
                vaf: c.vaf,
                coherence: c.coherence,
                coherent_power: c.coherent_power,
            })
            .collect(),
        parameter: fit
            .estimates
            .iter()
            .map(|e| IdentifiedParameter {
                key: e.param.key(),
                initial: e.initial,
                value: e.value,
                std_error: e.std_error,
            })
            .collect(),
    };
    let id_value = Value::try_from(&identified).map_err(|e| OutputError::Parse(e.to_string()))?;
    t.insert("identified".into(), id_value);

    let body = toml::to_string(&t).map_err(|e| OutputError::Parse(e.to_string()))?;
    let text = format!(
        "# Written by `flexlink identify` from the recording {} and the config {}.\n\
         # The fitted values are in place; [identified] says how good the fit was and\n\
         # gives each parameter's standard error. Every key is documented with its unit\n\
         # in config/default.toml (this file is re-serialised, its comments are not kept).\n\
         # Next: flexlink design --config <this file> --out {}\n\n{body}",
        prov.recording,
        prov.config,
        prov.flexlink_gains()
    );
    let config = Config::from_toml(&text).map_err(|e| OutputError::Invalid(e.to_string()))?;
    Ok(IdToml {
        text,
        config,
        notes,
    })
}

/// The per-mode damping ID.toml gets: the fitted ζ of every identified
/// mode, and for each mode the experiment did not reach, the least fitted ζ.
///
/// The configured ζ of an unmeasured mode is a datasheet guess, and usually
/// an optimistic one: on a true plant at 0.2 % whose modes 6–8 kept the
/// configured 1 %, gains synthesised on ID.toml limit-cycled on those modes
/// (found by the acceptance run). Less structural damping is the
/// harder plant for the synthesis (its margin is half a mode's own ζ, and
/// spillover grows as damping falls), so the least measured value is the
/// cautious stand-in; a lab that measures the high modes fits them instead.
pub fn written_damping(grey: &GreyBox, x: &[f64]) -> Vec<f64> {
    let mut zeta = grey.zeta(x);
    let fitted: Vec<usize> = grey
        .params
        .iter()
        .filter_map(|p| match p {
            Param::ModalDamping(i) => Some(*i),
            _ => None,
        })
        .collect();
    let least = fitted
        .iter()
        .map(|&i| zeta[i])
        .fold(f64::INFINITY, f64::min);
    if least.is_finite() {
        for (i, z) in zeta.iter_mut().enumerate() {
            if !fitted.contains(&i) {
                *z = least;
            }
        }
    }
    zeta
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_axis_is_widened_only_past_its_range() {
        assert_eq!(widen(&[0.8, 1.0, 1.2], 0.1), None);
        assert_eq!(widen(&[0.8, 1.0, 1.2], 0.3), Some(vec![0.7, 1.0, 1.3]));
        assert_eq!(widen(&[1.0], 0.06), Some(vec![0.94, 1.0, 1.06]));
        assert_eq!(widen(&[1.0], 0.001), None);
        // One side only: the other extreme stays.
        assert_eq!(widen(&[0.5, 1.0, 1.05], 0.2), Some(vec![0.5, 1.0, 1.2]));
        assert_eq!(widen(&[1.0], 2.0), Some(vec![0.01, 1.0, 3.0]));
    }
}
