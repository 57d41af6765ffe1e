//! The checker as the controller: it attaches to the driver the way
//! `flexlinkd` does (measurement subscriber first, then the one command
//! publisher), commands `enable = 0`, then `enable = 1`, then `enable = 0`
//! again, and in real time runs the watchdog trials. Every sample is kept
//! with its arrival time for [`super::rules`].

use std::time::{Duration, Instant};

use flexlink::io::ipc::IpcOptions;
use flexlink::io::ipc::ports::ControllerPorts;
use flexlink::protocol::clock::now_ns;
use flexlink::protocol::service::IoError;
use flexlink::protocol::{
    Command, LOCKSTEP_TIMEOUT_NS, MAX_CHANNELS, Measurement, mode, plant_status,
};

use super::{Expect, Report};

/// One sample as the checker received it.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// The sample.
    pub m: Measurement,
    /// `CLOCK_MONOTONIC` at arrival [ns].
    pub at_ns: u64,
    /// The longest the checker went between two of its own polls since the
    /// sample before [ns]: a reader stalled for a period or more can have
    /// lost samples (newest wins, a buffer of 2), one that polled at least
    /// once a period cannot.
    pub stall_before_ns: u64,
}

/// One real-time watchdog trial: commands stopped, then resumed.
#[derive(Debug, Clone, Default)]
pub struct Trial {
    /// When the last command before the silence was sent [ns].
    pub last_sent_ns: u64,
    /// The trip count before the silence.
    pub trips_before: u64,
    /// The first sample that showed the trip (flag or count): its arrival
    /// [ns] and `stamp_ns`.
    pub trip_seen: Option<(u64, u64)>,
    /// The trip count at the end of the silence.
    pub trips_after: u64,
    /// Samples during the silence, after the trip, that were not safe
    /// (`ACTUATORS_ENABLED` set, or a non-zero applied torque in the
    /// ground truth).
    pub unsafe_after_trip: u64,
    /// The range of `all` indices of the samples of the silence that show
    /// the trip (for the readback rules).
    pub tripped_samples: (usize, usize),
    /// The stalls that can have delayed seeing the trip [ns]: the longest
    /// stamp step beyond one period of the driver's samples up to it, or
    /// the checker's own longest gap between polls right before it
    /// received the sample that showed it, whichever is longer.
    pub stall_ns: u64,
    /// Samples from the resumption until one is enabled and clear again.
    pub recovered_after: Option<u64>,
}

/// What happened in lockstep, beside the samples.
#[derive(Debug, Clone, Default)]
pub struct Lockstep {
    /// The first sample received after attaching.
    pub first: Option<Measurement>,
    /// Whether a command was needed to get it (no sample came unasked).
    pub bootstrapped: bool,
    /// Commands sent and answered.
    pub answered: u64,
    /// Answers whose `seq` was not the previous + 1 (first one kept).
    pub seq_errors: u64,
    /// The first such (expected, got).
    pub first_seq_error: Option<(u64, u64)>,
    /// Answers whose `command_seq` was not the command's `seq`.
    pub command_seq_errors: u64,
    /// Samples beyond the one answer to a command: a second (third…)
    /// sample naming a command already answered.
    pub double_answers: u64,
    /// Commands answered more than once.
    pub answered_twice: u64,
    /// Answers whose stamp was not the previous + one period.
    pub stamp_errors: u64,
    /// Samples that came while the checker was silent on purpose.
    pub unasked: u64,
    /// Silence probes run.
    pub probes: u64,
    /// Commands left unanswered for the controller's lockstep timeout.
    pub timeouts: u64,
}

/// Everything the session recorded.
#[derive(Debug, Clone, Default)]
pub struct Samples {
    /// Every sample, in arrival order.
    pub all: Vec<Sample>,
    /// `enable` of every command sent; command `seq` base + k is index
    /// k − 1.
    pub enables: Vec<u32>,
    /// The `seq` before the checker's first command: the `command_seq` the
    /// driver showed when the checker attached in real time (a driver that
    /// served an earlier controller or check), so that the numbering goes
    /// on from there; 0 otherwise.
    pub base: u64,
    /// With `--sigterm`: the samples after the driver was sent SIGTERM,
    /// and its pid; `Err` says why the trial could not run.
    pub sigterm: Option<Result<(u32, Vec<Sample>), String>>,
    /// Lockstep findings (lockstep only).
    pub lockstep: Option<Lockstep>,
    /// Watchdog trials (real time only).
    pub trials: Vec<Trial>,
    /// The longest the checker itself went between two polls for a sample
    /// [ns]: how long this process was stalled (descheduled, or the machine
    /// paused), measured on its own clock. Not a verdict: it says how far
    /// the machine, rather than the driver, can explain a timing clause.
    pub checker_longest_stall_ns: u64,
}

impl Samples {
    /// `enable` of the checker's command `seq` (None for 0, one before the
    /// checker's first, or unknown).
    pub fn enable_of(&self, seq: u64) -> Option<u32> {
        let i = usize::try_from(seq.checked_sub(self.base)?)
            .ok()?
            .checked_sub(1)?;
        self.enables.get(i).copied()
    }
}

/// The stand-in controller's port and command numbering.
struct Controller {
    ports: ControllerPorts,
    next_seq: u64,
    expect: Expect,
    /// See [`Samples::checker_longest_stall_ns`].
    longest_stall_ns: u64,
    /// The checker's last poll [ns], across calls of [`Self::wait`].
    last_poll_ns: u64,
    /// The longest gap between two polls since the last sample [ns].
    stall_since_sample_ns: u64,
}

impl Controller {
    fn send(&mut self, s: &mut Samples, answers: Option<&Measurement>, enable: bool) {
        // The same torque and voltages whatever `enable` says: with
        // `enable = 0` a driver must apply zero "whatever the other fields
        // say" (§6).
        let e = &self.expect;
        let mut v_pa = [0.0; MAX_CHANNELS];
        for v in v_pa.iter_mut().take(e.channels as usize) {
            *v = e.voltage;
        }
        let cmd = Command {
            seq: self.next_seq,
            stamp_ns: match answers {
                Some(m) if e.lockstep => m.stamp_ns,
                _ => now_ns(),
            },
            measurement_seq: answers.map_or(0, |m| m.seq),
            torque: e.torque,
            v_pa,
            channels: e.channels,
            enable: u32::from(enable),
            mode: if enable { mode::APPROACH } else { mode::IDLE },
            faults: 0,
        };
        self.next_seq += 1;
        s.enables.push(cmd.enable);
        // A failed send shows as an unanswered command.
        let _ = self.ports.send_command(&cmd);
    }

    /// Notes a poll at `now` [ns]: the gap since the one before.
    fn polled(&mut self, now: u64) {
        let gap = now.saturating_sub(self.last_poll_ns);
        if self.last_poll_ns != 0 {
            self.longest_stall_ns = self.longest_stall_ns.max(gap);
            self.stall_since_sample_ns = self.stall_since_sample_ns.max(gap);
        }
        self.last_poll_ns = now;
    }

    /// Polls for the next sample until `deadline`, and notes the longest
    /// gap between two of its own polls (the time between two calls
    /// included: a stall while sending counts too).
    fn wait(&mut self, deadline: Instant) -> Option<Sample> {
        let mut spins = 0u32;
        loop {
            let read = self.ports.read_next_measurement();
            let now = now_ns();
            self.polled(now);
            if let Ok(Some(m)) = read {
                let stall_before_ns = core::mem::take(&mut self.stall_since_sample_ns);
                return Some(Sample {
                    m,
                    at_ns: now,
                    stall_before_ns,
                });
            }
            if Instant::now() >= deadline {
                return None;
            }
            // Spin briefly (a sample is due within a period), then nap, so
            // that on a small machine the driver gets the CPU it needs.
            spins = spins.saturating_add(1);
            if spins < 2_000 {
                core::hint::spin_loop();
            } else {
                std::thread::sleep(Duration::from_micros(20));
            }
        }
    }
}

/// Attaches and runs the session; `None` if the checker cannot attach.
/// With `sigterm` (the driver's pid, or why it is unknown) the session
/// ends by sending the driver SIGTERM while it is enabled.
pub fn run(
    report: &mut Report,
    opts: &IpcOptions,
    expect: &Expect,
    sigterm: Option<Result<u32, String>>,
) -> Option<Samples> {
    let ports = match ControllerPorts::open_named(opts, "flexlink-check-driver") {
        Ok(p) => p,
        Err(e) => {
            let why = match e {
                IoError::AlreadyRunning { .. } => {
                    format!("{e} (a controller is attached; stop flexlinkd on this prefix first)")
                }
                e => e.to_string(),
            };
            report.check(
                "attach",
                "§1",
                false,
                why,
                "the checker attaches as the controller would",
            );
            return None;
        }
    };
    let mut c = Controller {
        ports,
        next_seq: 1,
        expect: expect.clone(),
        longest_stall_ns: 0,
        last_poll_ns: 0,
        stall_since_sample_ns: 0,
    };
    let mut s = Samples::default();
    if expect.lockstep {
        lockstep(&mut c, &mut s);
    } else {
        realtime(&mut c, &mut s);
    }
    match sigterm {
        Some(Ok(pid)) if !s.all.is_empty() => {
            s.sigterm = Some(terminate(&mut c, &mut s, pid).map(|after| (pid, after)));
        }
        Some(Ok(_)) => s.sigterm = Some(Err("no session with the driver".into())),
        Some(Err(why)) => s.sigterm = Some(Err(why)),
        None => {}
    }
    // Leave the driver safe.
    let last = s.all.last().map(|x| x.m);
    c.send(&mut s, last.as_ref(), false);
    if expect.lockstep {
        let _ = c.wait(Instant::now() + Duration::from_millis(200));
    }
    s.checker_longest_stall_ns = c.longest_stall_ns;
    Some(s)
}

/// How long the driver is enabled before the SIGTERM.
const BEFORE_SIGTERM: Duration = Duration::from_millis(200);
/// How long the checker waits for the driver's last sample and its exit.
const AFTER_SIGTERM: Duration = Duration::from_secs(2);

/// The SIGTERM trial (§10.5): enabled commands for a while, SIGTERM to
/// `pid`, and every sample until the driver is gone (or
/// [`AFTER_SIGTERM`]); the commands go on, enabled, so that only the
/// signal can make the outputs safe.
fn terminate(c: &mut Controller, s: &mut Samples, pid: u32) -> Result<Vec<Sample>, String> {
    let pid_t = libc::pid_t::try_from(pid).map_err(|_| format!("pid {pid} out of range"))?;
    let mut last = s.all.last().map(|x| x.m).unwrap_or_default();
    let until = Instant::now() + BEFORE_SIGTERM;
    c.send(s, Some(&last), true);
    while Instant::now() < until {
        let Some(x) = c.wait(until) else { break };
        s.all.push(x);
        last = x.m;
        c.send(s, Some(&last), true);
    }
    // SAFETY: kill(2) with a pid read from the driver's own iceoryx2 node
    // and a valid signal number; it touches no memory of this process.
    if unsafe { libc::kill(pid_t, libc::SIGTERM) } != 0 {
        return Err(format!(
            "kill({pid}, SIGTERM) failed: {}",
            std::io::Error::last_os_error()
        ));
    }
    let mut after = Vec::new();
    let deadline = Instant::now() + AFTER_SIGTERM;
    let mut gone_at: Option<Instant> = None;
    while Instant::now() < deadline {
        if let Some(x) = c.wait(Instant::now() + Duration::from_millis(5)) {
            last = x.m;
            after.push(x);
        }
        // Lockstep: each command is answered, the last sample included.
        c.send(s, Some(&last), true);
        // SAFETY: signal 0 only asks whether the process still exists.
        let alive = unsafe { libc::kill(pid_t, 0) } == 0;
        if !alive {
            // A sample sent just before the exit may still be in flight.
            let at = *gone_at.get_or_insert_with(Instant::now);
            if at.elapsed() > Duration::from_millis(50) {
                break;
            }
        }
    }
    Ok(after)
}

/// Lockstep cycles per phase (`enable` 0, 1, 0).
const LOCKSTEP_PHASE: u64 = 500;
/// Every this many cycles the checker stays silent for [`PROBE`].
const PROBE_EVERY: u64 = 250;
/// How long a silence probe waits for an unasked sample.
const PROBE: Duration = Duration::from_millis(20);
/// How long the checker waits for a second answer to a lockstep command
/// before a silence probe.
const EXTRA_ANSWER_WAIT: Duration = Duration::from_millis(2);
/// The most extra answers to one command the checker takes before it
/// gives up on the command (a driver that publishes without end).
const MAX_EXTRA_ANSWERS: u64 = 8;

fn lockstep(c: &mut Controller, s: &mut Samples) {
    let timeout = Duration::from_nanos(LOCKSTEP_TIMEOUT_NS);
    let mut l = Lockstep::default();
    // The driver publishes its first sample once a controller is attached.
    let mut first = c.wait(Instant::now() + timeout);
    if first.is_none() {
        // None came unasked: a command gets one (as flexlinkd's timeout does).
        l.bootstrapped = true;
        c.send(s, None, false);
        first = c.wait(Instant::now() + timeout);
    }
    let Some(first) = first else {
        s.lockstep = Some(l);
        return;
    };
    l.first = Some(first.m);
    s.all.push(first);
    let mut last = first.m;
    // The command the last sample answered (its `command_seq`).
    let mut answered = last.command_seq;
    // The last command counted in `answered_twice`.
    let mut twice_for = 0u64;
    'cycles: for k in 0..3 * LOCKSTEP_PHASE {
        if k % PROBE_EVERY == PROBE_EVERY / 2 {
            l.probes += 1;
            // A second answer to the last command comes within
            // microseconds: take it as such first…
            let settle = Instant::now() + EXTRA_ANSWER_WAIT;
            while let Some(x) = c.wait(settle) {
                if x.m.command_seq == answered && answered != 0 {
                    l.double_answers += 1;
                    if twice_for != answered {
                        twice_for = answered;
                        l.answered_twice += 1;
                    }
                } else {
                    l.unasked += 1;
                }
                last = x.m;
                s.all.push(x);
            }
            // …then anything during the silence is unasked.
            std::thread::sleep(PROBE);
            while let Ok(Some(m)) = c.ports.read_next_measurement() {
                l.unasked += 1;
                s.all.push(Sample {
                    m,
                    at_ns: now_ns(),
                    stall_before_ns: 0,
                });
                last = m;
            }
        }
        let enable = (LOCKSTEP_PHASE..2 * LOCKSTEP_PHASE).contains(&k);
        let seq = c.next_seq;
        c.send(s, Some(&last), enable);
        let deadline = Instant::now() + timeout;
        let mut extra = 0u64;
        let answer = loop {
            let Some(x) = c.wait(deadline) else {
                l.timeouts += 1;
                break 'cycles;
            };
            // A second sample for the command answered before: a double
            // answer, not the answer to this one.
            if x.m.command_seq == answered && answered != 0 && x.m.command_seq != seq {
                l.double_answers += 1;
                if twice_for != answered {
                    twice_for = answered;
                    l.answered_twice += 1;
                }
                extra += 1;
                s.all.push(x);
                last = x.m;
                if extra > MAX_EXTRA_ANSWERS {
                    l.timeouts += 1;
                    break 'cycles;
                }
                continue;
            }
            break x;
        };
        l.answered += 1;
        let m = answer.m;
        if m.seq != last.seq.wrapping_add(1) {
            l.seq_errors += 1;
            l.first_seq_error
                .get_or_insert((last.seq.wrapping_add(1), m.seq));
        }
        if m.command_seq != seq {
            l.command_seq_errors += 1;
        }
        if m.stamp_ns != last.stamp_ns.wrapping_add(c.expect.period_ns) {
            l.stamp_errors += 1;
        }
        s.all.push(answer);
        last = m;
        answered = m.command_seq;
    }
    // An extra answer to the last command comes within microseconds.
    let settle = Instant::now() + Duration::from_millis(20);
    while let Some(x) = c.wait(settle) {
        if x.m.command_seq == answered && answered != 0 {
            l.double_answers += 1;
            if twice_for != answered {
                twice_for = answered;
                l.answered_twice += 1;
            }
        } else {
            l.unasked += 1;
        }
        s.all.push(x);
    }
    s.lockstep = Some(l);
}

/// Real-time phases: `enable` 0, 1, 0 [s from the first sample].
const RT_PHASES: [(f64, bool); 3] = [(0.3, false), (1.0, true), (1.3, false)];
/// Enabled time before and after each watchdog silence [s].
const TRIAL_ENABLED: f64 = 0.2;
/// The longest silence the checker waits for a trip [s].
const TRIAL_GIVE_UP: f64 = 0.25;
/// How long the silence goes on after the trip [s].
const AFTER_TRIP: f64 = 0.02;

fn realtime(c: &mut Controller, s: &mut Samples) {
    let Some(first) = c.wait(Instant::now() + Duration::from_secs(2)) else {
        return;
    };
    // A driver that served an earlier controller (or check) names that
    // controller's last command: the checker's numbering goes on from it,
    // as one controller's would.
    s.base = first.m.command_seq;
    c.next_seq = s.base + 1;
    let start = Instant::now();
    s.all.push(first);
    let elapsed = |t: Instant| t.duration_since(start).as_secs_f64();
    // The enable phases: answer every sample, as a controller does.
    let mut last = first.m;
    let end = RT_PHASES[RT_PHASES.len() - 1].0;
    while elapsed(Instant::now()) < end {
        let Some(x) = c.wait(start + Duration::from_secs_f64(end)) else {
            break;
        };
        let t = elapsed(Instant::now());
        let enable = RT_PHASES
            .iter()
            .find(|(until, _)| t < *until)
            .is_some_and(|p| p.1);
        s.all.push(x);
        last = x.m;
        c.send(s, Some(&last), enable);
    }
    let period = c.expect.period_ns;
    for _ in 0..c.expect.trials {
        let mut trial = Trial::default();
        // Enabled, answering every sample.
        let until = Instant::now() + Duration::from_secs_f64(TRIAL_ENABLED);
        while let Some(x) = c.wait(until) {
            s.all.push(x);
            last = x.m;
            c.send(s, Some(&last), true);
        }
        trial.last_sent_ns = now_ns();
        trial.trips_before = last.watchdog_trips;
        // Silence until the trip shows, and a little longer.
        let give_up = Instant::now() + Duration::from_secs_f64(TRIAL_GIVE_UP);
        let mut stop_at = give_up;
        let mut prev_stamp = last.stamp_ns;
        let mut driver_late = 0u64;
        let from = s.all.len();
        let mut shown_from = None;
        while let Some(x) = c.wait(stop_at) {
            s.all.push(x);
            let m = x.m;
            if trial.trip_seen.is_none() {
                // The driver's own stalls up to the trip (its stamps).
                driver_late =
                    driver_late.max(m.stamp_ns.saturating_sub(prev_stamp).saturating_sub(period));
            }
            prev_stamp = m.stamp_ns;
            let shows = m.status & plant_status::WATCHDOG_TRIPPED != 0
                || m.watchdog_trips > trial.trips_before;
            if shows && trial.trip_seen.is_none() {
                // What delayed seeing the trip beyond the driver's duty:
                // its own stalls, and the checker's, right before it
                // received the sample that showed it.
                trial.stall_ns = driver_late.max(x.stall_before_ns);
                trial.trip_seen = Some((x.at_ns, m.stamp_ns));
                shown_from = Some(s.all.len() - 1);
                stop_at = Instant::now() + Duration::from_secs_f64(AFTER_TRIP);
            }
            if trial.trip_seen.is_some() {
                let truth_torque =
                    m.status & plant_status::TRUTH_VALID != 0 && m.truth.applied_torque != 0.0;
                if m.status & plant_status::ACTUATORS_ENABLED != 0 || truth_torque {
                    trial.unsafe_after_trip += 1;
                }
            }
            trial.trips_after = m.watchdog_trips;
            last = m;
        }
        trial.tripped_samples = (shown_from.unwrap_or(s.all.len()).max(from), s.all.len());
        // Resume.
        let until = Instant::now() + Duration::from_secs_f64(TRIAL_ENABLED);
        let mut n = 0u64;
        c.send(s, Some(&last), true);
        while let Some(x) = c.wait(until) {
            s.all.push(x);
            n += 1;
            let m = x.m;
            if trial.recovered_after.is_none()
                && m.status & plant_status::ACTUATORS_ENABLED != 0
                && m.status & plant_status::WATCHDOG_TRIPPED == 0
            {
                trial.recovered_after = Some(n);
            }
            last = m;
            c.send(s, Some(&last), true);
        }
        s.trials.push(trial);
    }
}
