//! `flexlinkd`: the controller daemon.
//!
//! This binary parses its arguments, reads and checks every input file
//! ([`flexlink::daemon::load_config`]: config, gains, iceoryx2 config)
//! before any thread exists, installs the signal handler (next, so that a
//! SIGTERM during the rest of the start-up still stops cleanly) and the
//! counting allocator (for `--strict-rt` and the RT allocation count), then
//! hands over to [`flexlink::daemon::run`]: the plan
//! ([`flexlink::daemon::prepare`], with the start-up analysis), the run and
//! the exit summary. Every failure is a [`flexlink::daemon::DaemonError`],
//! printed as `flexlinkd: error: <its message>` with its exit code.
//!
//! Exit codes: 0 clean stop, 1 runtime failure (e.g. another controller on
//! the same prefix), 2 bad input (arguments, config, unstable gains) or a
//! refused pre-flight check (the machine cannot hold the deadline), 3 the
//! run finished but its recording lost cycles (e.g. a full disk), 4 an
//! identification run (`--identify`) cut short (the force guard, a fault,
//! a stop), with the reason.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use clap::Parser;
use flexlink::daemon::{self, DaemonOptions};
use flexlink::rt::alloc::CountingAlloc;
use flexlink::runtime::LoopShared;

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc::new();

/// flexlinkd: the flexible-link impact controller.
#[derive(Parser, Debug)]
#[command(name = "flexlinkd", version, about)]
struct Args {
    /// Configuration file (default: the embedded default config).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Service-name prefix (overrides `ipc.prefix`).
    #[arg(long)]
    prefix: Option<String>,
    /// The iceoryx2 config file of the domain to serve in (default: the file
    /// named by $FLEXLINK_ICEORYX_CONFIG if set, else this user's private
    /// domain, generated on first use; `flexlink ipc-config` prints its path).
    #[arg(long)]
    iceoryx_config: Option<PathBuf>,
    /// Disable the piezo damping loop (Eq. 10), for the comparison.
    #[arg(long)]
    no_structural: bool,
    /// Follow a lockstep plant: one cycle per measurement, deterministic.
    #[arg(long)]
    lockstep: bool,
    /// Stop after this much controller time [s] (default: run until stopped).
    #[arg(long)]
    duration: Option<f64>,
    /// Record every cycle to this MCAP file.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Fail instead of warning when mlockall, SCHED_FIFO or affinity are refused.
    #[arg(long)]
    require_rt: bool,
    /// Abort with a message on any allocation inside the RT loop.
    #[arg(long)]
    strict_rt: bool,
    /// Override `control.rate_hz` [Hz].
    #[arg(long)]
    rate: Option<f64>,
    /// Run the identification experiment ([identify]) from the first fresh
    /// measurement, record it (needs --record), then stop; exit 4 if it was
    /// cut short (force guard, fault, stop).
    #[arg(long)]
    identify: bool,
}

impl From<Args> for DaemonOptions {
    fn from(a: Args) -> Self {
        Self {
            config: a.config,
            prefix: a.prefix,
            iceoryx_config: a.iceoryx_config,
            no_structural: a.no_structural,
            lockstep: a.lockstep,
            duration: a.duration,
            record: a.record,
            require_rt: a.require_rt,
            strict_rt: a.strict_rt,
            rate: a.rate,
            identify: a.identify,
        }
    }
}

fn fail(code: u8, msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("flexlinkd: error: {msg}");
    ExitCode::from(code)
}

fn main() -> ExitCode {
    flexlink::logging::init("info");
    let opts = DaemonOptions::from(Args::parse());
    // Every input file (config, gains, iceoryx2 config) is read and checked
    // before any thread exists: a bad one exits 2 at once, with nothing
    // set up. Reading them holds nothing a signal would have to release.
    let loaded = match daemon::load_config(&opts) {
        Ok(l) => l,
        Err(e) => return fail(e.exit_code(), e),
    };
    // Then signals, before anything else: a SIGTERM during the rest of the
    // start-up must still stop cleanly.
    let shared = Arc::new(LoopShared::default());
    {
        let s = shared.clone();
        if let Err(e) = ctrlc::set_handler(move || s.stop.store(true, Ordering::SeqCst)) {
            return fail(1, format!("cannot install the signal handler: {e}"));
        }
    }
    let result = daemon::run(&opts, loaded, shared);
    match result {
        Ok(done) => {
            eprintln!("{}", done.stats.summary());
            if let Some(why) = done.identify.and_then(|i| i.reason()) {
                eprintln!("flexlinkd: error: {why}");
            }
            ExitCode::from(done.exit_code())
        }
        Err(e) => fail(e.exit_code(), e),
    }
}
