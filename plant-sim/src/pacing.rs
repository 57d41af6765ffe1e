//! Pacing: how plant time relates to commands and to the wall clock.
//!
//! - **Lockstep** (the default, deterministic): once the controller is
//!   connected, publish the initial sample (seq 1, t = 0); then for every
//!   command received advance exactly one control period with that command
//!   held and publish the next sample. Plant time never depends on the wall
//!   clock, so two runs with the same commands are bit-identical, and the
//!   plant runs as fast as the controller answers.
//! - **Realtime**: wall-clock paced at the control rate against absolute
//!   deadlines (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`). Each
//!   period takes the newest command (or holds the last one), integrates
//!   and publishes. After a late wake-up every period whose deadline has
//!   passed is integrated (command held) and one sample is published, so
//!   plant time stays locked to the clock, `seq` still counts samples
//!   (+1 each) and `stamp_ns` shows the gap; the late periods are counted,
//!   never hidden.
//!
//! The I/O is a thin [`Endpoint`] trait, so this loop runs the same over
//! iceoryx2 (in `main.rs`) and over an in-memory queue in the tests.

use core::fmt;
use core::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use flexlink_protocol::{Command, Measurement, plant_status};

use crate::plant::{Plant, Watch};

/// The plant's side of the wire: receive the newest command, publish one
/// measurement. Implementations must not allocate or block in either call.
pub trait Endpoint {
    /// The transport's error.
    type Error: fmt::Display;
    /// The newest command since the last call, if any.
    fn read_command(&mut self) -> Result<Option<Command>, Self::Error>;
    /// Publishes one measurement.
    fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error>;
    /// Whether a controller is attached (lockstep waits for one before the
    /// first sample so that it is not lost). Default: always.
    fn peer_connected(&self) -> bool {
        true
    }
}

/// Flags shared between the plant loop and the rest of the process.
#[derive(Debug, Default)]
pub struct RunSignals {
    /// Raised (by a signal handler) to stop the run: the loop zeroes the
    /// actuators, publishes a last sample and returns.
    pub stop: AtomicBool,
    /// Bumped on every loop iteration, waiting included, so that a
    /// supervisor (systemd's watchdog) can tell a live loop from a stuck
    /// one.
    pub alive: AtomicU64,
}

impl RunSignals {
    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn beat(&self) {
        self.alive.fetch_add(1, Ordering::Relaxed);
    }
}

/// The two pacing modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// One period per command; deterministic.
    Lockstep,
    /// Wall-clock paced at the control rate.
    Realtime,
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// The configured duration was reached (last sample flagged FINISHED).
    Finished,
    /// The stop flag was raised (SIGTERM/Ctrl-C): the actuators were
    /// zeroed and a last sample published.
    Stopped,
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSummary {
    /// Why it ended.
    pub end: RunEnd,
    /// Periods advanced.
    pub periods: u64,
    /// Commands received.
    pub commands: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Realtime periods integrated late, in a catch-up after a late
    /// wake-up (their samples were not published separately).
    pub late_periods: u64,
    /// The worst wake-up lateness [ns] (realtime).
    pub worst_lateness_ns: u64,
    /// Times the realtime pacing fell more than [`MAX_CATCH_UP`] periods
    /// behind and re-anchored to the clock.
    pub reanchors: u64,
}

/// A transport error during a run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunError<E> {
    /// What the plant was doing: "read_command" or "publish".
    pub during: &'static str,
    /// The transport's error.
    pub error: E,
}

impl<E: fmt::Display> fmt::Display for RunError<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} failed: {}", self.during, self.error)
    }
}

impl<E: fmt::Debug + fmt::Display> std::error::Error for RunError<E> {}

fn publish<E: Endpoint>(ep: &mut E, m: &Measurement) -> Result<(), RunError<E::Error>> {
    ep.publish(m).map_err(|error| RunError {
        during: "publish",
        error,
    })
}

fn read<E: Endpoint>(ep: &mut E) -> Result<Option<Command>, RunError<E::Error>> {
    ep.read_command().map_err(|error| RunError {
        during: "read_command",
        error,
    })
}

/// Waiting for a lockstep command: spin briefly (the controller usually
/// answers within microseconds), then yield, then sleep in short naps so an
/// idle plant does not burn a core.
struct Backoff {
    since: Option<Instant>,
    spins: u32,
}

impl Backoff {
    fn new() -> Self {
        Self {
            since: None,
            spins: 0,
        }
    }

    fn reset(&mut self) {
        self.since = None;
        self.spins = 0;
    }

    fn wait(&mut self) {
        if self.spins < 200 {
            self.spins += 1;
            core::hint::spin_loop();
            return;
        }
        let since = *self.since.get_or_insert_with(Instant::now);
        if since.elapsed() < Duration::from_millis(2) {
            std::thread::yield_now();
        } else {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

/// Runs `plant` over `ep` until it finishes or `signals.stop` is raised.
///
/// On stop, the actuators are zeroed, one last period is advanced and
/// published, and the run ends with [`RunEnd::Stopped`].
pub fn run<E: Endpoint>(
    plant: &mut Plant,
    ep: &mut E,
    pacing: Pacing,
    signals: &RunSignals,
) -> Result<RunSummary, RunError<E::Error>> {
    match pacing {
        Pacing::Lockstep => run_lockstep(plant, ep, signals),
        Pacing::Realtime => run_realtime(plant, ep, signals),
    }
}

fn summary(plant: &Plant, end: RunEnd, late: u64, worst: u64) -> RunSummary {
    RunSummary {
        end,
        periods: plant.periods(),
        commands: plant.commands(),
        watchdog_trips: plant.watchdog_trips(),
        late_periods: late,
        worst_lateness_ns: worst,
        reanchors: 0,
    }
}

fn stop_now<E: Endpoint>(plant: &mut Plant, ep: &mut E) -> Result<RunSummary, RunError<E::Error>> {
    let m = plant.shutdown_step();
    publish(ep, &m)?;
    Ok(summary(plant, RunEnd::Stopped, 0, 0))
}

fn run_lockstep<E: Endpoint>(
    plant: &mut Plant,
    ep: &mut E,
    signals: &RunSignals,
) -> Result<RunSummary, RunError<E::Error>> {
    while !ep.peer_connected() {
        signals.beat();
        if signals.stopped() {
            return Ok(summary(plant, RunEnd::Stopped, 0, 0));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let m = plant.initial_measurement();
    publish(ep, &m)?;
    if m.status & plant_status::FINISHED != 0 {
        return Ok(summary(plant, RunEnd::Finished, 0, 0));
    }
    let mut backoff = Backoff::new();
    loop {
        signals.beat();
        if signals.stopped() {
            return stop_now(plant, ep);
        }
        let Some(cmd) = read(ep)? else {
            backoff.wait();
            continue;
        };
        backoff.reset();
        let m = plant.step(Some(&cmd), Watch::Off);
        publish(ep, &m)?;
        if m.status & plant_status::FINISHED != 0 {
            return Ok(summary(plant, RunEnd::Finished, 0, 0));
        }
    }
}

/// `CLOCK_MONOTONIC` now [ns].
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (absolute), resuming
/// after signals (the library's `clock_nanosleep(TIMER_ABSTIME)` wrapper).
pub fn sleep_until_ns(deadline_ns: u64) {
    flexlink::rt::clock::sleep_until(deadline_ns);
}

/// The most periods one late wake-up integrates (1 s at 10 kHz); beyond
/// that the pacing re-anchors to the clock and counts it
/// ([`RunSummary::reanchors`]): a machine suspended for seconds should not
/// make the plant burn a core replaying them.
pub const MAX_CATCH_UP: u64 = 10_000;

fn run_realtime<E: Endpoint>(
    plant: &mut Plant,
    ep: &mut E,
    signals: &RunSignals,
) -> Result<RunSummary, RunError<E::Error>> {
    let period = plant.period_ns();
    let mut origin = monotonic_ns();
    plant.set_stamp_origin(origin);
    let m = plant.initial_measurement();
    publish(ep, &m)?;
    let mut sum = summary(plant, RunEnd::Finished, 0, 0);
    if m.status & plant_status::FINISHED != 0 {
        return Ok(sum);
    }
    // Periods advanced since `origin` (differs from plant.periods() only
    // after a re-anchor).
    let mut done: u64 = 0;
    loop {
        let deadline = origin + (done + 1) * period;
        sleep_until_ns(deadline);
        let now = monotonic_ns();
        sum.worst_lateness_ns = sum.worst_lateness_ns.max(now.saturating_sub(deadline));
        // Every period whose deadline has passed is due now; a late wake-up
        // integrates the missed ones (commands held) and samples once, so
        // plant time stays locked to the clock and seq still counts samples.
        let mut due = ((now - origin) / period).saturating_sub(done).max(1);
        if due > MAX_CATCH_UP {
            sum.reanchors += 1;
            origin = now - period;
            done = 0;
            due = 1;
        }
        // Never integrate past the end of the run.
        if let Some(left) = plant.periods_to_finish() {
            due = due.min(left.max(1));
        }
        sum.late_periods += due - 1;
        signals.beat();
        if signals.stopped() {
            let m = plant.shutdown_step();
            publish(ep, &m)?;
            return Ok(RunSummary {
                end: RunEnd::Stopped,
                ..finish(plant, sum)
            });
        }
        let cmd = read(ep)?;
        // A fresh command at this wake-up: the controller was alive through
        // every period due now (the watchdog counts plant time).
        let watch = if cmd.is_some() {
            Watch::Heard
        } else {
            Watch::Silent
        };
        plant.advance(cmd.as_ref(), watch);
        for _ in 1..due {
            plant.advance(None, watch);
        }
        done += due;
        let m = plant.measure();
        publish(ep, &m)?;
        if m.status & plant_status::FINISHED != 0 {
            return Ok(finish(plant, sum));
        }
    }
}

fn finish(plant: &Plant, sum: RunSummary) -> RunSummary {
    RunSummary {
        periods: plant.periods(),
        commands: plant.commands(),
        watchdog_trips: plant.watchdog_trips(),
        ..sum
    }
}
