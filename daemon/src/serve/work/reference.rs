//! The reference of the mode each period (hold, move, run, brake, ramp), with the mode
//! changes that happen at its end.

use dualv_controller::CartesianSample;
use dualv_drivers::Drive;

use super::super::plan::Mode;
use super::super::status::Outcome;
use super::{AfterBrake, AfterRamp, Motion, Reference, ServiceWork, Stopping};
use dualv_runtime::control::sequencer::RunState;

/// The torque-on reference of `state`, not part of a trajectory, at full scale.
fn active(sample: CartesianSample, state: RunState) -> Reference {
    Reference::Active {
        sample,
        scale: 1.0,
        state,
        trajectory: false,
    }
}

/// Holding `pose` at rest.
fn held(pose: dualv_controller::Pose) -> Reference {
    active(CartesianSample::at_rest(pose), RunState::Holding)
}

impl<D: Drive> ServiceWork<D> {
    /// The reference of the mode at `t`, with the mode changes that happen at `t`.
    pub(super) fn reference(&mut self, t: f64) -> Reference {
        match self.mode {
            Mode::Idle | Mode::Enabling | Mode::Fault => Reference::Off { exit: false },
            Mode::Holding => held(self.hold),
            Mode::Moving => self.move_reference(t),
            Mode::Running => self.run_reference(t),
            Mode::Stopping => self.stop_reference(t),
        }
    }

    /// Along a `move-to`'s quintic; holding its end once done.
    fn move_reference(&mut self, t: f64) -> Reference {
        match self.motion {
            Motion::Move { quintic, t0 } if t - t0 < quintic.duration_s => {
                active(quintic.sample(t - t0), RunState::Moving)
            }
            Motion::Move { quintic, .. } => {
                self.hold = quintic.to;
                self.motion = Motion::None;
                self.mode = Mode::Holding;
                held(self.hold)
            }
            _ => {
                self.mode = Mode::Holding;
                held(self.hold)
            }
        }
    }

    /// An experiment: the approach, the trajectory, then its end (completed) and holding
    /// the trajectory's last pose.
    fn run_reference(&mut self, t: f64) -> Reference {
        let Motion::Run { plan, t0 } = self.motion else {
            self.mode = Mode::Holding;
            return held(self.hold);
        };
        let rel = t - t0;
        self.snap.experiment_elapsed_s = rel;
        if rel < plan.approach.duration_s {
            return active(plan.approach.sample(rel), RunState::Approach);
        }
        let tt = rel - plan.approach.duration_s;
        if tt < plan.trajectory.duration_s() {
            if let Some(e) = self.experiment.as_mut() {
                e.trajectory_s = tt;
            }
            return Reference::Active {
                sample: plan.trajectory.sample(tt),
                scale: 1.0,
                state: RunState::Running,
                trajectory: true,
            };
        }
        if let Some(e) = self.experiment.as_mut() {
            e.trajectory_s = plan.trajectory.duration_s();
        }
        self.end_experiment(Outcome::Completed);
        self.hold = plan.trajectory.end();
        self.motion = Motion::None;
        self.mode = Mode::Holding;
        held(self.hold)
    }

    /// A stop: the brake to rest, then holding (or the torque ramp before exiting), the
    /// ramp's scale falling to zero, then torque off.
    fn stop_reference(&mut self, t: f64) -> Reference {
        match self.stopping {
            Some(Stopping::Brake { brake, t0, then }) => {
                if t - t0 < brake.duration_s {
                    return active(brake.sample(t - t0), RunState::Stopping);
                }
                self.hold = brake.to;
                match then {
                    AfterBrake::Hold => {
                        if let Some(outcome) = self.ending {
                            self.end_experiment(outcome);
                        }
                        self.stopping = None;
                        self.mode = Mode::Holding;
                        held(self.hold)
                    }
                    AfterBrake::RampThenExit => {
                        self.stopping = Some(Stopping::Ramp {
                            t0: t,
                            then: AfterRamp::Exit,
                        });
                        active(CartesianSample::at_rest(self.hold), RunState::Stopping)
                    }
                }
            }
            Some(Stopping::Ramp { t0, then }) => {
                let ramp = self.settings.stop_ramp_s;
                let scale = if ramp > 0.0 {
                    1.0 - (t - t0) / ramp
                } else {
                    0.0
                };
                if scale > 0.0 {
                    return Reference::Active {
                        sample: CartesianSample::at_rest(self.hold),
                        scale,
                        state: RunState::Stopping,
                        trajectory: false,
                    };
                }
                self.torque_off();
                Reference::Off {
                    exit: then == AfterRamp::Exit,
                }
            }
            None => {
                self.mode = Mode::Holding;
                held(self.hold)
            }
        }
    }
}
