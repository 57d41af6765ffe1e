//! The gains files: the paper profile's G1, G2 (`config/gains.toml`) and
//! the flexlink profile's rate feedback with the ranges it was verified on
//! (`config/gains-flexlink.toml`), and their rules.

use serde::{Deserialize, Serialize};
use std::fmt;

use super::*;

/// The piezo gain matrices G1 and G2 (Eq. 10), m×m, as stored in a gains
/// file and parsed once: each is a [`SquareGain`], so no consumer reads rows
/// again. Whether m matches the configured channels, and symmetry and
/// semi-definiteness, are checked by [`validate_gains`], which needs the
/// config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Where the gains came from (free text).
    pub source: String,
    /// G1 [V/V]: row i is piezo actuator i's voltage per volt of sensor j.
    pub g1: SquareGain,
    /// G2 [V·s/V]: as G1, per volt per second of sensor j.
    pub g2: SquareGain,
}

/// A square, finite gain matrix: in a file, one TOML array per row
/// (row-major); in memory, a `DMatrix`. Both rules are checked when the file
/// is parsed, so an error names the key (`gains.g1`) and the row.
#[derive(Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<Vec<f64>>", into = "Vec<Vec<f64>>")]
pub struct SquareGain(nalgebra::DMatrix<f64>);

impl SquareGain {
    /// Checks that `m` is square and finite.
    pub fn new(m: nalgebra::DMatrix<f64>) -> Result<Self, String> {
        if !m.is_square() {
            return Err(format!(
                "expected a square matrix, got {}x{}",
                m.nrows(),
                m.ncols()
            ));
        }
        if let Some(k) = m.iter().position(|x| !x.is_finite()) {
            let (j, i) = (k / m.nrows(), k % m.nrows());
            return Err(format!(
                "expected finite entries, got {} in row {} column {}",
                m[(i, j)],
                i + 1,
                j + 1
            ));
        }
        Ok(Self(m))
    }

    /// `x` times the n×n identity.
    pub fn diagonal(n: usize, x: f64) -> Self {
        Self(nalgebra::DMatrix::from_diagonal_element(n, n, x))
    }

    /// The matrix.
    pub fn matrix(&self) -> &nalgebra::DMatrix<f64> {
        &self.0
    }

    /// Its size, m (rows = columns).
    pub fn channels(&self) -> usize {
        self.0.nrows()
    }
}

impl TryFrom<Vec<Vec<f64>>> for SquareGain {
    type Error = String;
    fn try_from(rows: Vec<Vec<f64>>) -> Result<Self, String> {
        let m = rows.len();
        if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.len() != m) {
            return Err(format!(
                "expected a square matrix of {m} rows of {m} entries, got row {} with {} entries",
                i + 1,
                r.len()
            ));
        }
        Self::new(nalgebra::DMatrix::from_fn(m, m, |i, j| rows[i][j]))
    }
}

impl From<SquareGain> for Vec<Vec<f64>> {
    fn from(g: SquareGain) -> Self {
        g.0.row_iter()
            .map(|r| r.iter().copied().collect())
            .collect()
    }
}

/// Rows, as the file writes them (a `DMatrix`'s own `Debug` shows its
/// storage, which an error message should not).
impl fmt::Debug for SquareGain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list()
            .entries(
                self.0
                    .row_iter()
                    .map(|r| r.iter().copied().collect::<Vec<f64>>()),
            )
            .finish()
    }
}

/// The flexlink profile's gains (`control.flexlink.gains`), as written by
/// `flexlink design`: the rate-feedback law of
/// [`crate::discrete::rate_feedback`] in continuous form.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlexlinkGains {
    /// Where the gains came from (free text).
    pub source: String,
    /// K, (1 + m) rows [τ_fb in N·m; v_pa,1…m in V] × (2 + m) columns
    /// [per rad/s of θ̇; per N/s of ḟ; per V/s of v̇_ps,1…m].
    pub rate_gain: Vec<Vec<f64>>,
    /// ω_r of the sensor roll-off L(s) [rad/s].
    pub sensor_rolloff_rad_s: f64,
    /// ζ_r of the sensor roll-off [-].
    pub sensor_rolloff_damping: f64,
    /// ω_t of the torque roll-off T(s) [rad/s].
    pub torque_rolloff_rad_s: f64,
    /// ζ_t of the torque roll-off [-].
    pub torque_rolloff_damping: f64,
    /// ω_w of the θ̇ washout on the piezo rows [rad/s].
    pub washout_rad_s: f64,
    /// The plants the gains were synthesised and verified on, in absolute
    /// values (written by `flexlink design`; absent in older files). A
    /// configured plant inside these ranges starts after a check of the
    /// configured plant alone (`crate::stability::verified`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub verified: Option<VerifiedRanges>,
}

/// The largest magnitude of any value of a `[verified]` section: every
/// physical quantity there is far below it, and a value beyond it can only
/// be a corrupted or hand-edited file.
pub const MAX_VERIFIED_VALUE: f64 = 1e12;

/// Checks a `[verified]` section: every value finite and at most
/// [`MAX_VERIFIED_VALUE`] in magnitude, every range with min ≤ max.
fn validate_verified(v: &mut Validator, r: &VerifiedRanges) {
    let key = |k: &str| format!("flexlink_gains.verified.{k}");
    let value = |v: &mut Validator, k: String, x: f64| {
        if !(x.is_finite() && x.abs() <= MAX_VERIFIED_VALUE) {
            v.fail(
                &k,
                x,
                format!("must be finite and at most {MAX_VERIFIED_VALUE:e} in magnitude"),
            );
        }
    };
    for (k, range) in [
        ("contact_stiffness", r.contact_stiffness),
        ("tip_mass", r.tip_mass),
        ("output_delay", r.output_delay),
        ("modal_damping", r.modal_damping),
        ("flexural_rigidity", r.flexural_rigidity),
    ] {
        value(v, key(&format!("{k}[0]")), range[0]);
        value(v, key(&format!("{k}[1]")), range[1]);
        if range[0] > range[1] {
            v.fail(&key(k), range, "must be [min, max] with min <= max");
        }
    }
    for (i, range) in r.modal_damping_per_mode.iter().flatten().enumerate() {
        value(v, key(&format!("modal_damping_per_mode[{i}][0]")), range[0]);
        value(v, key(&format!("modal_damping_per_mode[{i}][1]")), range[1]);
        if range[0] > range[1] {
            v.fail(
                &key(&format!("modal_damping_per_mode[{i}]")),
                range,
                "must be [min, max] with min <= max",
            );
        }
    }
    if r.modes[0] > r.modes[1] || r.modes[1] > MAX_MODES {
        v.fail(
            &key("modes"),
            r.modes,
            format!("must be [min, max] with min <= max <= {MAX_MODES}"),
        );
    }
    for (k, x) in &r.fixed {
        value(v, key(&format!("fixed.{k}")), *x);
    }
}

/// The absolute plant ranges a gain set was verified on
/// (`[verified]` of a flexlink gains file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifiedRanges {
    /// Plant mode counts [min, max] [-].
    pub modes: [usize; 2],
    /// Sensor models verified: false = Eq. 7, true = exact.
    pub exact_sensor: Vec<bool>,
    /// K_e [min, max] [N/m^1.5].
    pub contact_stiffness: [f64; 2],
    /// Tip mass [min, max] [kg].
    pub tip_mass: [f64; 2],
    /// Output delay [min, max] [s].
    pub output_delay: [f64; 2],
    /// Open-loop modal damping ratio [min, max] [-], over every mode.
    pub modal_damping: [f64; 2],
    /// With a per-mode `model.modal_damping`: [min, max] of each mode's
    /// ratio, the last entry for every mode beyond the list [-].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub modal_damping_per_mode: Option<Vec<[f64; 2]>>,
    /// E_b·I_b [min, max] [N·m²].
    pub flexural_rigidity: [f64; 2],
    /// Everything else the loop depends on, held at one value in the
    /// synthesis: key → value (SI units of that key).
    pub fixed: std::collections::BTreeMap<String, f64>,
}

/// Checks the shape and ranges of the flexlink profile's gains for m
/// channels: K is (1 + m) × (2 + m) and finite, every roll-off and the
/// washout positive and finite.
pub fn validate_flexlink_gains(g: &FlexlinkGains, m: usize) -> Result<(), ConfigErrors> {
    let mut v = Validator::default();
    if let Some(r) = &g.verified {
        validate_verified(&mut v, r);
    }
    if g.rate_gain.len() != 1 + m || g.rate_gain.iter().any(|r| r.len() != 2 + m) {
        v.fail(
            "flexlink_gains.rate_gain",
            &g.rate_gain,
            format!(
                "must be {}x{} (1 + channels rows: torque, each channel; 2 + channels columns: θ̇, ḟ, each v̇_ps)",
                1 + m,
                2 + m
            ),
        );
    } else if g.rate_gain.iter().flatten().any(|x| !x.is_finite()) {
        v.fail("flexlink_gains.rate_gain", &g.rate_gain, "must be finite");
    } else if let Some(x) = g
        .rate_gain
        .iter()
        .flatten()
        .find(|x| x.abs() > MAX_GAIN_ENTRY)
    {
        v.fail(
            "flexlink_gains.rate_gain",
            x,
            format!(
                "every entry must be within ±{} (SI units)",
                Compact(MAX_GAIN_ENTRY)
            ),
        );
    }
    v.positive(
        "flexlink_gains.sensor_rolloff_rad_s",
        g.sensor_rolloff_rad_s,
    );
    v.positive(
        "flexlink_gains.sensor_rolloff_damping",
        g.sensor_rolloff_damping,
    );
    v.positive(
        "flexlink_gains.torque_rolloff_rad_s",
        g.torque_rolloff_rad_s,
    );
    v.positive(
        "flexlink_gains.torque_rolloff_damping",
        g.torque_rolloff_damping,
    );
    v.positive("flexlink_gains.washout_rad_s", g.washout_rad_s);
    // The law's filters go through a matrix inverse (Tustin) and the
    // sampled loop's exponential: keep them physical.
    for (key, x) in [
        (
            "flexlink_gains.sensor_rolloff_rad_s",
            g.sensor_rolloff_rad_s,
        ),
        (
            "flexlink_gains.torque_rolloff_rad_s",
            g.torque_rolloff_rad_s,
        ),
    ] {
        v.bounded(key, x, 1.0, 1e6, "rad/s", "a roll-off corner");
    }
    for (key, x) in [
        (
            "flexlink_gains.sensor_rolloff_damping",
            g.sensor_rolloff_damping,
        ),
        (
            "flexlink_gains.torque_rolloff_damping",
            g.torque_rolloff_damping,
        ),
    ] {
        v.bounded(key, x, 1e-3, 10.0, "", "a roll-off damping ratio");
    }
    v.bounded(
        "flexlink_gains.washout_rad_s",
        g.washout_rad_s,
        1e-3,
        1e4,
        "rad/s",
        "a washout corner",
    );
    v.finish()
}

pub(super) fn prefix_gains(e: ConfigError) -> ConfigError {
    match e {
        ConfigError::Parse { key, reason } => ConfigError::Parse {
            key: format!("gains.{key}"),
            reason,
        },
        other => other,
    }
}

/// Checks that G1 and G2 (square and finite since parsing) are m×m,
/// symmetric and positive semi-definite (G = 0 is allowed: it switches the
/// term off).
pub fn validate_gains(g: &Gains, m: usize) -> Result<(), ConfigErrors> {
    let mut v = Validator::default();
    for (name, mat) in [("gains.g1", &g.g1), ("gains.g2", &g.g2)] {
        if mat.channels() != m {
            v.fail(
                name,
                mat,
                format!("must be {m}x{m} (one row and column per piezo channel)"),
            );
            continue;
        }
        // Square and finite already (SquareGain).
        let dm = mat.matrix().clone();
        if dm.amax() > MAX_GAIN_ENTRY {
            v.fail(
                name,
                mat,
                format!(
                    "every entry must be within ±{} (V/V, V·s/V)",
                    Compact(MAX_GAIN_ENTRY)
                ),
            );
            continue;
        }
        let scale = dm.amax().max(f64::MIN_POSITIVE);
        if (&dm - dm.transpose()).amax() > 1e-9 * scale {
            v.fail(name, mat, "must be symmetric");
            continue;
        }
        let eig = nalgebra::SymmetricEigen::new(dm);
        let min = eig.eigenvalues.min();
        if min < -1e-9 * scale {
            v.fail(
                name,
                mat,
                format!("must be positive semi-definite (smallest eigenvalue {min:.3e})"),
            );
        }
    }
    v.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gains_must_be_spd() {
        let g = Gains {
            source: "t".into(),
            g1: vec![vec![1.0, 2.0], vec![2.0, 1.0]].try_into().unwrap(),
            g2: SquareGain::diagonal(2, 0.0),
        };
        let e = validate_gains(&g, 2).unwrap_err();
        assert_eq!(e.0[0].key(), "gains.g1");
        assert!(e.to_string().contains("positive semi-definite"), "{e}");
        let g = Gains {
            source: "t".into(),
            g1: SquareGain::diagonal(1, 1.0),
            g2: SquareGain::diagonal(1, 1.0),
        };
        let e = validate_gains(&g, 2).unwrap_err();
        assert!(e.to_string().contains("must be 2x2"), "{e}");
        // An error shows the rows, not the DMatrix's storage.
        assert!(e.to_string().contains("[[1.0]]"), "{e}");
    }

    #[test]
    fn gain_matrices_are_checked_square_and_finite_when_parsed() {
        let ragged = "source = \"t\"\ng1 = [[1.0, 0.0], [0.0]]\ng2 = [[0.0, 0.0], [0.0, 0.0]]\n";
        let e = parse_toml::<Gains>(ragged).unwrap_err();
        assert_eq!(e.key(), "g1", "{e}");
        assert!(e.to_string().contains("row 2 with 1 entries"), "{e}");
        let e = SquareGain::new(nalgebra::DMatrix::from_row_slice(
            2,
            2,
            &[1.0, 0.0, f64::NAN, 1.0],
        ))
        .unwrap_err();
        assert!(e.contains("row 2 column 1"), "{e}");
        assert!(SquareGain::new(nalgebra::DMatrix::zeros(2, 3)).is_err());
        // Written back as rows, and read again to the same matrices.
        let g = parse_toml::<Gains>(DEFAULT_GAINS_TOML).unwrap();
        let again = parse_toml::<Gains>(&toml::to_string(&g).unwrap()).unwrap();
        assert_eq!(g, again);
        assert_eq!(g.g1.channels(), 4);
    }
}
