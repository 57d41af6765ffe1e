//! `flexlink-plant`: the plant simulator process.
//!
//! Start-up (may allocate, may fail with a clear message): load and check the
//! config, the options and the iceoryx2 config (before any thread starts), build the plant model (`plant.modes` modes), open
//! the plant side of the iceoryx2 services through the driver kit
//! (`flexlink_driver::Driver`: dead-node clean-up, single instance), then run
//! the kit's loop around the simulated hardware ([`plant_sim::SimHardware`])
//! on the main thread until the duration is reached or SIGINT/SIGTERM. A
//! small supervisor thread tells systemd READY=1 once the loop runs and
//! WATCHDOG=1 while it keeps iterating.
//!
//! On SIGINT/SIGTERM the actuators are zeroed, a last measurement is
//! published, the node is released and the process exits 0.
//!
//! Exit codes: 0 clean stop (signal or `--duration` reached), 1 runtime
//! failure (e.g. another plant on the same prefix, an I/O error), 2 bad input
//! (arguments, config, model).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use clap::Parser;
use flexlink_driver::{Driver, DriverConfig, DriverError};
use flexlink_model::config::Config;
use flexlink_protocol::MAX_CHANNELS;
use flexlink_protocol::service::{IoError, IpcOptions};
use plant_sim::inject::Injection;
use plant_sim::{Pacing, Plant, PlantOptions, RunEnd, RunSignals, SimHardware};

const INJECT_HELP: &str = "\
Fault injection (--inject SPEC, repeatable), for end-to-end interlock tests.
SPEC is FIELD:KIND@T or FIELD:KIND@TxN:

  FIELD  theta | theta_dot | force | vps (all channels) | vps.I (channel I, 0-based)
  KIND   nan | inf | -inf | value=X (a finite value, e.g. out of range)

  FIELD  seq
  KIND   jump    the sample skips one sequence number (…, 99, 100, 102, 103, …)
         repeat  the sample repeats the previous number (…, 99, 100, 100, 101, …)
         back    one less than the previous number   (…, 99, 100, 99, 101, …)

  T      plant time [s]: the first sample published at plant time >= T is hit,
  xN     and with xN the N samples from there (default 1).

Only published sensor fields and seq are corrupted; the ground truth stays true.
Examples: --inject theta:nan@0.5   --inject vps.2:value=5000@1x3   --inject seq:jump@0.7

--channels N publishes N piezo channels (0..=8) whatever the config has; extra
channels read 0 V (channel-mismatch test).

Pacing: --lockstep (default) waits for a controller, publishes seq 1 at t = 0 and
then advances exactly one control period per command received (deterministic,
bit-identical runs; the watchdog is inert). --realtime paces by CLOCK_MONOTONIC
at control.rate_hz, applies the newest command each period (zero-order hold) and
zeroes the actuators once a period would end more than plant.watchdog_timeout
(< 10 ms, at least one period) of plant time after the last command (cleared by
the next command).

Exit codes: 0 clean stop, 1 runtime failure, 2 bad input.";

/// flexlink-plant: the simulated flexible link, piezo amplifiers, motor drive
/// and force sensor behind the flexlink protocol.
#[derive(Parser, Debug)]
#[command(name = "flexlink-plant", version, about, after_long_help = INJECT_HELP)]
struct Args {
    /// Configuration file (default: the embedded default config). Only the
    /// model, [plant], [contact], [scenario], control.rate_hz and [ipc] are
    /// used; the gains file is not read.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Service-name prefix (overrides ipc.prefix).
    #[arg(long, value_name = "P")]
    prefix: Option<String>,
    /// One control period per command received (default; deterministic).
    #[arg(long, conflicts_with = "realtime")]
    lockstep: bool,
    /// Wall-clock paced at control.rate_hz; newest command, zero-order hold.
    #[arg(long)]
    realtime: bool,
    /// Stop after S seconds of plant time (default: run until SIGTERM).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Number of plant modes (overrides plant.modes; 1..=16).
    #[arg(long, value_name = "N")]
    modes: Option<usize>,
    /// Sensor voltages from the exact sensor matrix instead of Eq. 7.
    #[arg(long)]
    exact_sensor: bool,
    /// Inject a fault: FIELD:KIND@T[xN] (see --help).
    #[arg(long = "inject", value_name = "SPEC")]
    inject: Vec<Injection>,
    /// Publish this many piezo channels instead of the configured count.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(0..=MAX_CHANNELS as i64))]
    channels: Option<u32>,
    /// The iceoryx2 config file of the domain to serve in (default: the file
    /// named by $FLEXLINK_ICEORYX_CONFIG if set, else this user's private
    /// domain, generated on first use; `flexlink ipc-config` prints its path).
    #[arg(long, value_name = "PATH")]
    iceoryx_config: Option<PathBuf>,
}

/// A failure: the exit code and the message.
type Failure = (u8, String);

fn fail(code: u8, msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("flexlink-plant: error: {msg}");
    ExitCode::from(code)
}

fn main() -> ExitCode {
    flexlink_driver::logging::init("info");
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => fail(code, msg),
    }
}

/// The config with the command-line overrides applied and re-validated.
fn load_config(args: &Args) -> Result<Config, Failure> {
    let bad = |e: &dyn std::fmt::Display| (2, format!("invalid configuration:\n{e}"));
    let mut cfg = match &args.config {
        None => Config::embedded_default().map_err(|e| bad(&e))?,
        // Read at most flexlink_model::config::MAX_CONFIG_BYTES, so an endless
        // file (`/dev/zero`) is refused instead of read until memory runs out.
        Some(path) => Config::from_file(path).map_err(|e| bad(&e))?,
    };
    if let Some(p) = &args.prefix {
        cfg.ipc.prefix = p.clone();
    }
    if let Some(n) = args.modes {
        cfg.plant.modes = n;
    }
    if args.exact_sensor {
        cfg.plant.exact_sensor = true;
    }
    cfg.validate().map_err(|e| bad(&e))?;
    Ok(cfg)
}

/// Tells systemd READY=1 once the loop iterates and WATCHDOG=1 every 250 ms
/// while it keeps iterating (a stuck loop stops the petting). No-ops when
/// not started by systemd.
fn supervise(signals: Arc<RunSignals>, done: Arc<std::sync::atomic::AtomicBool>) {
    let mut ready = false;
    let mut last = (Instant::now(), 0_u64);
    while !done.load(Ordering::Relaxed) {
        let alive = signals.alive.load(Ordering::Relaxed);
        if !ready && alive > 0 {
            ready = true;
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
        }
        if last.0.elapsed() >= Duration::from_millis(250) {
            if alive > last.1 {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            }
            last = (Instant::now(), alive);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Reads and checks the iceoryx2 config (`--iceoryx-config`, else
/// `$FLEXLINK_ICEORYX_CONFIG`, else the private domain) before anything is
/// built or started: a refused file is bad input (exit 2, naming the file),
/// a private domain that cannot be set up a runtime failure (exit 1).
fn check_iceoryx_config(args: &Args) -> Result<(), Failure> {
    use flexlink_protocol::domain::{self, DomainError};
    match domain::load(args.iceoryx_config.as_deref()) {
        Ok(_) => Ok(()),
        Err(e @ DomainError::Config { .. }) => Err((2, e.to_string())),
        Err(e) => Err((1, e.to_string())),
    }
}

fn run(args: &Args) -> Result<(), Failure> {
    let cfg = load_config(args)?;
    check_iceoryx_config(args)?;
    if let Some(d) = args.duration
        && !(d.is_finite() && d > 0.0)
    {
        return Err((2, format!("--duration = {d}: expected a plant time > 0 s")));
    }
    let pacing = if args.realtime {
        Pacing::Realtime
    } else {
        Pacing::Lockstep
    };
    let opts = PlantOptions {
        lockstep: pacing == Pacing::Lockstep,
        exact_sensor: cfg.plant.exact_sensor,
        channels_out: args.channels,
        injections: args.inject.clone(),
        finish_after: args.duration,
        stamp_origin_ns: 0,
    };
    let mut plant = Plant::new(&cfg, &opts).map_err(|e| (2, e.to_string()))?;

    let signals = Arc::new(RunSignals::default());
    {
        let s = signals.clone();
        ctrlc::set_handler(move || s.stop.store(true, Ordering::SeqCst))
            .map_err(|e| (1, format!("cannot install the SIGINT/SIGTERM handler: {e}")))?;
    }
    let ipc = IpcOptions {
        prefix: cfg.ipc.prefix.clone(),
        iceoryx_config: args.iceoryx_config.clone(),
    };
    // The kit's bounds: the rate of the protocol, and a watchdog below
    // 10 ms (the period is the plant's, rounded the same way).
    let timing = flexlink_driver::Timing::new(pacing, cfg.control.rate_hz, cfg.plant.watchdog_timeout)
        .map_err(|e| {
            (
                2,
                format!(
                    "invalid configuration: plant.watchdog_timeout = {} s, control.rate_hz = {} Hz: {e}",
                    cfg.plant.watchdog_timeout, cfg.control.rate_hz
                ),
            )
        })?;
    // A real amplifier keeps its own hard clock; the simulator gets as
    // close as the machine allows: SCHED_FIFO one below the controller
    // (whose thread wants the CPU first), memory locked, applied by the kit
    // on this thread when the run starts (the protocol crate's set-up, the
    // one flexlinkd runs). Refusals are warnings: the simulator still
    // runs, only later.
    let rt = if pacing == Pacing::Realtime {
        flexlink_protocol::rt::setup::RtSetup {
            priority: (cfg.rt.priority - 1).max(1),
            cpu: None,
            ..cfg.rt.setup(false)
        }
    } else {
        flexlink_protocol::rt::setup::RtSetup::default()
    };
    let mut driver = Driver::open_with_signals(
        DriverConfig { ipc, timing, rt },
        "flexlink-plant",
        signals.clone(),
    )
    .map_err(|e| match e {
        DriverError::Io(IoError::InvalidPrefix { .. } | IoError::IceoryxConfig { .. }) => {
            (2, e.to_string())
        }
        e => (1, e.to_string()),
    })?;
    tracing::info!(
        "flexlink-plant: {} modes, {} piezo channels ({} published), {} sensor, {} RK4 sub-steps at {} Hz, {} pacing, prefix {:?}{}",
        cfg.plant.modes,
        plant.channels(),
        args.channels.unwrap_or(plant.channels() as u32),
        if cfg.plant.exact_sensor {
            "exact"
        } else {
            "Eq. 7"
        },
        cfg.plant.substeps,
        cfg.control.rate_hz,
        if pacing == Pacing::Lockstep {
            "lockstep"
        } else {
            "realtime"
        },
        cfg.ipc.prefix,
        if args.inject.is_empty() {
            String::new()
        } else {
            format!(", {} fault injection(s)", args.inject.len())
        }
    );
    if pacing == Pacing::Lockstep {
        tracing::info!("waiting for a controller on {:?}", cfg.ipc.prefix);
    }

    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let supervisor = {
        let (s, d) = (signals.clone(), done.clone());
        std::thread::Builder::new()
            .name("supervisor".into())
            .spawn(move || supervise(s, d))
            .map_err(|e| (1, format!("cannot start the supervisor thread: {e}")))?
    };
    let outcome = driver.run(&mut SimHardware::new(&mut plant));
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    done.store(true, Ordering::Relaxed);
    let _ = supervisor.join();
    let summary = outcome.map_err(|e| (1, e.to_string()))?;
    let truth = plant.link().output();
    tracing::info!(
        "{}: {:.4} s of plant time, {} periods, {} commands, {} contact onsets, {} losses, {} watchdog trips{}",
        match summary.end {
            RunEnd::Finished => "finished",
            RunEnd::Stopped => "stopped (actuators zeroed)",
        },
        plant.time(),
        summary.periods,
        summary.commands,
        truth.onsets,
        truth.losses,
        summary.watchdog_trips,
        if pacing == Pacing::Realtime {
            format!(
                ", {} periods integrated late in catch-ups (worst wake-up {:.1} µs late), {} re-anchors",
                summary.late_periods,
                summary.worst_lateness_ns as f64 * 1e-3,
                summary.reanchors
            )
        } else {
            String::new()
        }
    );
    drop(driver);
    Ok(())
}
