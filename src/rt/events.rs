//! Events from the RT thread, logged by a non-RT thread with throttling.
//!
//! The RT thread may not format or log (STYLE.md §8), but operators must
//! still hear about overruns and other rare conditions. So the RT thread
//! pushes fixed-size [`RtEvent`] records into a lock-free, wait-free SPSC
//! ring ([`rtrb`], allocated once); a full ring drops the event and counts
//! it. An [`EventLogger`] thread drains the ring and logs through
//! `tracing`. Repeated warnings are throttled by [`EventThrottle`]: at most
//! one line per event kind per interval (1 s by default), the first one at
//! once and later ones carrying the count since the last line — ros2_control
//! users know how overrun spam drowns a log.
//!
//! Other modules define their own events as [`EventCode`] constants (a
//! `u32` code, a name, a level and whether to throttle) and hand the list
//! to the logger; the RT side sends them with [`EventQueue::code`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

use super::clock::now_ns;

/// One event record from the RT thread: `Copy`, fixed size, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RtEvent {
    /// A cycle overran and the clock skipped `missed` periods before tick
    /// `cycle`.
    Overrun {
        /// The tick number after the skip.
        cycle: u64,
        /// Periods skipped.
        missed: u64,
    },
    /// An event defined by another module through an [`EventCode`].
    Code {
        /// The [`EventCode::code`].
        code: u32,
        /// The tick number it happened in.
        cycle: u64,
        /// An integer argument (flags, a sequence number…), meaning per code.
        arg: u64,
        /// A physical value (SI units), meaning per code.
        value: f64,
    },
}

/// How loud an event is logged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventLevel {
    /// `tracing::error!`.
    Error,
    /// `tracing::warn!`.
    Warn,
    /// `tracing::info!`.
    Info,
    /// `tracing::debug!`.
    Debug,
}

/// The description of a `u32`-coded event, defined by the module that
/// sends it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventCode {
    /// The code carried in [`RtEvent::Code`]; unique in one catalog.
    pub code: u32,
    /// What happened, as logged (e.g. `"measurement rejected"`).
    pub name: &'static str,
    /// The log level.
    pub level: EventLevel,
    /// Throttle to one line per interval (for events that can repeat every
    /// cycle); `false` logs every occurrence (for rare ones, such as mode
    /// changes).
    pub throttle: bool,
}

/// Creates the queue: the RT-side [`EventQueue`] and the [`EventReceiver`]
/// for the logger. `capacity` events fit (at least 1); allocation happens
/// here only.
pub fn event_queue(capacity: usize) -> (EventQueue, EventReceiver) {
    let (producer, consumer) = rtrb::RingBuffer::new(capacity.max(1));
    let dropped = Arc::new(AtomicU64::new(0));
    (
        EventQueue {
            producer,
            dropped: Arc::clone(&dropped),
        },
        EventReceiver { consumer, dropped },
    )
}

/// The RT side of the event queue. Every method is wait-free and never
/// allocates.
#[derive(Debug)]
pub struct EventQueue {
    producer: rtrb::Producer<RtEvent>,
    dropped: Arc<AtomicU64>,
}

impl EventQueue {
    /// Pushes an event; if the queue is full it is dropped and counted.
    /// Returns whether it was queued.
    #[inline]
    pub fn push(&mut self, event: RtEvent) -> bool {
        if self.producer.push(event).is_ok() {
            true
        } else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// Pushes [`RtEvent::Overrun`].
    #[inline]
    pub fn overrun(&mut self, cycle: u64, missed: u64) -> bool {
        self.push(RtEvent::Overrun { cycle, missed })
    }

    /// Pushes [`RtEvent::Code`].
    #[inline]
    pub fn code(&mut self, code: u32, cycle: u64, arg: u64, value: f64) -> bool {
        self.push(RtEvent::Code {
            code,
            cycle,
            arg,
            value,
        })
    }

    /// Events dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The consumer side of the event queue.
#[derive(Debug)]
pub struct EventReceiver {
    consumer: rtrb::Consumer<RtEvent>,
    dropped: Arc<AtomicU64>,
}

impl EventReceiver {
    /// Takes the oldest queued event.
    pub fn pop(&mut self) -> Option<RtEvent> {
        self.consumer.pop().ok()
    }

    /// Events the RT side dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// One line for the log, produced by [`EventThrottle`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LogEntry {
    /// Overruns since the last overrun line.
    Overrun {
        /// Overrun events summarised by this line (≥ 1).
        count: u64,
        /// Periods missed over those events.
        missed: u64,
        /// Tick number of the latest one.
        last_cycle: u64,
        /// Time since the previous overrun line [ns]; `None` for the first.
        since_ns: Option<u64>,
    },
    /// Coded events since the last line for this code.
    Code {
        /// The event's description (name `"unknown event"` and level Warn
        /// for a code missing from the catalog).
        spec: EventCode,
        /// Occurrences summarised by this line (≥ 1).
        count: u64,
        /// Tick number of the latest occurrence.
        last_cycle: u64,
        /// Its integer argument.
        arg: u64,
        /// Its value.
        value: f64,
    },
    /// Events lost because the queue was full.
    QueueDrops {
        /// Newly dropped since the last such line.
        dropped: u64,
    },
}

impl LogEntry {
    /// The level to log at.
    pub fn level(&self) -> EventLevel {
        match self {
            Self::Overrun { .. } | Self::QueueDrops { .. } => EventLevel::Warn,
            Self::Code { spec, .. } => spec.level,
        }
    }
}

impl core::fmt::Display for LogEntry {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            Self::Overrun {
                count: 1,
                missed,
                last_cycle,
                since_ns: None,
            } => write!(
                f,
                "RT overrun before cycle {last_cycle}: {missed} period(s) skipped"
            ),
            Self::Overrun {
                count,
                missed,
                last_cycle,
                since_ns,
            } => write!(
                f,
                "{count} RT overrun(s) in the last {:.1} s, {missed} period(s) skipped, \
                 latest before cycle {last_cycle}",
                since_ns.unwrap_or(0) as f64 * 1e-9
            ),
            Self::Code {
                spec,
                count,
                last_cycle,
                arg,
                value,
            } => {
                if spec.name == UNKNOWN_NAME {
                    write!(f, "unknown RT event code {}", spec.code)?;
                } else {
                    write!(f, "{}", spec.name)?;
                }
                write!(f, " at cycle {last_cycle} (arg {arg}, value {value})")?;
                if count > 1 {
                    write!(f, ", {count} times since the last report")?;
                }
                Ok(())
            }
            Self::QueueDrops { dropped } => {
                write!(f, "RT event queue full: {dropped} event(s) lost")
            }
        }
    }
}

const UNKNOWN_NAME: &str = "unknown event";

#[derive(Debug, Clone, Copy, Default)]
struct Gate {
    last_emit_ns: Option<u64>,
    pending: u64,
    pending_missed: u64,
    last_cycle: u64,
    last_arg: u64,
    last_value: f64,
}

impl Gate {
    /// Whether a line may go out at `now`.
    fn open(&self, now_ns: u64, interval_ns: u64) -> bool {
        match self.last_emit_ns {
            None => true,
            Some(t) => now_ns.saturating_sub(t) >= interval_ns,
        }
    }
}

/// The pure throttling logic of the logger, with injected time.
#[derive(Debug, Clone)]
pub struct EventThrottle {
    interval_ns: u64,
    overrun: Gate,
    catalog: Vec<EventCode>,
    gates: Vec<Gate>,
    unknown: Gate,
    unknown_code: u32,
    reported_drops: u64,
}

impl EventThrottle {
    /// Throttling at most one line per kind per `interval_ns`, for the
    /// coded events in `catalog`.
    pub fn new(catalog: &[EventCode], interval_ns: u64) -> Self {
        Self {
            interval_ns,
            overrun: Gate::default(),
            catalog: catalog.to_vec(),
            gates: vec![Gate::default(); catalog.len()],
            unknown: Gate::default(),
            unknown_code: 0,
            reported_drops: 0,
        }
    }

    /// Takes one event at time `now_ns`; returns the line to log now, if any.
    pub fn on_event(&mut self, event: RtEvent, now_ns: u64) -> Option<LogEntry> {
        let interval = self.interval_ns;
        match event {
            RtEvent::Overrun { cycle, missed } => {
                let g = &mut self.overrun;
                g.pending += 1;
                g.pending_missed += missed;
                g.last_cycle = cycle;
                if g.open(now_ns, interval) {
                    Some(emit_overrun(g, now_ns))
                } else {
                    None
                }
            }
            RtEvent::Code {
                code,
                cycle,
                arg,
                value,
            } => {
                let (spec, g) = match self.catalog.iter().position(|c| c.code == code) {
                    Some(i) => (self.catalog[i], &mut self.gates[i]),
                    None => {
                        self.unknown_code = code;
                        (unknown_spec(code), &mut self.unknown)
                    }
                };
                g.pending += 1;
                g.last_cycle = cycle;
                g.last_arg = arg;
                g.last_value = value;
                if !spec.throttle || g.open(now_ns, interval) {
                    Some(emit_code(spec, g, now_ns))
                } else {
                    None
                }
            }
        }
    }

    /// Reports queue drops not yet reported (`total` is the receiver's
    /// running count).
    pub fn on_drops(&mut self, total: u64) -> Option<LogEntry> {
        if total > self.reported_drops {
            let dropped = total - self.reported_drops;
            self.reported_drops = total;
            Some(LogEntry::QueueDrops { dropped })
        } else {
            None
        }
    }

    /// Emits the summaries whose interval has passed at `now_ns`.
    pub fn flush_due(&mut self, now_ns: u64, out: &mut impl FnMut(LogEntry)) {
        self.flush(Some(now_ns), now_ns, out);
    }

    /// Emits every pending summary regardless of the interval (at shutdown).
    pub fn flush_all(&mut self, now_ns: u64, out: &mut impl FnMut(LogEntry)) {
        self.flush(None, now_ns, out);
    }

    fn flush(&mut self, due_at: Option<u64>, now_ns: u64, out: &mut impl FnMut(LogEntry)) {
        let interval = self.interval_ns;
        let ready = |g: &Gate| g.pending > 0 && due_at.is_none_or(|t| g.open(t, interval));
        if ready(&self.overrun) {
            out(emit_overrun(&mut self.overrun, now_ns));
        }
        for (spec, g) in self.catalog.iter().zip(self.gates.iter_mut()) {
            if ready(g) {
                out(emit_code(*spec, g, now_ns));
            }
        }
        if ready(&self.unknown) {
            out(emit_code(
                unknown_spec(self.unknown_code),
                &mut self.unknown,
                now_ns,
            ));
        }
    }
}

fn unknown_spec(code: u32) -> EventCode {
    EventCode {
        code,
        name: UNKNOWN_NAME,
        level: EventLevel::Warn,
        throttle: true,
    }
}

fn emit_overrun(g: &mut Gate, now_ns: u64) -> LogEntry {
    let e = LogEntry::Overrun {
        count: g.pending,
        missed: g.pending_missed,
        last_cycle: g.last_cycle,
        since_ns: g.last_emit_ns.map(|t| now_ns.saturating_sub(t)),
    };
    g.pending = 0;
    g.pending_missed = 0;
    g.last_emit_ns = Some(now_ns);
    e
}

fn emit_code(spec: EventCode, g: &mut Gate, now_ns: u64) -> LogEntry {
    let e = LogEntry::Code {
        spec,
        count: g.pending,
        last_cycle: g.last_cycle,
        arg: g.last_arg,
        value: g.last_value,
    };
    g.pending = 0;
    g.last_emit_ns = Some(now_ns);
    e
}

/// Logs an entry through `tracing` at its level (target `flexlink::rt`).
pub fn log_with_tracing(entry: LogEntry) {
    match entry.level() {
        EventLevel::Error => tracing::error!(target: "flexlink::rt", "{entry}"),
        EventLevel::Warn => tracing::warn!(target: "flexlink::rt", "{entry}"),
        EventLevel::Info => tracing::info!(target: "flexlink::rt", "{entry}"),
        EventLevel::Debug => tracing::debug!(target: "flexlink::rt", "{entry}"),
    }
}

/// The default throttle interval: one line per event kind per second.
pub const DEFAULT_INTERVAL_NS: u64 = 1_000_000_000;
/// How often the logger thread polls the queue [ns].
pub const POLL_INTERVAL_NS: u64 = 20_000_000;

/// A non-RT thread that drains an [`EventReceiver`] and logs.
///
/// Stopping it ([`EventLogger::stop`] or drop) drains the queue and flushes
/// every pending summary, so no count is lost at shutdown.
#[derive(Debug)]
pub struct EventLogger {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl EventLogger {
    /// Spawns the logger thread, logging through `tracing` with the default
    /// 1 s throttle.
    pub fn spawn(receiver: EventReceiver, catalog: &[EventCode]) -> std::io::Result<Self> {
        Self::spawn_with(
            receiver,
            EventThrottle::new(catalog, DEFAULT_INTERVAL_NS),
            log_with_tracing,
        )
    }

    /// Spawns the logger thread with a given throttle and output `sink`.
    pub fn spawn_with(
        mut receiver: EventReceiver,
        mut throttle: EventThrottle,
        mut sink: impl FnMut(LogEntry) + Send + 'static,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let stop_flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("flexlink-events".into())
            .spawn(move || {
                loop {
                    let stopping = stop_flag.load(Ordering::Acquire);
                    while let Some(ev) = receiver.pop() {
                        if let Some(line) = throttle.on_event(ev, now_ns()) {
                            sink(line);
                        }
                    }
                    if let Some(line) = throttle.on_drops(receiver.dropped()) {
                        sink(line);
                    }
                    if stopping {
                        throttle.flush_all(now_ns(), &mut sink);
                        return;
                    }
                    throttle.flush_due(now_ns(), &mut sink);
                    std::thread::park_timeout(std::time::Duration::from_nanos(POLL_INTERVAL_NS));
                }
            })?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Drains the queue, flushes pending summaries and joins the thread.
    /// Idempotent.
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            // A panic in the sink has already been reported by the panic hook.
            let _ = t.join();
        }
    }
}

impl Drop for EventLogger {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;
    const REJECT: EventCode = EventCode {
        code: 7,
        name: "measurement rejected",
        level: EventLevel::Warn,
        throttle: true,
    };
    const MODE: EventCode = EventCode {
        code: 8,
        name: "mode change",
        level: EventLevel::Info,
        throttle: false,
    };

    #[test]
    fn first_overrun_logs_at_once_then_one_line_per_second_with_count() {
        let mut t = EventThrottle::new(&[], S);
        let first = t.on_event(
            RtEvent::Overrun {
                cycle: 10,
                missed: 2,
            },
            5 * S,
        );
        assert_eq!(
            first,
            Some(LogEntry::Overrun {
                count: 1,
                missed: 2,
                last_cycle: 10,
                since_ns: None
            })
        );
        // 100 more within the next second: silent.
        for i in 0..100 {
            let now = 5 * S + 1 + i * (S / 200);
            assert_eq!(
                t.on_event(
                    RtEvent::Overrun {
                        cycle: 11 + i,
                        missed: 1
                    },
                    now
                ),
                None
            );
        }
        let mut out = Vec::new();
        t.flush_due(5 * S + S / 2, &mut |e| out.push(e));
        assert!(out.is_empty());
        // After the second: one line carrying all 100.
        t.flush_due(6 * S, &mut |e| out.push(e));
        assert_eq!(
            out,
            vec![LogEntry::Overrun {
                count: 100,
                missed: 100,
                last_cycle: 110,
                since_ns: Some(S)
            }]
        );
        // Nothing pending: nothing more.
        out.clear();
        t.flush_due(20 * S, &mut |e| out.push(e));
        assert!(out.is_empty());
        let line = LogEntry::Overrun {
            count: 100,
            missed: 100,
            last_cycle: 110,
            since_ns: Some(S),
        }
        .to_string();
        assert!(
            line.starts_with("100 RT overrun(s) in the last 1.0 s"),
            "{line}"
        );
    }

    #[test]
    fn an_event_after_the_interval_carries_the_pending_ones() {
        let mut t = EventThrottle::new(&[], S);
        t.on_event(
            RtEvent::Overrun {
                cycle: 1,
                missed: 1,
            },
            0,
        );
        assert_eq!(
            t.on_event(
                RtEvent::Overrun {
                    cycle: 2,
                    missed: 3
                },
                S / 2
            ),
            None
        );
        let e = t.on_event(
            RtEvent::Overrun {
                cycle: 3,
                missed: 1,
            },
            2 * S,
        );
        assert_eq!(
            e,
            Some(LogEntry::Overrun {
                count: 2,
                missed: 4,
                last_cycle: 3,
                since_ns: Some(2 * S)
            })
        );
    }

    #[test]
    fn codes_throttle_per_code_and_unthrottled_always_log() {
        let mut t = EventThrottle::new(&[REJECT, MODE], S);
        let ev = |code, cycle| RtEvent::Code {
            code,
            cycle,
            arg: cycle * 10,
            value: 0.5,
        };
        assert!(t.on_event(ev(7, 1), 0).is_some());
        assert!(t.on_event(ev(7, 2), 1).is_none());
        assert!(t.on_event(ev(7, 3), 2).is_none());
        // A different code has its own gate, and mode changes never throttle.
        assert!(t.on_event(ev(8, 4), 3).is_some());
        assert!(t.on_event(ev(8, 5), 4).is_some());
        let mut out = Vec::new();
        t.flush_all(5, &mut |e| out.push(e));
        assert_eq!(
            out,
            vec![LogEntry::Code {
                spec: REJECT,
                count: 2,
                last_cycle: 3,
                arg: 30,
                value: 0.5
            }]
        );
        // Unknown codes are reported, not lost.
        let u = t.on_event(ev(99, 6), 10).unwrap();
        assert_eq!(u.level(), EventLevel::Warn);
        assert!(
            u.to_string()
                .starts_with("unknown RT event code 99 at cycle 6")
        );
    }

    #[test]
    fn queue_drops_are_counted_and_reported_once() {
        let (mut q, rx) = event_queue(2);
        assert!(q.overrun(1, 1));
        assert!(q.overrun(2, 1));
        assert!(!q.overrun(3, 1));
        assert_eq!(q.dropped(), 1);
        let mut t = EventThrottle::new(&[], S);
        assert_eq!(
            t.on_drops(rx.dropped()),
            Some(LogEntry::QueueDrops { dropped: 1 })
        );
        assert_eq!(t.on_drops(rx.dropped()), None);
    }

    #[test]
    fn logger_thread_drains_and_flushes_on_stop() {
        let (mut q, rx) = event_queue(64);
        let (tx, lines) = std::sync::mpsc::channel();
        // A 1-hour interval: only the first overrun can go out before stop.
        let mut logger =
            EventLogger::spawn_with(rx, EventThrottle::new(&[REJECT], 3600 * S), move |e| {
                let _ = tx.send(e);
            })
            .unwrap();
        for c in 0..10 {
            q.overrun(c, 1);
        }
        q.code(7, 42, 1, 2.0);
        logger.stop();
        logger.stop(); // idempotent
        let got: Vec<LogEntry> = lines.try_iter().collect();
        let overrun_total: u64 = got
            .iter()
            .map(|e| match e {
                LogEntry::Overrun { count, .. } => *count,
                _ => 0,
            })
            .sum();
        assert_eq!(overrun_total, 10, "{got:?}");
        assert!(got.iter().any(|e| matches!(
            e,
            LogEntry::Code { spec, last_cycle: 42, .. } if spec.code == 7
        )));
    }
}
