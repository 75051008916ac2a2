//! A wait-free triple buffer: one writer (the control thread) publishes a `Copy` value
//! every period, one reader (the command thread, behind its own mutex) takes the latest.
//!
//! Three slots; at any time each is owned by exactly one of the writer (its back slot),
//! the shared middle, or the reader (its front slot). Publishing writes the back slot and
//! swaps it with the middle (one atomic swap); reading swaps the front slot with the
//! middle only when the middle holds something newer. No slot is ever accessed by two
//! threads at once, so the `UnsafeCell`s are never raced; neither side waits, locks or
//! allocates.

use std::cell::UnsafeCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

const INDEX: u8 = 0b011;
const FRESH: u8 = 0b100;

struct Shared<T> {
    slots: [UnsafeCell<T>; 3],
    /// Index of the middle slot, plus `FRESH` when it holds a value the reader has not taken.
    middle: AtomicU8,
}

// SAFETY: a slot is only ever touched by the side that owns its index (see the module
// comment); ownership moves through `middle` with acquire/release swaps.
unsafe impl<T: Send> Sync for Shared<T> {}

/// The writing end (one, on the control thread).
pub struct Writer<T> {
    shared: Arc<Shared<T>>,
    back: u8,
}

/// The reading end (one; share it behind a mutex).
pub struct Reader<T> {
    shared: Arc<Shared<T>>,
    front: u8,
}

/// A triple buffer holding `initial` in every slot.
pub fn triple_buffer<T: Copy + Send>(initial: T) -> (Writer<T>, Reader<T>) {
    let shared = Arc::new(Shared {
        slots: [
            UnsafeCell::new(initial),
            UnsafeCell::new(initial),
            UnsafeCell::new(initial),
        ],
        middle: AtomicU8::new(1),
    });
    (
        Writer {
            shared: Arc::clone(&shared),
            back: 0,
        },
        Reader { shared, front: 2 },
    )
}

impl<T: Copy + Send> Writer<T> {
    /// Publishes `value` (wait-free: one copy and one atomic swap).
    #[inline]
    pub fn publish(&mut self, value: T) {
        // SAFETY: the back slot belongs to the writer alone.
        unsafe {
            *self.shared.slots[usize::from(self.back)].get() = value;
        }
        let previous = self.shared.middle.swap(self.back | FRESH, Ordering::AcqRel);
        self.back = previous & INDEX;
    }
}

impl<T: Copy + Send> Reader<T> {
    /// The latest published value (or the previous one read, if nothing newer came).
    pub fn read(&mut self) -> T {
        if self.shared.middle.load(Ordering::Relaxed) & FRESH != 0 {
            let previous = self.shared.middle.swap(self.front, Ordering::AcqRel);
            self.front = previous & INDEX;
        }
        // SAFETY: the front slot belongs to the reader alone.
        unsafe { *self.shared.slots[usize::from(self.front)].get() }
    }
}

impl<T> std::fmt::Debug for Writer<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("triple::Writer").finish_non_exhaustive()
    }
}

impl<T> std::fmt::Debug for Reader<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("triple::Reader").finish_non_exhaustive()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reader_sees_the_latest_and_never_a_torn_value() {
        let (mut w, mut r) = triple_buffer([0u64; 32]);
        assert_eq!(r.read(), [0; 32]);
        w.publish([1; 32]);
        w.publish([2; 32]);
        assert_eq!(r.read(), [2; 32]);
        assert_eq!(r.read(), [2; 32], "nothing newer: the same value");
        let h = std::thread::spawn(move || {
            for i in 3..200_000u64 {
                w.publish([i; 32]);
            }
        });
        let mut last = 0;
        while !h.is_finished() {
            let v = r.read();
            assert!(v.iter().all(|x| *x == v[0]), "torn read");
            assert!(v[0] >= last, "went back in time");
            last = v[0];
        }
        h.join().expect("writer");
        assert_eq!(r.read()[0], 199_999);
    }
}
