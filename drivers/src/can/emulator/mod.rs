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
//! - The CiA 402 automaton ([`DriveAutomaton`](crate::can::cia402::DriveAutomaton)), mode 10 (CST) only: target torque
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
//!
//! | file | what |
//! |---|---|
//! | `mod.rs` | [`Emulator`]: the four nodes on one bus, NMT, SYNC, the run loop |
//! | `node` | one drive: automaton, heartbeat, EMCY, object dictionary, RPDOs |
//! | `sdo_server` | the SDO server of a node |
//! | `pdo_params` | a node's PDO communication and mapping parameters |
//! | `faults` | [`FaultCommand`], [`FaultInjection`] |
//! | `config` | [`EmulatorConfig`] |
//!
//! Behind the `emulator` cargo feature of `dualv-drivers`: a robot-PC build of the
//! service need not carry it.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::AXES;
use crate::can::protocol::cia402::State;
use crate::can::protocol::emcy;
use crate::can::protocol::frame::{CanFrame, CobKind};
use crate::can::protocol::heartbeat::{self, NmtState};
use crate::can::protocol::nmt::{self, NmtCommand};
use crate::can::protocol::sdo::{self, AbortCode, SdoResponse};
#[cfg(doc)]
use crate::can::transport::bus::MemoryBus;
use crate::can::transport::bus::{BusError, BusOffSwitch, CanBus};

mod config;
mod faults;
mod node;
mod pdo_params;
mod sdo_server;
#[cfg(test)]
mod tests;

pub use config::{EMULATOR_VENDOR_ID, EmulatorConfig};
pub use faults::{FaultCommand, FaultInjection};
use node::{Node, actuate, rpdo};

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
