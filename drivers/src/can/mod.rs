//! CiA 402 drives over CANopen (CiA 301) on classic CAN: a pure protocol library, the
//! plan (configuration and cycle layouts), a thin transport layer, the master that
//! implements [`crate::Drive`], and a drive emulator. The layers, lowest first; each
//! imports only from the rows before it:
//!
//! | module | what |
//! |---|---|
//! | [`protocol`] | one file per CiA service: [`frame`] (CiA 301 §7.3.3), [`nmt`] (§7.2.8.3.1), [`heartbeat`] (§7.2.8.3.2), [`emcy`] (§7.2.7), [`identity`] (0x1018, 0x1008–0x100A), [`sdo`] (§7.2.4.3), [`pdo`] (§7.2.2), [`cia402`] (CiA 402-2 §7.3) |
//! | [`plan`] | [`config`] (`CanBusConfig`, its validation), [`cycle`] (per-node, broadcast-torque), [`busload`], [`defaults`] (every default once), `error` (`CanConfigError`) |
//! | [`transport`] | [`bus`] (the `CanBus` trait, error frames, the in-memory `MemoryBus`), `socket` (SocketCAN, Linux only) |
//! | [`joints`] | `JointMap`: counts ↔ rad, joint ↔ drive torque sign, per axis |
//! | [`master`] | `CanMaster` by phase: bring-up, enable sequences, the cyclic exchange, the SDO client, counters, bring-up info |
//! | [`calibration`] | above the master: the start-up encoder check, offsets at a known pose |
//! | `emulator` | four emulated drives (an emulator, for tests and vcan), cargo feature `emulator` |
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
pub use plan::{busload, config, cycle, defaults};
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
