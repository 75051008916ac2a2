//! `recover` on the control thread: reset the fault, enable, hold, move at low speed to the
//! target inside the box, with the pose check widened to the plan's corridor from the
//! moment the command is taken until the plate holds at the target (or the recovery ends
//! otherwise: a fault, a disable). Each step waits for the previous one over the periods
//! (the drives' reset and enable take periods on CAN); nothing here allocates or blocks.

use dualv_controller::QuinticMove;
use dualv_drivers::Drive;

use super::super::plan::{Ack, Mode, RecoverPlan, ServiceFault};
use super::{Motion, ServiceWork};
use dualv_runtime::control::FaultReason;

/// Where a recovery is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Stage {
    /// The drives are resetting (Fault until done).
    Reset,
    /// The drives are being enabled.
    Enable,
    /// Enabled: the measured pose is being captured as the held pose.
    Hold,
    /// Moving to the target.
    Move,
    /// A `stop` or `hold` braked the move outside the box: holding there, the corridor
    /// still accepted, until `recover` again (or a disable, or a fault).
    Interrupted,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Recovery {
    plan: RecoverPlan,
    stage: Stage,
}

impl<D: Drive> ServiceWork<D> {
    /// `recover`, taken at the start of a period in Idle, Fault, or Holding after an
    /// interrupted recovery.
    pub(super) fn act_recover(&mut self, plan: RecoverPlan, t: f64, cycle: u64) -> Ack {
        let interrupted = self.recovery.is_some_and(|r| r.stage == Stage::Interrupted);
        if self.mode == Mode::Holding && !interrupted {
            return Ack::WrongState(self.mode);
        }
        self.step.limits.corridor = Some(plan.corridor);
        let stage = match self.mode {
            Mode::Fault => match self.drive.request_fault_reset() {
                Ok(()) => {
                    self.resetting = true;
                    Stage::Reset
                }
                Err(_) => {
                    self.end_recovery();
                    return Ack::DriveFailed;
                }
            },
            Mode::Holding => {
                self.recovery = Some(Recovery {
                    plan,
                    stage: Stage::Hold,
                });
                self.start_recovery_move(t);
                return Ack::Taken;
            }
            _ => {
                if !self.request_recovery_enable(cycle) {
                    return Ack::DriveFailed;
                }
                Stage::Enable
            }
        };
        self.recovery = Some(Recovery { plan, stage });
        Ack::Taken
    }

    /// Asks the drives to enable (Enabling); `false` (and Fault) if they refuse.
    fn request_recovery_enable(&mut self, cycle: u64) -> bool {
        match self.drive.request_enable() {
            Ok(()) => {
                self.mode = Mode::Enabling;
                self.enable_taken = cycle;
                true
            }
            Err(e) => {
                self.enter_fault(ServiceFault::Safety(FaultReason::Drive(e)), cycle);
                false
            }
        }
    }

    /// From the held pose (at rest) to the target at the plan's speeds.
    fn start_recovery_move(&mut self, t: f64) {
        let Some(r) = self.recovery.as_mut() else {
            return;
        };
        let to = r.plan.corridor.to;
        let duration_s = QuinticMove::duration_for_speed(
            &self.hold,
            &to,
            r.plan.speed_m_s,
            r.plan.speed_rad_s,
            r.plan.min_duration_s,
        );
        r.stage = Stage::Move;
        self.motion = Motion::Move {
            quintic: QuinticMove {
                from: self.hold,
                to,
                duration_s,
            },
            t0: t,
        };
        self.mode = Mode::Moving;
    }

    /// The next step of a recovery, once this period's `read` and `poll_drive` have run.
    pub(super) fn advance_recovery(&mut self, t: f64, cycle: u64) {
        let Some(r) = self.recovery else {
            return;
        };
        match (r.stage, self.mode) {
            (Stage::Reset, Mode::Fault) if self.resetting => {}
            (Stage::Reset, Mode::Idle) => {
                if self.request_recovery_enable(cycle) {
                    self.set_stage(Stage::Enable);
                }
            }
            (Stage::Enable, Mode::Enabling) => {}
            (Stage::Enable, Mode::Holding) => self.set_stage(Stage::Hold),
            (Stage::Hold, Mode::Holding) if self.capture_hold => {}
            (Stage::Hold, Mode::Holding) => self.start_recovery_move(t),
            (Stage::Move, Mode::Moving | Mode::Stopping) => {}
            (Stage::Move | Stage::Interrupted, Mode::Holding) => {
                // At the target (inside the shrunk box), or braked by `stop`: the normal
                // limits as soon as the held pose is inside the box.
                let l = &self.step.limits;
                let inside = (0..3).all(|i| {
                    self.hold[i] >= l.workspace_min[i] && self.hold[i] <= l.workspace_max[i]
                });
                if inside {
                    self.end_recovery();
                } else {
                    self.set_stage(Stage::Interrupted);
                }
            }
            (Stage::Interrupted, Mode::Stopping) => {}
            // Anything else (a fault, a failed reset or enable, a disable): over.
            _ => self.end_recovery(),
        }
    }

    fn set_stage(&mut self, stage: Stage) {
        if let Some(r) = self.recovery.as_mut() {
            r.stage = stage;
        }
    }

    /// The corridor goes with the recovery: the box alone from now on.
    pub(super) fn end_recovery(&mut self) {
        self.recovery = None;
        self.step.limits.corridor = None;
    }
}
