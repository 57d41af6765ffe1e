//! The plant ranges a flexlink gain set was verified on, and whether a
//! configured plant lies inside them.
//!
//! `flexlink design` synthesises the gains on the robustness set (the
//! `[robustness]` product around the config of that run) and writes, beside
//! them, the absolute ranges that set spans ([`verified_ranges`]): mode
//! counts, sensor models, K_e, tip mass, output delay, modal damping and
//! E_b·I_b, plus every other parameter the loop depends on, at its one
//! value (`fixed`).
//!
//! Before this, `flexlinkd` re-built the set around whatever it was
//! configured with and checked all 163 plants at every start (5–20 s), so
//! a configured K_e of 1.15e6, inside the ±20 % the gains were synthesised
//! for, was refused: the re-centred set reached 1.38e6. Now:
//!
//! - a configured plant inside the recorded ranges ([`outside`] is empty)
//!   is checked alone (one plant, three regimes, milliseconds), since the
//!   set it lies in was verified when the gains were made;
//! - a configured plant outside them, or gains without ranges (an older
//!   file, the paper profile), is checked on the re-centred set as before,
//!   and the log says which values lie outside, and by how much.
//!
//! Either way gains that are unstable on the configured plant are refused.

use core::fmt;
use std::collections::BTreeMap;

use crate::config::{Config, ModalDamping, VerifiedRanges};

/// One configured value outside the verified ranges.
#[derive(Debug, Clone, PartialEq)]
pub struct Outside {
    /// The config key.
    pub key: String,
    /// The configured value.
    pub value: f64,
    /// The verified range [min, max] (equal ends for a fixed value).
    pub range: [f64; 2],
}

impl fmt::Display for Outside {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.range[0] == self.range[1] {
            write!(
                f,
                "{} = {} (verified at {} only)",
                self.key, self.value, self.range[0]
            )
        } else {
            write!(
                f,
                "{} = {} (verified over [{}, {}])",
                self.key, self.value, self.range[0], self.range[1]
            )
        }
    }
}

/// The parameters a gain set's loop depends on that the robustness set
/// holds at one value: key → value.
pub fn fixed_params(cfg: &Config) -> BTreeMap<String, f64> {
    let mut m = BTreeMap::new();
    let mut put = |k: &str, v: f64| {
        m.insert(k.to_string(), v);
    };
    put("control.rate_hz", cfg.control.rate_hz);
    put("control.force.desired", cfg.control.force.desired);
    put("control.force.kpf", cfg.control.force.kpf);
    put("control.approach.kp", cfg.control.approach.kp);
    put("control.approach.kd", cfg.control.approach.kd);
    put("beam.length", cfg.beam.length);
    put("beam.thickness", cfg.beam.thickness);
    put("beam.width", cfg.beam.width);
    put("beam.mass_per_length", cfg.beam.mass_per_length);
    put("hub.inertia", cfg.hub.inertia);
    put("hub.damping", cfg.hub.damping);
    put("hub.radius", cfg.hub.radius);
    put("tip.inertia", cfg.tip.inertia);
    put(
        "plant.amplifier_bandwidth_hz",
        cfg.plant.amplifier_bandwidth_hz,
    );
    let p = &cfg.piezo;
    put("piezo.material.s11_e", p.material.s11_e);
    put("piezo.material.density", p.material.density);
    put("piezo.material.d31", p.material.d31);
    put("piezo.material.eps33_rel", p.material.eps33_rel);
    for (name, g) in [("actuator", &p.actuator), ("sensor", &p.sensor)] {
        put(&format!("piezo.{name}.width"), g.width);
        put(&format!("piezo.{name}.length"), g.length);
        put(&format!("piezo.{name}.thickness"), g.thickness);
    }
    for (i, x) in p.stations.iter().enumerate() {
        put(&format!("piezo.stations[{i}]"), *x);
    }
    put("model.element_length", cfg.model.element_length);
    m
}

fn span(values: impl Iterator<Item = f64>) -> [f64; 2] {
    values.fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], x| {
        [lo.min(x), hi.max(x)]
    })
}

/// The absolute ranges that the robustness set of `cfg` (with the
/// configured plant) spans: what `flexlink design` records.
pub fn verified_ranges(cfg: &Config) -> VerifiedRanges {
    let r = &cfg.robustness;
    let period = cfg.period();
    let with = |list: &[f64], base: f64, configured: f64| {
        span(list.iter().map(|s| s * base).chain([configured]))
    };
    let modes = span(
        r.modes
            .iter()
            .map(|&n| n as f64)
            .chain([cfg.plant.modes as f64]),
    );
    let mut sensors = r.exact_sensor.clone();
    if !sensors.contains(&cfg.plant.exact_sensor) {
        sensors.push(cfg.plant.exact_sensor);
    }
    sensors.sort_unstable();
    sensors.dedup();
    VerifiedRanges {
        modes: [modes[0] as usize, modes[1] as usize],
        exact_sensor: sensors,
        contact_stiffness: with(
            &r.contact_stiffness_scale,
            cfg.contact.stiffness,
            cfg.contact.stiffness,
        ),
        tip_mass: with(&r.tip_mass_scale, cfg.tip.mass, cfg.tip.mass),
        output_delay: with(&r.output_delay_periods, period, cfg.plant.output_delay),
        modal_damping: span(
            cfg.model
                .modal_damping
                .values()
                .iter()
                .flat_map(|&z| with(&r.modal_damping_scale, z, z)),
        ),
        modal_damping_per_mode: match &cfg.model.modal_damping {
            ModalDamping::Uniform(_) => None,
            ModalDamping::PerMode(list) => Some(
                list.iter()
                    .map(|&z| with(&r.modal_damping_scale, z, z))
                    .collect(),
            ),
        },
        flexural_rigidity: with(
            &r.flexural_rigidity_scale,
            cfg.beam.flexural_rigidity,
            cfg.beam.flexural_rigidity,
        ),
        fixed: fixed_params(cfg),
    }
}

/// Relative slack on range ends and fixed values (a value written to TOML
/// and read back is exact; this only forgives arithmetic like 0.8·x).
const SLACK: f64 = 1e-9;

fn inside(x: f64, [lo, hi]: [f64; 2]) -> bool {
    x >= lo - SLACK * lo.abs() && x <= hi + SLACK * hi.abs()
}

/// The configured values of `cfg` that lie outside `ranges` (empty: the
/// configured plant is one the gains were verified on).
pub fn outside(ranges: &VerifiedRanges, cfg: &Config) -> Vec<Outside> {
    let mut out = Vec::new();
    let mut check = |key: &str, value: f64, range: [f64; 2]| {
        if !inside(value, range) {
            out.push(Outside {
                key: key.to_string(),
                value,
                range,
            });
        }
    };
    let m = [ranges.modes[0] as f64, ranges.modes[1] as f64];
    check("plant.modes", cfg.plant.modes as f64, m);
    if !ranges.exact_sensor.contains(&cfg.plant.exact_sensor) {
        let v = f64::from(u8::from(cfg.plant.exact_sensor));
        check("plant.exact_sensor", v, [1.0 - v, 1.0 - v]);
    }
    check(
        "contact.stiffness",
        cfg.contact.stiffness,
        ranges.contact_stiffness,
    );
    check("tip.mass", cfg.tip.mass, ranges.tip_mass);
    check(
        "plant.output_delay",
        cfg.plant.output_delay,
        ranges.output_delay,
    );
    match (&cfg.model.modal_damping, &ranges.modal_damping_per_mode) {
        (ModalDamping::Uniform(z), None) => check("model.modal_damping", *z, ranges.modal_damping),
        (configured, per_mode) => {
            // Mode by mode, each against its own range (or the common one),
            // over as many modes as either side lists.
            let listed = per_mode.as_ref().map_or(1, Vec::len);
            for i in 0..configured.values().len().max(listed) {
                let range = per_mode
                    .as_ref()
                    .and_then(|p| p.get(i).or(p.last()))
                    .copied()
                    .unwrap_or(ranges.modal_damping);
                check(
                    &format!("model.modal_damping[{i}]"),
                    configured.of(i),
                    range,
                );
            }
        }
    }
    check(
        "beam.flexural_rigidity",
        cfg.beam.flexural_rigidity,
        ranges.flexural_rigidity,
    );
    let fixed = fixed_params(cfg);
    for (key, value) in &fixed {
        match ranges.fixed.get(key) {
            Some(&v) => check(key, *value, [v, v]),
            None => check(key, *value, [f64::NAN, f64::NAN]),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Config {
        Config::embedded_default().unwrap()
    }

    #[test]
    fn the_default_set_spans_the_configured_ranges() {
        let c = cfg();
        let r = verified_ranges(&c);
        assert_eq!(r.modes, [8, 16]);
        assert_eq!(r.exact_sensor, vec![false, true]);
        // K_e ±20 % of 1e6, tip ±20 % of 0.5 kg, delay 0…1 period.
        assert!((r.contact_stiffness[0] - 0.8e6).abs() < 1e-6);
        assert!((r.contact_stiffness[1] - 1.2e6).abs() < 1e-6);
        assert!((r.tip_mass[0] - 0.4).abs() < 1e-12 && (r.tip_mass[1] - 0.6).abs() < 1e-12);
        assert_eq!(r.output_delay, [0.0, 1e-4]);
        assert!(outside(&r, &c).is_empty());
    }

    #[test]
    fn inside_is_accepted_and_outside_is_named() {
        let c = cfg();
        let r = verified_ranges(&c);
        // 1.15e6 lies inside the ±20 % (the re-centred check refused it).
        let mut inside_cfg = c.clone();
        inside_cfg.contact.stiffness = 1.15e6;
        inside_cfg.plant.modes = 12;
        inside_cfg.tip.mass = 0.45;
        assert!(outside(&r, &inside_cfg).is_empty());
        // 1.3e6 does not; nor does another hub or loop rate.
        let mut out_cfg = c.clone();
        out_cfg.contact.stiffness = 1.3e6;
        out_cfg.hub.inertia = 0.06;
        out_cfg.control.rate_hz = 5000.0;
        let o = outside(&r, &out_cfg);
        let keys: Vec<&str> = o.iter().map(|x| x.key.as_str()).collect();
        assert_eq!(
            keys,
            ["contact.stiffness", "control.rate_hz", "hub.inertia"]
        );
        let msg = o[0].to_string();
        assert!(msg.contains("1300000") && msg.contains("[800000"), "{msg}");
        assert!(
            o[2].to_string().contains("verified at 0.05 only"),
            "{}",
            o[2]
        );
    }

    #[test]
    fn ranges_round_trip_through_the_gains_file() {
        let r = verified_ranges(&cfg());
        let text = toml::to_string(&r).unwrap();
        let back: VerifiedRanges = toml::from_str(&text).unwrap();
        assert_eq!(back, r);
    }
}
