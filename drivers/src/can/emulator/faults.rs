//! Fault injection: the [`FaultCommand`]s (an EMCY, a silent node, bus-off, a raw
//! frame), their text form for a control file or socket (`dualvd emulate --control`),
//! the cloneable [`FaultInjection`] handle, and how the emulator applies them.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};

use super::node::Node;
use super::{EmulatedPlant, Emulator};
use crate::AXES;
use crate::can::protocol::emcy;
use crate::can::protocol::frame::CanFrame;
#[cfg(doc)]
use crate::can::transport::bus::BusOffSwitch;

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
    pub(super) fn take(&self) -> Option<FaultCommand> {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop_front()
    }
}

impl<P: EmulatedPlant> Emulator<P> {
    /// Apply one queued command (from [`Emulator::tick`]).
    pub(super) fn apply_fault(&mut self, c: FaultCommand) {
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
}
