//! The stop line: how `estop` and `stop` reach the control thread without sharing
//! anything with validation, the command queue or its lock.
//!
//! Two request counters (`AtomicU64`), one per kind, written by the command side (one
//! `fetch_add`, whatever else is going on) and read by the control thread at the start of
//! every period, before it looks at the command queue. A counter above the last sequence
//! the control thread took means "a request is waiting": the control thread takes the
//! latest (several requests in one period are one stop) and publishes, in the status
//! snapshot, the sequence and the cycle at which it took each kind (`status::StopTaken`). The
//! reply to a request is sent once the snapshot shows its sequence taken.
//!
//! Commands carry a [`StopStamp`], the counters at the moment their request line was
//! complete: a command that arrived before an `estop` the control thread has since taken
//! is superseded (never executed), as is a motion command (`move-to`, `run`) that arrived
//! before a taken `stop`. So a stop is never undone by a command sent before it that was
//! still being validated.

use std::sync::atomic::{AtomicU64, Ordering};

/// Which stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopKind {
    /// Zero torque and drives disabled in the period that takes it (Fault, code 9).
    Estop,
    /// Brake to rest and hold.
    Stop,
}

impl StopKind {
    pub fn name(self) -> &'static str {
        match self {
            StopKind::Estop => "estop",
            StopKind::Stop => "stop",
        }
    }
}

/// The request counters. Lock-free; any number of writers, one reader (the control thread).
#[derive(Debug, Default)]
pub struct StopLine {
    estop: AtomicU64,
    stop: AtomicU64,
}

/// The stop requests made before a command arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StopStamp {
    pub estops: u64,
    pub stops: u64,
}

impl StopLine {
    fn counter(&self, kind: StopKind) -> &AtomicU64 {
        match kind {
            StopKind::Estop => &self.estop,
            StopKind::Stop => &self.stop,
        }
    }

    /// Raise a request; its sequence number (taken once the snapshot shows it or later).
    pub fn request(&self, kind: StopKind) -> u64 {
        self.counter(kind).fetch_add(1, Ordering::AcqRel) + 1
    }

    /// The latest request sequence of `kind` (0: none yet).
    #[inline]
    pub fn requested(&self, kind: StopKind) -> u64 {
        self.counter(kind).load(Ordering::Acquire)
    }

    /// Both counters now, for a command that has just arrived.
    pub fn stamp(&self) -> StopStamp {
        StopStamp {
            estops: self.requested(StopKind::Estop),
            stops: self.requested(StopKind::Stop),
        }
    }
}

/// Whether a command stamped `stamp` must be dropped, given the sequences of the latest
/// estop and stop taken. `moves`: the command starts a motion (`move-to`, `run`).
#[inline]
pub fn superseded(stamp: StopStamp, moves: bool, estop_taken: u64, stop_taken: u64) -> bool {
    stamp.estops < estop_taken || (moves && stamp.stops < stop_taken)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_count_and_stamps_order_commands_against_stops() {
        let line = StopLine::default();
        let before = line.stamp();
        assert_eq!(before, StopStamp::default());
        assert_eq!(line.request(StopKind::Stop), 1);
        assert_eq!(line.request(StopKind::Stop), 2);
        assert_eq!(line.request(StopKind::Estop), 1);
        let after = line.stamp();
        assert_eq!(
            after,
            StopStamp {
                estops: 1,
                stops: 2
            }
        );
        let (none, estop, stop) = (0, 1, 2);
        // Sent before the estop: dropped, motion or not.
        assert!(superseded(before, false, estop, none));
        assert!(superseded(before, true, estop, none));
        // Sent before a stop: only motion is dropped.
        assert!(superseded(before, true, none, stop));
        assert!(!superseded(before, false, none, stop));
        // Sent after both: kept.
        assert!(!superseded(after, true, estop, stop));
    }
}
