//! The projector onto the range of `Jm` (eq. 12/13) and `(Jmᵀ)⁺`, in closed form.
//!
//! `(Jmᵀ)⁺ = Jm (Jmᵀ Jm)⁻¹` (3×3 inverse, no SVD) and `R = (Jmᵀ)⁺ Jmᵀ`, a symmetric 4×4
//! projector of rank 3 whose complement holds the antagonistic internal torques: they
//! satisfy `Jmᵀ τ = 0` and move nothing.

use nalgebra::{Matrix3x4, Matrix4, Matrix4x3};

use crate::kinematics::KinematicsError;

/// `(Jmᵀ)⁺` and `R` at one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// `(Jmᵀ)⁺ = Jm (Jmᵀ Jm)⁻¹`, 4×3: maps a Cartesian wrench to the minimum-norm joint torques.
    pub jm_t_pinv: Matrix4x3<f64>,
    /// `R = Jm (Jmᵀ Jm)⁻¹ Jmᵀ`.
    pub projector: Matrix4<f64>,
}

impl Projection {
    pub fn new(jm: &Matrix4x3<f64>) -> Result<Self, KinematicsError> {
        let gram = jm.transpose() * jm;
        let gram_inv = gram.try_inverse().ok_or(KinematicsError::Singular)?;
        let jm_t_pinv = jm * gram_inv;
        let jm_t: Matrix3x4<f64> = jm.transpose();
        Ok(Self {
            jm_t_pinv,
            projector: jm_t_pinv * jm_t,
        })
    }
}
