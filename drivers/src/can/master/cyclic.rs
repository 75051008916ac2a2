//! The cyclic exchange of one control period (CiA 301 §7.2.5 synchronous PDOs, CiA 402
//! CST mode): [`Drive::read`](crate::Drive::read) drains what is queued, sends SYNC,
//! collects this cycle's TPDOs (bounded by `sync_timeout`), judges statuswords, EMCY,
//! heartbeats and silence, and steps a running controlword sequence (`serve`'s enable and
//! fault reset, started in `enable`) by one state; [`Drive::write`](crate::Drive::write)
//! sends the RPDOs (or the broadcast torque and the controlwords the schedule says).
//! Every received frame goes through [`CanMaster::dispatch`], here too for the SDO client
//! and bring-up.
//!
//! Nothing here allocates, locks or blocks beyond the bounded receive: fixed arrays,
//! `Copy` frames and errors, plain counters.

use std::time::{Duration, Instant};

use super::{CanMaster, Phase, fault_codes};
use crate::can::plan::cycle::CONTROLWORD_RPDO;
use crate::can::protocol::cia402::{self, EnableFailure, State, Step, Target};
use crate::can::protocol::emcy;
use crate::can::protocol::frame::{CanFrame, CobKind, rpdo_cob_id, sync_frame};
use crate::can::protocol::heartbeat::{self, NmtState};
use crate::can::protocol::pdo;
use crate::can::protocol::sdo::{self, SdoResponse};
use crate::can::transport::bus::{BusError, CanBus};
use crate::drive::BringUpStep;
use crate::{AXES, DriveError, DriveStatus, JointFeedback};

/// Frames drained before SYNC per cycle at most (bounds the work under a flood).
const MAX_DRAIN: usize = 64;
/// Frames handled while collecting TPDOs per cycle at most.
const MAX_FRAMES_PER_CYCLE: usize = 256;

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

impl<B: CanBus> CanMaster<B> {
    /// [`Drive::read`](crate::Drive::read): one cycle in, judged; the joints out.
    pub(super) fn read_cycle(&mut self) -> Result<JointFeedback, DriveError> {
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

    /// [`Drive::write`](crate::Drive::write): the torques out (zero and the sequence's
    /// controlwords outside operation enabled).
    pub(super) fn write_cycle(&mut self, torque_nm: &[f64; AXES]) -> Result<(), DriveError> {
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

    /// Handle one received frame. TPDOs are used only when `accept_tpdo` (after this
    /// cycle's SYNC); SDO responses from a configured node are returned to the caller.
    pub(super) fn dispatch(
        &mut self,
        f: &CanFrame,
        accept_tpdo: bool,
    ) -> Option<(usize, SdoResponse)> {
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
    pub(super) fn recv_one(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        match self.bus.recv(timeout) {
            Err(e) if !e.is_fatal() => {
                self.counters.error_frames += 1;
                Ok(None)
            }
            other => other,
        }
    }

    /// Handle everything already queued, up to `max` frames.
    pub(super) fn drain(&mut self, max: usize) -> Result<(), BusError> {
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
    pub(super) fn cycle_io(&mut self) -> Result<(), BusError> {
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
    pub(super) fn evaluate(&mut self) -> Option<DriveError> {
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
    pub(super) fn send_commands(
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
    pub(super) fn zero_torque_all(&mut self) -> Result<(), BusError> {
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

    pub(super) fn latch(&mut self, e: DriveError) -> DriveError {
        self.status = DriveStatus::Fault(e);
        self.phase = Phase::Down;
        let _ = self.zero_torque_all();
        self.publish();
        e
    }

    pub(super) fn settle_nodes(&mut self) {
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

    fn axis_of(&self, node: u8) -> Option<usize> {
        self.nodes.iter().position(|n| n.node_id == node)
    }
}

/// A bus error as the drive reports it.
pub(super) fn bus_error(e: BusError) -> DriveError {
    DriveError::Bus { code: e.code() }
}
