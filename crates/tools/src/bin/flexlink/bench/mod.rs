//! `flexlink bench`: measured figures for the real-time claims.
//!
//! - `rt`: wake-up latency of flexlink's own periodic loop (`RtSetup`:
//!   `SCHED_FIFO` + `mlockall`; `PeriodicClock`: absolute deadlines) beside
//!   `cyclictest` (Debian `rt-tests`), the reference for what this kernel and
//!   machine can do, with the same priority and interval in the same run, so
//!   the ratio says how much flexlink's loop adds on top of the platform.
//! - `ipc`: controller↔plant round trip over the real per-cycle services
//!   (`IpcPlantIo` ↔ `IpcPlantEndpoint`, two threads, busy polling) beside a
//!   bare iceoryx2 publish-subscribe ping-pong of the same payload types,
//!   written directly against iceoryx2's API; the ratio is flexlink's
//!   overhead over the transport.
//! - `laws`: the cost of one `Controller::step` with a fresh measurement, for
//!   4 and 8 piezo channels.
//!
//! These are benchmarks: they print figures and never pass or fail on them.

use std::process::Command as Process;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::{Args, Subcommand};
use flexlink::config::{Config, DEFAULT_TOML, Gains};
use flexlink::controller::{Controller, ControllerParams};
use flexlink::io::ipc::{IpcOptions, IpcPlantEndpoint, IpcPlantIo};
use flexlink::io::{PlantEndpoint, PlantIo};
use flexlink::protocol::{Command, MAX_CHANNELS, Measurement};
use flexlink::rt::{PeriodicClock, RtSetup, now_ns};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use serde_json::json;

use crate::Failure;

/// `flexlink bench <what>`.
#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchKind,
}

#[derive(Subcommand)]
enum BenchKind {
    /// Wake-up latency of the periodic RT loop beside cyclictest.
    Rt(RtArgs),
    /// Controller↔plant round trip over iceoryx2 beside a bare iceoryx2 ping-pong.
    Ipc(IpcArgs),
    /// Cost of one controller step (the laws) for 4 and 8 channels.
    Laws(LawsArgs),
}

/// `flexlink bench rt`.
#[derive(Args)]
struct RtArgs {
    /// Length of each of the two runs [s].
    #[arg(long, default_value_t = 10)]
    seconds: u64,
    /// Loop rate [Hz]; the period is rounded to whole microseconds (cyclictest's unit).
    #[arg(long, default_value_t = 10_000.0)]
    rate: f64,
    /// SCHED_FIFO priority for both [1..99].
    #[arg(long, default_value_t = 80)]
    priority: i32,
    /// Largest latency bucket of cyclictest's histogram [µs] (`-h`).
    #[arg(long, default_value_t = 20_000)]
    hist_max_us: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// `flexlink bench ipc`.
#[derive(Args)]
struct IpcArgs {
    /// Measured round trips per transport (after 1000 warm-up ones).
    #[arg(long, default_value_t = 100_000)]
    cycles: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// `flexlink bench laws`.
#[derive(Args)]
struct LawsArgs {
    /// Repetitions; each times a batch of steps.
    #[arg(long, default_value_t = 51)]
    repetitions: usize,
    /// Steps per repetition.
    #[arg(long, default_value_t = 20_000)]
    steps: u64,
}

/// Runs `flexlink bench …`.
pub fn run(a: &BenchArgs) -> Result<(), Failure> {
    match &a.what {
        BenchKind::Rt(r) => rt(r),
        BenchKind::Ipc(i) => ipc(i),
        BenchKind::Laws(l) => laws(l),
    }
}

// ---------------------------------------------------------------- rt ----

/// p50, p99, p99.9 and max of a latency distribution [µs].
#[derive(Debug, Clone, Copy, PartialEq)]
struct Figures {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
}

impl Figures {
    fn to_json(self) -> serde_json::Value {
        json!({"p50_us": self.p50, "p99_us": self.p99, "p999_us": self.p999, "max_us": self.max})
    }

    /// `self / other` per key; a zero denominator gives null in JSON.
    fn ratio(self, other: Figures) -> Figures {
        let r = |a: f64, b: f64| if b > 0.0 { a / b } else { f64::NAN };
        Figures {
            p50: r(self.p50, other.p50),
            p99: r(self.p99, other.p99),
            p999: r(self.p999, other.p999),
            max: r(self.max, other.max),
        }
    }
}

fn cyclictest_available() -> bool {
    Process::new("cyclictest").arg("--help").output().is_ok()
}

fn rt(a: &RtArgs) -> Result<(), Failure> {
    if a.seconds == 0 {
        return Err(Failure::input("--seconds = 0: must be ≥ 1"));
    }
    if !(a.rate.is_finite() && a.rate > 0.0 && a.rate <= 1e6) {
        return Err(Failure::input(format!(
            "--rate = {}: must be in (0, 1e6] Hz",
            a.rate
        )));
    }
    if !(1..=99).contains(&a.priority) {
        return Err(Failure::input(format!(
            "--priority = {}: must be in 1..=99",
            a.priority
        )));
    }
    if !cyclictest_available() {
        return Err(Failure::runtime(
            "cyclictest not found on PATH; install it with `apt-get install rt-tests` \
             (Debian/Ubuntu) and run again",
        ));
    }
    let interval_us = (1e6 / a.rate).round().max(1.0) as u64;
    let period_ns = interval_us * 1000;
    let cycles = a.seconds * 1_000_000 / interval_us;
    eprintln!(
        "bench rt: flexlink loop, {cycles} cycles at {interval_us} µs, SCHED_FIFO {} ...",
        a.priority
    );
    let (looped, warnings) = loop_latency(period_ns, cycles, a.priority)?;
    for w in &warnings {
        eprintln!("warning: RT set-up: {w}");
    }
    eprintln!(
        "bench rt: cyclictest -m -p {} -i {interval_us} -D {} -q -h {} ...",
        a.priority, a.seconds, a.hist_max_us
    );
    let ct = cyclictest(a.priority, interval_us, a.seconds, a.hist_max_us)?;
    let ratio = looped.ratio(ct);
    if a.json {
        println!(
            "{}",
            json!({"loop": looped.to_json(), "cyclictest": ct.to_json(), "ratio": ratio.to_json()})
        );
        return Ok(());
    }
    println!(
        "wake-up latency, {interval_us} µs period, {} s each, SCHED_FIFO {}",
        a.seconds, a.priority
    );
    println!(
        "{:>10} {:>12} {:>12} {:>8}",
        "[µs]", "flexlink", "cyclictest", "ratio"
    );
    for (name, l, c, r) in [
        ("p50", looped.p50, ct.p50, ratio.p50),
        ("p99", looped.p99, ct.p99, ratio.p99),
        ("p99.9", looped.p999, ct.p999, ratio.p999),
        ("max", looped.max, ct.max, ratio.max),
    ] {
        println!("{name:>10} {l:>12.1} {c:>12.1} {r:>8.2}");
    }
    Ok(())
}

/// Runs flexlink's periodic clock on a fresh thread with `RtSetup` applied
/// and returns its wake-up latency figures and the set-up warnings.
fn loop_latency(
    period_ns: u64,
    cycles: u64,
    priority: i32,
) -> Result<(Figures, Vec<String>), Failure> {
    let worker = std::thread::Builder::new()
        .name("flexlink-bench-rt".into())
        .stack_size(4 << 20)
        .spawn(move || -> Result<(Histogram<u64>, Vec<String>), String> {
            let mut hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)
                .map_err(|e| format!("histogram: {e}"))?;
            let report = RtSetup {
                lock_memory: true,
                priority,
                ..RtSetup::default()
            }
            .apply()
            .map_err(|e| e.to_string())?;
            let warnings = report.failures().map(|f| f.to_string()).collect();
            let mut clock = PeriodicClock::new(period_ns).map_err(|e| e.to_string())?;
            for _ in 0..cycles {
                let tick = clock.wait_next();
                hist.saturating_record(tick.latency_ns.max(1));
            }
            Ok((hist, warnings))
        })
        .map_err(|e| Failure::runtime(format!("cannot start the bench thread: {e}")))?;
    let (hist, warnings) = worker
        .join()
        .map_err(|_| Failure::runtime("the bench thread panicked"))?
        .map_err(Failure::runtime)?;
    let us = |ns: u64| ns as f64 * 1e-3;
    Ok((
        Figures {
            p50: us(hist.value_at_quantile(0.5)),
            p99: us(hist.value_at_quantile(0.99)),
            p999: us(hist.value_at_quantile(0.999)),
            max: us(hist.max()),
        },
        warnings,
    ))
}

/// Runs cyclictest and computes the figures from its `-h` histogram.
fn cyclictest(
    priority: i32,
    interval_us: u64,
    seconds: u64,
    hist_max_us: u64,
) -> Result<Figures, Failure> {
    let out = Process::new("cyclictest")
        .args(["-m", "-q", "-p"])
        .arg(priority.to_string())
        .arg("-i")
        .arg(interval_us.to_string())
        .arg("-D")
        .arg(seconds.to_string())
        .arg("-h")
        .arg(hist_max_us.to_string())
        .output()
        .map_err(|e| Failure::runtime(format!("cannot run cyclictest: {e}")))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(Failure::runtime(format!(
            "cyclictest failed ({}): {}{}",
            out.status,
            stdout.trim(),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    parse_cyclictest(&stdout).map_err(Failure::runtime)
}

/// Parses cyclictest's `-h` output: lines `<µs> <count>` for one thread,
/// then `# Max Latencies: <µs>` and `# Histogram Overflows: <n>`. A
/// percentile that falls among the overflows (beyond the last bucket) is
/// reported as the maximum, an upper bound.
fn parse_cyclictest(text: &str) -> Result<Figures, String> {
    let mut buckets: Vec<(u64, u64)> = Vec::new();
    let mut max = None;
    let mut overflows = 0u64;
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max = rest.split_whitespace().next().and_then(|v| v.parse().ok());
        } else if let Some(rest) = line.strip_prefix("# Histogram Overflows:") {
            overflows = rest
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        } else if line.starts_with(|c: char| c.is_ascii_digit()) {
            let mut f = line.split_whitespace();
            let (Some(b), Some(n)) = (f.next(), f.next()) else {
                continue;
            };
            let (Ok(b), Ok(n)) = (b.parse(), n.parse()) else {
                return Err(format!(
                    "cyclictest histogram line {line:?}: expected `<µs> <count>`"
                ));
            };
            buckets.push((b, n));
        }
    }
    let max: u64 = max.ok_or("cyclictest output has no `# Max Latencies:` line")?;
    let total: u64 = buckets.iter().map(|b| b.1).sum::<u64>() + overflows;
    if total == 0 {
        return Err("cyclictest histogram is empty".into());
    }
    let at = |q: f64| -> f64 {
        let rank = ((q * total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for &(b, n) in &buckets {
            seen += n;
            if seen >= rank {
                return b as f64;
            }
        }
        max as f64
    };
    Ok(Figures {
        p50: at(0.5),
        p99: at(0.99),
        p999: at(0.999),
        max: max as f64,
    })
}

// --------------------------------------------------------------- ipc ----

const IPC_WARMUP: u64 = 1_000;
/// A reply that takes longer than this is treated as lost and the request
/// is sent again (only expected while the ports connect).
const RESEND_AFTER: Duration = Duration::from_millis(100);

/// Times `n` request/reply round trips: `send(k)` then `recv()` until it
/// returns `k`. Returns the histogram [ns] and the number of resends.
fn ping_pong(
    n: u64,
    mut send: impl FnMut(u64) -> Result<(), String>,
    mut recv: impl FnMut() -> Result<Option<u64>, String>,
) -> Result<(Histogram<u64>, u64), String> {
    let mut hist =
        Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3).map_err(|e| e.to_string())?;
    let mut resends = 0u64;
    let start = Instant::now();
    for k in 1..=IPC_WARMUP + n {
        let t0 = now_ns();
        send(k)?;
        let mut last_send = Instant::now();
        loop {
            if let Some(got) = recv()?
                && got == k
            {
                break;
            }
            if last_send.elapsed() > RESEND_AFTER {
                if start.elapsed() > Duration::from_secs(30) && k <= IPC_WARMUP {
                    return Err("no reply from the peer thread within 30 s".into());
                }
                send(k)?;
                resends += 1;
                last_send = Instant::now();
            }
            core::hint::spin_loop();
        }
        if k > IPC_WARMUP {
            hist.saturating_record((now_ns() - t0).max(1));
        }
    }
    Ok((hist, resends))
}

fn flexlink_rtt(prefix: &str, n: u64) -> Result<(Histogram<u64>, u64), String> {
    let opts = IpcOptions::new(prefix);
    let stop = Arc::new(AtomicBool::new(false));
    let (s, o) = (stop.clone(), opts.clone());
    let plant = std::thread::spawn(move || -> Result<(), String> {
        let mut ep = IpcPlantEndpoint::open(&o).map_err(|e| e.to_string())?;
        let mut m = Measurement::default();
        while !s.load(Ordering::Relaxed) {
            if let Some(c) = ep.read_command().map_err(|e| e.to_string())? {
                m.seq += 1;
                m.command_seq = c.seq;
                m.stamp_ns = c.stamp_ns;
                ep.publish(&m).map_err(|e| e.to_string())?;
            } else {
                core::hint::spin_loop();
            }
        }
        Ok(())
    });
    let result = (|| {
        let io = IpcPlantIo::open(&opts).map_err(|e| e.to_string())?;
        let t = Instant::now();
        while !io.plant_connected() {
            if t.elapsed() > Duration::from_secs(10) || plant.is_finished() {
                return Err("the plant thread did not connect".to_string());
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let mut cmd = Command::default();
        let io = std::cell::RefCell::new(io);
        ping_pong(
            n,
            |k| {
                cmd.seq = k;
                cmd.stamp_ns = k;
                io.borrow_mut().write(&cmd).map_err(|e| e.to_string())
            },
            || {
                Ok(io
                    .borrow_mut()
                    .read()
                    .map_err(|e| e.to_string())?
                    .map(|m| m.command_seq))
            },
        )
    })();
    stop.store(true, Ordering::Relaxed);
    let joined = plant
        .join()
        .map_err(|_| "the plant thread panicked".to_string())?;
    let r = result?;
    joined?;
    Ok(r)
}

fn bare_node() -> Result<Node<ipc::Service>, String> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| format!("iceoryx2 node: {e}"))
}

fn bare_service<T: core::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    String,
> {
    let n = ServiceName::new(name).map_err(|e| format!("service name {name:?}: {e:?}"))?;
    node.service_builder(&n)
        .publish_subscribe::<T>()
        .open_or_create()
        .map_err(|e| format!("service {name}: {e}"))
}

/// The same exchange written directly against iceoryx2: `ping` carries a
/// [`Command`], `pong` a [`Measurement`], both plain `ipc::Service`.
fn iceoryx2_rtt(prefix: &str, n: u64) -> Result<(Histogram<u64>, u64), String> {
    let ping = format!("{prefix}/bare/ping");
    let pong = format!("{prefix}/bare/pong");
    let stop = Arc::new(AtomicBool::new(false));
    let (s, ping2, pong2) = (stop.clone(), ping.clone(), pong.clone());
    let peer = std::thread::spawn(move || -> Result<(), String> {
        let node = bare_node()?;
        let cmds = bare_service::<Command>(&node, &ping2)?;
        let meas = bare_service::<Measurement>(&node, &pong2)?;
        let sub = cmds
            .subscriber_builder()
            .create()
            .map_err(|e| e.to_string())?;
        let publisher = meas
            .publisher_builder()
            .create()
            .map_err(|e| e.to_string())?;
        let mut m = Measurement::default();
        while !s.load(Ordering::Relaxed) {
            match sub.receive().map_err(|e| e.to_string())? {
                Some(sample) => {
                    m.seq += 1;
                    m.command_seq = sample.payload().seq;
                    publisher
                        .loan_uninit()
                        .map_err(|e| e.to_string())?
                        .write_payload(m)
                        .send()
                        .map_err(|e| e.to_string())?;
                }
                None => core::hint::spin_loop(),
            }
        }
        Ok(())
    });
    let result = (|| {
        let node = bare_node()?;
        let cmds = bare_service::<Command>(&node, &ping)?;
        let meas = bare_service::<Measurement>(&node, &pong)?;
        let sub = meas
            .subscriber_builder()
            .create()
            .map_err(|e| e.to_string())?;
        let publisher = cmds
            .publisher_builder()
            .create()
            .map_err(|e| e.to_string())?;
        let t = Instant::now();
        while meas.dynamic_config().number_of_publishers() == 0 {
            if t.elapsed() > Duration::from_secs(10) || peer.is_finished() {
                return Err("the iceoryx2 peer thread did not connect".to_string());
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let mut cmd = Command::default();
        ping_pong(
            n,
            |k| {
                cmd.seq = k;
                publisher
                    .loan_uninit()
                    .map_err(|e| e.to_string())?
                    .write_payload(cmd)
                    .send()
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            },
            || {
                let mut newest = None;
                while let Some(s) = sub.receive().map_err(|e| e.to_string())? {
                    newest = Some(s.payload().command_seq);
                }
                Ok(newest)
            },
        )
    })();
    stop.store(true, Ordering::Relaxed);
    let joined = peer
        .join()
        .map_err(|_| "the iceoryx2 peer thread panicked".to_string())?;
    let r = result?;
    joined?;
    Ok(r)
}

fn ipc(a: &IpcArgs) -> Result<(), Failure> {
    if a.cycles == 0 {
        return Err(Failure::input("--cycles = 0: must be ≥ 1"));
    }
    let prefix = format!("flexlink-bench-{}", std::process::id());
    eprintln!(
        "bench ipc: {} round trips over flexlink's services ...",
        a.cycles
    );
    let (fl, fl_resends) = flexlink_rtt(&prefix, a.cycles).map_err(Failure::runtime)?;
    eprintln!("bench ipc: {} round trips over bare iceoryx2 ...", a.cycles);
    let (bare, bare_resends) = iceoryx2_rtt(&prefix, a.cycles).map_err(Failure::runtime)?;
    if fl_resends + bare_resends > 0 {
        eprintln!(
            "note: {fl_resends} (flexlink) and {bare_resends} (iceoryx2) requests were resent \
             after {} ms without a reply",
            RESEND_AFTER.as_millis()
        );
    }
    let us = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 * 1e-3;
    let (f50, f99, b50, b99) = (us(&fl, 0.5), us(&fl, 0.99), us(&bare, 0.5), us(&bare, 0.99));
    let ratio = if b50 > 0.0 { f50 / b50 } else { f64::NAN };
    if a.json {
        println!(
            "{}",
            json!({
                "flexlink_rtt_us": {"p50": f50, "p99": f99},
                "iceoryx2_rtt_us": {"p50": b50, "p99": b99},
                "ratio_p50": ratio,
            })
        );
        return Ok(());
    }
    println!(
        "round trip (command {} B → measurement {} B), {} cycles, busy polling, two threads",
        size_of::<Command>(),
        size_of::<Measurement>(),
        a.cycles
    );
    println!("{:>8} {:>12} {:>12}", "[µs]", "flexlink", "iceoryx2");
    println!("{:>8} {f50:>12.2} {b50:>12.2}", "p50");
    println!("{:>8} {f99:>12.2} {b99:>12.2}", "p99");
    println!("ratio_p50 = {ratio:.2}");
    Ok(())
}

// -------------------------------------------------------------- laws ----

/// The default config with `channels` stations of 50 mm plates 60 mm apart
/// and as many design modes, and synthetic diagonal gains (the cost of a
/// step does not depend on the gain values). `channels == 4` is the
/// default config and its designed gains.
fn laws_config(channels: usize) -> Result<(Config, Gains), Failure> {
    if channels == 4 {
        let l = crate::load_config(None)?;
        return Ok((l.config, l.gains));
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
    let diag = |x: f64| -> Vec<Vec<f64>> {
        (0..channels)
            .map(|i| {
                (0..channels)
                    .map(|j| if i == j { x } else { 0.0 })
                    .collect()
            })
            .collect()
    };
    Ok((
        cfg,
        Gains {
            source: "bench: synthetic diagonal".into(),
            g1: diag(2.0),
            g2: diag(1e-3),
        },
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

fn laws(a: &LawsArgs) -> Result<(), Failure> {
    if a.repetitions == 0 || a.steps == 0 {
        return Err(Failure::input("--repetitions and --steps must be ≥ 1"));
    }
    println!(
        "Controller::step with a fresh measurement ({} × {} steps, in Regulate)",
        a.repetitions, a.steps
    );
    println!("{:>10} {:>12} {:>14}", "N = m", "min [ns]", "median [ns]");
    for channels in [4usize, 8] {
        debug_assert!(channels <= MAX_CHANNELS);
        let (cfg, gains) = laws_config(channels)?;
        let params = ControllerParams::from_config(&cfg, &gains, true)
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
        let mode = flexlink::runtime::mode_name(ctrl.mode().wire());
        if ctrl.faults() != 0 {
            return Err(Failure::runtime(format!(
                "{channels} channels: the controller faulted ({:#x}); figures would be of the safe path",
                ctrl.faults()
            )));
        }
        per_step.sort_by(f64::total_cmp);
        let min = per_step[0];
        let median = per_step[per_step.len() / 2];
        println!("{channels:>10} {min:>12.1} {median:>14.1}   (mode at end: {mode})");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_cyclictest_histogram() {
        let text = "# /dev/cpu_dma_latency set to 0us\n# Histogram\n000000 000000\n\
                    000001 000010\n000002 000080\n000003 000009\n# Total: 000000100\n\
                    # Min Latencies: 00001\n# Avg Latencies: 00002\n# Max Latencies: 00150\n\
                    # Histogram Overflows: 00001\n";
        let f = parse_cyclictest(text).unwrap();
        // 100 samples: 10 at 1, 80 at 2, 9 at 3, 1 beyond the histogram.
        assert_eq!(f.p50, 2.0);
        assert_eq!(f.p99, 3.0);
        assert_eq!(f.p999, 150.0);
        assert_eq!(f.max, 150.0);
        assert!(parse_cyclictest("# Histogram\n").is_err());
    }
}
