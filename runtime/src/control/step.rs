//! One control period, the same in the real-time loop, the service, the offline
//! scheduler and the configuration screen: desired sample → reference → measured joints →
//! checks → law → torque clamp → scale → drive written ([`ControlStep::period`]).
//! Allocation-free and panic-free; every failure is a [`FaultReason`].

use dualv_controller::{
    CartesianSample, Controller, Joints, Kinematics, KinematicsError, LawOutput, Pose,
    ReferenceState,
};
use dualv_drivers::{Drive, DriveError, JointFeedback};

use super::record::TelemetryRecord;
use super::safety::{FaultReason, SafetyChecks, SafetyLimits};

/// What a successful period produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutput {
    /// Torque to command, clamped to the limit (N·m).
    pub torque_nm: Joints,
    /// FK of the measured joints.
    pub pose: Pose,
    pub law: LawOutput,
    pub q_rad: Joints,
}

/// What [`ControlStep::period`] did: the reference it tracked and the law's output, with
/// `out.torque_nm` the torque written (clamped, then scaled).
#[derive(Debug, Clone, Copy)]
pub struct Period {
    pub reference: ReferenceState,
    pub out: CycleOutput,
}

impl Period {
    /// The offline telemetry row of this period (no real-time columns): `codes` are the
    /// law's and the gain set's indices ([`TelemetryRecord::law`], `gain_set`).
    pub fn record(&self, cycle: u64, t_s: f64, (law, gain_set): (u8, u8)) -> TelemetryRecord {
        let out = &self.out;
        TelemetryRecord {
            law,
            gain_set,
            cycle,
            t_s,
            pose: out.pose.into(),
            pose_desired: self.reference.cartesian.pose.into(),
            q_rad: out.q_rad.into(),
            q_desired_rad: self.reference.q.into(),
            tau_nm: out.torque_nm.into(),
            tau_rise_nm: out.law.rise_torque_nm.into(),
            tau_ff_nm: out.law.feedforward_nm.into(),
            theta_hat: out.law.theta_hat.into(),
            ..TelemetryRecord::default()
        }
    }
}

/// Where a period stopped. Nothing was written to the drive unless it is `Drive`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PeriodError {
    /// The desired sample has no reference (outside the workspace or singular).
    Reference(KinematicsError),
    /// A check or the law refused (see [`ControlStep::run`]).
    Law(FaultReason),
    /// The drive refused the torque.
    Drive(DriveError),
}

impl PeriodError {
    /// The reason as the state machines record it.
    pub fn reason(&self) -> FaultReason {
        match *self {
            PeriodError::Reference(_) => FaultReason::Reference,
            PeriodError::Law(reason) => reason,
            PeriodError::Drive(e) => FaultReason::Drive(e),
        }
    }
}

/// The law with the checks around it.
#[derive(Debug, Clone, Copy)]
pub struct ControlStep {
    pub controller: Controller,
    pub kin: Kinematics,
    pub limits: SafetyLimits,
    /// Check the following error (off while holding a pose the law has not reached yet).
    pub check_following: bool,
}

impl ControlStep {
    pub fn new(controller: Controller, kin: Kinematics, limits: SafetyLimits) -> Self {
        Self {
            controller,
            kin,
            limits,
            check_following: true,
        }
    }

    /// One period. `reference` is the desired state of this period.
    pub fn run(
        &mut self,
        feedback: &JointFeedback,
        reference: &ReferenceState,
    ) -> Result<CycleOutput, FaultReason> {
        let q = Joints::from(feedback.position_rad);
        self.limits.check_feedback(&q)?;
        let fk = self.kin.forward(&q).map_err(|_| FaultReason::Kinematics)?;
        self.limits
            .check_pose(&fk.pose, fk.consistency_residual_m)?;
        let law = self
            .controller
            .step(&q, reference)
            .map_err(|_| FaultReason::Kinematics)?;
        if self.check_following {
            self.limits.check_following(&law.e1)?;
        }
        let torque_nm = self.limits.clamp_torque(&law.torque_nm)?;
        Ok(CycleOutput {
            torque_nm,
            pose: fk.pose,
            law,
            q_rad: q,
        })
    }

    /// One whole period on `drive`: the reference of `desired`, [`ControlStep::run`] on
    /// `feedback`, the torque scaled by `torque_scale` (the start/stop ramp; 1 otherwise)
    /// and written. When `record` is given, it gets the reference's joints as soon as they
    /// exist (a fault row shows what was tracked) and, on success, the measured pose, the
    /// torque written and the law's parts and estimates. The four loops (run, serve,
    /// simulate, the configuration screen) use this one body.
    #[inline]
    pub fn period<D: Drive + ?Sized>(
        &mut self,
        drive: &mut D,
        feedback: &JointFeedback,
        desired: &CartesianSample,
        torque_scale: f64,
        mut record: Option<&mut TelemetryRecord>,
    ) -> Result<Period, PeriodError> {
        let reference = ReferenceState::new(&self.kin, desired).map_err(PeriodError::Reference)?;
        if let Some(r) = record.as_deref_mut() {
            r.q_desired_rad = reference.q.into();
        }
        let mut out = self.run(feedback, &reference).map_err(PeriodError::Law)?;
        out.torque_nm *= torque_scale;
        drive
            .write(&out.torque_nm.into())
            .map_err(PeriodError::Drive)?;
        if let Some(r) = record {
            r.pose = out.pose.into();
            r.tau_nm = out.torque_nm.into();
            r.tau_rise_nm = out.law.rise_torque_nm.into();
            r.tau_ff_nm = out.law.feedforward_nm.into();
            r.theta_hat = out.law.theta_hat.into();
        }
        Ok(Period { reference, out })
    }
}
