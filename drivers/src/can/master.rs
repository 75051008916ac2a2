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
//!    In the broadcast-torque layout ([`super::cycle`]) instead one RPDO with the four
//!    torques that every drive receives, and a node's controlword RPDO only when it
//!    changes or is due for its refresh.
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

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use super::bus::{BusError, CanBus};
use super::cia402::{self, EnableFailure, Sequencer, SequencerLimits, State, Step, Target};
use super::config::{CanBusConfig, PdoLayout};
use super::cycle::{BroadcastLayout, CONTROLWORD_RPDO, ControlwordSchedule, CycleLayout};
use super::emcy::{self, Emcy};
use super::frame::{CanFrame, CobKind, rpdo_cob_id, sync_frame};
use super::heartbeat::{self, NmtState};
use super::identity::{self, DriveIdentity};
use super::joints::JointMap;
use super::nmt::{self, NmtCommand};
use super::pdo::{self, PdoKind, PdoValues, SdoWrite, Signal};
use super::plan::error::{CanConfigError, err};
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
    /// Frames with a 29-bit (extended) id the bus received and dropped (CiA 301 uses
    /// 11-bit ids only).
    extended_frames,
    /// Remote (RTR) frames the bus received and dropped.
    remote_frames,
}

/// Why a bring-up was refused, in words: the node, the object `index:sub`, the SDO abort
/// code with its CiA 301 meaning, and every axis concerned. Bring-up errors stay small
/// `Copy` [`DriveError`]s; this is their explanation, kept by the master
/// ([`CanMaster::bring_up_failure`], [`SharedCanInfo`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BringUpFailure {
    /// First axis concerned (0-based), as in the `DriveError`.
    pub axis: usize,
    /// Its node id.
    pub node_id: u8,
    /// The step.
    pub step: BringUpStep,
    /// The object, when an SDO transfer failed or a value was refused.
    pub object: Option<(u16, u8)>,
    /// The SDO abort code, when there was one.
    pub abort: Option<AbortCode>,
    /// Every axis concerned (0-based), the first included.
    pub axes: Vec<usize>,
    /// The whole explanation.
    pub message: String,
}

impl fmt::Display for BringUpFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

/// What bring-up learnt, shared with the daemon (written only by bring-up, never in the
/// cycle).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CanInfo {
    /// The identity of each axis's drive, axis order (empty before a bring-up reached
    /// the identity step).
    pub identities: Vec<DriveIdentity>,
    /// The last bring-up refusal, cleared by a successful bring-up.
    pub failure: Option<BringUpFailure>,
}

/// A handle on the master's [`CanInfo`] for another thread (clone it before the master
/// moves into the control loop).
#[derive(Debug, Clone, Default)]
pub struct SharedCanInfo(Arc<Mutex<CanInfo>>);

impl SharedCanInfo {
    /// A copy of what is known now.
    pub fn snapshot(&self) -> CanInfo {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    fn set(&self, info: CanInfo) {
        *self.0.lock().unwrap_or_else(PoisonError::into_inner) = info;
    }
}

fn axis_list(nodes: &[NodeRt], axes: &[usize]) -> String {
    axes.iter()
        .map(|&a| format!("node {} (axis {})", nodes[a].node_id, a + 1))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Abort codes that say "this object is not there" (as opposed to a failed transfer).
fn is_absent(code: AbortCode) -> bool {
    code == AbortCode::NO_OBJECT || code == AbortCode::NO_SUB_INDEX
}

/// Longest visible string the master uploads (0x1008..0x100A).
const MAX_STRING: usize = 255;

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
    /// The broadcast-torque layout, `None` for per-node.
    broadcast: Option<BroadcastLayout>,
    /// When each node's controlword goes out (broadcast-torque only).
    cw_schedule: ControlwordSchedule,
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
    /// NMT start was sent and no NMT stop since: the nodes may be operational even where
    /// `phase` is `Down` (a latched fault zeroes the torque but sends no NMT stop).
    nodes_started: bool,
    last_master_heartbeat: Option<Instant>,
    identities: Vec<DriveIdentity>,
    failure: Option<BringUpFailure>,
    info: SharedCanInfo,
}

impl<B: CanBus> CanMaster<B> {
    /// A master for the drives of `cfg` on `bus`. Validates the configuration; touches
    /// the bus only in [`Drive::enable`].
    pub fn new(bus: B, cfg: CanBusConfig) -> Result<Self, CanConfigError> {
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
        let (broadcast, refresh) = match cfg.cycle_layout {
            CycleLayout::PerNode => (None, 1),
            CycleLayout::BroadcastTorque(p) => (
                Some(BroadcastLayout::new(p).ok_or_else(|| {
                    err(
                        "cycle_layout",
                        "the broadcast torque does not fit one frame",
                    )
                })?),
                p.controlword_refresh_cycles,
            ),
        };
        Ok(Self {
            broadcast,
            cw_schedule: ControlwordSchedule::new(refresh),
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
            nodes_started: false,
            last_master_heartbeat: None,
            identities: Vec::new(),
            failure: None,
            info: SharedCanInfo::default(),
        })
    }

    /// The identities the drives reported at the last bring-up, axis order (empty before
    /// one).
    pub fn identities(&self) -> &[DriveIdentity] {
        &self.identities
    }

    /// Why the last bring-up was refused, in words (`None` after a successful one).
    pub fn bring_up_failure(&self) -> Option<&BringUpFailure> {
        self.failure.as_ref()
    }

    /// A handle through which another thread reads the identities and the last refusal.
    pub fn shared_info(&self) -> SharedCanInfo {
        self.info.clone()
    }

    fn publish_info(&self) {
        self.info.set(CanInfo {
            identities: self.identities.clone(),
            failure: self.failure.clone(),
        });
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

    fn publish(&mut self) {
        let (extended, remote) = self.bus.ignored_frames();
        self.counters.extended_frames = extended;
        self.counters.remote_frames = remote;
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
                // A wrong length is malformed whenever it arrives (not "late" before SYNC).
                if data.len() != m.byte_len() {
                    self.counters.tpdo_malformed += 1;
                } else if !accept_tpdo {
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
        let mut silent_axes = 0u8;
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
                silent_axes |= 1 << axis;
                silent.get_or_insert((axis, n.missed));
            }
        }
        fault.or(silent.map(|(axis, missed_cycles)| DriveError::NoResponse {
            axis,
            missed_cycles,
            also: silent_axes,
        }))
    }

    /// The commands of one cycle to every node: per-node, each node's RPDOs; broadcast-
    /// torque, the torque frame and the controlwords the schedule says (all when
    /// `force`). Every frame is tried; the first error is returned.
    fn send_commands(
        &mut self,
        cws: &[u16; AXES],
        torques: &[i16; AXES],
        force: bool,
    ) -> Result<(), BusError> {
        let mut first = Ok(());
        let Some(b) = self.broadcast else {
            for axis in 0..AXES {
                if let Err(e) = self.send_rpdos(axis, cws[axis], torques[axis]) {
                    first = first.and(Err(e));
                }
            }
            return first;
        };
        for (n, (&cw, &t)) in self.nodes.iter_mut().zip(cws.iter().zip(torques)) {
            n.values.controlword = cw;
            n.values.target_torque = t;
        }
        let (d, len) = pdo::pack_torques(torques);
        if let Err(e) = self
            .bus
            .send(&CanFrame::from_parts(b.params.cob_id, len, d))
        {
            first = first.and(Err(e));
        }
        let plan = self.cw_schedule.plan(cws, force);
        for (n, _) in self.nodes.iter().zip(plan).filter(|(_, send)| *send) {
            let Some(id) = rpdo_cob_id(CONTROLWORD_RPDO, n.node_id) else {
                continue;
            };
            let (d, len) = b.controlword_map.encode(&n.values);
            if let Err(e) = self.bus.send(&CanFrame::from_parts(id, len, d)) {
                first = first.and(Err(e));
            }
        }
        if first.is_err() {
            // What reached the drives is unknown: send every controlword next cycle.
            self.cw_schedule.forget();
        }
        first
    }

    /// The COB-ID and mapping of PDO `pdo` of the drive of `axis` in the layout.
    fn pdo_setup(
        &self,
        kind: PdoKind,
        pdo: u8,
        axis: usize,
        node: u8,
    ) -> (u16, Option<pdo::PdoMapping>) {
        let i = usize::from(pdo.clamp(1, 4)) - 1;
        match (kind, self.broadcast) {
            (PdoKind::Rpdo, Some(b)) => b.rpdo(pdo, axis, node),
            (PdoKind::Rpdo, None) => (kind.default_cob_id(pdo, node), self.layout.rpdos[i]),
            (PdoKind::Tpdo, _) => (kind.default_cob_id(pdo, node), self.layout.tpdos[i]),
        }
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
        let mut first = self.send_commands(
            &[cia402::controlword::DISABLE_VOLTAGE; AXES],
            &[0; AXES],
            true,
        );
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

    /// The next SDO response from the node of `axis` that `want` accepts, waiting at
    /// most `sdo_timeout`; `None` on timeout. Other responses are counted unexpected.
    fn sdo_response(
        &mut self,
        axis: usize,
        want: impl Fn(&SdoResponse) -> bool,
    ) -> Result<Option<SdoResponse>, BusError> {
        let deadline = Instant::now() + self.cfg.sdo_timeout;
        loop {
            let now = Instant::now();
            let wait = deadline.saturating_duration_since(now);
            let Some(f) = self.recv_one(wait)? else {
                if now >= deadline {
                    return Ok(None);
                }
                continue;
            };
            let Some((from, r)) = self.dispatch(&f, false) else {
                continue;
            };
            if from == axis && want(&r) {
                return Ok(Some(r));
            }
            self.counters.sdo_unexpected += 1;
        }
    }

    /// Abort the transfer of `index:sub` with `code` (best effort) and report it.
    fn sdo_abort(&mut self, axis: usize, index: u16, sub: u8, code: AbortCode) -> SdoFailure {
        let node = self.nodes[axis].node_id;
        let _ = self.bus.send(&sdo::encode_request(
            node,
            &SdoRequest::Abort { index, sub, code },
        ));
        SdoFailure::Abort(code)
    }

    /// One expedited SDO transfer to the node of `axis`, bounded by `sdo_timeout`.
    fn sdo(&mut self, axis: usize, req: SdoRequest) -> Result<Option<SdoData>, SdoFailure> {
        let node = self.nodes[axis].node_id;
        let (index, sub) = match req {
            SdoRequest::Download { index, sub, .. }
            | SdoRequest::DownloadSegmented { index, sub }
            | SdoRequest::Upload { index, sub }
            | SdoRequest::Abort { index, sub, .. } => (index, sub),
            SdoRequest::UploadSegment { .. } => (0, 0),
        };
        self.bus
            .send(&sdo::encode_request(node, &req))
            .map_err(SdoFailure::Bus)?;
        let obj = Some((index, sub));
        let r = self
            .sdo_response(axis, |r| {
                r.object() == obj
                    && matches!(
                        (req, r),
                        (_, SdoResponse::Abort { .. })
                            | (SdoRequest::Download { .. }, SdoResponse::DownloadAck { .. })
                            | (
                                SdoRequest::Upload { .. },
                                SdoResponse::Upload { .. } | SdoResponse::UploadSegmented { .. }
                            )
                    )
            })
            .map_err(SdoFailure::Bus)?;
        match r {
            None => Err(self.sdo_abort(axis, index, sub, AbortCode::TIMEOUT)),
            Some(SdoResponse::Abort { code, .. }) => Err(SdoFailure::Abort(code)),
            Some(SdoResponse::Upload { data, .. }) => Ok(Some(data)),
            // A number was expected: a value longer than 4 bytes is not one.
            Some(SdoResponse::UploadSegmented { .. }) => {
                Err(self.sdo_abort(axis, index, sub, AbortCode::LENGTH_TOO_HIGH))
            }
            Some(_) => Ok(None),
        }
    }

    /// Upload `index:sub` whatever its length (CiA 301 §7.2.4.3.5–7): expedited, or
    /// segmented (initiate with or without size, then segments with alternating toggle
    /// bit until the last-segment flag). Aborts with 0x05030000 on a toggle error,
    /// 0x05040000 on a missing answer, 0x06070010 when the bytes differ from the size
    /// announced, 0x05040005 past [`MAX_STRING`] bytes.
    fn sdo_upload_bytes(
        &mut self,
        axis: usize,
        index: u16,
        sub: u8,
    ) -> Result<Vec<u8>, SdoFailure> {
        let node = self.nodes[axis].node_id;
        self.bus
            .send(&sdo::encode_request(
                node,
                &SdoRequest::Upload { index, sub },
            ))
            .map_err(SdoFailure::Bus)?;
        let obj = Some((index, sub));
        let r = self
            .sdo_response(axis, |r| {
                r.object() == obj
                    && matches!(
                        r,
                        SdoResponse::Upload { .. }
                            | SdoResponse::UploadSegmented { .. }
                            | SdoResponse::Abort { .. }
                    )
            })
            .map_err(SdoFailure::Bus)?;
        let size = match r {
            None => return Err(self.sdo_abort(axis, index, sub, AbortCode::TIMEOUT)),
            Some(SdoResponse::Upload { data, .. }) => {
                return Ok(data.bytes[..usize::from(data.size.min(4))].to_vec());
            }
            Some(SdoResponse::UploadSegmented { size, .. }) => size,
            Some(SdoResponse::Abort { code, .. }) => return Err(SdoFailure::Abort(code)),
            Some(_) => return Err(self.sdo_abort(axis, index, sub, AbortCode::INVALID_COMMAND)),
        };
        if size.is_some_and(|n| n as usize > MAX_STRING) {
            return Err(self.sdo_abort(axis, index, sub, AbortCode::OUT_OF_MEMORY));
        }
        let mut out = Vec::with_capacity(size.map_or(32, |n| n as usize));
        let mut toggle = false;
        loop {
            self.bus
                .send(&sdo::encode_request(
                    node,
                    &SdoRequest::UploadSegment { toggle },
                ))
                .map_err(SdoFailure::Bus)?;
            let r = self
                .sdo_response(axis, |r| {
                    matches!(
                        r,
                        SdoResponse::UploadSegment { .. } | SdoResponse::Abort { .. }
                    )
                })
                .map_err(SdoFailure::Bus)?;
            match r {
                Some(SdoResponse::UploadSegment {
                    toggle: t,
                    last,
                    data,
                    len,
                }) => {
                    if t != toggle {
                        return Err(self.sdo_abort(axis, index, sub, AbortCode::TOGGLE_BIT));
                    }
                    out.extend_from_slice(&data[..usize::from(len.min(7))]);
                    if out.len() > MAX_STRING {
                        return Err(self.sdo_abort(axis, index, sub, AbortCode::OUT_OF_MEMORY));
                    }
                    if last {
                        if size.is_some_and(|n| n as usize != out.len()) {
                            return Err(self.sdo_abort(
                                axis,
                                index,
                                sub,
                                AbortCode::LENGTH_MISMATCH,
                            ));
                        }
                        return Ok(out);
                    }
                    toggle = !toggle;
                }
                Some(SdoResponse::Abort { code, .. }) => return Err(SdoFailure::Abort(code)),
                _ => return Err(self.sdo_abort(axis, index, sub, AbortCode::TIMEOUT)),
            }
        }
    }

    /// Record why the bring-up of `axes` (the first is reported) is refused.
    fn refuse(
        &mut self,
        axes: &[usize],
        step: BringUpStep,
        object: Option<(u16, u8)>,
        abort: Option<AbortCode>,
        code: u32,
        message: String,
    ) -> DriveError {
        let axis = axes.first().copied().unwrap_or(0);
        self.failure = Some(BringUpFailure {
            axis,
            node_id: self.nodes[axis].node_id,
            step,
            object,
            abort,
            axes: axes.to_vec(),
            message,
        });
        DriveError::BringUp { axis, step, code }
    }

    /// The refusal for a failed SDO transfer of `index:sub` (`what` says what it is).
    fn sdo_refusal(
        &mut self,
        axis: usize,
        step: BringUpStep,
        (index, sub): (u16, u8),
        what: &str,
        e: SdoFailure,
    ) -> DriveError {
        let who = axis_list(&self.nodes, &[axis]);
        match e {
            SdoFailure::Abort(code) => {
                let message = format!(
                    "bring-up refused at {step:?}: {who}: {what} 0x{index:04X}:{sub:02X}: SDO abort {code}"
                );
                self.refuse(
                    &[axis],
                    step,
                    Some((index, sub)),
                    Some(code),
                    code.0,
                    message,
                )
            }
            SdoFailure::Bus(b) => {
                let err = bus_error(b);
                self.failure = Some(BringUpFailure {
                    axis,
                    node_id: self.nodes[axis].node_id,
                    step,
                    object: Some((index, sub)),
                    abort: None,
                    axes: vec![axis],
                    message: format!(
                        "bring-up refused at {step:?}: {who}: {what} 0x{index:04X}:{sub:02X}: {err}"
                    ),
                });
                err
            }
        }
    }

    fn sdo_write(&mut self, axis: usize, w: SdoWrite, step: BringUpStep) -> Result<(), DriveError> {
        self.sdo_write_as(axis, w, step, "writing required object")
    }

    fn sdo_write_as(
        &mut self,
        axis: usize,
        w: SdoWrite,
        step: BringUpStep,
        what: &str,
    ) -> Result<(), DriveError> {
        self.sdo(
            axis,
            SdoRequest::Download {
                index: w.index,
                sub: w.sub,
                data: w.data,
            },
        )
        .map(|_| ())
        .map_err(|e| self.sdo_refusal(axis, step, (w.index, w.sub), what, e))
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
            Ok(None) => Err(self.sdo_refusal(
                axis,
                step,
                (index, sub),
                "reading required object",
                SdoFailure::Abort(AbortCode::GENERAL),
            )),
            Err(e) => Err(self.sdo_refusal(axis, step, (index, sub), "reading required object", e)),
        }
    }

    /// An optional number: `None` when the drive lacks the object or sub-index.
    fn sdo_read_optional(
        &mut self,
        axis: usize,
        index: u16,
        sub: u8,
        step: BringUpStep,
    ) -> Result<Option<SdoData>, DriveError> {
        match self.sdo(axis, SdoRequest::Upload { index, sub }) {
            Ok(d) => Ok(d),
            Err(SdoFailure::Abort(c)) if is_absent(c) => Ok(None),
            Err(e) => Err(self.sdo_refusal(axis, step, (index, sub), "reading object", e)),
        }
    }

    /// An optional visible string: [`identity::UNKNOWN`] when the drive lacks it.
    fn read_string(&mut self, axis: usize, index: u16, what: &str) -> Result<String, DriveError> {
        match self.sdo_upload_bytes(axis, index, 0) {
            Ok(b) => Ok(String::from_utf8_lossy(&b)
                .trim_end_matches('\0')
                .to_owned()),
            Err(SdoFailure::Abort(c)) if is_absent(c) => Ok(identity::UNKNOWN.to_owned()),
            Err(e) => Err(self.sdo_refusal(axis, BringUpStep::Identity, (index, 0), what, e)),
        }
    }

    /// 0x1018 (vendor id required; product, revision, serial optional) and 0x1008..0x100A
    /// (optional strings), then the expected identity of the configuration.
    fn read_identity(&mut self, axis: usize) -> Result<DriveIdentity, DriveError> {
        use BringUpStep as S;
        let vendor_id = self.sdo_read(axis, 0x1018, 1, S::Identity)?.as_u32();
        let mut opt = [None; 3];
        for (sub, v) in (2u8..=4).zip(opt.iter_mut()) {
            *v = self
                .sdo_read_optional(axis, 0x1018, sub, S::Identity)?
                .map(|d| d.as_u32());
        }
        let id = DriveIdentity {
            node_id: self.nodes[axis].node_id,
            vendor_id,
            product_code: opt[0],
            revision: opt[1],
            serial_number: opt[2],
            device_name: self.read_string(axis, 0x1008, "reading device name")?,
            hardware_version: self.read_string(axis, 0x1009, "reading hardware version")?,
            software_version: self.read_string(axis, 0x100A, "reading software version")?,
        };
        if let Some(m) = self.cfg.expected_identity[axis].mismatch(&id) {
            let who = axis_list(&self.nodes, &[axis]);
            let message = format!(
                "bring-up refused at Identity: {who} is not the configured drive: {m} (can.expected_identity of axis {}; the drive says {id})",
                axis + 1
            );
            return Err(self.refuse(&[axis], S::Identity, Some(m.object), None, 0, message));
        }
        Ok(id)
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
        self.cw_schedule.forget();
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
                            if r.object() == Some((0x1000, 0)) && probed[axis].is_some() {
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
                let silent: Vec<usize> = (0..AXES).filter(|&a| !self.nodes[a].heard).collect();
                let message = format!(
                    "bring-up refused at BootUp: no boot-up, heartbeat or SDO answer (probe of 0x1000:00) within {} ms (can.boot_timeout_ms) from {}",
                    self.cfg.boot_timeout.as_millis(),
                    axis_list(&self.nodes, &silent)
                );
                return Err(self.refuse(
                    &silent,
                    BringUpStep::BootUp,
                    None,
                    Some(AbortCode::TIMEOUT),
                    AbortCode::TIMEOUT.0,
                    message,
                ));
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
                if r.object() == Some((0x1000, 0)) && probed[axis].is_some() {
                    probed[axis] = None;
                } else {
                    self.counters.sdo_unexpected += 1;
                }
            }
        }
    }

    /// The SDO configuration of one node, in the order of the CiA 301 notes. Required:
    /// the PDO communication and mapping objects of the enabled PDOs and the objects
    /// they map, 0x6060 (with 0x6502 bit 9 when the drive has 0x6502), 0x1017, 0x6076,
    /// 0x6061. Written only when the configuration asks: 0x1016:01 (heartbeat consumer,
    /// `heartbeat_consumer_ms` > 0), 0x6007 (`write_abort_connection_option`).
    fn configure_node(&mut self, axis: usize) -> Result<(), DriveError> {
        use BringUpStep as S;
        let node = self.nodes[axis].node_id;
        let mut writes = Vec::with_capacity(16);
        for kind in [PdoKind::Rpdo, PdoKind::Tpdo] {
            for pdo in 1..=4u8 {
                let (cob_id, m) = self.pdo_setup(kind, pdo, axis, node);
                writes.clear();
                pdo::configuration_writes_with_cob_id(kind, pdo, cob_id, m.as_ref(), &mut writes);
                for &w in &writes {
                    let mapping = matches!(w.index, 0x1600..=0x17FF | 0x1A00..=0x1BFF);
                    let what = if mapping && (1..=8).contains(&w.sub) {
                        let e = w.data.as_u32();
                        format!(
                            "required object 0x{:04X}:{:02X} (a PDO mapping entry) could not be mapped into",
                            e >> 16,
                            (e >> 8) & 0xFF
                        )
                    } else {
                        "writing required PDO object".to_owned()
                    };
                    match self.sdo(
                        axis,
                        SdoRequest::Download {
                            index: w.index,
                            sub: w.sub,
                            data: w.data,
                        },
                    ) {
                        Ok(_) => {}
                        // A drive with fewer PDOs has nothing to switch off.
                        Err(SdoFailure::Abort(c)) if m.is_none() && c == AbortCode::NO_OBJECT => {}
                        Err(e) => {
                            let err =
                                self.sdo_refusal(axis, S::PdoMapping, (w.index, w.sub), &what, e);
                            // Name the missing object itself, not only where it was mapped.
                            if mapping
                                && (1..=8).contains(&w.sub)
                                && let Some(f) = &mut self.failure
                            {
                                let e = w.data.as_u32();
                                f.object = Some(((e >> 16) as u16, ((e >> 8) & 0xFF) as u8));
                            }
                            return Err(err);
                        }
                    }
                }
            }
        }
        let w = |index, sub, data| SdoWrite { index, sub, data };
        // 0x6502 bit 9 before mode 10; a drive without 0x6502 is judged by 0x6061.
        if let Some(modes) = self.sdo_read_optional(axis, 0x6502, 0, S::ModeOfOperation)? {
            let modes = modes.as_u32();
            if modes & cia402::SUPPORTED_MODE_CST == 0 {
                let who = axis_list(&self.nodes, &[axis]);
                let message = format!(
                    "bring-up refused at ModeOfOperation: {who} does not support cyclic synchronous torque: 0x6502:00 supported drive modes = 0x{modes:08X}, bit 9 (CST) clear; mode 10 not written"
                );
                return Err(self.refuse(
                    &[axis],
                    S::ModeOfOperation,
                    Some((0x6502, 0)),
                    None,
                    modes,
                    message,
                ));
            }
        }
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
        if self.cfg.heartbeat_consumer_ms != 0 {
            let hb_consumer =
                heartbeat::consumer_entry(self.cfg.master_node_id, self.cfg.heartbeat_consumer_ms);
            self.sdo_write_as(
                axis,
                w(0x1016, 1, SdoData::u32(hb_consumer)),
                S::SdoConfiguration,
                "heartbeat consumer (asked by can.heartbeat_consumer_ms > 0): writing",
            )?;
        }
        if self.cfg.write_abort_connection_option {
            self.sdo_write_as(
                axis,
                w(0x6007, 0, SdoData::i16(self.cfg.abort_connection_option)),
                S::SdoConfiguration,
                "abort connection option (asked by can.write_abort_connection_option): writing",
            )?;
        }
        let rated = self.sdo_read(axis, 0x6076, 0, S::RatedTorque)?.as_u32();
        if rated != self.cfg.rated_torque_mnm {
            let who = axis_list(&self.nodes, &[axis]);
            let message = format!(
                "bring-up refused at RatedTorque: {who} reports 0x6076:00 rated torque = {rated} mN·m, can.rated_torque_mnm = {}",
                self.cfg.rated_torque_mnm
            );
            return Err(self.refuse(
                &[axis],
                S::RatedTorque,
                Some((0x6076, 0)),
                None,
                rated,
                message,
            ));
        }
        let mode = self.sdo_read(axis, 0x6061, 0, S::ModeOfOperation)?.as_i32();
        if mode != i32::from(cia402::MODE_CST) {
            let who = axis_list(&self.nodes, &[axis]);
            let message = format!(
                "bring-up refused at ModeOfOperation: {who} shows 0x6061:00 mode {mode} after mode 10 (CST) was written"
            );
            return Err(self.refuse(
                &[axis],
                S::ModeOfOperation,
                Some((0x6061, 0)),
                None,
                mode as u32,
                message,
            ));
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
    /// `bringup_period`, bounded by `enable_timeout`; every node must have answered a
    /// SYNC with its TPDOs within `first_sync_timeout` (blocking: before the loop only).
    /// Every faulted, silent or stuck axis is named in the refusal.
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
        let start = Instant::now();
        let deadline = start + self.cfg.enable_timeout;
        let first_sync_deadline = start + self.cfg.first_sync_timeout;
        loop {
            self.cycle_io().map_err(bus_error)?;
            let mut all_done = true;
            let mut faulted = Vec::new();
            let mut stuck = Vec::new();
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
                    Step::Failed(EnableFailure::Fault { .. }) => faulted.push(axis),
                    Step::Failed(EnableFailure::Timeout { .. }) => stuck.push(axis),
                }
            }
            if !faulted.is_empty() {
                let codes: Vec<u16> = faulted.iter().map(|&a| self.fault_code_of(a)).collect();
                let list = faulted
                    .iter()
                    .zip(&codes)
                    .map(|(&a, c)| format!("{} error code 0x{c:04X}", axis_list(&self.nodes, &[a])))
                    .collect::<Vec<_>>()
                    .join(", ");
                let (axis, code) = (faulted[0], codes[0]);
                self.failure = Some(BringUpFailure {
                    axis,
                    node_id: self.nodes[axis].node_id,
                    step: BringUpStep::StateMachine,
                    object: Some((0x603F, 0)),
                    abort: None,
                    axes: faulted,
                    message: format!("bring-up refused at StateMachine: drive fault on {list}"),
                });
                return Err(DriveError::DriveFault { axis, code });
            }
            let now = Instant::now();
            let never: Vec<usize> = (0..AXES)
                .filter(|&a| !self.nodes[a].ever_received)
                .collect();
            if !never.is_empty() && now >= first_sync_deadline {
                let message = format!(
                    "bring-up refused at NmtStart: no TPDO after NMT start and SYNC within {} ms (can.first_sync_timeout_ms) from {}",
                    self.cfg.first_sync_timeout.as_millis(),
                    axis_list(&self.nodes, &never)
                );
                return Err(self.refuse(&never, BringUpStep::NmtStart, None, None, 0, message));
            }
            let late = if now >= deadline && !all_done {
                (0..AXES)
                    .filter(|&a| {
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
                    .collect()
            } else {
                stuck
            };
            if !late.is_empty() {
                let list = late
                    .iter()
                    .map(|&a| {
                        format!(
                            "{} statusword 0x{:04X}",
                            axis_list(&self.nodes, &[a]),
                            self.nodes[a].values.statusword
                        )
                    })
                    .collect::<Vec<_>>()
                    .join(", ");
                let axis = late[0];
                let code = u32::from(self.nodes[axis].values.statusword);
                let message = format!(
                    "bring-up refused at StateMachine: not {target:?} within {} ms (can.enable_timeout_ms): {list}",
                    self.cfg.enable_timeout.as_millis()
                );
                return Err(self.refuse(
                    &late,
                    BringUpStep::StateMachine,
                    Some((0x6041, 0)),
                    None,
                    code,
                    message,
                ));
            }
            self.send_commands(&cws, &[0; AXES], false)
                .map_err(bus_error)?;
            if all_done {
                return Ok(());
            }
            std::thread::sleep(self.cfg.bringup_period);
        }
    }

    /// [`Drive::disable`]'s body, here so that [`Drop`] can use it too.
    fn stop_drives(&mut self) -> Result<(), DriveError> {
        let mut first = Ok(());
        if self.configured {
            for _ in 0..2 {
                if let Err(e) = self.zero_torque_all() {
                    first = first.and(Err(bus_error(e)));
                }
            }
        }
        match self.send_nmt(NmtCommand::Stop, 0) {
            Ok(()) => self.nodes_started = false,
            Err(e) => first = first.and(Err(e)),
        }
        self.phase = Phase::Down;
        if !matches!(self.status, DriveStatus::Fault(_)) {
            self.status = DriveStatus::Disabled;
        }
        self.publish();
        first
    }

    fn send_nmt(&mut self, cmd: NmtCommand, node: u8) -> Result<(), DriveError> {
        self.bus.send(&nmt::encode(cmd, node)).map_err(bus_error)
    }

    /// Bring-up without the enable sequence: the nodes configured and NMT operational.
    fn bring_up_inner(&mut self) -> Result<(), DriveError> {
        self.reset_runtime();
        self.drain(usize::MAX).map_err(bus_error)?;
        self.reset_runtime();
        self.failure = None;
        self.identities.clear();
        self.wait_for_nodes()?;
        for axis in 0..AXES {
            self.send_nmt(NmtCommand::EnterPreOperational, self.nodes[axis].node_id)?;
        }
        // Know which drive is which before writing anything to it.
        for axis in 0..AXES {
            let id = self.read_identity(axis)?;
            self.identities.push(id);
        }
        self.publish_info();
        for axis in 0..AXES {
            self.configure_node(axis)?;
        }
        self.configured = true;
        self.nodes_started = true;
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
                    also: done
                        .iter()
                        .enumerate()
                        .filter(|(a, d)| !**d && self.nodes[*a].ever_received == n.ever_received)
                        .fold(0, |m, (a, _)| m | (1 << a)),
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

    /// Keep the explanation of a bring-up outcome: none after success; after a failure
    /// without one (a bus error), the error's own words.
    fn note_outcome(&mut self, r: Result<(), DriveError>) {
        match r {
            Ok(()) => self.failure = None,
            Err(e) if self.failure.is_none() => {
                let axis = match e {
                    DriveError::DriveFault { axis, .. }
                    | DriveError::NoResponse { axis, .. }
                    | DriveError::BringUp { axis, .. } => axis.min(AXES - 1),
                    _ => 0,
                };
                self.failure = Some(BringUpFailure {
                    axis,
                    node_id: self.nodes[axis].node_id,
                    step: match e {
                        DriveError::BringUp { step, .. } => step,
                        _ => BringUpStep::StateMachine,
                    },
                    object: None,
                    abort: None,
                    axes: vec![axis],
                    message: format!("bring-up refused: {e}"),
                });
            }
            Err(_) => {}
        }
        self.publish_info();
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

/// A master dropped with its drives up (brought up, stepping, enabled, or NMT started and
/// then latched in a fault) stops them: zero torque, disable voltage, NMT stop, as
/// [`Drive::disable`]. So no early return between a bring-up and the control loop (a
/// refused option, a failed thread set-up) leaves the drives operational with nobody
/// sending SYNC. A master never started, or already stopped, sends nothing.
impl<B: CanBus> Drop for CanMaster<B> {
    fn drop(&mut self) {
        if self.nodes_started || !matches!(self.phase, Phase::Down) {
            let _ = self.stop_drives();
        }
    }
}

fn bus_error(e: BusError) -> DriveError {
    DriveError::Bus { code: e.code() }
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
        let r = self.enable_inner();
        self.note_outcome(r);
        match r {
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
        self.stop_drives()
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
            if let Err(e) = self.send_commands(&cws, &[0; AXES], false) {
                return Err(self.latch(bus_error(e)));
            }
            return Ok(());
        }
        let mut permille = [0i16; AXES];
        for (axis, (p, &t)) in permille.iter_mut().zip(torque_nm).enumerate() {
            if !t.is_finite() {
                self.counters.torque_non_finite += 1;
            }
            // A reversed axis (joint_direction −1) is commanded with the sign flipped.
            let (q, clamped) = self.torque_to_permille(self.joints.drive_torque_nm(axis, t));
            if clamped {
                self.counters.torque_saturated += 1;
            }
            *p = q;
        }
        let cws = [cia402::controlword::ENABLE_OPERATION; AXES];
        if let Err(e) = self.send_commands(&cws, &permille, false) {
            return Err(self.latch(bus_error(e)));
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
        self.note_outcome(r);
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
        let first = self
            .send_commands(&[cia402::controlword::SHUTDOWN; AXES], &[0; AXES], true)
            .map_err(bus_error);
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
        // The nodes restart: send them every controlword again.
        self.cw_schedule.forget();
        self.nodes_started = true;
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
        // The controlword is written by SDO here: the PDO schedule's record is stale.
        self.cw_schedule.forget();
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
