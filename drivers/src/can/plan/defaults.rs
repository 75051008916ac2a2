//! The Dual-V defaults of the CAN backend, each written once on this side:
//! [`CanBusConfig::dual_v_default`](super::config::CanBusConfig::dual_v_default) and
//! [`BroadcastTorque::default`](super::cycle::BroadcastTorque::default) are built from
//! these, and nothing else in the crate spells a default.
//!
//! Names and units follow the `[can]` keys of the configuration file
//! (`DEFAULT_<KEY>`), so that the configuration crate's schema defaults and its CAN
//! example can be set beside them key by key; a daemon test maps the example through the
//! daemon's `[can]` mapping and compares the result with `dual_v_default`. The last group
//! has no `[can]` key: the daemon derives or fixes those values itself.

use crate::AXES;
use crate::can::protocol::pdo::MappedObject;

/// `interface`: the SocketCAN interface.
pub const DEFAULT_INTERFACE: &str = "can0";
/// `bitrate_bps`: classic CAN at 1 Mbit/s (for the bus-load check only).
pub const DEFAULT_BITRATE_BPS: u32 = 1_000_000;
/// `max_bus_load_percent`: the share of the bus the cyclic traffic may plan for (%).
pub const DEFAULT_MAX_BUS_LOAD_PERCENT: f64 = 60.0;
/// `node_ids`: the CANopen node id of the drive of q1..q4.
pub const DEFAULT_NODE_IDS: [u8; AXES] = [1, 2, 3, 4];
/// `master_node_id`: 127, the highest node id, which no drive uses.
pub const DEFAULT_MASTER_NODE_ID: u8 = 127;
/// `encoder_increments_per_rev`: 2^20 increments per joint revolution.
pub const DEFAULT_ENCODER_INCREMENTS_PER_REV: u32 = 1 << 20;
/// `joint_offset_rad`: joint angle 0 at count 0 (uncalibrated).
pub const DEFAULT_JOINT_OFFSET_RAD: [f64; AXES] = [0.0; AXES];
/// `joint_direction`: every encoder counts the way its joint angle grows.
pub const DEFAULT_JOINT_DIRECTION: [i8; AXES] = [1; AXES];
/// `rated_torque_mnm`: 0x6076 of the ETEL drives (mN·m).
pub const DEFAULT_RATED_TORQUE_MNM: u32 = 127_000;
/// `boot_timeout_ms`: bring-up waits this long for every node to be heard.
pub const DEFAULT_BOOT_TIMEOUT_MS: u32 = 5000;
/// `sdo_timeout_ms`: one SDO transfer or segment. 100 ms was too short on a loaded host
/// (a slow answer is not a dead node); the timeout costs time only when a node is silent.
pub const DEFAULT_SDO_TIMEOUT_MS: u32 = 500;
/// `enable_timeout_ms`: the controlword sequence to operation enabled / ready to switch
/// on.
pub const DEFAULT_ENABLE_TIMEOUT_MS: u32 = 2000;
/// `first_sync_timeout_ms`: after NMT start, every node's first TPDO answering a SYNC.
pub const DEFAULT_FIRST_SYNC_TIMEOUT_MS: u32 = 1000;
/// `write_abort_connection_option`: 0x6007 is written at bring-up.
pub const DEFAULT_WRITE_ABORT_CONNECTION_OPTION: bool = true;
/// `abort_connection_option`: 0x6007 = 1, fault when the master's heartbeat is lost.
pub const DEFAULT_ABORT_CONNECTION_OPTION: i16 = 1;
/// `pdo_timeout_cycles`: TPDOs missing this many consecutive cycles are a fault.
pub const DEFAULT_PDO_TIMEOUT_CYCLES: u32 = 3;
/// `heartbeat_producer_ms`: 0x1017 written to the drives.
pub const DEFAULT_HEARTBEAT_PRODUCER_MS: u16 = 100;
/// `heartbeat_consumer_ms`: 0x1016:01 written to the drives for the master's heartbeat.
pub const DEFAULT_HEARTBEAT_CONSUMER_MS: u16 = 300;
/// `rpdo`: RPDO1 = controlword + target torque (4 bytes).
pub const DEFAULT_RPDO: &[&[MappedObject]] =
    &[&[MappedObject::CONTROLWORD, MappedObject::TARGET_TORQUE]];
/// `tpdo`: TPDO1 = statusword + position actual (6 bytes), TPDO2 = velocity actual. Only
/// TPDO1 is enabled on the bus: the later ones carry velocity, which the controller does
/// not use; they are written to the drives but left disabled to save bus time.
pub const DEFAULT_TPDO: &[&[MappedObject]] = &[
    &[MappedObject::STATUSWORD, MappedObject::POSITION_ACTUAL],
    &[MappedObject::VELOCITY_ACTUAL],
];
/// `broadcast_cob_id`: 0x200, the RPDO1 id of node 0, which no node has (node ids are
/// 1..=127), so it collides with nothing of the predefined connection set. It sorts after
/// every TPDO1 (0x181..) and before the controlword RPDO2s (0x301..).
pub const DEFAULT_BROADCAST_COB_ID: u16 = 0x200;
/// `controlword_refresh_cycles`: an unchanged controlword is resent after at most this
/// many cycles (0.1 s at 1 kHz, below the drives' 0.3 s heartbeat-consumer time).
pub const DEFAULT_CONTROLWORD_REFRESH_CYCLES: u32 = 100;

// Not `[can]` defaults: the daemon takes the torque limit from `limits.torque_nm` and the
// SYNC → TPDO wait from `sync_timeout_us` (default 0: 60 % of the control period), and
// keeps the rest, which have no key.

/// The torque clamp (N·m) of a configuration built without the daemon.
pub const DEFAULT_TORQUE_LIMIT_NM: f64 = 60.0;
/// The SYNC → TPDO wait (µs) of a configuration built without the daemon (tests,
/// benchmarks). Not the default of `sync_timeout_us`, which is 0 = 60 % of the period.
pub const DEFAULT_SYNC_WAIT_US: u32 = 800;
/// Period of the bring-up cycles (SYNC + controlword) of the enable sequence (ms).
pub const DEFAULT_BRINGUP_PERIOD_MS: u32 = 5;
/// Bound, in control periods, of the sequences run inside the control loop.
pub const DEFAULT_ENABLE_TIMEOUT_CYCLES: u32 = 1000;
/// Period of the master's own heartbeat (ms).
pub const DEFAULT_MASTER_HEARTBEAT_MS: u16 = 100;
