//! The CANopen protocol, one file per CiA service: pure encoders and decoders over
//! [`frame::CanFrame`], no bus, no clock, no state beyond what a service itself defines
//! (the CiA 402 automata). Every decoder accepts any id and any byte slice and returns a
//! `Result`; none panics.
//!
//! | module | service | spec |
//! |---|---|---|
//! | [`frame`] | `CanFrame` (11-bit id, ≤ 8 bytes, `Copy`), COB-IDs of the predefined connection set | CiA 301 §7.3.3 |
//! | [`nmt`] | NMT module control | CiA 301 §7.2.8.3.1 |
//! | [`heartbeat`] | heartbeat and boot-up, 0x1016/0x1017 values | CiA 301 §7.2.8.3.2 |
//! | [`emcy`] | emergency messages | CiA 301 §7.2.7 |
//! | [`identity`] | identity and visible strings, the expected identity per axis | CiA 301 objects 0x1018, 0x1008–0x100A |
//! | [`sdo`] | expedited and segmented-upload SDO, the abort codes | CiA 301 §7.2.4.3 |
//! | [`pdo`] | declarative PDO mappings, RPDO encoding, TPDO decoding, configuration order | CiA 301 §7.2.2, §7.4.7.1 |
//! | [`cia402`] | controlword, statusword, master sequencer, drive automaton | CiA 402-2 §7.3 |

pub mod cia402;
pub mod emcy;
pub mod frame;
pub mod heartbeat;
pub mod identity;
pub mod nmt;
pub mod pdo;
pub mod sdo;
