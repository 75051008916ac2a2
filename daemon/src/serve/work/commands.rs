//! Taking the stop line's requests and the queued commands at the period boundary, and what
//! each command does to the service's mode.

use dualv_controller::Criteria;
use dualv_drivers::Drive;

use super::super::plan::{
    Ack, Command, CommandKind, Effect, Envelope, Mode, ServiceFault, allowed,
};
use super::super::status::{Outcome, StopTaken};
use super::super::stopline::{StopKind, superseded};
use super::{AfterBrake, AfterRamp, Experiment, Motion, ServiceWork, Stopping};
use dualv_runtime::control::FaultReason;

impl<D: Drive> ServiceWork<D> {
    /// The stop line, first thing in the period: an `estop` requested since the last one
    /// taken faults now (whatever the queue holds), then a `stop` brakes. Two loads when
    /// nothing is asked.
    pub(super) fn take_stops(&mut self, t: f64, cycle: u64) {
        let estop = self.stops.requested(StopKind::Estop);
        if estop > self.snap.estop_taken.seq {
            let ack = match allowed(CommandKind::Estop, self.mode) {
                Ok(Effect::Act) => {
                    self.enter_fault(ServiceFault::EmergencyStop, cycle);
                    Ack::Taken
                }
                Ok(Effect::NoOp) => Ack::NoOp,
                Err(_) => Ack::WrongState(self.mode),
            };
            self.snap.estop_taken = StopTaken {
                seq: estop,
                cycle,
                ack,
            };
        }
        let stop = self.stops.requested(StopKind::Stop);
        if stop > self.snap.stop_taken.seq {
            // During a controlled shutdown the motion is already braking to its end.
            let ack = match allowed(CommandKind::Stop, self.mode) {
                Ok(Effect::Act) if !self.exiting => self.act(Command::Stop, t, cycle),
                Ok(_) => Ack::NoOp,
                Err(_) => Ack::WrongState(self.mode),
            };
            self.snap.stop_taken = StopTaken {
                seq: stop,
                cycle,
                ack,
            };
        }
    }

    /// One command, at the start of the period.
    pub(super) fn take(&mut self, env: Envelope, t: f64, cycle: u64) {
        let moves = env.command.planned_from().is_some();
        let (estop, stop) = (self.snap.estop_taken.seq, self.snap.stop_taken.seq);
        let ack = if superseded(env.stamp, moves, estop, stop) {
            Ack::Superseded
        } else {
            match allowed(env.command.kind(), self.mode) {
                Err(_) => Ack::WrongState(self.mode),
                Ok(Effect::NoOp) => Ack::NoOp,
                Ok(Effect::Act) => self.act(env.command, t, cycle),
            }
        };
        self.snap.last_seq = env.seq;
        self.snap.last_ack = ack;
        self.snap.last_ack_cycle = cycle;
    }

    pub(super) fn act(&mut self, command: Command, t: f64, cycle: u64) -> Ack {
        if let Some(from) = command.planned_from()
            && from != self.hold
        {
            return Ack::Stale;
        }
        // A recovery braked outside the box: only `recover` moves on from there.
        if self.recovery.is_some() && command.planned_from().is_some() {
            return Ack::WrongState(self.mode);
        }
        match command {
            // Non-blocking: the drive steps toward operation enabled in the following
            // periods (`poll_drive`); the mock is there at once.
            Command::Enable => match self.drive.request_enable() {
                Ok(()) => {
                    self.mode = Mode::Enabling;
                    self.enable_taken = cycle;
                    Ack::Taken
                }
                Err(e) => {
                    self.enter_fault(ServiceFault::Safety(FaultReason::Drive(e)), cycle);
                    Ack::DriveFailed
                }
            },
            Command::Disable if self.mode == Mode::Enabling => {
                self.torque_off();
                Ack::Taken
            }
            Command::Disable => {
                self.stopping = Some(Stopping::Ramp {
                    t0: t,
                    then: AfterRamp::Idle,
                });
                self.mode = Mode::Stopping;
                Ack::Taken
            }
            Command::Hold | Command::Stop => {
                if self.experiment.is_some() {
                    self.ending = Some(Outcome::Stopped);
                }
                self.begin_brake(t, AfterBrake::Hold);
                Ack::Taken
            }
            Command::Estop => {
                self.enter_fault(ServiceFault::EmergencyStop, cycle);
                Ack::Taken
            }
            // Non-blocking: the drive resets in the following periods and ends torque
            // off, ready (never enabled); the service stays in Fault until it is done.
            Command::FaultReset => match self.drive.request_fault_reset() {
                Ok(()) => {
                    self.resetting = true;
                    Ack::Taken
                }
                Err(_) => Ack::DriveFailed,
            },
            Command::MoveTo(quintic) => {
                self.motion = Motion::Move { quintic, t0: t };
                self.mode = Mode::Moving;
                Ack::Taken
            }
            Command::Run(plan) => {
                let current = &self.step.controller;
                if plan.controller.kind() != current.kind()
                    || plan.controller.gains() != current.gains()
                {
                    // Another law or gain set: its own initial Θ̂, RISE's integral starting
                    // at the torque being applied (bumpless for the RISE laws).
                    self.step.controller = plan.controller;
                    self.step.controller.restart_feedback(self.last_torque);
                    self.snap.law = plan.controller.kind().code();
                    self.snap.gains_index = plan.gains_index;
                }
                self.experiment = Some(Experiment {
                    id: plan.experiment,
                    all: Criteria::default(),
                    first: Criteria::default(),
                    last: Criteria::default(),
                    window: plan.window_samples,
                    total: plan.total_samples,
                    samples: 0,
                    periods: 0,
                    trajectory_s: 0.0,
                });
                self.snap.experiment = plan.experiment;
                self.snap.experiment_duration_s =
                    plan.approach.duration_s + plan.trajectory.duration_s();
                self.motion = Motion::Run { plan, t0: t };
                self.mode = Mode::Running;
                Ack::Taken
            }
            Command::Recover(plan) => self.act_recover(plan, t, cycle),
        }
    }
}
