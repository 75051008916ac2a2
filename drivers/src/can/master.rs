//! The CANopen master for the four CiA 402 drives: [`CanMaster`] implements
//! [`crate::Drive`] over any [`CanBus`].
//!
//! One control period is (CiA 301 §7.2.5 synchronous PDOs, CiA 402 CST mode):
//! 1. [`Drive::read`]: frames still queued from before are drained (TPDOs among them are
//!    *late* and discarded, EMCY and heartbeats are processed); SYNC is sent; the
//!    synchronous TPDOs of all four nodes are collected until all have arrived or
//!    `sync_timeout` elapses; statusword and position are decoded.
//! 2. [`Drive::write`]: one RPDO per node with controlword *enable operation* and the
//!    target torque (0x6071, per mille of 0x6076). The drives actuate it at the next SYNC.
//!
//! Faults are latched: a statusword with the fault bit, a non-zero EMCY, a node whose
//! heartbeat reports a state other than operational, a statusword that left *operation
//! enabled*, TPDOs missing for `pdo_timeout_cycles` cycles, or a fatal bus error. When a
//! fault is latched the master at once sends zero torque with controlword *disable
//! voltage* and a SYNC to every drive, then reports the fault from every `read`/`write`
//! until [`Drive::fault_reset`].
//!
//! `read` and `write` allocate nothing: the PDO layout is compiled into fixed arrays at
//! construction, frames are `Copy`, errors are `Copy`, counters are plain integers
//! (published to a lock-free [`SharedBusCounters`] for the supervisor). `enable`,
//! `disable` and `fault_reset` block (SDO round trips, bring-up cycles) and may allocate.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use super::bus::{BusError, CanBus};
use super::calibration::JointMap;
use super::cia402::{self, EnableFailure, Sequencer, SequencerLimits, State, Step, Target};
use super::config::{CanBusConfig, ConfigError, PdoLayout};
use super::emcy::{self, Emcy};
use super::frame::{CanFrame, CobKind, rpdo_cob_id, sync_frame};
use super::heartbeat::{self, NmtState};
use super::nmt::{self, NmtCommand};
use super::pdo::{self, PdoKind, PdoValues, SdoWrite, Signal};
use super::sdo::{self, AbortCode, SdoData, SdoRequest, SdoResponse};
use crate::drive::BringUpStep;
use crate::{AXES, Drive, DriveError, DriveStatus, JointFeedback, Transition};

/// Codes the master reports in [`DriveError::DriveFault`] when the drive itself gave
/// none. They lie in the CiA 301 "device specific" range 0xFF00..; the drive's own EMCY
/// codes are passed through unchanged.
pub mod fault_codes {
    /// The statusword left *operation enabled* without the fault bit (e.g. safe torque
    /// off, a local disable, an undecodable statusword).
    pub const LOST_OPERATION_ENABLED: u16 = 0xFF7E;
    /// The node's heartbeat reports a state other than operational (boot-up, stopped,
    /// pre-operational): it reset or was stopped by someone else.
    pub const NMT_NOT_OPERATIONAL: u16 = 0xFF7F;
    /// Statusword fault bit without an EMCY: CiA 301 "generic error".
    pub const GENERIC: u16 = super::emcy::GENERIC_ERROR;
}

/// Frames drained before SYNC per cycle at most (bounds the work under a flood).
const MAX_DRAIN: usize = 64;
/// Bring-up listens this long for boot-up messages and heartbeats before it probes the
/// silent nodes by SDO.
const PROBE_AFTER: Duration = Duration::from_millis(100);
/// Frames handled while collecting TPDOs per cycle at most.
const MAX_FRAMES_PER_CYCLE: usize = 256;

macro_rules! counters {
    ($($(#[$doc:meta])* $name:ident),* $(,)?) => {
        /// Counts of the frames the master saw, by kind, and of the cycles it ran.
        /// Frames counted as malformed, unexpected, late or foreign were not acted on.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
        pub struct BusCounters {
            $($(#[$doc])* pub $name: u64,)*
            /// Cycles in which a node's TPDOs were incomplete, per axis.
            pub tpdo_missed: [u64; AXES],
        }

        /// The counters, shared lock-free with the supervisor thread: the control thread
        /// publishes after every cycle (relaxed atomic stores), the supervisor takes a
        /// [`SharedBusCounters::snapshot`].
        #[derive(Debug, Clone, Default)]
        pub struct SharedBusCounters(Arc<SharedInner>);

        #[derive(Debug, Default)]
        struct SharedInner {
            $($name: AtomicU64,)*
            tpdo_missed: [AtomicU64; AXES],
        }

        impl SharedBusCounters {
            fn publish(&self, c: &BusCounters) {
                $(self.0.$name.store(c.$name, Ordering::Relaxed);)*
                for (a, v) in self.0.tpdo_missed.iter().zip(c.tpdo_missed) {
                    a.store(v, Ordering::Relaxed);
                }
            }

            /// The last published values (fields may be from adjacent cycles).
            pub fn snapshot(&self) -> BusCounters {
                let mut c = BusCounters {
                    $($name: self.0.$name.load(Ordering::Relaxed),)*
                    tpdo_missed: [0; AXES],
                };
                for (v, a) in c.tpdo_missed.iter_mut().zip(&self.0.tpdo_missed) {
                    *v = a.load(Ordering::Relaxed);
                }
                c
            }
        }
    };
}

counters! {
    /// `read` calls that sent a SYNC.
    cycles,
    /// TPDOs decoded and used.
    tpdo_received,
    /// TPDOs that arrived before this cycle's SYNC (late from an earlier cycle): dropped.
    tpdo_late,
    /// A second copy of a TPDO in the same cycle: dropped.
    tpdo_duplicate,
    /// TPDOs whose length does not match the mapping: dropped.
    tpdo_malformed,
    /// EMCY messages from the configured nodes.
    emcy_received,
    /// EMCY frames that failed to decode.
    emcy_malformed,
    /// Heartbeats and boot-up messages from the configured nodes.
    heartbeat_received,
    /// Heartbeat frames that failed to decode.
    heartbeat_malformed,
    /// SDO responses nobody was waiting for (stale, or wrong object).
    sdo_unexpected,
    /// SDO responses that failed to decode.
    sdo_malformed,
    /// Frames of other nodes, other services or disabled PDOs.
    foreign,
    /// Non-fatal error frames (lost arbitration, protocol errors, warnings).
    error_frames,
    /// Commanded torques clamped to the torque limit or the i16 range.
    torque_saturated,
    /// Non-finite commanded torques (sent as zero).
    torque_non_finite,
    /// Heartbeats the master sent.
    master_heartbeats,
}

/// What the master last knew about one node, for the supervisor and reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeDiagnostics {
    /// CANopen node id.
    pub node_id: u8,
    /// Last statusword received.
    pub statusword: u16,
    /// Its decoded state.
    pub state: Option<State>,
    /// Last NMT state from a heartbeat, if any was seen.
    pub nmt: Option<NmtState>,
    /// Last non-zero EMCY.
    pub last_emcy: Option<Emcy>,
    /// Consecutive cycles with incomplete TPDOs.
    pub missed_cycles: u32,
    /// Last position actual (increments).
    pub position_increments: i32,
}

#[derive(Debug, Clone, Copy, Default)]
struct NodeRt {
    node_id: u8,
    values: PdoValues,
    /// TPDO numbers received this cycle (bit 0 = TPDO1).
    received: u8,
    /// A valid frame from this node was seen since the last reset.
    heard: bool,
    /// At least one TPDO was decoded since the last reset.
    ever_received: bool,
    missed: u32,
    nmt: Option<NmtState>,
    /// A heartbeat arrived since the last evaluation.
    heartbeat_event: bool,
    /// A non-zero EMCY arrived since the last evaluation.
    emcy_event: Option<u16>,
    last_emcy: Option<Emcy>,
}

/// Where the master stands with the drives. `dualvd run` goes Down → Enabled (blocking
/// `enable`) → Down; `dualvd serve` goes Down → Ready (`bring_up`, before the loop) and
/// then, inside the loop, Ready ⇄ Stepping → Enabled, Enabled → Ready (`request_disable`),
/// and from a fault Stepping (fault reset) → Ready.
#[derive(Debug, Clone, Copy)]
enum Phase {
    /// Not brought up, or stopped (`disable`: NMT stop): `read`/`write` → `NotEnabled`.
    Down,
    /// NMT operational, controlword *shutdown* (ready to switch on), target torque 0
    /// whatever `write` is given; TPDOs read every cycle.
    Ready,
    /// A non-blocking controlword sequence toward `target`, one step per `read`, the
    /// controlwords sent by `write` (torque 0), bounded by `enable_timeout_cycles`.
    Stepping {
        target: Target,
        seqs: [Sequencer; AXES],
        cws: [u16; AXES],
        periods: u32,
    },
    /// Operation enabled: torque commands applied.
    Enabled,
}

/// How strictly a cycle's statuswords and events are judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Judge {
    /// Operation enabled expected: any other state is a fault.
    Enabled,
    /// Torque off (ready, or on the way to operation enabled): the fault states, EMCY,
    /// NMT and silence are faults; the other states are accepted.
    TorqueOff,
    /// A fault reset in progress: the fault is what is being cleared and the nodes were
    /// just restarted, so only the sequence's own bound judges.
    Resetting,
}

/// Why an SDO transfer failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SdoFailure {
    Abort(AbortCode),
    Bus(BusError),
}

/// The CiA 402 master over a [`CanBus`]. See the module documentation.
#[derive(Debug)]
pub struct CanMaster<B: CanBus> {
    bus: B,
    cfg: CanBusConfig,
    layout: PdoLayout,
    tpdo_mask: u8,
    /// TPDO number bit carrying the statusword.
    statusword_bit: u8,
    velocity_mapped: bool,
    /// Counts → joint angle and joint torque → drive torque, per axis.
    joints: JointMap,
    permille_per_nm: f64,
    nodes: [NodeRt; AXES],
    counters: BusCounters,
    shared: SharedBusCounters,
    status: DriveStatus,
    phase: Phase,
    configured: bool,
    last_master_heartbeat: Option<Instant>,
}

impl<B: CanBus> CanMaster<B> {
    /// A master for the drives of `cfg` on `bus`. Validates the configuration; touches
    /// the bus only in [`Drive::enable`].
    pub fn new(bus: B, cfg: CanBusConfig) -> Result<Self, ConfigError> {
        let layout = cfg.validate()?;
        let tpdo_mask = layout.tpdo_mask();
        let statusword_bit = layout
            .tpdos
            .iter()
            .position(|m| m.is_some_and(|m| m.signals().contains(Signal::Statusword)))
            .map_or(0, |i| 1u8 << i);
        let velocity_mapped = layout.tpdo_signals().contains(Signal::VelocityActual);
        let mut nodes = [NodeRt::default(); AXES];
        for (n, &id) in nodes.iter_mut().zip(&cfg.node_ids) {
            n.node_id = id;
        }
        Ok(Self {
            bus,
            joints: JointMap::new(&cfg),
            // per mille = τ / (rated_mNm / 1000) · 1000 = τ · 10⁶ / rated_mNm.
            permille_per_nm: 1.0e6 / f64::from(cfg.rated_torque_mnm),
            cfg,
            layout,
            tpdo_mask,
            statusword_bit,
            velocity_mapped,
            nodes,
            counters: BusCounters::default(),
            shared: SharedBusCounters::default(),
            status: DriveStatus::Disabled,
            phase: Phase::Down,
            configured: false,
            last_master_heartbeat: None,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &CanBusConfig {
        &self.cfg
    }

    /// The compiled PDO layout.
    pub fn layout(&self) -> &PdoLayout {
        &self.layout
    }

    /// Counters as of now (control thread).
    pub fn counters(&self) -> BusCounters {
        self.counters
    }

    /// A handle through which another thread reads the counters.
    pub fn shared_counters(&self) -> SharedBusCounters {
        self.shared.clone()
    }

    /// What the master knows about the node of `axis` (0-based), `None` out of range.
    pub fn diagnostics(&self, axis: usize) -> Option<NodeDiagnostics> {
        let n = self.nodes.get(axis)?;
        Some(NodeDiagnostics {
            node_id: n.node_id,
            statusword: n.values.statusword,
            state: State::from_statusword(n.values.statusword),
            nmt: n.nmt,
            last_emcy: n.last_emcy,
            missed_cycles: n.missed,
            position_increments: n.values.position_actual,
        })
    }

    /// The bus.
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The bus, mutably (tests and tools; not while the loop runs).
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// Give the bus back.
    pub fn into_bus(self) -> B {
        self.bus
    }

    /// Torque (N·m) → target torque (per mille of rated), clamped to the torque limit
    /// and the i16 range; non-finite → 0. Returns the value and whether it was clamped.
    pub fn torque_to_permille(&self, torque_nm: f64) -> (i16, bool) {
        if !torque_nm.is_finite() {
            return (0, true);
        }
        let lim = self.cfg.torque_limit_nm;
        let t = torque_nm.clamp(-lim, lim);
        let p = (t * self.permille_per_nm).round();
        let q = p.clamp(f64::from(i16::MIN), f64::from(i16::MAX));
        (q as i16, t != torque_nm || q != p)
    }

    fn axis_of(&self, node: u8) -> Option<usize> {
        self.nodes.iter().position(|n| n.node_id == node)
    }

    fn publish(&self) {
        self.shared.publish(&self.counters);
    }

    // ------------------------------------------------------------------ frame dispatch

    /// Handle one received frame. TPDOs are used only when `accept_tpdo` (after this
    /// cycle's SYNC); SDO responses from a configured node are returned to the caller.
    fn dispatch(&mut self, f: &CanFrame, accept_tpdo: bool) -> Option<(usize, SdoResponse)> {
        let data = f.payload();
        match f.kind() {
            CobKind::Tpdo { pdo, node } => {
                let (Some(axis), Some(Some(m))) = (
                    self.axis_of(node),
                    self.layout.tpdos.get(usize::from(pdo) - 1),
                ) else {
                    self.counters.foreign += 1;
                    return None;
                };
                let bit = 1u8 << (pdo - 1);
                let n = &mut self.nodes[axis];
                n.heard = true;
                if !accept_tpdo {
                    self.counters.tpdo_late += 1;
                } else if n.received & bit != 0 {
                    self.counters.tpdo_duplicate += 1;
                } else if m.decode(data, &mut n.values).is_ok() {
                    n.received |= bit;
                    n.ever_received = true;
                    self.counters.tpdo_received += 1;
                } else {
                    self.counters.tpdo_malformed += 1;
                }
            }
            CobKind::Emcy { node } => match (self.axis_of(node), emcy::decode(f.id, data)) {
                (Some(axis), Ok(e)) => {
                    self.counters.emcy_received += 1;
                    let n = &mut self.nodes[axis];
                    n.heard = true;
                    if !e.is_error_reset() {
                        n.last_emcy = Some(e);
                        n.emcy_event = Some(e.code);
                    }
                }
                (Some(_), Err(_)) => self.counters.emcy_malformed += 1,
                (None, _) => self.counters.foreign += 1,
            },
            CobKind::Heartbeat { node } => {
                match (self.axis_of(node), heartbeat::decode(f.id, data)) {
                    (Some(axis), Ok(hb)) => {
                        self.counters.heartbeat_received += 1;
                        let n = &mut self.nodes[axis];
                        n.heard = true;
                        n.nmt = Some(hb.state);
                        n.heartbeat_event = true;
                    }
                    (Some(_), Err(_)) => self.counters.heartbeat_malformed += 1,
                    (None, _) => self.counters.foreign += 1,
                }
            }
            CobKind::SdoResponse { node } => {
                match (self.axis_of(node), sdo::decode_response(f.id, data)) {
                    (Some(axis), Ok((_, r))) => {
                        self.nodes[axis].heard = true;
                        return Some((axis, r));
                    }
                    (Some(_), Err(_)) => self.counters.sdo_malformed += 1,
                    (None, _) => self.counters.foreign += 1,
                }
            }
            _ => self.counters.foreign += 1,
        }
        None
    }

    /// Receive with the fatal/non-fatal split of error frames applied.
    fn recv_one(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        match self.bus.recv(timeout) {
            Err(e) if !e.is_fatal() => {
                self.counters.error_frames += 1;
                Ok(None)
            }
            other => other,
        }
    }

    /// Handle everything already queued, up to `max` frames.
    fn drain(&mut self, max: usize) -> Result<(), BusError> {
        for _ in 0..max {
            match self.bus.recv(Duration::ZERO) {
                Ok(Some(f)) => {
                    if self.dispatch(&f, false).is_some() {
                        self.counters.sdo_unexpected += 1;
                    }
                }
                Ok(None) => break,
                Err(e) if e.is_fatal() => return Err(e),
                Err(_) => self.counters.error_frames += 1,
            }
        }
        Ok(())
    }

    fn maybe_send_master_heartbeat(&mut self, now: Instant) -> Result<(), BusError> {
        if self.cfg.master_heartbeat_ms == 0 {
            return Ok(());
        }
        let period = Duration::from_millis(u64::from(self.cfg.master_heartbeat_ms));
        let due = self
            .last_master_heartbeat
            .is_none_or(|t| now.saturating_duration_since(t) >= period);
        if due {
            self.bus.send(&heartbeat::encode(
                self.cfg.master_node_id,
                NmtState::Operational,
            ))?;
            self.last_master_heartbeat = Some(now);
            self.counters.master_heartbeats += 1;
        }
        Ok(())
    }

    /// Drain, SYNC, collect this cycle's TPDOs (bounded by `sync_timeout`).
    fn cycle_io(&mut self) -> Result<(), BusError> {
        self.drain(MAX_DRAIN)?;
        for n in &mut self.nodes {
            n.received = 0;
        }
        self.bus.send(&sync_frame())?;
        let start = Instant::now();
        let deadline = start + self.cfg.sync_timeout;
        self.maybe_send_master_heartbeat(start)?;
        let mask = self.tpdo_mask;
        for _ in 0..MAX_FRAMES_PER_CYCLE {
            if self.nodes.iter().all(|n| n.received & mask == mask) {
                break;
            }
            // Past the deadline the wait is zero: frames already queued (the thread was
            // preempted while they arrived) are still taken, then the cycle ends.
            let now = Instant::now();
            match self.recv_one(deadline.saturating_duration_since(now))? {
                Some(f) => {
                    let sdo = self.dispatch(&f, true);
                    self.counters.sdo_unexpected += u64::from(sdo.is_some());
                }
                None if now >= deadline => break,
                None => {}
            }
        }
        Ok(())
    }

    /// Judge the cycle: the first drive fault, else the first silent node.
    #[cfg(test)]
    fn evaluate(&mut self) -> Option<DriveError> {
        self.evaluate_as(Judge::Enabled)
    }

    fn evaluate_as(&mut self, judge: Judge) -> Option<DriveError> {
        if judge == Judge::Resetting {
            for n in &mut self.nodes {
                n.emcy_event = None;
                n.heartbeat_event = false;
                n.missed = 0;
            }
            return None;
        }
        let mask = self.tpdo_mask;
        let mut fault = None;
        let mut silent = None;
        for (axis, n) in self.nodes.iter_mut().enumerate() {
            if n.received & mask == mask {
                n.missed = 0;
            } else {
                n.missed = n.missed.saturating_add(1);
                self.counters.tpdo_missed[axis] += 1;
            }
            if let Some(code) = n.emcy_event.take() {
                fault.get_or_insert(DriveError::DriveFault { axis, code });
            }
            if std::mem::take(&mut n.heartbeat_event) && n.nmt != Some(NmtState::Operational) {
                fault.get_or_insert(DriveError::DriveFault {
                    axis,
                    code: fault_codes::NMT_NOT_OPERATIONAL,
                });
            }
            if n.received & self.statusword_bit != 0 {
                match State::from_statusword(n.values.statusword) {
                    Some(State::OperationEnabled) => {}
                    Some(s) if s.is_fault() => {
                        let code = n.last_emcy.map_or(fault_codes::GENERIC, |e| e.code);
                        fault.get_or_insert(DriveError::DriveFault { axis, code });
                    }
                    _ if judge == Judge::TorqueOff => {}
                    _ => {
                        fault.get_or_insert(DriveError::DriveFault {
                            axis,
                            code: fault_codes::LOST_OPERATION_ENABLED,
                        });
                    }
                }
            }
            if n.missed >= self.cfg.pdo_timeout_cycles {
                silent.get_or_insert(DriveError::NoResponse {
                    axis,
                    missed_cycles: n.missed,
                });
            }
        }
        fault.or(silent)
    }

    fn send_rpdos(&mut self, axis: usize, controlword: u16, torque: i16) -> Result<(), BusError> {
        let n = &mut self.nodes[axis];
        n.values.controlword = controlword;
        n.values.target_torque = torque;
        let values = n.values;
        let node = n.node_id;
        for (i, m) in self.layout.rpdos.iter().enumerate() {
            let (Some(m), Some(id)) = (m, rpdo_cob_id(i as u8 + 1, node)) else {
                continue;
            };
            let (d, len) = m.encode(&values);
            self.bus.send(&CanFrame::from_parts(id, len, d))?;
        }
        Ok(())
    }

    /// Zero torque, disable voltage, SYNC so that the drives actuate it. Best effort.
    fn zero_torque_all(&mut self) -> Result<(), BusError> {
        let mut first = Ok(());
        for axis in 0..AXES {
            if let Err(e) = self.send_rpdos(axis, cia402::controlword::DISABLE_VOLTAGE, 0) {
                first = first.and(Err(e));
            }
        }
        if let Err(e) = self.bus.send(&sync_frame()) {
            first = first.and(Err(e));
        }
        first
    }

    fn latch(&mut self, e: DriveError) -> DriveError {
        self.status = DriveStatus::Fault(e);
        self.phase = Phase::Down;
        let _ = self.zero_torque_all();
        self.publish();
        e
    }

    // ------------------------------------------------------------------ SDO client

    /// One expedited SDO transfer to the node of `axis`, bounded by `sdo_timeout`.
    fn sdo(&mut self, axis: usize, req: SdoRequest) -> Result<Option<SdoData>, SdoFailure> {
        let node = self.nodes[axis].node_id;
        let (index, sub) = match req {
            SdoRequest::Download { index, sub, .. }
            | SdoRequest::DownloadSegmented { index, sub }
            | SdoRequest::Upload { index, sub }
            | SdoRequest::Abort { index, sub, .. } => (index, sub),
        };
        self.bus
            .send(&sdo::encode_request(node, &req))
            .map_err(SdoFailure::Bus)?;
        let deadline = Instant::now() + self.cfg.sdo_timeout;
        loop {
            let now = Instant::now();
            let wait = deadline.saturating_duration_since(now);
            let Some(f) = self.recv_one(wait).map_err(SdoFailure::Bus)? else {
                if now >= deadline {
                    break;
                }
                continue;
            };
            let Some((from, r)) = self.dispatch(&f, false) else {
                continue;
            };
            if from != axis || r.object() != (index, sub) {
                self.counters.sdo_unexpected += 1;
                continue;
            }
            match (req, r) {
                (_, SdoResponse::Abort { code, .. }) => return Err(SdoFailure::Abort(code)),
                (SdoRequest::Download { .. }, SdoResponse::DownloadAck { .. }) => return Ok(None),
                (SdoRequest::Upload { .. }, SdoResponse::Upload { data, .. }) => {
                    return Ok(Some(data));
                }
                (SdoRequest::Upload { .. }, SdoResponse::UploadSegmented { .. }) => {
                    let code = AbortCode::LENGTH_TOO_HIGH;
                    let _ = self.bus.send(&sdo::encode_request(
                        node,
                        &SdoRequest::Abort { index, sub, code },
                    ));
                    return Err(SdoFailure::Abort(code));
                }
                _ => self.counters.sdo_unexpected += 1,
            }
        }
        let code = AbortCode::TIMEOUT;
        let _ = self.bus.send(&sdo::encode_request(
            node,
            &SdoRequest::Abort { index, sub, code },
        ));
        Err(SdoFailure::Abort(code))
    }

    fn sdo_write(&mut self, axis: usize, w: SdoWrite, step: BringUpStep) -> Result<(), DriveError> {
        self.sdo(
            axis,
            SdoRequest::Download {
                index: w.index,
                sub: w.sub,
                data: w.data,
            },
        )
        .map(|_| ())
        .map_err(|e| bring_up_error(axis, step, e))
    }

    fn sdo_read(
        &mut self,
        axis: usize,
        index: u16,
        sub: u8,
        step: BringUpStep,
    ) -> Result<SdoData, DriveError> {
        match self.sdo(axis, SdoRequest::Upload { index, sub }) {
            Ok(Some(d)) => Ok(d),
            Ok(None) => Err(DriveError::BringUp {
                axis,
                step,
                code: AbortCode::GENERAL.0,
            }),
            Err(e) => Err(bring_up_error(axis, step, e)),
        }
    }

    // ------------------------------------------------------------------ bring-up

    fn reset_runtime(&mut self) {
        for n in &mut self.nodes {
            let id = n.node_id;
            *n = NodeRt {
                node_id: id,
                ..NodeRt::default()
            };
        }
        self.last_master_heartbeat = None;
    }

    /// Wait until every node has been heard (boot-up, heartbeat or an answer to an SDO
    /// read of 0x1000 device type), at most `boot_timeout`. Nodes not heard within the
    /// first [`PROBE_AFTER`] are probed by that read, re-sent every `sdo_timeout` (a drive
    /// that booted long ago with its heartbeat off sends nothing by itself). Outstanding
    /// probes are waited for, so that their answers do not reach the configuration.
    fn wait_for_nodes(&mut self) -> Result<(), DriveError> {
        let start = Instant::now();
        let deadline = start + self.cfg.boot_timeout;
        let probe_from = start + PROBE_AFTER.min(self.cfg.boot_timeout / 2);
        let mut probed: [Option<Instant>; AXES] = [None; AXES];
        loop {
            let now = Instant::now();
            if self.nodes.iter().all(|n| n.heard) {
                // Let the answers to probes still in flight arrive (bounded).
                let last = probed.iter().flatten().max().copied();
                if let Some(t) = last {
                    let until = t + self.cfg.sdo_timeout;
                    while let Some(wait) = until.checked_duration_since(Instant::now()) {
                        if probed.iter().all(Option::is_none) || wait.is_zero() {
                            break;
                        }
                        if let Some(f) = self.recv_one(wait).map_err(bus_error)?
                            && let Some((axis, r)) = self.dispatch(&f, false)
                        {
                            if r.object() == (0x1000, 0) && probed[axis].is_some() {
                                probed[axis] = None;
                            } else {
                                self.counters.sdo_unexpected += 1;
                            }
                        }
                    }
                }
                return Ok(());
            }
            if now >= deadline {
                let axis = self.nodes.iter().position(|n| !n.heard).unwrap_or(0);
                return Err(DriveError::BringUp {
                    axis,
                    step: BringUpStep::BootUp,
                    code: AbortCode::TIMEOUT.0,
                });
            }
            for (n, probe) in self.nodes.iter().zip(probed.iter_mut()) {
                if now < probe_from {
                    break;
                }
                let stale =
                    probe.is_none_or(|t| now.saturating_duration_since(t) >= self.cfg.sdo_timeout);
                if !n.heard && stale {
                    let f = sdo::encode_request(
                        n.node_id,
                        &SdoRequest::Upload {
                            index: 0x1000,
                            sub: 0,
                        },
                    );
                    self.bus.send(&f).map_err(bus_error)?;
                    *probe = Some(now);
                }
            }
            let wait = (deadline - now).min(Duration::from_millis(10));
            if let Some(f) = self.recv_one(wait).map_err(bus_error)?
                && let Some((axis, r)) = self.dispatch(&f, false)
            {
                if r.object() == (0x1000, 0) && probed[axis].is_some() {
                    probed[axis] = None;
                } else {
                    self.counters.sdo_unexpected += 1;
                }
            }
        }
    }

    /// The SDO configuration of one node, in the order of the CiA 301 notes.
    fn configure_node(&mut self, axis: usize) -> Result<(), DriveError> {
        let node = self.nodes[axis].node_id;
        let mut writes = Vec::with_capacity(16);
        for kind in [PdoKind::Rpdo, PdoKind::Tpdo] {
            for pdo in 1..=4u8 {
                let list = match kind {
                    PdoKind::Rpdo => &self.layout.rpdos,
                    PdoKind::Tpdo => &self.layout.tpdos,
                };
                let m = list[usize::from(pdo) - 1];
                writes.clear();
                pdo::configuration_writes(kind, pdo, node, m.as_ref(), &mut writes);
                for &w in &writes {
                    match self.sdo_write(axis, w, BringUpStep::PdoMapping) {
                        // A drive with fewer PDOs has nothing to switch off.
                        Err(DriveError::BringUp { code, .. })
                            if m.is_none() && code == AbortCode::NO_OBJECT.0 => {}
                        other => other?,
                    }
                }
            }
        }
        use BringUpStep as S;
        let hb_consumer = heartbeat::consumer_entry(
            if self.cfg.heartbeat_consumer_ms == 0 {
                0
            } else {
                self.cfg.master_node_id
            },
            self.cfg.heartbeat_consumer_ms,
        );
        let w = |index, sub, data| SdoWrite { index, sub, data };
        self.sdo_write(
            axis,
            w(0x6060, 0, SdoData::i8(cia402::MODE_CST)),
            S::ModeOfOperation,
        )?;
        self.sdo_write(
            axis,
            w(0x1017, 0, SdoData::u16(self.cfg.heartbeat_producer_ms)),
            S::SdoConfiguration,
        )?;
        self.sdo_write(
            axis,
            w(0x1016, 1, SdoData::u32(hb_consumer)),
            S::SdoConfiguration,
        )?;
        self.sdo_write(
            axis,
            w(0x6007, 0, SdoData::i16(self.cfg.abort_connection_option)),
            S::SdoConfiguration,
        )?;
        let rated = self.sdo_read(axis, 0x6076, 0, S::RatedTorque)?.as_u32();
        if rated != self.cfg.rated_torque_mnm {
            return Err(DriveError::BringUp {
                axis,
                step: S::RatedTorque,
                code: rated,
            });
        }
        let mode = self.sdo_read(axis, 0x6061, 0, S::ModeOfOperation)?.as_i32();
        if mode != i32::from(cia402::MODE_CST) {
            return Err(DriveError::BringUp {
                axis,
                step: S::ModeOfOperation,
                code: mode as u32,
            });
        }
        Ok(())
    }

    /// The error code a faulted drive reports in 0x603F, else its last EMCY, else generic.
    fn fault_code_of(&mut self, axis: usize) -> u16 {
        match self.sdo(
            axis,
            SdoRequest::Upload {
                index: 0x603F,
                sub: 0,
            },
        ) {
            Ok(Some(d)) if d.as_u32() != 0 => d.as_u32() as u16,
            _ => self.nodes[axis]
                .last_emcy
                .map_or(fault_codes::GENERIC, |e| e.code),
        }
    }

    /// Controlword sequence to `target` over the PDOs, one bring-up cycle per
    /// `bringup_period`, bounded by `enable_timeout` (blocking: before the loop only).
    fn run_enable_sequence(&mut self, target: Target) -> Result<(), DriveError> {
        let per_state =
            self.cfg.enable_timeout.as_nanos() / self.cfg.bringup_period.as_nanos().max(1);
        let limits = SequencerLimits {
            max_steps_per_state: u32::try_from(per_state).unwrap_or(u32::MAX),
            allow_fault_reset: false,
            ..SequencerLimits::default()
        };
        let mut seqs = [Sequencer::new(target, limits); AXES];
        let mut cws = [cia402::controlword::DISABLE_VOLTAGE; AXES];
        let deadline = Instant::now() + self.cfg.enable_timeout;
        loop {
            self.cycle_io().map_err(bus_error)?;
            let mut all_done = true;
            for axis in 0..AXES {
                if self.nodes[axis].received & self.statusword_bit == 0 {
                    all_done = false;
                    continue;
                }
                match seqs[axis].step(self.nodes[axis].values.statusword) {
                    Step::Send(cw) => {
                        cws[axis] = cw;
                        all_done = false;
                    }
                    Step::Done(cw) => cws[axis] = cw,
                    Step::Failed(EnableFailure::Fault { .. }) => {
                        let code = self.fault_code_of(axis);
                        return Err(DriveError::DriveFault { axis, code });
                    }
                    Step::Failed(EnableFailure::Timeout { statusword, .. }) => {
                        return Err(DriveError::BringUp {
                            axis,
                            step: BringUpStep::StateMachine,
                            code: u32::from(statusword),
                        });
                    }
                }
            }
            for (axis, &cw) in cws.iter().enumerate() {
                self.send_rpdos(axis, cw, 0).map_err(bus_error)?;
            }
            if all_done {
                return Ok(());
            }
            if Instant::now() >= deadline {
                let axis = (0..AXES)
                    .find(|&a| {
                        self.nodes[a].received & self.statusword_bit == 0
                            || !matches!(
                                (
                                    target,
                                    State::from_statusword(self.nodes[a].values.statusword)
                                ),
                                (Target::OperationEnabled, Some(State::OperationEnabled))
                                    | (Target::ReadyToSwitchOn, Some(State::ReadyToSwitchOn))
                            )
                    })
                    .unwrap_or(0);
                let n = &self.nodes[axis];
                return Err(if n.ever_received {
                    DriveError::BringUp {
                        axis,
                        step: BringUpStep::StateMachine,
                        code: u32::from(n.values.statusword),
                    }
                } else {
                    DriveError::BringUp {
                        axis,
                        step: BringUpStep::NmtStart,
                        code: 0,
                    }
                });
            }
            std::thread::sleep(self.cfg.bringup_period);
        }
    }

    fn send_nmt(&mut self, cmd: NmtCommand, node: u8) -> Result<(), DriveError> {
        self.bus.send(&nmt::encode(cmd, node)).map_err(bus_error)
    }

    /// Bring-up without the enable sequence: the nodes configured and NMT operational.
    fn bring_up_inner(&mut self) -> Result<(), DriveError> {
        self.reset_runtime();
        self.drain(usize::MAX).map_err(bus_error)?;
        self.reset_runtime();
        self.wait_for_nodes()?;
        for axis in 0..AXES {
            self.send_nmt(NmtCommand::EnterPreOperational, self.nodes[axis].node_id)?;
        }
        for axis in 0..AXES {
            self.configure_node(axis)?;
        }
        self.configured = true;
        for axis in 0..AXES {
            self.send_nmt(NmtCommand::Start, self.nodes[axis].node_id)?;
        }
        Ok(())
    }

    fn settle_nodes(&mut self) {
        for n in &mut self.nodes {
            n.missed = 0;
            n.emcy_event = None;
            n.heartbeat_event = false;
        }
    }

    /// The fault a failed sequencer step stands for (no SDO: real-time safe).
    fn sequence_failure(&self, axis: usize, failure: EnableFailure) -> DriveError {
        match failure {
            EnableFailure::Fault { .. } => DriveError::DriveFault {
                axis,
                code: self.nodes[axis]
                    .last_emcy
                    .map_or(fault_codes::GENERIC, |e| e.code),
            },
            EnableFailure::Timeout { statusword, .. } => DriveError::BringUp {
                axis,
                step: BringUpStep::StateMachine,
                code: u32::from(statusword),
            },
        }
    }

    /// One step of a non-blocking sequence with this cycle's statuswords (from `read`).
    fn step_sequence(&mut self) -> Result<(), DriveError> {
        let Phase::Stepping {
            target,
            mut seqs,
            mut cws,
            periods,
        } = self.phase
        else {
            return Ok(());
        };
        let mut done = [false; AXES];
        for axis in 0..AXES {
            if self.nodes[axis].received & self.statusword_bit == 0 {
                continue;
            }
            match seqs[axis].step(self.nodes[axis].values.statusword) {
                Step::Send(cw) => cws[axis] = cw,
                Step::Done(cw) => {
                    cws[axis] = cw;
                    done[axis] = true;
                }
                Step::Failed(f) => return Err(self.sequence_failure(axis, f)),
            }
        }
        let all_done = done.iter().all(|&d| d);
        let periods = periods.saturating_add(1);
        if all_done {
            self.settle_nodes();
            self.phase = match target {
                Target::OperationEnabled => Phase::Enabled,
                _ => Phase::Ready,
            };
            self.status = if matches!(self.phase, Phase::Enabled) {
                DriveStatus::Enabled
            } else {
                DriveStatus::Disabled
            };
            return Ok(());
        }
        if periods > self.cfg.enable_timeout_cycles {
            let axis = done.iter().position(|&d| !d).unwrap_or(0);
            let n = &self.nodes[axis];
            return Err(if n.ever_received {
                DriveError::BringUp {
                    axis,
                    step: BringUpStep::StateMachine,
                    code: u32::from(n.values.statusword),
                }
            } else {
                DriveError::NoResponse {
                    axis,
                    missed_cycles: periods,
                }
            });
        }
        self.phase = Phase::Stepping {
            target,
            seqs,
            cws,
            periods,
        };
        Ok(())
    }

    fn enable_inner(&mut self) -> Result<(), DriveError> {
        if matches!(self.phase, Phase::Down) {
            self.bring_up_inner()?;
        }
        self.run_enable_sequence(Target::OperationEnabled)?;
        self.settle_nodes();
        Ok(())
    }

    fn fault_reset_inner(&mut self) -> Result<(), DriveError> {
        self.drain(usize::MAX).map_err(bus_error)?;
        for axis in 0..AXES {
            self.send_nmt(NmtCommand::EnterPreOperational, self.nodes[axis].node_id)?;
        }
        let limits = SequencerLimits {
            max_steps_per_state: 20,
            allow_fault_reset: true,
            max_fault_resets: 3,
            fault_reset_hold_steps: 2,
        };
        for axis in 0..AXES {
            let mut seq = Sequencer::new(Target::SwitchOnDisabled, limits);
            let deadline = Instant::now() + self.cfg.enable_timeout;
            loop {
                let sw = self
                    .sdo_read(axis, 0x6041, 0, BringUpStep::StateMachine)?
                    .as_u32() as u16;
                self.nodes[axis].values.statusword = sw;
                let cw = match seq.step(sw) {
                    Step::Done(_) => break,
                    Step::Send(cw) => cw,
                    Step::Failed(EnableFailure::Fault { .. }) => {
                        let code = self.fault_code_of(axis);
                        return Err(DriveError::DriveFault { axis, code });
                    }
                    Step::Failed(EnableFailure::Timeout { statusword, .. }) => {
                        return Err(DriveError::BringUp {
                            axis,
                            step: BringUpStep::StateMachine,
                            code: u32::from(statusword),
                        });
                    }
                };
                self.sdo_write(
                    axis,
                    SdoWrite {
                        index: 0x6040,
                        sub: 0,
                        data: SdoData::u16(cw),
                    },
                    BringUpStep::StateMachine,
                )?;
                if Instant::now() >= deadline {
                    return Err(DriveError::BringUp {
                        axis,
                        step: BringUpStep::StateMachine,
                        code: u32::from(sw),
                    });
                }
                std::thread::sleep(self.cfg.bringup_period);
            }
            let n = &mut self.nodes[axis];
            n.emcy_event = None;
            n.last_emcy = None;
            n.missed = 0;
        }
        Ok(())
    }
}

fn bus_error(e: BusError) -> DriveError {
    DriveError::Bus { code: e.code() }
}

fn bring_up_error(axis: usize, step: BringUpStep, e: SdoFailure) -> DriveError {
    match e {
        SdoFailure::Abort(code) => DriveError::BringUp {
            axis,
            step,
            code: code.0,
        },
        SdoFailure::Bus(b) => bus_error(b),
    }
}

impl<B: CanBus + Send> Drive for CanMaster<B> {
    /// Bring-up: wait for every node (boot-up, heartbeat or SDO answer); NMT
    /// pre-operational; SDO configuration (PDO mappings in CiA 301 order, transmission
    /// type 1, 0x6060 = 10 CST, 0x1017, 0x1016, 0x6007; read back 0x6076 and 0x6061 and
    /// check them); NMT start; controlwords 0x06 → 0x07 → 0x0F until every statusword
    /// says operation enabled. Faults are not reset here: a drive in fault gives
    /// `DriveFault` (call [`Drive::fault_reset`]). On failure the drives are disabled.
    fn enable(&mut self) -> Result<(), DriveError> {
        if let DriveStatus::Fault(e) = self.status {
            return Err(e);
        }
        if matches!(self.phase, Phase::Enabled) {
            return Ok(());
        }
        match self.enable_inner() {
            Ok(()) => {
                self.phase = Phase::Enabled;
                self.status = DriveStatus::Enabled;
                self.publish();
                Ok(())
            }
            Err(e) => {
                let _ = self.disable();
                if matches!(e, DriveError::DriveFault { .. } | DriveError::Bus { .. }) {
                    self.status = DriveStatus::Fault(e);
                }
                self.publish();
                Err(e)
            }
        }
    }

    /// Zero torque with controlword 0x0000 (disable voltage) and a SYNC, twice (so one
    /// lost frame does not leave a drive enabled), then NMT stop to all nodes. Does not
    /// wait for answers; safe in any state and repeatedly. A latched fault stays latched.
    fn disable(&mut self) -> Result<(), DriveError> {
        let mut first = Ok(());
        if self.configured {
            for _ in 0..2 {
                if let Err(e) = self.zero_torque_all() {
                    first = first.and(Err(bus_error(e)));
                }
            }
        }
        if let Err(e) = self.send_nmt(NmtCommand::Stop, 0) {
            first = first.and(Err(e));
        }
        self.phase = Phase::Down;
        if !matches!(self.status, DriveStatus::Fault(_)) {
            self.status = DriveStatus::Disabled;
        }
        self.publish();
        first
    }

    fn read(&mut self) -> Result<JointFeedback, DriveError> {
        if let DriveStatus::Fault(e) = self.status {
            return Err(e);
        }
        let judge = match self.phase {
            Phase::Down => return Err(DriveError::NotEnabled),
            Phase::Enabled => Judge::Enabled,
            Phase::Ready => Judge::TorqueOff,
            Phase::Stepping {
                target: Target::OperationEnabled,
                ..
            } => Judge::TorqueOff,
            Phase::Stepping { .. } => Judge::Resetting,
        };
        self.counters.cycles += 1;
        if let Err(e) = self.cycle_io() {
            return Err(self.latch(bus_error(e)));
        }
        if let Some(e) = self.evaluate_as(judge) {
            return Err(self.latch(e));
        }
        if let Err(e) = self.step_sequence() {
            return Err(self.latch(e));
        }
        let mut fb = JointFeedback {
            position_rad: [0.0; AXES],
            velocity_rad_s: None,
        };
        let mut vel = [0.0; AXES];
        for (axis, n) in self.nodes.iter().enumerate() {
            fb.position_rad[axis] = self.joints.position_rad(axis, n.values.position_actual);
            vel[axis] = self.joints.velocity_rad_s(axis, n.values.velocity_actual);
        }
        if self.velocity_mapped {
            fb.velocity_rad_s = Some(vel);
        }
        self.publish();
        Ok(fb)
    }

    fn write(&mut self, torque_nm: &[f64; AXES]) -> Result<(), DriveError> {
        if let DriveStatus::Fault(e) = self.status {
            return Err(e);
        }
        // Torque off outside operation enabled, whatever was asked.
        let cws = match self.phase {
            Phase::Down => return Err(DriveError::NotEnabled),
            Phase::Ready => Some([cia402::controlword::SHUTDOWN; AXES]),
            Phase::Stepping { cws, .. } => Some(cws),
            Phase::Enabled => None,
        };
        if let Some(cws) = cws {
            for (axis, &cw) in cws.iter().enumerate() {
                if let Err(e) = self.send_rpdos(axis, cw, 0) {
                    return Err(self.latch(bus_error(e)));
                }
            }
            return Ok(());
        }
        for (axis, &t) in torque_nm.iter().enumerate() {
            if !t.is_finite() {
                self.counters.torque_non_finite += 1;
            }
            // A reversed axis (joint_direction −1) is commanded with the sign flipped.
            let (p, clamped) = self.torque_to_permille(self.joints.drive_torque_nm(axis, t));
            if clamped {
                self.counters.torque_saturated += 1;
            }
            if let Err(e) = self.send_rpdos(axis, cia402::controlword::ENABLE_OPERATION, p) {
                return Err(self.latch(bus_error(e)));
            }
        }
        Ok(())
    }

    fn status(&self) -> DriveStatus {
        self.status
    }

    /// The blocking part of `dualvd serve`'s start (before the loop): every node heard,
    /// configured by SDO, NMT operational, then controlword shutdown until every
    /// statusword says *ready to switch on* (torque off; never operation enabled).
    fn bring_up(&mut self) -> Result<(), DriveError> {
        if let DriveStatus::Fault(e) = self.status {
            return Err(e);
        }
        if !matches!(self.phase, Phase::Down) {
            return Ok(());
        }
        let r = self
            .bring_up_inner()
            .and_then(|()| self.run_enable_sequence(Target::ReadyToSwitchOn));
        match r {
            Ok(()) => {
                self.settle_nodes();
                self.phase = Phase::Ready;
                self.status = DriveStatus::Disabled;
            }
            Err(e) => {
                let _ = self.disable();
                if matches!(e, DriveError::DriveFault { .. } | DriveError::Bus { .. }) {
                    self.status = DriveStatus::Fault(e);
                }
            }
        }
        self.publish();
        r
    }

    /// Start the controlwords switch on → enable operation over the PDOs, one step per
    /// `read` (no SDO, no wait). Needs [`Drive::bring_up`] first.
    fn request_enable(&mut self) -> Result<(), DriveError> {
        if let DriveStatus::Fault(e) = self.status {
            return Err(e);
        }
        match self.phase {
            Phase::Enabled
            | Phase::Stepping {
                target: Target::OperationEnabled,
                ..
            } => Ok(()),
            Phase::Ready => {
                let limits = SequencerLimits {
                    max_steps_per_state: self.cfg.enable_timeout_cycles,
                    allow_fault_reset: false,
                    ..SequencerLimits::default()
                };
                self.phase = Phase::Stepping {
                    target: Target::OperationEnabled,
                    seqs: [Sequencer::new(Target::OperationEnabled, limits); AXES],
                    cws: [cia402::controlword::SHUTDOWN; AXES],
                    periods: 0,
                };
                Ok(())
            }
            Phase::Down | Phase::Stepping { .. } => Err(DriveError::NotEnabled),
        }
    }

    fn poll_transition(&mut self) -> Result<Transition, DriveError> {
        match (self.status, self.phase) {
            (DriveStatus::Fault(e), _) => Err(e),
            (_, Phase::Stepping { .. }) => Ok(Transition::Pending),
            _ => Ok(Transition::Done),
        }
    }

    /// Zero torque with controlword shutdown now (the drives leave operation enabled at
    /// the next SYNC), then Ready: TPDOs still read, NMT still operational. No wait.
    fn request_disable(&mut self) -> Result<(), DriveError> {
        if matches!(self.status, DriveStatus::Fault(_)) || matches!(self.phase, Phase::Down) {
            return self.disable();
        }
        self.phase = Phase::Ready;
        self.status = DriveStatus::Disabled;
        let mut first = Ok(());
        for axis in 0..AXES {
            if let Err(e) = self.send_rpdos(axis, cia402::controlword::SHUTDOWN, 0) {
                first = first.and(Err(bus_error(e)));
            }
        }
        self.publish();
        first
    }

    /// The non-blocking fault reset of `dualvd serve`: NMT start to all nodes (a fault
    /// stopped them), then over the PDOs the rising edge of controlword bit 7 (bounded
    /// number of edges) and shutdown, until every drive is *ready to switch on*; bounded
    /// by `enable_timeout_cycles`. Ends Ready, never enabled. A node that lost its
    /// configuration (reset, power cycle) does not come back this way: restart the
    /// service (bring-up).
    fn request_fault_reset(&mut self) -> Result<(), DriveError> {
        if !self.configured {
            return Err(DriveError::NotEnabled);
        }
        self.status = DriveStatus::Disabled;
        for n in &mut self.nodes {
            n.emcy_event = None;
            n.last_emcy = None;
            n.heartbeat_event = false;
            n.missed = 0;
        }
        let limits = SequencerLimits {
            max_steps_per_state: self.cfg.enable_timeout_cycles,
            allow_fault_reset: true,
            max_fault_resets: 3,
            fault_reset_hold_steps: 2,
        };
        self.phase = Phase::Stepping {
            target: Target::ReadyToSwitchOn,
            seqs: [Sequencer::new(Target::ReadyToSwitchOn, limits); AXES],
            cws: [cia402::controlword::DISABLE_VOLTAGE; AXES],
            periods: 0,
        };
        let r = self.send_nmt(NmtCommand::Start, 0);
        if let Err(e) = r {
            self.latch(e);
        }
        self.publish();
        r
    }

    /// NMT pre-operational, then per node by SDO: read 0x6041, fault reset by a rising
    /// edge of controlword bit 7 (bounded number of edges), end in switch on disabled.
    /// Clears the latched fault; the drives end disabled and `enable` must follow.
    fn fault_reset(&mut self) -> Result<(), DriveError> {
        self.phase = Phase::Down;
        let r = self.fault_reset_inner();
        match r {
            Ok(()) => {
                self.status = DriveStatus::Disabled;
            }
            Err(e) => self.status = DriveStatus::Fault(e),
        }
        self.publish();
        r
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::can::bus::MemoryBus;
    use proptest::prelude::*;

    fn master() -> CanMaster<MemoryBus> {
        CanMaster::new(MemoryBus::pair().0, CanBusConfig::dual_v_default()).unwrap()
    }

    #[test]
    fn torque_conversion() {
        let m = master();
        // Rated 127 N·m: 12.7 N·m is 100 ‰.
        assert_eq!(m.torque_to_permille(12.7), (100, false));
        assert_eq!(m.torque_to_permille(-0.127), (-1, false));
        assert_eq!(
            m.torque_to_permille(0.06),
            (0, false),
            "below half a per mille"
        );
        // Limit 60 N·m → 472 ‰.
        assert_eq!(m.torque_to_permille(1000.0), (472, true));
        assert_eq!(m.torque_to_permille(f64::NAN), (0, true));
        assert_eq!(m.torque_to_permille(f64::NEG_INFINITY), (0, true));
        let mut cfg = CanBusConfig::dual_v_default();
        cfg.rated_torque_mnm = 100;
        cfg.torque_limit_nm = 1e9;
        let m = CanMaster::new(MemoryBus::pair().0, cfg).unwrap();
        assert_eq!(m.torque_to_permille(1e6), (i16::MAX, true));
    }

    #[test]
    fn not_enabled() {
        let mut m = master();
        assert_eq!(m.read(), Err(DriveError::NotEnabled));
        assert_eq!(m.write(&[0.0; AXES]), Err(DriveError::NotEnabled));
        assert_eq!(m.status(), DriveStatus::Disabled);
        assert!(m.diagnostics(4).is_none());
        assert_eq!(m.diagnostics(3).map(|d| d.node_id), Some(4));
    }

    #[test]
    fn evaluate_judges_statuswords() {
        let mut m = master();
        let ok = CanFrame::new(0x181, &[0x37, 0x02, 0, 0, 0, 0]).unwrap();
        for node in 1..=4u16 {
            let mut f = ok;
            f.id = 0x180 + node;
            m.dispatch(&f, true);
        }
        assert_eq!(m.evaluate(), None);
        // Node 3 drops to switch on disabled without fault.
        for n in &mut m.nodes {
            n.received = 0;
        }
        for node in 1..=4u16 {
            let sw: u16 = if node == 3 { 0x0250 } else { 0x0237 };
            let b = sw.to_le_bytes();
            m.dispatch(
                &CanFrame::new(0x180 + node, &[b[0], b[1], 0, 0, 0, 0]).unwrap(),
                true,
            );
        }
        assert_eq!(
            m.evaluate(),
            Some(DriveError::DriveFault {
                axis: 2,
                code: fault_codes::LOST_OPERATION_ENABLED
            })
        );
        // A heartbeat saying pre-operational.
        m.dispatch(&heartbeat::encode(4, NmtState::PreOperational), false);
        for n in &mut m.nodes {
            n.received = 0x01;
            n.values.statusword = 0x0237;
        }
        assert_eq!(
            m.evaluate(),
            Some(DriveError::DriveFault {
                axis: 3,
                code: fault_codes::NMT_NOT_OPERATIONAL
            })
        );
        // Fault bit, code from the last EMCY.
        m.dispatch(&emcy::encode(1, 0x4310, 0x09, [0; 5]), false);
        m.nodes[0].emcy_event = None;
        for n in &mut m.nodes {
            n.received = 0x01;
            n.values.statusword = 0x0237;
        }
        m.nodes[0].values.statusword = 0x0218;
        assert_eq!(
            m.evaluate(),
            Some(DriveError::DriveFault {
                axis: 0,
                code: 0x4310
            })
        );
    }

    proptest! {
        /// Arbitrary frames (any id, any length) through the master's dispatch and the
        /// cycle judgement: never a panic, and only well-formed frames of the configured
        /// nodes change the process image.
        #[test]
        fn dispatch_any_frames(frames in proptest::collection::vec((0u16..0x800, proptest::collection::vec(any::<u8>(), 0..=8), any::<bool>()), 0..128)) {
            let mut m = master();
            for (id, data, accept) in frames {
                let f = CanFrame::new(id, &data).unwrap();
                let before = m.nodes;
                let _ = m.dispatch(&f, accept);
                let _ = m.evaluate();
                for (b, a) in before.iter().zip(&m.nodes) {
                    if b.values != a.values {
                        let tpdo1 = matches!(f.kind(), CobKind::Tpdo { pdo: 1, .. });
                        prop_assert!(accept && tpdo1);
                        prop_assert_eq!(f.len, 6);
                    }
                }
            }
        }
    }
}
