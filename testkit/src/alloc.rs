//! The counting global allocator of the zero-allocation proofs.
//!
//! A `#[global_allocator]` must be declared in the test binary itself, so the type lives
//! here and each test declares it with one line: `dualv_testkit::counting_allocator!();`.
//!
//! Counting is per thread and per *slot*: a thread opts in with [`count_on`] (slot
//! 1..[`SLOTS`]) and out with [`count_off`]; every other thread (loggers, supervisors, the
//! test harness) allocates uncounted. Tests that run in parallel in one binary take
//! different slots. Allocations (`alloc`, `alloc_zeroed`, `realloc`) and frees are counted
//! apart. The counting touches only relaxed atomics and a const-initialised thread-local
//! without destructor, so it never allocates itself.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// Counter slots; slot 0 means "not counted", so 1..SLOTS are usable.
pub const SLOTS: usize = 8;

static ALLOCS: [AtomicU64; SLOTS] = [const { AtomicU64::new(0) }; SLOTS];
static FREES: [AtomicU64; SLOTS] = [const { AtomicU64::new(0) }; SLOTS];

thread_local! {
    // const-initialised, no destructor: reading it never allocates.
    static SLOT: Cell<usize> = const { Cell::new(0) };
}

/// The calling thread's slot; 0 also while its thread-locals are being torn down.
fn slot() -> usize {
    SLOT.try_with(Cell::get).unwrap_or(0)
}

/// Declares [`CountingAlloc`] as the test binary's global allocator.
#[macro_export]
macro_rules! counting_allocator {
    () => {
        #[global_allocator]
        static COUNTING_ALLOCATOR: $crate::alloc::CountingAlloc = $crate::alloc::CountingAlloc;
    };
}

/// Forwards every call to the system allocator and counts those of opted-in threads.
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAlloc;

// SAFETY: forwards every call to the system allocator unchanged; the counting touches only
// atomics and a const-initialised thread-local (neither allocates).
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(&ALLOCS);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count(&ALLOCS);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count(&ALLOCS);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count(&FREES);
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

fn count(counters: &[AtomicU64; SLOTS]) {
    let s = slot();
    if s != 0 {
        counters[s].fetch_add(1, Ordering::Relaxed);
    }
}

/// Counts the calling thread's allocations and frees in `slot` (1..SLOTS) from now on.
///
/// # Panics
/// If `slot` is 0 or not below [`SLOTS`] (a test's own mistake, before anything runs).
pub fn count_on(slot: usize) {
    assert!(
        (1..SLOTS).contains(&slot),
        "counting slot {slot} outside 1..{SLOTS}"
    );
    SLOT.with(|s| s.set(slot));
}

/// [`count_on`], after proving that the counter sees this thread's allocations (one
/// allocation and its free, counted, then the slot reset): whether it does. A test must
/// not trust a zero from a counter that was not installed (`counting_allocator!`).
pub fn count_on_proven(slot: usize) -> bool {
    count_on(slot);
    let before = events(slot);
    drop(std::hint::black_box(vec![1u8; 64]));
    let sees = events(slot) >= before + 2;
    reset(slot);
    sees
}

/// Stops counting the calling thread.
pub fn count_off() {
    let _ = SLOT.try_with(|s| s.set(0));
}

/// Sets both counters of `slot` to zero.
pub fn reset(slot: usize) {
    ALLOCS[slot].store(0, Ordering::Relaxed);
    FREES[slot].store(0, Ordering::Relaxed);
}

/// Allocations (`alloc`, `alloc_zeroed`, `realloc`) counted in `slot`.
pub fn allocations(slot: usize) -> u64 {
    ALLOCS[slot].load(Ordering::Relaxed)
}

/// Frees counted in `slot`.
pub fn frees(slot: usize) -> u64 {
    FREES[slot].load(Ordering::Relaxed)
}

/// Allocations and frees counted in `slot`, together.
pub fn events(slot: usize) -> u64 {
    allocations(slot) + frees(slot)
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::counting_allocator!();

    #[test]
    fn counts_only_the_opted_in_thread_in_its_slot() {
        reset(3);
        count_on(3);
        drop(std::hint::black_box(vec![1u8; 64]));
        count_off();
        assert_eq!((allocations(3), frees(3)), (1, 1));
        drop(std::hint::black_box(vec![1u8; 64]));
        std::thread::spawn(|| drop(std::hint::black_box(vec![1u8; 64])))
            .join()
            .expect("joins");
        assert_eq!(events(3), 2, "uncounted thread and time stay uncounted");
    }

    #[test]
    fn a_proven_start_sees_an_allocation_and_starts_from_zero() {
        assert!(count_on_proven(4));
        count_off();
        assert_eq!(events(4), 0);
    }
}
