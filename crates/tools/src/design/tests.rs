//! Synthesis-level tests: the default design, determinism, infeasible
//! requests, the amplifier constraint, the energy-scaled variant and the
//! spillover check. They run the real solver (CI runs them with
//! `cargo test --release`).

use std::sync::OnceLock;

use nalgebra::DMatrix;

use super::*;
use flexlink_model::config::{self, Config, Gains};
use flexlink_model::model::modal;

fn default_cfg() -> Config {
    Config::embedded_default().unwrap()
}

/// The default config with 4 starts: for the tests that vary the config
/// (a debug build takes ~50 s for the full default design).
fn small_cfg() -> Config {
    let mut c = default_cfg();
    c.design.starts = 4;
    c
}

/// The default design, computed once for the tests that only read it.
fn default_result() -> &'static DesignResult {
    static R: OnceLock<DesignResult> = OnceLock::new();
    R.get_or_init(|| synthesize(&default_cfg()).unwrap())
}

fn assert_spd(name: &str, g: &DMatrix<f64>) {
    let scale = g.amax();
    assert!(
        (g - g.transpose()).amax() <= 1e-14 * scale,
        "{name} is not symmetric"
    );
    assert!(
        nalgebra::Cholesky::new(g.clone()).is_some(),
        "{name} not PD"
    );
    let min = nalgebra::SymmetricEigen::new(g.clone()).eigenvalues.min();
    assert!(min > 0.0, "{name}: smallest eigenvalue {min}");
}

#[test]
fn default_config_ends_feasible_and_stable() {
    let cfg = default_cfg();
    let r = default_result();
    assert!(r.feasible, "{}", r.table());
    assert!(r.violations.is_empty());
    assert!(r.ensure_feasible().is_ok());
    let band = cfg.design.frequency_band;
    assert_eq!(r.modes.len(), cfg.design.modes);
    for row in &r.modes {
        assert!(!row.overdamped);
        assert!(
            row.zeta * row.omega_d >= row.mu,
            "mode {}: ζω_d {} < μ {}",
            row.mode,
            row.zeta * row.omega_d,
            row.mu
        );
        assert!(
            row.omega_d >= (1.0 - band) * row.omega_d_open,
            "mode {}",
            row.mode
        );
        assert!(
            row.omega_d <= (1.0 + band) * row.omega_d_open,
            "mode {}",
            row.mode
        );
        assert!(row.zeta >= row.zeta_desired * 0.95, "mode {}", row.mode);
        assert!(row.volts_per_mm.is_finite() && row.volts_per_mm > 0.0);
    }
    assert_spd("G1", &r.g1);
    assert_spd("G2", &r.g2);
    assert!(r.g1_min_eigenvalue > 0.0 && r.g2_min_eigenvalue > 0.0);
    // Eq. 12 closed loop, by the model's own (faer) modal analysis.
    for model in [
        StructuralModel::design(&cfg).unwrap(),
        StructuralModel::plant(&cfg).unwrap(),
    ] {
        let s = modal::closed_loop(&model, &r.g1, &r.g2).unwrap();
        let n = model.modes();
        assert_eq!(2 * s.modes.len() + s.real.len(), 2 * n);
        for m in &s.modes {
            assert!(
                m.pole.lambda.re < 0.0,
                "N = {n}: unstable {}",
                m.pole.lambda
            );
        }
        for p in &s.real {
            assert!(p.lambda.re < 0.0, "N = {n}: unstable {}", p.lambda);
        }
    }
    assert_eq!(r.spillover.len(), cfg.plant.modes);
    assert!(r.spillover.iter().all(|row| row.stable));
    assert!(
        r.spillover
            .iter()
            .take(4)
            .all(|row| row.zeta_desired.is_some())
    );
}

#[test]
fn kappa_sits_at_the_highest_mode_bound() {
    let r = default_result();
    assert_eq!(r.kappa_variant, KappaVariant::Paper);
    assert_eq!(r.kappa, r.kappa_paper);
    // The rigorous bound is a bound, the modal bound is set by mode N and
    // matches ω_n,N/√(1 − ζ_N²), and κ is at it within 1 %.
    assert!(
        r.kappa >= r.kappa_bound_rigorous,
        "{} < {}",
        r.kappa,
        r.kappa_bound_rigorous
    );
    assert_eq!(r.kappa_bound_mode, 4);
    assert!((r.kappa_bound / r.kappa_bound_approx - 1.0).abs() < 1e-3);
    assert!(r.at_bound && r.kappa <= 1.01 * r.kappa_bound);
    // And the bound is what the highest mode's eigenvalue gives alone.
    let m4 = &r.modes[3];
    assert!((r.kappa_bound_approx - m4.omega_n / (1.0 - m4.zeta * m4.zeta).sqrt()).abs() < 1e-9);
    assert!(r.kappa_star >= r.kappa_bound_rigorous);
    assert!(r.kappa <= r.kappa_star * (1.0 + solve::KAPPA_TIE));
}

#[test]
fn renderings_round_trip() {
    let r = default_result();
    // The gains file parses as config::Gains, holds the exact gains, and
    // passes the config's own validation.
    let text = r.gains_toml();
    let g: Gains = config::parse_toml(&text).unwrap();
    assert!(g.source.contains("seed 20261213"), "{}", g.source);
    assert!(g.source.contains("embedded default config"));
    assert!(g.source.contains("feasible"));
    for i in 0..4 {
        for j in 0..4 {
            assert_eq!(g.g1.matrix()[(i, j)].to_bits(), r.g1[(i, j)].to_bits());
            assert_eq!(g.g2.matrix()[(i, j)].to_bits(), r.g2[(i, j)].to_bits());
        }
    }
    config::validate_gains(&g, 4).unwrap();
    // JSON with the required keys.
    let j = r.to_json();
    for key in ["kappa", "kappa_bound", "feasible", "modes", "seconds"] {
        assert!(j.get(key).is_some(), "missing {key}");
    }
    assert_eq!(j["feasible"], serde_json::Value::Bool(true));
    let modes = j["modes"].as_array().unwrap();
    assert_eq!(modes.len(), 4);
    for m in modes {
        for key in [
            "omega_d_open",
            "zeta_open",
            "zeta_desired",
            "omega_d",
            "zeta",
        ] {
            assert!(m[key].is_f64(), "mode key {key}");
        }
    }
    assert_eq!(j["kappa"].as_f64().unwrap(), r.kappa);
    // The table names every mode and the verdict.
    let t = r.table();
    assert!(t.contains("feasible: yes"));
    assert!(t.contains("Spillover"));
    assert!(t.contains("Run time"));
}

#[test]
fn committed_gains_file_is_the_default_design() {
    // config/gains.toml is what `flexlink design` writes for the default
    // config (regenerate it when the design changes). On the machine that
    // wrote it the match is bit for bit; elsewhere SIMD dispatch in the FE
    // model's linear algebra may move the last bits of the model, and the
    // optimiser's path with them, so compare to solver accuracy.
    let cfg = default_cfg();
    let r = default_result();
    let g: Gains = config::parse_toml(config::DEFAULT_GAINS_TOML).unwrap();
    config::validate_gains(&g, 4).unwrap();
    let prefix = format!(
        "flexlink design: embedded default config, seed {}, {} starts",
        cfg.design.seed, cfg.design.starts
    );
    assert!(g.source.starts_with(&prefix), "{}", g.source);
    assert!(g.source.ends_with(", feasible"), "{}", g.source);
    let g1 = g.g1.matrix().clone();
    let g2 = g.g2.matrix().clone();
    assert!((&g2 - &r.g2).norm() <= 2e-2 * r.g2.norm(), "G2 differs");
    assert!((&g1 - &r.g1).amax() <= 0.2, "G1 differs");
    // The committed gains meet the default constraints on the design model.
    let model = StructuralModel::design(&cfg).unwrap();
    let pr = objective::Problem::new(&model).unwrap();
    let mut ws = objective::Workspace::new(&pr);
    ws.evaluate_gains(&pr, &g1, &g2, KappaVariant::Paper)
        .unwrap();
    let band = cfg.design.frequency_band;
    for (i, mp) in ws.eval.modes.iter().enumerate() {
        let mu = cfg.design.zeta_desired[i] * pr.omega_d_open[i];
        assert!(mp.zeta_omega_d() >= mu * (1.0 - 1e-9), "mode {}", i + 1);
        assert!(mp.omega_d >= (1.0 - band) * pr.omega_d_open[i] * (1.0 - 1e-9));
        assert!(mp.omega_d <= (1.0 + band) * pr.omega_d_open[i]);
    }
}

#[test]
fn same_config_gives_bit_identical_gains() {
    let cfg = small_cfg();
    let a = synthesize_with_threads(&cfg, 2).unwrap();
    // A different thread count must not matter either.
    let b = synthesize_with_threads(&cfg, 1).unwrap();
    assert_eq!(a.p.len(), b.p.len());
    for (x, y) in a.p.iter().zip(&b.p) {
        assert_eq!(x.to_bits(), y.to_bits());
    }
    assert_eq!(a.g1, b.g1);
    assert_eq!(a.g2, b.g2);
    assert_eq!(a.gains_toml(), b.gains_toml());
    assert_eq!(a.kappa.to_bits(), b.kappa.to_bits());
}

#[test]
fn impossible_damping_is_reported_infeasible_with_named_violations() {
    let mut cfg = small_cfg();
    cfg.design.zeta_desired = vec![0.99; 4];
    let r = synthesize(&cfg).unwrap();
    assert!(!r.feasible);
    assert!(!r.violations.is_empty());
    for mode in 1..=4 {
        let v = r
            .violations
            .iter()
            .find(|v| v.mode == mode && v.kind == ViolationKind::Damping)
            .unwrap_or_else(|| panic!("no damping violation for mode {mode}: {}", r.table()));
        assert!(v.amount > 0.0 && v.value < v.bound);
        let text = v.to_string();
        assert!(
            text.contains(&format!("mode {mode}")) && text.contains("μ"),
            "{text}"
        );
    }
    let e = r.ensure_feasible().unwrap_err();
    assert!(matches!(e, DesignError::Infeasible { .. }));
    assert!(e.to_string().contains("mode 1"));
    assert!(r.table().contains("feasible: NO"));
    assert!(r.gains_toml().contains("INFEASIBLE"));
    assert_eq!(r.to_json()["feasible"], serde_json::Value::Bool(false));
}

#[test]
fn amplifier_constraint_is_enforced_or_reported() {
    // At 1 µm of modal tip vibration every predicted voltage fits ±200 V.
    let mut cfg = small_cfg();
    cfg.design.amplifier_constraint = true;
    cfg.design.vibration_amplitude = 1e-6;
    let r = synthesize(&cfg).unwrap();
    assert!(r.feasible, "{}", r.table());
    for row in &r.modes {
        assert!(row.predicted_peak_voltage <= cfg.control.limits.voltage);
    }
    // At 1 mm the upper modes need kilovolts: infeasible, channel named.
    cfg.design.vibration_amplitude = 1e-3;
    let r = synthesize(&cfg).unwrap();
    assert!(!r.feasible);
    let v = r
        .violations
        .iter()
        .find(|v| matches!(v.kind, ViolationKind::Amplifier { .. }))
        .expect("an amplifier violation");
    assert!(
        v.value > v.bound && v.to_string().contains("channel"),
        "{v}"
    );
}

#[test]
fn energy_scaled_variant() {
    let mut cfg = small_cfg();
    cfg.design.energy_scaled = true;
    let r = synthesize(&cfg).unwrap();
    assert!(r.feasible, "{}", r.table());
    assert_eq!(r.kappa_variant, KappaVariant::EnergyScaled);
    assert_eq!(r.kappa, r.kappa_energy);
    assert!(r.kappa >= r.kappa_bound_rigorous);
    // In energy coordinates a lightly damped structure is well conditioned.
    assert!(r.kappa < 10.0, "{}", r.kappa);
    assert!(r.kappa_paper > 1000.0);
    assert!(r.gains_toml().contains("energy_scaled"));
}

#[test]
fn spillover_flags_an_unstable_plant_mode() {
    // Negative definite G2 pumps energy in: the check must name the mode.
    let cfg = default_cfg();
    let g1 = DMatrix::zeros(4, 4);
    let g2 = DMatrix::identity(4, 4) * -1e-3;
    let rows = spillover(&cfg, &g1, &g2, &cfg.design.zeta_desired).unwrap();
    assert_eq!(rows.len(), 8);
    assert!(rows.iter().any(|r| !r.stable && r.max_re > 0.0));
    // And zero gains leave every plant mode at its open-loop values.
    let z = DMatrix::zeros(4, 4);
    let rows = spillover(&cfg, &z, &z, &[]).unwrap();
    for r in rows {
        assert!(r.stable && (r.zeta - r.zeta_open).abs() < 1e-9);
        assert!((r.omega_d / r.omega_d_open - 1.0).abs() < 1e-9);
    }
}

#[test]
fn bad_design_config_is_named() {
    let mut cfg = default_cfg();
    cfg.design.zeta_desired = vec![0.1; 3];
    let e = synthesize(&cfg).unwrap_err();
    assert!(e.to_string().contains("design.zeta_desired"), "{e}");
    let mut cfg = default_cfg();
    cfg.design.starts = 0;
    let e = synthesize(&cfg).unwrap_err();
    assert!(e.to_string().contains("design.starts"), "{e}");
}

#[test]
fn the_frequency_band_has_one_rule_the_configs() {
    // [0, 0.5] in the config's validator; the synthesis used to accept
    // anything in [0, 1) on a config built in code.
    for (band, ok) in [(0.0, true), (0.5, true), (0.7, false), (f64::NAN, false)] {
        let mut c = small_cfg();
        c.design.frequency_band = band;
        assert_eq!(c.validate().is_ok(), ok, "band {band}");
        if !ok {
            match synthesize(&c) {
                Err(DesignError::Config { key, reason }) => {
                    assert_eq!(key, "design.frequency_band", "{reason}");
                }
                other => panic!("band {band}: {other:?}"),
            }
        }
    }
}
