//! `flexlink bench soak`: both processes in real time at the configured
//! rate for minutes, sampled every 10 s.
//!
//! It starts `flexlink-plant --realtime` and `flexlinkd` (recording, as a
//! lab run would) on a private prefix, then every `--interval` seconds
//! samples both processes from /proc (resident memory, CPU time) and the
//! controller's status service (mode, faults, overruns, rejected
//! measurements, wake-up latency percentiles, recorder counts). The plant
//! publishes no status, so its figures are the /proc ones. At the end it
//! stops both (SIGTERM), prints a table, writes `soak.json` and a plot
//! (`soak.svg`) into `--out`, and reports the RSS slope of each process
//! (least squares over the samples after the first, kB/min) and the worst
//! window (most periods missed, then the largest CPU time).
//!
//! With a recording, flexlinkd's RSS grows by the MCAP chunk index that the
//! writer keeps for the file's summary section (one entry per chunk, about
//! six chunks a second at 10 kHz, ≈ 0.1 MB a minute, in steps as the
//! vector doubles; flat without a recording); `--no-record` shows the loop without it.
//!
//! The run uses the given (or default) config with two changes, written to
//! `--out/soak-config.toml`: the scenario lasts past the soak (the plant
//! would otherwise finish), and `rt.preflight = "warn"` (a soak on a
//! machine that fails the pre-flight check still measures it; the figures
//! are printed). This is a benchmark: it prints figures and never passes
//! or fails on them.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use clap::Args;
use flexlink::io::ipc::{IpcOptions, StatusSubscriber};
use flexlink::protocol::ControllerStatus;
use flexlink::protocol::mode::name as mode_name;
use plotters::prelude::*;
use serde_json::json;

use crate::procs::{Guarded, ensure_siblings, interrupt_flag};
use crate::{Failure, load_config};

/// `flexlink bench soak`.
#[derive(Args)]
pub(super) struct SoakArgs {
    /// Length of the soak [min].
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Length in seconds instead (overrides --minutes; for short checks).
    #[arg(long, hide = true)]
    seconds: Option<f64>,
    /// Sampling interval [s].
    #[arg(long, default_value_t = 10.0)]
    interval: f64,
    /// Configuration file (default: the embedded default).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Where soak.json, soak.svg, the logs and the recording go.
    #[arg(long, default_value = "out/soak")]
    out: PathBuf,
    /// Keep the recording (soak.mcap and its segments) instead of deleting
    /// it at the end.
    #[arg(long)]
    keep_recording: bool,
    /// Do not record (to tell the recorder's memory from the loop's).
    #[arg(long)]
    no_record: bool,
    /// Do not build the spawned binaries; use the ones next to this one.
    #[arg(long)]
    no_build: bool,
    /// Print the JSON on stdout instead of the table.
    #[arg(long)]
    json: bool,
}

/// /proc figures of one process.
#[derive(Debug, Clone, Copy, Default)]
struct ProcSample {
    rss_kb: u64,
    cpu_s: f64,
}

/// One sample of both processes.
#[derive(Debug, Clone, Copy)]
struct Sample {
    t_s: f64,
    daemon: ProcSample,
    plant: ProcSample,
    status: Option<ControllerStatus>,
}

/// VmRSS [kB] and utime + stime [s] of `pid`.
fn proc_sample(pid: u32) -> Option<ProcSample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kb = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command: state is field 3, utime 14,
    // stime 15 (1-based), so 11 and 12 after the state.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<u64>().ok());
    // SAFETY: sysconf has no memory effects.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    let cpu_s = (ticks(11)? + ticks(12)?) as f64 / hz;
    Some(ProcSample { rss_kb, cpu_s })
}

/// Least-squares slope of `y` over `x`.
fn slope(x: &[f64], y: &[f64]) -> Option<f64> {
    let n = x.len() as f64;
    if x.len() < 2 {
        return None;
    }
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxx: f64 = x.iter().map(|v| (v - mx).powi(2)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// The soak's config: the given one, running past the soak, pre-flight
/// "warn", with the gains path made absolute.
fn soak_config(a: &SoakArgs, total_s: f64) -> Result<PathBuf, Failure> {
    let loaded = load_config(a.config.as_ref())?;
    // Both gains files: Eq. 10's (control.piezo.gains) and the flexlink
    // law's (control.flexlink.gains).
    let (text, gains, flexlink_gains) = match &a.config {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| Failure::input(format!("{}: {e}", p.display())))?;
            let dir = p.parent().unwrap_or(Path::new("."));
            let g = dir.join(&loaded.config.control.piezo.gains);
            let f = dir.join(&loaded.config.control.flexlink.gains);
            (
                text,
                std::fs::canonicalize(&g).unwrap_or(g),
                std::fs::canonicalize(&f).unwrap_or(f),
            )
        }
        None => {
            for (name, body) in [
                ("gains.toml", flexlink_model::config::DEFAULT_GAINS_TOML),
                (
                    "gains-flexlink.toml",
                    flexlink_model::config::DEFAULT_FLEXLINK_GAINS_TOML,
                ),
            ] {
                let g = a.out.join(name);
                std::fs::write(&g, body)
                    .map_err(|e| Failure::runtime(format!("{}: {e}", g.display())))?;
            }
            (
                flexlink_model::config::DEFAULT_TOML.to_string(),
                PathBuf::from("gains.toml"),
                PathBuf::from("gains-flexlink.toml"),
            )
        }
    };
    let mut t: toml::Table = text
        .parse()
        .map_err(|e| Failure::input(format!("config: {e}")))?;
    let table = |t: &mut toml::Table, k: &str| -> Result<toml::Table, Failure> {
        t.get(k)
            .and_then(|v| v.as_table())
            .cloned()
            .ok_or_else(|| Failure::input(format!("config has no [{k}] table")))
    };
    let mut scenario = table(&mut t, "scenario")?;
    scenario.insert("duration".into(), toml::Value::Float(total_s + 600.0));
    t.insert("scenario".into(), toml::Value::Table(scenario));
    let mut rt = table(&mut t, "rt")?;
    rt.insert("preflight".into(), toml::Value::String("warn".into()));
    t.insert("rt".into(), toml::Value::Table(rt));
    let mut control = table(&mut t, "control")?;
    // [control.piezo] is required and [control.flexlink] defaults: create
    // the table if it is missing, then point it at the absolute path.
    for (section, path) in [("piezo", &gains), ("flexlink", &flexlink_gains)] {
        if let Some(tab) = control
            .entry(section)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
        {
            tab.insert(
                "gains".into(),
                toml::Value::String(path.display().to_string()),
            );
        }
    }
    t.insert("control".into(), toml::Value::Table(control));
    let p = a.out.join("soak-config.toml");
    let text = toml::to_string(&t).map_err(|e| Failure::runtime(format!("config: {e}")))?;
    std::fs::write(&p, text).map_err(|e| Failure::runtime(format!("{}: {e}", p.display())))?;
    Ok(p)
}

pub(super) fn soak(a: &SoakArgs) -> Result<(), Failure> {
    let total_s = a.seconds.unwrap_or(a.minutes * 60.0);
    if !(total_s.is_finite() && total_s > 0.0) {
        return Err(Failure::input(format!(
            "soak length = {total_s} s: must be > 0"
        )));
    }
    if !(a.interval.is_finite() && a.interval > 0.0) {
        return Err(Failure::input(format!(
            "--interval = {}: must be > 0 s",
            a.interval
        )));
    }
    std::fs::create_dir_all(a.out.join("logs"))
        .map_err(|e| Failure::runtime(format!("cannot create {}: {e}", a.out.display())))?;
    let cfg_path = soak_config(a, total_s)?;
    let loaded = load_config(Some(&cfg_path))?;
    let rate = loaded.config.control.rate_hz;
    let (daemon, plant) = ensure_siblings(!a.no_build)?;
    let stop = interrupt_flag()?;
    let prefix = format!("flexlink-soak-{}", std::process::id());
    let rec = a.out.join("soak.mcap");
    let _ = std::fs::remove_file(&rec);

    let mut p = Command::new(&plant);
    p.arg("--config")
        .arg(&cfg_path)
        .args(["--prefix", &prefix, "--realtime"]);
    let mut plant_child = Guarded::spawn(
        "flexlink-plant",
        p,
        Some(&a.out.join("logs/soak-plant.log")),
    )?;
    let mut d = Command::new(&daemon);
    d.arg("--config").arg(&cfg_path).args(["--prefix", &prefix]);
    if !a.no_record {
        d.arg("--record").arg(&rec);
    }
    let daemon_log = a.out.join("logs/soak-flexlinkd.log");
    let mut daemon_child = Guarded::spawn("flexlinkd", d, Some(&daemon_log))?;
    let (Some(dpid), Some(ppid)) = (daemon_child.id(), plant_child.id()) else {
        return Err(Failure::runtime("a soak child exited at once"));
    };
    let mut ipc = IpcOptions::from(&loaded.config.ipc);
    ipc.prefix = prefix.clone();
    // The status service appears once the daemon has passed its start-up
    // (and the pre-flight check).
    let mut sub = None;
    let t_open = Instant::now();
    while sub.is_none() {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            return Err(Failure::runtime("interrupted"));
        }
        if daemon_child.exited() {
            let log = std::fs::read_to_string(&daemon_log).unwrap_or_default();
            return Err(Failure::runtime(format!(
                "flexlinkd exited during start-up; its log ({}):\n{log}",
                daemon_log.display()
            )));
        }
        match StatusSubscriber::open(&ipc) {
            Ok(s) => sub = Some(s),
            Err(_) if t_open.elapsed() < Duration::from_secs(60) => {
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => return Err(Failure::runtime(format!("status service: {e}"))),
        }
    }
    let mut sub = sub.unwrap_or_else(|| unreachable!("the loop above opened it"));
    eprintln!(
        "bench soak: {total_s} s at {rate} Hz, sampling every {} s (logs in {})",
        a.interval,
        a.out.join("logs").display()
    );

    let t0 = Instant::now();
    let mut newest: Option<ControllerStatus> = None;
    let mut samples: Vec<Sample> = Vec::new();
    let mut next = 0.0;
    loop {
        if let Ok(Some(s)) = sub.latest() {
            newest = Some(s);
        }
        let t = t0.elapsed().as_secs_f64();
        if t >= next {
            let (Some(dp), Some(pp)) = (proc_sample(dpid), proc_sample(ppid)) else {
                break;
            };
            samples.push(Sample {
                t_s: t,
                daemon: dp,
                plant: pp,
                status: newest,
            });
            if !a.json {
                eprintln!("bench soak: sample {} at {t:.0} s", samples.len());
            }
            next += a.interval;
            if t >= total_s {
                break;
            }
        }
        if stop.load(std::sync::atomic::Ordering::Relaxed) || daemon_child.exited() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let daemon_exit = daemon_child.terminate(Duration::from_secs(20));
    plant_child.terminate(Duration::from_secs(5));
    if !a.keep_recording {
        // Every segment of it (soak.mcap, soak.001.mcap, …).
        for n in 0.. {
            if std::fs::remove_file(flexlink::telemetry::segment_path(&rec, n)).is_err() {
                break;
            }
        }
    }
    if samples.len() < 2 {
        return Err(Failure::runtime(format!(
            "only {} samples: a process ended early (see {})",
            samples.len(),
            a.out.join("logs").display()
        )));
    }

    let result = summarise(
        &samples,
        total_s,
        rate,
        a.interval,
        daemon_exit.and_then(|s| s.code()),
    );
    let json_path = a.out.join("soak.json");
    std::fs::write(&json_path, format!("{result:#}\n"))
        .map_err(|e| Failure::runtime(format!("{}: {e}", json_path.display())))?;
    let svg = a.out.join("soak.svg");
    if let Err(e) = plot(&samples, &svg) {
        eprintln!("warning: soak plot {}: {e}", svg.display());
    }
    if a.json {
        println!("{result}");
    } else {
        print_table(&samples, &result);
        eprintln!("wrote {} and {}", json_path.display(), svg.display());
    }
    Ok(())
}

/// The JSON summary: every window, the slopes and the worst window.
fn summarise(
    s: &[Sample],
    total_s: f64,
    rate: f64,
    interval: f64,
    daemon_exit: Option<i32>,
) -> serde_json::Value {
    let st = |x: &Sample| x.status.unwrap_or_default();
    let windows: Vec<serde_json::Value> = s
        .windows(2)
        .map(|w| {
            let (a, b) = (&w[0], &w[1]);
            let dt = (b.t_s - a.t_s).max(1e-9);
            let (sa, sb) = (st(a), st(b));
            json!({
                "t_s": b.t_s,
                "daemon": {"rss_kb": b.daemon.rss_kb, "cpu_percent": 100.0 * (b.daemon.cpu_s - a.daemon.cpu_s) / dt},
                "plant": {"rss_kb": b.plant.rss_kb, "cpu_percent": 100.0 * (b.plant.cpu_s - a.plant.cpu_s) / dt},
                "overruns": sb.overruns.saturating_sub(sa.overruns),
                "rejected_measurements": sb.rejected_measurements.saturating_sub(sa.rejected_measurements),
                "recorder_lost_cycles": sb.recorder_lost_cycles.saturating_sub(sa.recorder_lost_cycles),
                "cycles": sb.cycles.saturating_sub(sa.cycles),
                "worst_latency_in_window_us": (sb.worst_latency_ns > sa.worst_latency_ns).then_some(sb.worst_latency_ns as f64 * 1e-3),
                "latency_us_since_start": {"p50": sb.latency_ns[0] as f64 * 1e-3, "p99": sb.latency_ns[1] as f64 * 1e-3,
                                           "p999": sb.latency_ns[2] as f64 * 1e-3, "max": sb.latency_ns[3] as f64 * 1e-3},
                "mode": mode_name(sb.mode),
                "faults": sb.faults,
            })
        })
        .collect();
    // Slopes over the samples after the first (start-up growth excluded).
    let rest = &s[1..];
    let t_min: Vec<f64> = rest.iter().map(|x| x.t_s / 60.0).collect();
    let d_rss: Vec<f64> = rest.iter().map(|x| x.daemon.rss_kb as f64).collect();
    let p_rss: Vec<f64> = rest.iter().map(|x| x.plant.rss_kb as f64).collect();
    let worst = windows
        .iter()
        .enumerate()
        .max_by(|(_, x), (_, y)| {
            let k = |v: &serde_json::Value| {
                (
                    v["overruns"].as_u64().unwrap_or(0),
                    (v["daemon"]["cpu_percent"].as_f64().unwrap_or(0.0) * 1000.0) as u64,
                )
            };
            k(x).cmp(&k(y))
        })
        .map(|(i, w)| json!({"index": i, "window": w}));
    let last = st(&s[s.len() - 1]);
    let first = &s[0];
    let end = &s[s.len() - 1];
    json!({
        "seconds": total_s,
        "rate_hz": rate,
        "interval_s": interval,
        "samples": s.len(),
        "windows": windows,
        "rss_slope_kb_per_min": {"daemon": slope(&t_min, &d_rss), "plant": slope(&t_min, &p_rss)},
        "rss_kb": {"daemon": {"first": first.daemon.rss_kb, "last": end.daemon.rss_kb},
                   "plant": {"first": first.plant.rss_kb, "last": end.plant.rss_kb}},
        "cpu_percent_mean": {
            "daemon": 100.0 * (end.daemon.cpu_s - first.daemon.cpu_s) / (end.t_s - first.t_s).max(1e-9),
            "plant": 100.0 * (end.plant.cpu_s - first.plant.cpu_s) / (end.t_s - first.t_s).max(1e-9)},
        "worst_window": worst,
        "totals": {
            "cycles": last.cycles, "overruns": last.overruns,
            "rejected_measurements": last.rejected_measurements,
            "recorded_cycles": last.recorded_cycles, "recorder_lost_cycles": last.recorder_lost_cycles,
            "latency_us": {"p50": last.latency_ns[0] as f64 * 1e-3, "p99": last.latency_ns[1] as f64 * 1e-3,
                           "p999": last.latency_ns[2] as f64 * 1e-3, "max": last.latency_ns[3] as f64 * 1e-3},
            "mode": mode_name(last.mode), "faults": last.faults,
        },
        "preflight": {"result": last.preflight,
                      "latency_us": last.preflight_latency_ns.map(|v| v as f64 * 1e-3),
                      "limit_us": last.preflight_limit_ns as f64 * 1e-3},
        "plant_status": "the plant publishes no status: its figures are RSS and CPU time from /proc",
        "daemon_exit_code": daemon_exit,
    })
}

fn print_table(s: &[Sample], r: &serde_json::Value) {
    println!(
        "{:>7} {:>10} {:>7} {:>10} {:>7} {:>9} {:>9} {:>7} {:>9} {:>9} {:>9}  mode",
        "t [s]",
        "d RSS kB",
        "d CPU%",
        "p RSS kB",
        "p CPU%",
        "overruns",
        "rejected",
        "lost",
        "p99 µs",
        "p99.9 µs",
        "max µs"
    );
    for (w, x) in r["windows"].as_array().into_iter().flatten().zip(&s[1..]) {
        let st = x.status.unwrap_or_default();
        println!(
            "{:>7.0} {:>10} {:>7.1} {:>10} {:>7.1} {:>9} {:>9} {:>7} {:>9.1} {:>9.1} {:>9.1}  {}{}",
            x.t_s,
            x.daemon.rss_kb,
            w["daemon"]["cpu_percent"].as_f64().unwrap_or(0.0),
            x.plant.rss_kb,
            w["plant"]["cpu_percent"].as_f64().unwrap_or(0.0),
            w["overruns"].as_u64().unwrap_or(0),
            w["rejected_measurements"].as_u64().unwrap_or(0),
            w["recorder_lost_cycles"].as_u64().unwrap_or(0),
            st.latency_ns[1] as f64 * 1e-3,
            st.latency_ns[2] as f64 * 1e-3,
            st.latency_ns[3] as f64 * 1e-3,
            mode_name(st.mode),
            if st.faults != 0 {
                format!(" (faults {:#x})", st.faults)
            } else {
                String::new()
            }
        );
    }
    let sl = &r["rss_slope_kb_per_min"];
    let f = |v: &serde_json::Value| v.as_f64().map_or("n/a".into(), |x| format!("{x:+.1}"));
    println!(
        "RSS slope: flexlinkd {} kB/min, flexlink-plant {} kB/min (least squares, samples after the first)",
        f(&sl["daemon"]),
        f(&sl["plant"])
    );
    if let Some(w) = r["worst_window"]["window"].as_object() {
        println!(
            "worst window (most overruns, then CPU): ending at {:.0} s: {} overruns, {} rejected, flexlinkd CPU {:.1} %",
            w["t_s"].as_f64().unwrap_or(0.0),
            w["overruns"],
            w["rejected_measurements"],
            w["daemon"]["cpu_percent"].as_f64().unwrap_or(0.0)
        );
    }
    println!(
        "latency percentiles are the controller's since its start; the plant publishes no status"
    );
}

/// RSS of both processes [MB] and their CPU [%] over time, as SVG.
fn plot(s: &[Sample], path: &Path) -> Result<(), String> {
    flexlink_tools::report::font::ensure_registered();
    let root = SVGBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (top, bottom) = root.split_vertically(350);
    let t_end = s.last().map_or(1.0, |x| x.t_s).max(1.0) / 60.0;
    let mb = |kb: u64| kb as f64 / 1024.0;
    let rss_max = s
        .iter()
        .map(|x| mb(x.daemon.rss_kb.max(x.plant.rss_kb)))
        .fold(1.0, f64::max)
        * 1.1;
    let mut c = ChartBuilder::on(&top)
        .caption("resident memory", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, 0.0..rss_max)
        .map_err(|e| e.to_string())?;
    c.configure_mesh()
        .x_desc("time [min]")
        .y_desc("RSS [MiB]")
        .draw()
        .map_err(|e| e.to_string())?;
    let colors = [RGBColor(31, 119, 180), RGBColor(255, 127, 14)];
    for (i, (name, get)) in [
        (
            "flexlinkd",
            (|x: &Sample| x.daemon.rss_kb) as fn(&Sample) -> u64,
        ),
        ("flexlink-plant", |x: &Sample| x.plant.rss_kb),
    ]
    .into_iter()
    .enumerate()
    {
        c.draw_series(LineSeries::new(
            s.iter().map(|x| (x.t_s / 60.0, mb(get(x)))),
            colors[i].stroke_width(2),
        ))
        .map_err(|e| e.to_string())?
        .label(name)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colors[i]));
    }
    c.configure_series_labels()
        .background_style(WHITE)
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())?;
    let cpu: Vec<(f64, f64, f64)> = s
        .windows(2)
        .map(|w| {
            let dt = (w[1].t_s - w[0].t_s).max(1e-9);
            (
                w[1].t_s / 60.0,
                100.0 * (w[1].daemon.cpu_s - w[0].daemon.cpu_s) / dt,
                100.0 * (w[1].plant.cpu_s - w[0].plant.cpu_s) / dt,
            )
        })
        .collect();
    let cpu_max = cpu.iter().map(|x| x.1.max(x.2)).fold(10.0, f64::max) * 1.1;
    let mut c = ChartBuilder::on(&bottom)
        .caption("CPU time per window", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, 0.0..cpu_max)
        .map_err(|e| e.to_string())?;
    c.configure_mesh()
        .x_desc("time [min]")
        .y_desc("CPU [% of one core]")
        .draw()
        .map_err(|e| e.to_string())?;
    c.draw_series(LineSeries::new(
        cpu.iter().map(|x| (x.0, x.1)),
        colors[0].stroke_width(2),
    ))
    .map_err(|e| e.to_string())?;
    c.draw_series(LineSeries::new(
        cpu.iter().map(|x| (x.0, x.2)),
        colors[1].stroke_width(2),
    ))
    .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_of_a_line_and_of_too_few_points() {
        let x = [0.0, 1.0, 2.0, 3.0];
        let y = [10.0, 12.0, 14.0, 16.0];
        assert_eq!(slope(&x, &y), Some(2.0));
        assert_eq!(slope(&x[..1], &y[..1]), None);
        assert_eq!(slope(&[1.0, 1.0], &[2.0, 3.0]), None);
    }

    #[test]
    fn proc_sample_reads_this_process() {
        let s = proc_sample(std::process::id()).unwrap();
        assert!(s.rss_kb > 0);
        assert!(s.cpu_s >= 0.0);
    }
}
