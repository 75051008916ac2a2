//! One emulated CiA 402 drive: its NMT state, the drive automaton (CiA 402-2 §7.3), the
//! heartbeat producer and consumer (CiA 301 §7.2.8.3.2), EMCY (§7.2.7), the object
//! dictionary the SDO server reads and writes, and the RPDOs it takes at SYNC.

use std::time::Duration;

use super::config::EmulatorConfig;
use super::pdo_params::{PdoParams, mappable};
use crate::can::protocol::cia402::{self, AbortConnectionAction, DriveAutomaton, State};
use crate::can::protocol::emcy;
use crate::can::protocol::frame::CanFrame;
use crate::can::protocol::heartbeat::NmtState;
use crate::can::protocol::pdo::{self, MappedObject, PdoKind, PdoValues, Signal};
use crate::can::protocol::sdo::{AbortCode, SdoData};

#[derive(Debug, Clone, Copy)]
pub(super) struct Node {
    pub(super) id: u8,
    /// `None` before the boot-up message (initialising).
    pub(super) nmt: Option<NmtState>,
    pub(super) automaton: DriveAutomaton,
    pub(super) silent: bool,
    pub(super) error_code: u16,
    pub(super) error_register: u8,
    pub(super) mode: i8,
    pub(super) hb_producer_ms: u16,
    pub(super) hb_consumer: u32,
    pub(super) abort_option: i16,
    pub(super) max_torque_permille: u16,
    pub(super) rpdo: [PdoParams; 4],
    pub(super) tpdo: [PdoParams; 4],
    /// Values received by RPDO, waiting for the next SYNC.
    pub(super) latched: PdoValues,
    pub(super) latched_pending: bool,
    /// Process values now (controlword and target torque as actuated).
    pub(super) values: PdoValues,
    pub(super) last_hb_sent: Option<Duration>,
    pub(super) last_master_hb: Option<Duration>,
    pub(super) consumer_tripped: bool,
    pub(super) sync_count: u32,
    /// Segmented upload in progress: (index, bytes already sent, next toggle).
    pub(super) upload: Option<(u16, usize, bool)>,
}

impl Node {
    pub(super) fn new(id: u8, cfg: &EmulatorConfig) -> Self {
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
    pub(super) fn reset_communication(&mut self, cfg: &EmulatorConfig) {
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
    pub(super) fn statusword(&self) -> u16 {
        let mut extra = cia402::statusword::REMOTE;
        if self.mode == cia402::MODE_CST && self.automaton.state() == State::OperationEnabled {
            extra |= cia402::statusword::FOLLOWS_COMMAND;
        }
        self.automaton.statusword(extra)
    }

    pub(super) fn torque_applied(&self) -> bool {
        self.nmt == Some(NmtState::Operational)
            && self.automaton.state() == State::OperationEnabled
            && self.mode == cia402::MODE_CST
    }

    pub(super) fn emcy(&self, out: &mut Vec<CanFrame>, code: u16) {
        if matches!(
            self.nmt,
            Some(NmtState::PreOperational | NmtState::Operational)
        ) && !self.silent
        {
            out.push(emcy::encode(self.id, code, self.error_register, [0; 5]));
        }
    }

    pub(super) fn raise_fault(&mut self, out: &mut Vec<CanFrame>, code: u16) {
        self.automaton.fault();
        self.error_code = code;
        self.error_register |= 0x01 | if code >> 8 == 0x81 { 0x10 } else { 0 };
        self.emcy(out, code);
    }

    pub(super) fn abort_connection(&mut self, out: &mut Vec<CanFrame>, code: u16) {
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

    pub(super) fn od_read(
        &self,
        index: u16,
        sub: u8,
        cfg: &EmulatorConfig,
    ) -> Result<SdoData, AbortCode> {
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
    pub(super) fn writable_size(
        &self,
        index: u16,
        sub: u8,
        cfg: &EmulatorConfig,
    ) -> Result<u8, AbortCode> {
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

    pub(super) fn od_write(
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

    pub(super) fn controlword(&mut self, cw: u16, out: &mut Vec<CanFrame>) {
        self.values.controlword = cw;
        if self.automaton.controlword(cw) {
            // Transition 15: fault reset.
            self.error_code = 0;
            self.error_register = 0;
            self.emcy(out, emcy::ERROR_RESET);
        }
    }
}

pub(super) fn rpdo(n: &mut Node, f: &CanFrame, out: &mut Vec<CanFrame>) {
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

pub(super) fn actuate(n: &mut Node, v: &PdoValues, out: &mut Vec<CanFrame>) {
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
