//! The configuration of the CAN backend: a plain struct (the config crate maps TOML to
//! it), its validation, and the Dual-V defaults. Every ETEL-specific number (node ids,
//! rated torque, encoder resolution, PDO layout) lives here, not in code.

use std::time::Duration;

use super::busload::{BusLoad, CycleBits, CycleProfile};
use super::cycle::CycleLayout;
use super::defaults::*;
use super::error::{CanConfigError, err};
use crate::AXES;
use crate::can::protocol::frame::is_valid_node_id;
use crate::can::protocol::identity::ExpectedIdentity;
use crate::can::protocol::pdo::{MappedObject, PdoKind, PdoMapping, Signal, SignalSet};

/// One PDO of the configuration: the objects it maps, in order. The position in the
/// configuration list is the PDO number (index 0 = RPDO1 / TPDO1).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PdoConfig {
    /// A disabled PDO is switched off on the drive (COB-ID bit 31) and expected by no one.
    pub enabled: bool,
    /// Mapped objects, in order.
    pub entries: Vec<MappedObject>,
}

impl PdoConfig {
    /// An enabled PDO with these entries.
    pub fn new(entries: &[MappedObject]) -> Self {
        Self {
            enabled: true,
            entries: entries.to_vec(),
        }
    }

    /// A disabled PDO (kept in the configuration so that it can be switched on).
    pub fn disabled(entries: &[MappedObject]) -> Self {
        Self {
            enabled: false,
            entries: entries.to_vec(),
        }
    }
}

/// The CAN bus and CiA 402 drive configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct CanBusConfig {
    /// SocketCAN interface (`can0`, `vcan0`). The bitrate is set outside the daemon.
    pub interface: String,
    /// Bitrate of the bus (bit/s), for the bus-load check only.
    pub bitrate_bps: u32,
    /// Highest acceptable cyclic load (fraction of the bus, worst-case stuffing), leaving
    /// the rest to SDO, heartbeat and EMCY traffic.
    pub max_bus_load: f64,
    /// CANopen node id of the drive of each axis (axis 0 = q1).
    pub node_ids: [u8; AXES],
    /// Node id the master uses for its own heartbeat (watched by the drives via 0x1016).
    pub master_node_id: u8,
    /// RPDOs (master → drive), at most 4; index 0 is RPDO1.
    pub rpdos: Vec<PdoConfig>,
    /// TPDOs (drive → master), at most 4; index 0 is TPDO1.
    pub tpdos: Vec<PdoConfig>,
    /// How the commands travel (`cycle_layout`): per-node RPDOs (`rpdos`) or one
    /// broadcast torque RPDO + controlwords on change (then `rpdos` is not used).
    pub cycle_layout: CycleLayout,
    /// Encoder increments per joint revolution (position actual 0x6064 units), per axis.
    pub encoder_increments_per_rev: [u32; AXES],
    /// Joint angle (rad) at encoder count 0, per axis: `q = direction · counts · 2π /
    /// increments + offset` (see [`crate::can::joints::JointMap`]).
    pub joint_offset_rad: [f64; AXES],
    /// +1 if the encoder counts up (and positive target torque turns) the way the joint
    /// angle increases, −1 if reversed. Applied to positions, velocities and torques.
    pub joint_direction: [i8; AXES],
    /// Rated torque 0x6076 (mN·m) the drives must report; target torque is in per mille
    /// of it.
    pub rated_torque_mnm: u32,
    /// Commanded torques are clamped to ±this (N·m) before conversion.
    pub torque_limit_nm: f64,
    /// How long `read` waits for the TPDOs after sending SYNC.
    pub sync_timeout: Duration,
    /// How long bring-up waits for the boot-up or a heartbeat of every node.
    pub boot_timeout: Duration,
    /// Timeout of one SDO transfer (each segment of a segmented upload too).
    pub sdo_timeout: Duration,
    /// Bound of the controlword sequence to operation enabled (and of fault reset).
    pub enable_timeout: Duration,
    /// After NMT start, how long bring-up waits for every node's first TPDO answering a
    /// SYNC (a node that never answers is named with `BringUpStep::NmtStart`).
    pub first_sync_timeout: Duration,
    /// Period of the bring-up cycles (SYNC + controlword) during the enable sequence.
    pub bringup_period: Duration,
    /// Bound, in control periods, of the non-blocking controlword sequences run inside
    /// the control loop (`request_enable`, `request_fault_reset`): past it the master
    /// latches a `BringUp { step: StateMachine }` fault.
    pub enable_timeout_cycles: u32,
    /// A node whose TPDOs are missing for this many consecutive cycles is reported as
    /// `NoResponse` (earlier misses reuse the last position and are counted).
    pub pdo_timeout_cycles: u32,
    /// Heartbeat producer time written to the drives (0x1017, ms; 0 = off).
    pub heartbeat_producer_ms: u16,
    /// Heartbeat consumer time written to the drives for the master's heartbeat
    /// (0x1016:01, ms; 0 = off). Together with 0x6007 this stops the drives when the
    /// master goes silent.
    pub heartbeat_consumer_ms: u16,
    /// Period of the master's own heartbeat (ms; 0 = the master sends none).
    pub master_heartbeat_ms: u16,
    /// Abort connection option code written to 0x6007 (0 none, 1 fault, 2 disable
    /// voltage, 3 quick stop).
    pub abort_connection_option: i16,
    /// Write 0x6007 at bring-up (CiA 402 lists it as optional: a drive without it is
    /// refused only when this is set).
    pub write_abort_connection_option: bool,
    /// Identity each axis's drive must report (empty: not checked).
    pub expected_identity: [ExpectedIdentity; AXES],
}

/// The compiled PDO layout: `Copy` fixed arrays, used by the master in the cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PdoLayout {
    /// RPDO1..4 mappings, `None` = disabled.
    pub rpdos: [Option<PdoMapping>; 4],
    /// TPDO1..4 mappings, `None` = disabled.
    pub tpdos: [Option<PdoMapping>; 4],
}

impl PdoLayout {
    /// Signals carried by the enabled RPDOs.
    pub fn rpdo_signals(&self) -> SignalSet {
        self.rpdos
            .iter()
            .flatten()
            .fold(SignalSet::EMPTY, |s, m| s.union(m.signals()))
    }

    /// Signals carried by the enabled TPDOs.
    pub fn tpdo_signals(&self) -> SignalSet {
        self.tpdos
            .iter()
            .flatten()
            .fold(SignalSet::EMPTY, |s, m| s.union(m.signals()))
    }

    /// Bit mask of the enabled TPDO numbers (bit 0 = TPDO1).
    pub fn tpdo_mask(&self) -> u8 {
        self.tpdos
            .iter()
            .enumerate()
            .filter(|(_, m)| m.is_some())
            .fold(0, |acc, (i, _)| acc | (1 << i))
    }

    /// Bits of one cycle for `nodes` drives.
    pub fn cycle_bits(&self, nodes: u32) -> CycleBits {
        let mut r = [0u8; 4];
        let mut nr = 0;
        for m in self.rpdos.iter().flatten() {
            r[nr] = m.byte_len() as u8;
            nr += 1;
        }
        let mut t = [0u8; 4];
        let mut nt = 0;
        for m in self.tpdos.iter().flatten() {
            t[nt] = m.byte_len() as u8;
            nt += 1;
        }
        CycleBits::cycle(nodes, &r[..nr], &t[..nt])
    }
}

fn compile(
    kind: PdoKind,
    field: &'static str,
    list: &[PdoConfig],
) -> Result<[Option<PdoMapping>; 4], CanConfigError> {
    if list.len() > 4 {
        return Err(err(field, format!("{} PDOs, at most 4", list.len())));
    }
    let mut out = [None; 4];
    let mut seen = SignalSet::EMPTY;
    for (i, p) in list.iter().enumerate() {
        if !p.enabled {
            continue;
        }
        if p.entries.is_empty() {
            return Err(err(
                field,
                format!("PDO {} is enabled but maps nothing", i + 1),
            ));
        }
        let m = PdoMapping::new(kind, &p.entries)
            .map_err(|e| err(field, format!("PDO {}: {e}", i + 1)))?;
        if m.signals().intersects(seen) {
            return Err(err(
                field,
                format!("PDO {} maps an object already mapped by another PDO", i + 1),
            ));
        }
        seen = seen.union(m.signals());
        out[i] = Some(m);
    }
    Ok(out)
}

impl CanBusConfig {
    /// The Dual-V defaults ([`super::defaults`]): nodes 1..4 on `can0` at 1 Mbit/s,
    /// RPDO1 = controlword + target torque (4 B), TPDO1 = statusword + position actual
    /// (6 B), TPDO2 = velocity actual (configured but off), 2^20 increments/rev, rated
    /// torque 127 000 mN·m.
    pub fn dual_v_default() -> Self {
        let ms = |v: u32| Duration::from_millis(u64::from(v));
        Self {
            interface: DEFAULT_INTERFACE.to_owned(),
            bitrate_bps: DEFAULT_BITRATE_BPS,
            max_bus_load: DEFAULT_MAX_BUS_LOAD_PERCENT / 100.0,
            node_ids: DEFAULT_NODE_IDS,
            master_node_id: DEFAULT_MASTER_NODE_ID,
            rpdos: DEFAULT_RPDO.iter().map(|p| PdoConfig::new(p)).collect(),
            tpdos: DEFAULT_TPDO
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    if i == 0 {
                        PdoConfig::new(p)
                    } else {
                        PdoConfig::disabled(p)
                    }
                })
                .collect(),
            cycle_layout: CycleLayout::PerNode,
            encoder_increments_per_rev: [DEFAULT_ENCODER_INCREMENTS_PER_REV; AXES],
            joint_offset_rad: DEFAULT_JOINT_OFFSET_RAD,
            joint_direction: DEFAULT_JOINT_DIRECTION,
            rated_torque_mnm: DEFAULT_RATED_TORQUE_MNM,
            torque_limit_nm: DEFAULT_TORQUE_LIMIT_NM,
            sync_timeout: Duration::from_micros(u64::from(DEFAULT_SYNC_WAIT_US)),
            boot_timeout: ms(DEFAULT_BOOT_TIMEOUT_MS),
            sdo_timeout: ms(DEFAULT_SDO_TIMEOUT_MS),
            enable_timeout: ms(DEFAULT_ENABLE_TIMEOUT_MS),
            first_sync_timeout: ms(DEFAULT_FIRST_SYNC_TIMEOUT_MS),
            bringup_period: ms(DEFAULT_BRINGUP_PERIOD_MS),
            enable_timeout_cycles: DEFAULT_ENABLE_TIMEOUT_CYCLES,
            pdo_timeout_cycles: DEFAULT_PDO_TIMEOUT_CYCLES,
            heartbeat_producer_ms: DEFAULT_HEARTBEAT_PRODUCER_MS,
            heartbeat_consumer_ms: DEFAULT_HEARTBEAT_CONSUMER_MS,
            master_heartbeat_ms: DEFAULT_MASTER_HEARTBEAT_MS,
            abort_connection_option: DEFAULT_ABORT_CONNECTION_OPTION,
            write_abort_connection_option: DEFAULT_WRITE_ABORT_CONNECTION_OPTION,
            expected_identity: Default::default(),
        }
    }

    /// Check every field; the message names the field and the allowed range. The checks
    /// run in this order and the first failure is returned.
    pub fn validate(&self) -> Result<PdoLayout, CanConfigError> {
        self.validate_bus()?;
        let layout = self.validate_pdos()?;
        self.validate_joints()?;
        self.validate_timing()?;
        if let CycleLayout::BroadcastTorque(b) = &self.cycle_layout {
            b.validate(&self.node_ids)?;
        }
        if self.abort_connection_option > 3 {
            return Err(err(
                "abort_connection_option",
                format!(
                    "{} outside -32768..=3 (0 none, 1 fault, 2 disable voltage, 3 quick stop)",
                    self.abort_connection_option
                ),
            ));
        }
        Ok(layout)
    }

    /// The interface, the bitrate, the load limit and the node ids.
    fn validate_bus(&self) -> Result<(), CanConfigError> {
        if self.interface.is_empty() || self.interface.len() > 15 {
            return Err(err("interface", "must be 1..=15 characters (IFNAMSIZ)"));
        }
        if self.bitrate_bps == 0 || self.bitrate_bps > 1_000_000 {
            return Err(err(
                "bitrate_bps",
                format!("{} outside 1..=1000000 (classic CAN)", self.bitrate_bps),
            ));
        }
        if !(self.max_bus_load > 0.0 && self.max_bus_load <= 1.0) {
            return Err(err(
                "max_bus_load",
                format!("{} outside (0, 1]", self.max_bus_load),
            ));
        }
        for (i, &n) in self.node_ids.iter().enumerate() {
            if !is_valid_node_id(n) {
                return Err(err("node_ids", format!("node id {n} outside 1..=127")));
            }
            if self.node_ids[..i].contains(&n) {
                return Err(err("node_ids", format!("node id {n} appears twice")));
            }
        }
        if !is_valid_node_id(self.master_node_id) || self.node_ids.contains(&self.master_node_id) {
            return Err(err(
                "master_node_id",
                format!(
                    "{} must be in 1..=127 and differ from node_ids",
                    self.master_node_id
                ),
            ));
        }
        Ok(())
    }

    /// The PDO lists compiled, with controlword and target torque received and
    /// statusword and position actual transmitted.
    fn validate_pdos(&self) -> Result<PdoLayout, CanConfigError> {
        let layout = PdoLayout {
            rpdos: compile(PdoKind::Rpdo, "rpdos", &self.rpdos)?,
            tpdos: compile(PdoKind::Tpdo, "tpdos", &self.tpdos)?,
        };
        let rx = layout.rpdo_signals();
        for s in [Signal::Controlword, Signal::TargetTorque] {
            if !rx.contains(s) {
                return Err(err(
                    "rpdos",
                    format!("{:?} must be mapped in an enabled RPDO", s.object()),
                ));
            }
        }
        let tx = layout.tpdo_signals();
        for s in [Signal::Statusword, Signal::PositionActual] {
            if !tx.contains(s) {
                return Err(err(
                    "tpdos",
                    format!("{:?} must be mapped in an enabled TPDO", s.object()),
                ));
            }
        }
        Ok(layout)
    }

    /// Encoder resolution, offsets, directions, rated torque and torque limit.
    fn validate_joints(&self) -> Result<(), CanConfigError> {
        if self.encoder_increments_per_rev.contains(&0) {
            return Err(err("encoder_increments_per_rev", "must be at least 1"));
        }
        if let Some(o) = self
            .joint_offset_rad
            .iter()
            .find(|o| !(o.is_finite() && o.abs() <= 1.0e3))
        {
            return Err(err(
                "joint_offset_rad",
                format!("{o} must be finite and within ±1000 rad"),
            ));
        }
        if let Some(d) = self.joint_direction.iter().find(|d| !matches!(d, 1 | -1)) {
            return Err(err("joint_direction", format!("{d} must be 1 or -1")));
        }
        if self.rated_torque_mnm == 0 {
            return Err(err("rated_torque_mnm", "must be at least 1 mN·m"));
        }
        if !(self.torque_limit_nm.is_finite() && self.torque_limit_nm > 0.0) {
            return Err(err(
                "torque_limit_nm",
                format!("{} must be finite and > 0", self.torque_limit_nm),
            ));
        }
        Ok(())
    }

    /// The timeouts, the bounds in cycles and the heartbeat times.
    fn validate_timing(&self) -> Result<(), CanConfigError> {
        for (field, d) in [
            ("sync_timeout", self.sync_timeout),
            ("boot_timeout", self.boot_timeout),
            ("sdo_timeout", self.sdo_timeout),
            ("enable_timeout", self.enable_timeout),
            ("first_sync_timeout", self.first_sync_timeout),
            ("bringup_period", self.bringup_period),
        ] {
            if d.is_zero() || d > Duration::from_secs(60) {
                return Err(err(field, format!("{d:?} outside (0, 60 s]")));
            }
        }
        if self.enable_timeout_cycles < 3 {
            return Err(err(
                "enable_timeout_cycles",
                format!(
                    "{} is below 3 (shutdown, switch on, enable operation take a period each)",
                    self.enable_timeout_cycles
                ),
            ));
        }
        if self.pdo_timeout_cycles == 0 || self.pdo_timeout_cycles > 1000 {
            return Err(err(
                "pdo_timeout_cycles",
                format!("{} outside 1..=1000", self.pdo_timeout_cycles),
            ));
        }
        if self.heartbeat_consumer_ms != 0
            && (self.master_heartbeat_ms == 0
                || self.master_heartbeat_ms >= self.heartbeat_consumer_ms)
        {
            return Err(err(
                "heartbeat_consumer_ms",
                format!(
                    "{} ms needs master_heartbeat_ms in 1..{} (the master's heartbeat must come faster than the drives' timeout)",
                    self.heartbeat_consumer_ms, self.heartbeat_consumer_ms
                ),
            ));
        }
        Ok(())
    }

    /// The bus time of a cycle in `layout` (the configured one or the other), with this
    /// configuration's TPDOs (and, per-node, its RPDOs).
    pub fn cycle_profile_of(&self, layout: &CycleLayout) -> Result<CycleProfile, CanConfigError> {
        let pdos = self.validate()?;
        let nodes = AXES as u32;
        let sizes = |list: &[Option<PdoMapping>; 4]| {
            let mut b = [0u8; 4];
            let mut n = 0;
            for m in list.iter().flatten() {
                b[n] = m.byte_len() as u8;
                n += 1;
            }
            (b, n)
        };
        let (t, nt) = sizes(&pdos.tpdos);
        Ok(match layout {
            CycleLayout::PerNode => {
                let (r, nr) = sizes(&pdos.rpdos);
                CycleProfile::per_node(nodes, &r[..nr], &t[..nt])
            }
            CycleLayout::BroadcastTorque(p) => {
                let cw = MappedObject::CONTROLWORD.bits / 8;
                CycleProfile::broadcast_torque(nodes, &t[..nt], cw, p.controlword_refresh_cycles)
            }
        })
    }

    /// The bus time of a cycle in the configured layout.
    pub fn cycle_profile(&self) -> Result<CycleProfile, CanConfigError> {
        self.cycle_profile_of(&self.cycle_layout)
    }

    /// Bus time and load of the cyclic traffic at `rate_hz` in the configured layout
    /// (times: the steady-state cycle; loads: the mean over cycles).
    pub fn bus_load_at(&self, rate_hz: f64) -> Result<BusLoad, CanConfigError> {
        Ok(self.cycle_profile()?.bus_load(rate_hz, self.bitrate_bps))
    }

    /// The highest control rate whose mean worst-case cyclic load stays within
    /// `max_bus_load` and whose busiest cycle fits in one period.
    pub fn max_rate_hz(&self) -> Result<f64, CanConfigError> {
        Ok(self
            .cycle_profile()?
            .max_rate_hz(self.bitrate_bps, self.max_bus_load))
    }

    /// Refuse a control rate whose worst-case load exceeds `max_bus_load`.
    pub fn check_rate(&self, rate_hz: f64) -> Result<BusLoad, CanConfigError> {
        let l = self.bus_load_at(rate_hz)?;
        if l.worst_load > self.max_bus_load || rate_hz > self.max_rate_hz()? {
            return Err(err(
                "max_bus_load",
                format!(
                    "{rate_hz} Hz needs {:.1} % of the bus (worst case), more than the {:.1} % allowed; at most {:.0} Hz fits",
                    100.0 * l.worst_load,
                    100.0 * self.max_bus_load,
                    self.max_rate_hz()?.floor()
                ),
            ));
        }
        Ok(l)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid() {
        let c = CanBusConfig::dual_v_default();
        let l = c.validate().unwrap();
        assert!(l.rpdos[0].is_some() && l.rpdos[1].is_none());
        assert!(l.tpdos[0].is_some() && l.tpdos[1].is_none());
        assert_eq!(l.tpdo_mask(), 0b1);
        assert_eq!(l.rpdos[0].map(|m| m.byte_len()), Some(4));
        assert_eq!(l.tpdos[0].map(|m| m.byte_len()), Some(6));
    }

    #[test]
    fn default_bus_load() {
        let c = CanBusConfig::dual_v_default();
        let bits = c.validate().unwrap().cycle_bits(4);
        // SYNC 47/55 + 4 × 4 B RPDO 79/95 + 4 × 6 B TPDO 95/115.
        assert_eq!((bits.nominal, bits.worst), (743, 895));
        let at = |hz: f64| c.bus_load_at(hz).unwrap();
        assert!((at(250.0).worst_load - 0.22375).abs() < 1e-9);
        assert!((at(500.0).worst_load - 0.4475).abs() < 1e-9);
        assert!((at(1000.0).worst_load - 0.895).abs() < 1e-9);
        assert!((at(1000.0).nominal_load - 0.743).abs() < 1e-9);
        assert!(c.check_rate(500.0).is_ok());
        let e = c.check_rate(1000.0).unwrap_err();
        assert_eq!(e.field, "max_bus_load");
        assert!(e.to_string().contains("at most 670 Hz"), "{e}");
        // With the velocity TPDO switched on the cycle gains 4 × 4 B frames.
        let mut v = c.clone();
        v.tpdos[1].enabled = true;
        let bits = v.validate().unwrap().cycle_bits(4);
        assert_eq!((bits.nominal, bits.worst), (743 + 4 * 79, 895 + 4 * 95));
    }

    #[test]
    fn broadcast_bus_load() {
        use crate::can::cycle::BroadcastTorque;
        let mut c = CanBusConfig::dual_v_default();
        c.cycle_layout = CycleLayout::BroadcastTorque(BroadcastTorque::default());
        let p = c.cycle_profile().unwrap();
        assert_eq!(p.steady.frames, 6);
        assert_eq!((p.steady.nominal, p.steady.worst), (538, 650));
        // 650 + 4 × 75 / 100 = 653 bits on average: 65.3 % at 1 kHz, 918 Hz fits 60 %.
        assert!((c.bus_load_at(1000.0).unwrap().worst_load - 0.653).abs() < 1e-9);
        let e = c.check_rate(1000.0).unwrap_err();
        assert!(e.to_string().contains("at most 918 Hz"), "{e}");
        assert!(c.check_rate(900.0).is_ok());
        assert!((c.max_rate_hz().unwrap() - 600_000.0 / 653.0).abs() < 1e-9);
        // The other layout of the same file: today's 9 frames.
        let other = c.cycle_profile_of(&c.cycle_layout.other()).unwrap();
        assert_eq!((other.steady.frames, other.steady.worst), (9, 895));
        c.cycle_layout = CycleLayout::BroadcastTorque(BroadcastTorque {
            cob_id: 0x202,
            ..BroadcastTorque::default()
        });
        assert_eq!(c.validate().unwrap_err().field, "broadcast_cob_id");
    }

    #[test]
    fn rejects_bad_values_naming_the_field() {
        let base = CanBusConfig::dual_v_default();
        let field = |f: &dyn Fn(&mut CanBusConfig)| {
            let mut c = base.clone();
            f(&mut c);
            c.validate().unwrap_err().field
        };
        assert_eq!(field(&|c| c.node_ids = [1, 2, 2, 4]), "node_ids");
        assert_eq!(field(&|c| c.node_ids = [0, 2, 3, 4]), "node_ids");
        assert_eq!(field(&|c| c.master_node_id = 3), "master_node_id");
        assert_eq!(field(&|c| c.bitrate_bps = 2_000_000), "bitrate_bps");
        assert_eq!(field(&|c| c.max_bus_load = 1.5), "max_bus_load");
        assert_eq!(
            field(&|c| {
                c.tpdos[0].entries.remove(0);
            }),
            "tpdos"
        );
        assert_eq!(
            field(&|c| {
                c.rpdos[0].entries.remove(1);
            }),
            "rpdos"
        );
        assert_eq!(
            field(&|c| c.rpdos[0].entries.push(MappedObject::STATUSWORD)),
            "rpdos"
        );
        assert_eq!(
            field(&|c| c.tpdos[1] = PdoConfig::new(&[MappedObject::POSITION_ACTUAL])),
            "tpdos"
        );
        assert_eq!(
            field(&|c| c.encoder_increments_per_rev[2] = 0),
            "encoder_increments_per_rev"
        );
        assert_eq!(field(&|c| c.joint_direction[1] = 0), "joint_direction");
        assert_eq!(
            field(&|c| c.joint_offset_rad[3] = f64::INFINITY),
            "joint_offset_rad"
        );
        assert_eq!(field(&|c| c.torque_limit_nm = f64::NAN), "torque_limit_nm");
        assert_eq!(field(&|c| c.sync_timeout = Duration::ZERO), "sync_timeout");
        assert_eq!(field(&|c| c.pdo_timeout_cycles = 0), "pdo_timeout_cycles");
        assert_eq!(
            field(&|c| c.master_heartbeat_ms = 300),
            "heartbeat_consumer_ms"
        );
        assert_eq!(
            field(&|c| c.abort_connection_option = 4),
            "abort_connection_option"
        );
        assert_eq!(field(&|c| c.interface.clear()), "interface");
    }
}
