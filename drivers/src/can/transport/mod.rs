//! The transport under the protocol: the [`bus::CanBus`] trait, error frames, the
//! in-memory [`bus::MemoryBus`], and SocketCAN (`socket`, Linux only).

pub mod bus;
#[cfg(target_os = "linux")]
pub mod socket;
