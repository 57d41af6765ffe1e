//! `[piezo]`: the material and the geometry of the bimorph plates and where
//! they sit on the link (the stations, one per channel).

use serde::{Deserialize, Serialize};

use super::*;

/// A piezoceramic material (datasheet constants).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PiezoMaterial {
    /// Compliance s11^E [m²/N]; E_p = 1/s11^E.
    pub s11_e: f64,
    /// Density ρ_p [kg/m³].
    pub density: f64,
    /// d31 [m/V] (negative for PZT).
    pub d31: f64,
    /// ε33^T/ε0 [-].
    pub eps33_rel: f64,
}

/// One plate's geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlateGeometry {
    /// a_p, across the beam [m].
    pub width: f64,
    /// b_p, along the beam [m].
    pub length: f64,
    /// s_p [m].
    pub thickness: f64,
}

/// The plates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PiezoConfig {
    /// PZT-5A constants.
    pub material: PiezoMaterial,
    /// Each actuator plate (two per channel: top and bottom).
    pub actuator: PlateGeometry,
    /// Each sensor plate (one per channel, outside the bottom plate).
    pub sensor: PlateGeometry,
    /// Start x of each bimorph pair from the clamp [m]; one per channel.
    pub stations: Vec<f64>,
}

/// The rules of the plates and their stations, then their physical ranges.
pub(super) fn validate_piezo(cfg: &Config, v: &mut Validator) {
    let b = &cfg.beam;
    let p = &cfg.piezo;
    v.positive("piezo.material.s11_e", p.material.s11_e);
    v.positive("piezo.material.density", p.material.density);
    v.finite_nonzero("piezo.material.d31", p.material.d31);
    v.positive("piezo.material.eps33_rel", p.material.eps33_rel);
    for (name, g) in [("actuator", &p.actuator), ("sensor", &p.sensor)] {
        v.positive(&format!("piezo.{name}.width"), g.width);
        v.positive(&format!("piezo.{name}.length"), g.length);
        v.positive(&format!("piezo.{name}.thickness"), g.thickness);
        if g.width > b.width * (1.0 + 1e-9) {
            v.fail(
                &format!("piezo.{name}.width"),
                g.width,
                format!("must be <= beam.width ({})", b.width),
            );
        }
    }
    if p.sensor.length > p.actuator.length {
        v.fail(
            "piezo.sensor.length",
            p.sensor.length,
            "must be <= piezo.actuator.length",
        );
    }
    if p.stations.len() > MAX_CHANNELS {
        v.fail(
            "piezo.stations",
            &p.stations,
            format!("at most {MAX_CHANNELS} channels"),
        );
    }
    let mut sorted = p.stations.clone();
    for (i, &x) in p.stations.iter().enumerate() {
        let key = format!("piezo.stations[{i}]");
        if !x.is_finite() || x < 0.0 {
            v.fail(&key, x, "must be >= 0");
        } else if x + p.actuator.length > b.length + 1e-12 {
            v.fail(
                &key,
                x,
                format!(
                    "plate must end on the beam: x + {} <= {}",
                    p.actuator.length, b.length
                ),
            );
        }
    }
    sorted.sort_by(f64::total_cmp);
    if sorted != p.stations {
        v.fail("piezo.stations", &p.stations, "must be in increasing order");
    } else if p
        .stations
        .windows(2)
        .any(|w| w[1] < w[0] + p.actuator.length - 1e-12)
    {
        v.fail("piezo.stations", &p.stations, "plates must not overlap");
    }
    let pm = &cfg.piezo.material;
    v.bounded(
        "piezo.material.s11_e",
        pm.s11_e,
        1e-13,
        1e-8,
        "m²/N",
        "a Young's modulus from 100 MPa to 10 TPa",
    );
    v.bounded(
        "piezo.material.density",
        pm.density,
        10.0,
        1e5,
        "kg/m³",
        "a solid",
    );
    let d31_ok = (1e-15..=1e-8).contains(&pm.d31.abs());
    if !d31_ok && !v.0.iter().any(|e| e.key() == "piezo.material.d31") {
        v.fail(
            "piezo.material.d31",
            pm.d31,
            "|d31| must be in [1e-15, 1e-8] m/V (any piezo material, PVDF to PMN-PT)",
        );
    }
    v.bounded(
        "piezo.material.eps33_rel",
        pm.eps33_rel,
        1.0,
        1e5,
        "",
        "a relative permittivity",
    );
    let k31_sq = pm.d31 * pm.d31 / (pm.s11_e * pm.eps33_rel * crate::model::section::EPSILON_0);
    if d31_ok && k31_sq.is_finite() && k31_sq >= 0.95 {
        v.fail(
            "piezo.material.d31",
            pm.d31,
            format!(
                "gives a coupling factor k31² = d31²/(s11_e·ε33^T) = {}, which must be below 0.95 \
                 (no material converts all its stored energy; PZT-5A has 0.12)",
                Compact(k31_sq)
            ),
        );
    }
    for (name, g) in [
        ("actuator", &cfg.piezo.actuator),
        ("sensor", &cfg.piezo.sensor),
    ] {
        for (what, x) in [
            ("width", g.width),
            ("length", g.length),
            ("thickness", g.thickness),
        ] {
            v.bounded(
                &format!("piezo.{name}.{what}"),
                x,
                MIN_DIMENSION,
                1.0,
                "m",
                "a plate",
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::config::tests::*;

    #[test]
    fn stations_rules() {
        use toml::Value::*;
        let arr = |v: &[f64]| Array(v.iter().map(|&x| Float(x)).collect());
        let (key, _) = first_key(with(|t| set(t, "piezo.stations", arr(&[0.0, 0.05]))));
        assert_eq!(key, "piezo.stations");
        let (key, _) = first_key(with(|t| set(t, "piezo.stations", arr(&[0.0, 0.45]))));
        assert_eq!(key, "piezo.stations[1]");
    }
}
