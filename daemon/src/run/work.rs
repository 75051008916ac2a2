//! `dualvd run`: the control cycle on the real-time loop.
//!
//! [`ControlWork`] is the [`CycleWork`] of the robot: every period it reads the drives,
//! samples the sequencer (hold → approach → trajectory → stop), runs the shared
//! [`ControlStep`] (safety checks, law, clamp), scales the torque during a controlled
//! stop, writes the drives and emits one fixed-size telemetry record. Any fault — a check,
//! a drive error, a non-finite value — zeroes the torque and disables the drives in the
//! same cycle, records the reason, and ends the loop in `Fault`.
//!
//! The drives are enabled in [`CycleWork::on_start`], on the control thread, once the
//! ring, the logger, the thread and its stack exist: nothing is allocated after the
//! drives are enabled. Whatever ends the loop, [`CycleWork::on_exit`] writes zero torque,
//! disables the drives and, when the loop was cut short (stop timeout, immediate stop),
//! returns the final `Disabled` record with zero torque; the `Drop` guard does the same
//! writes if the thread unwinds.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
#[cfg(feature = "fault-injection")]
use std::sync::atomic::Ordering;

use dualv_controller::Joints;
use dualv_drivers::{AXES, Drive};

use dualv_runtime::control::sequencer::{RunState, Sequencer};
use dualv_runtime::control::{ControlStep, FaultReason, TelemetryRecord};
use dualv_runtime::rt::{
    CycleContext, CycleOutcome, CycleWork, LoopExit, RtThreadInfo, monotonic_ns,
};

/// Test hooks that break the law on purpose (simulation and tests only). The cycle reads
/// them only with the cargo feature `fault-injection` (on by default; off in the service
/// build).
#[derive(Debug, Default)]
pub struct LawSabotage {
    /// From now on the law's torque on axis 1 is NaN (a "deliberately broken law").
    pub nan_torque: AtomicBool,
    /// The next cycle panics (a bug in the control thread, for the tests of what a panic
    /// leaves behind).
    pub panic: AtomicBool,
}

/// Where a fault happened, kept for the report after the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultEvent {
    pub cycle: u64,
    pub t_s: f64,
    pub reason: FaultReason,
}

/// The robot's cycle work over any [`Drive`].
#[derive(Debug)]
pub struct ControlWork<D: Drive> {
    pub drive: D,
    step: ControlStep,
    sequencer: Sequencer,
    state: RunState,
    first_deadline_ns: Option<i64>,
    telemetry_every: u64,
    stop_seen: bool,
    last_torque: Joints,
    // Read only by the test hooks (cargo feature `fault-injection`); the service build
    // compiles them out of the cycle.
    #[cfg_attr(not(feature = "fault-injection"), allow(dead_code))]
    sabotage: Arc<LawSabotage>,
    simulated_time: bool,
    /// The drives are enabled (by `on_start`).
    enabled: bool,
    /// The last cycle's record (for the final record when the loop is cut short).
    last_record: TelemetryRecord,
    pub fault: Option<FaultEvent>,
    /// Cycles spent in each phase, for the report.
    pub running_cycles: u64,
    /// Telemetry `law` and `gain_set` codes, and the running overrun count.
    law_code: u8,
    gain_set: u8,
    overruns: u32,
}

impl<D: Drive> ControlWork<D> {
    /// `drive` is enabled by `on_start`, which also re-plans `sequencer` from the pose
    /// measured then.
    pub fn new(
        drive: D,
        step: ControlStep,
        sequencer: Sequencer,
        telemetry_every: u32,
        sabotage: Arc<LawSabotage>,
    ) -> Self {
        let law_code = step.controller.kind().code();
        Self {
            simulated_time: drive.steps_simulated_time(),
            drive,
            step,
            sequencer,
            state: RunState::Enabled,
            first_deadline_ns: None,
            telemetry_every: u64::from(telemetry_every.max(1)),
            stop_seen: false,
            last_torque: Joints::zeros(),
            sabotage,
            enabled: false,
            last_record: TelemetryRecord::default(),
            fault: None,
            running_cycles: 0,
            law_code,
            gain_set: 0,
            overruns: 0,
        }
    }

    /// The gain set's index in the configuration's sorted `[gains.*]` names (telemetry).
    pub fn set_gain_set_index(&mut self, index: u8) {
        self.gain_set = index;
    }

    /// The sequencer (its plan is final once `on_start` has run).
    pub fn sequencer(&self) -> &Sequencer {
        &self.sequencer
    }

    /// Advance the reference by one period per executed cycle (see `RunOptions::cycle_time`).
    pub fn use_cycle_time(&mut self) {
        self.simulated_time = true;
    }

    pub fn state(&self) -> RunState {
        self.state
    }

    /// Zero torque, drives disabled, reason kept: the same cycle as the detection.
    fn enter_fault(
        &mut self,
        cycle: u64,
        t_s: f64,
        reason: FaultReason,
        record: &mut TelemetryRecord,
    ) {
        let _ = self.drive.write(&[0.0; AXES]);
        let _ = self.drive.disable();
        self.last_torque = Joints::zeros();
        self.state = RunState::Fault;
        self.fault = Some(FaultEvent { cycle, t_s, reason });
        record.state = RunState::Fault as u8;
        record.fault = reason.code();
        record.tau_nm = [0.0; AXES];
    }

    fn finish(&mut self, state: RunState) {
        let _ = self.drive.write(&[0.0; AXES]);
        let _ = self.drive.disable();
        self.last_torque = Joints::zeros();
        self.state = state;
    }
}

impl<D: Drive> Drop for ControlWork<D> {
    /// Whatever happens to the loop (a panic of the control thread, a real-time set-up
    /// that failed before the first cycle), the drives get zero torque and do not stay
    /// enabled.
    fn drop(&mut self) {
        if self.enabled {
            let _ = self.drive.write(&[0.0; AXES]);
        }
        let _ = self.drive.disable();
    }
}

impl<D: Drive + 'static> CycleWork for ControlWork<D> {
    type Record = TelemetryRecord;

    /// Enable the drives, read the measured pose, plan hold → approach → trajectory from it.
    fn on_start(&mut self, _thread: &RtThreadInfo) -> Result<(), String> {
        self.drive
            .enable()
            .map_err(|e| format!("cannot enable the drives: {e}"))?;
        self.enabled = true;
        let first = self
            .drive
            .read()
            .map_err(|e| format!("first drive reading failed: {e}"))?;
        let measured = self
            .step
            .kin
            .forward(&Joints::from(first.position_rad))
            .map_err(|e| format!("the measured joints have no forward kinematics: {e}"))?;
        self.sequencer.replan_from(measured.pose);
        self.last_record.q_rad = first.position_rad;
        self.last_record.pose = measured.pose.into();
        tracing::info!(
            "drives enabled at the measured pose ({:.2} mm, {:.2} mm, {:.3}°): hold, approach {:.2} s, then the trajectory",
            measured.pose.x * 1e3,
            measured.pose.y * 1e3,
            measured.pose.z.to_degrees(),
            self.sequencer.approach_duration_s()
        );
        Ok(())
    }

    fn cycle(&mut self, ctx: &CycleContext) -> CycleOutcome<TelemetryRecord> {
        let started_ns = monotonic_ns();
        let first = *self.first_deadline_ns.get_or_insert(ctx.deadline_ns);
        self.overruns = self.overruns.saturating_add(u32::from(ctx.overrun));
        let t_s = if self.simulated_time {
            // The mock plant moved one period per executed cycle, stalls or not.
            ctx.cycle as f64 * ctx.period_ns as f64 * 1e-9
        } else {
            (ctx.deadline_ns - first) as f64 * 1e-9
        };
        let mut record = TelemetryRecord {
            cycle: ctx.cycle,
            t_s,
            wake_latency_us: ctx.wake_latency_ns as f32 * 1e-3,
            law: self.law_code,
            gain_set: self.gain_set,
            overruns: self.overruns,
            ..TelemetryRecord::default()
        };
        let log_this = ctx.cycle.is_multiple_of(self.telemetry_every);

        #[cfg(feature = "fault-injection")]
        if self.sabotage.panic.load(Ordering::Relaxed) {
            panic!("injected panic in the control cycle (test hook --inject-fault panic)");
        }
        if ctx.stop_requests >= 2 {
            // Second signal: stop at once with zero torque.
            self.finish(RunState::Disabled);
            record.state = RunState::Disabled as u8;
            record.q_rad = self.last_record.q_rad;
            record.pose = self.last_record.pose;
            record.compute_us = (monotonic_ns() - started_ns) as f32 * 1e-3;
            return CycleOutcome::stop(RunState::Disabled, Some(record));
        }
        if ctx.stop_requests == 1 && !self.stop_seen {
            self.stop_seen = true;
            self.sequencer.request_stop(t_s);
        }

        let feedback = match self.drive.read() {
            Ok(f) => f,
            Err(e) => {
                self.enter_fault(ctx.cycle, t_s, FaultReason::Drive(e), &mut record);
                return CycleOutcome::stop(RunState::Fault, Some(record));
            }
        };
        record.q_rad = feedback.position_rad;
        let sample = self.sequencer.sample(t_s);
        if sample.state == RunState::Disabled {
            self.finish(RunState::Disabled);
            record.state = RunState::Disabled as u8;
            record.pose = match self.step.kin.forward(&Joints::from(feedback.position_rad)) {
                Ok(fk) => fk.pose.into(),
                Err(_) => self.last_record.pose,
            };
            record.pose_desired = sample.desired.pose.into();
            record.compute_us = (monotonic_ns() - started_ns) as f32 * 1e-3;
            return CycleOutcome::stop(RunState::Disabled, Some(record));
        }
        let state_changed = sample.state != self.state;
        self.state = sample.state;
        record.state = sample.state as u8;
        record.pose_desired = sample.desired.pose.into();
        #[cfg(feature = "fault-injection")]
        if self.sabotage.nan_torque.load(Ordering::Relaxed) {
            // Test hook: the law "returns" NaN; the safety clamp must catch it.
            let mut nan = self.last_torque;
            nan[0] = f64::NAN;
            if let Err(reason) = self.step.limits.clamp_torque(&nan) {
                self.enter_fault(ctx.cycle, t_s, reason, &mut record);
                return CycleOutcome::stop(RunState::Fault, Some(record));
            }
        }
        let torque = match self.step.period(
            &mut self.drive,
            &feedback,
            &sample.desired,
            sample.torque_scale,
            Some(&mut record),
        ) {
            Ok(p) => p.out.torque_nm,
            Err(e) => {
                self.enter_fault(ctx.cycle, t_s, e.reason(), &mut record);
                return CycleOutcome::stop(RunState::Fault, Some(record));
            }
        };
        self.last_torque = torque;
        if sample.state == RunState::Running {
            self.running_cycles += 1;
        }
        let stopping = sample.state == RunState::Stopping;
        record.compute_us = (monotonic_ns() - started_ns) as f32 * 1e-3;
        self.last_record = record;
        let keep = log_this || stopping || state_changed;
        CycleOutcome::cont(sample.state, keep.then_some(record)).critical_if(state_changed)
    }

    /// Whatever ended the loop: zero torque, drives disabled. A loop cut short (stop
    /// timeout, immediate stop) left the work mid-state: its final record says `Disabled`
    /// with zero torque, at the last measured joints.
    fn on_exit(&mut self, _exit: LoopExit) -> Option<TelemetryRecord> {
        let _ = self.drive.write(&[0.0; AXES]);
        let _ = self.drive.disable();
        self.last_torque = Joints::zeros();
        if matches!(self.state, RunState::Disabled | RunState::Fault) || !self.enabled {
            return None;
        }
        self.state = RunState::Disabled;
        Some(TelemetryRecord {
            cycle: self.last_record.cycle + 1,
            state: RunState::Disabled as u8,
            tau_nm: [0.0; AXES],
            compute_us: 0.0,
            wake_latency_us: 0.0,
            ..self.last_record
        })
    }
}
