//! The reference of one control period: the desired Cartesian sample mapped to the joints
//! (`qd = IK(Xd)`, `q̇d = Jm Ẋd`, `q̈d = Jm Ẍd + J̇m Ẋd`, spec §4) together with `Jm`,
//! `(Jmᵀ)⁺` and `R` at the desired pose, which every law and regressor of the period reuses.

use nalgebra::Matrix4x3;

use crate::kinematics::{Joints, Kinematics, KinematicsError, Legs};
use crate::projector::Projection;
use crate::trajectory::CartesianSample;

/// Everything the laws need from the desired trajectory at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceState {
    pub cartesian: CartesianSample,
    pub q: Joints,
    pub q_dot: Joints,
    pub q_ddot: Joints,
    pub legs: Legs,
    /// `Jm(qd)`.
    pub jm: Matrix4x3<f64>,
    /// `J̇m(qd, q̇d) Ẋd`.
    pub jm_dot_xdot: Joints,
    /// `(Jmᵀ)⁺` and `R` at the desired pose.
    pub projection: Projection,
}

impl ReferenceState {
    /// Map a desired Cartesian sample to the joints. Fails only outside the workspace or
    /// at a parallel singularity, which configuration validation rules out beforehand.
    #[inline]
    pub fn new(kin: &Kinematics, cartesian: &CartesianSample) -> Result<Self, KinematicsError> {
        // IK and the leg vectors in one pass (the crank directions from the closure's
        // geometry, not from sin/cos of the angles just computed).
        let (q, legs) = kin.inverse_with_legs(&cartesian.pose)?;
        let jm = kin.inverse_jacobian(&legs);
        let jm_dot_xdot = kin.jm_dot_xdot(&legs, &jm, &cartesian.velocity);
        let projection = Projection::new(&jm)?;
        Ok(Self {
            cartesian: *cartesian,
            q,
            q_dot: jm * cartesian.velocity,
            q_ddot: jm * cartesian.acceleration + jm_dot_xdot,
            legs,
            jm,
            jm_dot_xdot,
            projection,
        })
    }
}
