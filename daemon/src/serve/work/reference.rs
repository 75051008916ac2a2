//! The reference of the mode each period (hold, move, run, brake, ramp), with the mode
//! changes that happen at its end.

use dualv_controller::CartesianSample;
use dualv_drivers::Drive;

use super::super::plan::Mode;
use super::super::status::Outcome;
use super::{AfterBrake, AfterRamp, Motion, Reference, ServiceWork, Stopping};
use dualv_runtime::control::sequencer::RunState;

impl<D: Drive> ServiceWork<D> {
    /// The reference of the mode at `t`, with the mode changes that happen at `t`.
    pub(super) fn reference(&mut self, t: f64) -> Reference {
        let held = |pose| Reference::Active {
            sample: CartesianSample::at_rest(pose),
            scale: 1.0,
            state: RunState::Holding,
            trajectory: false,
        };
        match self.mode {
            Mode::Idle | Mode::Enabling | Mode::Fault => Reference::Off { exit: false },
            Mode::Holding => held(self.hold),
            Mode::Moving => match self.motion {
                Motion::Move { quintic, t0 } if t - t0 < quintic.duration_s => Reference::Active {
                    sample: quintic.sample(t - t0),
                    scale: 1.0,
                    state: RunState::Moving,
                    trajectory: false,
                },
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
            },
            Mode::Running => {
                let Motion::Run { plan, t0 } = self.motion else {
                    self.mode = Mode::Holding;
                    return held(self.hold);
                };
                let rel = t - t0;
                self.snap.experiment_elapsed_s = rel;
                if rel < plan.approach.duration_s {
                    return Reference::Active {
                        sample: plan.approach.sample(rel),
                        scale: 1.0,
                        state: RunState::Approach,
                        trajectory: false,
                    };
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
            Mode::Stopping => match self.stopping {
                Some(Stopping::Brake { brake, t0, then }) => {
                    if t - t0 < brake.duration_s {
                        return Reference::Active {
                            sample: brake.sample(t - t0),
                            scale: 1.0,
                            state: RunState::Stopping,
                            trajectory: false,
                        };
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
                            Reference::Active {
                                sample: CartesianSample::at_rest(self.hold),
                                scale: 1.0,
                                state: RunState::Stopping,
                                trajectory: false,
                            }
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
            },
        }
    }
}
