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
//!    recovery), and with `--sigterm` a last trial that stops the driver
//!    with SIGTERM while it is enabled;
//! 3. the rules every sample of that session must keep ([`rules`]):
//!    `seq` +1 (in real time: gaps the checker's own stalls do not
//!    explain, at most [`rules::MAX_SEQ_GAP_RATE`]), stamps strictly
//!    increasing, `command_seq`, `channels`, zeroed entries, defined
//!    status bits, the pacing flag, the safe state, a trip count that
//!    never falls, one answer per lockstep command;
//! 4. the outputs, from the driver's output readback (protocol v4,
//!    `READBACK_VALID`): they follow an enabled command, and torque and
//!    every plate voltage fall to 0 with `enable = 0`, after a watchdog
//!    trip and on SIGTERM. Flags alone prove nothing: a driver that clears
//!    `ACTUATORS_ENABLED` and keeps its amplifiers on looks conforming.
//!    So these clauses need non-zero commanded outputs (`--torque`,
//!    `--voltage`, at a level safe for the rig), and without a readback
//!    the checker says "outputs NOT verified: the driver reports no
//!    readback", a verdict of its own, never a PASS;
//! 5. single instance: one live measurement publisher, and with
//!    `--second-instance CMD`, a second copy of the driver must refuse to
//!    start (run first, in a process group of its own that is ended
//!    afterwards, so that no copy is left running).
//!
//! It prints a PASS/FAIL/NOT VERIFIED table (`--json` for scripts) and
//! exits 0 only if every clause passes or was skipped; 1 if one fails; 3
//! if none fails but one is NOT VERIFIED (no readback, or zero commanded
//! outputs); 2 on bad arguments. In real time it also reports what it
//! measured of the machine ([`rules::TimingFigures`]: the periods the
//! driver's own stamps show it caught up late, its median period, the
//! checker's own longest stall). The watchdog's trip time allows, per
//! trial, for the stalls the checker measured in that trial (its own
//! polls, the driver's stamps); the period clauses do not.
//!
//! Run it twice against the same driver: a driver that served an earlier
//! controller goes on numbering its samples, and the checker goes on
//! from the driver's last command (real time) or skips the first-sample
//! rule of a fresh lockstep driver, saying why.
//!
//! Safety on real hardware: the checker commands zero torque and zero
//! voltage unless `--torque`/`--voltage` say otherwise; the readback
//! clauses need them non-zero, at a level that is safe with the arm
//! clamped (e.g. `--voltage 1`). The same request is sent with
//! `enable = 0` too, which must then be ignored.

mod rules;
mod services;
mod session;

use std::path::PathBuf;
use std::time::Duration;

use flexlink::io::ipc::IpcOptions;
use flexlink::protocol::{MAX_CHANNELS, MAX_WATCHDOG_TIMEOUT_NS};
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
    /// The watchdog timeout the driver must keep [s]: > 0 and < 0.01 (the
    /// protocol's bound). The default, just under the bound, holds any
    /// conforming driver; pass the driver's own timeout to hold it to that.
    #[arg(long, default_value_t = DEFAULT_WATCHDOG_TIMEOUT)]
    watchdog_timeout: f64,
    /// The torque every command requests [N·m], enabled or not. The
    /// readback clauses judge the safe state against it, so 0 leaves the
    /// torque NOT VERIFIED; on real hardware use a level that is safe with
    /// the arm clamped.
    #[arg(long, default_value_t = 0.0)]
    torque: f64,
    /// The voltage every command requests on every channel [V], enabled or
    /// not; 0 leaves the plate voltages NOT VERIFIED. On real hardware a
    /// low level (e.g. 1 V).
    #[arg(long, default_value_t = 0.0)]
    voltage: f64,
    /// A shell command that starts a second copy of the driver on the same
    /// prefix; it must refuse to start (exit non-zero). It runs before the
    /// session, in a process group of its own, which is ended afterwards.
    #[arg(long, value_name = "CMD")]
    second_instance: Option<String>,
    /// End with the SIGTERM trial: while enabled, send the driver (the
    /// process of its measurement publisher) SIGTERM; its last sample must
    /// be safe (flags and readback). This stops the driver.
    #[arg(long)]
    sigterm: bool,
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
    /// Checked as far as the driver allows, but the rule cannot be
    /// confirmed: the outputs without a readback, or with zero commanded
    /// outputs. Never a pass.
    #[serde(rename = "NOT VERIFIED")]
    NotVerified,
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

/// `--watchdog-timeout`'s default [s]: below the protocol's bound
/// ([`MAX_WATCHDOG_TIMEOUT_NS`], which a driver's timeout must be under).
pub const DEFAULT_WATCHDOG_TIMEOUT: f64 = 0.009;

/// The clauses, in order, and what a real-time session measured of the
/// machine.
#[derive(Debug, Default)]
pub struct Report {
    clauses: Vec<Clause>,
    timing: Option<rules::TimingFigures>,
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

    /// Adds a clause that could not be verified, and why.
    pub fn not_verified(
        &mut self,
        id: &'static str,
        section: &'static str,
        why: impl Into<String>,
        expected: impl Into<String>,
    ) {
        self.push(id, section, Verdict::NotVerified, why, expected);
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
    let bound = MAX_WATCHDOG_TIMEOUT_NS as f64 * 1e-9;
    if !(a.watchdog_timeout > 0.0 && a.watchdog_timeout < bound) {
        return Err(Failure::input(format!(
            "--watchdog-timeout {}: expected more than 0 and less than {bound} s (the protocol's \
             bound, docs/protocol.md §6)",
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
    // The second copy first: the session then shows that the first copy
    // still serves after the attempt (and a SIGTERM trial ends it).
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
    let sigterm = a.sigterm.then(|| services::driver_pid(&opts, &config));
    let samples = if found {
        session::run(&mut report, &opts, &expect, sigterm)
    } else {
        None
    };
    match &samples {
        Some(s) => rules::check(&mut report, s, &expect),
        None => rules::skip(&mut report, "no session with the driver"),
    }
    print(&report, a, &expect, &source.to_string());
    if report.failed() > 0 {
        return Err(Failure::runtime(format!(
            "{} of {} clauses failed",
            report.failed(),
            report.clauses.len()
        )));
    }
    let unverified = report.count(Verdict::NotVerified);
    if unverified > 0 {
        return Err(Failure::unknown(format!(
            "no clause failed, but {unverified} NOT VERIFIED: the driver's outputs are not \
             shown safe (exit 3)"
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
                "passed": report.failed() == 0 && report.count(Verdict::NotVerified) == 0,
                "counts": {
                    "pass": report.count(Verdict::Pass),
                    "fail": report.count(Verdict::Fail),
                    "skip": report.count(Verdict::Skip),
                    "not_verified": report.count(Verdict::NotVerified),
                },
                "clauses": report.clauses,
                "timing": report.timing,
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
            Verdict::NotVerified => "NOT VERIFIED",
        };
        println!(
            "{v}  {:<4} {:<width$}  {}  [expected: {}]",
            c.section, c.id, c.measured, c.expected
        );
    }
    if let Some(t) = &report.timing {
        let ms = |ns: u64| ns as f64 * 1e-6;
        println!(
            "timing: the driver's stamps show {} late periods in {} steps \
             (longest step {:.2} ms, median {:.3} ms); the checker itself stalled up to {:.2} ms",
            t.late_periods,
            t.steps,
            ms(t.longest_gap_ns),
            ms(t.median_step_ns),
            ms(t.checker_longest_stall_ns)
        );
    }
    println!(
        "{} passed, {} failed, {} not verified, {} skipped",
        report.count(Verdict::Pass),
        report.count(Verdict::Fail),
        report.count(Verdict::NotVerified),
        report.count(Verdict::Skip)
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::{CommandFactory, Parser};

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: CheckArgs,
    }

    fn parse(extra: &[&str]) -> CheckArgs {
        let argv = [&["check-driver", "--prefix", "p"][..], extra].concat();
        Cli::try_parse_from(argv)
            .map_err(|e| e.to_string())
            .unwrap()
            .args
    }

    #[test]
    fn the_default_watchdog_timeout_keeps_the_checker_s_own_rule() {
        let e = expectations(&parse(&[])).ok().unwrap();
        assert_eq!(e.watchdog_ns, 9_000_000);
        assert!(e.watchdog_ns < MAX_WATCHDOG_TIMEOUT_NS);
        // The bound itself is outside the rule, as in the protocol
        // (a timeout below 10 ms) and plant.watchdog_timeout.
        let at = expectations(&parse(&["--watchdog-timeout", "0.01"]))
            .err()
            .unwrap();
        assert_eq!(at.code, 2);
        assert!(at.message.contains("less than 0.01 s"), "{}", at.message);
        assert!(expectations(&parse(&["--watchdog-timeout", "0"])).is_err());
        assert!(expectations(&parse(&["--watchdog-timeout", "0.0099"])).is_ok());
        // The help says the rule and the default it shows keeps it.
        let help = Cli::command().render_long_help().to_string();
        assert!(help.contains("< 0.01"), "{help}");
        assert!(help.contains("[default: 0.009]"), "{help}");
    }
}
