//! What the master counts: frames by kind and fate, cycles, clamped torques. Plain
//! integers on the control thread, published after every cycle to a lock-free
//! [`SharedBusCounters`] (relaxed atomic stores) for the supervisor thread: nothing here
//! allocates or locks.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use super::CanMaster;
use crate::AXES;
use crate::can::transport::bus::CanBus;

macro_rules! counters {
    ($($(#[$doc:meta])* $name:ident),* $(,)?) => {
        /// Counts of the frames the master saw, by kind, and of the cycles it ran.
        /// Frames counted as malformed, unexpected, late or foreign were not acted on.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
        pub struct BusCounters {
            $($(#[$doc])* pub $name: u64,)*
            /// Cycles in which a node's TPDOs were incomplete, per axis.
            pub tpdo_missed: [u64; AXES],
        }

        /// The counters, shared lock-free with the supervisor thread: the control thread
        /// publishes after every cycle (relaxed atomic stores), the supervisor takes a
        /// [`SharedBusCounters::snapshot`].
        #[derive(Debug, Clone, Default)]
        pub struct SharedBusCounters(Arc<SharedInner>);

        #[derive(Debug, Default)]
        struct SharedInner {
            $($name: AtomicU64,)*
            tpdo_missed: [AtomicU64; AXES],
        }

        impl SharedBusCounters {
            pub(super) fn publish(&self, c: &BusCounters) {
                $(self.0.$name.store(c.$name, Ordering::Relaxed);)*
                for (a, v) in self.0.tpdo_missed.iter().zip(c.tpdo_missed) {
                    a.store(v, Ordering::Relaxed);
                }
            }

            /// The last published values (fields may be from adjacent cycles).
            pub fn snapshot(&self) -> BusCounters {
                let mut c = BusCounters {
                    $($name: self.0.$name.load(Ordering::Relaxed),)*
                    tpdo_missed: [0; AXES],
                };
                for (v, a) in c.tpdo_missed.iter_mut().zip(&self.0.tpdo_missed) {
                    *v = a.load(Ordering::Relaxed);
                }
                c
            }
        }
    };
}

counters! {
    /// `read` calls that sent a SYNC.
    cycles,
    /// TPDOs decoded and used.
    tpdo_received,
    /// TPDOs that arrived before this cycle's SYNC (late from an earlier cycle): dropped.
    tpdo_late,
    /// A second copy of a TPDO in the same cycle: dropped.
    tpdo_duplicate,
    /// TPDOs whose length does not match the mapping: dropped.
    tpdo_malformed,
    /// EMCY messages from the configured nodes.
    emcy_received,
    /// EMCY frames that failed to decode.
    emcy_malformed,
    /// Heartbeats and boot-up messages from the configured nodes.
    heartbeat_received,
    /// Heartbeat frames that failed to decode.
    heartbeat_malformed,
    /// SDO responses nobody was waiting for (stale, or wrong object).
    sdo_unexpected,
    /// SDO responses that failed to decode.
    sdo_malformed,
    /// Frames of other nodes, other services or disabled PDOs.
    foreign,
    /// Non-fatal error frames (lost arbitration, protocol errors, warnings).
    error_frames,
    /// Commanded torques clamped to the torque limit or the i16 range.
    torque_saturated,
    /// Non-finite commanded torques (sent as zero).
    torque_non_finite,
    /// Heartbeats the master sent.
    master_heartbeats,
    /// Frames with a 29-bit (extended) id the bus received and dropped (CiA 301 uses
    /// 11-bit ids only).
    extended_frames,
    /// Remote (RTR) frames the bus received and dropped.
    remote_frames,
}

impl<B: CanBus> CanMaster<B> {
    /// Counters as of now (control thread).
    pub fn counters(&self) -> BusCounters {
        self.counters
    }

    /// A handle through which another thread reads the counters.
    pub fn shared_counters(&self) -> SharedBusCounters {
        self.shared.clone()
    }

    /// Publish the counters to the shared handle (after every cycle and phase change).
    pub(super) fn publish(&mut self) {
        let (extended, remote) = self.bus.ignored_frames();
        self.counters.extended_frames = extended;
        self.counters.remote_frames = remote;
        self.shared.publish(&self.counters);
    }
}
