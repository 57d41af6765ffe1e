//! `flexlinkd` refuses, before anything moves, gains whose exact sampled
//! loop is unstable on the configured plant or on any plant of the
//! robustness set (exit code 2, the message says where and why); the
//! shipped flexlink gains pass.

mod common;

use common::*;
use flexlink::daemon::{self as fdaemon, DaemonError, DaemonOptions};
use flexlink::runtime::LoopShared;
use flexlink_model::config::DEFAULT_FLEXLINK_GAINS_TOML;
use std::sync::Arc;

/// The flexlink gains with every rate gain scaled by `k`.
fn scaled_flexlink_gains(k: f64) -> String {
    let mut g: flexlink_model::config::FlexlinkGains =
        toml::from_str(DEFAULT_FLEXLINK_GAINS_TOML).unwrap();
    for row in &mut g.rate_gain {
        for x in row.iter_mut() {
            *x *= k;
        }
    }
    g.source = format!("test: shipped gains x{k}");
    toml::to_string(&g).unwrap()
}

fn refusal(cfg: &std::path::Path) -> DaemonError {
    let opts = DaemonOptions {
        config: Some(cfg.to_path_buf()),
        lockstep: true,
        prefix: Some(prefix("refuse")),
        ..Default::default()
    };
    let loaded = fdaemon::load_config(&opts).expect("the config itself is valid");
    match fdaemon::run(&opts, loaded, Arc::new(LoopShared::default())) {
        Ok(_) => panic!("the gains were accepted"),
        Err(e) => e,
    }
}

#[test]
fn unstable_flexlink_gains_are_refused_on_the_configured_plant() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &[]);
    std::fs::write(
        dir.path().join("gains-flexlink.toml"),
        scaled_flexlink_gains(20.0),
    )
    .unwrap();
    let e = refusal(&cfg);
    assert_eq!(e.exit_code(), 2, "{e}");
    let m = e.message();
    assert!(m.contains("unstable on the configured plant"), "{m}");
    assert!(m.contains("spectral radius"), "{m}");
    assert!(m.contains("flexlink design"), "{m}");

    // The binary says the same and exits 2.
    let out = std::process::Command::new(daemon())
        .arg("--config")
        .arg(&cfg)
        .args(["--lockstep", "--prefix", &prefix("refuse-bin")])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unstable on the configured plant"), "{err}");
}

#[test]
fn the_paper_gains_are_refused_on_the_robustness_set_unless_told() {
    // Stable on the nominal 8-mode plant (the demo's baseline runs them),
    // but not on 12 modes, the exact sensor or a delay.
    let dir = tempfile::tempdir().unwrap();
    let cfg = config_with(dir.path(), &[("control.profile", "\"paper\"")]);
    let e = refusal(&cfg);
    assert_eq!(e.exit_code(), 2, "{e}");
    assert!(e.message().contains("robustness set"), "{e}");
    assert!(e.message().contains("robustness.enforce"), "{e}");
}

#[test]
fn the_shipped_gains_pass_every_plant_of_the_set() {
    let cfg = flexlink_model::config::Config::load(None).unwrap();
    let params = flexlink::controller::ControllerParams::from_config(
        &cfg.config,
        &cfg.gains,
        cfg.flexlink.as_ref(),
        true,
    )
    .unwrap();
    let ctl = fdaemon::loop_controller(&params, true);
    fdaemon::check_robustness(&cfg.config, &ctl, None).expect("shipped gains refused");
    let report = flexlink_model::stability::robust::robustness_report(&cfg.config, &ctl).unwrap();
    assert_eq!(report.plants.len(), 163);
    assert!(report.unstable().next().is_none());
    assert!(
        report.below_margin().next().is_none(),
        "{:?}",
        report.below_margin().next()
    );
    // A delay of 20 µs alone, or the exact sensor alone, is enough to make
    // the paper's shipped gains unstable on the 8-mode plant (the issue's
    // finding); the flexlink gains hold on both (they are in the set).
    let paper = flexlink::controller::ControllerParams::from_config(
        &{
            let mut c = cfg.config.clone();
            c.control.profile = flexlink_model::config::Profile::Paper;
            c
        },
        &cfg.gains,
        None,
        true,
    )
    .unwrap();
    let paper_ctl = fdaemon::loop_controller(&paper, true);
    for edit in [
        (|c: &mut flexlink_model::config::Config| c.plant.output_delay = 20e-6) as fn(&mut _),
        |c| c.plant.exact_sensor = true,
    ] {
        let mut c = cfg.config.clone();
        edit(&mut c);
        let r = flexlink_model::stability::robust::robustness_report(&c, &paper_ctl).unwrap();
        assert!(
            r.plants[0].regimes.iter().any(|v| v.radius >= 1.0),
            "{:?}",
            r.plants[0]
        );
        let r = flexlink_model::stability::robust::robustness_report(&c, &ctl).unwrap();
        assert!(
            r.plants[0].regimes.iter().all(|v| v.radius < 1.0),
            "{:?}",
            r.plants[0]
        );
    }
}
