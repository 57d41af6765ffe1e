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
//!   and publishes. A late period is counted, never silently re-anchored:
//!   the plant catches up, so plant time stays locked to the clock.
//!
//! The I/O is a thin [`Endpoint`] trait, so this loop runs the same over
//! iceoryx2 (in `main.rs`) and over an in-memory queue in the tests.

use core::fmt;
use core::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use flexlink::protocol::{Command, Measurement, plant_status};

use crate::plant::Plant;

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
    /// Realtime periods that started more than one period late.
    pub late_periods: u64,
    /// The worst start lateness [ns] (realtime).
    pub worst_lateness_ns: u64,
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

/// Runs `plant` over `ep` until it finishes or `stop` is raised.
///
/// On `stop`, the actuators are zeroed, one last period is advanced and
/// published, and the run ends with [`RunEnd::Stopped`].
pub fn run<E: Endpoint>(
    plant: &mut Plant,
    ep: &mut E,
    pacing: Pacing,
    stop: &AtomicBool,
) -> Result<RunSummary, RunError<E::Error>> {
    match pacing {
        Pacing::Lockstep => run_lockstep(plant, ep, stop),
        Pacing::Realtime => run_realtime(plant, ep, stop),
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
    }
}

fn stop_now<E: Endpoint>(
    plant: &mut Plant,
    ep: &mut E,
    late: u64,
    worst: u64,
) -> Result<RunSummary, RunError<E::Error>> {
    let m = plant.shutdown_step();
    publish(ep, &m)?;
    Ok(summary(plant, RunEnd::Stopped, late, worst))
}

fn run_lockstep<E: Endpoint>(
    plant: &mut Plant,
    ep: &mut E,
    stop: &AtomicBool,
) -> Result<RunSummary, RunError<E::Error>> {
    while !ep.peer_connected() {
        if stop.load(Ordering::Relaxed) {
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
        if stop.load(Ordering::Relaxed) {
            return stop_now(plant, ep, 0, 0);
        }
        let Some(cmd) = read(ep)? else {
            backoff.wait();
            continue;
        };
        backoff.reset();
        let m = plant.step(Some(&cmd), None);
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
/// after signals.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: ts is a valid timespec; the remainder pointer may be null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                core::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            return;
        }
    }
}

fn run_realtime<E: Endpoint>(
    plant: &mut Plant,
    ep: &mut E,
    stop: &AtomicBool,
) -> Result<RunSummary, RunError<E::Error>> {
    let period = plant.period_ns();
    let origin = monotonic_ns();
    plant.set_stamp_origin(origin);
    let m = plant.initial_measurement();
    publish(ep, &m)?;
    if m.status & plant_status::FINISHED != 0 {
        return Ok(summary(plant, RunEnd::Finished, 0, 0));
    }
    let (mut late, mut worst) = (0_u64, 0_u64);
    let mut deadline = origin;
    loop {
        deadline += period;
        sleep_until_ns(deadline);
        let now = monotonic_ns();
        let lateness = now.saturating_sub(deadline);
        worst = worst.max(lateness);
        if lateness > period {
            late += 1;
        }
        if stop.load(Ordering::Relaxed) {
            return stop_now(plant, ep, late, worst);
        }
        let cmd = read(ep)?;
        let m = plant.step(cmd.as_ref(), Some(now));
        publish(ep, &m)?;
        if m.status & plant_status::FINISHED != 0 {
            return Ok(summary(plant, RunEnd::Finished, late, worst));
        }
    }
}
