//! `flexlink bench`: measured figures for the real-time claims.
//!
//! - `rt`: wake-up latency of flexlink's own periodic loop (`RtSetup`:
//!   `SCHED_FIFO` + `mlockall`; `PeriodicClock`: absolute deadlines) beside
//!   `cyclictest` (Debian `rt-tests`), the reference for what this kernel and
//!   machine can do, with the same priority and interval in the same run, so
//!   the ratio says how much flexlink's loop adds on top of the platform.
//! - `ipc`: controller↔plant round trip over the real per-cycle services
//!   (`IpcPlantIo` ↔ `IpcPlantEndpoint`, two threads, busy polling) beside a
//!   bare iceoryx2 publish-subscribe ping-pong of the same payload types,
//!   written directly against iceoryx2's API; the ratio is flexlink's
//!   overhead over the transport.
//! - `laws`: the cost of one `Controller::step` with a fresh measurement, for
//!   4 and 8 piezo channels.
//! - `soak`: both processes in real time for minutes, sampled every 10 s
//!   (RSS, CPU, overruns, latency, recorder losses), with the RSS slope and
//!   the worst window.
//!
//! These are benchmarks: they print figures and never pass or fail on them.

mod ipc;
mod laws;
mod rt;
mod soak;

use clap::{Args, Subcommand};

use crate::Failure;

/// `flexlink bench <what>`.
#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchKind,
}

#[derive(Subcommand)]
enum BenchKind {
    /// Wake-up latency of the periodic RT loop beside cyclictest.
    Rt(rt::RtArgs),
    /// Controller↔plant round trip over iceoryx2 beside a bare iceoryx2 ping-pong.
    Ipc(ipc::IpcArgs),
    /// Cost of one controller step (the laws) for 4 and 8 channels.
    Laws(laws::LawsArgs),
    /// Both processes in real time for minutes: RSS, CPU, overruns, latency every 10 s.
    Soak(soak::SoakArgs),
}

/// Runs `flexlink bench …`.
pub fn run(a: &BenchArgs) -> Result<(), Failure> {
    match &a.what {
        BenchKind::Rt(r) => rt::rt(r),
        BenchKind::Ipc(i) => ipc::ipc(i),
        BenchKind::Laws(l) => laws::laws(l),
        BenchKind::Soak(s) => soak::soak(s),
    }
}
