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
    /// The bound `watchdog.trip` holds that median to [ns].
    pub trip_limit_ns: u64,
}

/// Samples after the first safe one during which the ground truth may
/// still show the last torque (a driver's own output latency).
const GRACE_SAMPLES: usize = 10;
/// Samples after a resumption within which the driver must be enabled
/// and clear again.
const RECOVERY_SAMPLES: u64 = 10;

/// The clause ids checked on the sample stream, for [`skip`].
const STREAM: [(&str, &str, &str); 12] = [
    ("seq.increment", "§4", "seq +1 per sample"),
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
    let cs_ahead = all.iter().filter(|m| m.command_seq > sent).count();
    report.check(
        "command_seq.reference",
        "§4",
        cs_back == 0 && cs_ahead == 0,
        format!("{cs_back} steps backwards, {cs_ahead} naming a command never sent ({sent} sent)"),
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
    let observable = if e.torque != 0.0 {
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
        format!(
            "ACTUATORS_ENABLED clear; with TRUTH_VALID, applied torque 0 within {GRACE_SAMPLES} samples"
        ),
    );
    report.check(
        "enable.one_applies",
        "§6",
        on_n > 0 && on_bad == 0,
        format!("{on_n} samples after enable = 1: ACTUATORS_ENABLED missing in {on_bad}"),
        "ACTUATORS_ENABLED set while enabled and not tripped",
    );
}

fn lockstep_rules(report: &mut Report, s: &Samples, e: &Expect) {
    let l = s.lockstep.clone().unwrap_or_default();
    let first = l.first.unwrap_or_default();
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
        "seq 1 at stamp 0, published once the controller is attached",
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
    // The watchdog trials.
    // A command waits up to one period to be read by a real-time driver,
    // and the trip shows on the sample after it: the timeout runs from the
    // arrival, so the checker allows two periods and 1 ms of delivery.
    let limit = e.watchdog_ns + 2 * t + 1_000_000;
    let mut lat: Vec<u64> = s
        .trials
        .iter()
        .filter_map(|tr| {
            tr.trip_seen
                .map(|(at, _)| at.saturating_sub(tr.last_sent_ns))
        })
        .collect();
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
        trip_limit_ns: limit,
    });
    report.check(
        "watchdog.trip",
        "§6",
        n > 0 && tripped == n && median <= limit,
        format!(
            "{tripped} of {n} silences tripped; seen {} (median), {} (max) after the last command",
            ms(median),
            ms(lat.last().copied().unwrap_or(0))
        ),
        format!(
            "trips {} after the last command arrives, shown on the next sample: median <= {} \
             (timeout + 2 periods + 1 ms)",
            ms(e.watchdog_ns),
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
    report.check(
        "watchdog.safe",
        "§6",
        tripped > 0 && unsafe_n == 0,
        format!("{unsafe_n} samples after a trip with outputs not safe"),
        "ACTUATORS_ENABLED clear (and applied torque 0) while tripped",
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
