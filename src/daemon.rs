//! `flexlinkd`: the controller daemon.
//!
//! Start-up (may allocate, may fail with a clear message): load and validate
//! the config and gains, build the design model, refuse an unstable K_pf,
//! open the recorder, the event logger and the iceoryx2 services, then
//! start the RT thread. The RT thread locks memory, takes SCHED_FIFO and its
//! CPU, opens the plant I/O (iceoryx2 ports are bound to the thread that
//! made them) and runs [`flexlink::runtime::run`] until SIGINT/SIGTERM, the
//! configured duration or an operator stop. The main thread then serves the
//! operator: control requests, status at 10 Hz, and systemd's READY=1 and
//! WATCHDOG=1 (the latter only while the RT loop makes progress).
//!
//! Exit codes: 0 clean stop, 1 runtime failure (e.g. another controller on
//! the same prefix), 2 bad input (arguments, config, unstable gains).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use clap::Parser;
use flexlink::config::{Config, Loaded};
use flexlink::controller::{Controller, ControllerParams};
use flexlink::io::ipc::{ControlServer, IpcOptions, IpcPlantIo, StatusPublisher};
use flexlink::law::force_margin::{ForceLoopParams, check_kpf, kpf_limits};
use flexlink::model::StructuralModel;
use flexlink::protocol::{ControlResponse, ControllerStatus, request_kind};
use flexlink::rt::alloc::{self, CountingAlloc};
use flexlink::rt::events::{EventLogger, EventThrottle, LogEntry, event_queue};
use flexlink::rt::{RtSetup, RtStats};
use flexlink::runtime::{
    self, LoopOptions, LoopPorts, LoopReport, LoopShared, OperatorReply, OperatorRequest, Pacing,
};
use flexlink::telemetry::{Recorder, RecordingInfo};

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
    /// An explicit iceoryx2 config file (iceoryx2 reads no env variable).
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
}

fn fail(code: u8, msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("flexlinkd: error: {msg}");
    ExitCode::from(code)
}

fn main() -> ExitCode {
    flexlink::logging::init("info");
    let args = Args::parse();
    // Signals first: a SIGTERM during start-up must still stop cleanly.
    let shared = Arc::new(LoopShared::default());
    {
        let s = shared.clone();
        if let Err(e) = ctrlc::set_handler(move || s.stop.store(true, Ordering::SeqCst)) {
            return fail(1, format!("cannot install the signal handler: {e}"));
        }
    }
    let mut loaded = match Config::load(args.config.as_deref()) {
        Ok(l) => l,
        Err(e) => return fail(2, format!("invalid configuration:\n{e}")),
    };
    if let Some(p) = &args.prefix {
        loaded.config.ipc.prefix = p.clone();
    }
    if let Some(r) = args.rate {
        loaded.config.control.rate_hz = r;
    }
    if let Err(e) = loaded.config.validate() {
        return fail(2, format!("invalid configuration:\n{e}"));
    }
    if let Some(d) = args.duration
        && !(d.is_finite() && d > 0.0)
    {
        return fail(2, format!("--duration = {d}: must be > 0"));
    }
    match run(&args, loaded, shared) {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, msg)) => fail(code, msg),
    }
}

type Failure = (u8, String);

fn run(args: &Args, loaded: Loaded, shared: Arc<LoopShared>) -> Result<(), Failure> {
    let cfg = &loaded.config;
    let structural = cfg.control.piezo.enabled && !args.no_structural;
    // The force-loop margin on the linearised contact model: refuse an
    // unstable K_pf before anything moves.
    let model = StructuralModel::design(cfg).map_err(|e| (2, format!("structural model: {e}")))?;
    let rotating = model.rotating();
    let margin = ForceLoopParams::from_config(cfg, &loaded.gains, model.alpha, structural);
    let m = check_kpf(&rotating, &margin, cfg.control.force.kpf).map_err(|e| (2, e.to_string()))?;
    let ld = m.least_damped;
    tracing::info!(
        "force loop stable at K_pf = {} (least damped pole {:.2} ± {:.2}i rad/s)",
        cfg.control.force.kpf,
        ld.re,
        ld.im
    );
    let limits = kpf_limits(
        &rotating,
        &margin,
        cfg.control.force.contact_threshold,
        cfg.supervisor.force_limit,
        16,
    )
    .map_err(|e| (2, format!("K_pf limit table: {e}")))?;
    let params = ControllerParams::from_config(cfg, &loaded.gains, structural)
        .and_then(|p| p.with_kpf_limits(limits))
        .map_err(|e| (2, e.to_string()))?;
    let mut controller = Controller::new(params);

    let period_ns = (1e9 / cfg.control.rate_hz).round() as u64;
    let opts = LoopOptions {
        pacing: if args.lockstep {
            // A lockstep plant sets the pace; only a plant silent for
            // seconds (dead, or starved on a loaded machine) is stale.
            Pacing::Lockstep {
                period_ns,
                timeout_ns: 2_000_000_000,
            }
        } else {
            Pacing::Periodic { period_ns }
        },
        duration_s: args.duration,
        status_every: (cfg.control.rate_hz / 10.0).max(1.0) as u64,
        warmup_cycles: 100,
        max_cycles: None,
    };

    // Non-RT companions, all sized here.
    let (events, event_rx) = event_queue(4096);
    let mut logger = EventLogger::spawn_with(
        event_rx,
        EventThrottle::new(
            runtime::EVENT_CATALOG,
            flexlink::rt::events::DEFAULT_INTERVAL_NS,
        ),
        log_entry,
    )
    .map_err(|e| (1, format!("cannot start the event logger: {e}")))?;
    let (mut recorder, sink) = match &args.record {
        Some(path) => {
            // Lockstep runs are fast and short: hold the whole run so no
            // record is dropped; real time keeps a few seconds.
            let cycles = args
                .duration
                .map_or(1 << 16, |d| (d * cfg.control.rate_hz) as usize + 1024);
            let capacity = if args.lockstep {
                cycles.min(1 << 20)
            } else {
                1 << 16
            };
            let info = RecordingInfo {
                config_toml: toml::to_string(cfg).unwrap_or_default(),
                gains_toml: toml::to_string(&loaded.gains).unwrap_or_default(),
                extra: [
                    ("structural".to_string(), structural.to_string()),
                    (
                        "pacing".to_string(),
                        if args.lockstep {
                            "lockstep"
                        } else {
                            "realtime"
                        }
                        .to_string(),
                    ),
                    ("alpha".to_string(), format!("{:e}", model.alpha)),
                ]
                .into(),
            };
            let (r, s) = Recorder::start(path, &info, capacity)
                .map_err(|e| (1, format!("cannot record to {}: {e}", path.display())))?;
            (Some(r), Some(s))
        }
        None => (None, None),
    };
    let (status_tx, mut status_rx) = rtrb::RingBuffer::<ControllerStatus>::new(64);
    let (mut req_tx, req_rx) = rtrb::RingBuffer::<OperatorRequest>::new(16);
    let (reply_tx, mut reply_rx) = rtrb::RingBuffer::<OperatorReply>::new(16);

    let mut ipc = IpcOptions::from(&cfg.ipc);
    ipc.iceoryx_config = args.iceoryx_config.clone();
    let setup = RtSetup::from_config(&cfg.rt, args.require_rt);
    if args.strict_rt {
        alloc::set_strict(true);
    }

    // The RT thread. It reports start-up (I/O open, RT set-up) over a
    // channel, then runs the loop.
    let (start_tx, start_rx) = std::sync::mpsc::channel::<Result<Vec<String>, Failure>>();
    let rt_shared = shared.clone();
    let rt_ipc = ipc.clone();
    let mut stats = RtStats::new(period_ns);
    let rt_thread = std::thread::Builder::new()
        .name("flexlink-rt".into())
        .stack_size(4 << 20)
        .spawn(move || -> Option<(LoopReport, RtStats)> {
            let mut io = match IpcPlantIo::open(&rt_ipc) {
                Ok(io) => io,
                Err(e) => {
                    let _ = start_tx.send(Err((1, e.to_string())));
                    return None;
                }
            };
            let warnings = match setup.apply() {
                Ok(report) => report.failures().map(|f| f.to_string()).collect(),
                Err(e) => {
                    let _ = start_tx.send(Err((1, format!("--require-rt: {e}"))));
                    return None;
                }
            };
            let _ = start_tx.send(Ok(warnings));
            let mut ports = LoopPorts {
                record: sink,
                events,
                status: status_tx,
                requests: req_rx,
                replies: reply_tx,
            };
            let report = runtime::run(
                &mut io,
                &mut controller,
                &mut stats,
                &opts,
                &mut ports,
                &rt_shared,
            )
            .ok()?;
            Some((report, stats))
        })
        .map_err(|e| (1, format!("cannot start the RT thread: {e}")))?;

    match start_rx.recv() {
        Ok(Ok(warnings)) => {
            for w in warnings {
                tracing::warn!("RT set-up: {w}");
            }
        }
        Ok(Err(e)) => {
            let _ = rt_thread.join();
            return Err(e);
        }
        Err(_) => return Err((1, "the RT thread died during start-up".into())),
    }
    tracing::info!(
        "flexlinkd running: prefix {:?}, {} Hz, {}, structural control {}",
        cfg.ipc.prefix,
        cfg.control.rate_hz,
        if args.lockstep {
            "lockstep"
        } else {
            "real time"
        },
        if structural { "on" } else { "off" }
    );

    // The operator thread (this one): control requests, status, systemd.
    let mut status_pub = StatusPublisher::open(&ipc).map_err(|e| (1, e.to_string()))?;
    let mut server = ControlServer::open(&ipc).map_err(|e| (1, e.to_string()))?;
    let mut next_id = 1u64;
    let mut ready = false;
    let mut last_pet = (Instant::now(), 0u64);
    let mut last_status_pub = Instant::now();
    let mut newest: Option<ControllerStatus> = None;
    while !rt_thread.is_finished() {
        let _ = server.poll(|req| {
            let id = next_id;
            next_id += 1;
            let mut resp = ControlResponse::default();
            if req_tx.push(OperatorRequest { id, request: *req }).is_err() {
                resp.set_message("controller busy: request queue full, nothing changed");
                return resp;
            }
            let deadline = Instant::now() + Duration::from_millis(500);
            while Instant::now() < deadline {
                if let Ok(r) = reply_rx.pop() {
                    if r.id != id {
                        continue;
                    }
                    resp.mode = r.mode;
                    resp.f_d = r.live.desired_force;
                    resp.kpf = r.live.kpf;
                    resp.structural_enabled = r.live.structural as u32;
                    match r.result {
                        Ok(()) => {
                            resp.accepted = 1;
                            let what = match req.kind {
                                request_kind::GET => "ok",
                                request_kind::SET => "applied at the next cycle boundary",
                                _ => "accepted",
                            };
                            resp.set_message(what);
                        }
                        Err(refusal) => resp.set_message(&format!("refused: {refusal}")),
                    }
                    return resp;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
            resp.set_message("controller did not answer within 500 ms; nothing changed");
            resp
        });
        while let Ok(s) = status_rx.pop() {
            let mode_changed = newest.is_none_or(|n| n.mode != s.mode || n.faults != s.faults);
            newest = Some(s);
            if mode_changed {
                let _ = status_pub.publish(&s);
                last_status_pub = Instant::now();
            }
        }
        if let Some(s) = newest
            && last_status_pub.elapsed() >= Duration::from_millis(100)
        {
            let _ = status_pub.publish(&s);
            last_status_pub = Instant::now();
        }
        let progress = shared.progress.load(Ordering::Relaxed);
        if !ready && progress > 0 {
            ready = true;
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
        }
        if last_pet.0.elapsed() >= Duration::from_millis(250) {
            // Pet the systemd watchdog only while the RT loop advances: a
            // stuck loop stops the petting and systemd restarts the unit.
            if progress > last_pet.1 {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            }
            last_pet = (Instant::now(), progress);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    let outcome = rt_thread
        .join()
        .map_err(|_| (1, "the RT thread panicked".to_string()))?;
    while let Ok(s) = status_rx.pop() {
        newest = Some(s);
    }
    if let Some(s) = newest {
        let _ = status_pub.publish(&s);
    }
    logger.stop();
    if let Some(r) = recorder.as_mut() {
        match r.finish() {
            Ok(sum) => tracing::info!(
                "recording complete: {} ({} cycles, {} dropped)",
                sum.path.display(),
                sum.cycles_written,
                sum.dropped
            ),
            Err(e) => tracing::error!("recording incomplete: {e}"),
        }
    }
    let Some((report, stats)) = outcome else {
        return Err((1, "the RT loop could not start (zero period)".into()));
    };
    tracing::info!(
        "stopped after {} cycles ({:.3} s), mode {}, faults {:#x}, I/O errors {}, lockstep timeouts {}, RT allocations {}/{}",
        report.cycles,
        report.time_s,
        runtime::mode_name(report.mode),
        report.faults,
        report.io_errors,
        report.lockstep_timeouts,
        report.rt_allocations.0,
        report.rt_allocations.1
    );
    eprintln!("{}", stats.summary());
    Ok(())
}

/// The logger thread's sink: loop events decoded into words.
fn log_entry(entry: LogEntry) {
    match entry {
        LogEntry::Code {
            spec,
            count,
            arg,
            value,
            ..
        } if spec.code >= runtime::codes::MODE_CHANGED => {
            let text = runtime::describe_event(spec.code, arg, value);
            let suffix = if count > 1 {
                format!(" ({count} times since the last report)")
            } else {
                String::new()
            };
            match spec.level {
                flexlink::rt::EventLevel::Error => tracing::error!("{text}{suffix}"),
                flexlink::rt::EventLevel::Warn => tracing::warn!("{text}{suffix}"),
                flexlink::rt::EventLevel::Info => tracing::info!("{text}{suffix}"),
                flexlink::rt::EventLevel::Debug => tracing::debug!("{text}{suffix}"),
            }
        }
        other => flexlink::rt::events::log_with_tracing(other),
    }
}
