//! The telemetry ring: one fixed-size `Copy` record per control cycle, from the control
//! thread (the only producer) to the logger thread (the only consumer).
//!
//! Backed by `rtrb`, a wait-free single-producer single-consumer ring; the choice against
//! `crossbeam_queue::ArrayQueue` is measured in `docs/telemetry-ring.md`
//! (`cargo bench -p dualvd --bench telemetry_ring`).
//!
//! The producer never blocks and never allocates: a full ring drops the record and
//! increments a shared drop counter ([`AtomicU64`], readable by any thread at any time).
//! The buffer is allocated once, in [`telemetry_ring`].
//!
//! The last [`TelemetryProducer::reserved`] slots are kept for *critical* records (state
//! changes, faults, the final record of a run): an ordinary [`TelemetryProducer::push`]
//! is refused once only the reserve is free, [`TelemetryProducer::push_critical`] may use
//! it. A stalled logger therefore loses routine samples first, never the record that says
//! why the robot stopped (unless more critical records arrive than the reserve holds; those
//! are counted apart, in [`TelemetryProducer::critical_dropped`]).
//!
//! This file is self-contained (std + rtrb only) so that the benchmark can include it.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Creates a ring holding up to `capacity` records (at least 1).
///
/// At 10 kHz a capacity of 8192 covers ~0.8 s of logger stall before records are dropped.
pub fn telemetry_ring<R: Copy + Send>(
    capacity: usize,
) -> (TelemetryProducer<R>, TelemetryConsumer<R>) {
    let capacity = capacity.max(1);
    let (producer, consumer) = rtrb::RingBuffer::new(capacity);
    let dropped = Arc::new(AtomicU64::new(0));
    (
        TelemetryProducer {
            inner: producer,
            dropped: Arc::clone(&dropped),
            critical_dropped: Arc::new(AtomicU64::new(0)),
            pushed: 0,
            reserved: (capacity / 8).min(CRITICAL_RESERVE),
        },
        TelemetryConsumer {
            inner: consumer,
            dropped,
        },
    )
}

/// Slots kept for critical records (at most an eighth of the ring).
pub const CRITICAL_RESERVE: usize = 64;

/// The control thread's end of the ring.
pub struct TelemetryProducer<R> {
    inner: rtrb::Producer<R>,
    dropped: Arc<AtomicU64>,
    critical_dropped: Arc<AtomicU64>,
    pushed: u64,
    reserved: usize,
}

impl<R: Copy + Send> TelemetryProducer<R> {
    /// Pushes one routine record; never blocks, never allocates. Returns `false` (and
    /// counts a drop) when only the critical reserve is left.
    #[inline]
    pub fn push(&mut self, record: R) -> bool {
        if self.inner.slots() <= self.reserved {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        self.push_critical(record)
    }

    /// Pushes one critical record (it may use the reserve). Returns `false` (and counts it
    /// in both drop counters) only when the ring is completely full.
    #[inline]
    pub fn push_critical(&mut self, record: R) -> bool {
        match self.inner.push(record) {
            Ok(()) => {
                self.pushed += 1;
                true
            }
            Err(_) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                self.critical_dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Slots kept for critical records.
    pub fn reserved(&self) -> usize {
        self.reserved
    }

    /// Critical records lost because even the reserve was full.
    pub fn critical_dropped(&self) -> u64 {
        self.critical_dropped.load(Ordering::Relaxed)
    }

    /// The shared counter of lost critical records.
    pub fn critical_drop_counter(&self) -> Arc<AtomicU64> {
        Arc::clone(&self.critical_dropped)
    }

    /// Records accepted by the ring so far.
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// Records dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// The shared drop counter (for the supervisor or the statistics).
    pub fn drop_counter(&self) -> Arc<AtomicU64> {
        Arc::clone(&self.dropped)
    }

    /// Capacity in records.
    pub fn capacity(&self) -> usize {
        self.inner.buffer().capacity()
    }
}

impl<R> std::fmt::Debug for TelemetryProducer<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetryProducer")
            .field("capacity", &self.inner.buffer().capacity())
            .field("pushed", &self.pushed)
            .field("dropped", &self.dropped.load(Ordering::Relaxed))
            .finish()
    }
}

/// The logger thread's end of the ring.
pub struct TelemetryConsumer<R> {
    inner: rtrb::Consumer<R>,
    dropped: Arc<AtomicU64>,
}

impl<R: Copy + Send> TelemetryConsumer<R> {
    /// Takes the oldest record, if any.
    #[inline]
    pub fn pop(&mut self) -> Option<R> {
        self.inner.pop().ok()
    }

    /// Pops every record currently in the ring into `f`; returns how many.
    pub fn drain(&mut self, mut f: impl FnMut(&R)) -> usize {
        let mut n = 0;
        while let Ok(r) = self.inner.pop() {
            f(&r);
            n += 1;
        }
        n
    }

    /// Records waiting in the ring.
    pub fn len(&self) -> usize {
        self.inner.slots()
    }

    /// `true` when no record is waiting.
    pub fn is_empty(&self) -> bool {
        self.inner.is_empty()
    }

    /// `true` once the producer has been dropped (the control thread ended).
    pub fn is_abandoned(&self) -> bool {
        self.inner.is_abandoned()
    }

    /// Records dropped by the producer because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl<R> std::fmt::Debug for TelemetryConsumer<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetryConsumer")
            .field("waiting", &self.inner.slots())
            .field("dropped", &self.dropped.load(Ordering::Relaxed))
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_ring_drops_and_counts() {
        let (mut tx, mut rx) = telemetry_ring::<u64>(4);
        assert_eq!(tx.reserved(), 0, "a tiny ring keeps no reserve");
        for i in 0..10 {
            tx.push(i);
        }
        assert_eq!(tx.pushed(), 4);
        assert_eq!(tx.dropped(), 6);
        assert_eq!(rx.dropped(), 6);
        let mut got = Vec::new();
        assert_eq!(rx.drain(|r| got.push(*r)), 4);
        assert_eq!(got, vec![0, 1, 2, 3]);
        assert!(rx.is_empty());
        assert!(!rx.is_abandoned());
        drop(tx);
        assert!(rx.is_abandoned());
    }

    #[test]
    fn critical_records_use_the_reserve_routine_ones_do_not() {
        let (mut tx, mut rx) = telemetry_ring::<u64>(1024);
        assert_eq!(tx.reserved(), CRITICAL_RESERVE);
        // A stalled consumer: routine records fill the ring up to the reserve.
        let mut routine = 0;
        while tx.push(routine) {
            routine += 1;
        }
        assert_eq!(routine as usize, 1024 - CRITICAL_RESERVE);
        assert_eq!(tx.dropped(), 1);
        // Critical records still get in, up to the reserve.
        for i in 0..CRITICAL_RESERVE as u64 {
            assert!(tx.push_critical(1_000_000 + i), "critical record {i}");
        }
        assert!(!tx.push_critical(2_000_000), "the ring is full now");
        assert_eq!(tx.critical_dropped(), 1);
        let mut last = 0;
        rx.drain(|r| last = *r);
        assert_eq!(last, 1_000_000 + CRITICAL_RESERVE as u64 - 1);
    }

    #[test]
    fn records_cross_threads_in_order() {
        let (mut tx, mut rx) = telemetry_ring::<[u64; 25]>(64);
        let h = std::thread::spawn(move || {
            let mut next = 0u64;
            loop {
                match rx.pop() {
                    Some(r) => {
                        assert_eq!(r[0], next);
                        assert_eq!(r[24], next);
                        next += 1;
                    }
                    None if rx.is_abandoned() && rx.is_empty() => return (next, rx.dropped()),
                    None => std::thread::yield_now(),
                }
            }
        });
        let mut accepted = 0;
        for _ in 0..100_000u64 {
            // Only accepted records are numbered, so the consumer sees 0, 1, 2, ...
            if tx.push([accepted; 25]) {
                accepted += 1;
            }
        }
        let pushed = tx.pushed();
        let dropped = tx.dropped();
        drop(tx);
        let (seen, dropped_seen) = h.join().expect("consumer");
        assert_eq!(seen, pushed);
        assert_eq!(dropped_seen, dropped);
        assert_eq!(pushed + dropped, 100_000);
    }
}
