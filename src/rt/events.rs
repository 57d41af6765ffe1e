//! Events from the RT thread, logged by a non-RT thread with throttling.
//!
//! The RT thread may not format or log (STYLE.md §8), but operators must
//! still hear about overruns and other rare conditions. So the RT thread
//! pushes fixed-size [`RtEvent`] records into a lock-free, wait-free SPSC
//! ring ([`rtrb`], allocated once); a full ring drops the event and counts
//! it. An [`EventLogger`] thread drains the ring and logs through
//! `tracing`. Repeated warnings are throttled by [`EventThrottle`]: at most
//! one line per event class per interval (1 s by default), the first one at
//! once and later ones carrying the count since the last line — ros2_control
//! users know how overrun spam drowns a log.
//!
//! The events of the module that owns the loop travel as they are: the
//! ring is generic over a [`Loggable`] type (the control loop's is
//! `flexlink::runtime::LoopEvent`, which carries the supervisor's typed
//! events whole), so the logger formats what happened from the values
//! themselves, never from a code and an integer argument. A `Loggable`
//! says its own level and throttle class and formats itself, on the logger
//! thread.

use core::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

use crate::protocol::clock::now_ns;

/// One event record from the RT thread: `Copy`, fixed size, no heap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RtEvent<E> {
    /// A cycle overran and the clock skipped `missed` periods before tick
    /// `cycle`.
    Overrun {
        /// The tick number after the skip.
        cycle: u64,
        /// Periods skipped.
        missed: u64,
    },
    /// An event of the loop's owner, whole.
    Event {
        /// The tick number it happened in.
        cycle: u64,
        /// What happened.
        event: E,
    },
}

/// An event type that can travel through the ring and be logged: `Copy`
/// (no heap), and it knows its level, its throttle class and its text.
pub trait Loggable: Copy + Send + fmt::Display + 'static {
    /// The number of throttle classes ([`Loggable::class`] is below it).
    const CLASSES: usize;
    /// The log level.
    fn level(&self) -> EventLevel;
    /// The throttle class: events of one class share one gate (at most one
    /// line per interval, carrying the count); `None` logs every
    /// occurrence (for rare events such as mode changes).
    fn class(&self) -> Option<usize>;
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

/// Creates the queue: the RT-side [`EventQueue`] and the [`EventReceiver`]
/// for the logger. `capacity` events fit (at least 1); allocation happens
/// here only.
pub fn event_queue<E>(capacity: usize) -> (EventQueue<E>, EventReceiver<E>) {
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
pub struct EventQueue<E> {
    producer: rtrb::Producer<RtEvent<E>>,
    dropped: Arc<AtomicU64>,
}

impl<E> EventQueue<E> {
    /// Pushes an event; if the queue is full it is dropped and counted.
    /// Returns whether it was queued.
    #[inline]
    pub fn push(&mut self, event: RtEvent<E>) -> bool {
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

    /// Pushes [`RtEvent::Event`].
    #[inline]
    pub fn event(&mut self, cycle: u64, event: E) -> bool {
        self.push(RtEvent::Event { cycle, event })
    }

    /// Events dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The consumer side of the event queue.
#[derive(Debug)]
pub struct EventReceiver<E> {
    consumer: rtrb::Consumer<RtEvent<E>>,
    dropped: Arc<AtomicU64>,
}

impl<E> EventReceiver<E> {
    /// Takes the oldest queued event.
    pub fn pop(&mut self) -> Option<RtEvent<E>> {
        self.consumer.pop().ok()
    }

    /// Events the RT side dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// One line for the log, produced by [`EventThrottle`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LogEntry<E> {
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
    /// Events of one class since the last line for it.
    Event {
        /// The latest of them, whole.
        event: E,
        /// Occurrences summarised by this line (≥ 1).
        count: u64,
        /// Tick number of the latest occurrence.
        last_cycle: u64,
    },
    /// Events lost because the queue was full.
    QueueDrops {
        /// Newly dropped since the last such line.
        dropped: u64,
    },
}

impl<E: Loggable> LogEntry<E> {
    /// The level to log at.
    pub fn level(&self) -> EventLevel {
        match self {
            Self::Overrun { .. } | Self::QueueDrops { .. } => EventLevel::Warn,
            Self::Event { event, .. } => event.level(),
        }
    }
}

impl<E: Loggable> fmt::Display for LogEntry<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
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
            Self::Event {
                event,
                count,
                last_cycle,
            } => {
                write!(f, "{event} [cycle {last_cycle}]")?;
                if count > 1 {
                    write!(f, " ({count} times since the last report)")?;
                }
                Ok(())
            }
            Self::QueueDrops { dropped } => {
                write!(f, "RT event queue full: {dropped} event(s) lost")
            }
        }
    }
}

/// The throttle state of one class.
#[derive(Debug, Clone, Copy)]
struct Gate<E> {
    last_emit_ns: Option<u64>,
    pending: u64,
    pending_missed: u64,
    last_cycle: u64,
    last: Option<E>,
}

impl<E> Default for Gate<E> {
    fn default() -> Self {
        Self {
            last_emit_ns: None,
            pending: 0,
            pending_missed: 0,
            last_cycle: 0,
            last: None,
        }
    }
}

impl<E> Gate<E> {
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
pub struct EventThrottle<E> {
    interval_ns: u64,
    overrun: Gate<E>,
    gates: Vec<Gate<E>>,
    reported_drops: u64,
}

impl<E: Loggable> EventThrottle<E> {
    /// Throttling at most one line per class per `interval_ns`.
    pub fn new(interval_ns: u64) -> Self {
        Self {
            interval_ns,
            overrun: Gate::default(),
            gates: (0..E::CLASSES).map(|_| Gate::default()).collect(),
            reported_drops: 0,
        }
    }

    /// Takes one event at time `now_ns`; returns the line to log now, if any.
    pub fn on_event(&mut self, event: RtEvent<E>, now_ns: u64) -> Option<LogEntry<E>> {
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
            RtEvent::Event { cycle, event } => {
                let Some(g) = event.class().and_then(|c| self.gates.get_mut(c)) else {
                    // Unthrottled: every occurrence is a line of its own.
                    return Some(LogEntry::Event {
                        event,
                        count: 1,
                        last_cycle: cycle,
                    });
                };
                g.pending += 1;
                g.last_cycle = cycle;
                g.last = Some(event);
                if g.open(now_ns, interval) {
                    emit_event(g, now_ns)
                } else {
                    None
                }
            }
        }
    }

    /// Reports queue drops not yet reported (`total` is the receiver's
    /// running count).
    pub fn on_drops(&mut self, total: u64) -> Option<LogEntry<E>> {
        if total > self.reported_drops {
            let dropped = total - self.reported_drops;
            self.reported_drops = total;
            Some(LogEntry::QueueDrops { dropped })
        } else {
            None
        }
    }

    /// Emits the summaries whose interval has passed at `now_ns`.
    pub fn flush_due(&mut self, now_ns: u64, out: &mut impl FnMut(LogEntry<E>)) {
        self.flush(Some(now_ns), now_ns, out);
    }

    /// Emits every pending summary regardless of the interval (at shutdown).
    pub fn flush_all(&mut self, now_ns: u64, out: &mut impl FnMut(LogEntry<E>)) {
        self.flush(None, now_ns, out);
    }

    fn flush(&mut self, due_at: Option<u64>, now_ns: u64, out: &mut impl FnMut(LogEntry<E>)) {
        let interval = self.interval_ns;
        let ready = |g: &Gate<E>| g.pending > 0 && due_at.is_none_or(|t| g.open(t, interval));
        if ready(&self.overrun) {
            out(emit_overrun(&mut self.overrun, now_ns));
        }
        for g in &mut self.gates {
            if ready(g)
                && let Some(e) = emit_event(g, now_ns)
            {
                out(e);
            }
        }
    }
}

fn emit_overrun<E>(g: &mut Gate<E>, now_ns: u64) -> LogEntry<E> {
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

fn emit_event<E: Copy>(g: &mut Gate<E>, now_ns: u64) -> Option<LogEntry<E>> {
    let event = g.last?;
    let e = LogEntry::Event {
        event,
        count: g.pending,
        last_cycle: g.last_cycle,
    };
    g.pending = 0;
    g.last_emit_ns = Some(now_ns);
    Some(e)
}

/// Logs an entry through `tracing` at its level (target `flexlink::rt`).
pub fn log_with_tracing<E: Loggable>(entry: LogEntry<E>) {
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
    pub fn spawn<E: Loggable>(receiver: EventReceiver<E>) -> std::io::Result<Self> {
        Self::spawn_with(
            receiver,
            EventThrottle::new(DEFAULT_INTERVAL_NS),
            log_with_tracing,
        )
    }

    /// Spawns the logger thread with a given throttle and output `sink`.
    pub fn spawn_with<E: Loggable>(
        mut receiver: EventReceiver<E>,
        mut throttle: EventThrottle<E>,
        mut sink: impl FnMut(LogEntry<E>) + Send + 'static,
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

    /// A loop's events: a throttled warning with a value, and a rare one.
    #[derive(Debug, Clone, Copy, PartialEq)]
    enum Ev {
        Rejected { seq: u64 },
        ModeChange,
    }

    impl fmt::Display for Ev {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            match self {
                Self::Rejected { seq } => write!(f, "measurement {seq} rejected"),
                Self::ModeChange => f.write_str("mode change"),
            }
        }
    }

    impl Loggable for Ev {
        const CLASSES: usize = 1;
        fn level(&self) -> EventLevel {
            match self {
                Self::Rejected { .. } => EventLevel::Warn,
                Self::ModeChange => EventLevel::Info,
            }
        }
        fn class(&self) -> Option<usize> {
            match self {
                Self::Rejected { .. } => Some(0),
                Self::ModeChange => None,
            }
        }
    }

    #[test]
    fn first_overrun_logs_at_once_then_one_line_per_second_with_count() {
        let mut t = EventThrottle::<Ev>::new(S);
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
        let line = LogEntry::<Ev>::Overrun {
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
        let mut t = EventThrottle::<Ev>::new(S);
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
    fn events_throttle_per_class_and_unthrottled_always_log() {
        let mut t = EventThrottle::<Ev>::new(S);
        let rej = |cycle: u64| RtEvent::Event {
            cycle,
            event: Ev::Rejected { seq: cycle * 10 },
        };
        let mode = |cycle| RtEvent::Event {
            cycle,
            event: Ev::ModeChange,
        };
        assert!(t.on_event(rej(1), 0).is_some());
        assert!(t.on_event(rej(2), 1).is_none());
        assert!(t.on_event(rej(3), 2).is_none());
        // An unthrottled event always logs.
        assert!(t.on_event(mode(4), 3).is_some());
        assert!(t.on_event(mode(5), 4).is_some());
        let mut out = Vec::new();
        t.flush_all(5, &mut |e| out.push(e));
        // The summary carries the latest event whole, and the count.
        assert_eq!(
            out,
            vec![LogEntry::Event {
                event: Ev::Rejected { seq: 30 },
                count: 2,
                last_cycle: 3,
            }]
        );
        assert_eq!(out[0].level(), EventLevel::Warn);
        assert_eq!(
            out[0].to_string(),
            "measurement 30 rejected [cycle 3] (2 times since the last report)"
        );
    }

    #[test]
    fn queue_drops_are_counted_and_reported_once() {
        let (mut q, rx) = event_queue::<Ev>(2);
        assert!(q.overrun(1, 1));
        assert!(q.overrun(2, 1));
        assert!(!q.overrun(3, 1));
        assert_eq!(q.dropped(), 1);
        let mut t = EventThrottle::<Ev>::new(S);
        assert_eq!(
            t.on_drops(rx.dropped()),
            Some(LogEntry::QueueDrops { dropped: 1 })
        );
        assert_eq!(t.on_drops(rx.dropped()), None);
    }

    #[test]
    fn logger_thread_drains_and_flushes_on_stop() {
        let (mut q, rx) = event_queue::<Ev>(64);
        let (tx, lines) = std::sync::mpsc::channel();
        // A 1-hour interval: only the first overrun can go out before stop.
        let mut logger = EventLogger::spawn_with(rx, EventThrottle::new(3600 * S), move |e| {
            let _ = tx.send(e);
        })
        .unwrap();
        for c in 0..10 {
            q.overrun(c, 1);
        }
        q.event(42, Ev::Rejected { seq: 1 });
        logger.stop();
        logger.stop(); // idempotent
        let got: Vec<LogEntry<Ev>> = lines.try_iter().collect();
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
            LogEntry::Event {
                event: Ev::Rejected { seq: 1 },
                last_cycle: 42,
                ..
            }
        )));
    }
}
