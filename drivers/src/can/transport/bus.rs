//! The transport under the protocol: a [`CanBus`] sends and receives [`CanFrame`]s.
//! [`MemoryBus`] is an in-process pair for tests and benchmarks (no sockets, no kernel);
//! the SocketCAN implementation is in `socket` (Linux only). The Linux error-frame
//! layout (`linux/can/error.h`) is decoded here, platform-independently, so that it can
//! be tested everywhere.

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::time::Duration;

use crate::can::protocol::frame::CanFrame;

/// `CAN_ERR_TX_TIMEOUT`: TX timeout (by netdevice driver).
pub const CAN_ERR_TX_TIMEOUT: u32 = 0x0001;
/// `CAN_ERR_LOSTARB`: lost arbitration (`data[0]` = bit).
pub const CAN_ERR_LOSTARB: u32 = 0x0002;
/// `CAN_ERR_CRTL`: controller problems (`data[1]`).
pub const CAN_ERR_CRTL: u32 = 0x0004;
/// `CAN_ERR_PROT`: protocol violations (`data[2]`, `data[3]`).
pub const CAN_ERR_PROT: u32 = 0x0008;
/// `CAN_ERR_TRX`: transceiver status (`data[4]`).
pub const CAN_ERR_TRX: u32 = 0x0010;
/// `CAN_ERR_ACK`: no ACK on transmission.
pub const CAN_ERR_ACK: u32 = 0x0020;
/// `CAN_ERR_BUSOFF`: bus off.
pub const CAN_ERR_BUSOFF: u32 = 0x0040;
/// `CAN_ERR_BUSERROR`: bus error (may flood).
pub const CAN_ERR_BUSERROR: u32 = 0x0080;
/// `CAN_ERR_RESTARTED`: controller restarted.
pub const CAN_ERR_RESTARTED: u32 = 0x0100;
/// `CAN_ERR_CNT`: TX/RX error counters in `data[6]`, `data[7]`.
pub const CAN_ERR_CNT: u32 = 0x0200;
/// `data[1]` of `CAN_ERR_CRTL`: reached error passive on RX.
pub const CAN_ERR_CRTL_RX_PASSIVE: u8 = 0x10;
/// `data[1]` of `CAN_ERR_CRTL`: reached error passive on TX.
pub const CAN_ERR_CRTL_TX_PASSIVE: u8 = 0x20;

/// Code of [`BusError::Disconnected`] in [`BusError::code`].
pub const CODE_DISCONNECTED: u32 = 0xC000_0000;
/// Flag of OS errors in [`BusError::code`] (errno in the low bits).
pub const CODE_OS_ERROR: u32 = 0x8000_0000;

/// A transport failure. `Copy`, so it can be reported from the control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusError {
    /// The controller went bus-off (`CAN_ERR_BUSOFF`).
    BusOff,
    /// An error frame other than bus-off: `class` are the `CAN_ERR_*` bits of its id.
    ErrorFrame {
        /// `CAN_ERR_*` class bits.
        class: u32,
        /// The error frame's data bytes.
        data: [u8; 8],
    },
    /// The transmit queue is full (ENOBUFS / a full `MemoryBus` channel): no one ACKs.
    TxQueueFull,
    /// An OS error on the socket.
    Io {
        /// errno.
        errno: i32,
    },
    /// The other end of a `MemoryBus` is gone.
    Disconnected,
}

impl BusError {
    /// The number reported in [`crate::DriveError::Bus`]: the `CAN_ERR_*` class bits for
    /// error frames, `0x8000_0000 | errno` for OS errors, [`CODE_DISCONNECTED`] for a
    /// closed in-memory bus.
    pub const fn code(&self) -> u32 {
        match *self {
            BusError::BusOff => CAN_ERR_BUSOFF,
            BusError::ErrorFrame { class, .. } => class,
            BusError::TxQueueFull => CODE_OS_ERROR | 105, // ENOBUFS
            BusError::Io { errno } => CODE_OS_ERROR | (errno as u32 & 0x7FFF_FFFF),
            BusError::Disconnected => CODE_DISCONNECTED,
        }
    }

    /// The error for a received error frame: [`BusError::BusOff`] when the bus-off bit
    /// is set, else [`BusError::ErrorFrame`].
    pub const fn from_error_frame(class: u32, data: [u8; 8]) -> Self {
        if class & CAN_ERR_BUSOFF != 0 {
            BusError::BusOff
        } else {
            BusError::ErrorFrame { class, data }
        }
    }

    /// Whether the bus can no longer be trusted: bus-off, error passive, TX timeout, a
    /// full queue, an OS error, a closed bus. Other error frames (lost arbitration, a
    /// single protocol error, error warning, restarted) are counted and tolerated; the
    /// per-node PDO timeout catches their consequences.
    pub const fn is_fatal(&self) -> bool {
        match *self {
            BusError::ErrorFrame { class, data } => ErrorFrameInfo::decode(class, &data).is_fatal(),
            _ => true,
        }
    }
}

impl fmt::Display for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            BusError::BusOff => write!(f, "CAN controller is bus-off"),
            BusError::ErrorFrame { class, data } => {
                write!(f, "CAN error frame class 0x{class:03X} data {data:02X?}")
            }
            BusError::TxQueueFull => write!(f, "CAN transmit queue full (no ACK on the bus?)"),
            BusError::Io { errno } => write!(f, "CAN socket error (errno {errno})"),
            BusError::Disconnected => write!(f, "in-memory CAN bus disconnected"),
        }
    }
}

impl std::error::Error for BusError {}

/// An error frame decoded (`linux/can/error.h`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ErrorFrameInfo {
    /// `CAN_ERR_BUSOFF`.
    pub bus_off: bool,
    /// `CAN_ERR_CRTL` with RX or TX passive.
    pub error_passive: bool,
    /// `CAN_ERR_CRTL` with RX or TX warning.
    pub error_warning: bool,
    /// `CAN_ERR_TX_TIMEOUT`.
    pub tx_timeout: bool,
    /// `CAN_ERR_ACK`.
    pub no_ack: bool,
    /// `CAN_ERR_LOSTARB`.
    pub lost_arbitration: bool,
    /// `CAN_ERR_PROT` or `CAN_ERR_BUSERROR`.
    pub protocol: bool,
    /// `CAN_ERR_RESTARTED`.
    pub restarted: bool,
    /// TX/RX error counters when `CAN_ERR_CNT` is set.
    pub counters: Option<(u8, u8)>,
}

impl ErrorFrameInfo {
    /// Decode the class bits and data of an error frame. Total.
    pub const fn decode(class: u32, data: &[u8; 8]) -> Self {
        let crtl = if class & CAN_ERR_CRTL != 0 {
            data[1]
        } else {
            0
        };
        Self {
            bus_off: class & CAN_ERR_BUSOFF != 0,
            error_passive: crtl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE) != 0,
            error_warning: crtl & 0x0C != 0,
            tx_timeout: class & CAN_ERR_TX_TIMEOUT != 0,
            no_ack: class & CAN_ERR_ACK != 0,
            lost_arbitration: class & CAN_ERR_LOSTARB != 0,
            protocol: class & (CAN_ERR_PROT | CAN_ERR_BUSERROR) != 0,
            restarted: class & CAN_ERR_RESTARTED != 0,
            counters: if class & CAN_ERR_CNT != 0 {
                Some((data[6], data[7]))
            } else {
                None
            },
        }
    }

    /// See [`BusError::is_fatal`].
    pub const fn is_fatal(&self) -> bool {
        self.bus_off || self.error_passive || self.tx_timeout
    }
}

/// A CAN transport.
pub trait CanBus {
    /// Queue one frame for transmission. Must not block beyond the driver's queue.
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError>;
    /// Receive one frame, waiting at most `timeout` (`Duration::ZERO` polls). `Ok(None)`
    /// when nothing arrived in time. Error frames come back as `Err`.
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError>;
    /// Frames received and dropped by the transport because CiA 301 has no use for
    /// them: (extended 29-bit id, remote/RTR). Default: none.
    fn ignored_frames(&self) -> (u64, u64) {
        (0, 0)
    }
}

/// A bus behind a pointer is that bus: `&mut B` and `Box<B>` forward every call.
macro_rules! forward_can_bus {
    ($($pointer:ty),*) => {$(
        impl<B: CanBus + ?Sized> CanBus for $pointer {
            fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
                (**self).send(f)
            }
            fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
                (**self).recv(timeout)
            }
            fn ignored_frames(&self) -> (u64, u64) {
                (**self).ignored_frames()
            }
        }
    )*};
}

forward_can_bus!(&mut B, Box<B>);

/// Switch that puts a [`MemoryBus`] pair into bus-off (both ends report
/// [`BusError::BusOff`] on every call until cleared). Cloneable, thread-safe.
#[derive(Debug, Clone, Default)]
pub struct BusOffSwitch(Arc<AtomicBool>);

impl BusOffSwitch {
    /// Enter (`true`) or leave (`false`) bus-off.
    pub fn set(&self, bus_off: bool) {
        self.0.store(bus_off, Ordering::SeqCst);
    }

    /// Current state.
    pub fn is_bus_off(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// One end of an in-memory point-to-point CAN bus: what one end sends the other
/// receives, in order. Bounded (no allocation per frame); a full queue reports
/// [`BusError::TxQueueFull`], as a real socket with no one ACKing would.
#[derive(Debug)]
pub struct MemoryBus {
    tx: SyncSender<CanFrame>,
    rx: Receiver<CanFrame>,
    bus_off: BusOffSwitch,
}

impl MemoryBus {
    /// Default queue depth per direction.
    pub const DEFAULT_CAPACITY: usize = 4096;

    /// Two connected ends with the default capacity.
    pub fn pair() -> (MemoryBus, MemoryBus) {
        Self::pair_with_capacity(Self::DEFAULT_CAPACITY)
    }

    /// Two connected ends, each direction holding at most `capacity` frames.
    pub fn pair_with_capacity(capacity: usize) -> (MemoryBus, MemoryBus) {
        let (a_tx, b_rx) = std::sync::mpsc::sync_channel(capacity);
        let (b_tx, a_rx) = std::sync::mpsc::sync_channel(capacity);
        let bus_off = BusOffSwitch::default();
        (
            MemoryBus {
                tx: a_tx,
                rx: a_rx,
                bus_off: bus_off.clone(),
            },
            MemoryBus {
                tx: b_tx,
                rx: b_rx,
                bus_off,
            },
        )
    }

    /// The bus-off switch shared by both ends.
    pub fn bus_off_switch(&self) -> BusOffSwitch {
        self.bus_off.clone()
    }
}

impl CanBus for MemoryBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        if self.bus_off.is_bus_off() {
            return Err(BusError::BusOff);
        }
        match self.tx.try_send(*f) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => Err(BusError::TxQueueFull),
            Err(TrySendError::Disconnected(_)) => Err(BusError::Disconnected),
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        if self.bus_off.is_bus_off() {
            return Err(BusError::BusOff);
        }
        let r = if timeout.is_zero() {
            self.rx.try_recv().map_err(|e| match e {
                TryRecvError::Empty => RecvTimeoutError::Timeout,
                TryRecvError::Disconnected => RecvTimeoutError::Disconnected,
            })
        } else {
            self.rx.recv_timeout(timeout)
        };
        match r {
            Ok(f) => Ok(Some(f)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(BusError::Disconnected),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn memory_bus_pair() {
        let (mut a, mut b) = MemoryBus::pair_with_capacity(2);
        let f = CanFrame::new(0x181, &[1, 2]).unwrap();
        a.send(&f).unwrap();
        assert_eq!(b.recv(Duration::ZERO).unwrap(), Some(f));
        assert_eq!(b.recv(Duration::from_millis(1)).unwrap(), None);
        assert_eq!(a.recv(Duration::ZERO).unwrap(), None, "no echo");
        a.send(&f).unwrap();
        a.send(&f).unwrap();
        assert_eq!(a.send(&f), Err(BusError::TxQueueFull));
        let sw = a.bus_off_switch();
        sw.set(true);
        assert_eq!(b.recv(Duration::ZERO), Err(BusError::BusOff));
        assert_eq!(a.send(&f), Err(BusError::BusOff));
        sw.set(false);
        assert_eq!(b.recv(Duration::ZERO).unwrap(), Some(f));
        drop(a);
        assert_eq!(b.recv(Duration::ZERO).unwrap(), Some(f));
        assert_eq!(b.recv(Duration::ZERO), Err(BusError::Disconnected));
        assert_eq!(b.send(&f), Err(BusError::Disconnected));
    }

    #[test]
    fn error_frames() {
        let busoff = ErrorFrameInfo::decode(CAN_ERR_BUSOFF, &[0; 8]);
        assert!(busoff.bus_off && busoff.is_fatal());
        let passive =
            ErrorFrameInfo::decode(CAN_ERR_CRTL | CAN_ERR_CNT, &[0, 0x20, 0, 0, 0, 0, 130, 0]);
        assert!(passive.error_passive && passive.is_fatal());
        assert_eq!(passive.counters, Some((130, 0)));
        let warning = ErrorFrameInfo::decode(CAN_ERR_CRTL, &[0, 0x08, 0, 0, 0, 0, 0, 0]);
        assert!(warning.error_warning && !warning.is_fatal());
        let arb = BusError::ErrorFrame {
            class: CAN_ERR_LOSTARB,
            data: [3, 0, 0, 0, 0, 0, 0, 0],
        };
        assert!(!arb.is_fatal());
        assert_eq!(arb.code(), CAN_ERR_LOSTARB);
        assert!(BusError::BusOff.is_fatal());
        assert_eq!(
            BusError::from_error_frame(CAN_ERR_BUSOFF | CAN_ERR_CRTL, [0; 8]),
            BusError::BusOff
        );
        assert!(!BusError::from_error_frame(CAN_ERR_PROT, [0; 8]).is_fatal());
        assert_eq!(BusError::Io { errno: 19 }.code(), 0x8000_0013);
        assert_eq!(BusError::TxQueueFull.code(), 0x8000_0069);
    }

    proptest! {
        #[test]
        fn error_frame_decode_any(class in any::<u32>(), data in any::<[u8; 8]>()) {
            let i = ErrorFrameInfo::decode(class, &data);
            prop_assert_eq!(i.bus_off, class & CAN_ERR_BUSOFF != 0);
            let _ = BusError::ErrorFrame { class, data }.is_fatal();
        }
    }
}
