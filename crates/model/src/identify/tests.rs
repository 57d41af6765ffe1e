//! The plan's properties: bins in band and dealt round-robin, each input's
//! peak its amplitude, periodic after the ramp, zero in the hold and after
//! the end, the phases from the seed, and the rules naming their keys.

use super::*;
use crate::config::{Config, IdentifyConfig};

fn small() -> IdentifyConfig {
    IdentifyConfig {
        hold_seconds: 0.05,
        period_seconds: 0.2,
        ramp_periods: 2,
        transient_periods: 1,
        periods: 3,
        f_min_hz: 10.0,
        f_max_hz: 300.0,
        torque_amplitude: 0.4,
        voltage_amplitude: 70.0,
        force_guard: 1.0,
        seed: 7,
    }
}

fn signal(plan: &Plan, n: u64) -> Vec<f64> {
    let mut e = Excitation::default();
    plan.excitation(n, &mut e);
    std::iter::once(e.torque)
        .chain(e.v_pa.iter().copied())
        .collect()
}

#[test]
fn counts_follow_the_config() {
    let p = Plan::new(&small(), 2000.0, 4).unwrap();
    assert_eq!(p.hold_cycles(), 100);
    assert_eq!(p.period_cycles(), 400);
    assert_eq!(p.ramp_periods(), 2);
    assert_eq!(p.transient_periods(), 1);
    assert_eq!(p.measured_periods(), 3);
    assert_eq!(p.total_cycles(), 100 + 6 * 400);
    assert_eq!(p.first_measured_cycle(), 100 + 3 * 400);
    assert_eq!(p.inputs(), 5);
    assert_eq!(p.input_name(0), "torque");
    assert_eq!(p.input_name(3), "v_pa[2]");
    assert_eq!(p.input_name(9), "");
    assert_eq!(p.phase(99), Phase::Hold);
    assert_eq!(p.phase(100), Phase::Ramp);
    assert_eq!(p.phase(100 + 2 * 400), Phase::Transient);
    assert_eq!(p.phase(100 + 3 * 400), Phase::Measured);
    assert_eq!(p.phase(p.total_cycles() - 1), Phase::Measured);
    assert_eq!(p.phase(p.total_cycles()), Phase::Done);
}

#[test]
fn default_plan_lasts_at_most_a_minute_and_covers_the_band() {
    let cfg = Config::load(None).unwrap().config;
    let p = Plan::new(&cfg.identify, cfg.control.rate_hz, cfg.channels()).unwrap();
    assert!(p.total_cycles() as f64 / cfg.control.rate_hz <= 60.0);
    let all: usize = (0..p.inputs()).map(|i| p.bins(i).len()).sum();
    // 1 Hz … 500 Hz at 1 Hz spacing.
    assert_eq!(all, 500);
    assert_eq!(p.bins(0)[0], 1);
}

#[test]
fn bins_are_dealt_round_robin_within_the_band() {
    let cfg = small();
    for (rate, channels) in [(2000.0, 4), (1000.0, 2), (2000.0, 0)] {
        let p = Plan::new(&cfg, rate, channels).unwrap();
        let inputs = p.inputs();
        let k_min = (cfg.f_min_hz * cfg.period_seconds).ceil() as usize;
        let top = cfg.f_max_hz.min(0.4 * rate);
        let k_max = (top * cfg.period_seconds).floor() as usize;
        let mut all: Vec<(usize, usize)> = Vec::new();
        for i in 0..inputs {
            let b = p.bins(i);
            assert!(!b.is_empty(), "input {i} has no lines");
            assert!(b.windows(2).all(|w| w[1] == w[0] + inputs), "{i}: {b:?}");
            all.extend(b.iter().map(|&k| (k, i)));
        }
        all.sort_unstable();
        // Every line of the band exactly once, input (k − k_min) mod inputs.
        assert_eq!(all.len(), k_max - k_min + 1);
        for (j, &(k, i)) in all.iter().enumerate() {
            assert_eq!(k, k_min + j);
            assert_eq!(i, j % inputs);
            let f = k as f64 / cfg.period_seconds;
            assert!(f >= cfg.f_min_hz && f <= top, "{f} Hz out of band");
        }
        assert!(p.bins(inputs).is_empty());
    }
}

#[test]
fn each_input_peaks_at_its_amplitude_and_only_on_its_lines() {
    let p = Plan::new(&small(), 2000.0, 4).unwrap();
    let n = p.period_cycles() as usize;
    let start = p.first_measured_cycle();
    let period: Vec<Vec<f64>> = (0..n as u64).map(|m| signal(&p, start + m)).collect();
    for i in 0..p.inputs() {
        let amp = if i == 0 { 0.4 } else { 70.0 };
        assert_eq!(p.amplitude(i), amp);
        let x: Vec<f64> = period.iter().map(|s| s[i]).collect();
        let peak = x.iter().fold(0.0f64, |a, &v| a.max(v.abs()));
        assert!((peak - amp).abs() <= 1e-12 * amp, "input {i}: peak {peak}");
        // The DFT over one period: flat on the input's own bins, nothing
        // elsewhere (up to rounding).
        let bins = p.bins(i);
        let mut line = Vec::new();
        for k in 0..n / 2 {
            let (mut re, mut im) = (0.0, 0.0);
            for (m, &v) in x.iter().enumerate() {
                let a = 2.0 * PI * (k * m) as f64 / n as f64;
                re += v * a.cos();
                im -= v * a.sin();
            }
            let mag = (re * re + im * im).sqrt() / n as f64;
            if bins.contains(&k) {
                line.push(mag);
            } else {
                assert!(mag < 1e-9 * amp, "input {i}, bin {k}: {mag}");
            }
        }
        assert_eq!(line.len(), bins.len());
        let (lo, hi) = line
            .iter()
            .fold((f64::MAX, 0.0f64), |(a, b), &v| (a.min(v), b.max(v)));
        assert!(hi - lo < 1e-9 * hi, "input {i}: lines {lo} … {hi}");
    }
    // Channels past the plan's stay zero.
    assert!(period.iter().all(|s| s[5..].iter().all(|&v| v == 0.0)));
}

#[test]
fn zero_in_the_hold_and_after_the_end_periodic_after_the_ramp() {
    let p = Plan::new(&small(), 2000.0, 4).unwrap();
    let (hold, per, total) = (p.hold_cycles(), p.period_cycles(), p.total_cycles());
    for n in (0..hold).chain(total..total + 3 * per) {
        assert!(signal(&p, n).iter().all(|&v| v == 0.0), "cycle {n}");
    }
    // The ramp starts at zero and grows smoothly.
    assert!(signal(&p, hold).iter().all(|&v| v == 0.0));
    assert!(signal(&p, hold + 1).iter().any(|&v| v != 0.0));
    let ramp_end = hold + u64::from(p.ramp_periods()) * per;
    for n in ramp_end..total - per {
        assert_eq!(signal(&p, n), signal(&p, n + per), "cycle {n}");
    }
    // During the ramp the amplitude is below the periodic signal's.
    let m = hold + per / 3;
    let (a, b) = (signal(&p, m), signal(&p, m + 2 * per));
    for i in 0..p.inputs() {
        assert!(a[i].abs() <= b[i].abs(), "input {i}");
    }
}

#[test]
fn phases_follow_the_seed() {
    let a = Plan::new(&small(), 2000.0, 4).unwrap();
    let b = Plan::new(&small(), 2000.0, 4).unwrap();
    let c = Plan::new(&IdentifyConfig { seed: 8, ..small() }, 2000.0, 4).unwrap();
    let n = a.first_measured_cycle() + 17;
    assert_eq!(signal(&a, n), signal(&b, n));
    assert_ne!(signal(&a, n), signal(&c, n));
    assert_eq!(a.phases(1), b.phases(1));
    assert!(a.phases(1).iter().all(|&p| (0.0..2.0 * PI).contains(&p)));
    // The signal after the ramp is the documented sum of its lines.
    let per = a.period_cycles() as f64;
    let m = (n - a.hold_cycles()) as f64;
    for i in 0..a.inputs() {
        let raw = |m: f64| -> f64 {
            a.bins(i)
                .iter()
                .zip(a.phases(i))
                .map(|(&k, &ph)| (2.0 * PI * k as f64 * m / per + ph).cos())
                .sum()
        };
        let peak = (0..a.period_cycles())
            .map(|m| raw(m as f64).abs())
            .fold(0.0, f64::max);
        let want = a.amplitude(i) * raw(m) / peak;
        assert!((signal(&a, n)[i] - want).abs() < 1e-9 * a.amplitude(i));
    }
}

#[test]
fn bad_keys_are_named() {
    let cases: Vec<(IdentifyConfig, f64, &str)> = vec![
        (
            IdentifyConfig {
                period_seconds: 0.2005,
                ..small()
            },
            1000.0,
            "identify.period_seconds",
        ),
        (
            IdentifyConfig {
                period_seconds: f64::NAN,
                ..small()
            },
            1000.0,
            "identify.period_seconds",
        ),
        (
            IdentifyConfig {
                hold_seconds: 1e300,
                ..small()
            },
            1000.0,
            "identify.hold_seconds",
        ),
        (
            IdentifyConfig {
                f_max_hz: 5.0,
                ..small()
            },
            1000.0,
            "identify.f_max_hz",
        ),
        (
            // 10 Hz … 12 Hz at 5 Hz spacing: one line, five inputs.
            IdentifyConfig {
                f_max_hz: 12.0,
                ..small()
            },
            1000.0,
            "identify.f_max_hz",
        ),
        (
            IdentifyConfig {
                f_min_hz: 0.0,
                ..small()
            },
            1000.0,
            "identify.f_min_hz",
        ),
        (
            IdentifyConfig {
                periods: 0,
                ..small()
            },
            1000.0,
            "identify.periods",
        ),
        (
            IdentifyConfig {
                periods: 10_000,
                transient_periods: 10_000,
                period_seconds: 100.0,
                f_max_hz: 10.1,
                ..small()
            },
            1000.0,
            "identify.periods",
        ),
        (
            IdentifyConfig {
                ramp_periods: 1000,
                ..small()
            },
            1000.0,
            "identify.ramp_periods",
        ),
        (
            IdentifyConfig {
                torque_amplitude: -1.0,
                ..small()
            },
            1000.0,
            "identify.torque_amplitude",
        ),
        (
            IdentifyConfig {
                voltage_amplitude: f64::INFINITY,
                ..small()
            },
            1000.0,
            "identify.voltage_amplitude",
        ),
        (
            IdentifyConfig {
                force_guard: 0.0,
                ..small()
            },
            1000.0,
            "identify.force_guard",
        ),
        (
            IdentifyConfig {
                period_seconds: 100.0,
                ..small()
            },
            20_000.0,
            "identify.period_seconds",
        ),
    ];
    for (cfg, rate, key) in cases {
        let e = Plan::new(&cfg, rate, 4).expect_err(key);
        assert_eq!(e.key(), key, "{e}");
        assert!(e.to_string().starts_with(key), "{e}");
        assert!(check(&cfg, rate, 4).iter().any(|e| e.key() == key));
    }
    assert!(check(&small(), 1000.0, 4).is_empty());
}

#[test]
fn config_validation_names_identify_keys() {
    let text = crate::config::DEFAULT_TOML;
    for (from, to, key) in [
        (
            "torque_amplitude = 2.0 ",
            "torque_amplitude = 6.0 ",
            "identify.torque_amplitude",
        ),
        (
            "voltage_amplitude = 100.0 ",
            "voltage_amplitude = 250.0 ",
            "identify.voltage_amplitude",
        ),
        (
            "force_guard = 1.0 ",
            "force_guard = 100.0 ",
            "identify.force_guard",
        ),
        (
            "period_seconds = 1.0 ",
            "period_seconds = 1e300 ",
            "identify.period_seconds",
        ),
        (
            "seed = 1                       # seed of the lines",
            "seed = -1                      # seed of the lines",
            "identify.seed",
        ),
        ("periods = 40 ", "periodz = 40 ", "identify.periodz"),
    ] {
        assert!(text.contains(from), "{from}");
        let e = Config::from_toml(&text.replacen(from, to, 1)).expect_err(key);
        assert!(e.0.iter().any(|e| e.key() == key), "{key}: {e}");
    }
    // A config without the section takes the defaults.
    let start = text.find("[identify]").unwrap();
    let end = text.find("[robustness]").unwrap();
    let without = format!("{}{}", &text[..start], &text[end..]);
    let cfg = Config::from_toml(&without).unwrap();
    assert_eq!(cfg.identify, IdentifyConfig::default());
    assert_eq!(
        Config::from_toml(text).unwrap().identify,
        IdentifyConfig::default()
    );
}
