//! **An emulator, not a drive.** Four emulated CiA 402 servo drives on one CAN bus, for
//! testing the master without hardware (in one process over a [`MemoryBus`], or over
//! vcan from the daemon's `emulate` subcommand). It implements the parts of CiA 301 and
//! CiA 402 the master uses, as this crate reads them; it says nothing about how an ETEL
//! drive really behaves (timing, vendor objects, fault reactions, error codes).
//!
//! Per node it emulates:
//! - NMT (CiA 301 §7.2.8.3.1): initialisation → boot-up message → pre-operational;
//!   start, stop, enter pre-operational, reset node (the whole node back to its power-on
//!   values, then a new boot-up), reset communication (the communication objects back to
//!   their power-on values, the power stage off without a fault, a new boot-up). Neither
//!   reset sends an EMCY: a reset is not a loss of the master's heartbeat.
//! - Heartbeat producer (0x1017) and consumer (0x1016:01, the master's heartbeat): on a
//!   consumer timeout it sends EMCY 0x8130, applies the abort connection option (0x6007)
//!   and drops from operational to pre-operational (CiA 301 0x1029 default).
//! - An SDO server (expedited, and segmented upload for the visible strings 0x1008
//!   device name, 0x1009 hardware version, 0x100A software version, configurable in
//!   [`EmulatorConfig`]) for the objects in [`Emulator`]'s table: 0x1000, 0x1001,
//!   0x1008–0x100A, 0x1016, 0x1017, 0x1018, 0x1400–0x1403, 0x1600–0x1603, 0x1800–0x1803,
//!   0x1A00–0x1A03, 0x6007, 0x603F, 0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C,
//!   0x6071, 0x6072, 0x6076, 0x6077, 0x6502. Other objects abort with 0x06020000,
//!   unmappable mapping entries with 0x06040041, mapping changes on a valid PDO with
//!   0x06010000, wrong lengths with 0x06070010, read-only writes with 0x06010002. Objects
//!   listed in [`EmulatorConfig::missing_objects`] do not exist (0x06020000), to emulate
//!   drives without the optional ones.
//! - PDOs as mapped by SDO: RPDOs of transmission type 0..=240 are latched and actuated
//!   at the next SYNC, 254/255 at once; TPDOs of type 1..=240 are sent every n-th SYNC
//!   (other TPDO types are not transmitted by the emulator). A received PDO whose length
//!   differs from the mapping is not processed and answered by EMCY 0x8210/0x8220.
//! - Dummy mapping (CiA 301 §7.4.7.1): the data-type objects 0x0002..=0x0007 answer
//!   reads (their length in bits, u32) and may be mapped into RPDOs, whose receiver then
//!   skips those bytes. An RPDO is taken by every node that has a valid RPDO with the
//!   frame's COB-ID, so one frame can command several drives (the broadcast torque).
//! - The CiA 402 automaton ([`DriveAutomaton`]), mode 10 (CST) only: target torque
//!   (per mille of 0x6076, clamped to 0x6072) is applied to an [`EmulatedPlant`] while the
//!   drive is operation enabled in NMT operational, zero otherwise. The target torque is
//!   in whole per mille of the rated torque (the drive's resolution: 0.127 N·m with the
//!   shipped rating). In CST operation enabled the statusword has bit 12 set ("drive
//!   follows the command value"): 0x1237.
//! - At each SYNC: the plant is stepped once with the torques applied during the period
//!   that just ended, then the latched RPDOs are actuated, then positions (increments,
//!   `encoder_increments_per_rev`, plus the axis's optional start offset) and statuswords
//!   are sampled into the TPDOs.
//!
//! Faults are injected through [`FaultInjection`] (a cloneable handle, thread-safe):
//! [`FaultInjection::inject_emcy`], [`FaultInjection::go_silent`],
//! [`FaultInjection::resume`], [`FaultInjection::bus_off`],
//! [`FaultInjection::bus_on`], [`FaultInjection::send_raw`], or as text lines
//! ([`FaultCommand::parse`]) for a control file or socket.

use std::collections::VecDeque;
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

#[cfg(doc)]
use super::bus::MemoryBus;
use super::bus::{BusError, BusOffSwitch, CanBus};
use super::cia402::{self, AbortConnectionAction, DriveAutomaton, State};
use super::config::CanBusConfig;
use super::emcy;
use super::frame::{CanFrame, CobKind};
use super::heartbeat::{self, NmtState};
use super::nmt::{self, NmtCommand};
use super::pdo::{self, MappedObject, PdoKind, PdoMapping, PdoValues, Signal};
use super::sdo::{self, AbortCode, SdoData, SdoRequest, SdoResponse};
use crate::AXES;

/// The mechanics behind the emulated drives. The lead implementation is the rigid-body
/// plant of the simulator; tests use a double integrator.
pub trait EmulatedPlant: Send {
    /// Apply joint torques (N·m) for one SYNC period and advance the plant by it (the
    /// plant knows its own period).
    fn apply_torque_and_step(&mut self, torque_nm: [f64; AXES]);
    /// Joint positions (rad) now.
    fn joint_positions_rad(&self) -> [f64; AXES];
    /// Joint velocities (rad/s) now, for 0x606C; `None` reports zero.
    fn joint_velocities_rad_s(&self) -> Option<[f64; AXES]> {
        None
    }
}

impl<P: EmulatedPlant + ?Sized> EmulatedPlant for Box<P> {
    fn apply_torque_and_step(&mut self, torque_nm: [f64; AXES]) {
        (**self).apply_torque_and_step(torque_nm);
    }
    fn joint_positions_rad(&self) -> [f64; AXES] {
        (**self).joint_positions_rad()
    }
    fn joint_velocities_rad_s(&self) -> Option<[f64; AXES]> {
        (**self).joint_velocities_rad_s()
    }
}

/// What the emulated drives are (the drive-side numbers the master checks).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EmulatorConfig {
    /// Node ids, axis order.
    pub node_ids: [u8; AXES],
    /// Encoder increments per revolution, per axis.
    pub encoder_increments_per_rev: [u32; AXES],
    /// How each emulated motor is mounted: −1 = encoder and torque reversed with respect
    /// to the joint angle (0x6064 = −q · N / 2π; a positive target torque turns the joint
    /// the way q decreases). Taken from the configuration's `joint_direction`, so the
    /// emulated robot is wired as the configuration says.
    pub direction: [i8; AXES],
    /// Added to every position actual value (increments): the encoders of an
    /// uncalibrated robot (`dualvd emulate --encoder-offset-counts`). The configuration's
    /// `joint_offset_rad` is NOT applied here: at zero shift the encoders read 0 at q = 0.
    pub start_offset_increments: [i32; AXES],
    /// 0x6076 reported (mN·m).
    pub rated_torque_mnm: u32,
    /// 0x6072 at power on (per mille of rated).
    pub max_torque_permille: u16,
    /// 0x1018:01 vendor id.
    pub vendor_id: u32,
    /// 0x1018:02 product code.
    pub product_code: u32,
    /// 0x1018:03 revision number.
    pub revision: u32,
    /// 0x1018:04 serial number of each axis's drive.
    pub serial_numbers: [u32; AXES],
    /// 0x1008 device name, 0x1009 hardware version, 0x100A software version; `None`:
    /// the object does not exist (they are optional in CiA 301).
    pub device_name: Option<String>,
    /// 0x1009.
    pub hardware_version: Option<String>,
    /// 0x100A.
    pub software_version: Option<String>,
    /// Segmented upload initiate responses indicate the size (`0x41`) or not (`0x40`).
    pub segmented_size_indicated: bool,
    /// Test hook: the server sends the second segment with the wrong toggle bit.
    pub segment_toggle_error: bool,
    /// 0x6502 supported drive modes (bit 9: CST).
    pub supported_modes: u32,
    /// Objects (indices) the emulated drives do not have: SDO access aborts with
    /// 0x06020000 and mapping them is refused the same way.
    pub missing_objects: Vec<u16>,
    /// 0x1017 heartbeat producer time at power on and after a reset (ms; 0 = off).
    pub heartbeat_producer_default_ms: u16,
}

impl From<&CanBusConfig> for EmulatorConfig {
    fn from(c: &CanBusConfig) -> Self {
        Self {
            node_ids: c.node_ids,
            encoder_increments_per_rev: c.encoder_increments_per_rev,
            direction: c.joint_direction,
            start_offset_increments: [0; AXES],
            rated_torque_mnm: c.rated_torque_mnm,
            max_torque_permille: 3000,
            vendor_id: EMULATOR_VENDOR_ID,
            product_code: 0x0000_0402,
            revision: 0x0001_0000,
            serial_numbers: c.node_ids.map(|n| 1000 + u32::from(n)),
            device_name: Some("dualv emulated CiA 402 drive".to_owned()),
            hardware_version: Some("emulator".to_owned()),
            software_version: Some(env!("CARGO_PKG_VERSION").to_owned()),
            segmented_size_indicated: true,
            segment_toggle_error: false,
            supported_modes: cia402::SUPPORTED_MODE_CST,
            missing_objects: Vec::new(),
            heartbeat_producer_default_ms: 0,
        }
    }
}

/// 0x1018:01 of the emulated drives: not a CiA-assigned vendor id (CiA assigns ids
/// to members; this one is outside any use the project makes of real ones).
pub const EMULATOR_VENDOR_ID: u32 = 0x00DE_A1E0;

impl EmulatorConfig {
    fn has(&self, index: u16) -> bool {
        !self.missing_objects.contains(&index)
    }

    fn visible_string(&self, index: u16) -> Option<&str> {
        match index {
            0x1008 => self.device_name.as_deref(),
            0x1009 => self.hardware_version.as_deref(),
            0x100A => self.software_version.as_deref(),
            _ => None,
        }
    }
}

/// One fault injection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultCommand {
    /// The node faults (CiA 402 transition 13) with this error code (0x603F) and sends
    /// the EMCY.
    Emcy {
        /// Node id.
        node: u8,
        /// Error code.
        code: u16,
    },
    /// The node stops receiving and transmitting (cable cut); its power stage keeps its
    /// last torque until its own heartbeat consumer trips.
    Silent {
        /// Node id.
        node: u8,
    },
    /// The node is connected again.
    Resume {
        /// Node id.
        node: u8,
    },
    /// The bus goes bus-off: every node silent, 0x6007 applied, and a [`BusOffSwitch`]
    /// attached to the emulator is set (on a `MemoryBus` the master then sees
    /// `BusError::BusOff`; on vcan it sees silence).
    BusOff,
    /// The bus recovers.
    BusOn,
    /// Send this frame as is (malformed or foreign traffic).
    Raw(CanFrame),
}

impl FaultCommand {
    /// Parse one text line: `emcy NODE CODE`, `silent NODE`, `resume NODE`, `bus-off`,
    /// `bus-on`, `raw ID DATA` (hex: `raw 181 37020000`). Numbers are decimal or `0x` hex
    /// (the raw frame is always hex).
    pub fn parse(line: &str) -> Result<Self, String> {
        let mut w = line.split_whitespace();
        let cmd = w.next().ok_or("empty fault command")?;
        let num = |s: Option<&str>, what: &str| -> Result<u32, String> {
            let s = s.ok_or_else(|| format!("`{cmd}` needs {what}"))?;
            let r = match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
                Some(h) => u32::from_str_radix(h, 16),
                None => s.parse(),
            };
            r.map_err(|_| format!("`{s}` is not a number ({what})"))
        };
        let node = |s: Option<&str>| -> Result<u8, String> {
            let n = num(s, "a node id 1..=127")?;
            u8::try_from(n)
                .ok()
                .filter(|n| (1..=127).contains(n))
                .ok_or_else(|| format!("node id {n} outside 1..=127"))
        };
        let c = match cmd {
            "emcy" => {
                let n = node(w.next())?;
                let code = num(w.next(), "an error code")?;
                let code = u16::try_from(code)
                    .map_err(|_| format!("error code 0x{code:X} exceeds 16 bits"))?;
                FaultCommand::Emcy { node: n, code }
            }
            "silent" => FaultCommand::Silent {
                node: node(w.next())?,
            },
            "resume" => FaultCommand::Resume {
                node: node(w.next())?,
            },
            "bus-off" => FaultCommand::BusOff,
            "bus-on" => FaultCommand::BusOn,
            "raw" => {
                let id = w.next().ok_or("`raw` needs an id")?;
                let id = u16::from_str_radix(id.trim_start_matches("0x"), 16)
                    .map_err(|_| format!("`{id}` is not a hex CAN id"))?;
                let hex = w.next().unwrap_or("");
                if !hex.len().is_multiple_of(2) || hex.len() > 16 {
                    return Err(format!(
                        "`{hex}`: up to 8 bytes as an even number of hex digits"
                    ));
                }
                let mut data = [0u8; 8];
                for (i, d) in data.iter_mut().enumerate().take(hex.len() / 2) {
                    *d = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
                        .map_err(|_| format!("`{hex}` is not hex"))?;
                }
                let f = CanFrame::new(id, &data[..hex.len() / 2]).map_err(|e| e.to_string())?;
                FaultCommand::Raw(f)
            }
            other => {
                return Err(format!(
                    "unknown fault command `{other}` (emcy, silent, resume, bus-off, bus-on, raw)"
                ));
            }
        };
        if let Some(extra) = w.next() {
            return Err(format!("unexpected `{extra}` after `{cmd}`"));
        }
        Ok(c)
    }
}

/// The fault-injection handle of an [`Emulator`]: cloneable, usable from any thread.
/// Commands are queued and applied by the emulator at its next step (within a
/// millisecond when it runs [`Emulator::run`]).
#[derive(Debug, Clone, Default)]
pub struct FaultInjection(Arc<Mutex<VecDeque<FaultCommand>>>);

impl FaultInjection {
    /// Queue a command.
    pub fn apply(&self, c: FaultCommand) {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .push_back(c);
    }
    /// Fault `node` with `code` (EMCY sent, 0x603F set, statusword fault).
    pub fn inject_emcy(&self, node: u8, code: u16) {
        self.apply(FaultCommand::Emcy { node, code });
    }
    /// Disconnect `node`.
    pub fn go_silent(&self, node: u8) {
        self.apply(FaultCommand::Silent { node });
    }
    /// Reconnect `node`.
    pub fn resume(&self, node: u8) {
        self.apply(FaultCommand::Resume { node });
    }
    /// Bus-off.
    pub fn bus_off(&self) {
        self.apply(FaultCommand::BusOff);
    }
    /// Recover from bus-off.
    pub fn bus_on(&self) {
        self.apply(FaultCommand::BusOn);
    }
    /// Put a raw frame on the bus.
    pub fn send_raw(&self, f: CanFrame) {
        self.apply(FaultCommand::Raw(f));
    }
    fn take(&self) -> Option<FaultCommand> {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop_front()
    }
}

/// Counts kept by the emulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EmulatorStats {
    /// Frames received.
    pub frames_rx: u64,
    /// Frames sent.
    pub frames_tx: u64,
    /// Frames that could not be sent (full queue, bus-off).
    pub frames_dropped: u64,
    /// SYNCs processed.
    pub syncs: u64,
    /// SDO requests answered.
    pub sdo_requests: u64,
    /// SDO aborts sent.
    pub sdo_aborts: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct PdoParams {
    cob_id: u32,
    transmission: u8,
    count: u8,
    entries: [u32; pdo::MAX_ENTRIES],
    compiled: Option<PdoMapping>,
}

impl PdoParams {
    fn new(kind: PdoKind, pdo: u8, node: u8, default: &[MappedObject]) -> Self {
        let valid = !default.is_empty();
        let flags = match kind {
            PdoKind::Rpdo => 0,
            PdoKind::Tpdo => pdo::COB_ID_NO_RTR,
        };
        let mut entries = [0u32; pdo::MAX_ENTRIES];
        for (e, o) in entries.iter_mut().zip(default) {
            *e = o.entry();
        }
        let mut p = Self {
            cob_id: u32::from(kind.default_cob_id(pdo, node))
                | flags
                | if valid { 0 } else { pdo::COB_ID_INVALID },
            transmission: 255,
            count: default.len() as u8,
            entries,
            compiled: None,
        };
        p.compile();
        p
    }

    fn valid(&self) -> bool {
        self.cob_id & pdo::COB_ID_INVALID == 0
    }

    fn id(&self) -> u16 {
        (self.cob_id & 0x7FF) as u16
    }

    fn objects(&self) -> ([MappedObject; pdo::MAX_ENTRIES], usize) {
        let mut o = [MappedObject::default(); pdo::MAX_ENTRIES];
        let n = usize::from(self.count).min(pdo::MAX_ENTRIES);
        for (d, &e) in o.iter_mut().zip(&self.entries[..n]) {
            *d = MappedObject::from_entry(e);
        }
        (o, n)
    }

    fn compile(&mut self) {
        let (o, n) = self.objects();
        self.compiled = PdoMapping::generic(&o[..n]).ok();
    }
}

/// Size in bytes of a mappable object, if `o` is mappable in `kind`.
fn mappable(kind: PdoKind, o: MappedObject, cfg: &EmulatorConfig) -> Result<(), AbortCode> {
    if !cfg.has(o.index) {
        return Err(AbortCode::NO_OBJECT);
    }
    match o.signal() {
        Some(s) if s.kind() == kind && s.object().bits == o.bits => Ok(()),
        // CiA 301 dummy entries, receive side only.
        None if kind == PdoKind::Rpdo && o.is_dummy() => Ok(()),
        _ => Err(AbortCode::NOT_MAPPABLE),
    }
}

#[derive(Debug, Clone, Copy)]
struct Node {
    id: u8,
    /// `None` before the boot-up message (initialising).
    nmt: Option<NmtState>,
    automaton: DriveAutomaton,
    silent: bool,
    error_code: u16,
    error_register: u8,
    mode: i8,
    hb_producer_ms: u16,
    hb_consumer: u32,
    abort_option: i16,
    max_torque_permille: u16,
    rpdo: [PdoParams; 4],
    tpdo: [PdoParams; 4],
    /// Values received by RPDO, waiting for the next SYNC.
    latched: PdoValues,
    latched_pending: bool,
    /// Process values now (controlword and target torque as actuated).
    values: PdoValues,
    last_hb_sent: Option<Duration>,
    last_master_hb: Option<Duration>,
    consumer_tripped: bool,
    sync_count: u32,
    /// Segmented upload in progress: (index, bytes already sent, next toggle).
    upload: Option<(u16, usize, bool)>,
}

impl Node {
    fn new(id: u8, cfg: &EmulatorConfig) -> Self {
        let max_torque_permille = cfg.max_torque_permille;
        let r = |p| {
            PdoParams::new(
                PdoKind::Rpdo,
                p,
                id,
                if p == 1 {
                    &[MappedObject::CONTROLWORD]
                } else {
                    &[]
                },
            )
        };
        let t = |p| {
            PdoParams::new(
                PdoKind::Tpdo,
                p,
                id,
                if p == 1 {
                    &[MappedObject::STATUSWORD]
                } else {
                    &[]
                },
            )
        };
        Self {
            id,
            nmt: None,
            automaton: DriveAutomaton::new(),
            silent: false,
            error_code: 0,
            error_register: 0,
            mode: 0,
            hb_producer_ms: cfg.heartbeat_producer_default_ms,
            hb_consumer: 0,
            abort_option: 1,
            max_torque_permille,
            rpdo: [r(1), r(2), r(3), r(4)],
            tpdo: [t(1), t(2), t(3), t(4)],
            latched: PdoValues::default(),
            latched_pending: false,
            values: PdoValues::default(),
            last_hb_sent: None,
            last_master_hb: None,
            consumer_tripped: false,
            sync_count: 0,
            upload: None,
        }
    }

    /// CiA 301 reset communication: the communication objects (0x1000–0x1FFF) back to
    /// their power-on values; the application objects are kept, but the power stage is
    /// switched off (the drive leaves NMT operational), without a fault or an EMCY.
    fn reset_communication(&mut self, cfg: &EmulatorConfig) {
        let fresh = Node::new(self.id, cfg);
        self.automaton
            .abort_connection(AbortConnectionAction::DisableVoltage);
        self.rpdo = fresh.rpdo;
        self.tpdo = fresh.tpdo;
        self.hb_producer_ms = fresh.hb_producer_ms;
        self.hb_consumer = 0;
        self.upload = None;
        self.last_hb_sent = None;
        self.last_master_hb = None;
        self.consumer_tripped = false;
        self.latched_pending = false;
    }

    /// Statusword: remote (bit 9) always; in CST operation enabled bit 12 "drive follows
    /// the command value" (CiA 402-2 §8.4.2 for CST).
    fn statusword(&self) -> u16 {
        let mut extra = cia402::statusword::REMOTE;
        if self.mode == cia402::MODE_CST && self.automaton.state() == State::OperationEnabled {
            extra |= cia402::statusword::FOLLOWS_COMMAND;
        }
        self.automaton.statusword(extra)
    }

    fn torque_applied(&self) -> bool {
        self.nmt == Some(NmtState::Operational)
            && self.automaton.state() == State::OperationEnabled
            && self.mode == cia402::MODE_CST
    }

    fn emcy(&self, out: &mut Vec<CanFrame>, code: u16) {
        if matches!(
            self.nmt,
            Some(NmtState::PreOperational | NmtState::Operational)
        ) && !self.silent
        {
            out.push(emcy::encode(self.id, code, self.error_register, [0; 5]));
        }
    }

    fn raise_fault(&mut self, out: &mut Vec<CanFrame>, code: u16) {
        self.automaton.fault();
        self.error_code = code;
        self.error_register |= 0x01 | if code >> 8 == 0x81 { 0x10 } else { 0 };
        self.emcy(out, code);
    }

    fn abort_connection(&mut self, out: &mut Vec<CanFrame>, code: u16) {
        let action = AbortConnectionAction::from_option_code(self.abort_option);
        let before = self.automaton.state();
        if action == AbortConnectionAction::Fault
            && matches!(
                before,
                State::OperationEnabled | State::SwitchedOn | State::ReadyToSwitchOn
            )
        {
            self.raise_fault(out, code);
        } else {
            self.automaton.abort_connection(action);
        }
    }

    fn od_read(&self, index: u16, sub: u8, cfg: &EmulatorConfig) -> Result<SdoData, AbortCode> {
        let no_sub = Err(AbortCode::NO_SUB_INDEX);
        if !cfg.has(index) {
            return Err(AbortCode::NO_OBJECT);
        }
        Ok(match (index, sub) {
            (0x1000, 0) => SdoData::u32(0x0002_0192),
            // Data types usable as dummy entries: their length in bits.
            (0x0002..=0x0007, 0) => SdoData::u32(u32::from(pdo::dummy_bits(index).unwrap_or(0))),
            (0x0002..=0x0007, _) => return no_sub,
            (0x1000, _) | (0x1001, _) | (0x1017, _) | (0x6007, _) => {
                if sub != 0 {
                    return no_sub;
                }
                match index {
                    0x1001 => SdoData::u8(self.error_register),
                    0x1017 => SdoData::u16(self.hb_producer_ms),
                    _ => SdoData::i16(self.abort_option),
                }
            }
            (0x1016, 0) => SdoData::u8(1),
            (0x1016, 1) => SdoData::u32(self.hb_consumer),
            (0x1018, 0) => SdoData::u8(4),
            (0x1018, 1) => SdoData::u32(cfg.vendor_id),
            (0x1018, 2) => SdoData::u32(cfg.product_code),
            (0x1018, 3) => SdoData::u32(cfg.revision),
            (0x1018, 4) => {
                let axis = cfg.node_ids.iter().position(|&n| n == self.id);
                SdoData::u32(axis.map_or(0, |a| cfg.serial_numbers[a]))
            }
            (0x1018, _) => return no_sub,
            (0x1400..=0x1403 | 0x1800..=0x1803, _) => {
                let p = if index < 0x1800 {
                    &self.rpdo[usize::from(index - 0x1400)]
                } else {
                    &self.tpdo[usize::from(index - 0x1800)]
                };
                match sub {
                    0 => SdoData::u8(2),
                    1 => SdoData::u32(p.cob_id),
                    2 => SdoData::u8(p.transmission),
                    _ => return no_sub,
                }
            }
            (0x1600..=0x1603 | 0x1A00..=0x1A03, _) => {
                let p = if index < 0x1A00 {
                    &self.rpdo[usize::from(index - 0x1600)]
                } else {
                    &self.tpdo[usize::from(index - 0x1A00)]
                };
                match sub {
                    0 => SdoData::u8(p.count),
                    1..=8 => SdoData::u32(p.entries[usize::from(sub) - 1]),
                    _ => return no_sub,
                }
            }
            (
                0x603F | 0x6040 | 0x6041 | 0x6060 | 0x6061 | 0x6064 | 0x606C | 0x6071 | 0x6072
                | 0x6076 | 0x6077 | 0x6502,
                s,
            ) => {
                if s != 0 {
                    return no_sub;
                }
                match index {
                    0x603F => SdoData::u16(self.error_code),
                    0x6040 => SdoData::u16(self.values.controlword),
                    0x6041 => SdoData::u16(self.statusword()),
                    0x6060 => SdoData::i8(self.mode),
                    0x6061 => SdoData::i8(self.mode),
                    0x6064 => SdoData::i32(self.values.position_actual),
                    0x606C => SdoData::i32(self.values.velocity_actual),
                    0x6071 => SdoData::i16(self.values.target_torque),
                    0x6072 => SdoData::u16(self.max_torque_permille),
                    0x6076 => SdoData::u32(cfg.rated_torque_mnm),
                    0x6077 => SdoData::i16(self.values.torque_actual),
                    _ => SdoData::u32(cfg.supported_modes),
                }
            }
            _ => return Err(AbortCode::NO_OBJECT),
        })
    }

    /// Size of a writable object, or the abort for a write attempt.
    fn writable_size(&self, index: u16, sub: u8, cfg: &EmulatorConfig) -> Result<u8, AbortCode> {
        if !cfg.has(index) {
            return Err(AbortCode::NO_OBJECT);
        }
        Ok(match (index, sub) {
            (0x1016, 1) | (0x1400..=0x1403 | 0x1800..=0x1803, 1) => 4,
            (0x1400..=0x1403 | 0x1800..=0x1803, 2) => 1,
            (0x1600..=0x1603 | 0x1A00..=0x1A03, 0) => 1,
            (0x1600..=0x1603 | 0x1A00..=0x1A03, 1..=8) => 4,
            (0x1017, 0) | (0x6007, 0) | (0x6040, 0) | (0x6071, 0) | (0x6072, 0) => 2,
            (0x6060, 0) => 1,
            (0x1016, 0) | (0x1400..=0x1403 | 0x1800..=0x1803, 0) => {
                return Err(AbortCode::READ_ONLY);
            }
            (0x1008..=0x100A, 0) if cfg.visible_string(index).is_some() => {
                return Err(AbortCode::READ_ONLY);
            }
            (
                0x0002..=0x0007
                | 0x1000
                | 0x1001
                | 0x1018
                | 0x603F
                | 0x6041
                | 0x6061
                | 0x6064
                | 0x606C
                | 0x6076
                | 0x6077
                | 0x6502,
                _,
            ) => {
                // Exists (or its sub does not): read-only either way.
                return Err(if sub == 0 || index == 0x1018 {
                    AbortCode::READ_ONLY
                } else {
                    AbortCode::NO_SUB_INDEX
                });
            }
            (
                0x1016
                | 0x1017
                | 0x1400..=0x1403
                | 0x1600..=0x1603
                | 0x1800..=0x1803
                | 0x1A00..=0x1A03
                | 0x6007
                | 0x6040
                | 0x6060
                | 0x6071
                | 0x6072,
                _,
            ) => {
                return Err(AbortCode::NO_SUB_INDEX);
            }
            _ => return Err(AbortCode::NO_OBJECT),
        })
    }

    fn od_write(
        &mut self,
        index: u16,
        sub: u8,
        data: SdoData,
        cfg: &EmulatorConfig,
        out: &mut Vec<CanFrame>,
    ) -> Result<(), AbortCode> {
        let size = self.writable_size(index, sub, cfg)?;
        if data.size != size {
            return Err(AbortCode::LENGTH_MISMATCH);
        }
        let v = data.as_u32();
        match index {
            0x1016 => {
                self.hb_consumer = v;
                self.last_master_hb = None;
                self.consumer_tripped = false;
            }
            0x1017 => self.hb_producer_ms = v as u16,
            0x6007 => self.abort_option = v as u16 as i16,
            0x6040 => self.controlword(v as u16, out),
            0x6071 => self.values.target_torque = v as u16 as i16,
            0x6072 => self.max_torque_permille = v as u16,
            0x6060 => {
                if v as u8 as i8 != cia402::MODE_CST {
                    return Err(AbortCode::INVALID_VALUE);
                }
                self.mode = cia402::MODE_CST;
            }
            0x1400..=0x1403 | 0x1800..=0x1803 => {
                let p = if index < 0x1800 {
                    &mut self.rpdo[usize::from(index - 0x1400)]
                } else {
                    &mut self.tpdo[usize::from(index - 0x1800)]
                };
                if sub == 1 {
                    let new_valid = v & pdo::COB_ID_INVALID == 0;
                    if p.valid() && new_valid && (v & 0x7FF) != (p.cob_id & 0x7FF) {
                        return Err(AbortCode::INVALID_VALUE);
                    }
                    if v & (1 << 29) != 0 {
                        return Err(AbortCode::INVALID_VALUE); // 29-bit ids unsupported
                    }
                    p.cob_id = v;
                    p.compile();
                } else {
                    if (241..=251).contains(&(v as u8)) {
                        return Err(AbortCode::INVALID_VALUE);
                    }
                    p.transmission = v as u8;
                }
            }
            0x1600..=0x1603 | 0x1A00..=0x1A03 => {
                let (kind, p) = if index < 0x1A00 {
                    (PdoKind::Rpdo, &mut self.rpdo[usize::from(index - 0x1600)])
                } else {
                    (PdoKind::Tpdo, &mut self.tpdo[usize::from(index - 0x1A00)])
                };
                if p.valid() {
                    return Err(AbortCode::UNSUPPORTED_ACCESS);
                }
                if sub == 0 {
                    let n = v as u8;
                    if usize::from(n) > pdo::MAX_ENTRIES {
                        return Err(AbortCode::VALUE_TOO_HIGH);
                    }
                    let mut bits = 0u32;
                    for &e in &p.entries[..usize::from(n)] {
                        let o = MappedObject::from_entry(e);
                        mappable(kind, o, cfg)?;
                        bits += u32::from(o.bits);
                    }
                    if bits > 64 {
                        return Err(AbortCode::PDO_TOO_LONG);
                    }
                    p.count = n;
                    p.compile();
                } else {
                    if p.count != 0 {
                        return Err(AbortCode::UNSUPPORTED_ACCESS);
                    }
                    mappable(kind, MappedObject::from_entry(v), cfg)?;
                    p.entries[usize::from(sub) - 1] = v;
                }
            }
            _ => return Err(AbortCode::NO_OBJECT),
        }
        Ok(())
    }

    fn controlword(&mut self, cw: u16, out: &mut Vec<CanFrame>) {
        self.values.controlword = cw;
        if self.automaton.controlword(cw) {
            // Transition 15: fault reset.
            self.error_code = 0;
            self.error_register = 0;
            self.emcy(out, emcy::ERROR_RESET);
        }
    }

    fn sdo(
        &mut self,
        req: SdoRequest,
        cfg: &EmulatorConfig,
        out: &mut Vec<CanFrame>,
    ) -> Option<SdoResponse> {
        if !matches!(req, SdoRequest::UploadSegment { .. }) {
            // Any new request ends a segmented upload in progress (CiA 301: one transfer
            // per SDO channel at a time).
            self.upload = None;
        }
        Some(match req {
            SdoRequest::Upload { index, sub } if (0x1008..=0x100A).contains(&index) => {
                match (
                    cfg.has(index).then(|| cfg.visible_string(index)).flatten(),
                    sub,
                ) {
                    (None, _) => SdoResponse::Abort {
                        index,
                        sub,
                        code: AbortCode::NO_OBJECT,
                    },
                    (Some(_), 1..) => SdoResponse::Abort {
                        index,
                        sub,
                        code: AbortCode::NO_SUB_INDEX,
                    },
                    (Some(v), 0) if (1..=4).contains(&v.len()) => {
                        let mut bytes = [0u8; 4];
                        bytes[..v.len()].copy_from_slice(v.as_bytes());
                        SdoResponse::Upload {
                            index,
                            sub,
                            data: SdoData {
                                bytes,
                                size: v.len() as u8,
                            },
                        }
                    }
                    (Some(v), 0) => {
                        self.upload = Some((index, 0, false));
                        SdoResponse::UploadSegmented {
                            index,
                            sub,
                            size: cfg.segmented_size_indicated.then_some(v.len() as u32),
                        }
                    }
                }
            }
            SdoRequest::UploadSegment { toggle } => {
                let Some((index, sent, expected)) = self.upload else {
                    return Some(SdoResponse::Abort {
                        index: 0,
                        sub: 0,
                        code: AbortCode::INVALID_COMMAND,
                    });
                };
                if toggle != expected {
                    self.upload = None;
                    return Some(SdoResponse::Abort {
                        index,
                        sub: 0,
                        code: AbortCode::TOGGLE_BIT,
                    });
                }
                let v = cfg.visible_string(index).unwrap_or("").as_bytes();
                let end = (sent + 7).min(v.len());
                let last = end == v.len();
                self.upload = (!last).then_some((index, end, !toggle));
                // The test hook: the second segment carries the first one's toggle.
                let t = if cfg.segment_toggle_error && sent > 0 {
                    !toggle
                } else {
                    toggle
                };
                SdoResponse::segment(t, last, &v[sent..end])
            }
            SdoRequest::Upload { index, sub } => match self.od_read(index, sub, cfg) {
                Ok(data) => SdoResponse::Upload { index, sub, data },
                Err(code) => SdoResponse::Abort { index, sub, code },
            },
            SdoRequest::Download { index, sub, data } => {
                match self.od_write(index, sub, data, cfg, out) {
                    Ok(()) => SdoResponse::DownloadAck { index, sub },
                    Err(code) => SdoResponse::Abort { index, sub, code },
                }
            }
            SdoRequest::DownloadSegmented { index, sub } => SdoResponse::Abort {
                index,
                sub,
                code: AbortCode::INVALID_COMMAND,
            },
            SdoRequest::Abort { .. } => {
                self.upload = None;
                return None;
            }
        })
    }
}

/// Four emulated CiA 402 drives on one bus. See the module documentation: this is an
/// emulator for tests and demonstrations, not a model of a real drive.
#[derive(Debug)]
pub struct Emulator<P: EmulatedPlant> {
    cfg: EmulatorConfig,
    nodes: [Node; AXES],
    plant: P,
    faults: FaultInjection,
    bus_off: bool,
    bus_off_switch: Option<BusOffSwitch>,
    outbox: Vec<CanFrame>,
    stats: EmulatorStats,
}

impl<P: EmulatedPlant> Emulator<P> {
    /// Four drives with the node ids and drive numbers of `cfg`, powered off until
    /// [`Emulator::power_on`] (which [`Emulator::run`] calls).
    pub fn new(cfg: EmulatorConfig, plant: P) -> Self {
        Self {
            nodes: cfg.node_ids.map(|id| Node::new(id, &cfg)),
            cfg,
            plant,
            faults: FaultInjection::default(),
            bus_off: false,
            bus_off_switch: None,
            outbox: Vec::with_capacity(64),
            stats: EmulatorStats::default(),
        }
    }

    /// The fault-injection handle (clone it into other threads).
    pub fn fault_injection(&self) -> FaultInjection {
        self.faults.clone()
    }

    /// Let [`FaultCommand::BusOff`] drive this switch (from [`MemoryBus::bus_off_switch`]).
    pub fn attach_bus_off_switch(&mut self, s: BusOffSwitch) {
        self.bus_off_switch = Some(s);
    }

    /// The plant.
    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// Counters.
    pub fn stats(&self) -> EmulatorStats {
        self.stats
    }

    /// CiA 402 state of the drive of `axis`.
    pub fn drive_state(&self, axis: usize) -> Option<State> {
        self.nodes.get(axis).map(|n| n.automaton.state())
    }

    /// NMT state of the node of `axis` (`None` before boot-up).
    pub fn nmt_state(&self, axis: usize) -> Option<NmtState> {
        self.nodes.get(axis).and_then(|n| n.nmt)
    }

    /// Frames produced since the last call, in order.
    pub fn take_output(&mut self) -> std::vec::Drain<'_, CanFrame> {
        self.outbox.drain(..)
    }

    /// Initialisation done: every connected node sends its boot-up message and enters
    /// pre-operational (CiA 301 §7.3.2.2.1).
    pub fn power_on(&mut self, now: Duration) {
        for n in &mut self.nodes {
            n.automaton.initialised();
            n.nmt = Some(NmtState::PreOperational);
            n.last_hb_sent = Some(now);
            if !n.silent && !self.bus_off {
                self.outbox.push(heartbeat::encode(n.id, NmtState::BootUp));
            }
        }
    }

    fn apply_fault(&mut self, c: FaultCommand) {
        let find = |nodes: &mut [Node; AXES], id: u8| nodes.iter_mut().position(|n| n.id == id);
        match c {
            FaultCommand::Emcy { node, code } => {
                if let Some(i) = find(&mut self.nodes, node) {
                    self.nodes[i].raise_fault(&mut self.outbox, code);
                }
            }
            FaultCommand::Silent { node } => {
                if let Some(i) = find(&mut self.nodes, node) {
                    self.nodes[i].silent = true;
                }
            }
            FaultCommand::Resume { node } => {
                if let Some(i) = find(&mut self.nodes, node) {
                    self.nodes[i].silent = false;
                }
            }
            FaultCommand::BusOff => {
                self.bus_off = true;
                for n in &mut self.nodes {
                    n.abort_connection(&mut Vec::new(), emcy::HEARTBEAT_ERROR);
                }
                if let Some(s) = &self.bus_off_switch {
                    s.set(true);
                }
            }
            FaultCommand::BusOn => {
                self.bus_off = false;
                if let Some(s) = &self.bus_off_switch {
                    s.set(false);
                }
            }
            FaultCommand::Raw(f) => self.outbox.push(f),
        }
    }

    /// Time-driven behaviour: queued fault injections, heartbeat production, heartbeat
    /// consumer timeouts, automatic automaton transitions. Call at least every
    /// millisecond or so; `now` is monotonic time since an arbitrary origin.
    pub fn tick(&mut self, now: Duration) {
        while let Some(c) = self.faults.take() {
            self.apply_fault(c);
        }
        let bus_off = self.bus_off;
        for n in &mut self.nodes {
            let Some(state) = n.nmt else { continue };
            n.automaton.tick();
            let (watched, time_ms) = heartbeat::split_consumer_entry(n.hb_consumer);
            if time_ms != 0
                && watched != 0
                && !n.consumer_tripped
                && let Some(t) = n.last_master_hb
                && now.saturating_sub(t) > Duration::from_millis(u64::from(time_ms))
            {
                n.consumer_tripped = true;
                n.error_register |= 0x10;
                n.abort_connection(&mut self.outbox, emcy::HEARTBEAT_ERROR);
                if n.automaton.state().is_fault() {
                    // raise_fault already sent the EMCY.
                } else {
                    n.emcy(&mut self.outbox, emcy::HEARTBEAT_ERROR);
                }
                if n.nmt == Some(NmtState::Operational) {
                    n.nmt = Some(NmtState::PreOperational);
                }
            }
            if n.hb_producer_ms != 0 && !n.silent && !bus_off {
                let period = Duration::from_millis(u64::from(n.hb_producer_ms));
                if n.last_hb_sent
                    .is_none_or(|t| now.saturating_sub(t) >= period)
                {
                    self.outbox
                        .push(heartbeat::encode(n.id, n.nmt.unwrap_or(state)));
                    n.last_hb_sent = Some(now);
                }
            }
        }
    }

    /// React to one frame from the bus.
    pub fn handle_frame(&mut self, now: Duration, f: &CanFrame) {
        self.stats.frames_rx += 1;
        if self.bus_off {
            return;
        }
        let data = f.payload();
        match f.kind() {
            CobKind::Nmt => {
                if let Ok(req) = nmt::decode(f.id, data) {
                    self.nmt(req.command, req.node, now);
                }
            }
            CobKind::Sync => self.sync(),
            // Any node whose valid RPDO has this COB-ID takes the frame: its own RPDOs of
            // the predefined set, or an id several nodes share (the broadcast torque).
            CobKind::Rpdo { .. } | CobKind::Tpdo { .. } | CobKind::Unknown(_) => {
                for n in self.nodes.iter_mut().filter(|n| !n.silent) {
                    rpdo(n, f, &mut self.outbox);
                }
            }
            CobKind::SdoRequest { node } => {
                let cfg = &self.cfg;
                if let Some(n) = self.nodes.iter_mut().find(|n| n.id == node && !n.silent) {
                    if !matches!(
                        n.nmt,
                        Some(NmtState::PreOperational | NmtState::Operational)
                    ) {
                        return;
                    }
                    let resp = match sdo::decode_request(f.id, data) {
                        Ok((_, req)) => n.sdo(req, cfg, &mut self.outbox),
                        // Undecodable request with a readable header: abort it.
                        Err(_) if data.len() >= 4 => Some(SdoResponse::Abort {
                            index: u16::from_le_bytes([data[1], data[2]]),
                            sub: data[3],
                            code: AbortCode::INVALID_COMMAND,
                        }),
                        Err(_) => None,
                    };
                    if let Some(r) = resp {
                        self.stats.sdo_requests += 1;
                        if matches!(r, SdoResponse::Abort { .. }) {
                            self.stats.sdo_aborts += 1;
                        }
                        self.outbox.push(sdo::encode_response(n.id, &r));
                    }
                }
            }
            CobKind::Heartbeat { node } if heartbeat::decode(f.id, data).is_ok() => {
                for n in self.nodes.iter_mut().filter(|n| !n.silent) {
                    let (watched, _) = heartbeat::split_consumer_entry(n.hb_consumer);
                    if watched == node {
                        n.last_master_hb = Some(now);
                        n.consumer_tripped = false;
                    }
                }
            }
            _ => {}
        }
    }

    fn nmt(&mut self, cmd: NmtCommand, target: u8, now: Duration) {
        for n in self
            .nodes
            .iter_mut()
            .filter(|n| !n.silent && (target == 0 || target == n.id))
        {
            if n.nmt.is_none() {
                continue;
            }
            match cmd {
                NmtCommand::Start => n.nmt = Some(NmtState::Operational),
                NmtCommand::EnterPreOperational => n.nmt = Some(NmtState::PreOperational),
                NmtCommand::Stop => {
                    n.abort_connection(&mut Vec::new(), emcy::HEARTBEAT_ERROR);
                    n.nmt = Some(NmtState::Stopped);
                }
                // CiA 301 §7.3.2.2.1: both resets end in initialisation, then a new
                // boot-up and pre-operational. No EMCY: the master asked for it.
                NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                    if cmd == NmtCommand::ResetNode {
                        let silent = n.silent;
                        *n = Node::new(n.id, &self.cfg);
                        n.silent = silent;
                        n.automaton.initialised();
                    } else {
                        n.reset_communication(&self.cfg);
                    }
                    n.nmt = Some(NmtState::PreOperational);
                    n.last_hb_sent = Some(now);
                    self.outbox.push(heartbeat::encode(n.id, NmtState::BootUp));
                }
            }
        }
    }

    fn sync(&mut self) {
        self.stats.syncs += 1;
        // 1. The period that just ended, under the torques applied during it.
        let rated_nm = f64::from(self.cfg.rated_torque_mnm) / 1000.0;
        let mut torque = [0.0; AXES];
        let (directions, increments, shifts) = (
            self.cfg.direction,
            self.cfg.encoder_increments_per_rev,
            self.cfg.start_offset_increments,
        );
        let sign = |axis: usize| {
            if directions[axis] < 0 { -1.0 } else { 1.0 }
        };
        for (axis, (t, n)) in torque.iter_mut().zip(&self.nodes).enumerate() {
            if n.torque_applied() {
                let lim = i32::from(n.max_torque_permille);
                let p = i32::from(n.values.target_torque).clamp(-lim, lim);
                *t = sign(axis) * f64::from(p) / 1000.0 * rated_nm;
            }
        }
        self.plant.apply_torque_and_step(torque);
        let q = self.plant.joint_positions_rad();
        let qd = self.plant.joint_velocities_rad_s().unwrap_or([0.0; AXES]);
        let to_i32 = |axis: usize, x: f64, shift: i32| {
            let inc = f64::from(increments[axis]) / std::f64::consts::TAU;
            (sign(axis) * x * inc + f64::from(shift))
                .round()
                .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
        };
        for (axis, n) in self.nodes.iter_mut().enumerate() {
            if n.silent || n.nmt != Some(NmtState::Operational) {
                continue;
            }
            // 2. Actuate what the RPDOs delivered since the last SYNC.
            if n.latched_pending {
                n.latched_pending = false;
                let l = n.latched;
                actuate(n, &l, &mut self.outbox);
            }
            // 3. Sample.
            n.values.position_actual = to_i32(axis, q[axis], shifts[axis]);
            n.values.velocity_actual = to_i32(axis, qd[axis], 0);
            n.values.statusword = n.statusword();
            n.values.modes_of_operation_display = n.mode;
            n.values.torque_actual = if n.torque_applied() {
                n.values.target_torque
            } else {
                0
            };
            n.sync_count = n.sync_count.wrapping_add(1);
            for p in &n.tpdo {
                let (Some(m), true) = (p.compiled, p.valid()) else {
                    continue;
                };
                if !(1..=240).contains(&p.transmission)
                    || n.sync_count % u32::from(p.transmission) != 0
                {
                    continue;
                }
                let (d, len) = m.encode(&n.values);
                self.outbox.push(CanFrame::from_parts(p.id(), len, d));
            }
        }
    }

    /// Send everything in the outbox on `bus`; frames that cannot be sent are dropped
    /// and counted (a bus-off or full queue is the fault being emulated).
    fn flush<B: CanBus>(&mut self, bus: &mut B) -> Result<(), BusError> {
        for f in self.outbox.drain(..) {
            if self.bus_off {
                self.stats.frames_dropped += 1;
                continue;
            }
            match bus.send(&f) {
                Ok(()) => self.stats.frames_tx += 1,
                Err(BusError::Disconnected) => return Err(BusError::Disconnected),
                Err(_) => self.stats.frames_dropped += 1,
            }
        }
        Ok(())
    }

    /// Run on `bus` until `stop` is set or the bus is closed: power on, then react to
    /// frames and tick at least every millisecond. Returns the counters. This is the
    /// entry point of the daemon's `emulate` subcommand (with a `SocketCanBus` on vcan).
    pub fn run<B: CanBus>(
        &mut self,
        bus: &mut B,
        stop: &AtomicBool,
    ) -> Result<EmulatorStats, BusError> {
        let t0 = Instant::now();
        self.power_on(Duration::ZERO);
        let step = Duration::from_millis(1);
        while !stop.load(Ordering::Relaxed) {
            match bus.recv(step) {
                Ok(Some(f)) => self.handle_frame(t0.elapsed(), &f),
                Ok(None) => {}
                Err(BusError::Disconnected) => break,
                // Injected bus-off, or a real error frame: the drives carry on.
                Err(_) => std::thread::sleep(step),
            }
            self.tick(t0.elapsed());
            if self.flush(bus).is_err() {
                break;
            }
        }
        Ok(self.stats)
    }
}

fn rpdo(n: &mut Node, f: &CanFrame, out: &mut Vec<CanFrame>) {
    if n.nmt != Some(NmtState::Operational) {
        return;
    }
    let Some(p) = n.rpdo.iter().find(|p| p.valid() && p.id() == f.id).copied() else {
        return;
    };
    let Some(m) = p.compiled else { return };
    let mut v = n.latched;
    match m.decode(f.payload(), &mut v) {
        Ok(_) => {
            if p.transmission <= 240 {
                n.latched = v;
                n.latched_pending = true;
            } else {
                actuate(n, &v, out);
            }
        }
        Err(pdo::PdoError::Length { expected, got }) => {
            let code = if got < expected {
                emcy::PDO_LENGTH_ERROR
            } else {
                emcy::PDO_LENGTH_EXCEEDED
            };
            n.emcy(out, code);
        }
    }
}

fn actuate(n: &mut Node, v: &PdoValues, out: &mut Vec<CanFrame>) {
    let mapped = n
        .rpdo
        .iter()
        .filter(|p| p.valid())
        .filter_map(|p| p.compiled)
        .fold(pdo::SignalSet::EMPTY, |s, m| s.union(m.signals()));
    if mapped.contains(Signal::TargetTorque) {
        n.values.target_torque = v.target_torque;
    }
    if mapped.contains(Signal::Controlword) {
        n.controlword(v.controlword, out);
    }
}

impl fmt::Display for EmulatorStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} frames in, {} out ({} dropped), {} SYNC, {} SDO ({} aborted)",
            self.frames_rx,
            self.frames_tx,
            self.frames_dropped,
            self.syncs,
            self.sdo_requests,
            self.sdo_aborts
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::can::master::tests::DoubleIntegrator;
    use proptest::prelude::*;

    fn emu() -> Emulator<DoubleIntegrator> {
        let cfg = CanBusConfig::dual_v_default();
        let mut e = Emulator::new(EmulatorConfig::from(&cfg), DoubleIntegrator::new(0.001));
        e.power_on(Duration::ZERO);
        e.take_output().for_each(drop);
        e
    }

    fn request(e: &mut Emulator<DoubleIntegrator>, node: u8, req: SdoRequest) -> SdoResponse {
        e.handle_frame(Duration::ZERO, &sdo::encode_request(node, &req));
        let out: Vec<CanFrame> = e.take_output().collect();
        let f = out
            .iter()
            .find(|f| f.id == 0x580 + u16::from(node))
            .unwrap();
        sdo::decode_response(f.id, f.payload()).unwrap().1
    }

    fn write(
        e: &mut Emulator<DoubleIntegrator>,
        index: u16,
        sub: u8,
        data: SdoData,
    ) -> SdoResponse {
        request(e, 1, SdoRequest::Download { index, sub, data })
    }

    fn abort_code(r: SdoResponse) -> Option<u32> {
        match r {
            SdoResponse::Abort { code, .. } => Some(code.0),
            _ => None,
        }
    }

    #[test]
    fn power_on_sends_boot_up() {
        let cfg = CanBusConfig::dual_v_default();
        let mut e = Emulator::new(EmulatorConfig::from(&cfg), DoubleIntegrator::new(0.001));
        assert_eq!(e.nmt_state(0), None);
        e.power_on(Duration::ZERO);
        let out: Vec<CanFrame> = e.take_output().collect();
        assert_eq!(out.len(), 4);
        assert!(out.iter().all(|f| f.payload() == [0x00]));
        assert_eq!(out[2].id, 0x703);
        assert_eq!(e.nmt_state(2), Some(NmtState::PreOperational));
        assert_eq!(e.drive_state(2), Some(State::SwitchOnDisabled));
    }

    #[test]
    fn sdo_server_aborts() {
        let mut e = emu();
        // Object does not exist.
        let r = request(
            &mut e,
            1,
            SdoRequest::Upload {
                index: 0x2000,
                sub: 0,
            },
        );
        assert_eq!(abort_code(r), Some(0x0602_0000));
        // Sub-index does not exist.
        let r = request(
            &mut e,
            1,
            SdoRequest::Upload {
                index: 0x6041,
                sub: 1,
            },
        );
        assert_eq!(abort_code(r), Some(0x0609_0011));
        // Read-only.
        assert_eq!(
            abort_code(write(&mut e, 0x6041, 0, SdoData::u16(0))),
            Some(0x0601_0002)
        );
        // Wrong length.
        assert_eq!(
            abort_code(write(&mut e, 0x6040, 0, SdoData::u32(6))),
            Some(0x0607_0010)
        );
        // Mode other than CST.
        assert_eq!(
            abort_code(write(&mut e, 0x6060, 0, SdoData::i8(8))),
            Some(0x0609_0030)
        );
        // Mapping a valid PDO: unsupported access; after disabling, an unmappable object.
        assert_eq!(
            abort_code(write(&mut e, 0x1A00, 0, SdoData::u8(0))),
            Some(0x0601_0000)
        );
        assert_eq!(
            write(&mut e, 0x1800, 1, SdoData::u32(0xC000_0181)),
            SdoResponse::DownloadAck {
                index: 0x1800,
                sub: 1
            }
        );
        assert_eq!(
            abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x6041_0010))),
            Some(0x0601_0000),
            "count must be 0 first"
        );
        assert_eq!(abort_code(write(&mut e, 0x1A00, 0, SdoData::u8(0))), None);
        assert_eq!(
            abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x6076_0020))),
            Some(0x0604_0041)
        );
        assert_eq!(
            abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x6040_0010))),
            Some(0x0604_0041),
            "RPDO object in a TPDO"
        );
        assert_eq!(
            abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x6041_0020))),
            Some(0x0604_0041),
            "wrong length"
        );
        // Segmented transfers are not emulated.
        let r = request(
            &mut e,
            1,
            SdoRequest::DownloadSegmented {
                index: 0x1008,
                sub: 0,
            },
        );
        assert_eq!(abort_code(r), Some(0x0504_0001));
        // Read back what the master checks.
        let r = request(
            &mut e,
            1,
            SdoRequest::Upload {
                index: 0x6076,
                sub: 0,
            },
        );
        assert!(matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() == 127_000));
        let r = request(
            &mut e,
            1,
            SdoRequest::Upload {
                index: 0x6502,
                sub: 0,
            },
        );
        assert!(
            matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() & cia402::SUPPORTED_MODE_CST != 0)
        );
    }

    #[test]
    fn no_sdo_in_stopped() {
        let mut e = emu();
        e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Stop, 1));
        e.handle_frame(
            Duration::ZERO,
            &sdo::encode_request(
                1,
                &SdoRequest::Upload {
                    index: 0x1000,
                    sub: 0,
                },
            ),
        );
        assert_eq!(e.take_output().count(), 0);
        assert_eq!(e.nmt_state(0), Some(NmtState::Stopped));
        e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::ResetNode, 0));
        let out: Vec<CanFrame> = e.take_output().collect();
        assert_eq!(out.len(), 4, "four boot-up messages");
        assert_eq!(e.nmt_state(3), Some(NmtState::PreOperational));
    }

    /// Node 1 to operation enabled in CST by SDO, with the master's heartbeat watched.
    fn enable_node1(e: &mut Emulator<DoubleIntegrator>) {
        e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
        assert_eq!(abort_code(write(e, 0x6060, 0, SdoData::i8(10))), None);
        assert_eq!(
            abort_code(write(e, 0x1016, 1, SdoData::u32(0x007F_0064))),
            None
        );
        e.handle_frame(
            Duration::ZERO,
            &heartbeat::encode(0x7F, NmtState::Operational),
        );
        for cw in [0x06, 0x07, 0x0F] {
            assert_eq!(abort_code(write(e, 0x6040, 0, SdoData::u16(cw))), None);
        }
        assert_eq!(e.drive_state(0), Some(State::OperationEnabled));
    }

    #[test]
    fn cst_operation_enabled_sets_bit_12() {
        let mut e = emu();
        enable_node1(&mut e);
        let r = request(
            &mut e,
            1,
            SdoRequest::Upload {
                index: 0x6041,
                sub: 0,
            },
        );
        assert!(
            matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() == 0x1237),
            "{r:?}"
        );
        // Not in operation enabled: no bit 12.
        write(&mut e, 0x6040, 0, SdoData::u16(0x06));
        let r = request(
            &mut e,
            1,
            SdoRequest::Upload {
                index: 0x6041,
                sub: 0,
            },
        );
        assert!(
            matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() & 0x1000 == 0 && data.as_u32() & 0x6F == 0x21),
            "{r:?}"
        );
    }

    #[test]
    fn nmt_resets_boot_up_again_without_emcy() {
        for cmd in [NmtCommand::ResetNode, NmtCommand::ResetCommunication] {
            let mut e = emu();
            enable_node1(&mut e);
            e.take_output().for_each(drop);
            e.handle_frame(Duration::from_millis(1), &nmt::encode(cmd, 1));
            let out: Vec<CanFrame> = e.take_output().collect();
            assert_eq!(
                out,
                vec![heartbeat::encode(1, NmtState::BootUp)],
                "{cmd:?}: only the boot-up"
            );
            assert_eq!(e.nmt_state(0), Some(NmtState::PreOperational));
            assert_eq!(e.drive_state(0), Some(State::SwitchOnDisabled), "{cmd:?}");
            // The consumer was reset too: long silence of the master, no EMCY 0x8130.
            e.tick(Duration::from_secs(5));
            assert!(
                e.take_output().all(|f| f.id != 0x081),
                "{cmd:?}: no heartbeat-loss EMCY"
            );
        }
    }

    #[test]
    fn heartbeat_producer_default_is_configurable() {
        let cfg = CanBusConfig::dual_v_default();
        let mut ecfg = EmulatorConfig::from(&cfg);
        ecfg.heartbeat_producer_default_ms = 50;
        let mut e = Emulator::new(ecfg, DoubleIntegrator::new(0.001));
        e.power_on(Duration::ZERO);
        e.take_output().for_each(drop);
        let r = request(
            &mut e,
            2,
            SdoRequest::Upload {
                index: 0x1017,
                sub: 0,
            },
        );
        assert!(matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() == 50));
        e.tick(Duration::from_millis(60));
        let out: Vec<CanFrame> = e.take_output().collect();
        assert!(out.contains(&heartbeat::encode(3, NmtState::PreOperational)));
    }

    #[test]
    fn start_offsets_shift_position_actual() {
        let cfg = CanBusConfig::dual_v_default();
        let mut ecfg = EmulatorConfig::from(&cfg);
        ecfg.start_offset_increments = [1000, 0, 0, -7];
        let mut e = Emulator::new(ecfg, DoubleIntegrator::new(0.001));
        e.power_on(Duration::ZERO);
        e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
        e.handle_frame(Duration::ZERO, &crate::can::frame::sync_frame());
        e.take_output().for_each(drop);
        let pos = |e: &mut Emulator<DoubleIntegrator>, node| match request(
            e,
            node,
            SdoRequest::Upload {
                index: 0x6064,
                sub: 0,
            },
        ) {
            SdoResponse::Upload { data, .. } => data.as_i32(),
            other => panic!("{other:?}"),
        };
        assert_eq!(pos(&mut e, 1), 1000);
        assert_eq!(pos(&mut e, 2), 0);
        assert_eq!(pos(&mut e, 4), -7);
    }

    #[test]
    fn short_rpdo_is_not_processed_and_reported() {
        let mut e = emu();
        e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
        // Default RPDO1 maps the controlword (2 bytes); send 1.
        e.handle_frame(Duration::ZERO, &CanFrame::new(0x201, &[0x06]).unwrap());
        let out: Vec<CanFrame> = e.take_output().collect();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].id, 0x081);
        assert_eq!(&out[0].payload()[..2], &[0x10, 0x82]);
        // With transmission type 1 a correct one is latched and actuated at SYNC.
        assert_eq!(abort_code(write(&mut e, 0x1400, 2, SdoData::u8(1))), None);
        e.handle_frame(
            Duration::ZERO,
            &CanFrame::new(0x201, &[0x06, 0x00]).unwrap(),
        );
        assert_eq!(e.drive_state(0), Some(State::SwitchOnDisabled));
        e.handle_frame(Duration::ZERO, &crate::can::frame::sync_frame());
        assert_eq!(e.drive_state(0), Some(State::ReadyToSwitchOn));
        assert_eq!(e.stats().syncs, 1);
        assert_eq!(e.plant().steps, 1);
    }

    #[test]
    fn dummy_mapping_and_broadcast_rpdo() {
        let mut e = emu();
        // 0x0002..0x0007 answer their length in bits.
        for (index, bits) in [(0x0002u16, 8u32), (0x0003, 16), (0x0004, 32), (0x0007, 32)] {
            let r = request(&mut e, 1, SdoRequest::Upload { index, sub: 0 });
            assert!(
                matches!(r, SdoResponse::Upload { data, .. } if data.as_u32() == bits),
                "{index:04X}: {r:?}"
            );
        }
        assert_eq!(
            abort_code(write(&mut e, 0x0003, 0, SdoData::u32(16))),
            Some(0x0601_0002)
        );
        // Map RPDO1 of every node on the shared id 0x200: own torque, dummies elsewhere.
        for node in 1..=4u8 {
            let axis = usize::from(node) - 1;
            let mut w = Vec::new();
            pdo::configuration_writes_with_cob_id(
                PdoKind::Rpdo,
                1,
                0x200,
                pdo::broadcast_torque_mapping(axis, AXES).as_ref(),
                &mut w,
            );
            for s in w {
                let r = request(
                    &mut e,
                    node,
                    SdoRequest::Download {
                        index: s.index,
                        sub: s.sub,
                        data: s.data,
                    },
                );
                assert_eq!(abort_code(r), None, "node {node}: {s:?}");
            }
        }
        // Dummies are refused in TPDOs.
        assert_eq!(
            abort_code(write(&mut e, 0x1800, 1, SdoData::u32(0xC000_0181))),
            None
        );
        assert_eq!(abort_code(write(&mut e, 0x1A00, 0, SdoData::u8(0))), None);
        assert_eq!(
            abort_code(write(&mut e, 0x1A00, 1, SdoData::u32(0x0003_0010))),
            Some(0x0604_0041)
        );
        e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
        e.take_output().for_each(drop);
        let (d, n) = pdo::pack_torques(&[11i16, -22, 33, -44]);
        e.handle_frame(Duration::ZERO, &CanFrame::from_parts(0x200, n, d));
        e.handle_frame(Duration::ZERO, &crate::can::frame::sync_frame());
        assert_eq!(
            e.nodes.map(|n| n.values.target_torque),
            [11, -22, 33, -44],
            "each drive its own torque"
        );
        assert_eq!(
            e.take_output().filter(|f| f.id >> 7 == 1).count(),
            0,
            "no EMCY"
        );
    }

    #[test]
    fn fault_commands_parse() {
        assert_eq!(
            FaultCommand::parse("emcy 2 0x2310"),
            Ok(FaultCommand::Emcy {
                node: 2,
                code: 0x2310
            })
        );
        assert_eq!(
            FaultCommand::parse("  silent 3 "),
            Ok(FaultCommand::Silent { node: 3 })
        );
        assert_eq!(
            FaultCommand::parse("resume 0x03"),
            Ok(FaultCommand::Resume { node: 3 })
        );
        assert_eq!(FaultCommand::parse("bus-off"), Ok(FaultCommand::BusOff));
        assert_eq!(FaultCommand::parse("bus-on"), Ok(FaultCommand::BusOn));
        assert_eq!(
            FaultCommand::parse("raw 181 3702"),
            Ok(FaultCommand::Raw(
                CanFrame::new(0x181, &[0x37, 0x02]).unwrap()
            ))
        );
        assert_eq!(
            FaultCommand::parse("raw 80"),
            Ok(FaultCommand::Raw(CanFrame::new(0x80, &[]).unwrap()))
        );
        assert!(FaultCommand::parse("emcy 0 1").is_err());
        assert!(FaultCommand::parse("emcy 2 0x12345").is_err());
        assert!(FaultCommand::parse("silent").is_err());
        assert!(FaultCommand::parse("silent 2 3").is_err());
        assert!(FaultCommand::parse("raw 800 00").is_err());
        assert!(FaultCommand::parse("raw 181 123").is_err());
        assert!(FaultCommand::parse("explode").is_err());
        assert!(FaultCommand::parse("").is_err());
    }

    proptest! {
        #[test]
        fn handle_any_frames(frames in proptest::collection::vec((0u16..0x800, proptest::collection::vec(any::<u8>(), 0..=8)), 0..64)) {
            let mut e = emu();
            e.handle_frame(Duration::ZERO, &nmt::encode(NmtCommand::Start, 0));
            for (i, (id, data)) in frames.iter().enumerate() {
                let f = CanFrame::new(*id, data).unwrap();
                e.handle_frame(Duration::from_millis(i as u64), &f);
                e.tick(Duration::from_millis(i as u64));
                e.take_output().for_each(drop);
            }
        }

        #[test]
        fn parse_any_line(s in "\\PC{0,40}") {
            let _ = FaultCommand::parse(&s);
        }
    }
}
