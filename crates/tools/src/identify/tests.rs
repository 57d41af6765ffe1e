//! The fit on synthetic spectra with known parameters, and the quality
//! gate on noise.

use super::fit::{FitOptions, Gate, fit};
use super::frf::{C64, Frf, Layout, Line, estimate};
use super::model::{GreyBox, with_damping};
use super::output::{Provenance, id_toml};
use flexlink_model::config::Config;
use flexlink_model::model::{StructuralModel, modal};

/// A deterministic uniform(0, 1) sequence (SplitMix64).
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    fn phase(&mut self) -> C64 {
        C64::from_polar(1.0, std::f64::consts::TAU * self.uniform())
    }
    /// A complex normal of variance `var` (Box–Muller).
    fn cnormal(&mut self, var: f64) -> C64 {
        let r = (-(1.0 - self.uniform()).ln() * var).sqrt();
        r * self.phase()
    }
}

/// The "known plant": the default link with E_b·I_b +8 %,
/// structural damping 0.004, d31 −10 % and a 0.55 kg tip.
pub(crate) fn true_plant() -> (Config, Vec<f64>) {
    let mut c = Config::embedded_default().unwrap();
    c.beam.flexural_rigidity *= 1.08;
    c.piezo.material.d31 *= 0.9;
    c.tip.mass = 0.55;
    (c, vec![0.004; 8])
}

/// The first four design-model modes (ω_d, ζ) of `cfg` with the damping
/// ratios `zeta` per mode: what `flexlink modes --json` reports.
fn design_modes(cfg: &Config, zeta: &[f64]) -> Vec<(f64, f64)> {
    let mut m = StructuralModel::design(cfg).unwrap();
    with_damping(&mut m, zeta);
    modal::open_loop(&m)
        .unwrap()
        .modes
        .iter()
        .take(4)
        .map(|md| (md.omega_d, md.zeta))
        .collect()
}

/// Synthetic averaged spectra of the experiment's shape (1 s period,
/// lines 1…500 Hz dealt to the five inputs, the torque carrying a small
/// feedback component at the plates' lines), from the plant `truth` with
/// damping `zeta`, with complex noise of relative level `noise` on Ȳ.
fn synthetic(truth: &Config, zeta: &[f64], noise: f64, rng: &mut Rng) -> Frf {
    let grey = GreyBox::new(truth, 1.0).unwrap();
    let mut case = flexlink_model::stability::robust::configured_plant(truth)
        .unwrap()
        .case;
    with_damping(&mut case.model, zeta);
    let omegas: Vec<f64> = (1..=500)
        .map(|k| std::f64::consts::TAU * k as f64)
        .collect();
    let g = super::model::response(&case, truth.period(), &omegas).unwrap();
    drop(grey);
    let amp = [0.2, 20.0, 20.0, 20.0, 20.0];
    let mut lines: Vec<Line> = omegas
        .iter()
        .zip(&g)
        .enumerate()
        .map(|(l, (&w, gl))| {
            let j = l % 5;
            let mut u = vec![C64::new(0.0, 0.0); 5];
            u[j] = amp[j] * rng.phase();
            if j != 0 {
                u[0] = 0.01 * amp[0] * rng.phase();
            }
            let y: Vec<C64> = (0..5)
                .map(|i| (0..5).map(|jj| gl[(i, jj)] * u[jj]).sum())
                .collect();
            Line {
                bin: l + 1,
                omega: w,
                input: j,
                u,
                y,
                y_var: vec![0.0; 5],
                h1: vec![C64::new(0.0, 0.0); 5],
                coherence: vec![1.0; 5],
            }
        })
        .collect();
    for i in 0..5 {
        let rms = (lines.iter().map(|l| l.y[i].norm_sqr()).sum::<f64>() / 500.0).sqrt();
        let var = (noise * rms).powi(2);
        for l in &mut lines {
            l.y[i] += rng.cnormal(var);
            l.y_var[i] = var;
            l.h1[i] = l.y[i] / l.u[l.input];
        }
    }
    Frf {
        lines,
        inputs: 5,
        outputs: 5,
        periods: 40,
        period_seconds: 1.0,
    }
}

fn names() -> Vec<String> {
    ["theta", "v_ps[0]", "v_ps[1]", "v_ps[2]", "v_ps[3]"]
        .map(String::from)
        .to_vec()
}

#[test]
fn the_fit_recovers_a_known_plant_from_synthetic_spectra() {
    let (truth, zeta) = true_plant();
    let mut rng = Rng(11);
    let frf = synthetic(&truth, &zeta, 1e-3, &mut rng);
    let start = Config::embedded_default().unwrap();
    let grey = GreyBox::new(&start, frf.lines.last().unwrap().omega).unwrap();
    let f = fit(&grey, &frf, &names(), &FitOptions::default()).unwrap();
    println!(
        "fit: {} iterations, {} evaluations, {:.2} s, χ²/dof {:.3} ({})",
        f.iterations,
        f.evaluations,
        f.seconds,
        f.chi2_reduced(),
        f.convergence
    );
    for e in &f.estimates {
        println!(
            "  {:<28} {:>12.5e} -> {:>12.5e} ± {:.2e}{}",
            e.param.key(),
            e.initial,
            e.value,
            e.std_error,
            if e.at_bound { " (at bound)" } else { "" }
        );
    }
    let fitted = design_modes(&grey.config(&f.x), &grey.zeta(&f.x));
    let expect = design_modes(&truth, &zeta);
    for (k, (a, b)) in fitted.iter().zip(&expect).enumerate() {
        println!(
            "  mode {}: ω_d {:.3} vs {:.3}, ζ {:.5} vs {:.5}",
            k + 1,
            a.0,
            b.0,
            a.1,
            b.1
        );
        assert!((a.0 / b.0 - 1.0).abs() < 0.01, "mode {} ω_d", k + 1);
        assert!((a.1 / b.1 - 1.0).abs() < 0.25, "mode {} ζ", k + 1);
    }
    // The parameters that the lines see directly come back closely.
    let get = |key: &str| f.estimates.iter().find(|e| e.param.key() == key).unwrap();
    assert!(
        (get("beam.flexural_rigidity").value / truth.beam.flexural_rigidity - 1.0).abs() < 0.02
    );
    assert!((get("piezo.material.d31").value / truth.piezo.material.d31 - 1.0).abs() < 0.02);
    assert!((get("tip.mass").value / 0.55 - 1.0).abs() < 0.05);
    for c in &f.channels {
        assert!(c.residual < 0.01, "{c:?}");
    }
    assert!(Gate::default().judge(&f).is_empty());

    // ID.toml: the fitted values in place, [identified], the gains beside.
    let prov = Provenance {
        recording: "run.mcap".into(),
        config: "config/default.toml".into(),
        stem: "ID".into(),
        good: true,
    };
    let id = id_toml(flexlink_model::config::DEFAULT_TOML, &grey, &frf, &f, &prov).unwrap();
    let c = &id.config;
    assert_eq!(
        c.beam.flexural_rigidity,
        get("beam.flexural_rigidity").value
    );
    assert_eq!(c.tip.mass, get("tip.mass").value);
    assert_eq!(c.control.flexlink.gains, "ID-gains-flexlink.toml");
    assert_eq!(c.control.piezo.gains, "ID-gains.toml");
    let z = &c.model.modal_damping;
    for k in 0..4 {
        assert!((z.of(k) / 0.004 - 1.0).abs() < 0.05, "{z:?}");
    }
    let idf = c.identified.as_ref().unwrap();
    assert_eq!(idf.verdict, "good");
    assert_eq!(idf.parameter.len(), f.estimates.len());
    assert_eq!(idf.channel.len(), 5);
    // σ of E_b·I_b is far below 0.5 %: the robustness axes stay.
    assert_eq!(c.robustness.flexural_rigidity_scale, vec![1.0]);
    assert!(
        id.notes.iter().any(|n| n.contains("kept")),
        "{:?}",
        id.notes
    );
    identified_keys_are_bounded(&id.text);
}

/// Every number of `[identified]` at 1e300 or NaN is refused, naming it.
fn identified_keys_are_bounded(text: &str) {
    let t: toml::Table = text.parse().unwrap();
    let id = t["identified"].as_table().unwrap().clone();
    let mut leaves: Vec<(Vec<String>, String)> = Vec::new();
    for (k, v) in &id {
        match v {
            toml::Value::Float(_) | toml::Value::Integer(_) => {
                leaves.push((vec![k.clone()], format!("identified.{k}")))
            }
            toml::Value::Array(a) => {
                for (i, e) in a.iter().enumerate() {
                    for (f, x) in e.as_table().unwrap() {
                        if x.is_float() {
                            leaves.push((
                                vec![k.clone(), i.to_string(), f.clone()],
                                format!("identified.{k}[{i}].{f}"),
                            ));
                        }
                    }
                }
            }
            _ => {}
        }
    }
    assert!(leaves.len() > 20, "{}", leaves.len());
    for (path, key) in &leaves {
        for bad in [toml::Value::Float(1e300), toml::Value::Float(f64::NAN)] {
            let mut t2 = t.clone();
            let idt = t2.get_mut("identified").unwrap().as_table_mut().unwrap();
            match path.len() {
                1 => {
                    idt.insert(path[0].clone(), bad.clone());
                }
                _ => {
                    let i: usize = path[1].parse().unwrap();
                    let arr = idt.get_mut(&path[0]).unwrap().as_array_mut().unwrap();
                    arr[i]
                        .as_table_mut()
                        .unwrap()
                        .insert(path[2].clone(), bad.clone());
                }
            }
            let err = Config::from_toml(&toml::to_string(&t2).unwrap())
                .expect_err(&format!("{key} = {bad} accepted"));
            assert!(err.to_string().contains(key.as_str()), "{key}: {err}");
        }
    }
}

#[test]
fn the_quality_gate_refuses_a_fit_made_from_noise() {
    // The experiment's inputs (a zippered multisine, 1 s period at
    // 10 kHz, lines 1…500 Hz on five inputs), but outputs that are noise
    // alone, through the real estimator.
    let p = 10_000;
    let periods = 6;
    let mut bins = vec![Vec::new(); 5];
    for k in 1..=500 {
        bins[(k - 1) % 5].push(k);
    }
    let layout = Layout {
        period_cycles: p,
        first_measured: 0,
        periods,
        bins,
        sample_period: 1e-4,
    };
    let mut rng = Rng(5);
    let len = p * periods;
    let amp = [0.2, 20.0, 20.0, 20.0, 20.0];
    let inputs: Vec<Vec<f64>> = layout
        .bins
        .iter()
        .zip(amp)
        .map(|(bins, a)| {
            let ph: Vec<f64> = bins
                .iter()
                .map(|_| std::f64::consts::TAU * rng.uniform())
                .collect();
            let mut one = vec![0.0; p];
            for (&k, &phi) in bins.iter().zip(&ph) {
                for (n, v) in one.iter_mut().enumerate() {
                    *v += (std::f64::consts::TAU * (k * n) as f64 / p as f64 + phi).cos();
                }
            }
            let peak = one.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            (0..len).map(|n| a * one[n % p] / peak).collect()
        })
        .collect();
    let level = [1e-3, 0.05, 0.05, 0.05, 0.05];
    let outputs: Vec<Vec<f64>> = level
        .iter()
        .map(|&s| (0..len).map(|_| s * rng.cnormal(1.0).re).collect())
        .collect();
    let ins: Vec<&[f64]> = inputs.iter().map(Vec::as_slice).collect();
    let outs: Vec<&[f64]> = outputs.iter().map(Vec::as_slice).collect();
    let frf = estimate(&layout, &ins, &outs).unwrap();
    let start = Config::embedded_default().unwrap();
    let grey = GreyBox::new(&start, frf.lines.last().unwrap().omega).unwrap();
    let f = fit(&grey, &frf, &names(), &FitOptions::default()).unwrap();
    let verdict = Gate::default().judge(&f);
    println!("{verdict:#?}");
    for c in &f.channels {
        assert!(c.coherent_power < 0.5 && c.residual > 0.3, "{c:?}");
        assert!(verdict.iter().any(|v| v.starts_with(&c.name)), "{}", c.name);
    }
}

#[test]
fn an_unmeasured_mode_gets_the_least_measured_damping() {
    // The default experiment's band (500 Hz) reaches the first five clamped
    // modes of the 8-mode plant; modes 6–8 keep no configured guess.
    let cfg = Config::embedded_default().unwrap();
    let grey = GreyBox::new(&cfg, std::f64::consts::TAU * 500.0).unwrap();
    let fitted: Vec<usize> = grey
        .params
        .iter()
        .filter_map(|p| match p {
            super::model::Param::ModalDamping(i) => Some(*i),
            _ => None,
        })
        .collect();
    assert!(
        !fitted.is_empty() && fitted.len() < grey.zeta0.len(),
        "{fitted:?}"
    );
    // Start at the configured 1 %, then move one measured mode to 0.2 %.
    let mut x: Vec<f64> = grey.params.iter().map(|_| 0.0).collect();
    let k = grey
        .params
        .iter()
        .position(|p| *p == super::model::Param::ModalDamping(fitted[1]))
        .unwrap();
    x[k] = 0.2f64.ln();
    let z = super::output::written_damping(&grey, &x);
    for (i, zi) in z.iter().enumerate() {
        let expect = if i == fitted[1] || !fitted.contains(&i) {
            0.002
        } else {
            0.01
        };
        assert!((zi - expect).abs() < 1e-12, "mode {i}: {zi} ({z:?})");
    }
}
