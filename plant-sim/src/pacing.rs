//! Pacing: how plant time relates to commands and to the wall clock — the
//! driver kit's loop ([`flexlink_driver::run`]) around the simulated
//! hardware ([`crate::hardware::SimHardware`]).
//!
//! - **Lockstep** (the default, deterministic): once the controller is
//!   connected, publish the initial sample (seq 1, t = 0); then for every
//!   command received advance exactly one control period with that command
//!   held and publish the next sample. Plant time never depends on the wall
//!   clock, so two runs with the same commands are bit-identical, and the
//!   plant runs as fast as the controller answers.
//! - **Realtime**: wall-clock paced at the control rate against absolute
//!   deadlines. Each period takes the newest command (or holds the last
//!   one), integrates and publishes. After a late wake-up every period
//!   whose deadline has passed is integrated (command held) and one sample
//!   is published, so plant time stays locked to the clock, `seq` still
//!   counts samples (+1 each) and `stamp_ns` shows the gap; the late
//!   periods are counted, never hidden. The kit's watchdog zeroes the
//!   actuators when commands stop for `plant.watchdog_timeout`.
//!
//! The I/O is the kit's [`Endpoint`] trait, so this loop runs the same over
//! iceoryx2 (in `main.rs`) and over an in-memory queue in the tests.

use core::convert::Infallible;
use core::fmt;

pub use flexlink_driver::{Endpoint, Pacing, RunEnd, RunSignals, RunSummary, Timing, TimingError};

use crate::hardware::SimHardware;
use crate::plant::Plant;

/// Why a run failed.
#[derive(Debug, Clone, PartialEq)]
pub enum RunError<E> {
    /// The plant's period or watchdog timeout is outside the protocol's
    /// bounds.
    Timing(TimingError),
    /// The transport failed (the simulated hardware cannot).
    Run(flexlink_driver::RunError<Infallible, E>),
}

impl<E: fmt::Display> fmt::Display for RunError<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Timing(e) => write!(f, "{e}"),
            Self::Run(e) => write!(f, "{e}"),
        }
    }
}

impl<E: fmt::Debug + fmt::Display> std::error::Error for RunError<E> {}

/// The kit's timing for `plant`: its period and watchdog timeout.
pub fn timing(plant: &Plant, pacing: Pacing) -> Result<Timing, TimingError> {
    Timing::from_ns(pacing, plant.period_ns(), plant.watchdog_timeout_ns())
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
    let timing = timing(plant, pacing).map_err(RunError::Timing)?;
    let mut hw = SimHardware::new(plant);
    flexlink_driver::run(&mut hw, ep, &timing, signals).map_err(RunError::Run)
}
