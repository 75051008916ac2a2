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
//! until a fault reset ([`CanMaster::fault_reset`], [`Drive::request_fault_reset`]).
//!
//! `read` and `write` allocate nothing: the PDO layout is compiled into fixed arrays at
//! construction, frames are `Copy`, errors are `Copy`, counters are plain integers
//! (published to a lock-free [`SharedBusCounters`] for the supervisor). `enable`,
//! `disable` and `fault_reset` block (SDO round trips, bring-up cycles) and may allocate.
//!
//! The files follow the phases, as ethercrab splits a sub-device's configuration from
//! its cyclic loop:
//!
//! | file | phase |
//! |---|---|
//! | `mod.rs` | the type, its construction, the [`Drive`] lifecycle as one table of entry points, `Drop` |
//! | `enable` | the blocking entry points (enable, bring-up to ready, fault reset), the starts of the per-period sequences, the stop |
//! | `bring_up` | the blocking bring-up: nodes heard, identities, SDO configuration, NMT start |
//! | `sdo_client` | SDO transfers (expedited, segmented upload, abort) and their refusals |
//! | `cyclic` | one period: drain, SYNC, TPDOs, judgement, a sequence's step, RPDOs; frame dispatch |
//! | `info` | identities, [`BringUpFailure`], [`NodeDiagnostics`], [`SharedCanInfo`] |
//! | `counters` | [`BusCounters`] and their lock-free publication |
//!
//! Calls go down this table only: a file calls into the files below it, never above
//! (`mod.rs` defines the type the others extend).

use std::time::Instant;

use super::joints::JointMap;
use super::plan::config::{CanBusConfig, PdoLayout};
use super::plan::cycle::{BroadcastLayout, ControlwordSchedule, CycleLayout};
use super::plan::error::{CanConfigError, err};
use super::protocol::cia402::{Sequencer, Target};
use super::protocol::emcy::Emcy;
use super::protocol::heartbeat::NmtState;
use super::protocol::identity::DriveIdentity;
use super::protocol::pdo::{PdoValues, Signal};
use super::transport::bus::CanBus;
use crate::{AXES, BlockingSequences, Drive, DriveError, DriveStatus, JointFeedback, Transition};

mod bring_up;
mod counters;
mod cyclic;
mod enable;
mod info;
mod sdo_client;
#[cfg(test)]
pub(crate) mod tests;

pub use counters::{BusCounters, SharedBusCounters};
pub use info::{BringUpFailure, CanInfo, NodeDiagnostics, SharedCanInfo};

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
    pub const GENERIC: u16 = crate::can::protocol::emcy::GENERIC_ERROR;
}

/// What the master keeps of one node between cycles: its process image and the events
/// still to be judged.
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
    /// the bus only from [`Drive::bring_up`] or [`CanMaster::enable`] on.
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

    /// The configuration in use.
    pub fn config(&self) -> &CanBusConfig {
        &self.cfg
    }

    /// The compiled PDO layout.
    pub fn layout(&self) -> &PdoLayout {
        &self.layout
    }

    /// The bus.
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The bus, mutably (tests and tools; not while the loop runs).
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }
}

/// A master dropped with its drives up (brought up, stepping, enabled, or NMT started and
/// then latched in a fault) stops them: zero torque, disable voltage, NMT stop, as
/// [`CanMaster::disable`]. So no early return between a bring-up and the control loop (a
/// refused option, a failed thread set-up) leaves the drives operational with nobody
/// sending SYNC. A master never started, or already stopped, sends nothing.
impl<B: CanBus> Drop for CanMaster<B> {
    fn drop(&mut self) {
        if self.nodes_started || !matches!(self.phase, Phase::Down) {
            let _ = self.stop_drives();
        }
    }
}

/// The blocking sequences of `dualvd run` and `calibrate`, as inherent methods so that
/// the tests and tools holding a `CanMaster` call them directly; the helpers of
/// [`crate::drive`] reach them through [`BlockingSequences`].
impl<B: CanBus> CanMaster<B> {
    /// Bring-up: wait for every node (boot-up, heartbeat or SDO answer); NMT
    /// pre-operational; SDO configuration (PDO mappings in CiA 301 order, transmission
    /// type 1, 0x6060 = 10 CST, 0x1017, 0x1016, 0x6007; read back 0x6076 and 0x6061 and
    /// check them); NMT start; controlwords 0x06 → 0x07 → 0x0F until every statusword
    /// says operation enabled. Faults are not reset here: a drive in fault gives
    /// `DriveFault` (call [`CanMaster::fault_reset`]). On failure the drives are disabled.
    pub fn enable(&mut self) -> Result<(), DriveError> {
        self.enable_blocking()
    }

    /// Zero torque with controlword 0x0000 (disable voltage) and a SYNC, twice (so one
    /// lost frame does not leave a drive enabled), then NMT stop to all nodes. Does not
    /// wait for answers; safe in any state and repeatedly. A latched fault stays latched.
    pub fn disable(&mut self) -> Result<(), DriveError> {
        self.stop_drives()
    }

    /// NMT pre-operational, then per node by SDO: read 0x6041, fault reset by a rising
    /// edge of controlword bit 7 (bounded number of edges), end in switch on disabled.
    /// Clears the latched fault; the drives end disabled and `enable` must follow.
    pub fn fault_reset(&mut self) -> Result<(), DriveError> {
        self.fault_reset_blocking()
    }
}

/// The CAN master's blocking sequences are not the lifecycle stepped: its enable refuses
/// with named axes and wall-clock deadlines of the configuration, its disable ends with
/// NMT stop (the lifecycle's `request_disable` keeps the nodes operational), its fault
/// reset goes by SDO. The helpers of [`crate::drive`] use these, so the wire of `dualvd
/// run` and `calibrate` is what it was.
impl<B: CanBus> BlockingSequences for CanMaster<B> {
    fn enable_blocking(&mut self) -> Result<(), DriveError> {
        CanMaster::enable(self)
    }
    fn disable_now(&mut self) -> Result<(), DriveError> {
        CanMaster::disable(self)
    }
    fn fault_reset_blocking(&mut self) -> Result<(), DriveError> {
        CanMaster::fault_reset(self)
    }
}

impl<B: CanBus + Send> Drive for CanMaster<B> {
    /// One period in: drain, SYNC, this cycle's TPDOs, judged (see the module
    /// documentation); in a sequence, its next step.
    fn read(&mut self) -> Result<JointFeedback, DriveError> {
        self.read_cycle()
    }

    /// One period out: the torques in operation enabled, else zero torque with the
    /// controlwords of the phase.
    fn write(&mut self, torque_nm: &[f64; AXES]) -> Result<(), DriveError> {
        self.write_cycle(torque_nm)
    }

    fn status(&self) -> DriveStatus {
        self.status
    }

    /// The blocking part of `dualvd serve`'s start (before the loop): every node heard,
    /// configured by SDO, NMT operational, then controlword shutdown until every
    /// statusword says *ready to switch on* (torque off; never operation enabled).
    fn bring_up(&mut self) -> Result<(), DriveError> {
        self.bring_up_blocking()
    }

    /// Start the controlwords switch on → enable operation over the PDOs, one step per
    /// `read` (no SDO, no wait). Needs [`Drive::bring_up`] first.
    fn request_enable(&mut self) -> Result<(), DriveError> {
        self.start_enable()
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
        self.start_disable()
    }

    /// The non-blocking fault reset of `dualvd serve`: NMT start to all nodes (a fault
    /// stopped them), then over the PDOs the rising edge of controlword bit 7 (bounded
    /// number of edges) and shutdown, until every drive is *ready to switch on*; bounded
    /// by `enable_timeout_cycles`. Ends Ready, never enabled. A node that lost its
    /// configuration (reset, power cycle) does not come back this way: restart the
    /// service (bring-up).
    fn request_fault_reset(&mut self) -> Result<(), DriveError> {
        self.start_fault_reset()
    }

    fn blocking_sequences(&mut self) -> Option<&mut dyn BlockingSequences> {
        Some(self)
    }
}
