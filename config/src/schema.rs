//! The typed sections of a dualv configuration file. They mirror `config/dual-v.toml`
//! key for key; every struct denies unknown keys. Units are SI unless the key says
//! otherwise (`_deg`, `_mm`, `_hz`, `_ms`); conversions to the controller's plain
//! structs (radians everywhere) live in `convert.rs`.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::source::SourceMap;

/// Fixed-length arrays that refuse extra elements. serde's `[T; N]` reads N elements and
/// stops, so `node_ids = [1, 2, 3, 4, 1, 0, 200]` used to load as `[1, 2, 3, 4]`; these
/// count every element and report `invalid length 7, expected 4`.
pub(crate) mod exact {
    use std::collections::BTreeMap;
    use std::fmt;
    use std::marker::PhantomData;

    use serde::Deserialize;
    use serde::de::{Deserializer, Error, Expected, IgnoredAny, SeqAccess, Visitor};

    /// `[T; N]`, exactly N elements.
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub(crate) struct Exact<T, const N: usize>(pub [T; N]);

    struct Length(usize);

    impl Expected for Length {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "{}", self.0)
        }
    }

    struct ExactVisitor<T, const N: usize>(PhantomData<T>);

    impl<'de, T: Deserialize<'de>, const N: usize> Visitor<'de> for ExactVisitor<T, N> {
        type Value = Exact<T, N>;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "an array of exactly {N} elements")
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
            let mut items = Vec::with_capacity(N);
            while items.len() < N {
                match seq.next_element::<T>()? {
                    Some(item) => items.push(item),
                    None => return Err(A::Error::invalid_length(items.len(), &Length(N))),
                }
            }
            let mut extra = 0usize;
            while seq.next_element::<IgnoredAny>()?.is_some() {
                extra += 1;
            }
            if extra > 0 {
                return Err(A::Error::invalid_length(N + extra, &Length(N)));
            }
            items
                .try_into()
                .map(Exact)
                .map_err(|v: Vec<T>| A::Error::invalid_length(v.len(), &Length(N)))
        }
    }

    impl<'de, T: Deserialize<'de>, const N: usize> Deserialize<'de> for Exact<T, N> {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            d.deserialize_seq(ExactVisitor(PhantomData))
        }
    }

    /// `[T; N]`.
    pub(crate) fn array<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        Exact::<T, N>::deserialize(d).map(|e| e.0)
    }

    /// `T` or `[T; N]`: a scalar stands for N copies of itself.
    pub(crate) fn one_or_array<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de> + Copy,
    {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum OneOrMany<T, const N: usize> {
            One(T),
            Many(Exact<T, N>),
        }
        match OneOrMany::<T, N>::deserialize(d) {
            Ok(OneOrMany::One(v)) => Ok([v; N]),
            Ok(OneOrMany::Many(a)) => Ok(a.0),
            Err(_) => Err(D::Error::custom(format!(
                "expected one value, or an array of exactly {N} values (one per axis)"
            ))),
        }
    }

    /// `[[T; M]; N]`.
    pub(crate) fn nested<'de, D, T, const M: usize, const N: usize>(
        d: D,
    ) -> Result<[[T; M]; N], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        Exact::<Exact<T, M>, N>::deserialize(d).map(|e| e.0.map(|inner| inner.0))
    }

    /// `NAME = [T; N]` tables.
    pub(crate) fn map<'de, D, T, const N: usize>(d: D) -> Result<BTreeMap<String, [T; N]>, D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        BTreeMap::<String, Exact<T, N>>::deserialize(d)
            .map(|m| m.into_iter().map(|(k, v)| (k, v.0)).collect())
    }
}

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
    #[serde(default, deserialize_with = "exact::array")]
    pub coulomb_friction_nm: [f64; 4],
    #[serde(default, deserialize_with = "exact::array")]
    pub viscous_friction_nms_per_rad: [f64; 4],
    #[serde(default, deserialize_with = "exact::array")]
    pub cogging_sin_nm: [f64; 4],
    #[serde(default, deserialize_with = "exact::array")]
    pub cogging_cos_nm: [f64; 4],
    /// ε of `tanh(q̇ / ε)` in the Coulomb term (rad/s).
    #[serde(default = "default_model_coulomb_smoothing_rad_s")]
    pub coulomb_smoothing_rad_s: f64,
    /// N of the cogging term (periods per motor revolution).
    #[serde(default = "default_model_cogging_periods_per_rev")]
    pub cogging_periods_per_rev: u32,
}

fn default_model_coulomb_smoothing_rad_s() -> f64 {
    0.01
}

fn default_model_cogging_periods_per_rev() -> u32 {
    32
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
    #[serde(default = "default_start_offset_mm")]
    pub start_offset_mm: f64,
    /// Likewise for the plate angle (deg).
    #[serde(default = "default_start_offset_deg")]
    pub start_offset_deg: f64,
}

/// The simulated encoders' noise model (`plant.encoder_noise_model`); `a` is
/// `plant.encoder_noise_counts`, `x` the true angle in counts, `r` the reading in counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EncoderNoiseModel {
    /// `r = round(x + u)`, u uniform in [−a, a]: error variance a²/3 + 1/12 count².
    #[default]
    Uniform,
    /// `r = round(x + n)`, n normal with standard deviation a: variance a² + 1/12.
    Gaussian,
    /// `r = round(x) + k`, k uniform in the integers {−a..a} (a a whole number):
    /// variance a(a+1)/3 + 1/12.
    Integer,
    /// `r = round(x)`: quantisation only, variance 1/12 (`encoder_noise_counts` ignored).
    None,
}

impl EncoderNoiseModel {
    pub const ALL: [EncoderNoiseModel; 4] = [
        EncoderNoiseModel::Uniform,
        EncoderNoiseModel::Gaussian,
        EncoderNoiseModel::Integer,
        EncoderNoiseModel::None,
    ];

    pub fn name(self) -> &'static str {
        match self {
            EncoderNoiseModel::Uniform => "uniform",
            EncoderNoiseModel::Gaussian => "gaussian",
            EncoderNoiseModel::Integer => "integer",
            EncoderNoiseModel::None => "none",
        }
    }

    /// Variance of the reading error (count²) for amplitude `a`, the true angle's
    /// fraction of a count being uniformly distributed (so that the rounding adds 1/12).
    pub fn error_variance_counts2(self, a: f64) -> f64 {
        let quantisation = 1.0 / 12.0;
        quantisation
            + match self {
                EncoderNoiseModel::Uniform => a * a / 3.0,
                EncoderNoiseModel::Gaussian => a * a,
                EncoderNoiseModel::Integer => {
                    let n = a.round();
                    n * (n + 1.0) / 3.0
                }
                EncoderNoiseModel::None => 0.0,
            }
    }

    /// The largest reading error the configuration checks assume (counts): half a count
    /// plus the noise's bound (3 standard deviations for the unbounded Gaussian).
    pub fn worst_error_counts(self, a: f64) -> f64 {
        0.5 + match self {
            EncoderNoiseModel::Uniform => a,
            EncoderNoiseModel::Gaussian => 3.0 * a,
            EncoderNoiseModel::Integer => a.round(),
            EncoderNoiseModel::None => 0.0,
        }
    }
}

/// Default `plant.start_offset_mm`: of the order of the soft gains' tracking error.
pub const DEFAULT_START_OFFSET_MM: f64 = 0.1;
/// Default `plant.start_offset_deg`.
pub const DEFAULT_START_OFFSET_DEG: f64 = 0.02;

fn default_start_offset_mm() -> f64 {
    DEFAULT_START_OFFSET_MM
}
fn default_start_offset_deg() -> f64 {
    DEFAULT_START_OFFSET_DEG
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
    #[serde(default)]
    pub adapt_joint_losses: bool,
    /// Gains `[Fc, Fv, a, b]` of the joint-loss estimates, law (11) and the torque variant.
    #[serde(default, deserialize_with = "exact::array")]
    pub adapt_gain_losses: [f64; 4],
    #[serde(default, deserialize_with = "exact::array")]
    pub adapt_gain_losses_torque: [f64; 4],
    pub pd_kp: f64,
    pub pd_kd: f64,
    pub ct_natural_frequency_hz: f64,
    pub ct_damping: f64,
}

/// What the control thread does after a missed period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum OverrunPolicy {
    /// Drop the missed periods and resynchronise to the next boundary.
    #[serde(rename = "skip")]
    Skip,
    /// Run the late period at once, keep the original schedule.
    #[serde(rename = "run-late")]
    RunLate,
}

impl OverrunPolicy {
    pub fn name(self) -> &'static str {
        match self {
            OverrunPolicy::Skip => "skip",
            OverrunPolicy::RunLate => "run-late",
        }
    }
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
            enabled: false,
            address: DEFAULT_LIVE_ADDRESS.into(),
            rate_hz: 200.0,
            max_clients: 4,
            client_backlog: 1024,
        }
    }
}

/// The live stream's default address: loopback only.
pub const DEFAULT_LIVE_ADDRESS: &str = "127.0.0.1:8765";

/// What a run does when its telemetry cannot be written any more.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
pub enum TelemetryErrorPolicy {
    /// A controlled stop (an experiment without its record is lost).
    #[default]
    #[serde(rename = "stop")]
    Stop,
    /// Keep running; the loss is logged and counted in rt-stats.json.
    #[serde(rename = "continue")]
    Continue,
}

/// One object that can be mapped into a PDO (CiA 402).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Deserialize)]
pub enum PdoObject {
    /// 0x6040, u16 (RPDO).
    #[serde(rename = "controlword")]
    Controlword,
    /// 0x6071, i16 per mille of the rated torque (RPDO).
    #[serde(rename = "target_torque")]
    TargetTorque,
    /// 0x6041, u16 (TPDO).
    #[serde(rename = "statusword")]
    Statusword,
    /// 0x6064, i32 increments (TPDO).
    #[serde(rename = "position_actual")]
    PositionActual,
    /// 0x606C, i32 (TPDO).
    #[serde(rename = "velocity_actual")]
    VelocityActual,
}

impl PdoObject {
    pub const RECEIVE: [PdoObject; 2] = [PdoObject::Controlword, PdoObject::TargetTorque];
    pub const TRANSMIT: [PdoObject; 3] = [
        PdoObject::Statusword,
        PdoObject::PositionActual,
        PdoObject::VelocityActual,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PdoObject::Controlword => "controlword",
            PdoObject::TargetTorque => "target_torque",
            PdoObject::Statusword => "statusword",
            PdoObject::PositionActual => "position_actual",
            PdoObject::VelocityActual => "velocity_actual",
        }
    }

    /// Size in a PDO (bytes).
    pub fn size_bytes(self) -> usize {
        match self {
            PdoObject::Controlword | PdoObject::TargetTorque | PdoObject::Statusword => 2,
            PdoObject::PositionActual | PdoObject::VelocityActual => 4,
        }
    }

    /// Object index and sub-index.
    pub fn index(self) -> (u16, u8) {
        match self {
            PdoObject::Controlword => (0x6040, 0),
            PdoObject::TargetTorque => (0x6071, 0),
            PdoObject::Statusword => (0x6041, 0),
            PdoObject::PositionActual => (0x6064, 0),
            PdoObject::VelocityActual => (0x606C, 0),
        }
    }

    /// The PDO mapping entry `index << 16 | sub << 8 | bits` (CiA 301).
    pub fn mapping_entry(self) -> u32 {
        let (index, sub) = self.index();
        (u32::from(index) << 16) | (u32::from(sub) << 8) | (self.size_bytes() as u32 * 8)
    }
}

/// How the commands of one control period travel to the drives (`can.cycle_layout`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
pub enum CycleLayoutName {
    /// One RPDO per node with controlword and target torque, every cycle.
    #[default]
    #[serde(rename = "per-node")]
    PerNode,
    /// One RPDO with the four torques that every drive receives (dummy mapping for the
    /// others' bytes) + a per-node controlword RPDO only when it changes or is refreshed.
    #[serde(rename = "broadcast-torque")]
    BroadcastTorque,
}

impl CycleLayoutName {
    pub const ALL: [CycleLayoutName; 2] =
        [CycleLayoutName::PerNode, CycleLayoutName::BroadcastTorque];

    pub fn name(self) -> &'static str {
        match self {
            CycleLayoutName::PerNode => "per-node",
            CycleLayoutName::BroadcastTorque => "broadcast-torque",
        }
    }
}

fn default_broadcast_cob_id() -> u32 {
    crate::ranges::DEFAULT_BROADCAST_COB_ID
}
fn default_controlword_refresh_cycles() -> u32 {
    crate::ranges::DEFAULT_CONTROLWORD_REFRESH_CYCLES
}

fn default_bus_load() -> f64 {
    60.0
}
fn default_boot_timeout_ms() -> u32 {
    5000
}
fn default_sdo_timeout_ms() -> u32 {
    // 100 ms was too short on a loaded host; a timeout only costs time when a node is
    // really silent.
    500
}
fn default_enable_timeout_ms() -> u32 {
    2000
}
fn default_first_sync_timeout_ms() -> u32 {
    1000
}
fn default_true() -> bool {
    true
}
fn default_abort_connection_option() -> i16 {
    1
}
fn default_pdo_timeout_cycles() -> u32 {
    3
}
fn default_heartbeat_producer_ms() -> u32 {
    100
}
fn default_heartbeat_consumer_ms() -> u32 {
    300
}
fn default_joint_direction() -> [i8; 4] {
    [1; 4]
}
fn default_master_node_id() -> u8 {
    crate::ranges::DEFAULT_MASTER_NODE_ID
}
fn default_rpdo() -> Vec<Vec<PdoObject>> {
    vec![vec![PdoObject::Controlword, PdoObject::TargetTorque]]
}
fn default_tpdo() -> Vec<Vec<PdoObject>> {
    vec![
        vec![PdoObject::Statusword, PdoObject::PositionActual],
        vec![PdoObject::VelocityActual],
    ]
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
    #[serde(default = "default_bus_load")]
    pub max_bus_load_percent: f64,
    /// CANopen node id of each axis (q1..q4).
    #[serde(deserialize_with = "exact::array")]
    pub node_ids: [u8; 4],
    /// The master's own node id (its heartbeat, watched by the drives); no drive may use
    /// it.
    #[serde(default = "default_master_node_id")]
    pub master_node_id: u8,
    /// Position increments per joint revolution (0x6064 scaling): one value for all axes
    /// or `[q1, q2, q3, q4]`.
    #[serde(deserialize_with = "exact::one_or_array")]
    pub encoder_increments_per_rev: [u32; 4],
    /// Joint angle (rad) at position actual 0: `q = joint_direction · counts · 2π /
    /// encoder_increments_per_rev + joint_offset_rad`, per axis. `dualvd calibrate`
    /// computes it.
    #[serde(default, deserialize_with = "exact::array")]
    pub joint_offset_rad: [f64; 4],
    /// +1, or −1 for an axis whose encoder counts (and positive torque turns) against the
    /// joint angle; the commanded torque takes the same sign.
    #[serde(default = "default_joint_direction", deserialize_with = "exact::array")]
    pub joint_direction: [i8; 4],
    /// Rated torque 0x6076 (mN·m): target torque 0x6071 is in per mille of it.
    pub rated_torque_mnm: u32,
    /// Bring-up: wait for the boot-up, a heartbeat or an SDO answer of every node (ms).
    #[serde(default = "default_boot_timeout_ms")]
    pub boot_timeout_ms: u32,
    /// One SDO transfer (each segment of a segmented upload) (ms).
    #[serde(default = "default_sdo_timeout_ms")]
    pub sdo_timeout_ms: u32,
    /// Bring-up: the controlword sequence to operation enabled / ready to switch on (ms).
    #[serde(default = "default_enable_timeout_ms")]
    pub enable_timeout_ms: u32,
    /// Bring-up: after NMT start, every node's first TPDO answering a SYNC (ms).
    #[serde(default = "default_first_sync_timeout_ms")]
    pub first_sync_timeout_ms: u32,
    /// Write 0x6007 (abort connection option, optional in CiA 402) at bring-up.
    #[serde(default = "default_true")]
    pub write_abort_connection_option: bool,
    /// The value written to 0x6007 (0 none, 1 fault, 2 disable voltage, 3 quick stop;
    /// negative: manufacturer specific).
    #[serde(default = "default_abort_connection_option")]
    pub abort_connection_option: i16,
    /// Identity each axis's drive must report (`[[can.expected_identity]]`, optional).
    #[serde(default)]
    pub expected_identity: Vec<ExpectedIdentitySection>,
    /// Missing TPDOs for this many cycles → fault.
    #[serde(default = "default_pdo_timeout_cycles")]
    pub pdo_timeout_cycles: u32,
    /// 0x1017 on the drives (0: off).
    #[serde(default = "default_heartbeat_producer_ms")]
    pub heartbeat_producer_ms: u32,
    /// How long the master waits for a heartbeat (0: not monitored).
    #[serde(default = "default_heartbeat_consumer_ms")]
    pub heartbeat_consumer_ms: u32,
    /// How long the master waits for the TPDOs after SYNC (µs); 0: 60 % of the period.
    #[serde(default)]
    pub sync_timeout_us: u32,
    /// RPDO1.. mappings (master → drive).
    #[serde(default = "default_rpdo")]
    pub rpdo: Vec<Vec<PdoObject>>,
    /// TPDO1.. mappings (drive → master). Only TPDO1 (`tpdo[0]`) is enabled on the bus;
    /// later ones are written to the drives' mapping but left disabled.
    #[serde(default = "default_tpdo")]
    pub tpdo: Vec<Vec<PdoObject>>,
    /// "per-node" (default) or "broadcast-torque".
    #[serde(default)]
    pub cycle_layout: CycleLayoutName,
    /// broadcast-torque: the COB-ID every drive's RPDO1 is set to.
    #[serde(default = "default_broadcast_cob_id")]
    pub broadcast_cob_id: u32,
    /// broadcast-torque: an unchanged controlword is resent after this many cycles.
    #[serde(default = "default_controlword_refresh_cycles")]
    pub controlword_refresh_cycles: u32,
}
