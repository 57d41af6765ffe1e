//! [`RtService`]: iceoryx2's `ipc::Service` with allocation-free sample
//! loans, for the two per-cycle services.
//!
//! # Why this exists
//!
//! In iceoryx2 0.10, every `Publisher::loan_uninit()` wraps the loaned
//! chunk's bookkeeping in the service's `ArcThreadSafetyPolicy`, which for
//! `ipc::Service` is `SingleThreaded<T>`, an `Rc<T>`: one heap allocation
//! and one free per published sample (seen with the counting allocator of
//! the `io_no_alloc` test; `receive()` does not allocate). A 10 kHz RT loop
//! must not allocate, so the per-cycle services use this service type
//! instead.
//!
//! [`RtService`] takes *every* building block from `ipc::Service` — static
//! and dynamic storage, shared memory, connections, events, monitoring,
//! naming, ids — so it creates and opens exactly the same files and
//! shared-memory layout, and it interoperates with any `ipc::Service` peer
//! (a Rust, C, C++ or Python driver; the conformance tests check this with a
//! plain `ipc::Service` peer). The only difference is process-local: the
//! reference-counted handle is [`Recycled<T>`], an `Rc` whose blocks are
//! kept in a per-thread free list and reused, so after the first few cycles
//! no loan reaches the allocator.
//!
//! It relies on `iceoryx2::service::internal::ServiceInternal` (public but
//! `#[doc(hidden)]`, with only provided methods), so it is pinned to the
//! iceoryx2 0.10 series; an iceoryx2 release that stops allocating per loan
//! makes it unnecessary.

use core::alloc::Layout;
use core::cell::{Cell, RefCell};
use core::fmt;
use core::marker::PhantomData;
use core::ops::Deref;
use core::ptr::NonNull;

use iceoryx2::prelude::*;
use iceoryx2::service::Service as ServiceConcept;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_cal::arc_sync_policy::{ArcSyncPolicy, ArcSyncPolicyCreationError, LockGuard};

/// `ipc::Service` with allocation-free, recycled sample bookkeeping; see
/// the module docs.
#[derive(Debug, Clone)]
pub struct RtService {}

type Ipc = ipc::Service;

impl ServiceConcept for RtService {
    type StaticStorage = <Ipc as ServiceConcept>::StaticStorage;
    type ConfigSerializer = <Ipc as ServiceConcept>::ConfigSerializer;
    type PersistentDynamicStorage<T: fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
        <Ipc as ServiceConcept>::PersistentDynamicStorage<T>;
    type Bag = <Ipc as ServiceConcept>::Bag;
    type DynamicStorage<T: fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
        <Ipc as ServiceConcept>::DynamicStorage<T>;
    type ServiceNameHasher = <Ipc as ServiceConcept>::ServiceNameHasher;
    type SharedMemory = <Ipc as ServiceConcept>::SharedMemory;
    type ResizableSharedMemory = <Ipc as ServiceConcept>::ResizableSharedMemory;
    type Connection = <Ipc as ServiceConcept>::Connection;
    type Event = <Ipc as ServiceConcept>::Event;
    type Monitoring = <Ipc as ServiceConcept>::Monitoring;
    type Reactor = <Ipc as ServiceConcept>::Reactor;
    type ArcThreadSafetyPolicy<T: Send + fmt::Debug + Abandonable> = Recycled<T>;
    type BlackboardMgmt<T: Send + Sync + fmt::Debug + ZeroCopySend + 'static> =
        <Ipc as ServiceConcept>::BlackboardMgmt<T>;
    type BlackboardPayload = <Ipc as ServiceConcept>::BlackboardPayload;
    type UniqueId = <Ipc as ServiceConcept>::UniqueId;
}

impl iceoryx2::service::internal::ServiceInternal<RtService> for RtService {}

/// A single-threaded reference-counted handle (like `Rc<T>`) whose memory
/// block goes back to a per-thread free list when the last handle drops,
/// and is reused by the next [`Recycled::new`] of the same layout.
///
/// `!Send` and `!Sync`, like `Rc`, and like the `SingleThreaded` policy of
/// `ipc::Service` that it replaces.
pub struct Recycled<T> {
    block: NonNull<Block<T>>,
    _owns: PhantomData<Block<T>>,
}

struct Block<T> {
    count: Cell<usize>,
    value: T,
}

/// Free blocks of one layout.
struct FreeList {
    layout: Layout,
    blocks: Vec<NonNull<u8>>,
}

impl Drop for FreeList {
    fn drop(&mut self) {
        for block in self.blocks.drain(..) {
            // SAFETY: every block in the list came from `alloc` with this
            // layout and holds no live value.
            unsafe { std::alloc::dealloc(block.as_ptr(), self.layout) };
        }
    }
}

std::thread_local! {
    /// This thread's free lists, one per block layout (a handful at most).
    static FREE: RefCell<Vec<FreeList>> = const { RefCell::new(Vec::new()) };
}

/// A free block of `layout` from this thread's list, if there is one.
fn take(layout: Layout) -> Option<NonNull<u8>> {
    FREE.try_with(|free| {
        free.borrow_mut()
            .iter_mut()
            .find(|list| list.layout == layout)
            .and_then(|list| list.blocks.pop())
    })
    .ok()
    .flatten()
}

/// Returns a block (no live value in it) to this thread's list; frees it if
/// the thread is already tearing its lists down.
fn give(layout: Layout, block: NonNull<u8>) {
    let kept = FREE.try_with(|free| {
        let mut lists = free.borrow_mut();
        match lists.iter_mut().find(|list| list.layout == layout) {
            Some(list) => list.blocks.push(block),
            None => lists.push(FreeList {
                layout,
                blocks: vec![block],
            }),
        }
    });
    if kept.is_err() {
        // SAFETY: `block` came from `alloc` with `layout` and is empty.
        unsafe { std::alloc::dealloc(block.as_ptr(), layout) };
    }
}

impl<T> Recycled<T> {
    const LAYOUT: Layout = Layout::new::<Block<T>>();

    fn block(&self) -> &Block<T> {
        // SAFETY: the block stays valid while any handle (this one) exists.
        unsafe { self.block.as_ref() }
    }

    /// Moves `value` into a recycled block (or a new one if this thread has
    /// none free of this layout).
    fn create(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        let raw = match take(Self::LAYOUT) {
            Some(block) => block,
            // SAFETY: `Block<T>` has a non-zero size (it holds a counter).
            None => NonNull::new(unsafe { std::alloc::alloc(Self::LAYOUT) })
                .ok_or(ArcSyncPolicyCreationError::InsufficientResources)?,
        };
        let block = raw.cast::<Block<T>>();
        // SAFETY: `block` is an empty, suitably aligned block of this layout.
        unsafe {
            block.as_ptr().write(Block {
                count: Cell::new(1),
                value,
            })
        };
        Ok(Self {
            block,
            _owns: PhantomData,
        })
    }

    fn value(&self) -> &T {
        &self.block().value
    }
}

impl<T> Clone for Recycled<T> {
    fn clone(&self) -> Self {
        let count = &self.block().count;
        count.set(count.get() + 1);
        Self {
            block: self.block,
            _owns: PhantomData,
        }
    }
}

impl<T> Drop for Recycled<T> {
    fn drop(&mut self) {
        let count = &self.block().count;
        let left = count.get() - 1;
        count.set(left);
        if left == 0 {
            // SAFETY: this was the last handle: nobody else can reach the
            // value. It is dropped before the block is handed back, and no
            // free-list borrow is held while it drops (its drop may release
            // other `Recycled` handles).
            unsafe {
                core::ptr::drop_in_place(&raw mut (*self.block.as_ptr()).value);
            }
            give(Self::LAYOUT, self.block.cast());
        }
    }
}

impl<T: fmt::Debug> fmt::Debug for Recycled<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("Recycled")
            .field(&self.block().value)
            .finish()
    }
}

impl<T: Abandonable> Abandonable for Recycled<T> {
    unsafe fn abandon_in_place(mut this: NonNull<Self>) {
        // The same contract as iceoryx2's `SingleThreaded`: the last handle
        // abandons the value (and its block leaks with it); any other
        // handle just lets go of its count.
        // SAFETY: the caller guarantees (trait contract) that `this` points
        // to a valid, constructed, not yet dropped handle, and that nothing
        // else uses it during this call or after it.
        let this = unsafe { this.as_mut() };
        if this.block().count.get() == 1 {
            // SAFETY: this is the last handle, so nobody else can reach the
            // value: it is valid, constructed and not dropped (it only drops
            // with the last handle), and it is never used again because the
            // caller forgets this handle and the block leaks with it.
            unsafe { T::abandon_in_place(NonNull::from_mut(&mut (*this.block.as_ptr()).value)) };
        } else {
            // SAFETY: `this` is a valid handle that the caller will not use
            // (nor drop) again; dropping it in place only decrements the
            // shared count, which other handles still hold above zero.
            unsafe { core::ptr::drop_in_place(this) };
        }
    }
}

/// Access to the value of a [`Recycled`] (no lock is needed: single
/// thread).
pub struct RecycledGuard<'a, T>(&'a T);

impl<T> Deref for RecycledGuard<'_, T> {
    type Target = T;

    fn deref(&self) -> &T {
        self.0
    }
}

impl<'a, T: Send + Abandonable> LockGuard<'a, T> for RecycledGuard<'a, T> {}

impl<T: Send + fmt::Debug + Abandonable> ArcSyncPolicy<T> for Recycled<T> {
    type LockGuard<'parent>
        = RecycledGuard<'parent, T>
    where
        Self: 'parent,
        T: 'parent;

    fn new(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        Self::create(value)
    }

    fn lock(&self) -> Self::LockGuard<'_> {
        RecycledGuard(self.value())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::rc::Rc;

    struct Probe(Rc<Cell<u32>>);

    impl Drop for Probe {
        fn drop(&mut self) {
            self.0.set(self.0.get() + 1);
        }
    }

    #[test]
    fn value_drops_once_with_the_last_handle() {
        let drops = Rc::new(Cell::new(0));
        let a = Recycled::create(Probe(drops.clone())).unwrap();
        let b = a.clone();
        let c = b.clone();
        drop(a);
        drop(c);
        assert_eq!(drops.get(), 0);
        assert!(Rc::ptr_eq(&b.value().0, &drops));
        drop(b);
        assert_eq!(drops.get(), 1);
    }

    #[test]
    fn blocks_are_reused() {
        let first = Recycled::create(Probe(Rc::new(Cell::new(0)))).unwrap();
        let addr = first.block.as_ptr() as usize;
        drop(first);
        let second = Recycled::create(Probe(Rc::new(Cell::new(0)))).unwrap();
        assert_eq!(
            second.block.as_ptr() as usize,
            addr,
            "the freed block is reused"
        );
        let third = Recycled::create(Probe(Rc::new(Cell::new(0)))).unwrap();
        assert_ne!(
            third.block.as_ptr() as usize,
            addr,
            "a live block is not handed out twice"
        );
    }

    #[test]
    fn nested_handles_release_cleanly() {
        // A value holding another handle: dropping the outer one releases the
        // inner one from inside `drop`, which must not re-borrow the list.
        let drops = Rc::new(Cell::new(0));
        let inner = Recycled::create(Probe(drops.clone())).unwrap();
        let outer = Recycled::create(inner).unwrap();
        drop(outer);
        assert_eq!(drops.get(), 1);
    }
}
