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
//!   container without privileges degrades with warnings instead of failing
//!   (the code is the protocol crate's `flexlink_protocol::rt`, which the
//!   driver kit runs too; `RtConfig::setup` of the model crate maps `[rt]` onto it).
//! - [`clock`]: a periodic clock sleeping to absolute `CLOCK_MONOTONIC`
//!   deadlines; overruns skip whole periods and keep the phase.
//! - [`stats`]: preallocated latency and phase histograms, percentiles for
//!   [`crate::protocol::ControllerStatus`] and an exit summary.
//! - [`alloc`]: a counting global allocator with a per-thread "RT section"
//!   flag that can make any allocation inside the cycle fatal (STYLE.md §5).
//! - [`pm_qos`]: the `/dev/cpu_dma_latency` hold (no deep C-states while
//!   the daemon runs); [`affinity`]: the non-RT threads' CPUs (also the
//!   protocol crate's);
//!   [`preflight`]: the wake-up latency check before any output.
//! - [`events`]: fixed-size event records pushed through a lock-free SPSC
//!   queue to a logger thread, which throttles repeated warnings (STYLE.md §8).
//!
//! Everything called every cycle ([`flexlink_protocol::clock::PeriodicClock::wait_next`],
//! [`stats::RtStats::record_tick`], [`events::EventQueue::push`], …) is free
//! of allocation, locks, formatting and I/O other than the sleep itself; the
//! test binary `tests/counting_alloc.rs` checks the allocation part.
//!
//! # Wiring (sketch of the daemon's RT thread)
//!
//! ```no_run
//! use flexlink::protocol::clock::{PeriodicClock, now_ns};
//! use flexlink::rt::{alloc, events, PhaseTimes, RtSetup, RtStats};
//! use flexlink::telemetry::{CycleRecord, CycleTiming, Recorder, RecordingInfo};
//!
//! let (mut recorder, mut sink) =
//!     Recorder::start("run.mcap", &RecordingInfo::default(), 10_000).unwrap();
//! let (mut ev, rx) = events::event_queue::<flexlink::runtime::LoopEvent>(1024);
//! let mut logger = events::EventLogger::spawn(rx).unwrap();
//! let rt = std::thread::spawn(move || {
//!     let report = RtSetup { lock_memory: true, priority: 80, ..RtSetup::default() }
//!         .apply()
//!         .unwrap();
//!     for f in report.failures() {
//!         eprintln!("warning: {f}"); // the daemon uses tracing::warn!
//!     }
//!     let mut clock = PeriodicClock::new(100_000).unwrap(); // 10 kHz
//!     let mut stats = RtStats::new(clock.period_ns());
//!     for _ in 0..30_000 {
//!         let tick = clock.wait_next();
//!         alloc::enter_rt_section();
//!         if tick.missed > 0 {
//!             ev.overrun(tick.cycle, tick.missed);
//!         }
//!         let t0 = now_ns();
//!         // read … compute … write …
//!         let t1 = now_ns();
//!         let phases = PhaseTimes { read_ns: 0, compute_ns: t1 - t0, write_ns: 0 };
//!         stats.record_tick(&tick);
//!         stats.record_phases(&phases);
//!         sink.push(&CycleRecord {
//!             cycle: tick.cycle,
//!             time_ns: tick.woke_ns,
//!             timing: CycleTiming {
//!                 wake_latency_ns: tick.latency_ns,
//!                 read_ns: phases.read_ns,
//!                 compute_ns: phases.compute_ns,
//!                 write_ns: phases.write_ns,
//!                 ..CycleTiming::default()
//!             },
//!             ..CycleRecord::default()
//!         });
//!         alloc::leave_rt_section();
//!     }
//!     stats.summary()
//! });
//! let summary = rt.join().unwrap();
//! println!("{summary}"); // formatted off the RT thread
//! recorder.finish().unwrap();
//! logger.stop();
//! ```

pub mod affinity;
pub mod alloc;
pub mod events;
pub mod pm_qos;
pub mod preflight;
pub mod setup;
pub mod stats;

/// The periodic clock and `CLOCK_MONOTONIC` are the protocol crate's
/// ([`flexlink_protocol::clock`]), shared with the driver kit and the
/// simulator.
pub use events::{EventLevel, EventLogger, EventQueue, EventReceiver, Loggable, RtEvent};
pub use setup::{RtReport, RtSetup, RtSetupError, RtStep, StepOutcome};
pub use stats::{PhaseTimes, RtStats, StatsSummary};
