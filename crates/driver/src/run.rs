//! The driver loop: pacing, the watchdog, numbering and flags around any
//! [`Hardware`] over any [`Endpoint`].
//!
//! - **Lockstep** (simulators, tests; deterministic): once a controller is
//!   connected, publish the first sample (seq 1, stamp 0); then for every
//!   new command apply it (or go safe), advance exactly one control period
//!   and publish the next sample. Plant time never depends on the wall
//!   clock, and the watchdog is not armed (nothing advances without a
//!   command).
//! - **Real time**: absolute `CLOCK_MONOTONIC` deadlines at the control
//!   rate. Each period takes the newest command (or holds the last one),
//!   reads the hardware and publishes one sample. After a late wake-up
//!   every period whose deadline has passed is due at once: the hardware
//!   is told how many ([`Tick::periods`]), one sample is published, `seq`
//!   still counts samples (+1 each) and `stamp_ns` shows the gap; the late
//!   periods are counted, never hidden. The watchdog is checked at every
//!   period and, when it would expire before the next deadline, at its
//!   expiry too, so the outputs go safe within the timeout whatever the
//!   rate.
//!
//! Nothing in the loop allocates, locks or logs; what it did is returned
//! as a [`RunSummary`].

use core::fmt;
use core::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use flexlink_protocol::clock::{now_ns, sleep_until};
use flexlink_protocol::pacing::{Backoff, BackoffPolicy};
use flexlink_protocol::{
    Command, Endpoint, MAX_CHANNELS, MAX_RATE_HZ, MAX_WATCHDOG_TIMEOUT_NS, MIN_RATE_HZ,
    Measurement, Pacing, PlantTruth, plant_status,
};

use crate::hardware::{Hardware, Tick};
use crate::watchdog::Watchdog;

/// Why a [`Timing`] was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimingError {
    /// The rate is outside 100 Hz ..= 20 kHz (or not finite).
    Rate {
        /// The rate given [Hz].
        rate_hz: f64,
    },
    /// The watchdog timeout is not in (0, 10 ms).
    Watchdog {
        /// The timeout given [s].
        timeout_s: f64,
    },
    /// Real time: the watchdog timeout is shorter than one period, so it
    /// would trip between any two commands.
    WatchdogBelowPeriod {
        /// The timeout given [s].
        timeout_s: f64,
        /// The control period [s].
        period_s: f64,
    },
}

impl fmt::Display for TimingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Rate { rate_hz } => write!(
                f,
                "control rate {rate_hz} Hz: expected {MIN_RATE_HZ} to {MAX_RATE_HZ} Hz, the \
                 controller's control.rate_hz"
            ),
            Self::Watchdog { timeout_s } => write!(
                f,
                "watchdog timeout {timeout_s} s: expected more than 0 and less than {} s \
                 (docs/protocol.md §6)",
                MAX_WATCHDOG_TIMEOUT_NS as f64 * 1e-9
            ),
            Self::WatchdogBelowPeriod {
                timeout_s,
                period_s,
            } => write!(
                f,
                "watchdog timeout {timeout_s} s: expected at least one control period ({period_s} s) \
                 in real time, or the watchdog trips between any two commands"
            ),
        }
    }
}

impl std::error::Error for TimingError {}

/// How the loop is paced, checked against the protocol's bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    pacing: Pacing,
    period_ns: u64,
    watchdog_timeout_ns: u64,
}

impl Timing {
    /// `rate_hz` (the controller's `control.rate_hz`, 100 Hz ..= 20 kHz)
    /// and the watchdog timeout `watchdog_timeout_s` [s] (`plant.watchdog_timeout`,
    /// more than 0 and less than 10 ms; in real time at least one period).
    pub fn new(pacing: Pacing, rate_hz: f64, watchdog_timeout_s: f64) -> Result<Self, TimingError> {
        if !(rate_hz.is_finite() && (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&rate_hz)) {
            return Err(TimingError::Rate { rate_hz });
        }
        let timeout_ns = watchdog_timeout_s * 1e9;
        if !(timeout_ns.is_finite() && timeout_ns >= 1.0) {
            return Err(TimingError::Watchdog {
                timeout_s: watchdog_timeout_s,
            });
        }
        Self::from_ns(
            pacing,
            (1e9 / rate_hz).round() as u64,
            timeout_ns.round() as u64,
        )
        .map_err(|e| match e {
            TimingError::Watchdog { .. } => TimingError::Watchdog {
                timeout_s: watchdog_timeout_s,
            },
            e => e,
        })
    }

    /// The same in whole ns: the period (50 µs ..= 10 ms) and the timeout.
    pub fn from_ns(
        pacing: Pacing,
        period_ns: u64,
        watchdog_timeout_ns: u64,
    ) -> Result<Self, TimingError> {
        let fastest = (1e9 / MAX_RATE_HZ) as u64;
        let slowest = (1e9 / MIN_RATE_HZ) as u64;
        if !(fastest..=slowest).contains(&period_ns) {
            return Err(TimingError::Rate {
                rate_hz: 1e9 / period_ns.max(1) as f64,
            });
        }
        if Watchdog::new(watchdog_timeout_ns).is_none() {
            return Err(TimingError::Watchdog {
                timeout_s: watchdog_timeout_ns as f64 * 1e-9,
            });
        }
        if pacing == Pacing::Realtime && watchdog_timeout_ns < period_ns {
            return Err(TimingError::WatchdogBelowPeriod {
                timeout_s: watchdog_timeout_ns as f64 * 1e-9,
                period_s: period_ns as f64 * 1e-9,
            });
        }
        Ok(Self {
            pacing,
            period_ns,
            watchdog_timeout_ns,
        })
    }

    /// The pacing.
    pub fn pacing(&self) -> Pacing {
        self.pacing
    }

    /// The control period [ns].
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The watchdog timeout [ns].
    pub fn watchdog_timeout_ns(&self) -> u64 {
        self.watchdog_timeout_ns
    }
}

/// Flags shared between the driver loop and the rest of the process.
#[derive(Debug, Default)]
pub struct RunSignals {
    /// Raised (by a signal handler) to stop the run: the loop goes to the
    /// safe state, publishes a last sample and returns.
    pub stop: AtomicBool,
    /// Bumped on every loop iteration, waiting included, so that a
    /// supervisor (systemd's watchdog) can tell a live loop from a stuck
    /// one.
    pub alive: AtomicU64,
}

impl RunSignals {
    /// Signals whose `stop` SIGINT and SIGTERM raise (installs the
    /// process's one `ctrlc` handler; a second call fails).
    pub fn install() -> Result<Arc<Self>, ctrlc::Error> {
        let signals = Arc::new(Self::default());
        let s = signals.clone();
        ctrlc::set_handler(move || s.stop.store(true, Ordering::SeqCst))?;
        Ok(signals)
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn beat(&self) {
        self.alive.fetch_add(1, Ordering::Relaxed);
    }
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunEnd {
    /// The hardware flagged `FINISHED` (the end of a scripted run).
    Finished,
    /// The stop flag was raised (SIGTERM/Ctrl-C): the outputs were made
    /// safe and a last sample published.
    Stopped,
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSummary {
    /// Why it ended.
    pub end: RunEnd,
    /// Control periods advanced.
    pub periods: u64,
    /// New commands received.
    pub commands: u64,
    /// Watchdog trips.
    pub watchdog_trips: u64,
    /// Real-time periods handled late, in a catch-up after a late wake-up
    /// (no sample of their own was published).
    pub late_periods: u64,
    /// The worst wake-up lateness [ns] (real time).
    pub worst_lateness_ns: u64,
    /// Times the real-time pacing fell more than [`MAX_CATCH_UP`] periods
    /// behind and re-anchored to the clock.
    pub reanchors: u64,
}

/// The [`Hardware`] call that failed, as a [`RunError`] names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HardwareCall {
    /// [`Hardware::apply`].
    Apply,
    /// [`Hardware::safe_state`].
    SafeState,
    /// [`Hardware::read`].
    Read,
}

impl fmt::Display for HardwareCall {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Apply => "apply",
            Self::SafeState => "safe_state",
            Self::Read => "read",
        })
    }
}

/// The [`Endpoint`] call that failed, as a [`RunError`] names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndpointCall {
    /// [`Endpoint::read_command`].
    ReadCommand,
    /// [`Endpoint::publish`].
    Publish,
}

impl fmt::Display for EndpointCall {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::ReadCommand => "read_command",
            Self::Publish => "publish",
        })
    }
}

/// A failure during a run; the outputs were made safe (if the hardware
/// still answered) before it was returned.
#[derive(Debug, Clone, PartialEq)]
pub enum RunError<H, E> {
    /// The hardware failed.
    Hardware {
        /// The call that failed.
        during: HardwareCall,
        /// The hardware's error.
        error: H,
    },
    /// The transport failed.
    Endpoint {
        /// The call that failed.
        during: EndpointCall,
        /// The transport's error.
        error: E,
    },
    /// The real-time set-up was refused and [`RtSetup::require`] is set
    /// (before the loop started; no output was touched).
    ///
    /// [`RtSetup::require`]: flexlink_protocol::rt::setup::RtSetup::require
    RealTime(flexlink_protocol::rt::setup::RtSetupError),
}

impl<H: fmt::Display, E: fmt::Display> fmt::Display for RunError<H, E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Hardware { during, error } => write!(f, "hardware {during} failed: {error}"),
            Self::Endpoint { during, error } => write!(f, "{during} failed: {error}"),
            Self::RealTime(e) => write!(f, "real-time set-up: {e}"),
        }
    }
}

impl<H: fmt::Debug + fmt::Display, E: fmt::Debug + fmt::Display> std::error::Error
    for RunError<H, E>
{
}

type Res<T, H, E> = Result<T, RunError<<H as Hardware>::Error, <E as Endpoint>::Error>>;

fn hw_err<H: Hardware, E: Endpoint>(
    during: HardwareCall,
) -> impl FnOnce(H::Error) -> RunError<H::Error, E::Error> {
    move |error| RunError::Hardware { during, error }
}

fn ep_err<H: Hardware, E: Endpoint>(
    during: EndpointCall,
) -> impl FnOnce(E::Error) -> RunError<H::Error, E::Error> {
    move |error| RunError::Endpoint { during, error }
}

fn hw_fail<H: Hardware, E: Endpoint>(
    (during, error): (HardwareCall, H::Error),
) -> RunError<H::Error, E::Error> {
    RunError::Hardware { during, error }
}

/// When to wake before `deadline_ns`: at the watchdog's expiry if it comes
/// first, else at the deadline.
fn next_wake(expiry_ns: Option<u64>, deadline_ns: u64) -> u64 {
    expiry_ns
        .filter(|&t| t < deadline_ns)
        .unwrap_or(deadline_ns)
}

/// The most periods one late wake-up catches up (1 s at 10 kHz); beyond
/// that the pacing re-anchors to the clock and counts it
/// ([`RunSummary::reanchors`]): a machine suspended for seconds should not
/// make the driver burn a core replaying them.
pub const MAX_CATCH_UP: u64 = 10_000;

/// The protocol duties that do not depend on the pacing: which command is
/// new, what is applied, the watchdog, and how a sample is numbered,
/// stamped and flagged.
struct Contract {
    lockstep: bool,
    period_ns: u64,
    seq: u64,
    last_stamp_ns: u64,
    /// `seq` of the last command applied (0: none yet).
    command_seq: u64,
    /// `seq` of the last command received, to tell a new one.
    last_received: Option<u64>,
    commands: u64,
    periods: u64,
    /// True while the hardware follows a command (`apply` was the last
    /// output call).
    outputs_on: bool,
    watchdog: Option<Watchdog>,
    /// After how many of the periods due at the next read the output
    /// change of this tick took effect ([`Tick::held`]); `None`: no change.
    change_at: Option<u64>,
}

impl Contract {
    fn new(timing: &Timing) -> Self {
        let lockstep = timing.pacing == Pacing::Lockstep;
        Self {
            lockstep,
            period_ns: timing.period_ns,
            seq: 0,
            last_stamp_ns: 0,
            command_seq: 0,
            last_received: None,
            commands: 0,
            periods: 0,
            outputs_on: false,
            watchdog: if lockstep {
                None
            } else {
                Watchdog::new(timing.watchdog_timeout_ns)
            },
            change_at: None,
        }
    }

    fn tripped(&self) -> bool {
        self.watchdog.as_ref().is_some_and(Watchdog::tripped)
    }

    fn trips(&self) -> u64 {
        self.watchdog.as_ref().map_or(0, Watchdog::trips)
    }

    fn expiry_ns(&self) -> Option<u64> {
        self.watchdog.as_ref().and_then(Watchdog::expiry_ns)
    }

    /// Goes safe (if the outputs are on, or `force`), the change taking
    /// effect after `after` of the periods due at the next read.
    fn safe<H: Hardware>(&mut self, hw: &mut H, force: bool, after: u64) -> Result<(), H::Error> {
        if self.outputs_on || force {
            self.outputs_on = false;
            self.change_at.get_or_insert(after);
            hw.safe_state()?;
        }
        Ok(())
    }

    /// A command arrived: if it is new, tell the watchdog the controller
    /// was heard for the period starting at `heard_ns`, and apply it
    /// (`enable = 1`) or go safe (anything else), for every period due.
    fn command<H: Hardware>(
        &mut self,
        hw: &mut H,
        cmd: &Command,
        heard_ns: u64,
    ) -> Result<(), (HardwareCall, H::Error)> {
        if self.last_received == Some(cmd.seq) {
            return Ok(());
        }
        self.last_received = Some(cmd.seq);
        self.commands += 1;
        self.command_seq = cmd.seq;
        if let Some(w) = self.watchdog.as_mut() {
            w.feed(heard_ns);
        }
        if cmd.enable == 1 {
            self.outputs_on = true;
            self.change_at = Some(0);
            hw.apply(cmd).map_err(|error| (HardwareCall::Apply, error))
        } else {
            self.safe(hw, false, 0)
                .map_err(|error| (HardwareCall::SafeState, error))
        }
    }

    /// Between two deadlines: if the watchdog has expired at `now_ns`, go
    /// safe at once (the period in progress then runs safe).
    fn expire<H: Hardware>(&mut self, hw: &mut H, now_ns: u64) -> Result<(), H::Error> {
        let Some(w) = self.watchdog.as_mut() else {
            return Ok(());
        };
        let was = w.tripped();
        if w.check_at(now_ns) && !was {
            self.safe(hw, false, 0)?;
        }
        Ok(())
    }

    /// Nothing new at a wake-up: checks each of the `due` periods starting
    /// at `first_start_ns`; the first one that would end past the timeout
    /// and every later one run safe.
    fn check_periods<H: Hardware>(
        &mut self,
        hw: &mut H,
        first_start_ns: u64,
        due: u64,
    ) -> Result<(), H::Error> {
        let period = self.period_ns;
        let Some(w) = self.watchdog.as_mut() else {
            return Ok(());
        };
        if w.tripped() {
            return Ok(());
        }
        for m in 0..due {
            if w.check(first_start_ns + m * period, period) {
                return self.safe(hw, false, m);
            }
        }
        Ok(())
    }

    /// Reads the hardware for `periods` more periods and publishes the
    /// sample; returns whether the hardware flagged `FINISHED`.
    fn sample<H: Hardware, E: Endpoint>(
        &mut self,
        hw: &mut H,
        ep: &mut E,
        periods: u64,
        stamp_ns: u64,
    ) -> Res<bool, H, E> {
        self.periods += periods;
        let held = self.change_at.take().map_or(periods, |m| m.min(periods));
        let tick = Tick {
            periods,
            held,
            period_ns: self.period_ns,
            stamp_ns,
            now_ns: now_ns(),
        };
        let mut m = Measurement::default();
        hw.read(&tick, &mut m)
            .map_err(hw_err::<H, E>(HardwareCall::Read))?;
        self.seq += 1;
        m.seq = self.seq;
        m.stamp_ns = if self.seq == 1 {
            stamp_ns
        } else {
            stamp_ns.max(self.last_stamp_ns + 1)
        };
        self.last_stamp_ns = m.stamp_ns;
        m.command_seq = self.command_seq;
        let channels = hw.channels().min(MAX_CHANNELS as u32);
        m.channels = channels;
        for v in &mut m.v_ps[channels as usize..] {
            *v = 0.0;
        }
        let own = plant_status::SIMULATED
            | plant_status::TRUTH_VALID
            | plant_status::FINISHED
            | plant_status::READBACK_VALID;
        let mut status = m.status & own;
        if status & plant_status::TRUTH_VALID == 0 {
            m.truth = PlantTruth::default();
        }
        if status & plant_status::READBACK_VALID == 0 {
            m.readback_torque = 0.0;
            m.readback_v_pa = [0.0; MAX_CHANNELS];
        } else {
            for v in &mut m.readback_v_pa[channels as usize..] {
                *v = 0.0;
            }
        }
        if self.outputs_on {
            status |= plant_status::ACTUATORS_ENABLED;
        }
        if self.tripped() {
            status |= plant_status::WATCHDOG_TRIPPED;
        }
        if self.lockstep {
            status |= plant_status::LOCKSTEP;
        }
        m.status = status;
        m.watchdog_trips = self.trips();
        hw.inject(&mut m);
        ep.publish(&m)
            .map_err(ep_err::<H, E>(EndpointCall::Publish))?;
        Ok(status & plant_status::FINISHED != 0)
    }

    fn summary(&self, end: RunEnd) -> RunSummary {
        RunSummary {
            end,
            periods: self.periods,
            commands: self.commands,
            watchdog_trips: self.trips(),
            late_periods: 0,
            worst_lateness_ns: 0,
            reanchors: 0,
        }
    }
}

/// Runs `hw` over `ep` with `timing` until the hardware flags `FINISHED`
/// or `signals.stop` is raised.
///
/// The hardware is put in the safe state first. On stop it is put in the
/// safe state, one last period is read and published, and the run ends
/// with [`RunEnd::Stopped`]. On an error the kit tries the safe state once
/// more before it returns the error.
pub fn run<H: Hardware, E: Endpoint>(
    hw: &mut H,
    ep: &mut E,
    timing: &Timing,
    signals: &RunSignals,
) -> Res<RunSummary, H, E> {
    let mut c = Contract::new(timing);
    let result = hw
        .safe_state()
        .map_err(hw_err::<H, E>(HardwareCall::SafeState))
        .and_then(|()| match timing.pacing {
            Pacing::Lockstep => run_lockstep(hw, ep, &mut c, signals),
            Pacing::Realtime => run_realtime(hw, ep, &mut c, signals),
        });
    if result.is_err() {
        let _ = hw.safe_state();
    }
    result
}

fn stop_now<H: Hardware, E: Endpoint>(
    hw: &mut H,
    ep: &mut E,
    c: &mut Contract,
    stamp_ns: u64,
) -> Res<(), H, E> {
    c.safe(hw, true, 0)
        .map_err(hw_err::<H, E>(HardwareCall::SafeState))?;
    c.sample(hw, ep, 1, stamp_ns)?;
    Ok(())
}

fn run_lockstep<H: Hardware, E: Endpoint>(
    hw: &mut H,
    ep: &mut E,
    c: &mut Contract,
    signals: &RunSignals,
) -> Res<RunSummary, H, E> {
    while !ep.peer_connected() {
        signals.beat();
        if signals.stopped() {
            return Ok(c.summary(RunEnd::Stopped));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if c.sample(hw, ep, 0, 0)? {
        return Ok(c.summary(RunEnd::Finished));
    }
    let mut backoff = Backoff::new(BackoffPolicy::DRIVER);
    loop {
        signals.beat();
        let next_stamp = (c.periods + 1) * c.period_ns;
        if signals.stopped() {
            stop_now(hw, ep, c, next_stamp)?;
            return Ok(c.summary(RunEnd::Stopped));
        }
        let Some(cmd) = ep
            .read_command()
            .map_err(ep_err::<H, E>(EndpointCall::ReadCommand))?
        else {
            // Spin briefly (the controller usually answers within
            // microseconds), then yield, then nap so that an idle driver
            // does not burn a core.
            backoff.wait();
            continue;
        };
        backoff.reset();
        if c.last_received == Some(cmd.seq) {
            // Not a new command: nothing to advance for.
            continue;
        }
        c.command(hw, &cmd, now_ns()).map_err(hw_fail::<H, E>)?;
        if c.sample(hw, ep, 1, next_stamp)? {
            return Ok(c.summary(RunEnd::Finished));
        }
    }
}

fn run_realtime<H: Hardware, E: Endpoint>(
    hw: &mut H,
    ep: &mut E,
    c: &mut Contract,
    signals: &RunSignals,
) -> Res<RunSummary, H, E> {
    let period = c.period_ns;
    let mut origin = now_ns();
    let mut sum = c.summary(RunEnd::Finished);
    if c.sample(hw, ep, 0, origin)? {
        return Ok(sum);
    }
    // Periods advanced since `origin` (differs from c.periods only after a
    // re-anchor).
    let mut done: u64 = 0;
    loop {
        let deadline = origin + (done + 1) * period;
        // Sleep to the deadline, waking earlier if the watchdog would
        // expire first: the outputs go safe within the timeout even when
        // the period is longer.
        loop {
            let wake = next_wake(c.expiry_ns(), deadline);
            sleep_until(wake);
            if wake >= deadline {
                break;
            }
            c.expire(hw, now_ns())
                .map_err(hw_err::<H, E>(HardwareCall::SafeState))?;
        }
        let now = now_ns();
        sum.worst_lateness_ns = sum.worst_lateness_ns.max(now.saturating_sub(deadline));
        // Every period whose deadline has passed is due now.
        let mut due = ((now - origin) / period).saturating_sub(done).max(1);
        if due > MAX_CATCH_UP {
            sum.reanchors += 1;
            origin = now - period;
            done = 0;
            due = 1;
        }
        // Never run past the end of a scripted run.
        if let Some(left) = hw.periods_to_finish() {
            due = due.min(left.max(1));
        }
        sum.late_periods += due - 1;
        signals.beat();
        if signals.stopped() {
            stop_now(hw, ep, c, origin + (done + 1) * period)?;
            return Ok(finish(c, sum, RunEnd::Stopped));
        }
        // The periods due now start at origin + done·T; a new command means
        // the controller was alive through all of them (it drives them all),
        // otherwise each is checked against the watchdog.
        let first = origin + done * period;
        match ep
            .read_command()
            .map_err(ep_err::<H, E>(EndpointCall::ReadCommand))?
        {
            Some(cmd) if c.last_received != Some(cmd.seq) => c
                .command(hw, &cmd, first + (due - 1) * period)
                .map_err(hw_fail::<H, E>)?,
            _ => c
                .check_periods(hw, first, due)
                .map_err(hw_err::<H, E>(HardwareCall::SafeState))?,
        }
        done += due;
        if c.sample(hw, ep, due, origin + done * period)? {
            return Ok(finish(c, sum, RunEnd::Finished));
        }
    }
}

fn finish(c: &Contract, sum: RunSummary, end: RunEnd) -> RunSummary {
    RunSummary {
        end,
        periods: c.periods,
        commands: c.commands,
        watchdog_trips: c.trips(),
        ..sum
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// Hardware that records what the kit asked of it.
    #[derive(Default)]
    struct Probe {
        applied: Vec<f64>,
        safe: u32,
        reads: Vec<Tick>,
        on: bool,
        finish_after: Option<u64>,
    }

    impl Hardware for Probe {
        type Error = core::convert::Infallible;
        fn channels(&self) -> u32 {
            2
        }
        fn apply(&mut self, cmd: &Command) -> Result<(), Self::Error> {
            self.applied.push(cmd.torque);
            self.on = true;
            Ok(())
        }
        fn safe_state(&mut self) -> Result<(), Self::Error> {
            self.safe += 1;
            self.on = false;
            Ok(())
        }
        fn read(&mut self, tick: &Tick, m: &mut Measurement) -> Result<(), Self::Error> {
            self.reads.push(*tick);
            m.theta = self.reads.len() as f64;
            m.v_ps = [1.0; MAX_CHANNELS];
            m.truth.energy = 5.0;
            m.status = plant_status::SIMULATED | plant_status::LOCKSTEP | (1 << 20);
            if self
                .finish_after
                .is_some_and(|n| self.reads.len() as u64 > n)
            {
                m.status |= plant_status::FINISHED;
            }
            Ok(())
        }
    }

    /// A lockstep controller in memory: answers every sample with a command.
    struct Loop {
        inbox: VecDeque<Command>,
        log: Vec<Measurement>,
        enable_from: u64,
        next: u64,
    }

    impl Endpoint for Loop {
        type Error = core::convert::Infallible;
        fn read_command(&mut self) -> Result<Option<Command>, Self::Error> {
            Ok(self.inbox.pop_front())
        }
        fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error> {
            self.log.push(*m);
            self.next += 1;
            self.inbox.push_back(Command {
                seq: self.next,
                measurement_seq: m.seq,
                torque: self.next as f64,
                enable: u32::from(self.next >= self.enable_from),
                ..Command::default()
            });
            Ok(())
        }
    }

    #[test]
    fn lockstep_numbers_stamps_and_flags_every_sample() {
        let timing = Timing::new(Pacing::Lockstep, 1000.0, 0.005).unwrap();
        let mut hw = Probe {
            finish_after: Some(10),
            ..Probe::default()
        };
        let mut ep = Loop {
            inbox: VecDeque::new(),
            log: Vec::new(),
            enable_from: 3,
            next: 0,
        };
        let s = run(&mut hw, &mut ep, &timing, &RunSignals::default()).unwrap();
        assert_eq!(s.end, RunEnd::Finished);
        assert_eq!((s.periods, s.commands, s.watchdog_trips), (10, 10, 0));
        for (k, m) in ep.log.iter().enumerate() {
            let k = k as u64;
            assert_eq!(m.seq, k + 1);
            assert_eq!(m.stamp_ns, k * 1_000_000, "plant time");
            assert_eq!(m.command_seq, k, "answers the previous command");
            assert_eq!(m.channels, 2);
            assert_eq!(&m.v_ps[2..], &[0.0; 6], "beyond channels: 0");
            assert_eq!(m.truth, PlantTruth::default(), "no TRUTH_VALID: zeroed");
            // Only defined bits; LOCKSTEP from the kit, SIMULATED from the
            // hardware; the hardware's stray bit 20 is gone.
            assert_eq!(m.status & !plant_status::DEFINED, 0);
            assert!(m.status & plant_status::LOCKSTEP != 0);
            assert!(m.status & plant_status::SIMULATED != 0);
            // Commands 1 and 2 have enable = 0: safe; from 3 on, enabled.
            let enabled = m.status & plant_status::ACTUATORS_ENABLED != 0;
            assert_eq!(enabled, k >= 3, "sample {}", m.seq);
        }
        assert_eq!(hw.applied, (3..=10).map(|k| k as f64).collect::<Vec<_>>());
        // safe_state: once at start (outputs were never on for 1 and 2).
        assert_eq!(hw.safe, 1);
        assert_eq!(hw.reads[0].periods, 0);
        assert!(hw.reads[1..].iter().all(|t| t.periods == 1));
    }

    #[test]
    fn a_repeated_command_is_not_new() {
        let timing = Timing::new(Pacing::Realtime, 1000.0, 0.005).unwrap();
        let mut c = Contract::new(&timing);
        let mut hw = Probe::default();
        let cmd = Command {
            seq: 7,
            enable: 1,
            ..Command::default()
        };
        c.command(&mut hw, &cmd, 0).unwrap();
        c.command(&mut hw, &cmd, 4_000_000).unwrap();
        assert_eq!(c.commands, 1);
        // The repeat did not feed the watchdog: it trips once 5 ms have
        // passed since the first one, and goes safe once.
        c.expire(&mut hw, 5_000_000).unwrap();
        assert!(!c.tripped());
        c.expire(&mut hw, 5_000_001).unwrap();
        assert!(c.tripped());
        c.expire(&mut hw, 6_000_000).unwrap();
        assert_eq!(hw.safe, 1);
        assert_eq!(c.trips(), 1);
        // A new command clears it and applies.
        let next = Command { seq: 8, ..cmd };
        c.command(&mut hw, &next, 7_000_000).unwrap();
        assert!(!c.tripped() && hw.on);
    }

    #[test]
    fn realtime_trips_within_the_timeout_and_recovers() {
        // 200 Hz and a 7 ms timeout: the expiry falls between two
        // deadlines, and the kit goes safe there.
        let timing = Timing::new(Pacing::Realtime, 200.0, 0.007).unwrap();
        struct Once {
            sent: bool,
            resumed: bool,
            log: Vec<Measurement>,
        }
        impl Endpoint for Once {
            type Error = core::convert::Infallible;
            fn read_command(&mut self) -> Result<Option<Command>, Self::Error> {
                let n = self.log.len();
                if !self.sent {
                    self.sent = true;
                    return Ok(Some(Command {
                        seq: 1,
                        enable: 1,
                        ..Command::default()
                    }));
                }
                if n == 4 && !self.resumed {
                    self.resumed = true;
                    return Ok(Some(Command {
                        seq: 2,
                        enable: 1,
                        ..Command::default()
                    }));
                }
                Ok(None)
            }
            fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error> {
                self.log.push(*m);
                Ok(())
            }
        }
        #[derive(Default)]
        struct Timed {
            inner: Probe,
        }
        impl Hardware for Timed {
            type Error = core::convert::Infallible;
            fn channels(&self) -> u32 {
                0
            }
            fn apply(&mut self, cmd: &Command) -> Result<(), Self::Error> {
                self.inner.apply(cmd)
            }
            fn safe_state(&mut self) -> Result<(), Self::Error> {
                self.inner.safe_state()
            }
            fn read(&mut self, tick: &Tick, m: &mut Measurement) -> Result<(), Self::Error> {
                self.inner.read(tick, m)?;
                if self.inner.reads.len() >= 7 {
                    m.status |= plant_status::FINISHED;
                }
                Ok(())
            }
        }
        let mut hw = Timed::default();
        let mut ep = Once {
            sent: false,
            resumed: false,
            log: Vec::new(),
        };
        let s = run(&mut hw, &mut ep, &timing, &RunSignals::default()).unwrap();
        assert_eq!(s.end, RunEnd::Finished);
        assert_eq!(s.watchdog_trips, 2, "{:?}", ep.log);
        // Command 1 is applied at the first wake-up (sample 1, enabled);
        // sample 2, one period later, is tripped.
        let flags: Vec<bool> = ep
            .log
            .iter()
            .map(|m| m.status & plant_status::WATCHDOG_TRIPPED != 0)
            .collect();
        assert!(ep.log[1].status & plant_status::ACTUATORS_ENABLED != 0);
        assert!(!flags[1] && flags[2]);
        assert_eq!(ep.log[2].watchdog_trips, 1);
        assert!(ep.log[2].status & plant_status::ACTUATORS_ENABLED == 0);
        // Command 2 (read at the 5th wake-up) clears and re-enables ...
        assert!(!flags[4]);
        assert!(ep.log[4].status & plant_status::ACTUATORS_ENABLED != 0);
        // ... the count never goes back ...
        assert!(
            ep.log
                .windows(2)
                .all(|w| w[1].watchdog_trips >= w[0].watchdog_trips)
        );
        // ... and the silence after it trips again.
        assert!(*flags.last().unwrap());
        assert!(ep.log.windows(2).all(|w| w[1].stamp_ns > w[0].stamp_ns));
    }

    #[test]
    fn a_late_catch_up_goes_safe_at_the_period_that_ends_past_the_timeout() {
        // 10 kHz, 5 ms: heard for the period starting at 0; a wake-up 30 ms
        // late catches up on 300 periods without a command.
        let timing = Timing::new(Pacing::Realtime, 10_000.0, 0.005).unwrap();
        let mut c = Contract::new(&timing);
        let mut hw = Probe::default();
        let cmd = Command {
            seq: 1,
            enable: 1,
            ..Command::default()
        };
        c.command(&mut hw, &cmd, 0).unwrap();
        c.change_at = None; // the command's own read is past
        c.check_periods(&mut hw, 100_000, 300).unwrap();
        // Periods starting at 0.1 .. 4.9 ms end within 5 ms: 49 driven.
        assert_eq!(c.change_at, Some(49));
        assert!(c.tripped() && !hw.on);
        // A new command at a late wake-up drives every period due.
        let next = Command { seq: 2, ..cmd };
        c.command(&mut hw, &next, 40_000_000).unwrap();
        assert_eq!(c.change_at, Some(0));
        assert!(!c.tripped() && hw.on);
    }

    #[test]
    fn the_watchdog_wakes_the_loop_before_a_later_deadline() {
        assert_eq!(next_wake(Some(15), 20), 15);
        assert_eq!(next_wake(Some(25), 20), 20);
        assert_eq!(next_wake(None, 20), 20);
        // An expiry already past: wake at once (the sleep returns).
        assert_eq!(next_wake(Some(3), 20), 3);
    }

    #[test]
    fn stop_goes_safe_and_publishes_a_last_sample() {
        let timing = Timing::new(Pacing::Lockstep, 1000.0, 0.005).unwrap();
        let signals = RunSignals::default();
        struct Stopper<'a> {
            inner: Loop,
            signals: &'a RunSignals,
        }
        impl Endpoint for Stopper<'_> {
            type Error = core::convert::Infallible;
            fn read_command(&mut self) -> Result<Option<Command>, Self::Error> {
                self.inner.read_command()
            }
            fn publish(&mut self, m: &Measurement) -> Result<(), Self::Error> {
                if m.seq == 5 {
                    self.signals.stop.store(true, Ordering::Relaxed);
                }
                self.inner.publish(m)
            }
        }
        let mut hw = Probe::default();
        let mut ep = Stopper {
            inner: Loop {
                inbox: VecDeque::new(),
                log: Vec::new(),
                enable_from: 1,
                next: 0,
            },
            signals: &signals,
        };
        let s = run(&mut hw, &mut ep, &timing, &signals).unwrap();
        assert_eq!(s.end, RunEnd::Stopped);
        let last = ep.inner.log.last().unwrap();
        assert_eq!(last.seq, 6);
        assert!(last.status & plant_status::ACTUATORS_ENABLED == 0);
        assert!(!hw.on);
        assert_eq!(hw.safe, 2, "at start and at stop");
    }

    #[test]
    fn timing_bounds_are_the_protocols() {
        assert!(Timing::new(Pacing::Realtime, 10_000.0, 0.005).is_ok());
        assert_eq!(
            Timing::new(Pacing::Realtime, 10_000.0, 0.05),
            Err(TimingError::Watchdog { timeout_s: 0.05 })
        );
        assert_eq!(
            Timing::new(Pacing::Realtime, 10_000.0, 0.01),
            Err(TimingError::Watchdog { timeout_s: 0.01 })
        );
        assert!(matches!(
            Timing::new(Pacing::Realtime, 50.0, 0.005),
            Err(TimingError::Rate { .. })
        ));
        assert!(matches!(
            Timing::new(Pacing::Realtime, f64::NAN, 0.005),
            Err(TimingError::Rate { .. })
        ));
        assert!(
            TimingError::Watchdog { timeout_s: 0.05 }
                .to_string()
                .contains("less than 0.01 s")
        );
        // Real time needs a timeout of at least one period; lockstep not.
        assert!(matches!(
            Timing::new(Pacing::Realtime, 100.0, 0.005),
            Err(TimingError::WatchdogBelowPeriod { .. })
        ));
        assert!(Timing::new(Pacing::Lockstep, 100.0, 0.005).is_ok());
    }
}
