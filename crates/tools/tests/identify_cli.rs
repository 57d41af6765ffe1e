//! `flexlink identify` end to end on a recording of a known plant.
//!
//! The recording is made here, in process: the identification plan of the
//! config (`flexlink_model::identify::Plan`) drives the exact sampled model of a
//! plant that differs from the config (the "known plant": E_b·I_b
//! +8 %, structural damping 0.4 %, d31 −10 %, a 0.55 kg tip), with the hub
//! held by a PD on the measured θ, θ̇ as the daemon's hold does, and sensor
//! noise on v_ps; each cycle is written as the daemon writes it (command
//! with mode IDENTIFY, measurement). The CLI then reads the file, fits and
//! writes ID.toml, whose first four modes must match the true plant's:
//! ω_d within 1 %, ζ within 25 %. A recording whose outputs are noise
//! alone must exit 5 and write nothing.
//!
//! The nonlinear simulator in the loop (`flexlinkd --identify` against
//! `flexlink-plant`) is the acceptance run of the issue; this test pins
//! the command's own path (recording → plan → spectra → fit → ID.toml).

use std::path::Path;
use std::process::Command;

use flexlink::telemetry::{CycleRecord, RecordingInfo, RecordingWriter};
use flexlink_model::config::{Config, DEFAULT_GAINS_TOML, DEFAULT_TOML};
use flexlink_model::identify::{Excitation, Plan};
use flexlink_model::model::{StructuralModel, modal};
use flexlink_model::stability::closed_loop::Regime;
use flexlink_model::stability::robust::configured_plant;
use flexlink_tools::identify::model::with_damping;
use nalgebra::DVector;

use flexlink::protocol::mode::IDENTIFY;

/// A shorter experiment than the default (the test's time): 8 periods
/// averaged after 1 + 4.
fn config_text() -> String {
    let mut t: toml::Table = DEFAULT_TOML.parse().unwrap();
    let id = t
        .entry("identify")
        .or_insert(toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .unwrap();
    id.insert("hold_seconds".into(), toml::Value::Float(0.1));
    id.insert("ramp_periods".into(), toml::Value::Integer(1));
    id.insert("transient_periods".into(), toml::Value::Integer(4));
    id.insert("periods".into(), toml::Value::Integer(8));
    toml::to_string(&t).unwrap()
}

fn truth(cfg: &Config) -> (Config, Vec<f64>) {
    let mut c = cfg.clone();
    c.beam.flexural_rigidity *= 1.08;
    c.piezo.material.d31 *= 0.9;
    c.tip.mass = 0.55;
    let n = c.plant.modes;
    (c, vec![0.004; n])
}

/// SplitMix64 → a standard normal (Box–Muller).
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
    fn normal(&mut self) -> f64 {
        let (a, b) = (1.0 - self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

/// Records the experiment on the true plant; `noise_only` replaces the
/// outputs by noise.
fn record(path: &Path, text: &str, noise_only: bool) {
    let cfg = Config::from_toml(text).unwrap();
    let (true_cfg, zeta) = truth(&cfg);
    let mut case = configured_plant(&true_cfg).unwrap().case;
    with_damping(&mut case.model, &zeta);
    let t = cfg.period();
    let s = case.sample(Regime::Flight, t).unwrap();
    let m = cfg.channels();
    let plan = Plan::new(&cfg.identify, cfg.control.rate_hz, m).unwrap();
    let info = RecordingInfo {
        config_toml: text.to_string(),
        gains_toml: DEFAULT_GAINS_TOML.to_string(),
        ..Default::default()
    };
    let mut w = RecordingWriter::create(path, &info).unwrap();
    let (kp, kd) = (cfg.control.approach.kp, cfg.control.approach.kd);
    let vps_noise = 0.05;
    let mut rng = Rng(9);
    let mut x = DVector::zeros(s.a.nrows());
    let mut u_prev = DVector::zeros(1 + m);
    let mut exc = Excitation::default();
    for n in 0..plan.total_cycles() {
        let y = &s.c * &x;
        let mut r = CycleRecord {
            cycle: n + 100,
            time_ns: (n + 100) * 100_000,
            mode: IDENTIFY,
            ..Default::default()
        };
        r.measurement.theta = y[0];
        r.measurement.theta_dot = y[1];
        r.measurement.channels = m as u32;
        for j in 0..m {
            r.measurement.v_ps[j] = y[3 + j] + vps_noise * rng.normal();
        }
        if noise_only {
            r.measurement.theta = 1e-4 * rng.normal();
            for j in 0..m {
                r.measurement.v_ps[j] = vps_noise * rng.normal();
            }
        }
        plan.excitation(n, &mut exc);
        let mut u = DVector::zeros(1 + m);
        u[0] = -kp * r.measurement.theta - kd * r.measurement.theta_dot + exc.torque;
        for j in 0..m {
            u[1 + j] = exc.v_pa[j];
        }
        r.command.torque = u[0];
        r.command.channels = m as u32;
        r.command.enable = 1;
        r.command.mode = IDENTIFY;
        for j in 0..m {
            r.command.v_pa[j] = u[1 + j];
        }
        w.write(&r).unwrap();
        x = &s.a * &x + &s.b_new * &u + &s.b_prev * &u_prev;
        u_prev = u;
    }
    w.finish(0).unwrap();
}

fn modes(cfg: &Config) -> Vec<(f64, f64)> {
    let m = StructuralModel::design(cfg).unwrap();
    modal::open_loop(&m)
        .unwrap()
        .modes
        .iter()
        .take(4)
        .map(|md| (md.omega_d, md.zeta))
        .collect()
}

fn identify(dir: &Path, rec: &Path, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_flexlink"))
        .arg("identify")
        .arg(rec)
        .arg("--config")
        .arg(dir.join("C.toml"))
        .arg("--out")
        .arg(out)
        .arg("--json")
        .output()
        .unwrap()
}

fn setup(dir: &Path) -> String {
    let text = config_text();
    std::fs::write(dir.join("C.toml"), &text).unwrap();
    std::fs::write(dir.join("gains.toml"), DEFAULT_GAINS_TOML).unwrap();
    std::fs::write(
        dir.join("gains-flexlink.toml"),
        flexlink_model::config::DEFAULT_FLEXLINK_GAINS_TOML,
    )
    .unwrap();
    text
}

#[test]
fn identify_recovers_a_known_plant_from_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let text = setup(dir.path());
    let rec = dir.path().join("id.mcap");
    if let Ok(keep) = std::env::var("FLEXLINK_KEEP_IDENTIFY") {
        let keep = std::path::PathBuf::from(keep);
        std::fs::create_dir_all(&keep).unwrap();
        setup(&keep);
        record(&keep.join("id.mcap"), &text, false);
    }
    record(&rec, &text, false);
    let out = dir.path().join("ID.toml");
    let o = identify(dir.path(), &rec, &out);
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stdout}\n{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(report["verdict"], "good", "{stdout}");
    println!(
        "fit {} s, total {} s",
        report["fit_seconds"], report["wall_seconds"]
    );
    // ID.toml loads (its paper gains were copied beside it) and matches
    // the true plant's modes.
    assert!(dir.path().join("ID-gains.toml").exists());
    let id = Config::load(Some(&out));
    // The flexlink gains file does not exist until `flexlink design` wrote
    // it; read the config alone.
    let id = match id {
        Ok(l) => l.config,
        Err(_) => Config::from_file(&out).unwrap(),
    };
    assert_eq!(id.control.flexlink.gains, "ID-gains-flexlink.toml");
    let cfg = Config::from_toml(&text).unwrap();
    let (true_cfg, zeta) = truth(&cfg);
    let mut true_cfg = true_cfg;
    true_cfg.model.modal_damping = flexlink_model::config::ModalDamping::PerMode(zeta);
    for (k, (a, b)) in modes(&id).iter().zip(modes(&true_cfg)).enumerate() {
        println!(
            "mode {}: ω_d {:.3} vs {:.3}, ζ {:.5} vs {:.5}",
            k + 1,
            a.0,
            b.0,
            a.1,
            b.1
        );
        assert!((a.0 / b.0 - 1.0).abs() < 0.01, "mode {} ω_d", k + 1);
        assert!((a.1 / b.1 - 1.0).abs() < 0.25, "mode {} ζ", k + 1);
    }
    // The report draws one figure per input.
    let fig = dir.path().join("fig");
    let o = Command::new(env!("CARGO_BIN_EXE_flexlink"))
        .arg("report")
        .arg(&rec)
        .arg("--out")
        .arg(&fig)
        .arg("--identified")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for name in ["frf_torque", "frf_v_pa0", "frf_v_pa3"] {
        assert!(fig.join(format!("{name}.png")).exists(), "{name}");
        assert!(fig.join(format!("{name}.svg")).exists(), "{name}");
    }
}

#[test]
fn identify_refuses_a_recording_of_noise_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let text = setup(dir.path());
    let rec = dir.path().join("noise.mcap");
    record(&rec, &text, true);
    let out = dir.path().join("ID.toml");
    let o = identify(dir.path(), &rec, &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(5), "{stderr}");
    assert!(stderr.contains("coherence too low"), "{stderr}");
    assert!(!out.exists());
}
