//! Every default of the configuration, in one place: the value a key takes when the file
//! leaves it out. The range checks (`ranges/`) and the error messages read them from
//! here; so may the backends, e.g. the CAN master's Dual-V defaults.
//!
//! A constant is named `DEFAULT_` + the key's leaf, with the section in front where
//! another section has a key of the same leaf (`DEFAULT_MODEL_COULOMB_SMOOTHING_RAD_S`:
//! `plant.coulomb_smoothing_rad_s` has no default). Keys with no default (most of them:
//! a robot's numbers must be written down) are not here, except the `[can]` keys
//! `CAN_EXAMPLE_TOML` fills in (`CAN_EXAMPLE_*`). Keys whose absence means "none" (an
//! absent `[can]` section, no `[[can.expected_identity]]`) have no constant either.
//!
//! serde's `default = "…"` takes a function, not a constant: the functions at the end
//! return the constants and nothing else.

/// The shipped default configuration (`config/dual-v.toml`).
pub const EMBEDDED_TOML: &str = include_str!("../../dual-v.toml");

/// The origin name errors use for [`EMBEDDED_TOML`].
pub const EMBEDDED_ORIGIN: &str = "dual-v.toml (embedded default)";

use super::names::{CycleLayoutName, EncoderNoiseModel, PdoObject, TelemetryErrorPolicy};

// [model]: the paper's model has no joint losses.

/// `model.coulomb_friction_nm` (N·m per joint): none.
pub const DEFAULT_MODEL_COULOMB_FRICTION_NM: [f64; 4] = [0.0; 4];
/// `model.viscous_friction_nms_per_rad` (N·m·s/rad per joint): none.
pub const DEFAULT_MODEL_VISCOUS_FRICTION_NMS_PER_RAD: [f64; 4] = [0.0; 4];
/// `model.cogging_sin_nm` (N·m per joint): none.
pub const DEFAULT_MODEL_COGGING_SIN_NM: [f64; 4] = [0.0; 4];
/// `model.cogging_cos_nm` (N·m per joint): none.
pub const DEFAULT_MODEL_COGGING_COS_NM: [f64; 4] = [0.0; 4];
/// `model.coulomb_smoothing_rad_s`: ε of `tanh(q̇ / ε)` (rad/s).
pub const DEFAULT_MODEL_COULOMB_SMOOTHING_RAD_S: f64 = 0.01;
/// `model.cogging_periods_per_rev`: N of the cogging term.
pub const DEFAULT_MODEL_COGGING_PERIODS_PER_REV: u32 = 32;

// [plant]

/// `plant.encoder_noise_model`: the model before the key existed.
pub const DEFAULT_ENCODER_NOISE_MODEL: EncoderNoiseModel = EncoderNoiseModel::Uniform;
/// `plant.start_offset_mm`: of the order of the soft gains' tracking error.
pub const DEFAULT_START_OFFSET_MM: f64 = 0.1;
/// `plant.start_offset_deg`.
pub const DEFAULT_START_OFFSET_DEG: f64 = 0.02;

// [plant]: the effects of a real robot (docs/simulation.md), every one off.

/// `plant.current_loop_hz`: the command acts at once (no current-loop lag).
pub const DEFAULT_CURRENT_LOOP_HZ: f64 = 0.0;
/// `plant.torque_constant_error`: every torque constant exact.
pub const DEFAULT_TORQUE_CONSTANT_ERROR: [f64; 4] = [0.0; 4];
/// `plant.torque_ripple_fraction`: no torque ripple.
pub const DEFAULT_TORQUE_RIPPLE_FRACTION: f64 = 0.0;
/// `plant.torque_ripple_periods_per_rev`: (read only with a ripple fraction).
pub const DEFAULT_TORQUE_RIPPLE_PERIODS_PER_REV: u32 = 0;
/// `plant.measurement_delay_periods`: the reading of the current period.
pub const DEFAULT_MEASUREMENT_DELAY_PERIODS: u32 = 0;
/// `plant.encoder_interpolation_error_counts`: no interpolation error.
pub const DEFAULT_ENCODER_INTERPOLATION_ERROR_COUNTS: f64 = 0.0;
/// `plant.encoder_signal_periods_per_rev`: (read only with an interpolation error).
pub const DEFAULT_ENCODER_SIGNAL_PERIODS_PER_REV: u32 = 0;
/// `plant.stribeck_excess_friction_nm`: no Stribeck rise.
pub const DEFAULT_STRIBECK_EXCESS_FRICTION_NM: f64 = 0.0;
/// `plant.stribeck_velocity_rad_s`: (read only with a Stribeck rise).
pub const DEFAULT_STRIBECK_VELOCITY_RAD_S: f64 = 0.0;
/// `plant.friction_position_fraction`: Coulomb friction independent of the angle.
pub const DEFAULT_FRICTION_POSITION_FRACTION: f64 = 0.0;
/// `plant.friction_position_periods_per_rev`: (read only with a position fraction).
pub const DEFAULT_FRICTION_POSITION_PERIODS_PER_REV: u32 = 0;
/// `plant.rotor_inertia_kgm2`: the rotor's share of `crank_inertia_kgm2`, read only with a stiffness.
pub const DEFAULT_ROTOR_INERTIA_KGM2: f64 = 0.0;
/// `plant.joint_stiffness_nm_per_rad`: rigid joints.
pub const DEFAULT_JOINT_STIFFNESS_NM_PER_RAD: f64 = 0.0;
/// `plant.joint_damping_nms_per_rad`: no structural damping.
pub const DEFAULT_JOINT_DAMPING_NMS_PER_RAD: f64 = 0.0;
/// `plant.joint_clearance_mrad`: no clearance.
pub const DEFAULT_JOINT_CLEARANCE_MRAD: f64 = 0.0;

// [gains.NAME]: the paper's laws adapt the plate only.

/// `gains.NAME.adapt_joint_losses`.
pub const DEFAULT_ADAPT_JOINT_LOSSES: bool = false;
/// `gains.NAME.adapt_gain_losses` `[Fc, Fv, a, b]`.
pub const DEFAULT_ADAPT_GAIN_LOSSES: [f64; 4] = [0.0; 4];
/// `gains.NAME.adapt_gain_losses_torque` `[Fc, Fv, a, b]`.
pub const DEFAULT_ADAPT_GAIN_LOSSES_TORQUE: [f64; 4] = [0.0; 4];

// [realtime]

/// `realtime.on_telemetry_error`: an experiment without its record is lost, so stop.
pub const DEFAULT_ON_TELEMETRY_ERROR: TelemetryErrorPolicy = TelemetryErrorPolicy::Stop;

// [telemetry.live]: off, and loopback only when switched on.

/// `telemetry.live.enabled`.
pub const DEFAULT_LIVE_ENABLED: bool = false;
/// `telemetry.live.address`: loopback only.
pub const DEFAULT_LIVE_ADDRESS: &str = "127.0.0.1:8765";
/// `telemetry.live.rate_hz`: messages per channel and second to each client.
pub const DEFAULT_LIVE_RATE_HZ: f64 = 200.0;
/// `telemetry.live.max_clients`.
pub const DEFAULT_LIVE_MAX_CLIENTS: u32 = 4;
/// `telemetry.live.client_backlog`: messages queued per client.
pub const DEFAULT_LIVE_CLIENT_BACKLOG: u32 = 1024;

/// A complete `[can]` section with the defaults, for documentation, tests, and as the
/// source of repairs when a user's `[can]` section lacks a key. Append it to a file (and
/// lower `control.rate_hz` to what the bus carries) to run on the CAN backend. Its values
/// are the constants below, written again as text (`tests/defaults.rs` holds the two
/// together).
pub const CAN_EXAMPLE_TOML: &str = r#"[can]
interface = "can0"
bitrate_bps = 1000000
max_bus_load_percent = 60.0
node_ids = [1, 2, 3, 4]
encoder_increments_per_rev = 1048576
rated_torque_mnm = 127000
boot_timeout_ms = 5000
sdo_timeout_ms = 500
enable_timeout_ms = 2000
first_sync_timeout_ms = 1000
write_abort_connection_option = true
abort_connection_option = 1
pdo_timeout_cycles = 3
heartbeat_producer_ms = 100
heartbeat_consumer_ms = 300
rpdo = [["controlword", "target_torque"]]
tpdo = [["statusword", "position_actual"], ["velocity_actual"]]
"#;

// [can]: the keys a `[can]` section must write, as `CAN_EXAMPLE_TOML` writes them (the
// Dual-V's drives) and as a repair fills them in when a file lacks them.

/// `can.interface` of the example.
pub const CAN_EXAMPLE_INTERFACE: &str = "can0";
/// `can.bitrate_bps` of the example: classic CAN at 1 Mbit/s.
pub const CAN_EXAMPLE_BITRATE_BPS: u32 = 1_000_000;
/// `can.node_ids` of the example (q1..q4).
pub const CAN_EXAMPLE_NODE_IDS: [u8; 4] = [1, 2, 3, 4];
/// `can.encoder_increments_per_rev` of the example: 2^20 per joint revolution.
pub const CAN_EXAMPLE_ENCODER_INCREMENTS_PER_REV: u32 = 1 << 20;
/// `can.rated_torque_mnm` of the example (0x6076, mN·m).
pub const CAN_EXAMPLE_RATED_TORQUE_MNM: u32 = 127_000;

// [can]: the defaults.

/// `can.max_bus_load_percent`: the rest of the bus is left to SDO, heartbeat and EMCY.
pub const DEFAULT_MAX_BUS_LOAD_PERCENT: f64 = 60.0;
/// `can.master_node_id`: the CAN master's own node id (its heartbeat).
pub const DEFAULT_MASTER_NODE_ID: u8 = 127;
/// `can.joint_offset_rad`: the joint angle (rad) at position actual 0, per axis.
pub const DEFAULT_JOINT_OFFSET_RAD: [f64; 4] = [0.0; 4];
/// `can.joint_direction`: every encoder counts with its joint angle.
pub const DEFAULT_JOINT_DIRECTION: [i8; 4] = [1; 4];
/// `can.boot_timeout_ms`: bring-up's wait for every node's boot-up, heartbeat or SDO
/// answer.
pub const DEFAULT_BOOT_TIMEOUT_MS: u32 = 5000;
/// `can.sdo_timeout_ms`: one SDO transfer. 100 ms was too short on a loaded host; a
/// timeout only costs time when a node is really silent.
pub const DEFAULT_SDO_TIMEOUT_MS: u32 = 500;
/// `can.enable_timeout_ms`: the controlword sequence to operation enabled.
pub const DEFAULT_ENABLE_TIMEOUT_MS: u32 = 2000;
/// `can.first_sync_timeout_ms`: after NMT start, every node's first TPDO.
pub const DEFAULT_FIRST_SYNC_TIMEOUT_MS: u32 = 1000;
/// `can.write_abort_connection_option`: write 0x6007 at bring-up.
pub const DEFAULT_WRITE_ABORT_CONNECTION_OPTION: bool = true;
/// `can.abort_connection_option`: 0x6007 = 1, a fault when the master goes silent.
pub const DEFAULT_ABORT_CONNECTION_OPTION: i16 = 1;
/// `can.pdo_timeout_cycles`: missing TPDOs for this many cycles is a fault.
pub const DEFAULT_PDO_TIMEOUT_CYCLES: u32 = 3;
/// `can.heartbeat_producer_ms`: 0x1017 on the drives.
pub const DEFAULT_HEARTBEAT_PRODUCER_MS: u32 = 100;
/// `can.heartbeat_consumer_ms`: how long the master waits for a drive's heartbeat.
pub const DEFAULT_HEARTBEAT_CONSUMER_MS: u32 = 300;
/// `can.sync_timeout_us`: 0, i.e. 60 % of the control period.
pub const DEFAULT_SYNC_TIMEOUT_US: u32 = 0;
/// `can.rpdo`: RPDO1 = controlword + target torque (4 B).
pub const DEFAULT_RPDO: &[&[PdoObject]] = &[&[PdoObject::Controlword, PdoObject::TargetTorque]];
/// `can.tpdo`: TPDO1 = statusword + position actual (6 B), TPDO2 = velocity actual
/// (written to the drives, left disabled).
pub const DEFAULT_TPDO: &[&[PdoObject]] = &[
    &[PdoObject::Statusword, PdoObject::PositionActual],
    &[PdoObject::VelocityActual],
];
/// `can.cycle_layout`.
pub const DEFAULT_CYCLE_LAYOUT: CycleLayoutName = CycleLayoutName::PerNode;
/// `can.broadcast_cob_id`: 0x200, the RPDO1 id of node 0, which no node has.
pub const DEFAULT_BROADCAST_COB_ID: u32 = 0x200;
/// `can.controlword_refresh_cycles`: an unchanged controlword is resent after this many
/// cycles (0.1 s at 1 kHz).
pub const DEFAULT_CONTROLWORD_REFRESH_CYCLES: u32 = 100;

// The enums' `Default` is their key's default (here, not beside the enum, so that this
// file holds them all).

impl Default for EncoderNoiseModel {
    fn default() -> Self {
        DEFAULT_ENCODER_NOISE_MODEL
    }
}

impl Default for TelemetryErrorPolicy {
    fn default() -> Self {
        DEFAULT_ON_TELEMETRY_ERROR
    }
}

impl Default for CycleLayoutName {
    fn default() -> Self {
        DEFAULT_CYCLE_LAYOUT
    }
}

// serde's `default = "…"` functions.

pub(super) fn model_coulomb_friction_nm() -> [f64; 4] {
    DEFAULT_MODEL_COULOMB_FRICTION_NM
}
pub(super) fn model_viscous_friction_nms_per_rad() -> [f64; 4] {
    DEFAULT_MODEL_VISCOUS_FRICTION_NMS_PER_RAD
}
pub(super) fn model_cogging_sin_nm() -> [f64; 4] {
    DEFAULT_MODEL_COGGING_SIN_NM
}
pub(super) fn model_cogging_cos_nm() -> [f64; 4] {
    DEFAULT_MODEL_COGGING_COS_NM
}
pub(super) fn model_coulomb_smoothing_rad_s() -> f64 {
    DEFAULT_MODEL_COULOMB_SMOOTHING_RAD_S
}
pub(super) fn model_cogging_periods_per_rev() -> u32 {
    DEFAULT_MODEL_COGGING_PERIODS_PER_REV
}
pub(super) fn start_offset_mm() -> f64 {
    DEFAULT_START_OFFSET_MM
}
pub(super) fn start_offset_deg() -> f64 {
    DEFAULT_START_OFFSET_DEG
}
pub(super) fn current_loop_hz() -> f64 {
    DEFAULT_CURRENT_LOOP_HZ
}
pub(super) fn torque_constant_error() -> [f64; 4] {
    DEFAULT_TORQUE_CONSTANT_ERROR
}
pub(super) fn torque_ripple_fraction() -> f64 {
    DEFAULT_TORQUE_RIPPLE_FRACTION
}
pub(super) fn torque_ripple_periods_per_rev() -> u32 {
    DEFAULT_TORQUE_RIPPLE_PERIODS_PER_REV
}
pub(super) fn measurement_delay_periods() -> u32 {
    DEFAULT_MEASUREMENT_DELAY_PERIODS
}
pub(super) fn encoder_interpolation_error_counts() -> f64 {
    DEFAULT_ENCODER_INTERPOLATION_ERROR_COUNTS
}
pub(super) fn encoder_signal_periods_per_rev() -> u32 {
    DEFAULT_ENCODER_SIGNAL_PERIODS_PER_REV
}
pub(super) fn stribeck_excess_friction_nm() -> f64 {
    DEFAULT_STRIBECK_EXCESS_FRICTION_NM
}
pub(super) fn stribeck_velocity_rad_s() -> f64 {
    DEFAULT_STRIBECK_VELOCITY_RAD_S
}
pub(super) fn friction_position_fraction() -> f64 {
    DEFAULT_FRICTION_POSITION_FRACTION
}
pub(super) fn friction_position_periods_per_rev() -> u32 {
    DEFAULT_FRICTION_POSITION_PERIODS_PER_REV
}
pub(super) fn rotor_inertia_kgm2() -> f64 {
    DEFAULT_ROTOR_INERTIA_KGM2
}
pub(super) fn joint_stiffness_nm_per_rad() -> f64 {
    DEFAULT_JOINT_STIFFNESS_NM_PER_RAD
}
pub(super) fn joint_damping_nms_per_rad() -> f64 {
    DEFAULT_JOINT_DAMPING_NMS_PER_RAD
}
pub(super) fn joint_clearance_mrad() -> f64 {
    DEFAULT_JOINT_CLEARANCE_MRAD
}
pub(super) fn adapt_joint_losses() -> bool {
    DEFAULT_ADAPT_JOINT_LOSSES
}
pub(super) fn adapt_gain_losses() -> [f64; 4] {
    DEFAULT_ADAPT_GAIN_LOSSES
}
pub(super) fn adapt_gain_losses_torque() -> [f64; 4] {
    DEFAULT_ADAPT_GAIN_LOSSES_TORQUE
}
pub(super) fn max_bus_load_percent() -> f64 {
    DEFAULT_MAX_BUS_LOAD_PERCENT
}
pub(super) fn master_node_id() -> u8 {
    DEFAULT_MASTER_NODE_ID
}
pub(super) fn joint_offset_rad() -> [f64; 4] {
    DEFAULT_JOINT_OFFSET_RAD
}
pub(super) fn joint_direction() -> [i8; 4] {
    DEFAULT_JOINT_DIRECTION
}
pub(super) fn boot_timeout_ms() -> u32 {
    DEFAULT_BOOT_TIMEOUT_MS
}
pub(super) fn sdo_timeout_ms() -> u32 {
    DEFAULT_SDO_TIMEOUT_MS
}
pub(super) fn enable_timeout_ms() -> u32 {
    DEFAULT_ENABLE_TIMEOUT_MS
}
pub(super) fn first_sync_timeout_ms() -> u32 {
    DEFAULT_FIRST_SYNC_TIMEOUT_MS
}
pub(super) fn write_abort_connection_option() -> bool {
    DEFAULT_WRITE_ABORT_CONNECTION_OPTION
}
pub(super) fn abort_connection_option() -> i16 {
    DEFAULT_ABORT_CONNECTION_OPTION
}
pub(super) fn pdo_timeout_cycles() -> u32 {
    DEFAULT_PDO_TIMEOUT_CYCLES
}
pub(super) fn heartbeat_producer_ms() -> u32 {
    DEFAULT_HEARTBEAT_PRODUCER_MS
}
pub(super) fn heartbeat_consumer_ms() -> u32 {
    DEFAULT_HEARTBEAT_CONSUMER_MS
}
pub(super) fn sync_timeout_us() -> u32 {
    DEFAULT_SYNC_TIMEOUT_US
}
pub(super) fn rpdo() -> Vec<Vec<PdoObject>> {
    DEFAULT_RPDO.iter().map(|pdo| pdo.to_vec()).collect()
}
pub(super) fn tpdo() -> Vec<Vec<PdoObject>> {
    DEFAULT_TPDO.iter().map(|pdo| pdo.to_vec()).collect()
}
pub(super) fn broadcast_cob_id() -> u32 {
    DEFAULT_BROADCAST_COB_ID
}
pub(super) fn controlword_refresh_cycles() -> u32 {
    DEFAULT_CONTROLWORD_REFRESH_CYCLES
}
