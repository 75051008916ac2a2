//! Safety limits and the reasons a cycle faults. Every check is a pure comparison so the
//! control thread can run them every period without allocating.

use std::fmt;

pub use dualv_controller::safety::{Corridor, SafetyLimits};
use dualv_controller::{Joints, Pose};
use dualv_drivers::DriveError;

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

/// The checks of one period against the limits, as [`FaultReason`]s.
pub trait SafetyChecks {
    fn check_feedback(&self, q: &Joints) -> Result<(), FaultReason>;
    fn check_pose(&self, pose: &Pose, residual_m: f64) -> Result<(), FaultReason>;
    fn check_following(&self, e1: &Joints) -> Result<(), FaultReason>;
    /// Non-finite torque is a fault; finite torque is clamped at the limit.
    fn clamp_torque(&self, torque: &Joints) -> Result<Joints, FaultReason>;
}

impl SafetyChecks for SafetyLimits {
    fn check_feedback(&self, q: &Joints) -> Result<(), FaultReason> {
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

    fn check_pose(&self, pose: &Pose, residual_m: f64) -> Result<(), FaultReason> {
        if residual_m.abs() > self.encoder_consistency_m {
            return Err(FaultReason::EncoderConsistency { residual_m });
        }
        // A NaN coordinate is outside.
        if !self.in_workspace(pose) && !self.corridor.is_some_and(|c| c.contains(pose)) {
            return Err(FaultReason::Workspace {
                pose: [pose.x, pose.y, pose.z],
            });
        }
        Ok(())
    }

    fn check_following(&self, e1: &Joints) -> Result<(), FaultReason> {
        match e1.iamax() {
            axis if e1[axis].abs() > self.following_error_rad => Err(FaultReason::FollowingError {
                axis,
                error_rad: e1[axis],
            }),
            _ => Ok(()),
        }
    }

    fn clamp_torque(&self, torque: &Joints) -> Result<Joints, FaultReason> {
        if torque.iter().any(|v| !v.is_finite()) {
            return Err(FaultReason::NonFinite {
                what: NonFiniteSource::Torque,
            });
        }
        Ok(torque.map(|t| t.clamp(-self.torque_nm, self.torque_nm)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> SafetyLimits {
        SafetyLimits {
            torque_nm: 127.0,
            joint_min_rad: [-1.0; 4],
            joint_max_rad: [1.0; 4],
            workspace_min: [-0.06, -0.08, -0.5],
            workspace_max: [0.06, 0.08, 0.5],
            following_error_rad: 0.035,
            encoder_consistency_m: 5e-4,
            min_conditioning: 0.0,
            serial_margin_rad: 0.0,
            corridor: None,
        }
    }

    #[test]
    fn the_pose_check_accepts_the_corridor_and_nothing_else_outside_the_box() {
        let mut l = limits();
        let out = Pose::new(0.0, -0.0805, 0.0);
        assert!(matches!(
            l.check_pose(&out, 0.0),
            Err(FaultReason::Workspace { .. })
        ));
        assert!(
            l.check_pose(&Pose::new(0.0, f64::NAN, 0.0), 0.0).is_err(),
            "NaN is outside"
        );
        let corridor = Corridor {
            from: out,
            to: Pose::new(0.0, -0.0725, 0.0),
            half_width: [0.02, 0.0075, 0.05],
        };
        l.corridor = Some(corridor);
        assert!(l.check_pose(&out, 0.0).is_ok());
        // Along the segment, and within the half widths around it.
        assert!(l.check_pose(&Pose::new(0.019, -0.085, 0.04), 0.0).is_ok());
        // Beyond the half widths, or past the start along the segment's line.
        for p in [
            Pose::new(0.021, -0.081, 0.0),
            Pose::new(0.0, -0.0885, 0.0),
            Pose::new(0.0, -0.081, 0.051),
            Pose::new(0.0, f64::NAN, 0.0),
        ] {
            assert!(!corridor.contains(&p), "{p:?}");
            assert!(l.check_pose(&p, 0.0).is_err(), "{p:?}");
        }
        // Inside the box the corridor changes nothing; the encoder check still applies.
        assert!(l.check_pose(&Pose::zeros(), 0.0).is_ok());
        assert!(matches!(
            l.check_pose(&out, 1e-3),
            Err(FaultReason::EncoderConsistency { .. })
        ));
    }
}
