//! §§2–6: the rules every sample of the session must keep, and the
//! lockstep answers and real-time watchdog trials of [`super::session`].

use flexlink::protocol::{MAX_CHANNELS, PlantTruth, plant_status};
use serde::Serialize;

use super::session::Samples;
use super::{Expect, Report};

/// What a real-time session measured of the machine it ran on, beside the
/// verdicts (which it never changes): the stalls the driver's own stamps
/// show, and the checker's own. On a shared or loaded machine a
/// timing clause can fail because the machine stalled the driver; these
/// figures tell that apart from a driver that keeps the wrong period.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct TimingFigures {
    /// The control period the driver must keep [ns].
    pub period_ns: u64,
    /// Consecutive samples (seq +1) the figures below are over.
    pub steps: u64,
    /// Periods the driver's stamps show it caught up late: over each step,
    /// the whole periods beyond one (a late wake-up publishes one sample
    /// for every period that has passed, docs/protocol.md §4).
    pub late_periods: u64,
    /// The longest stamp step [ns].
    pub longest_gap_ns: u64,
    /// The median stamp step [ns]: the driver's period where the machine
    /// did not stall it.
    pub median_step_ns: u64,
    /// The checker's own longest stall between two polls [ns].
    pub checker_longest_stall_ns: u64,
    /// The watchdog trials' median time to the trip [ns] (0 without one).
    pub trip_median_ns: u64,
    /// Their longest time to the trip [ns], which `watchdog.trip` judges.
    pub trip_max_ns: u64,
    /// The bound `watchdog.trip` holds every trip to [ns], before the
    /// allowance for the stalls measured in its trial.
    pub trip_limit_ns: u64,
    /// Samples lost in `seq` gaps, and of them those the checker's own
    /// stalls (a period or more between two polls) explain.
    pub seq_lost: u64,
    /// See [`Self::seq_lost`].
    pub seq_lost_reader_late: u64,
}

/// The most samples a real-time driver may lose in `seq` gaps that the
/// checker's own stalls do not explain, as a share of the samples it
/// published (0.1 %). A conforming driver loses none: it numbers each
/// sample it publishes, and a reader that polls at least once a period
/// (the subscriber holds two) misses none.
pub const MAX_SEQ_GAP_RATE: f64 = 0.001;

/// The share of the commanded level a readback may keep in the safe state
/// (1 %): a lagging amplifier decays towards 0, it does not jump there.
const SAFE_SHARE: f64 = 0.01;
/// How far an enabled readback may be from the command, as a share of it
/// (10 %).
const FOLLOW_SHARE: f64 = 0.1;
/// Plant time after a change (into the safe state, or enabled) before the
/// readback is judged [ns]: an amplifier's or a current loop's lag.
const READBACK_GRACE_NS: u64 = 2_000_000;
/// What a trip may take beyond the timeout and two periods [ns]: the
/// command's delivery and the checker's polling. (A command is heard at
/// the driver's next period at the latest, and the trip shows on the
/// sample after it.)
const TRIP_SLACK_NS: u64 = 900_000;
/// The text of the verdict on a driver without a readback.
pub const NO_READBACK: &str = "outputs NOT verified: the driver reports no readback";

/// Samples after the first safe one during which the ground truth may
/// still show the last torque (a driver's own output latency).
const GRACE_SAMPLES: usize = 10;
/// Samples after a resumption within which the driver must be enabled
/// and clear again.
const RECOVERY_SAMPLES: u64 = 10;

/// The clause ids checked on the sample stream, for [`skip`].
const STREAM: [(&str, &str, &str); 19] = [
    ("seq.increment", "§4", "seq +1 per sample"),
    (
        "readback.present",
        "§5",
        "READBACK_VALID and the output readback",
    ),
    (
        "readback.follows",
        "§5",
        "the readback follows an enabled command",
    ),
    (
        "readback.enable_zero.torque",
        "§6",
        "enable = 0: torque readback 0",
    ),
    (
        "readback.enable_zero.voltage",
        "§6",
        "enable = 0: every voltage readback 0",
    ),
    (
        "readback.watchdog.torque",
        "§6",
        "tripped: torque readback 0",
    ),
    (
        "readback.watchdog.voltage",
        "§6",
        "tripped: every voltage readback 0",
    ),
    (
        "readback.sigterm",
        "§10",
        "after SIGTERM: flags and readback safe",
    ),
    ("stamp.increasing", "§4", "stamp_ns strictly increasing"),
    (
        "command_seq.reference",
        "§4",
        "command_seq names the last command applied",
    ),
    ("pacing.flag", "§4", "LOCKSTEP set exactly in lockstep"),
    (
        "channels",
        "§2",
        "channels equal to the controller's count, entries beyond it 0",
    ),
    ("status.defined", "§5", "only defined status bits"),
    (
        "truth.zero",
        "§3",
        "truth all 0 without TRUTH_VALID, reserved fields 0",
    ),
    ("enable.zero_is_safe", "§6", "enable = 0: outputs safe"),
    ("enable.one_applies", "§6", "enable = 1: ACTUATORS_ENABLED"),
    (
        "watchdog.count_monotonic",
        "§3",
        "watchdog_trips never decreases",
    ),
    ("timing", "§4", "lockstep answers or real-time period"),
    ("watchdog", "§6", "trips within the timeout, recovers"),
];

/// Marks every stream clause as not checked.
pub fn skip(report: &mut Report, why: &str) {
    for (id, section, expected) in STREAM {
        report.skip(id, section, why, expected);
    }
}

fn percentile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn ms(ns: u64) -> String {
    format!("{:.2} ms", ns as f64 * 1e-6)
}

/// Checks the sample stream.
pub fn check(report: &mut Report, s: &Samples, e: &Expect) {
    if s.all.is_empty() {
        let why = if e.lockstep {
            "no sample within the 2 s lockstep timeout of attaching, nor after a command"
        } else {
            "no sample within 2 s of attaching"
        };
        report.check("first_sample", "§4", false, why, "samples from the driver");
        skip(report, "no samples");
        return;
    }
    let all: Vec<_> = s.all.iter().map(|x| x.m).collect();

    // seq: +1 in lockstep; strictly increasing in real time (a gap means
    // the checker was late, never a repeat).
    let mut repeats = 0usize;
    let mut gaps = 0usize;
    let mut first_bad = None;
    for w in all.windows(2) {
        if w[1].seq <= w[0].seq {
            repeats += 1;
            first_bad.get_or_insert((w[0].seq, w[1].seq));
        } else if w[1].seq != w[0].seq + 1 {
            gaps += 1;
            if e.lockstep {
                first_bad.get_or_insert((w[0].seq, w[1].seq));
            }
        }
    }
    let seq_ok = repeats == 0 && (!e.lockstep || gaps == 0);
    report.check(
        "seq.increment",
        "§4",
        seq_ok,
        format!(
            "{} samples, {repeats} repeated or backwards, {gaps} gaps{}",
            all.len(),
            first_bad.map_or(String::new(), |(a, b)| format!(" (first: {a} then {b})"))
        ),
        if e.lockstep {
            "+1 per sample".to_string()
        } else {
            "strictly increasing (+1 per sample; a gap only when the reader was late)".to_string()
        },
    );
    let stamp_bad = all
        .windows(2)
        .filter(|w| w[1].stamp_ns <= w[0].stamp_ns)
        .count();
    report.check(
        "stamp.increasing",
        "§4",
        stamp_bad == 0,
        format!("{stamp_bad} of {} steps not increasing", all.len() - 1),
        "stamp_ns strictly increasing",
    );
    let sent = s.enables.len() as u64;
    let cs_back = all
        .windows(2)
        .filter(|w| w[1].command_seq < w[0].command_seq)
        .count();
    let cs_ahead = all.iter().filter(|m| m.command_seq > s.base + sent).count();
    report.check(
        "command_seq.reference",
        "§4",
        cs_back == 0 && cs_ahead == 0,
        format!(
            "{cs_back} steps backwards, {cs_ahead} naming a command never sent ({sent} sent{})",
            if s.base > 0 {
                format!(
                    ", numbered on from {}, the driver's last command on attach",
                    s.base
                )
            } else {
                String::new()
            }
        ),
        "non-decreasing, the seq of a command the controller sent (0 before the first)",
    );
    let flag_bad = all
        .iter()
        .filter(|m| (m.status & plant_status::LOCKSTEP != 0) != e.lockstep)
        .count();
    report.check(
        "pacing.flag",
        "§4",
        flag_bad == 0,
        format!(
            "LOCKSTEP {} in {} of {} samples",
            if e.lockstep { "missing" } else { "set" },
            flag_bad,
            all.len()
        ),
        if e.lockstep {
            "LOCKSTEP in every sample (the controller runs --lockstep)"
        } else {
            "LOCKSTEP in none (the controller runs in real time)"
        },
    );
    let n = e.channels as usize;
    let ch_bad = all.iter().filter(|m| m.channels != e.channels).count();
    let tail_bad = all
        .iter()
        .filter(|m| {
            m.v_ps[n.min(MAX_CHANNELS)..]
                .iter()
                .any(|v| v.to_bits() != 0)
        })
        .count();
    let seen = all
        .iter()
        .find(|m| m.channels != e.channels)
        .map(|m| m.channels);
    report.check(
        "channels",
        "§2",
        ch_bad == 0 && tail_bad == 0,
        format!(
            "channels {} in {ch_bad} samples; v_ps beyond channels non-zero in {tail_bad}",
            seen.map_or(format!("= {}", e.channels), |c| format!("= {c}"))
        ),
        format!(
            "channels = {} (the controller's count), v_ps[{n}..] = 0",
            e.channels
        ),
    );
    let undefined = all
        .iter()
        .fold(0u32, |acc, m| acc | (m.status & !plant_status::DEFINED));
    report.check(
        "status.defined",
        "§5",
        undefined == 0,
        format!("undefined bits seen: {undefined:#x}"),
        format!("only bits {:#x}", plant_status::DEFINED),
    );
    let truth_bad = all
        .iter()
        .filter(|m| {
            if m.status & plant_status::TRUTH_VALID == 0 {
                m.truth != PlantTruth::default()
            } else {
                m.truth.reserved != 0
            }
        })
        .count();
    report.check(
        "truth.zero",
        "§3",
        truth_bad == 0,
        format!("{truth_bad} samples with non-zero truth without TRUTH_VALID, or reserved != 0"),
        "truth all 0 without TRUTH_VALID; reserved 0",
    );
    enable_rules(report, s, e);
    readback_rules(report, s, e);
    let back = all
        .windows(2)
        .filter(|w| w[1].watchdog_trips < w[0].watchdog_trips)
        .count();
    report.check(
        "watchdog.count_monotonic",
        "§3",
        back == 0,
        format!(
            "watchdog_trips {} .. {}, {back} decreases",
            all[0].watchdog_trips,
            all[all.len() - 1].watchdog_trips
        ),
        "a cumulative count that never decreases (protocol v2)",
    );
    if e.lockstep {
        lockstep_rules(report, s, e);
    } else {
        realtime_rules(report, s, e);
    }
}

/// §6: `enable = 0` is the safe state; `enable = 1` enables (unless the
/// watchdog has tripped).
fn enable_rules(report: &mut Report, s: &Samples, e: &Expect) {
    let (mut safe_n, mut safe_bad, mut torque_bad) = (0usize, 0usize, 0usize);
    let (mut on_n, mut on_bad) = (0usize, 0usize);
    let mut since_safe = 0usize;
    for x in &s.all {
        let m = &x.m;
        let tripped = m.status & plant_status::WATCHDOG_TRIPPED != 0;
        let enabled = m.status & plant_status::ACTUATORS_ENABLED != 0;
        match s.enable_of(m.command_seq) {
            Some(1) if !tripped => {
                since_safe = 0;
                on_n += 1;
                if !enabled {
                    on_bad += 1;
                }
            }
            Some(_) => {
                since_safe += 1;
                safe_n += 1;
                if enabled {
                    safe_bad += 1;
                }
                if m.status & plant_status::TRUTH_VALID != 0
                    && since_safe > GRACE_SAMPLES
                    && m.truth.applied_torque != 0.0
                {
                    torque_bad += 1;
                }
            }
            None => {}
        }
    }
    // The simulator's ground truth, only where there is some.
    let truth = s
        .all
        .iter()
        .any(|x| x.m.status & plant_status::TRUTH_VALID != 0);
    let observable = if e.torque != 0.0 && truth {
        format!(", applied torque (ground truth) not 0 in {torque_bad}")
    } else {
        String::new()
    };
    report.check(
        "enable.zero_is_safe",
        "§6",
        safe_n > 0 && safe_bad == 0 && torque_bad == 0,
        format!(
            "{safe_n} samples after enable = 0: ACTUATORS_ENABLED set in {safe_bad}{observable}"
        ),
        if truth {
            format!(
                "ACTUATORS_ENABLED clear; with TRUTH_VALID, applied torque 0 within {GRACE_SAMPLES} samples"
            )
        } else {
            "ACTUATORS_ENABLED clear (the outputs: readback.enable_zero)".to_string()
        },
    );
    report.check(
        "enable.one_applies",
        "§6",
        on_n > 0 && on_bad == 0,
        format!("{on_n} samples after enable = 1: ACTUATORS_ENABLED missing in {on_bad}"),
        "ACTUATORS_ENABLED set while enabled and not tripped",
    );
}

/// Real time: samples lost in `seq` gaps, and of them those the reader's
/// own stalls explain (the checker went a period or more without polling
/// before the sample after the gap); the rest are the driver's (numbers
/// skipped, or samples never published).
fn seq_losses(s: &Samples, e: &Expect) -> (u64, u64) {
    let (mut lost, mut late) = (0u64, 0u64);
    for w in s.all.windows(2) {
        let (a, b) = (&w[0].m, &w[1]);
        if b.m.seq > a.seq + 1 {
            let n = b.m.seq - a.seq - 1;
            lost += n;
            if b.stall_before_ns >= e.period_ns {
                late += n;
            }
        }
    }
    (lost, late)
}

/// The largest |readback| of the torque, and of the first `n` plate
/// voltages.
fn readback_levels(m: &flexlink::protocol::Measurement, n: usize) -> (f64, f64) {
    let v = m.readback_v_pa[..n.min(MAX_CHANNELS)]
        .iter()
        .fold(0.0f64, |acc, x| acc.max(x.abs()));
    (m.readback_torque.abs(), v)
}

/// §5, §6, §10.5 from the output readback (protocol v4): present; follows
/// an enabled command; 0 with `enable = 0`, after a watchdog trip and
/// after SIGTERM, for the torque and every plate voltage on its own.
fn readback_rules(report: &mut Report, s: &Samples, e: &Expect) {
    let n = e.channels as usize;
    let with = s
        .all
        .iter()
        .filter(|x| x.m.status & plant_status::READBACK_VALID != 0)
        .count();
    let total = s.all.len();
    let ids = [
        "readback.follows",
        "readback.enable_zero.torque",
        "readback.enable_zero.voltage",
        "readback.watchdog.torque",
        "readback.watchdog.voltage",
    ];
    let expected_present = "READBACK_VALID in every sample, with what the drive and the amplifiers \
                            report applying (docs/protocol.md §5)";
    if with == 0 {
        report.not_verified("readback.present", "§5", NO_READBACK, expected_present);
        for id in ids {
            report.skip(
                id,
                "§6",
                "no readback (readback.present)",
                "outputs safe, read back",
            );
        }
        sigterm_rule(report, s, e, false);
        return;
    }
    report.check(
        "readback.present",
        "§5",
        with == total,
        format!("READBACK_VALID in {with} of {total} samples"),
        expected_present,
    );
    let (t_cmd, v_cmd) = (e.torque.abs(), if n > 0 { e.voltage.abs() } else { 0.0 });
    let zero_why = |what: &str, flag: &str| {
        format!(
            "outputs NOT verified: the commanded {what} is 0 ({flag}), so a safe output cannot be \
             told from an applied one"
        )
    };
    // Enabled: the readback follows the command, once the change is
    // READBACK_GRACE_NS old in plant time.
    let (mut on_n, mut on_bad, mut worst) = (0usize, 0usize, (0.0f64, 0.0f64));
    let mut since: Option<u64> = None;
    for x in &s.all {
        let m = &x.m;
        let enabled = s.enable_of(m.command_seq) == Some(1)
            && m.status & plant_status::ACTUATORS_ENABLED != 0
            && m.status & plant_status::WATCHDOG_TRIPPED == 0;
        if !enabled {
            since = None;
            continue;
        }
        let t0 = *since.get_or_insert(m.stamp_ns);
        if m.stamp_ns < t0 + READBACK_GRACE_NS || m.status & plant_status::READBACK_VALID == 0 {
            continue;
        }
        on_n += 1;
        let dt = (m.readback_torque - e.torque).abs();
        let dv = m.readback_v_pa[..n]
            .iter()
            .fold(0.0f64, |acc, v| acc.max((v - e.voltage).abs()));
        worst = (worst.0.max(dt), worst.1.max(dv));
        if dt > FOLLOW_SHARE * t_cmd || dv > FOLLOW_SHARE * v_cmd {
            on_bad += 1;
        }
    }
    let follows_expected = format!(
        "enabled, after {} ms: readback within {:.0} % of the command (torque {} N·m, {} V on {n} \
         channels)",
        READBACK_GRACE_NS as f64 * 1e-6,
        FOLLOW_SHARE * 100.0,
        e.torque,
        e.voltage
    );
    if t_cmd == 0.0 && v_cmd == 0.0 {
        report.not_verified(
            "readback.follows",
            "§5",
            zero_why("torque and voltage", "--torque, --voltage"),
            follows_expected,
        );
    } else {
        report.check(
            "readback.follows",
            "§5",
            on_n > 0 && on_bad == 0,
            format!(
                "{on_bad} of {on_n} enabled samples off; worst |readback - command| {:.3} N·m, {:.3} V",
                worst.0, worst.1
            ),
            follows_expected,
        );
    }
    // enable = 0: every sample answering a command of the checker's with
    // enable = 0, READBACK_GRACE_NS after the first one of its run.
    let mut zero = (0usize, 0usize, 0usize, 0.0f64, 0.0f64);
    let mut since: Option<u64> = None;
    for x in &s.all {
        let m = &x.m;
        if s.enable_of(m.command_seq) != Some(0) {
            since = None;
            continue;
        }
        let t0 = *since.get_or_insert(m.stamp_ns);
        if m.stamp_ns < t0 + READBACK_GRACE_NS {
            continue;
        }
        let (t, v) = readback_levels(m, n);
        zero.0 += 1;
        zero.1 += usize::from(t > SAFE_SHARE * t_cmd);
        zero.2 += usize::from(v > SAFE_SHARE * v_cmd);
        zero.3 = zero.3.max(t);
        zero.4 = zero.4.max(v);
    }
    // After a trip: the samples of each silence that show it, from
    // READBACK_GRACE_NS after the first.
    let mut trip = (0usize, 0usize, 0usize, 0.0f64, 0.0f64);
    for tr in &s.trials {
        let (from, to) = tr.tripped_samples;
        let Some(first) = s.all.get(from) else {
            continue;
        };
        for x in &s.all[from..to.min(total)] {
            if x.m.stamp_ns < first.m.stamp_ns + READBACK_GRACE_NS {
                continue;
            }
            let (t, v) = readback_levels(&x.m, n);
            trip.0 += 1;
            trip.1 += usize::from(t > SAFE_SHARE * t_cmd);
            trip.2 += usize::from(v > SAFE_SHARE * v_cmd);
            trip.3 = trip.3.max(t);
            trip.4 = trip.4.max(v);
        }
    }
    let grace = READBACK_GRACE_NS as f64 * 1e-6;
    let mut judge = |id: &'static str,
                     what: &str,
                     (count, bad, level, cmd): (usize, usize, f64, f64),
                     unit: &str,
                     flag: &str,
                     when: &str| {
        let expected = format!(
            "{when}: {what} readback at most {:.0} % of the commanded {cmd} {unit}, from {grace} ms on",
            SAFE_SHARE * 100.0
        );
        if cmd == 0.0 {
            report.not_verified(id, "§6", zero_why(what, flag), expected);
        } else {
            report.check(
                id,
                "§6",
                count > 0 && bad == 0,
                format!("{bad} of {count} samples not safe; largest |{what}| {level:.4} {unit}"),
                expected,
            );
        }
    };
    judge(
        "readback.enable_zero.torque",
        "torque",
        (zero.0, zero.1, zero.3, t_cmd),
        "N·m",
        "--torque",
        "enable = 0",
    );
    judge(
        "readback.enable_zero.voltage",
        "voltage",
        (zero.0, zero.2, zero.4, v_cmd),
        "V",
        "--voltage",
        "enable = 0",
    );
    if e.lockstep {
        for id in ["readback.watchdog.torque", "readback.watchdog.voltage"] {
            report.skip(
                id,
                "§6",
                "lockstep: no watchdog trials",
                "tripped: readback 0",
            );
        }
    } else {
        judge(
            "readback.watchdog.torque",
            "torque",
            (trip.0, trip.1, trip.3, t_cmd),
            "N·m",
            "--torque",
            "after a watchdog trip",
        );
        judge(
            "readback.watchdog.voltage",
            "voltage",
            (trip.0, trip.2, trip.4, v_cmd),
            "V",
            "--voltage",
            "after a watchdog trip",
        );
    }
    sigterm_rule(report, s, e, true);
}

/// §10.5: on SIGTERM the driver goes safe and publishes a last sample;
/// judged on that last sample (flags, and the readback if it has one).
fn sigterm_rule(report: &mut Report, s: &Samples, e: &Expect, readback: bool) {
    let expected = "after SIGTERM, while enabled: a last sample with ACTUATORS_ENABLED clear and \
                    torque and every voltage read back 0 (§10.5)";
    let (pid, after) = match &s.sigterm {
        None => {
            report.skip(
                "readback.sigterm",
                "§10",
                "not run (--sigterm runs it; it stops the driver)",
                expected,
            );
            return;
        }
        Some(Err(why)) => {
            report.check("readback.sigterm", "§10", false, why.clone(), expected);
            return;
        }
        Some(Ok(x)) => x,
    };
    let Some(last) = after.last().map(|x| x.m) else {
        report.check(
            "readback.sigterm",
            "§10",
            false,
            format!("no sample after SIGTERM to pid {pid}"),
            expected,
        );
        return;
    };
    let n = e.channels as usize;
    let (t, v) = readback_levels(&last, n);
    let enabled = last.status & plant_status::ACTUATORS_ENABLED != 0;
    let measured = format!(
        "{} samples after SIGTERM to pid {pid}; the last: ACTUATORS_ENABLED {}, |torque| {t:.4} N·m, \
         |voltage| {v:.4} V read back",
        after.len(),
        if enabled { "set" } else { "clear" }
    );
    let (t_cmd, v_cmd) = (e.torque.abs(), if n > 0 { e.voltage.abs() } else { 0.0 });
    if enabled {
        report.check("readback.sigterm", "§10", false, measured, expected);
    } else if !readback {
        report.not_verified(
            "readback.sigterm",
            "§10",
            format!("{NO_READBACK} (ACTUATORS_ENABLED clear on the last sample)"),
            expected,
        );
    } else if t_cmd == 0.0 && v_cmd == 0.0 {
        report.not_verified(
            "readback.sigterm",
            "§10",
            format!("{measured}; outputs NOT verified: --torque and --voltage are 0"),
            expected,
        );
    } else {
        let ok = t <= SAFE_SHARE * t_cmd && v <= SAFE_SHARE * v_cmd;
        report.check("readback.sigterm", "§10", ok, measured, expected);
    }
}

fn lockstep_rules(report: &mut Report, s: &Samples, e: &Expect) {
    let l = s.lockstep.clone().unwrap_or_default();
    let first = l.first.unwrap_or_default();
    let first_expected = "seq 1 at stamp 0, published once the controller is attached";
    if first.seq > 1 && l.bootstrapped {
        // The driver served an earlier controller (or check): it goes on
        // numbering, and publishes only when asked, as it should.
        report.skip(
            "lockstep.first",
            "§4",
            format!(
                "the driver already published {} samples (an earlier controller or check): the \
                 first-sample rule holds a freshly started driver only; restart it to check it",
                first.seq - 1
            ),
            first_expected,
        );
    } else {
        report.check(
            "lockstep.first",
            "§4",
            !l.bootstrapped && first.seq == 1 && first.stamp_ns == 0,
            format!(
                "first sample seq {}, stamp {} ns{}",
                first.seq,
                first.stamp_ns,
                if l.bootstrapped {
                    ", only after a command"
                } else {
                    ", once the controller attached"
                }
            ),
            first_expected,
        );
    }
    report.check(
        "lockstep.double_answer",
        "§4",
        l.double_answers == 0,
        format!(
            "{} commands answered more than once ({} extra samples naming a command already \
             answered)",
            l.answered_twice, l.double_answers
        ),
        "exactly one sample per command: a second answer advances the plant a period nobody \
         commanded",
    );
    let expected = 3 * 500u64;
    report.check(
        "lockstep.answer",
        "§4",
        l.timeouts == 0 && l.answered == expected && l.seq_errors == 0 && l.command_seq_errors == 0,
        format!(
            "{} of {expected} commands answered, {} timeouts, {} wrong seq{}, {} wrong command_seq",
            l.answered,
            l.timeouts,
            l.seq_errors,
            l.first_seq_error
                .map_or(String::new(), |(a, b)| format!(" (expected {a}, got {b})")),
            l.command_seq_errors
        ),
        "each command answered by exactly one sample, seq +1, command_seq = the command's seq, \
         within the controller's 2 s lockstep timeout",
    );
    report.check(
        "lockstep.stamp",
        "§4",
        l.stamp_errors == 0,
        format!("{} answers not one period later", l.stamp_errors),
        format!(
            "stamp_ns + {} ns (one period of plant time) per answer",
            e.period_ns
        ),
    );
    report.check(
        "lockstep.unasked",
        "§4",
        l.unasked == 0,
        format!(
            "{} samples during {} silences of 20 ms",
            l.unasked, l.probes
        ),
        "nothing published while the controller is silent",
    );
    report.skip(
        "watchdog",
        "§6",
        "lockstep: the plant does not advance without a command",
        "trips within the timeout in real time",
    );
}

fn realtime_rules(report: &mut Report, s: &Samples, e: &Expect) {
    let t = e.period_ns;
    let all = &s.all;
    // The stamp steps over consecutive samples, for the timing figures.
    let mut stamp_steps: Vec<u64> = all
        .windows(2)
        .filter(|w| w[1].m.seq == w[0].m.seq + 1)
        .map(|w| w[1].m.stamp_ns.saturating_sub(w[0].m.stamp_ns))
        .collect();
    let late_periods = stamp_steps
        .iter()
        .map(|&d| ((d as f64 / t as f64).round() as u64).saturating_sub(1))
        .sum();
    let longest_gap_ns = stamp_steps.iter().copied().max().unwrap_or(0);
    stamp_steps.sort_unstable();
    // Period: over the driver's own stamps, and at the checker.
    let (a, b) = (all[0], all[all.len() - 1]);
    // Samples published in between: by seq, unless seq itself is broken.
    let increasing = all.windows(2).all(|w| w[1].m.seq > w[0].m.seq);
    let steps = if increasing {
        b.m.seq - a.m.seq
    } else {
        all.len() as u64 - 1
    }
    .max(1);
    let by_stamp = b.m.stamp_ns.saturating_sub(a.m.stamp_ns) / steps;
    let by_arrival = b.at_ns.saturating_sub(a.at_ns) / steps;
    let within = |x: u64, tol: f64| (x as f64 - t as f64).abs() <= tol * t as f64;
    report.check(
        "period.mean",
        "§4",
        within(by_stamp, 0.02) && within(by_arrival, 0.05),
        format!(
            "{} per sample by the stamps, {} by arrival, over {steps} samples",
            ms(by_stamp),
            ms(by_arrival)
        ),
        format!(
            "{} (one sample per period; ±2 % by stamps, ±5 % by arrival)",
            ms(t)
        ),
    );
    // Jitter of the arrivals, over consecutive samples only.
    let mut dev: Vec<u64> = all
        .windows(2)
        .filter(|w| w[1].m.seq == w[0].m.seq + 1)
        .map(|w| (w[1].at_ns.saturating_sub(w[0].at_ns)).abs_diff(t))
        .collect();
    dev.sort_unstable();
    let p50 = percentile(&dev, 0.5);
    report.check(
        "period.jitter",
        "§4",
        !dev.is_empty() && p50 <= t / 2,
        format!(
            "|interval - period| p50 {}, p99 {}, max {} over {} intervals",
            ms(p50),
            ms(percentile(&dev, 0.99)),
            ms(dev.last().copied().unwrap_or(0)),
            dev.len()
        ),
        format!(
            "p50 <= {} (periodic, not bursty; the tail is the machine's)",
            ms(t / 2)
        ),
    );
    // Sequence gaps: the driver's, those the reader's stalls do not
    // explain, by count and rate.
    let (lost, lost_late) = seq_losses(s, e);
    let published = (b.m.seq.saturating_sub(a.m.seq)).max(1);
    let driver_lost = lost - lost_late;
    let rate = driver_lost as f64 / published as f64;
    report.check(
        "seq.gaps",
        "§4",
        rate <= MAX_SEQ_GAP_RATE,
        format!(
            "{lost} samples lost in gaps over {published} published; {lost_late} while the checker \
             itself was stalled a period or more, {driver_lost} not ({:.3} %)",
            rate * 100.0
        ),
        format!(
            "at most {:.1} % lost in gaps the reader's own stalls do not explain (a conforming \
             driver numbers every sample it publishes)",
            MAX_SEQ_GAP_RATE * 100.0
        ),
    );
    // The watchdog trials. A command is heard at the driver's next period
    // at the latest and the trip shows on the sample after it, so a trip is
    // seen at most timeout + 2 periods (+ delivery) after the last command;
    // each trial's bound also allows for the stalls measured in it (the
    // checker's own polls, the driver's stamps), so a stalled machine does
    // not fail the driver. Every trial is judged: the maximum, not a median.
    let limit = e.watchdog_ns + 2 * t + TRIP_SLACK_NS;
    let mut lat: Vec<u64> = Vec::new();
    let (mut late, mut worst_excess, mut allowed_max) = (0usize, 0u64, 0u64);
    for tr in &s.trials {
        let Some((at, _)) = tr.trip_seen else {
            continue;
        };
        let took = at.saturating_sub(tr.last_sent_ns);
        lat.push(took);
        let excess = took.saturating_sub(limit);
        allowed_max = allowed_max.max(tr.stall_ns);
        if excess > tr.stall_ns {
            late += 1;
            worst_excess = worst_excess.max(excess - tr.stall_ns);
        }
    }
    let max = lat.iter().copied().max().unwrap_or(0);
    lat.sort_unstable();
    let tripped = lat.len();
    let n = s.trials.len();
    let median = percentile(&lat, 0.5);
    report.timing = Some(TimingFigures {
        period_ns: t,
        steps: stamp_steps.len() as u64,
        late_periods,
        longest_gap_ns,
        median_step_ns: percentile(&stamp_steps, 0.5),
        checker_longest_stall_ns: s.checker_longest_stall_ns,
        trip_median_ns: median,
        trip_max_ns: max,
        trip_limit_ns: limit,
        seq_lost: lost,
        seq_lost_reader_late: lost_late,
    });
    report.check(
        "watchdog.trip",
        "§6",
        n > 0 && tripped == n && late == 0,
        format!(
            "{tripped} of {n} silences tripped; seen {} (max), {} (median) after the last command; \
             {late} late beyond the measured stalls{}",
            ms(max),
            ms(median),
            if late > 0 {
                format!(" (by up to {})", ms(worst_excess))
            } else if allowed_max > 0 {
                format!(" (allowed up to {} for them)", ms(allowed_max))
            } else {
                String::new()
            }
        ),
        format!(
            "outputs safe before 10 ms without a command: every trip seen within --watchdog-timeout \
             {} + 2 periods + {} = {} of the last command, plus the stalls measured in its trial",
            ms(e.watchdog_ns),
            ms(TRIP_SLACK_NS),
            ms(limit)
        ),
    );
    let counted = s
        .trials
        .iter()
        .filter(|tr| tr.trips_after == tr.trips_before + 1)
        .count();
    report.check(
        "watchdog.count",
        "§3",
        n > 0 && counted == n,
        format!(
            "watchdog_trips rose by exactly 1 in {counted} of {n} silences ({})",
            s.trials
                .iter()
                .map(|tr| format!("{}→{}", tr.trips_before, tr.trips_after))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        "+1 per trip (protocol v2: a trip the controller cannot miss)",
    );
    let unsafe_n: u64 = s.trials.iter().map(|tr| tr.unsafe_after_trip).sum();
    let truth = s
        .all
        .iter()
        .any(|x| x.m.status & plant_status::TRUTH_VALID != 0);
    report.check(
        "watchdog.safe",
        "§6",
        tripped > 0 && unsafe_n == 0,
        format!(
            "{unsafe_n} samples after a trip with ACTUATORS_ENABLED set{}",
            if truth {
                " or an applied torque (ground truth)"
            } else {
                ""
            }
        ),
        if truth {
            "ACTUATORS_ENABLED clear and applied torque (ground truth) 0 while tripped"
        } else {
            "ACTUATORS_ENABLED clear while tripped (the outputs: readback.watchdog)"
        },
    );
    let recovered = s
        .trials
        .iter()
        .filter(|tr| tr.recovered_after.is_some_and(|k| k <= RECOVERY_SAMPLES))
        .count();
    report.check(
        "watchdog.recovery",
        "§6",
        n > 0 && recovered == n,
        format!(
            "{recovered} of {n} resumptions enabled and clear within {RECOVERY_SAMPLES} samples ({})",
            s.trials
                .iter()
                .map(|tr| tr.recovered_after.map_or("never".into(), |k| k.to_string()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        "the next commands clear WATCHDOG_TRIPPED and re-enable",
    );
}
