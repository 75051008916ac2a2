//! The service's control cycle: [`ServiceWork`], the [`CycleWork`] of `dualvd serve`.
//!
//! Every period: take the stop line's requests (estop first, then stop: [`StopLine`],
//! atomics only), then at most one command from the queue (at the period boundary), read
//! the drives, then by mode — `Idle`/`Fault`: FK and the checks for the status, zero torque
//! written, drives left disabled; `Holding`/`Moving`/`Running`/`Stopping`: the reference of
//! the mode, the shared [`ControlStep`] (checks, law, clamp), the drives written — publish
//! the status snapshot and send one record to the recorder. Allocation-, lock-, log- and
//! panic-free: the queue and the recorder ring are wait-free SPSC rings, the status a triple
//! buffer, commands are `Copy`.
//!
//! Bumpless switches (`docs/service.md`): every reference the modes hand over is C² at the
//! switch (quintics from the held pose at rest, the brake from the current desired
//! position, velocity and acceleration); the law's state is restarted from the measured
//! state only where the torque source changes (`enable`: from torque off; `run` with
//! another law or gain set: RISE's integral starts at the torque being applied). Θ̂ is kept,
//! except that a different law or gain set starts from its set's initial Θ̂.

use dualv_controller::{CartesianSample, Criteria, Joints, Pose, QuinticMove};
use dualv_drivers::{AXES, Drive, DriveError, Transition};

use super::plan::{Brake, Envelope, Mode, RunPlan, ServiceFault};
use super::status::{ExperimentEnd, Outcome, ServiceRecord, Snapshot};
use super::stopline::StopLine;
use dualv_runtime::control::sequencer::RunState;
use dualv_runtime::control::{ControlStep, FaultReason, SafetyChecks, TelemetryRecord};
use dualv_runtime::rt::triple::Writer;
use dualv_runtime::rt::{
    CycleContext, CycleOutcome, CycleWork, LoopExit, TelemetryProducer, monotonic_ns,
};

mod commands;
mod recovery;
mod reference;

/// Settings of the cycle.
#[derive(Debug, Clone, Copy)]
pub struct WorkSettings {
    pub rate_hz: f64,
    /// Brake duration of `stop` and torque ramp of `disable` and of a controlled exit (s).
    pub stop_ramp_s: f64,
    /// One CSV row every N periods.
    pub telemetry_every: u32,
    /// The box targets lie in (the workspace box shrunk by the margin), for clamping the
    /// brake's rest pose.
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    pub gains_index: u8,
}

// Inline, like `Command::Run`: the control thread neither allocates nor frees.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
enum Motion {
    None,
    Move { quintic: QuinticMove, t0: f64 },
    Run { plan: RunPlan, t0: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AfterBrake {
    Hold,
    RampThenExit,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AfterRamp {
    Idle,
    Exit,
}

#[derive(Debug, Clone, Copy)]
enum Stopping {
    Brake {
        brake: Brake,
        t0: f64,
        then: AfterBrake,
    },
    Ramp {
        t0: f64,
        then: AfterRamp,
    },
}

/// The criteria of the experiment in progress.
#[derive(Debug, Clone, Copy)]
struct Experiment {
    id: u32,
    all: Criteria,
    first: Criteria,
    last: Criteria,
    window: u64,
    total: u64,
    samples: u64,
    periods: u64,
    trajectory_s: f64,
}

/// What the mode asks of this period.
enum Reference {
    /// Torque on: this desired state, the law's torque times `scale`, telemetry `state`.
    Active {
        sample: CartesianSample,
        scale: f64,
        state: RunState,
        trajectory: bool,
    },
    /// Torque off (Idle or Fault), or the end of the process after a controlled stop.
    Off { exit: bool },
}

/// The robot's cycle under `dualvd serve`.
pub struct ServiceWork<D: Drive> {
    pub drive: D,
    step: ControlStep,
    settings: WorkSettings,
    period_s: f64,
    telemetry_every: u64,
    simulated_time: bool,
    first_deadline_ns: Option<i64>,
    mode: Mode,
    hold: Pose,
    capture_hold: bool,
    motion: Motion,
    stopping: Option<Stopping>,
    last_torque: Joints,
    fault: Option<(ServiceFault, u64)>,
    experiment: Option<Experiment>,
    pending_end: Option<ExperimentEnd>,
    /// How the experiment in progress will end once its stop (brake, ramp) is over: its
    /// folder holds the stop too.
    ending: Option<Outcome>,
    exiting: bool,
    /// The cycle an `enable` was taken (Enabling until the drives say enabled).
    enable_taken: u64,
    /// A fault reset is stepping in the drives (Fault until it is done).
    resetting: bool,
    /// A `recover` in progress (its corridor is in `step.limits` meanwhile).
    recovery: Option<recovery::Recovery>,
    commands: rtrb::Consumer<Envelope>,
    /// `estop` and `stop`: never behind the queue (`stopline`).
    stops: std::sync::Arc<StopLine>,
    status: Writer<Snapshot>,
    recorder: TelemetryProducer<ServiceRecord>,
    snap: Snapshot,
}

impl<D: Drive> std::fmt::Debug for ServiceWork<D> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServiceWork")
            .field("mode", &self.mode)
            .field("cycle", &self.snap.cycle)
            .finish_non_exhaustive()
    }
}

/// Largest |a − b| component.
fn step_size(a: &Joints, b: &Joints) -> f64 {
    (a - b).amax()
}

impl<D: Drive> ServiceWork<D> {
    /// `drive` is brought up but not enabled (torque off): the service starts Idle.
    pub fn new(
        drive: D,
        step: ControlStep,
        settings: WorkSettings,
        commands: rtrb::Consumer<Envelope>,
        stops: std::sync::Arc<StopLine>,
        status: Writer<Snapshot>,
        recorder: TelemetryProducer<ServiceRecord>,
    ) -> Self {
        let snap = Snapshot {
            law: step.controller.kind().code(),
            gains_index: settings.gains_index,
            ..Snapshot::default()
        };
        Self {
            simulated_time: drive.steps_simulated_time(),
            drive,
            step,
            period_s: 1.0 / settings.rate_hz,
            telemetry_every: u64::from(settings.telemetry_every.max(1)),
            settings,
            first_deadline_ns: None,
            mode: Mode::Idle,
            hold: Pose::zeros(),
            capture_hold: false,
            motion: Motion::None,
            stopping: None,
            last_torque: Joints::zeros(),
            fault: None,
            experiment: None,
            pending_end: None,
            ending: None,
            exiting: false,
            enable_taken: 0,
            resetting: false,
            recovery: None,
            commands,
            stops,
            status,
            recorder,
            snap,
        }
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The references advance one period per executed cycle (`--time-base cycles`).
    pub fn use_cycle_time(&mut self) {
        self.simulated_time = true;
    }

    /// The last snapshot published.
    pub fn snapshot(&self) -> &Snapshot {
        &self.snap
    }

    fn time_s(&mut self, ctx: &CycleContext) -> f64 {
        let first = *self.first_deadline_ns.get_or_insert(ctx.deadline_ns);
        if self.simulated_time {
            ctx.cycle as f64 * self.period_s
        } else {
            (ctx.deadline_ns - first) as f64 * 1e-9
        }
    }

    fn end_experiment(&mut self, outcome: Outcome) {
        self.ending = None;
        if let Some(e) = self.experiment.take() {
            self.pending_end = Some(ExperimentEnd {
                experiment: e.id,
                outcome,
                fault: self.fault.map(|f| f.0),
                all: e.all.summary(),
                first: e.first.summary(),
                last: e.last.summary(),
                theta_hat: self.step.controller.theta_hat().into(),
                rise_integral_max_nm: self.step.controller.rise_integral().amax(),
                trajectory_s: e.trajectory_s,
                periods: e.periods,
            });
            self.snap.experiment = 0;
        }
    }

    /// Zero torque and drives disabled, now; the reason kept; Fault until `fault-reset`.
    fn enter_fault(&mut self, reason: ServiceFault, cycle: u64) {
        let _ = self.drive.write(&[0.0; AXES]);
        let _ = dualv_drivers::drive::disable(&mut self.drive);
        self.last_torque = Joints::zeros();
        self.mode = Mode::Fault;
        self.motion = Motion::None;
        self.stopping = None;
        self.capture_hold = false;
        self.resetting = false;
        self.end_recovery();
        self.fault = Some((reason, cycle));
        let outcome = match reason {
            ServiceFault::EmergencyStop => Outcome::EmergencyStop,
            ServiceFault::Safety(_) => Outcome::Fault,
        };
        self.end_experiment(outcome);
    }

    /// Torque off and drives back to torque-off-ready without a fault (end of a ramp,
    /// cancelled enable, immediate exit): `request_disable` keeps the drives
    /// communicating, so the encoders are still read in Idle.
    fn torque_off(&mut self) {
        if self.experiment.is_some() {
            let outcome = self.ending.unwrap_or(Outcome::Shutdown);
            self.end_experiment(outcome);
        }
        let _ = self.drive.write(&[0.0; AXES]);
        let _ = self.drive.request_disable();
        self.end_recovery();
        self.last_torque = Joints::zeros();
        self.motion = Motion::None;
        self.stopping = None;
        if self.mode != Mode::Fault {
            self.mode = Mode::Idle;
        }
    }

    /// The desired state of the current motion at `t` (the held pose otherwise).
    fn motion_sample(&self, t: f64) -> CartesianSample {
        match self.motion {
            Motion::None => CartesianSample::at_rest(self.hold),
            Motion::Move { quintic, t0 } => quintic.sample(t - t0),
            Motion::Run { plan, t0 } => {
                let rel = t - t0;
                if rel < plan.approach.duration_s {
                    plan.approach.sample(rel)
                } else {
                    plan.trajectory.sample(rel - plan.approach.duration_s)
                }
            }
        }
    }

    fn begin_brake(&mut self, t: f64, then: AfterBrake) {
        let now = self.motion_sample(t);
        let brake = Brake::new(
            &now,
            self.settings.stop_ramp_s,
            &self.settings.workspace_min,
            &self.settings.workspace_max,
        );
        self.motion = Motion::None;
        self.stopping = Some(Stopping::Brake { brake, t0: t, then });
        self.mode = Mode::Stopping;
    }

    /// The first SIGTERM/SIGINT: a controlled stop, then the end of the loop.
    fn begin_shutdown(&mut self, t: f64) {
        self.snap.shutting_down = true;
        match self.mode {
            Mode::Holding => {
                self.stopping = Some(Stopping::Ramp {
                    t0: t,
                    then: AfterRamp::Exit,
                });
                self.mode = Mode::Stopping;
            }
            Mode::Moving | Mode::Running => {
                if self.experiment.is_some() {
                    self.ending = Some(Outcome::Shutdown);
                }
                self.begin_brake(t, AfterBrake::RampThenExit);
            }
            Mode::Stopping => match self.stopping {
                Some(Stopping::Brake { brake, t0, .. }) => {
                    if self.experiment.is_some() {
                        self.ending = Some(Outcome::Shutdown);
                    }
                    self.stopping = Some(Stopping::Brake {
                        brake,
                        t0,
                        then: AfterBrake::RampThenExit,
                    });
                }
                Some(Stopping::Ramp { t0, .. }) => {
                    self.stopping = Some(Stopping::Ramp {
                        t0,
                        then: AfterRamp::Exit,
                    });
                }
                None => {}
            },
            Mode::Enabling => self.torque_off(),
            Mode::Idle | Mode::Fault => {}
        }
    }

    /// The drives have reached operation enabled: hold the pose measured in this period.
    fn enabled(&mut self, cycle: u64) {
        self.mode = Mode::Holding;
        self.capture_hold = true;
        self.step.controller.restart_feedback(Joints::zeros());
        self.snap.enable_periods =
            u32::try_from(cycle.saturating_sub(self.enable_taken) + 1).unwrap_or(u32::MAX);
    }

    /// A pending enable or fault reset, after this period's `read` stepped it.
    fn poll_drive(&mut self, cycle: u64) {
        if self.mode == Mode::Enabling {
            match self.drive.poll_transition() {
                Ok(Transition::Done) => self.enabled(cycle),
                Ok(Transition::Pending) => {}
                Err(e) => self.enter_fault(ServiceFault::Safety(FaultReason::Drive(e)), cycle),
            }
        } else if self.resetting {
            match self.drive.poll_transition() {
                Ok(Transition::Done) => {
                    self.resetting = false;
                    self.fault = None;
                    self.mode = Mode::Idle;
                }
                Ok(Transition::Pending) => {}
                Err(e) => {
                    self.resetting = false;
                    self.fault = Some((ServiceFault::Safety(FaultReason::Drive(e)), cycle));
                }
            }
        }
    }

    /// Torque off: FK and the checks for the status; a failed check faults (from Idle).
    fn idle_period(&mut self, q: &Joints, cycle: u64, record: &mut TelemetryRecord) {
        let limits = self.step.limits;
        self.snap.pose_valid = false;
        let checked = limits.check_feedback(q).and_then(|()| {
            let fk = self
                .step
                .kin
                .forward(q)
                .map_err(|_| FaultReason::Kinematics)?;
            self.snap.pose = fk.pose.into();
            self.snap.pose_valid = true;
            limits.check_pose(&fk.pose, fk.consistency_residual_m)
        });
        record.pose = self.snap.pose;
        let write = self.drive.write(&[0.0; AXES]);
        if matches!(self.mode, Mode::Idle | Mode::Enabling) {
            if let Err(reason) = checked {
                self.enter_fault(ServiceFault::Safety(reason), cycle);
            } else if let Err(e) = write
                && e != DriveError::NotEnabled
            {
                self.enter_fault(ServiceFault::Safety(FaultReason::Drive(e)), cycle);
            }
        }
        self.last_torque = Joints::zeros();
    }

    fn publish(&mut self, record: &TelemetryRecord, started_ns: i64) {
        let s = &mut self.snap;
        s.cycle = record.cycle + 1;
        s.t_s = record.t_s;
        s.mode = self.mode;
        s.fault = self.fault.map(|f| f.0);
        s.fault_cycle = self.fault.map_or(0, |f| f.1);
        s.q_rad = record.q_rad;
        s.tau_nm = record.tau_nm;
        s.pose_desired = record.pose_desired;
        s.theta_hat = self.step.controller.theta_hat().into();
        s.hold_pose = self.hold.into();
        s.approaching = record.state == RunState::Approach as u8;
        s.resetting = self.resetting;
        s.recovering = self.recovery.is_some();
        s.telemetry_dropped = self.recorder.dropped();
        let compute_us = (monotonic_ns() - started_ns) as f32 * 1e-3;
        s.compute_last_us = compute_us;
        if compute_us > s.compute_max_us {
            s.compute_max_us = compute_us;
        }
        self.status.publish(*s);
    }

    /// The period's record to the recorder, then an experiment's end if one is waiting
    /// (so the period that ended it is the last row of its telemetry).
    fn send(&mut self, record: TelemetryRecord, csv: bool) {
        let experiment = self
            .experiment
            .map(|e| e.id)
            .or(self.pending_end.map(|e| e.experiment))
            .unwrap_or(0);
        if experiment != 0 || csv {
            self.recorder.push(ServiceRecord::Cycle {
                record,
                experiment,
                csv,
            });
        }
        if let Some(end) = self.pending_end
            && self.recorder.push(ServiceRecord::End(end))
        {
            self.pending_end = None;
        }
    }
}

impl<D: Drive> Drop for ServiceWork<D> {
    /// Whatever happens to the loop, the drives do not stay enabled.
    fn drop(&mut self) {
        let _ = dualv_drivers::drive::disable(&mut self.drive);
    }
}

impl<D: Drive + 'static> CycleWork for ServiceWork<D> {
    type Record = ();

    fn cycle(&mut self, ctx: &CycleContext) -> CycleOutcome<()> {
        let started_ns = monotonic_ns();
        let t = self.time_s(ctx);
        let mode_before = self.mode;
        let torque_before = self.last_torque;
        let law_before = (self.snap.law, self.snap.gains_index);
        let mut record = self.open_record(ctx, t);

        // Before the signals and the queue: nothing delays an estop or a stop.
        self.take_stops(t, ctx.cycle);
        if ctx.stop_requests >= 2 {
            // A second signal: zero torque at once, and out.
            self.torque_off();
            record.state = self.mode.run_state() as u8;
            self.publish(&record, started_ns);
            self.send(record, true);
            return CycleOutcome::stop(self.mode.run_state(), None);
        }
        if ctx.stop_requests == 1 && !self.exiting {
            self.exiting = true;
            self.begin_shutdown(t);
        }
        if !self.exiting
            && let Ok(env) = self.commands.pop()
        {
            self.take(env, t, ctx.cycle);
        }

        let feedback = match self.drive.read() {
            Ok(f) => Some(f),
            Err(e) => {
                if self.mode != Mode::Fault {
                    self.enter_fault(ServiceFault::Safety(FaultReason::Drive(e)), ctx.cycle);
                }
                None
            }
        };
        self.poll_drive(ctx.cycle);
        self.advance_recovery(t, ctx.cycle);
        let mut exit = false;
        match feedback {
            None => {
                let _ = self.drive.write(&[0.0; AXES]);
                self.last_torque = Joints::zeros();
            }
            Some(feedback) => exit = self.measured_period(&feedback, t, ctx.cycle, &mut record),
        }
        if self.mode == Mode::Fault {
            record.tau_nm = [0.0; AXES];
        }
        if matches!(self.mode, Mode::Fault | Mode::Idle | Mode::Enabling) {
            record.state = self.mode.run_state() as u8;
        }
        record.fault = self.fault.map_or(0, |f| f.0.code());
        if let Some(e) = self.experiment.as_mut() {
            e.periods += 1;
        }
        let switched = self.count_switch(mode_before, law_before, &torque_before);
        record.compute_us = (monotonic_ns() - started_ns) as f32 * 1e-3;
        self.publish(&record, started_ns);
        let csv = ctx.cycle.is_multiple_of(self.telemetry_every)
            || self.mode == Mode::Stopping
            || switched;
        self.send(record, csv);
        let state = self.mode.run_state();
        if exit || (self.exiting && matches!(self.mode, Mode::Idle | Mode::Enabling | Mode::Fault))
        {
            CycleOutcome::stop(state, None)
        } else {
            CycleOutcome::cont(state, None)
        }
    }

    fn on_exit(&mut self, _exit: LoopExit) -> Option<()> {
        // Whatever ended the loop (a stop timeout, an immediate stop): nothing stays enabled.
        self.torque_off();
        self.snap.mode = self.mode;
        self.status.publish(self.snap);
        // The experiment's end must reach the recorder (outside the timed loop: may wait).
        for _ in 0..1000 {
            match self.pending_end {
                Some(end) if !self.recorder.push(ServiceRecord::End(end)) => {
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                _ => break,
            }
        }
        self.pending_end = None;
        None
    }
}

impl<D: Drive> ServiceWork<D> {
    /// This period's record as far as it is known at its start (time, wake latency, law,
    /// overruns), the status's latency and overrun counters updated.
    fn open_record(&mut self, ctx: &CycleContext, t: f64) -> TelemetryRecord {
        self.snap.overruns += u64::from(ctx.overrun);
        self.snap.skipped_periods += ctx.skipped_periods;
        let wake_us = ctx.wake_latency_ns as f32 * 1e-3;
        if wake_us > self.snap.wake_latency_max_us {
            self.snap.wake_latency_max_us = wake_us;
        }
        TelemetryRecord {
            cycle: ctx.cycle,
            t_s: t,
            wake_latency_us: wake_us,
            law: self.snap.law,
            gain_set: self.snap.gains_index,
            overruns: u32::try_from(self.snap.overruns).unwrap_or(u32::MAX),
            ..TelemetryRecord::default()
        }
    }

    /// A period with feedback: the held pose captured if `enable` asked for it, then the
    /// mode's reference tracked (or the idle period). Returns whether the loop may end.
    fn measured_period(
        &mut self,
        feedback: &dualv_drivers::JointFeedback,
        t: f64,
        cycle: u64,
        record: &mut TelemetryRecord,
    ) -> bool {
        let mut exit = false;
        record.q_rad = feedback.position_rad;
        let q = Joints::from(feedback.position_rad);
        if self.capture_hold {
            // `enable`: hold the pose measured in this period.
            self.capture_hold = false;
            match self.step.kin.forward(&q) {
                Ok(fk) => self.hold = fk.pose,
                Err(_) => {
                    self.enter_fault(ServiceFault::Safety(FaultReason::Kinematics), cycle);
                }
            }
        }
        match self.reference(t) {
            Reference::Off { exit: e } => {
                exit = e;
                self.idle_period(&q, cycle, record);
            }
            Reference::Active {
                sample,
                scale,
                state,
                trajectory,
            } => {
                record.state = state as u8;
                record.pose_desired = sample.pose.into();
                self.active_period(feedback, &sample, scale, trajectory, record);
            }
        }
        exit
    }

    /// Counts a mode or law switch and its torque step (the bumpless bound), or the
    /// largest step while holding. Returns whether this period switched.
    fn count_switch(
        &mut self,
        mode_before: Mode,
        law_before: (u8, u8),
        torque_before: &Joints,
    ) -> bool {
        let switched =
            self.mode != mode_before || (self.snap.law, self.snap.gains_index) != law_before;
        let jump = step_size(&self.last_torque, torque_before);
        if switched {
            // estop and faults cut the torque on purpose: not a bumpless switch.
            if self.mode != Mode::Fault {
                self.snap.switches += 1;
                self.snap.last_switch_step_nm = jump;
                if jump > self.snap.max_switch_step_nm {
                    self.snap.max_switch_step_nm = jump;
                }
            }
        } else if self.mode == Mode::Holding && jump > self.snap.max_hold_step_nm {
            self.snap.max_hold_step_nm = jump;
        }
        switched
    }
}

impl<D: Drive> ServiceWork<D> {
    /// Torque on: the law on the mode's reference, scaled, written; criteria of a run.
    fn active_period(
        &mut self,
        feedback: &dualv_drivers::JointFeedback,
        sample: &CartesianSample,
        scale: f64,
        trajectory: bool,
        record: &mut TelemetryRecord,
    ) {
        let cycle = record.cycle;
        let output = match self
            .step
            .period(&mut self.drive, feedback, sample, scale, Some(record))
        {
            Ok(p) => p.out,
            Err(e) => {
                self.enter_fault(ServiceFault::Safety(e.reason()), cycle);
                return;
            }
        };
        let torque = output.torque_nm;
        self.last_torque = torque;
        self.snap.pose = output.pose.into();
        self.snap.pose_valid = true;
        if trajectory && let Some(e) = self.experiment.as_mut() {
            e.all.add(&sample.pose, &output.pose, &torque);
            if e.samples < e.window {
                e.first.add(&sample.pose, &output.pose, &torque);
            }
            if e.samples >= e.total.saturating_sub(e.window) {
                e.last.add(&sample.pose, &output.pose, &torque);
            }
            e.samples += 1;
        }
    }
}
