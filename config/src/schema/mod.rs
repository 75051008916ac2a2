//! The typed sections of a dualv configuration file. They mirror `config/dual-v.toml`
//! key for key; every struct denies unknown keys. Units are SI unless the key says
//! otherwise (`_deg`, `_mm`, `_hz`, `_ms`); conversions to the controller's plain
//! structs (radians everywhere) live in `convert.rs`.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::source::SourceMap;

pub mod defaults;
mod exact;
mod names;

pub use names::{
    CycleLayoutName, EncoderNoiseModel, OverrunPolicy, PdoObject, TelemetryErrorPolicy,
};

/// A whole configuration file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub robot: RobotSection,
    pub control: ControlSection,
    pub geometry: GeometrySection,
    pub model: ModelSection,
    pub plant: PlantSection,
    pub limits: LimitsSection,
    pub trajectory: TrajectorySection,
    /// Named gain sets, `[gains.NAME]`.
    pub gains: BTreeMap<String, GainSet>,
    pub realtime: RealtimeSection,
    /// The CiA 402 CAN backend; absent for the loopback (simulated) drive.
    #[serde(default)]
    pub can: Option<CanSection>,
    /// Live telemetry (`[telemetry.live]`); absent: everything off.
    #[serde(default)]
    pub telemetry: TelemetrySection,
    /// Where the file came from and where each key sits in it (not a TOML key).
    #[serde(skip)]
    pub(crate) source: SourceMap,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    pub name: String,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlSection {
    /// Control rate (Hz).
    pub rate_hz: f64,
    /// Law name, see `LawKind::name`.
    pub law: String,
    /// Default gain set, a key of `[gains]`.
    pub gains: String,
    /// Apply the projector R = Jm (Jmᵀ Jm)⁻¹ Jmᵀ to the output torque.
    pub project_torque: bool,
    /// Cut-off (Hz) of the first-order low-pass on the error's backward difference.
    pub velocity_filter_hz: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometrySection {
    #[serde(deserialize_with = "exact::nested")]
    pub base_joints_m: [[f64; 2]; 4],
    pub plate_joint_spacing_m: f64,
    pub crank_length_m: f64,
    pub coupler_length_m: f64,
    #[serde(deserialize_with = "exact::array")]
    pub working_modes: [i8; 4],
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    pub crank_inertia_kgm2: f64,
    pub coupler_mass_kg: f64,
    pub coupler_inertia_kgm2: f64,
    pub plate_mass_kg: f64,
    pub plate_inertia_kgm2: f64,
    /// Joint losses per joint (all zero by default: the paper's model), as
    /// `dualvd identify` writes them: Coulomb (N·m), viscous (N·m·s/rad), and the cogging
    /// `a sin(N q) + b cos(N q)` (N·m).
    #[serde(
        default = "defaults::model_coulomb_friction_nm",
        deserialize_with = "exact::array"
    )]
    pub coulomb_friction_nm: [f64; 4],
    #[serde(
        default = "defaults::model_viscous_friction_nms_per_rad",
        deserialize_with = "exact::array"
    )]
    pub viscous_friction_nms_per_rad: [f64; 4],
    #[serde(
        default = "defaults::model_cogging_sin_nm",
        deserialize_with = "exact::array"
    )]
    pub cogging_sin_nm: [f64; 4],
    #[serde(
        default = "defaults::model_cogging_cos_nm",
        deserialize_with = "exact::array"
    )]
    pub cogging_cos_nm: [f64; 4],
    /// ε of `tanh(q̇ / ε)` in the Coulomb term (rad/s).
    #[serde(default = "defaults::model_coulomb_smoothing_rad_s")]
    pub coulomb_smoothing_rad_s: f64,
    /// N of the cogging term (periods per motor revolution).
    #[serde(default = "defaults::model_cogging_periods_per_rev")]
    pub cogging_periods_per_rev: u32,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    pub plate_mass_kg: f64,
    pub plate_inertia_kgm2: f64,
    pub payload_mass_kg: f64,
    pub payload_inertia_kgm2: f64,
    pub crank_inertia_kgm2: f64,
    pub coupler_mass_kg: f64,
    pub coupler_inertia_kgm2: f64,
    pub coulomb_friction_nm: f64,
    pub coulomb_smoothing_rad_s: f64,
    pub viscous_friction_nms_per_rad: f64,
    pub cogging_amplitude_nm: f64,
    pub cogging_periods_per_rev: u32,
    pub encoder_counts_per_rev: u64,
    /// The noise amplitude `a` of `encoder_noise_model` (counts).
    pub encoder_noise_counts: f64,
    /// How the noise enters a reading (default `uniform`, the model before the key existed).
    #[serde(default)]
    pub encoder_noise_model: EncoderNoiseModel,
    pub actuation_delay_periods: u32,
    pub substeps: u32,
    pub seed: u64,
    /// `simulate`/`compare --seeds N`: seeds 1..N-1 start the plant this far (uniform in
    /// ± this, mm, per axis x and y) from the trajectory's first pose; seed 0 starts on it.
    #[serde(default = "defaults::start_offset_mm")]
    pub start_offset_mm: f64,
    /// Likewise for the plate angle (deg).
    #[serde(default = "defaults::start_offset_deg")]
    pub start_offset_deg: f64,
    // The effects of a real robot (docs/simulation.md): every one off when left out.
    /// Current-loop bandwidth (Hz) of the drive's first-order lag; 0 = off.
    #[serde(default = "defaults::current_loop_hz")]
    pub current_loop_hz: f64,
    /// Torque-constant error per axis (fraction; the torque is (1 + this) × command).
    #[serde(
        default = "defaults::torque_constant_error",
        deserialize_with = "exact::array"
    )]
    pub torque_constant_error: [f64; 4],
    /// Torque ripple `fraction × |τ| × sin(n q)`: the fraction.
    #[serde(default = "defaults::torque_ripple_fraction")]
    pub torque_ripple_fraction: f64,
    /// Torque ripple: n (periods per revolution).
    #[serde(default = "defaults::torque_ripple_periods_per_rev")]
    pub torque_ripple_periods_per_rev: u32,
    /// The encoder reading handed to the controller is this many periods old.
    #[serde(default = "defaults::measurement_delay_periods")]
    pub measurement_delay_periods: u32,
    /// Amplitude of the encoder's interpolation error `A sin(L q)` (counts).
    #[serde(default = "defaults::encoder_interpolation_error_counts")]
    pub encoder_interpolation_error_counts: f64,
    /// L: the encoder's signal periods (lines) per revolution.
    #[serde(default = "defaults::encoder_signal_periods_per_rev")]
    pub encoder_signal_periods_per_rev: u32,
    /// Stribeck: static less Coulomb friction `F_s − F_c` (N·m).
    #[serde(default = "defaults::stribeck_excess_friction_nm")]
    pub stribeck_excess_friction_nm: f64,
    /// Stribeck velocity `v_s` (rad/s).
    #[serde(default = "defaults::stribeck_velocity_rad_s")]
    pub stribeck_velocity_rad_s: f64,
    /// Position-dependent Coulomb friction `F_c (1 + f sin(n q))`: f.
    #[serde(default = "defaults::friction_position_fraction")]
    pub friction_position_fraction: f64,
    /// Position-dependent friction: n (periods per revolution).
    #[serde(default = "defaults::friction_position_periods_per_rev")]
    pub friction_position_periods_per_rev: u32,
    /// Rotor inertia (kg·m²), the rotor's share of `crank_inertia_kgm2`, on its own state
    /// when the joints are compliant.
    #[serde(default = "defaults::rotor_inertia_kgm2")]
    pub rotor_inertia_kgm2: f64,
    /// Torsional stiffness between rotor and crank (N·m/rad); 0 = rigid joints.
    #[serde(default = "defaults::joint_stiffness_nm_per_rad")]
    pub joint_stiffness_nm_per_rad: f64,
    /// Damping of that spring (N·m·s/rad), in contact only.
    #[serde(default = "defaults::joint_damping_nms_per_rad")]
    pub joint_damping_nms_per_rad: f64,
    /// Total width of the dead band between rotor and crank (mrad).
    #[serde(default = "defaults::joint_clearance_mrad")]
    pub joint_clearance_mrad: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsSection {
    pub torque_nm: f64,
    #[serde(deserialize_with = "exact::array")]
    pub joint_min_deg: [f64; 4],
    #[serde(deserialize_with = "exact::array")]
    pub joint_max_deg: [f64; 4],
    #[serde(deserialize_with = "exact::array")]
    pub workspace_x_m: [f64; 2],
    #[serde(deserialize_with = "exact::array")]
    pub workspace_y_m: [f64; 2],
    #[serde(deserialize_with = "exact::array")]
    pub workspace_theta_deg: [f64; 2],
    pub following_error_deg: f64,
    pub encoder_consistency_mm: f64,
    pub min_conditioning: f64,
    pub serial_margin_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectorySection {
    pub move_duration_s: f64,
    pub cycles: u32,
    /// Waypoint names of one cycle, first and last included.
    pub sequence: Vec<String>,
    /// `NAME = [x_m, y_m, theta_deg]`.
    #[serde(deserialize_with = "exact::map")]
    pub waypoints: BTreeMap<String, [f64; 3]>,
}

/// One `[gains.NAME]` table; see `dualv_controller::Gains`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainSet {
    pub alpha1: f64,
    pub ks: f64,
    pub alpha2: f64,
    pub beta: f64,
    #[serde(deserialize_with = "exact::array")]
    pub adapt_gain: [f64; 2],
    #[serde(deserialize_with = "exact::array")]
    pub adapt_gain_torque: [f64; 2],
    #[serde(deserialize_with = "exact::array")]
    pub theta_hat_initial: [f64; 2],
    #[serde(deserialize_with = "exact::array")]
    pub theta_hat_min: [f64; 2],
    #[serde(deserialize_with = "exact::array")]
    pub theta_hat_max: [f64; 2],
    pub project_theta_hat: bool,
    /// Adapt the `[model]` joint losses too (default false: the paper's laws).
    #[serde(default = "defaults::adapt_joint_losses")]
    pub adapt_joint_losses: bool,
    /// Gains `[Fc, Fv, a, b]` of the joint-loss estimates, law (11) and the torque variant.
    #[serde(
        default = "defaults::adapt_gain_losses",
        deserialize_with = "exact::array"
    )]
    pub adapt_gain_losses: [f64; 4],
    #[serde(
        default = "defaults::adapt_gain_losses_torque",
        deserialize_with = "exact::array"
    )]
    pub adapt_gain_losses_torque: [f64; 4],
    pub pd_kp: f64,
    pub pd_kd: f64,
    pub ct_natural_frequency_hz: f64,
    pub ct_damping: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeSection {
    /// SCHED_FIFO priority of the control thread.
    pub priority: u8,
    /// CPU the control thread is pinned to; −1: no pinning.
    pub cpu: i32,
    pub lock_memory: bool,
    pub overrun_policy: OverrunPolicy,
    pub telemetry_ring_capacity: u32,
    /// One telemetry record every N cycles.
    pub telemetry_every: u32,
    pub stop_ramp_s: f64,
    pub approach_speed_m_s: f64,
    pub approach_speed_deg_s: f64,
    pub hold_s: f64,
    pub watchdog_timeout_cycles: u32,
    /// What a run does when its telemetry cannot be written (full disk, I/O error).
    #[serde(default)]
    pub on_telemetry_error: TelemetryErrorPolicy,
}

/// `[telemetry]`.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetrySection {
    #[serde(default)]
    pub live: LiveSection,
}

/// `[telemetry.live]`: the read-only Foxglove WebSocket stream (docs/telemetry.md).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveSection {
    /// Off unless asked for.
    pub enabled: bool,
    /// `host:port` to listen on; loopback by default (anything else exposes the robot's
    /// telemetry to the network: docs/telemetry.md, "Security").
    pub address: String,
    /// Messages per channel and second sent to each client (the records are decimated).
    pub rate_hz: f64,
    /// Most clients connected at once; more are refused.
    pub max_clients: u32,
    /// Messages queued per client before the oldest are dropped (counted).
    pub client_backlog: u32,
}

impl Default for LiveSection {
    fn default() -> Self {
        Self {
            enabled: defaults::DEFAULT_LIVE_ENABLED,
            address: defaults::DEFAULT_LIVE_ADDRESS.into(),
            rate_hz: defaults::DEFAULT_LIVE_RATE_HZ,
            max_clients: defaults::DEFAULT_LIVE_MAX_CLIENTS,
            client_backlog: defaults::DEFAULT_LIVE_CLIENT_BACKLOG,
        }
    }
}

/// One `[[can.expected_identity]]`: what the drive of `axis` (1..=4) must report; keys
/// left out are not checked.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpectedIdentitySection {
    /// Axis 1..=4 (q1..q4).
    pub axis: u8,
    /// 0x1018:01.
    pub vendor_id: Option<u32>,
    /// 0x1018:02.
    pub product_code: Option<u32>,
    /// 0x1018:03.
    pub revision: Option<u32>,
    /// 0x1018:04.
    pub serial_number: Option<u32>,
    /// 0x1008 manufacturer device name.
    pub device_name: Option<String>,
}

/// The optional `[can]` section of the CiA 402 backend (parsed and range-checked here;
/// the backend itself lives in `dualv-drivers`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanSection {
    /// SocketCAN interface, e.g. "can0" or "vcan0".
    pub interface: String,
    pub bitrate_bps: u32,
    /// Planned bus load the cycle may use (%).
    #[serde(default = "defaults::max_bus_load_percent")]
    pub max_bus_load_percent: f64,
    /// CANopen node id of each axis (q1..q4).
    #[serde(deserialize_with = "exact::array")]
    pub node_ids: [u8; 4],
    /// The master's own node id (its heartbeat, watched by the drives); no drive may use
    /// it.
    #[serde(default = "defaults::master_node_id")]
    pub master_node_id: u8,
    /// Position increments per joint revolution (0x6064 scaling): one value for all axes
    /// or `[q1, q2, q3, q4]`.
    #[serde(deserialize_with = "exact::one_or_array")]
    pub encoder_increments_per_rev: [u32; 4],
    /// Joint angle (rad) at position actual 0: `q = joint_direction · counts · 2π /
    /// encoder_increments_per_rev + joint_offset_rad`, per axis. `dualvd calibrate`
    /// computes it.
    #[serde(
        default = "defaults::joint_offset_rad",
        deserialize_with = "exact::array"
    )]
    pub joint_offset_rad: [f64; 4],
    /// +1, or −1 for an axis whose encoder counts (and positive torque turns) against the
    /// joint angle; the commanded torque takes the same sign.
    #[serde(
        default = "defaults::joint_direction",
        deserialize_with = "exact::array"
    )]
    pub joint_direction: [i8; 4],
    /// Rated torque 0x6076 (mN·m): target torque 0x6071 is in per mille of it.
    pub rated_torque_mnm: u32,
    /// Bring-up: wait for the boot-up, a heartbeat or an SDO answer of every node (ms).
    #[serde(default = "defaults::boot_timeout_ms")]
    pub boot_timeout_ms: u32,
    /// One SDO transfer (each segment of a segmented upload) (ms).
    #[serde(default = "defaults::sdo_timeout_ms")]
    pub sdo_timeout_ms: u32,
    /// Bring-up: the controlword sequence to operation enabled / ready to switch on (ms).
    #[serde(default = "defaults::enable_timeout_ms")]
    pub enable_timeout_ms: u32,
    /// Bring-up: after NMT start, every node's first TPDO answering a SYNC (ms).
    #[serde(default = "defaults::first_sync_timeout_ms")]
    pub first_sync_timeout_ms: u32,
    /// Write 0x6007 (abort connection option, optional in CiA 402) at bring-up.
    #[serde(default = "defaults::write_abort_connection_option")]
    pub write_abort_connection_option: bool,
    /// The value written to 0x6007 (0 none, 1 fault, 2 disable voltage, 3 quick stop;
    /// negative: manufacturer specific).
    #[serde(default = "defaults::abort_connection_option")]
    pub abort_connection_option: i16,
    /// Identity each axis's drive must report (`[[can.expected_identity]]`, optional).
    #[serde(default)]
    pub expected_identity: Vec<ExpectedIdentitySection>,
    /// Missing TPDOs for this many cycles → fault.
    #[serde(default = "defaults::pdo_timeout_cycles")]
    pub pdo_timeout_cycles: u32,
    /// 0x1017 on the drives (0: off).
    #[serde(default = "defaults::heartbeat_producer_ms")]
    pub heartbeat_producer_ms: u32,
    /// How long the master waits for a heartbeat (0: not monitored).
    #[serde(default = "defaults::heartbeat_consumer_ms")]
    pub heartbeat_consumer_ms: u32,
    /// How long the master waits for the TPDOs after SYNC (µs); 0: 60 % of the period.
    #[serde(default = "defaults::sync_timeout_us")]
    pub sync_timeout_us: u32,
    /// RPDO1.. mappings (master → drive).
    #[serde(default = "defaults::rpdo")]
    pub rpdo: Vec<Vec<PdoObject>>,
    /// TPDO1.. mappings (drive → master). Only TPDO1 (`tpdo[0]`) is enabled on the bus;
    /// later ones are written to the drives' mapping but left disabled.
    #[serde(default = "defaults::tpdo")]
    pub tpdo: Vec<Vec<PdoObject>>,
    /// "per-node" (default) or "broadcast-torque".
    #[serde(default)]
    pub cycle_layout: CycleLayoutName,
    /// broadcast-torque: the COB-ID every drive's RPDO1 is set to.
    #[serde(default = "defaults::broadcast_cob_id")]
    pub broadcast_cob_id: u32,
    /// broadcast-torque: an unchanged controlword is resent after this many cycles.
    #[serde(default = "defaults::controlword_refresh_cycles")]
    pub controlword_refresh_cycles: u32,
}
