//! CiA 402 drives over CANopen (CiA 301) on classic CAN: a pure protocol library, a thin
//! transport layer, the master that implements [`crate::Drive`], and a drive emulator.
//!
//! | module | what |
//! |---|---|
//! | [`frame`] | `CanFrame` (11-bit id, ≤ 8 bytes, `Copy`) and COB-ID helpers (CiA 301 §7.3.3) |
//! | [`nmt`] | NMT module control (§7.2.8.3.1) |
//! | [`heartbeat`] | heartbeat / boot-up (§7.2.8.3.2), 0x1016/0x1017 values |
//! | [`emcy`] | emergency messages (§7.2.7) |
//! | [`identity`] | 0x1018 identity, 0x1008–0x100A strings, the expected identity per axis |
//! | [`sdo`] | expedited and segmented-upload SDO, the CiA 301 abort codes (§7.2.4.3) |
//! | [`pdo`] | declarative PDO mappings, RPDO encoding, TPDO decoding, configuration order (§7.2.2) |
//! | [`cia402`] | controlword, statusword, master sequencer, drive automaton (CiA 402-2 §7.3) |
//! | [`busload`] | bus time per cycle and load at a rate, for both cycle layouts |
//! | [`cycle`] | cycle layouts (per-node, broadcast-torque) and the controlword schedule |
//! | [`config`] | `CanBusConfig` and its validation |
//! | [`calibration`] | counts ↔ joint angles, the start-up encoder check, offsets at a known pose |
//! | [`bus`] | the `CanBus` trait, error frames, the in-memory `MemoryBus` |
//! | `socket` | SocketCAN (`socketcan` 4.x), Linux only |
//! | [`master`] | `CanMaster`: bring-up, the cyclic read/write, counters |
//! | [`emulator`] | four emulated drives (an emulator, for tests and vcan) |
//!
//! Every decoder accepts any id and any byte slice and returns a `Result`; none panics.
//! Everything but `socket` is platform-independent.

pub mod calibration;
#[cfg(feature = "emulator")]
pub mod emulator;
pub mod joints;
pub mod master;
pub mod plan;
pub mod protocol;
pub mod transport;

// The protocol, plan and transport modules under their old paths
// (`dualv_drivers::can::cia402`, `can::config`, `can::bus`, ...): the grouping is for
// the reader, the paths stay.
pub use plan::{busload, config, cycle};
pub use protocol::{cia402, emcy, frame, heartbeat, identity, nmt, pdo, sdo};
pub use transport::bus;
#[cfg(target_os = "linux")]
pub use transport::socket;

pub use bus::{BusError, BusOffSwitch, CanBus, MemoryBus};
pub use config::{CanBusConfig, PdoConfig};
pub use cycle::{BroadcastTorque, CycleLayout};
#[cfg(feature = "emulator")]
pub use emulator::{EmulatedPlant, Emulator, EmulatorConfig, FaultCommand, FaultInjection};
pub use frame::CanFrame;
pub use identity::{DriveIdentity, ExpectedIdentity};
pub use master::{
    BringUpFailure, BusCounters, CanInfo, CanMaster, NodeDiagnostics, SharedBusCounters,
    SharedCanInfo,
};
pub use pdo::MappedObject;
pub use plan::error::CanConfigError;
#[cfg(target_os = "linux")]
pub use socket::SocketCanBus;
