//! `flexlink bench laws`: the cost of one `Controller::step` with a fresh
//! measurement, for 4 and 8 piezo channels and both controller profiles
//! (paper: Eq. 9 + Eq. 10; flexlink: Eq. 9 + the rate-feedback law and the
//! direction-preserving clamp).

use clap::Args;
use flexlink::controller::{Controller, ControllerParams};
use flexlink::protocol::clock::now_ns;
use flexlink::protocol::{MAX_CHANNELS, Measurement};
use flexlink_model::config::{Config, DEFAULT_TOML, FlexlinkGains, Gains, Profile, SquareGain};

use crate::Failure;

/// `flexlink bench laws`.
#[derive(Args)]
pub(super) struct LawsArgs {
    /// Repetitions; each times a batch of steps.
    #[arg(long, default_value_t = 51)]
    repetitions: usize,
    /// Steps per repetition.
    #[arg(long, default_value_t = 20_000)]
    steps: u64,
}

/// The default config with `channels` stations of 50 mm plates 60 mm apart
/// and as many design modes, and synthetic diagonal gains (the cost of a
/// step does not depend on the gain values). `channels == 4` is the
/// default config and its designed gains.
fn laws_config(channels: usize) -> Result<(Config, Gains, Option<FlexlinkGains>), Failure> {
    if channels == 4 {
        let l = crate::load_config(None)?;
        return Ok((l.config, l.gains, l.flexlink));
    }
    let mut t: toml::Table = DEFAULT_TOML
        .parse()
        .map_err(|e| Failure::runtime(format!("default config: {e}")))?;
    let set = |t: &mut toml::Table, path: &[&str], v: toml::Value| -> Option<()> {
        let (last, parents) = path.split_last()?;
        let mut cur = t;
        for p in parents {
            cur = cur.get_mut(*p)?.as_table_mut()?;
        }
        cur.insert((*last).into(), v);
        Some(())
    };
    let stations: Vec<toml::Value> = (0..channels)
        .map(|i| toml::Value::Float(0.06 * i as f64))
        .collect();
    let zetas: Vec<toml::Value> = (0..channels).map(|_| toml::Value::Float(0.02)).collect();
    let edits = [
        (
            vec!["piezo", "actuator", "length"],
            toml::Value::Float(0.05),
        ),
        (vec!["piezo", "stations"], toml::Value::Array(stations)),
        (
            vec!["design", "modes"],
            toml::Value::Integer(channels as i64),
        ),
        (vec!["design", "zeta_desired"], toml::Value::Array(zetas)),
        (
            vec!["plant", "modes"],
            toml::Value::Integer(channels.max(8) as i64),
        ),
    ];
    for (path, v) in edits {
        set(&mut t, &path, v)
            .ok_or_else(|| Failure::runtime(format!("default config has no {}", path.join("."))))?;
    }
    let text = toml::to_string(&t).map_err(|e| Failure::runtime(e.to_string()))?;
    let cfg = Config::from_toml(&text)
        .map_err(|e| Failure::runtime(format!("{channels}-channel config: {e}")))?;
    let rate_gain = (0..=channels)
        .map(|i| {
            (0..channels + 2)
                .map(|j| if j == i + 1 { 1e-3 } else { 1e-5 })
                .collect()
        })
        .collect();
    Ok((
        cfg,
        Gains {
            source: "bench: synthetic diagonal".into(),
            g1: SquareGain::diagonal(channels, 2.0),
            g2: SquareGain::diagonal(channels, 1e-3),
        },
        Some(FlexlinkGains {
            source: "bench: synthetic".into(),
            rate_gain,
            sensor_rolloff_rad_s: 1000.0,
            sensor_rolloff_damping: 0.5,
            torque_rolloff_rad_s: 2000.0,
            torque_rolloff_damping: 0.7,
            washout_rad_s: 2.0,
            verified: None,
        }),
    ))
}

/// A fresh measurement for step `seq`: in contact near the set point, so
/// the force law (Eq. 9) and the structural law (Eq. 10) both run.
fn law_measurement(seq: u64, period: f64, channels: usize) -> Measurement {
    let t = seq as f64 * period;
    let mut m = Measurement {
        seq,
        stamp_ns: (t * 1e9) as u64,
        command_seq: seq.saturating_sub(1),
        theta: 0.1,
        theta_dot: 1e-3 * (t * 50.0).sin(),
        force: if seq < 500 {
            0.0
        } else {
            2.0 + 0.02 * (t * 30.0).sin()
        },
        channels: channels as u32,
        ..Default::default()
    };
    for (i, v) in m.v_ps.iter_mut().enumerate().take(channels) {
        *v = 0.01 * (t * (40.0 + 10.0 * i as f64)).sin();
    }
    m
}

pub(super) fn laws(a: &LawsArgs) -> Result<(), Failure> {
    if a.repetitions == 0 || a.steps == 0 {
        return Err(Failure::input("--repetitions and --steps must be ≥ 1"));
    }
    println!(
        "Controller::step with a fresh measurement ({} × {} steps, in Regulate)",
        a.repetitions, a.steps
    );
    println!(
        "{:>10} {:>10} {:>12} {:>14}",
        "profile", "N = m", "min [ns]", "median [ns]"
    );
    for (profile, channels) in [
        (Profile::Paper, 4usize),
        (Profile::Paper, 8),
        (Profile::Flexlink, 4),
        (Profile::Flexlink, 8),
    ] {
        debug_assert!(channels <= MAX_CHANNELS);
        let (mut cfg, gains, flexlink) = laws_config(channels)?;
        cfg.control.profile = profile;
        let params = ControllerParams::from_config(&cfg, &gains, flexlink.as_ref(), true)
            .map_err(|e| Failure::runtime(format!("{channels} channels: {e}")))?;
        let period = params.period;
        let mut ctrl = Controller::new(params);
        let mut seq = 0u64;
        let mut step = |ctrl: &mut Controller| {
            seq += 1;
            let m = law_measurement(seq, period, channels);
            std::hint::black_box(ctrl.step(Some(std::hint::black_box(&m)), seq as f64 * period))
        };
        // Warm up into Regulate (contact, then 50 ms in the settle band).
        for _ in 0..5_000 {
            step(&mut ctrl);
        }
        let mut per_step = Vec::with_capacity(a.repetitions);
        for _ in 0..a.repetitions {
            let t0 = now_ns();
            for _ in 0..a.steps {
                step(&mut ctrl);
            }
            per_step.push((now_ns() - t0) as f64 / a.steps as f64);
        }
        let mode = flexlink::protocol::mode::name(ctrl.mode().wire());
        if ctrl.faults() != 0 {
            return Err(Failure::runtime(format!(
                "{channels} channels: the controller faulted ({:#x}); figures would be of the safe path",
                ctrl.faults()
            )));
        }
        per_step.sort_by(f64::total_cmp);
        let min = per_step[0];
        let median = per_step[per_step.len() / 2];
        println!(
            "{:>10} {channels:>10} {min:>12.1} {median:>14.1}   (mode at end: {mode})",
            profile.name()
        );
    }
    Ok(())
}
