//! The checker as the controller: it attaches to the driver the way
//! `flexlinkd` does (measurement subscriber first, then the one command
//! publisher), commands `enable = 0`, then `enable = 1`, then `enable = 0`
//! again, and in real time runs the watchdog trials. Every sample is kept
//! with its arrival time for [`super::rules`].

use std::time::{Duration, Instant};

use flexlink::io::ipc::IpcOptions;
use flexlink::io::ipc::ports::ControllerPorts;
use flexlink::protocol::service::IoError;
use flexlink::protocol::{
    Command, LOCKSTEP_TIMEOUT_NS, MAX_CHANNELS, Measurement, mode, plant_status,
};
use flexlink::rt::now_ns;

use super::{Expect, Report};

/// One sample as the checker received it.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// The sample.
    pub m: Measurement,
    /// `CLOCK_MONOTONIC` at arrival [ns].
    pub at_ns: u64,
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
    /// `enable` of every command sent; command `seq` k is index k − 1.
    pub enables: Vec<u32>,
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
    /// `enable` of the checker's command `seq` (None for 0 or unknown).
    pub fn enable_of(&self, seq: u64) -> Option<u32> {
        let i = usize::try_from(seq).ok()?.checked_sub(1)?;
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

    /// Polls for the next sample until `deadline`, and notes the longest
    /// gap between two of its own polls.
    fn wait(&mut self, deadline: Instant) -> Option<Sample> {
        let mut spins = 0u32;
        let mut last_poll = now_ns();
        loop {
            if let Ok(Some(m)) = self.ports.read_measurement() {
                return Some(Sample { m, at_ns: now_ns() });
            }
            let now = now_ns();
            self.longest_stall_ns = self.longest_stall_ns.max(now.saturating_sub(last_poll));
            last_poll = now;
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
pub fn run(report: &mut Report, opts: &IpcOptions, expect: &Expect) -> Option<Samples> {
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
    };
    let mut s = Samples::default();
    if expect.lockstep {
        lockstep(&mut c, &mut s);
    } else {
        realtime(&mut c, &mut s);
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

/// Lockstep cycles per phase (`enable` 0, 1, 0).
const LOCKSTEP_PHASE: u64 = 500;
/// Every this many cycles the checker stays silent for [`PROBE`].
const PROBE_EVERY: u64 = 250;
/// How long a silence probe waits for an unasked sample.
const PROBE: Duration = Duration::from_millis(20);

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
    for k in 0..3 * LOCKSTEP_PHASE {
        if k % PROBE_EVERY == PROBE_EVERY / 2 {
            l.probes += 1;
            std::thread::sleep(PROBE);
            if let Ok(Some(m)) = c.ports.read_measurement() {
                l.unasked += 1;
                s.all.push(Sample { m, at_ns: now_ns() });
                last = m;
            }
        }
        let enable = (LOCKSTEP_PHASE..2 * LOCKSTEP_PHASE).contains(&k);
        let seq = c.next_seq;
        c.send(s, Some(&last), enable);
        let Some(answer) = c.wait(Instant::now() + timeout) else {
            l.timeouts += 1;
            break;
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
        while let Some(x) = c.wait(stop_at) {
            s.all.push(x);
            let m = x.m;
            let shows = m.status & plant_status::WATCHDOG_TRIPPED != 0
                || m.watchdog_trips > trial.trips_before;
            if shows && trial.trip_seen.is_none() {
                trial.trip_seen = Some((x.at_ns, m.stamp_ns));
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
