//! `flexlink bench rt`: wake-up latency of flexlink's own periodic loop
//! (`RtSetup`: `SCHED_FIFO` + `mlockall`; `PeriodicClock`: absolute
//! deadlines) beside `cyclictest` (Debian `rt-tests`), the reference for
//! what this kernel and machine can do, one after the other under the same
//! conditions, so the ratio says how much flexlink's loop adds on top of
//! the platform: the same priority, interval and CPU, memory locked, and
//! the same `/dev/cpu_dma_latency` hold. cyclictest holds it at 0 by
//! itself; flexlink's side holds it at `--cpu-dma-latency-us` (default 0,
//! as `flexlinkd` does). If flexlink cannot hold it (not root, no udev
//! rule), cyclictest runs with `--laptop` (no hold) instead, so that the
//! two still match; the conditions are printed either way.

use std::process::Command as Process;

use clap::Args;
use flexlink::protocol::clock::PeriodicClock;
use flexlink::rt::RtSetup;
use flexlink::rt::pm_qos::CpuDmaLatency;
use hdrhistogram::Histogram;
use serde_json::json;

use crate::Failure;

/// `flexlink bench rt`.
#[derive(Args)]
pub(super) struct RtArgs {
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
    /// Pin both to this CPU (cyclictest `-a`); default: unpinned.
    #[arg(long)]
    cpu: Option<usize>,
    /// Hold /dev/cpu_dma_latency at this for both [µs]; negative: no hold
    /// for either (cyclictest `--laptop`).
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    cpu_dma_latency_us: i32,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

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

pub(super) fn rt(a: &RtArgs) -> Result<(), Failure> {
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
    // The latency hold, for flexlink's side; cyclictest takes its own.
    let hold = if a.cpu_dma_latency_us >= 0 {
        match CpuDmaLatency::hold(a.cpu_dma_latency_us) {
            Ok(h) => Some(h),
            Err(e) => {
                eprintln!("warning: {e}; both sides run without the hold");
                None
            }
        }
    } else {
        None
    };
    // cyclictest always writes 0; a different value (or none) means
    // --laptop for it, which then runs under the hold of ours, if any.
    let hold_us = hold.as_ref().map(CpuDmaLatency::value_us);
    let ct_laptop = hold_us != Some(0);
    let cpu_text = a.cpu.map_or("unpinned".to_string(), |c| format!("CPU {c}"));
    let hold_text = match hold_us {
        Some(v) => format!("/dev/cpu_dma_latency held at {v} µs"),
        None => "no /dev/cpu_dma_latency hold".to_string(),
    };
    let conditions = format!(
        "SCHED_FIFO {}, interval {interval_us} µs, {cpu_text}, memory locked, {hold_text}, {} s each",
        a.priority, a.seconds
    );
    eprintln!("bench rt: conditions for both: {conditions}");
    eprintln!("bench rt: flexlink loop, {cycles} cycles ...");
    let (looped, warnings) = loop_latency(period_ns, cycles, a.priority, a.cpu)?;
    for w in &warnings {
        eprintln!("warning: RT set-up: {w}");
    }
    let mut ct_args: Vec<String> = vec![
        "-m".into(),
        "-q".into(),
        "-p".into(),
        a.priority.to_string(),
        "-i".into(),
        interval_us.to_string(),
        "-D".into(),
        a.seconds.to_string(),
        "-h".into(),
        a.hist_max_us.to_string(),
    ];
    if let Some(c) = a.cpu {
        ct_args.push("-a".into());
        ct_args.push(c.to_string());
    }
    if ct_laptop {
        ct_args.push("--laptop".into());
    }
    eprintln!("bench rt: cyclictest {} ...", ct_args.join(" "));
    let ct = cyclictest(&ct_args)?;
    drop(hold);
    let ratio = looped.ratio(ct);
    if a.json {
        println!(
            "{}",
            json!({
                "loop": looped.to_json(), "cyclictest": ct.to_json(), "ratio": ratio.to_json(),
                "conditions": {
                    "priority": a.priority, "interval_us": interval_us, "seconds": a.seconds,
                    "cpu": a.cpu, "memory_locked": true, "cpu_dma_latency_us": hold_us,
                    "cyclictest_args": ct_args, "rt_setup_warnings": warnings,
                }
            })
        );
        return Ok(());
    }
    println!("wake-up latency; both under: {conditions}");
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
    cpu: Option<usize>,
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
                cpu,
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

/// Runs cyclictest with `args` and computes the figures from its `-h`
/// histogram.
fn cyclictest(args: &[String]) -> Result<Figures, Failure> {
    let out = Process::new("cyclictest")
        .args(args)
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
