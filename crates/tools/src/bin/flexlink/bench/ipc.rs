//! `flexlink bench ipc`: controller↔plant round trip over the real
//! per-cycle services (`IpcPlantIo` ↔ `IpcPlantEndpoint`, two threads, busy
//! polling) beside a bare iceoryx2 publish-subscribe ping-pong of the same
//! payload types, written directly against iceoryx2's API; the ratio is
//! flexlink's overhead over the transport.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::Args;
use flexlink::io::PlantIo;
use flexlink::io::ipc::{IpcOptions, IpcPlantEndpoint, IpcPlantIo};
use flexlink::protocol::clock::now_ns;
use flexlink::protocol::{Command, Measurement};
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use serde_json::json;

use crate::Failure;

/// `flexlink bench ipc`.
#[derive(Args)]
pub(super) struct IpcArgs {
    /// Measured round trips per transport (after 1000 warm-up ones).
    #[arg(long, default_value_t = 100_000)]
    cycles: u64,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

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

pub(super) fn ipc(a: &IpcArgs) -> Result<(), Failure> {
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
