//! Safety limits and the reasons a cycle faults. Every check is a pure comparison so the
//! control thread can run them every period without allocating.

use std::fmt;

use dualv_controller::{Joints, Pose};
use dualv_drivers::DriveError;

/// Limits checked every cycle, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits {
    pub torque_nm: f64,
    pub joint_min_rad: [f64; 4],
    pub joint_max_rad: [f64; 4],
    /// Workspace box [min, max] for x (m), y (m), θ (rad).
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    /// |qd − q| per axis (rad).
    pub following_error_rad: f64,
    /// | |P1P2| − d | (m): the redundant-encoder consistency check.
    pub encoder_consistency_m: f64,
}

/// Why the robot went to `Fault`. `Copy`, so recording it allocates nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultReason {
    /// A measured, computed or commanded value was NaN or infinite.
    NonFinite {
        what: NonFiniteSource,
    },
    JointRange {
        axis: usize,
        position_rad: f64,
    },
    Workspace {
        pose: [f64; 3],
    },
    FollowingError {
        axis: usize,
        error_rad: f64,
    },
    EncoderConsistency {
        residual_m: f64,
    },
    /// The measured joints have no forward kinematics (no assembly, or singular).
    Kinematics,
    Drive(DriveError),
    /// The reference could not be computed (unreachable desired pose).
    Reference,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NonFiniteSource {
    Feedback,
    Torque,
}

impl FaultReason {
    /// A small code for the telemetry column `fault` (0 = none).
    pub fn code(&self) -> u8 {
        match self {
            FaultReason::NonFinite { .. } => 1,
            FaultReason::JointRange { .. } => 2,
            FaultReason::Workspace { .. } => 3,
            FaultReason::FollowingError { .. } => 4,
            FaultReason::EncoderConsistency { .. } => 5,
            FaultReason::Kinematics => 6,
            FaultReason::Drive(_) => 7,
            FaultReason::Reference => 8,
        }
    }
}

impl fmt::Display for FaultReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FaultReason::NonFinite { what } => write!(f, "non-finite value in the {what:?}"),
            FaultReason::JointRange { axis, position_rad } => write!(
                f,
                "joint {} out of range at {:.3} deg",
                axis + 1,
                position_rad.to_degrees()
            ),
            FaultReason::Workspace { pose } => write!(
                f,
                "plate out of the workspace at x={:.4} m, y={:.4} m, θ={:.2} deg",
                pose[0],
                pose[1],
                pose[2].to_degrees()
            ),
            FaultReason::FollowingError { axis, error_rad } => write!(
                f,
                "following error on joint {}: {:.4} deg",
                axis + 1,
                error_rad.to_degrees()
            ),
            FaultReason::EncoderConsistency { residual_m } => write!(
                f,
                "redundant encoders disagree: | |P1P2| - d | = {:.4} mm",
                residual_m.abs() * 1e3
            ),
            FaultReason::Kinematics => write!(f, "measured joints have no forward kinematics"),
            FaultReason::Drive(e) => write!(f, "{e}"),
            FaultReason::Reference => write!(f, "desired pose unreachable"),
        }
    }
}

impl SafetyLimits {
    pub fn check_feedback(&self, q: &Joints) -> Result<(), FaultReason> {
        if q.iter().any(|v| !v.is_finite()) {
            return Err(FaultReason::NonFinite {
                what: NonFiniteSource::Feedback,
            });
        }
        for axis in 0..4 {
            if q[axis] < self.joint_min_rad[axis] || q[axis] > self.joint_max_rad[axis] {
                return Err(FaultReason::JointRange {
                    axis,
                    position_rad: q[axis],
                });
            }
        }
        Ok(())
    }

    pub fn check_pose(&self, pose: &Pose, residual_m: f64) -> Result<(), FaultReason> {
        if residual_m.abs() > self.encoder_consistency_m {
            return Err(FaultReason::EncoderConsistency { residual_m });
        }
        if (0..3).any(|i| pose[i] < self.workspace_min[i] || pose[i] > self.workspace_max[i]) {
            return Err(FaultReason::Workspace {
                pose: [pose.x, pose.y, pose.z],
            });
        }
        Ok(())
    }

    pub fn check_following(&self, e1: &Joints) -> Result<(), FaultReason> {
        match e1.iamax() {
            axis if e1[axis].abs() > self.following_error_rad => Err(FaultReason::FollowingError {
                axis,
                error_rad: e1[axis],
            }),
            _ => Ok(()),
        }
    }

    /// Non-finite torque is a fault; finite torque is clamped at the limit.
    pub fn clamp_torque(&self, torque: &Joints) -> Result<Joints, FaultReason> {
        if torque.iter().any(|v| !v.is_finite()) {
            return Err(FaultReason::NonFinite {
                what: NonFiniteSource::Torque,
            });
        }
        Ok(torque.map(|t| t.clamp(-self.torque_nm, self.torque_nm)))
    }
}
