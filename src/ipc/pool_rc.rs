//! [`PoolRc`]: the single-threaded shared pointer behind finforce's iceoryx2 service variant
//! ([`super::service::Service`]), with its storage from a per-thread pool of fixed blocks
//! instead of the heap.
//!
//! iceoryx2 0.10 boxes a small shared state on every `Publisher::loan_uninit`
//! (`ChunkMutSharedState::new`, through the service's `ArcThreadSafetyPolicy`; `ipc::Service`'s
//! is `SingleThreaded`, an `Rc`): one heap allocation per published cycle on the control thread.
//! This policy does what `SingleThreaded` does (a reference count, no lock: iceoryx2's `ipc`
//! ports are not `Send`), but takes the block from the calling thread's pool, filled once by
//! [`reserve`] before the loop starts, and gives it back there when the last reference goes:
//! the loan-write-send path allocates nothing. A value too large for a block, or a pool that has
//! run dry, falls back to the heap (counted per thread in [`heap_fallbacks`], so a test shows it).
//!
//! The process-local policy is not part of what iceoryx2 shares between processes: the
//! variant's shared memory, names and layout are `ipc::Service`'s.

use core::alloc::Layout;
use core::cell::{Cell, RefCell};
use core::fmt::Debug;
use core::marker::PhantomData;
use core::ops::Deref;
use core::ptr::NonNull;

use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_cal::arc_sync_policy::{ArcSyncPolicy, ArcSyncPolicyCreationError, LockGuard};

/// Bytes per block (reference count included); larger values go to the heap.
pub const BLOCK_BYTES: usize = 256;
/// Alignment of every block.
const BLOCK_ALIGN: usize = 64;
/// Blocks each thread's pool holds at most.
pub const POOL_BLOCKS: usize = 64;

/// Values that went to the heap on this thread since it started (a thread without a pool, as
/// finlog's or finctl's, puts all of them there).
pub fn heap_fallbacks() -> u64 {
    FALLBACKS.try_with(Cell::get).unwrap_or(0)
}

/// Every block's layout (checked when compiled).
const BLOCK: Layout = match Layout::from_size_align(BLOCK_BYTES, BLOCK_ALIGN) {
    Ok(l) => l,
    Err(_) => panic!("BLOCK_ALIGN must be a power of two"),
};

/// One thread's free blocks: a fixed stack, no allocation to push or pop.
struct Pool {
    free: [*mut u8; POOL_BLOCKS],
    len: usize,
}

impl Pool {
    fn pop(&mut self) -> Option<*mut u8> {
        self.len = self.len.checked_sub(1)?;
        Some(self.free[self.len])
    }

    /// Keep `p`; `false` when full (the caller frees it).
    fn push(&mut self, p: *mut u8) -> bool {
        if self.len == POOL_BLOCKS {
            return false;
        }
        self.free[self.len] = p;
        self.len += 1;
        true
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        while let Some(p) = self.pop() {
            // SAFETY: every block in the pool came from `std::alloc::alloc(BLOCK)`
            // and is owned by the pool alone.
            unsafe { std::alloc::dealloc(p, BLOCK) };
        }
    }
}

thread_local! {
    static POOL: RefCell<Pool> = const {
        RefCell::new(Pool { free: [core::ptr::null_mut(); POOL_BLOCKS], len: 0 })
    };
    static FALLBACKS: Cell<u64> = const { Cell::new(0) };
}

/// Fill this thread's pool to `blocks` (at most [`POOL_BLOCKS`]); call it on the thread that
/// will loan, before its loop. Returns the blocks the pool holds.
pub fn reserve(blocks: usize) -> usize {
    POOL.with(|p| {
        let mut p = p.borrow_mut();
        while p.len < blocks.min(POOL_BLOCKS) {
            // SAFETY: the layout has a non-zero size.
            let b = unsafe { std::alloc::alloc(BLOCK) };
            if b.is_null() || !p.push(b) {
                break;
            }
        }
        p.len
    })
}

/// The shared allocation: a count and the value.
struct Inner<T> {
    count: Cell<usize>,
    pooled: bool,
    value: T,
}

/// A reference-counted, single-threaded pointer whose storage is a pool block when `T` fits.
pub struct PoolRc<T: Send + Debug + Abandonable> {
    ptr: NonNull<Inner<T>>,
    _owns: PhantomData<Inner<T>>,
}

impl<T: Send + Debug + Abandonable> PoolRc<T> {
    fn inner(&self) -> &Inner<T> {
        // SAFETY: `ptr` points to a live `Inner` while any `PoolRc` to it exists (the count
        // is at least 1 for this one).
        unsafe { self.ptr.as_ref() }
    }

    fn allocate(value: T) -> NonNull<Inner<T>> {
        let need = Layout::new::<Inner<T>>();
        let fits = need.size() <= BLOCK_BYTES && need.align() <= BLOCK_ALIGN;
        let block = if fits {
            POOL.try_with(|p| p.borrow_mut().pop()).ok().flatten()
        } else {
            None
        };
        match block {
            Some(b) => {
                let p = b.cast::<Inner<T>>();
                // SAFETY: the block is BLOCK_BYTES long, aligned to BLOCK_ALIGN, unused, and
                // `Inner<T>` fits in both (checked above).
                unsafe {
                    p.write(Inner {
                        count: Cell::new(1),
                        pooled: true,
                        value,
                    })
                };
                // SAFETY: a pool block is never null.
                unsafe { NonNull::new_unchecked(p) }
            }
            None => {
                let _ = FALLBACKS.try_with(|c| c.set(c.get() + 1));
                NonNull::from(Box::leak(Box::new(Inner {
                    count: Cell::new(1),
                    pooled: false,
                    value,
                })))
            }
        }
    }
}

impl<T: Send + Debug + Abandonable> Clone for PoolRc<T> {
    fn clone(&self) -> Self {
        let c = &self.inner().count;
        c.set(c.get() + 1);
        Self {
            ptr: self.ptr,
            _owns: PhantomData,
        }
    }
}

impl<T: Send + Debug + Abandonable> Drop for PoolRc<T> {
    fn drop(&mut self) {
        let c = &self.inner().count;
        c.set(c.get() - 1);
        if c.get() > 0 {
            return;
        }
        let pooled = self.inner().pooled;
        let p = self.ptr.as_ptr();
        if pooled {
            // SAFETY: the last reference: nobody reads the value again; the block goes back
            // to this thread's pool (or to the allocator it came from when the pool is full
            // or this thread's pool is gone).
            unsafe {
                core::ptr::drop_in_place(p);
                let b = p.cast::<u8>();
                let kept = POOL
                    .try_with(|pool| pool.borrow_mut().push(b))
                    .unwrap_or(false);
                if !kept {
                    std::alloc::dealloc(b, BLOCK);
                }
            }
        } else {
            // SAFETY: the last reference to a value that `Box::leak` gave us.
            drop(unsafe { Box::from_raw(p) });
        }
    }
}

impl<T: Send + Debug + Abandonable> Debug for PoolRc<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PoolRc")
            .field("value", &self.inner().value)
            .finish()
    }
}

impl<T: Send + Debug + Abandonable> Abandonable for PoolRc<T> {
    unsafe fn abandon_in_place(this: NonNull<Self>) {
        // as iceoryx2's `SingleThreaded`: the sole owner abandons the value (and the block
        // leaks with it); otherwise this reference is just dropped
        // SAFETY: the caller guarantees `this` points to a valid `PoolRc`.
        let me = unsafe { this.as_ref() };
        if me.inner().count.get() == 1 {
            let value = NonNull::from(&me.inner().value);
            // SAFETY: sole owner; the value is never used or dropped again.
            unsafe { T::abandon_in_place(value) };
        } else {
            // SAFETY: as the caller guarantees; the count is above 1, so the value lives on.
            unsafe { core::ptr::drop_in_place(this.as_ptr()) };
        }
    }
}

/// Access to the value; no lock is needed on one thread.
pub struct Guard<'parent, T> {
    value: &'parent T,
}

impl<T> Deref for Guard<'_, T> {
    type Target = T;

    fn deref(&self) -> &T {
        self.value
    }
}

impl<'parent, T: Send + Debug + Abandonable> LockGuard<'parent, T> for Guard<'parent, T> {}

impl<T: Send + Debug + Abandonable> ArcSyncPolicy<T> for PoolRc<T> {
    type LockGuard<'parent>
        = Guard<'parent, T>
    where
        Self: 'parent,
        T: 'parent;

    fn new(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        Ok(Self {
            ptr: Self::allocate(value),
            _owns: PhantomData,
        })
    }

    fn lock(&self) -> Self::LockGuard<'_> {
        Guard {
            value: &self.inner().value,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::rc::Rc;

    #[derive(Debug)]
    struct Probe(Rc<Cell<u32>>, [u8; 40]);

    impl Abandonable for Probe {
        unsafe fn abandon_in_place(_this: NonNull<Self>) {}
    }

    impl Drop for Probe {
        fn drop(&mut self) {
            self.0.set(self.0.get() + 1);
        }
    }

    // SAFETY: test-only; each probe stays on its test's thread.
    unsafe impl Send for Probe {}

    #[test]
    fn shares_drops_once_and_recycles_its_block() {
        assert_eq!(reserve(4), 4);
        let drops = Rc::new(Cell::new(0));
        let a = PoolRc::new(Probe(drops.clone(), [7; 40])).unwrap();
        assert!(a.inner().pooled);
        let b = a.clone();
        assert_eq!(a.lock().1[39], 7);
        assert_eq!(POOL.with(|p| p.borrow().len), 3);
        drop(a);
        assert_eq!(drops.get(), 0);
        assert_eq!(b.lock().1[0], 7);
        drop(b);
        assert_eq!(drops.get(), 1);
        assert_eq!(POOL.with(|p| p.borrow().len), 4);
    }

    #[test]
    fn a_dry_pool_or_a_large_value_uses_the_heap() {
        let drops = Rc::new(Cell::new(0));
        let before = heap_fallbacks();
        // this test's thread has no pool
        let a = PoolRc::new(Probe(drops.clone(), [1; 40])).unwrap();
        assert!(!a.inner().pooled);
        #[derive(Debug)]
        struct Big([u8; 512]);
        impl Abandonable for Big {
            unsafe fn abandon_in_place(_this: NonNull<Self>) {}
        }
        assert_eq!(reserve(1), 1);
        let big = PoolRc::new(Big([2; 512])).unwrap();
        assert!(!big.inner().pooled);
        assert_eq!(big.lock().0[511], 2);
        assert_eq!(heap_fallbacks(), before + 2);
        drop((a, big));
        assert_eq!(drops.get(), 1);
    }
}
