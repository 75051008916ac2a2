//! The Dual-V's dynamics written linear in its parameters (pure functions).
//!
//! In the operational coordinates, with the torque that acts `Γ` (after the actuation
//! delay and the saturation) and the lumped model of eq. (3), which is exact for rigid
//! couplers once `Γ3` carries their rotational inertia (controller/src/dynamics.rs):
//!
//! `Jmᵀ Γ − ΔI Σᵢ J_φᵢᵀ φ̈ᵢ = m_tp [ẍ, ÿ, 0]ᵀ + I_tp [0, 0, θ̈]ᵀ + I_a Jmᵀ q̈
//!     + Σᵢ Jmᵢᵀ (Fcᵢ s(q̇ᵢ) + Fvᵢ q̇ᵢ + aᵢ sin(N qᵢ) + bᵢ cos(N qᵢ))`
//!
//! three equations per sample. The joint-torque form (four per sample) is not usable:
//! the torques have an internal (null-space of `Jmᵀ`) part that moves nothing, so only
//! `Jmᵀ Γ` is determined by the motion. `s(v) = tanh(v / ε)` (the plant's smoothed sign),
//! or `sign(v)` with ε = 0. `ΔI = I_c − m_c l_d² / 4` is known from the `[model]`
//! section (the couplers' rotational inertia that lumping misses; `Γ3` of eq. 3) and is
//! moved to the left side. Cogging `aᵢ sin(N q) + bᵢ cos(N q) = Aᵢ sin(N q + φᵢ)`.

use dualv_controller::kinematics::{Joints, Kinematics, KinematicsError, Pose};
use nalgebra::SMatrix;

/// Number of parameters.
pub const PARAMS: usize = 19;

/// One regression row block: 3 equations × the parameters.
pub type Rows = SMatrix<f64, 3, PARAMS>;

/// Index of the first parameter of each group.
pub const M_TP: usize = 0;
pub const I_TP: usize = 1;
pub const I_A: usize = 2;
pub const COULOMB: usize = 3;
pub const VISCOUS: usize = 7;
pub const COG_SIN: usize = 11;
pub const COG_COS: usize = 15;

/// Name and unit of parameter `j`.
pub fn name_and_unit(j: usize) -> (String, &'static str) {
    match j {
        M_TP => ("m_tp_kg".into(), "kg"),
        I_TP => ("i_tp_kgm2".into(), "kg·m²"),
        I_A => ("crank_inertia_kgm2".into(), "kg·m²"),
        j if (COULOMB..VISCOUS).contains(&j) => {
            (format!("coulomb_friction_nm[{}]", j - COULOMB + 1), "N·m")
        }
        j if (VISCOUS..COG_SIN).contains(&j) => (
            format!("viscous_friction_nms_per_rad[{}]", j - VISCOUS + 1),
            "N·m·s/rad",
        ),
        j if (COG_SIN..COG_COS).contains(&j) => {
            (format!("cogging_sin_nm[{}]", j - COG_SIN + 1), "N·m")
        }
        j => (format!("cogging_cos_nm[{}]", j - COG_COS + 1), "N·m"),
    }
}

/// The model's fixed choices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelChoices {
    /// ε of `tanh(q̇ / ε)`; 0 = sign.
    pub coulomb_smoothing_rad_s: f64,
    /// N of the cogging harmonic (periods per revolution).
    pub cogging_periods_per_rev: f64,
    /// `ΔI = I_c − m_c l_d² / 4` (kg·m²), known.
    pub coupler_delta_inertia_kgm2: f64,
}

/// Joint angles, velocities and accelerations at one sample (smoothed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSample {
    pub q: Joints,
    pub q_dot: Joints,
    pub q_ddot: Joints,
}

/// The regression rows at one sample, the known coupler wrench `ΔI Σ J_φᵀ φ̈`, and `Jmᵀ`
/// (to map the torque). The pose is the forward kinematics of `q`; `Ẋ`, `Ẍ` are the
/// least-squares solutions of `q̇ = Jm Ẋ`, `q̈ = Jm Ẍ + J̇m Ẋ`, and the joint rates used
/// are their consistent images `Jm Ẋ`, `Jm Ẍ + J̇m Ẋ` (the four encoders are redundant).
pub fn rows(
    kin: &Kinematics,
    choices: &ModelChoices,
    s: &JointSample,
) -> Result<(Rows, Pose, SMatrix<f64, 3, 4>), KinematicsError> {
    let pose = kin.forward(&s.q)?.pose;
    let legs = kin.legs(&pose, &s.q);
    let jm = kin.inverse_jacobian(&legs);
    let jm_t = jm.transpose();
    let pinv = (jm_t * jm).try_inverse().ok_or(KinematicsError::Singular)? * jm_t;
    let x_dot = pinv * s.q_dot;
    let jdx = kin.jm_dot_xdot(&legs, &jm, &x_dot);
    let x_ddot = pinv * (s.q_ddot - jdx);
    let q_dot = jm * x_dot;
    let q_ddot = jm * x_ddot + jdx;

    let j_phi = kin.coupler_jacobian(&legs, &jm);
    let phi_bias = kin.coupler_accel_bias(&legs, &q_dot, &jdx, x_dot.z);
    let known =
        j_phi.transpose() * (j_phi * x_ddot + phi_bias) * choices.coupler_delta_inertia_kgm2;

    let mut a = Rows::zeros();
    a[(0, M_TP)] = x_ddot.x;
    a[(1, M_TP)] = x_ddot.y;
    a[(2, I_TP)] = x_ddot.z;
    a.set_column(I_A, &(jm_t * q_ddot));
    let n = choices.cogging_periods_per_rev;
    for i in 0..4 {
        let col = jm_t.column(i);
        let sgn = if choices.coulomb_smoothing_rad_s > 0.0 {
            (q_dot[i] / choices.coulomb_smoothing_rad_s).tanh()
        } else {
            q_dot[i].signum() * f64::from(u8::from(q_dot[i] != 0.0))
        };
        let (sin, cos) = (n * s.q[i]).sin_cos();
        a.set_column(COULOMB + i, &(col * sgn));
        a.set_column(VISCOUS + i, &(col * q_dot[i]));
        a.set_column(COG_SIN + i, &(col * sin));
        a.set_column(COG_COS + i, &(col * cos));
    }
    Ok((a, known, jm_t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualv_controller::dynamics::inverse_dynamics;
    use dualv_controller::{Geometry, NominalModel};
    use nalgebra::{Vector2, Vector3};

    #[test]
    fn the_inertial_columns_reproduce_the_nominal_inverse_dynamics() {
        // With exact parameters and no friction, the rows must give Jmᵀ of eq. (3).
        let kin = Kinematics::new(&Geometry::dual_v_default()).expect("geometry");
        let model = NominalModel::dual_v_default();
        let pose = Pose::new(0.01, -0.02, 0.1);
        let x_dot = Pose::new(0.05, 0.02, -0.3);
        let x_ddot = Pose::new(-0.4, 0.7, 2.0);
        let q = kin.inverse(&pose).expect("ik");
        let legs = kin.legs(&pose, &q);
        let jm = kin.inverse_jacobian(&legs);
        let jdx = kin.jm_dot_xdot(&legs, &jm, &x_dot);
        let jm_t_pinv = jm * (jm.transpose() * jm).try_inverse().expect("regular");
        let theta = Vector2::new(model.plate_mass_kg, model.plate_inertia_kgm2);
        let tau = inverse_dynamics(
            &kin, &model, &legs, &jm, &jm_t_pinv, &jdx, &x_dot, &x_ddot, &theta,
        );
        let choices = ModelChoices {
            coulomb_smoothing_rad_s: 0.01,
            cogging_periods_per_rev: 32.0,
            coupler_delta_inertia_kgm2: dualv_controller::dynamics::coupler_inertia_correction(
                &model,
                kin.geometry().coupler_length_m,
            ),
        };
        let sample = JointSample {
            q,
            q_dot: jm * x_dot,
            q_ddot: jm * x_ddot + jdx,
        };
        let (a, known, jm_t) = rows(&kin, &choices, &sample).expect("rows");
        let mut p = nalgebra::SVector::<f64, PARAMS>::zeros();
        p[M_TP] = model.plate_mass_kg;
        p[I_TP] = model.plate_inertia_kgm2;
        p[I_A] = model.crank_inertia_kgm2;
        let lhs: Vector3<f64> = jm_t * tau - known;
        let rhs = a * p;
        assert!((lhs - rhs).norm() < 1e-9 * lhs.norm(), "{lhs} vs {rhs}");
        // Friction columns: Jmᵀ of the per-joint loss.
        p[COULOMB] = 0.2;
        p[VISCOUS + 2] = 0.3;
        p[COG_SIN + 1] = 0.05;
        let qd = jm * x_dot;
        let loss = Joints::new(
            0.2 * (qd[0] / 0.01).tanh(),
            0.05 * (32.0 * q[1]).sin(),
            0.3 * qd[2],
            0.0,
        );
        assert!(((a * p - rhs) - jm_t * loss).norm() < 1e-12);
    }
}
