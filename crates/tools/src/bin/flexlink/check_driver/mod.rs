//! `flexlink check-driver --prefix P`: a conformance checker for any running
//! driver, whatever its language.
//!
//! It stands in for the controller and checks the duties of
//! `docs/protocol.md` §§1–6 and §10, one clause per line with the figure it
//! measured:
//! 1. the services as the driver created them ([`services`]): found in
//!    this iceoryx2 domain under this prefix, type names, sizes, alignment
//!    and user header, QoS the controller accepts, one measurement
//!    publisher and a command subscriber;
//! 2. a session as the controller would run it ([`session`]): lockstep
//!    (each command answered by exactly one sample, nothing unasked) or
//!    real time (period and jitter), with `enable = 0` and `enable = 1`
//!    phases and, in real time, watchdog trials (commands stop: trip
//!    within the timeout, outputs safe, trip count +1; commands resume:
//!    recovery);
//! 3. the rules every sample of that session must keep ([`rules`]):
//!    `seq` +1, stamps strictly increasing, `command_seq`, `channels`,
//!    zeroed entries, defined status bits, the pacing flag, the safe
//!    state, a trip count that never falls;
//! 4. single instance: one live measurement publisher, and with
//!    `--second-instance CMD`, a second copy of the driver must refuse to
//!    start.
//!
//! It prints a PASS/FAIL table (`--json` for scripts) and exits 0 only if
//! no clause fails (1 otherwise, 2 on bad arguments).
//!
//! Safety on real hardware: the checker commands zero torque and zero
//! voltage unless `--torque`/`--voltage` say otherwise. With a simulator,
//! a small non-zero request (sent with `enable = 0` too, which must then
//! be ignored) lets it see the safe state in the ground truth.

mod rules;
mod services;
mod session;

use std::path::PathBuf;
use std::time::Duration;

use flexlink::io::ipc::IpcOptions;
use flexlink::protocol::MAX_CHANNELS;
use serde::Serialize;

use crate::Failure;

/// `flexlink check-driver`.
#[derive(clap::Args)]
pub struct CheckArgs {
    /// The service prefix the driver serves (the controller's ipc.prefix).
    #[arg(long)]
    prefix: String,
    /// An explicit iceoryx2 config file (the driver must use the same).
    #[arg(long)]
    iceoryx_config: Option<PathBuf>,
    /// Check a lockstep driver (it must set LOCKSTEP and answer every
    /// command with exactly one sample).
    #[arg(long, conflicts_with = "realtime")]
    lockstep: bool,
    /// Check a real-time driver (the default).
    #[arg(long)]
    realtime: bool,
    /// The control rate the driver is configured for [Hz].
    #[arg(long, default_value_t = 10_000.0)]
    rate: f64,
    /// The controller's piezo channel count; the driver must publish it.
    #[arg(long, default_value_t = 4)]
    channels: u32,
    /// The watchdog timeout the driver must keep [s] (< 0.01).
    #[arg(long, default_value_t = 0.01)]
    watchdog_timeout: f64,
    /// The torque every command requests [N·m] (keep 0 on real hardware).
    #[arg(long, default_value_t = 0.0)]
    torque: f64,
    /// The voltage every command requests on every channel [V] (keep 0 on
    /// real hardware).
    #[arg(long, default_value_t = 0.0)]
    voltage: f64,
    /// A shell command that starts a second copy of the driver on the same
    /// prefix; it must refuse to start (exit non-zero).
    #[arg(long, value_name = "CMD")]
    second_instance: Option<String>,
    /// Watchdog trials in real time.
    #[arg(long, default_value_t = 5)]
    trials: u32,
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
}

/// The outcome of one clause.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum Verdict {
    /// The driver keeps the rule.
    Pass,
    /// It does not.
    Fail,
    /// Not checked (not applicable, or an earlier failure prevents it).
    Skip,
}

/// One line of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Clause {
    /// A stable id, e.g. `seq.increment`.
    pub id: &'static str,
    /// The section of docs/protocol.md.
    pub section: &'static str,
    /// The verdict.
    pub verdict: Verdict,
    /// What was measured.
    pub measured: String,
    /// What the rule requires.
    pub expected: String,
}

/// The clauses, in order.
#[derive(Debug, Default)]
pub struct Report {
    clauses: Vec<Clause>,
}

impl Report {
    /// Adds a clause that passes if `ok`.
    pub fn check(
        &mut self,
        id: &'static str,
        section: &'static str,
        ok: bool,
        measured: impl Into<String>,
        expected: impl Into<String>,
    ) {
        self.push(
            id,
            section,
            if ok { Verdict::Pass } else { Verdict::Fail },
            measured,
            expected,
        );
    }

    /// Adds a clause that was not checked, and why.
    pub fn skip(
        &mut self,
        id: &'static str,
        section: &'static str,
        why: impl Into<String>,
        expected: impl Into<String>,
    ) {
        self.push(id, section, Verdict::Skip, why, expected);
    }

    fn push(
        &mut self,
        id: &'static str,
        section: &'static str,
        verdict: Verdict,
        measured: impl Into<String>,
        expected: impl Into<String>,
    ) {
        self.clauses.push(Clause {
            id,
            section,
            verdict,
            measured: measured.into(),
            expected: expected.into(),
        });
    }

    fn failed(&self) -> usize {
        self.count(Verdict::Fail)
    }

    fn count(&self, v: Verdict) -> usize {
        self.clauses.iter().filter(|c| c.verdict == v).count()
    }
}

/// What the checker was told about the driver.
#[derive(Debug, Clone)]
pub struct Expect {
    /// Lockstep or real time.
    pub lockstep: bool,
    /// The control period [ns].
    pub period_ns: u64,
    /// The channel count.
    pub channels: u32,
    /// The watchdog timeout [ns].
    pub watchdog_ns: u64,
    /// Torque requested while enabled [N·m].
    pub torque: f64,
    /// Voltage requested while enabled [V].
    pub voltage: f64,
    /// Watchdog trials.
    pub trials: u32,
}

fn expectations(a: &CheckArgs) -> Result<Expect, Failure> {
    if !(a.rate.is_finite() && (100.0..=20_000.0).contains(&a.rate)) {
        return Err(Failure::input(format!(
            "--rate {}: expected 100 to 20000 Hz (control.rate_hz)",
            a.rate
        )));
    }
    if a.channels as usize > MAX_CHANNELS {
        return Err(Failure::input(format!(
            "--channels {}: expected 0..={MAX_CHANNELS}",
            a.channels
        )));
    }
    if !(a.watchdog_timeout > 0.0 && a.watchdog_timeout <= 0.01) {
        return Err(Failure::input(format!(
            "--watchdog-timeout {}: expected more than 0 and at most 0.01 s (the protocol's bound)",
            a.watchdog_timeout
        )));
    }
    if !(a.torque.is_finite() && a.voltage.is_finite()) {
        return Err(Failure::input("--torque and --voltage must be finite"));
    }
    Ok(Expect {
        lockstep: a.lockstep,
        period_ns: (1e9 / a.rate).round() as u64,
        channels: a.channels,
        watchdog_ns: (a.watchdog_timeout * 1e9).round() as u64,
        torque: a.torque,
        voltage: a.voltage,
        trials: a.trials.max(1),
    })
}

/// `flexlink check-driver`.
pub fn run(a: &CheckArgs) -> Result<(), Failure> {
    let expect = expectations(a)?;
    let opts = IpcOptions {
        prefix: a.prefix.clone(),
        iceoryx_config: a.iceoryx_config.clone(),
    };
    opts.service_names().map_err(Failure::input)?;
    let (config, source) = opts.load().map_err(Failure::input)?;
    let mut report = Report::default();
    let found = services::check(&mut report, &opts, &config, &source, &expect);
    let samples = if found {
        session::run(&mut report, &opts, &expect)
    } else {
        None
    };
    match &samples {
        Some(s) => rules::check(&mut report, s, &expect),
        None => rules::skip(&mut report, "no session with the driver"),
    }
    if let Some(cmd) = &a.second_instance {
        if found {
            services::second_instance(&mut report, &opts, &config, cmd, Duration::from_secs(20));
        } else {
            report.skip(
                "single_instance.second",
                "§1",
                "no driver found",
                "a second copy refuses to start",
            );
        }
    }
    print(&report, a, &expect, &source.to_string());
    if report.failed() > 0 {
        return Err(Failure::runtime(format!(
            "{} of {} clauses failed",
            report.failed(),
            report.clauses.len()
        )));
    }
    Ok(())
}

fn print(report: &Report, a: &CheckArgs, e: &Expect, domain: &str) {
    let pacing = if e.lockstep { "lockstep" } else { "realtime" };
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "prefix": a.prefix,
                "pacing": pacing,
                "rate_hz": a.rate,
                "channels": e.channels,
                "iceoryx_config": domain,
                "passed": report.failed() == 0,
                "counts": {
                    "pass": report.count(Verdict::Pass),
                    "fail": report.count(Verdict::Fail),
                    "skip": report.count(Verdict::Skip),
                },
                "clauses": report.clauses,
            })
        );
        return;
    }
    println!(
        "flexlink check-driver: prefix {:?}, {pacing} at {} Hz, {} channels, iceoryx2 config {domain}",
        a.prefix, a.rate, e.channels
    );
    let width = report.clauses.iter().map(|c| c.id.len()).max().unwrap_or(0);
    for c in &report.clauses {
        let v = match c.verdict {
            Verdict::Pass => "PASS",
            Verdict::Fail => "FAIL",
            Verdict::Skip => "SKIP",
        };
        println!(
            "{v}  {:<4} {:<width$}  {}  [expected: {}]",
            c.section, c.id, c.measured, c.expected
        );
    }
    println!(
        "{} passed, {} failed, {} skipped",
        report.count(Verdict::Pass),
        report.count(Verdict::Fail),
        report.count(Verdict::Skip)
    );
}
