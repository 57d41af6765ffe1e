//! Real-time infrastructure for the controller thread (Linux only).
//!
//! A 10 kHz loop leaves 100 µs per cycle, so anything that can stall the
//! thread for tens of microseconds — a page fault, a heap lock, a log line,
//! a preemption by a normal-priority task — must be moved out of the cycle
//! or made impossible before the loop starts. This module holds the pieces
//! that do that, and the ones that *measure* that it worked:
//!
//! - [`setup`]: `mlockall`, heap and stack prefaulting, `SCHED_FIFO` and CPU
//!   affinity for the calling thread, with a per-step report so that a
//!   container without privileges degrades with warnings instead of failing.
//! - [`clock`]: a periodic clock sleeping to absolute `CLOCK_MONOTONIC`
//!   deadlines; overruns skip whole periods and keep the phase.
//! - [`stats`]: preallocated latency and phase histograms, percentiles for
//!   [`crate::protocol::ControllerStatus`] and an exit summary.
//! - [`alloc`]: a counting global allocator with a per-thread "RT section"
//!   flag that can make any allocation inside the cycle fatal (STYLE.md §5).
//! - [`events`]: fixed-size event records pushed through a lock-free SPSC
//!   queue to a logger thread, which throttles repeated warnings (STYLE.md §8).
//!
//! Everything called every cycle ([`clock::PeriodicClock::wait_next`],
//! [`stats::RtStats::record_tick`], [`events::EventQueue::push`], …) is free
//! of allocation, locks, formatting and I/O other than the sleep itself; the
//! test binary `tests/counting_alloc.rs` checks the allocation part.

pub mod alloc;
pub mod clock;
pub mod events;
pub mod setup;
pub mod stats;

pub use clock::{PeriodicClock, Tick, now_ns};
pub use events::{EventCode, EventLevel, EventLogger, EventQueue, EventReceiver, RtEvent};
pub use setup::{RtReport, RtSetup, RtSetupError, RtStep, StepOutcome};
pub use stats::{PhaseTimes, RtStats, StatsSummary};
