//! An in-process plant link for tests and benchmarks.
//!
//! [`pair`] returns a connected controller side ([`InProcessPlantIo`]) and
//! plant side ([`InProcessEndpoint`]). Each direction is a single-slot,
//! newest-wins mailbox: a writer never waits for the reader, a reader gets
//! the newest value written since its previous read, or nothing. The two
//! halves may live on two threads (both are `Send`), so a test can run the
//! RT loop on one thread and a simulated plant on another without
//! iceoryx2, files in `/tmp` or another process.
//!
//! The mailbox is a classic *triple buffer* and is hand-written here on
//! purpose: it is about 50 lines over one atomic byte, has no dependency,
//! and neither locks nor allocates after [`pair`] returns. (The
//! `triple_buffer` crate does the same, but is not otherwise needed.)

use std::cell::UnsafeCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

use core::convert::Infallible;

use super::{Endpoint, PlantIo};
use crate::protocol::{Command, Measurement};

/// Set in [`Mailbox::back`] when the buffer it names holds a value that
/// the reader has not taken yet.
const FRESH: u8 = 0b100;
/// The buffer index bits of [`Mailbox::back`].
const INDEX: u8 = 0b011;

/// One cache line per buffer, so that the writer's and reader's buffers do
/// not share a line.
#[repr(align(64))]
struct Slot<T>(UnsafeCell<T>);

/// A single-producer, single-consumer, newest-wins mailbox (triple buffer).
///
/// Invariant: the writer's index, the reader's index and the index in
/// `back` are always a permutation of {0, 1, 2}. The writer only touches
/// its own buffer, the reader only its own; they trade buffers through
/// `back` with one atomic swap each. The swap is `AcqRel` on both sides:
/// its release half publishes the writes (or the end of the reads) to the
/// buffer handed over, its acquire half makes the other side's hand-over
/// visible before the buffer taken is touched.
struct Mailbox<T> {
    slots: [Slot<T>; 3],
    back: AtomicU8,
}

// SAFETY: a `Mailbox` is only reachable through one `MailboxWriter` and one
// `MailboxReader` (neither is `Clone`, both need `&mut self`), and by the
// index invariant above they never access the same buffer at the same time;
// buffers change hands only through the `AcqRel` swap on `back`.
unsafe impl<T: Send> Sync for Mailbox<T> {}

/// The writing end of a [`Mailbox`].
struct MailboxWriter<T> {
    shared: Arc<Mailbox<T>>,
    index: u8,
}

/// The reading end of a [`Mailbox`].
struct MailboxReader<T> {
    shared: Arc<Mailbox<T>>,
    index: u8,
}

fn mailbox<T: Copy + Default>() -> (MailboxWriter<T>, MailboxReader<T>) {
    let shared = Arc::new(Mailbox {
        slots: [
            Slot(UnsafeCell::new(T::default())),
            Slot(UnsafeCell::new(T::default())),
            Slot(UnsafeCell::new(T::default())),
        ],
        // Writer owns 0, reader owns 1, buffer 2 is in the middle, not fresh.
        back: AtomicU8::new(2),
    });
    (
        MailboxWriter {
            shared: Arc::clone(&shared),
            index: 0,
        },
        MailboxReader { shared, index: 1 },
    )
}

impl<T: Copy> MailboxWriter<T> {
    /// Stores `value` as the newest one, replacing any unread value.
    fn write(&mut self, value: &T) {
        // SAFETY: by the index invariant, buffer `self.index` belongs to the
        // writer alone until the swap below hands it over.
        unsafe { *self.shared.slots[usize::from(self.index)].0.get() = *value };
        let previous = self.shared.back.swap(self.index | FRESH, Ordering::AcqRel);
        self.index = previous & INDEX;
    }

    /// Whether the reading end still exists.
    fn peer_connected(&self) -> bool {
        Arc::strong_count(&self.shared) > 1
    }
}

impl<T: Copy> MailboxReader<T> {
    /// The newest value written since the previous call, if any.
    fn read(&mut self) -> Option<T> {
        // A relaxed peek is enough to skip the swap when nothing is new; the
        // swap itself carries the ordering that matters.
        if self.shared.back.load(Ordering::Relaxed) & FRESH == 0 {
            return None;
        }
        let previous = self.shared.back.swap(self.index, Ordering::AcqRel);
        self.index = previous & INDEX;
        // SAFETY: the swap took buffer `self.index` out of the middle; the
        // writer will not touch it until a later swap by this reader.
        Some(unsafe { *self.shared.slots[usize::from(self.index)].0.get() })
    }

    /// Whether the writing end still exists.
    fn peer_connected(&self) -> bool {
        Arc::strong_count(&self.shared) > 1
    }
}

/// The controller side of an in-process link; see [`pair`].
pub struct InProcessPlantIo {
    measurements: MailboxReader<Measurement>,
    commands: MailboxWriter<Command>,
}

/// The plant side of an in-process link; see [`pair`].
pub struct InProcessEndpoint {
    measurements: MailboxWriter<Measurement>,
    commands: MailboxReader<Command>,
}

/// Creates a connected (controller side, plant side) pair. This is the
/// only allocation; `read`, `write`, `read_command` and `publish` never
/// allocate, lock or block.
pub fn pair() -> (InProcessPlantIo, InProcessEndpoint) {
    let (m_tx, m_rx) = mailbox::<Measurement>();
    let (c_tx, c_rx) = mailbox::<Command>();
    (
        InProcessPlantIo {
            measurements: m_rx,
            commands: c_tx,
        },
        InProcessEndpoint {
            measurements: m_tx,
            commands: c_rx,
        },
    )
}

impl InProcessPlantIo {
    /// Whether the plant side still exists (it has not been dropped).
    pub fn peer_connected(&self) -> bool {
        self.measurements.peer_connected() && self.commands.peer_connected()
    }
}

impl InProcessEndpoint {
    /// Whether the controller side still exists (it has not been dropped).
    pub fn peer_connected(&self) -> bool {
        self.measurements.peer_connected() && self.commands.peer_connected()
    }
}

impl PlantIo for InProcessPlantIo {
    /// A mailbox in memory cannot fail.
    type Error = Infallible;

    fn read(&mut self) -> Result<Option<Measurement>, Infallible> {
        Ok(self.measurements.read())
    }

    fn write(&mut self, cmd: &Command) -> Result<(), Infallible> {
        self.commands.write(cmd);
        Ok(())
    }
}

impl Endpoint for InProcessEndpoint {
    /// A mailbox in memory cannot fail.
    type Error = Infallible;

    fn read_command(&mut self) -> Result<Option<Command>, Infallible> {
        Ok(self.commands.read())
    }

    fn publish(&mut self, m: &Measurement) -> Result<(), Infallible> {
        self.measurements.write(m);
        Ok(())
    }

    fn peer_connected(&self) -> bool {
        InProcessEndpoint::peer_connected(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A value whose every word is derived from one counter, so that a torn
    /// read (words from two different writes) is detectable.
    #[derive(Clone, Copy, Default)]
    struct Stamped([u64; 16]);

    impl Stamped {
        fn new(n: u64) -> Self {
            let mut words = [0; 16];
            for (i, w) in words.iter_mut().enumerate() {
                *w = n.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(i as u32);
            }
            Self(words)
        }

        fn check(&self) -> u64 {
            let n = self.0[0].wrapping_mul(0xF1DE_83E1_9937_733D); // inverse of the odd constant
            assert_eq!(self.0, Self::new(n).0, "torn read");
            n
        }
    }

    #[test]
    fn inverse_constant_is_right() {
        for n in [0u64, 1, 2, 12345, u64::MAX] {
            assert_eq!(Stamped::new(n).check(), n);
        }
    }

    #[test]
    fn empty_then_newest_wins_then_empty() {
        let (mut tx, mut rx) = mailbox::<Stamped>();
        assert!(rx.read().is_none());
        tx.write(&Stamped::new(1));
        tx.write(&Stamped::new(2));
        tx.write(&Stamped::new(3));
        assert_eq!(rx.read().map(|s| s.check()), Some(3));
        assert!(rx.read().is_none());
        tx.write(&Stamped::new(4));
        assert_eq!(rx.read().map(|s| s.check()), Some(4));
        assert!(rx.read().is_none());
    }

    #[test]
    fn indices_stay_a_permutation() {
        let (mut tx, mut rx) = mailbox::<Stamped>();
        for k in 0..1000u64 {
            for _ in 0..(k % 3) {
                tx.write(&Stamped::new(k));
            }
            if k % 2 == 0 {
                let _ = rx.read();
            }
            let middle = tx.shared.back.load(Ordering::Relaxed) & INDEX;
            let mut seen = [tx.index, rx.index, middle];
            seen.sort_unstable();
            assert_eq!(seen, [0, 1, 2], "cycle {k}");
        }
    }

    #[test]
    fn two_threads_never_tear_and_never_go_backwards() {
        const N: u64 = 200_000;
        let (mut tx, mut rx) = mailbox::<Stamped>();
        let writer = std::thread::spawn(move || {
            for n in 1..=N {
                tx.write(&Stamped::new(n));
            }
        });
        let mut last = 0;
        let mut reads = 0u64;
        while last < N {
            if let Some(s) = rx.read() {
                let n = s.check();
                assert!(n > last, "went from {last} to {n}");
                last = n;
                reads += 1;
            } else {
                std::hint::spin_loop();
            }
        }
        writer.join().unwrap();
        assert!(rx.read().is_none());
        assert!(reads >= 1);
    }

    #[test]
    fn peer_connected_follows_drop() {
        let (io, ep) = pair();
        assert!(io.peer_connected() && ep.peer_connected());
        drop(ep);
        assert!(!io.peer_connected());
    }
}
