//! [`RtService`]: iceoryx2's inter-process service with a pooled reference count for the
//! process-local port state, so that the per-sample path allocates nothing.
//!
//! iceoryx2 0.10's `ipc::Service` wraps the process-local state of every loaned sample in an
//! `Rc` (`ArcThreadSafetyPolicy = SingleThreaded`), i.e. one heap allocation per `loan_uninit`
//! (found by the counting-allocator test). [`RtService`] is the same service in every respect
//! that touches shared memory or the file system (same storages, connections, events, monitoring,
//! so it interoperates with `ipc::Service` and the iceoryx2 tools), with that policy replaced by
//! [`PoolRc`]: a single-threaded reference count whose blocks come from a per-thread free list.
//! After the first sample of each kind the blocks are recycled and `loan_uninit` allocates
//! nothing.

use core::alloc::Layout;
use core::cell::{Cell, RefCell};
use core::fmt::{self, Debug};
use core::ops::Deref;
use core::ptr::NonNull;

use iceoryx2::service::Service;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_cal::arc_sync_policy::{ArcSyncPolicy, ArcSyncPolicyCreationError, LockGuard};
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;

/// `ipc::Service` with a pooled, allocation-free (after warm-up) port-state reference count.
#[derive(Debug, Clone)]
pub struct RtService {}

impl Service for RtService {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::recommended::Ipc;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> = PoolRc<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<RtService> for RtService {}

/// Free blocks of one size class.
struct Class {
    layout: Layout,
    free: Vec<NonNull<u8>>,
}

impl Drop for Class {
    fn drop(&mut self) {
        for p in self.free.drain(..) {
            // SAFETY: every block in the list was allocated with `self.layout` and is unused.
            unsafe { std::alloc::dealloc(p.as_ptr(), self.layout) };
        }
    }
}

/// Blocks kept per size class; more are returned to the allocator.
const KEEP: usize = 64;

thread_local! {
    static POOL: RefCell<Vec<Class>> = const { RefCell::new(Vec::new()) };
}

fn take(layout: Layout) -> NonNull<u8> {
    let pooled = POOL
        .try_with(|p| {
            p.borrow_mut()
                .iter_mut()
                .find(|c| c.layout == layout)
                .and_then(|c| c.free.pop())
        })
        .ok()
        .flatten();
    pooled.unwrap_or_else(|| {
        // SAFETY: `layout` has a non-zero size (it holds at least the count).
        let p = unsafe { std::alloc::alloc(layout) };
        NonNull::new(p).unwrap_or_else(|| std::alloc::handle_alloc_error(layout))
    })
}

fn give(p: NonNull<u8>, layout: Layout) {
    let kept = POOL
        .try_with(|pool| {
            let mut pool = pool.borrow_mut();
            let i = match pool.iter().position(|c| c.layout == layout) {
                Some(i) => i,
                None => {
                    // First block of this size: the class and its list are allocated once.
                    pool.push(Class {
                        layout,
                        free: Vec::with_capacity(KEEP),
                    });
                    pool.len() - 1
                }
            };
            let c = &mut pool[i];
            if c.free.len() < KEEP {
                c.free.push(p);
                true
            } else {
                false
            }
        })
        .unwrap_or(false);
    if !kept {
        // SAFETY: `p` was allocated with `layout` (by `take`) and is no longer used.
        unsafe { std::alloc::dealloc(p.as_ptr(), layout) };
    }
}

struct Inner<T> {
    count: Cell<usize>,
    value: T,
}

/// A single-threaded reference count (like `Rc`) whose memory is recycled through a
/// per-thread free list. Not `Send`: like iceoryx2's `SingleThreaded` policy, the ports that
/// use it stay on their thread.
pub struct PoolRc<T> {
    ptr: NonNull<Inner<T>>,
}

impl<T> PoolRc<T> {
    fn inner(&self) -> &Inner<T> {
        // SAFETY: `ptr` points to a live, initialised `Inner<T>` while any `PoolRc` to it exists.
        unsafe { self.ptr.as_ref() }
    }
}

impl<T: Debug> Debug for PoolRc<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PoolRc")
            .field("count", &self.inner().count.get())
            .field("value", &self.inner().value)
            .finish()
    }
}

impl<T> Clone for PoolRc<T> {
    fn clone(&self) -> Self {
        let c = &self.inner().count;
        c.set(c.get() + 1);
        PoolRc { ptr: self.ptr }
    }
}

impl<T> Drop for PoolRc<T> {
    fn drop(&mut self) {
        let c = &self.inner().count;
        let n = c.get() - 1;
        c.set(n);
        if n == 0 {
            // SAFETY: this was the last reference: drop the value in place, then recycle the
            // block, which was obtained from `take` with this layout.
            unsafe {
                core::ptr::drop_in_place(&mut (*self.ptr.as_ptr()).value);
                give(self.ptr.cast(), Layout::new::<Inner<T>>());
            }
        }
    }
}

impl<T: Abandonable> Abandonable for PoolRc<T> {
    unsafe fn abandon_in_place(this: NonNull<Self>) {
        // SAFETY: the caller hands us a valid `PoolRc` that it will not use again.
        let this = unsafe { this.as_ref() };
        let c = &this.inner().count;
        if c.get() == 1 {
            // Last owner: abandon the value (no destructor side effects) and leak the block, as
            // iceoryx2's `SingleThreaded` does.
            // SAFETY: unique owner of a live value.
            unsafe { T::abandon_in_place(NonNull::from_mut(&mut (*this.ptr.as_ptr()).value)) };
        } else {
            c.set(c.get() - 1);
        }
    }
}

/// The guard of [`PoolRc::lock`]: plain shared access (single-threaded).
pub struct PoolGuard<'a, T> {
    value: &'a T,
}

impl<T> Deref for PoolGuard<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.value
    }
}

impl<'a, T: Send + Abandonable> LockGuard<'a, T> for PoolGuard<'a, T> {}

impl<T: Send + Debug + Abandonable> ArcSyncPolicy<T> for PoolRc<T> {
    type LockGuard<'parent>
        = PoolGuard<'parent, T>
    where
        Self: 'parent,
        T: 'parent;

    fn new(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        let p = take(Layout::new::<Inner<T>>()).cast::<Inner<T>>();
        // SAFETY: `p` is a fresh block with the layout of `Inner<T>`.
        unsafe {
            p.as_ptr().write(Inner {
                count: Cell::new(1),
                value,
            })
        };
        Ok(PoolRc { ptr: p })
    }

    fn lock(&self) -> Self::LockGuard<'_> {
        PoolGuard {
            value: &self.inner().value,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct V(#[allow(dead_code)] std::rc::Rc<Cell<u32>>, [u64; 5]);
    impl Abandonable for V {
        unsafe fn abandon_in_place(_this: NonNull<Self>) {}
    }
    // SAFETY: test-only; the value never leaves the thread.
    unsafe impl Send for V {}

    #[test]
    fn counts_drops_and_recycles() {
        let drops = std::rc::Rc::new(Cell::new(0));
        let a = PoolRc::new(V(drops.clone(), [1; 5])).unwrap();
        let first = a.ptr.cast::<u8>();
        let b = a.clone();
        assert_eq!(b.lock().1[0], 1);
        drop(a);
        assert_eq!(drops.get(), 0);
        drop(b);
        let c = PoolRc::new(V(drops.clone(), [2; 5])).unwrap();
        assert_eq!(c.ptr.cast::<u8>(), first, "the block is recycled");
        assert_eq!(c.lock().1[4], 2);
        drop(c);
        assert_eq!(std::rc::Rc::strong_count(&drops), 1, "values were dropped");
    }
}
