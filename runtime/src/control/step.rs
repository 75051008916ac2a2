//! One control period, the same in the real-time loop and offline:
//! measured joints → checks → law → torque clamp. Allocation-free and panic-free;
//! every failure is a [`FaultReason`].

use dualv_controller::{Controller, Joints, Kinematics, LawOutput, Pose, ReferenceState};
use dualv_drivers::JointFeedback;

use super::safety::{FaultReason, SafetyLimits};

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
}
