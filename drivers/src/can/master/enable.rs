//! The controlword sequences of CiA 402-2 §7.3 (the PDS state machine) and the stop.
//!
//! - Blocking, before the loop: [`CanMaster::enable`](super::CanMaster::enable) (the bring-up of
//!   `bring_up` if needed, then 0x06 → 0x07 → 0x0F over the PDOs until *operation
//!   enabled*), [`Drive::bring_up`](crate::Drive::bring_up) (the bring-up, then 0x06 until
//!   *ready to switch on*), and [`CanMaster::fault_reset`](super::CanMaster::fault_reset) by SDO
//!   (rising edge of controlword bit 7).
//! - Non-blocking, inside the loop (`dualvd serve`): `request_enable` and
//!   `request_fault_reset` start a sequence that `read` (in `cyclic`) steps once per
//!   period, bounded by `enable_timeout_cycles`; `request_disable` ends one.
//! - The stop ([`CanMaster::disable`](super::CanMaster::disable), and `Drop`): zero torque with
//!   controlword *disable voltage* and a SYNC, twice, then NMT stop.

use std::time::Instant;

use super::cyclic::bus_error;
use super::info::axis_list;
use super::{BringUpFailure, CanMaster, Phase, fault_codes};
use crate::can::protocol::cia402::{
    self, EnableFailure, Sequencer, SequencerLimits, State, Step, Target,
};
use crate::can::protocol::nmt::NmtCommand;
use crate::can::protocol::pdo::SdoWrite;
use crate::can::protocol::sdo::{SdoData, SdoRequest};
use crate::can::transport::bus::CanBus;
use crate::drive::BringUpStep;
use crate::{AXES, DriveError, DriveStatus};

impl<B: CanBus> CanMaster<B> {
    /// [`CanMaster::enable`](super::CanMaster::enable). Bring-up: wait for every node (boot-up, heartbeat or SDO answer); NMT
    /// pre-operational; SDO configuration (PDO mappings in CiA 301 order, transmission
    /// type 1, 0x6060 = 10 CST, 0x1017, 0x1016, 0x6007; read back 0x6076 and 0x6061 and
    /// check them); NMT start; controlwords 0x06 → 0x07 → 0x0F until every statusword
    /// says operation enabled. Faults are not reset here: a drive in fault gives
    /// `DriveFault` (call [`CanMaster::fault_reset`](super::CanMaster::fault_reset)). On failure the drives are disabled.
    pub(super) fn enable_blocking(&mut self) -> Result<(), DriveError> {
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
                self.stop_after_refusal(e);
                self.publish();
                Err(e)
            }
        }
    }

    fn enable_inner(&mut self) -> Result<(), DriveError> {
        if matches!(self.phase, Phase::Down) {
            self.bring_up_inner()?;
        }
        self.run_enable_sequence(Target::OperationEnabled)?;
        self.settle_nodes();
        Ok(())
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
                return Err(self.refuse_faulted(faulted));
            }
            let now = Instant::now();
            let never: Vec<usize> = (0..AXES)
                .filter(|&a| !self.nodes[a].ever_received)
                .collect();
            if !never.is_empty() && now >= first_sync_deadline {
                return Err(self.refuse_silent_after_start(&never));
            }
            let late = if now >= deadline && !all_done {
                self.not_at(target)
            } else {
                stuck
            };
            if !late.is_empty() {
                return Err(self.refuse_late(target, &late));
            }
            self.send_commands(&cws, &[0; AXES], false)
                .map_err(bus_error)?;
            if all_done {
                return Ok(());
            }
            std::thread::sleep(self.cfg.bringup_period);
        }
    }

    /// The axes whose statusword did not arrive this cycle or does not show `target`.
    fn not_at(&self, target: Target) -> Vec<usize> {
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
    }

    /// The refusal for drives in fault during the sequence, each with its 0x603F code.
    fn refuse_faulted(&mut self, faulted: Vec<usize>) -> DriveError {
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
        DriveError::DriveFault { axis, code }
    }

    /// The refusal for nodes that never answered a SYNC after NMT start.
    fn refuse_silent_after_start(&mut self, never: &[usize]) -> DriveError {
        let message = format!(
            "bring-up refused at NmtStart: no TPDO after NMT start and SYNC within {} ms (can.first_sync_timeout_ms) from {}",
            self.cfg.first_sync_timeout.as_millis(),
            axis_list(&self.nodes, never)
        );
        self.refuse(never, BringUpStep::NmtStart, None, None, 0, message)
    }

    /// The refusal for drives not at `target` in time, each with its statusword.
    fn refuse_late(&mut self, target: Target, late: &[usize]) -> DriveError {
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
        self.refuse(
            late,
            BringUpStep::StateMachine,
            Some((0x6041, 0)),
            None,
            code,
            message,
        )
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

    /// Start the controlwords switch on → enable operation over the PDOs, one step per
    /// `read` (no SDO, no wait). Needs [`Drive::bring_up`](crate::Drive::bring_up) first.
    pub(super) fn start_enable(&mut self) -> Result<(), DriveError> {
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

    /// Zero torque with controlword shutdown now (the drives leave operation enabled at
    /// the next SYNC), then Ready: TPDOs still read, NMT still operational. No wait.
    pub(super) fn start_disable(&mut self) -> Result<(), DriveError> {
        if matches!(self.status, DriveStatus::Fault(_)) || matches!(self.phase, Phase::Down) {
            return self.stop_drives();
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
    pub(super) fn start_fault_reset(&mut self) -> Result<(), DriveError> {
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
    pub(super) fn fault_reset_blocking(&mut self) -> Result<(), DriveError> {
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

    /// A refused bring-up or enable: the drives stopped; a drive fault or a bus error is
    /// latched as the status, any other refusal (identity, configuration, a node that
    /// stayed silent or stuck) leaves the master disabled, to be brought up again.
    fn stop_after_refusal(&mut self, e: DriveError) {
        let _ = self.stop_drives();
        if matches!(e, DriveError::DriveFault { .. } | DriveError::Bus { .. }) {
            self.status = DriveStatus::Fault(e);
        }
    }

    /// [`CanMaster::disable`](super::CanMaster::disable)'s body, here so that [`Drop`] can use it
    /// too.
    pub(super) fn stop_drives(&mut self) -> Result<(), DriveError> {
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

    /// [`Drive::bring_up`](crate::Drive::bring_up): the blocking part of `dualvd serve`'s start (before the loop): every node heard,
    /// configured by SDO, NMT operational, then controlword shutdown until every
    /// statusword says *ready to switch on* (torque off; never operation enabled).
    pub(super) fn bring_up_blocking(&mut self) -> Result<(), DriveError> {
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
                self.stop_after_refusal(e);
            }
        }
        self.publish();
        r
    }
}
