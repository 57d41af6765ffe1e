//! Report tests on synthetic runs shaped like the reference scenario: a
//! ramp approach, first contact at 0.6 s, a train of bounces, then a
//! settling contact; one run with structural control, one without.
//!
//! Set `FLEXLINK_KEEP_REPORT=1` to keep the output directory (its path is
//! printed) and look at the figures.

use std::f64::consts::PI;
use std::path::PathBuf;

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use super::*;
use crate::metrics::impact_metrics;

const DT: f64 = 1e-4;
const FD: f64 = 2.0;
const K_E: f64 = 1e6;

fn params() -> MetricParams {
    MetricParams::new(FD, 0.05, 0.05, 200.0).unwrap()
}

/// Bounce k: contact [a, a + w] with half-sine force `amp`, then a flight
/// of length `flight` with the tip `gap` below the surface at its apex.
struct Bounce {
    w: f64,
    amp: f64,
    flight: f64,
    gap: f64,
}

struct Synthetic {
    t: Vec<f64>,
    tip_y: Vec<f64>,
    force: Vec<f64>,
    v_pa: Vec<Vec<f64>>,
    energy: Vec<f64>,
    latency_ns: Vec<u64>,
    surface: f64,
}

/// A run of `duration` s; `damped` gives fewer, smaller bounces, a faster
/// settle and non-zero piezo voltages.
fn synthetic(damped: bool, duration: f64, seed: u64) -> Synthetic {
    let n = (duration / DT).round() as usize + 1;
    let t: Vec<f64> = (0..n).map(|i| i as f64 * DT).collect();
    let (v, tau) = (0.1, 0.1);
    let approach = |t: f64| v * (t - tau * (1.0 - (-t / tau).exp()));
    let tc = 0.6;
    let surface = approach(tc);
    let bounces: Vec<Bounce> = if damped {
        vec![
            Bounce {
                w: 0.004,
                amp: 14.0,
                flight: 0.03,
                gap: 0.4e-3,
            },
            Bounce {
                w: 0.003,
                amp: 6.0,
                flight: 0.01,
                gap: 0.1e-3,
            },
        ]
    } else {
        (0..6)
            .map(|k| Bounce {
                w: 0.004,
                amp: 30.0 * 0.8f64.powi(k),
                flight: 0.05 * 0.75f64.powi(k),
                gap: 1.2e-3 * 0.7f64.powi(k),
            })
            .collect()
    };
    let settle_tau = if damped { 0.08 } else { 0.25 };
    let ripple = if damped { 0.03 } else { 0.15 };
    let mut tip_y = vec![0.0; n];
    let mut force = vec![0.0; n];
    let mut rng = SmallRng::seed_from_u64(seed);
    for i in 0..n {
        let ti = t[i];
        let mut f = 0.0;
        let mut y =
            approach(ti.min(tc)) + 0.2e-3 * (2.0 * PI * 3.6 * ti).sin() * (ti / tc).min(1.0);
        if ti >= tc {
            y = surface;
            let mut a = tc;
            let mut placed = false;
            for b in &bounces {
                if ti < a + b.w {
                    f = b.amp * (PI * (ti - a) / b.w).sin();
                    placed = true;
                    break;
                }
                a += b.w;
                if ti < a + b.flight {
                    y = surface - b.gap * (PI * (ti - a) / b.flight).sin();
                    placed = true;
                    break;
                }
                a += b.flight;
            }
            if !placed {
                let s = ti - a;
                f = FD * (1.0 - (-s / settle_tau).exp())
                    + ripple * FD * (-s / (2.0 * settle_tau)).exp() * (2.0 * PI * 22.0 * s).sin();
            }
            if f > 0.0 {
                y = surface + (f / K_E).powf(2.0 / 3.0);
            }
        }
        tip_y[i] = y;
        force[i] = f;
        let _ = rng.random::<f64>();
    }
    let channels = 4;
    let v_pa: Vec<Vec<f64>> = (0..channels)
        .map(|c| {
            t.iter()
                .map(|&ti| {
                    if !damped {
                        return 0.0;
                    }
                    let env = if ti < tc {
                        20.0
                    } else {
                        20.0 + 300.0 * (-(ti - tc) / 0.15).exp()
                    };
                    let v = env * (2.0 * PI * (3.6 + 50.0 * c as f64) * ti + c as f64).sin();
                    v.clamp(-200.0, 200.0)
                })
                .collect()
        })
        .collect();
    let gain = if damped { 0.02 } else { 0.0 };
    let energy: Vec<f64> = t
        .iter()
        .map(|&ti| gain * (1.0 - (-ti / 0.8).exp()))
        .collect();
    // Wake-up latency: a bulk around 8 µs, an exponential tail, rare spikes.
    let latency_ns: Vec<u64> = (0..n)
        .map(|_| {
            let u: f64 = rng.random();
            let base = 6_000.0 + 2_000.0 * rng.random::<f64>();
            let tail = -3_000.0 * (1.0 - u).ln();
            let spike = if rng.random::<f64>() < 1e-3 {
                80_000.0
            } else {
                0.0
            };
            (base + tail + spike) as u64
        })
        .collect();
    Synthetic {
        t,
        tip_y,
        force,
        v_pa,
        energy,
        latency_ns,
        surface,
    }
}

fn report_run(label: &str, s: Synthetic) -> ReportRun {
    let p = params();
    let trace = RunTrace::new(&s.t, &s.force, &s.v_pa)
        .unwrap()
        .with_piezo_energy(&s.energy)
        .unwrap();
    let metrics = impact_metrics(&trace, &p);
    ReportRun {
        label: label.into(),
        t: s.t,
        tip_y: s.tip_y,
        surface_y: s.surface,
        force: s.force,
        v_pa: s.v_pa,
        latency_ns: s.latency_ns,
        metrics,
    }
}

/// Poles ω(−ζ ± j√(1−ζ²)) for (ω_d, ζ) pairs; both halves of each pair.
fn poles(modes: &[(f64, f64)]) -> Vec<(f64, f64)> {
    modes
        .iter()
        .flat_map(|&(wd, z)| {
            let wn = wd / (1.0 - z * z).sqrt();
            [(-z * wn, wd), (-z * wn, -wd)]
        })
        .collect()
}

fn table3() -> DesignSummary {
    let rows = [
        (22.6, 0.30, 23.5, 0.31),
        (332.0, 0.10, 330.0, 0.15),
        (1021.0, 0.10, 1030.0, 0.18),
        (2030.0, 0.10, 2030.0, 0.11),
    ]
    .map(|(wo, zd, wc, zc)| DesignRow {
        omega_d_open: wo,
        zeta_open: 0.01,
        zeta_desired: zd,
        omega_d: wc,
        zeta: zc,
    })
    .to_vec();
    DesignSummary {
        rows,
        kappa: 7.84,
        kappa_bound: Some(50.0),
    }
}

fn modes() -> ReportModes {
    let d = table3();
    let open: Vec<(f64, f64)> = d
        .rows
        .iter()
        .map(|r| (r.omega_d_open, r.zeta_open))
        .collect();
    let closed: Vec<(f64, f64)> = d.rows.iter().map(|r| (r.omega_d, r.zeta)).collect();
    let mut plant_open = open.clone();
    plant_open.iter_mut().for_each(|p| p.0 *= 1.004);
    plant_open.extend([
        (3390.0, 0.01),
        (5100.0, 0.01),
        (7150.0, 0.01),
        (9600.0, 0.01),
    ]);
    let mut plant_closed = closed.clone();
    plant_closed.iter_mut().for_each(|p| p.0 *= 1.004);
    plant_closed.extend([
        (3400.0, 0.03),
        (5110.0, 0.012),
        (7160.0, 0.02),
        (9610.0, 0.011),
    ]);
    ReportModes {
        design_open: poles(&open),
        design_closed: poles(&closed),
        plant_open: poles(&plant_open),
        plant_closed: poles(&plant_closed),
    }
}

struct OutDir(PathBuf);

impl OutDir {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("flexlink-report-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        Self(p)
    }
}

impl Drop for OutDir {
    fn drop(&mut self) {
        if std::env::var_os("FLEXLINK_KEEP_REPORT").is_some() {
            println!("report kept in {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

fn check_svg(path: &Path, size: (u32, u32)) {
    let text = std::fs::read_to_string(path).unwrap();
    let doc = roxmltree::Document::parse(&text)
        .unwrap_or_else(|e| panic!("{} is not well-formed XML: {e}", path.display()));
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg");
    assert_eq!(root.attribute("width"), Some(size.0.to_string().as_str()));
    assert_eq!(root.attribute("height"), Some(size.1.to_string().as_str()));
    let texts = root
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .count();
    assert!(texts > 10, "{}: only {texts} text elements", path.display());
    assert!(
        root.descendants()
            .any(|n| n.has_tag_name("polyline") || n.has_tag_name("path")),
        "{}: no lines",
        path.display()
    );
}

/// Decodes a PNG; returns the fraction of pixels that are not white.
fn check_png(path: &Path, size: (u32, u32)) -> f64 {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), size, "{}", path.display());
    assert!(size.0 >= 1000 && size.1 >= 600);
    let px = info.color_type.samples();
    let data = &buf[..info.buffer_size()];
    let ink = data
        .chunks(px)
        .filter(|p| p.iter().take(3).any(|&c| c < 250))
        .count();
    ink as f64 / (info.width * info.height) as f64
}

#[test]
fn a_two_run_report_writes_every_file() {
    let dir = OutDir::new("two-runs");
    let runs = vec![
        report_run("with structural control", synthetic(true, 3.0, 1)),
        report_run("without structural control", synthetic(false, 3.0, 2)),
    ];
    assert!(runs[0].metrics.impacts < runs[1].metrics.impacts);
    let config = flexlink_model::config::DEFAULT_TOML;
    let timing = "period 100 µs: overruns 0\nread p99 2.1 µs, compute p99 4.0 µs, write p99 1.9 µs";
    let files = write_report(
        &dir.0,
        &runs,
        Some(&modes()),
        Some(&table3()),
        config,
        timing,
        &params(),
    )
    .unwrap();

    let names: Vec<&str> = files.figures.iter().map(|f| f.name).collect();
    assert_eq!(
        names,
        [
            "tip_displacement",
            "contact_force",
            "piezo_voltage",
            "modes",
            "timing"
        ]
    );
    for p in files.all_paths() {
        let len = std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
        assert!(len > 0, "{} missing or empty", p.display());
    }
    for f in &files.figures {
        assert_eq!(f.size, FIGURE_SIZE, "{}", f.name);
        check_svg(&f.svg, f.size);
        let ink = check_png(&f.png, f.size);
        assert!(ink > 0.02 && ink < 0.6, "{}: ink fraction {ink}", f.name);
    }

    let md = std::fs::read_to_string(&files.report_md).unwrap();
    let pairs: Vec<(&str, &ImpactMetrics)> = runs
        .iter()
        .map(|r| (r.label.as_str(), &r.metrics))
        .collect();
    assert!(
        md.contains(&format_metrics_table(&pairs)),
        "metrics table missing"
    );
    assert!(
        md.contains(&format_design_table(&table3())),
        "design table missing"
    );
    assert!(
        md.contains(&format!("```toml\n{config}")),
        "config block missing"
    );
    assert!(md.contains(timing));
    for f in &files.figures {
        for p in [&f.svg, &f.png] {
            let name = p.file_name().unwrap().to_str().unwrap();
            assert!(md.contains(&format!("({name})")), "no link to {name}");
        }
    }

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&files.metrics_json).unwrap()).unwrap();
    for r in &runs {
        let back: ImpactMetrics = serde_json::from_value(json[&r.label].clone()).unwrap();
        assert_eq!(back, r.metrics);
    }
}

#[test]
fn a_one_run_report_without_design_or_contact() {
    let dir = OutDir::new("one-run");
    let t: Vec<f64> = (0..5000).map(|i| i as f64 * DT).collect();
    let n = t.len();
    let run = ReportRun {
        label: "free motion".into(),
        tip_y: t.iter().map(|t| 0.01 * t).collect(),
        surface_y: 0.05,
        force: vec![0.0; n],
        v_pa: vec![],
        latency_ns: vec![],
        metrics: impact_metrics(&RunTrace::new(&t, &vec![0.0; n], &[]).unwrap(), &params()),
        t,
    };
    assert_eq!(run.metrics.first_contact_s, None);
    let files = write_report(&dir.0, &[run], None, None, "", "", &params()).unwrap();
    let names: Vec<&str> = files.figures.iter().map(|f| f.name).collect();
    assert_eq!(
        names,
        [
            "tip_displacement",
            "contact_force",
            "piezo_voltage",
            "timing"
        ]
    );
    for f in &files.figures {
        check_png(&f.png, f.size);
        let text = std::fs::read_to_string(&f.svg).unwrap();
        roxmltree::Document::parse(&text).unwrap();
    }
    let md = std::fs::read_to_string(&files.report_md).unwrap();
    assert!(md.contains("No design summary"));
    assert!(!md.contains("modes.svg"));
}

#[test]
fn many_channels_make_a_taller_voltage_figure() {
    let dir = OutDir::new("eight-channels");
    let mut s = synthetic(true, 0.3, 3);
    s.v_pa = (0..8)
        .map(|c| s.t.iter().map(|t| 10.0 * c as f64 * t).collect())
        .collect();
    let run = report_run("eight", s);
    let files = write_report(&dir.0, &[run], None, None, "", "", &params()).unwrap();
    let f = files
        .figures
        .iter()
        .find(|f| f.name == "piezo_voltage")
        .unwrap();
    assert!(f.size.1 > FIGURE_SIZE.1);
    check_png(&f.png, f.size);
    check_svg(&f.svg, f.size);
}

#[test]
fn bad_inputs_are_refused_with_the_field_named() {
    let dir = OutDir::new("bad");
    let a = report_run("a", synthetic(true, 0.2, 4));
    let p = params();
    let e = write_report(&dir.0, &[], None, None, "", "", &p).unwrap_err();
    assert!(matches!(e, ReportError::RunCount { found: 0 }), "{e}");
    let four = vec![a.clone(), a.clone(), a.clone(), a.clone()];
    let e = write_report(&dir.0, &four, None, None, "", "", &p).unwrap_err();
    assert!(
        e.to_string().contains("expected 1 to 3 runs, found 4"),
        "{e}"
    );
    let e = write_report(&dir.0, &[a.clone(), a.clone()], None, None, "", "", &p).unwrap_err();
    assert!(matches!(e, ReportError::DuplicateLabel { .. }), "{e}");

    let mut short = a.clone();
    short.tip_y.pop();
    let e = write_report(&dir.0, &[short], None, None, "", "", &p).unwrap_err();
    assert!(e.to_string().contains("tip_y"), "{e}");

    let mut bad_v = a.clone();
    bad_v.v_pa[2][7] = f64::NAN;
    let e = write_report(&dir.0, &[bad_v], None, None, "", "", &p).unwrap_err();
    assert!(e.to_string().contains("v_pa[2][7]"), "{e}");

    let mut m = modes();
    m.plant_closed[3].0 = f64::INFINITY;
    let e = write_report(&dir.0, std::slice::from_ref(&a), Some(&m), None, "", "", &p).unwrap_err();
    assert!(e.to_string().contains("plant_closed[3]"), "{e}");

    let mut d = table3();
    d.rows[1].zeta = f64::NAN;
    let e = write_report(&dir.0, &[a], None, Some(&d), "", "", &p).unwrap_err();
    assert!(e.to_string().contains("rows[1].zeta"), "{e}");
    assert!(!dir.0.exists(), "nothing is written for refused inputs");
}
