//! The controller's nominal inverse dynamics, eq. (3)/(15)–(17):
//! `Γ = (Jmᵀ)⁺ M_I Ẍ + M_II (J̇m Ẋ + Jm Ẍ) + Γ3`.
//!
//! The couplers are lumped half at each end (half at the crank tip, in `I_a`; half at the
//! plate joint, in `m_tp`, `I_tp`). A two-point-mass coupler has inertia `m l_d²/4` about
//! its centre instead of its true `I_c`; `Γ3` carries the difference
//! `ΔI = I_c − m l_d²/4` through the couplers' angular kinematics, so that with exact
//! parameters this model equals the rigid-body plant.

use nalgebra::{Matrix4, Matrix4x2, Matrix4x3, Vector2};

use crate::kinematics::{Joints, Kinematics, Legs, Pose};
use crate::params::{JointLosses, NominalModel};

/// Rotational inertia (kg·m²) that lumping a coupler into two end masses gets wrong.
pub fn coupler_inertia_correction(model: &NominalModel, coupler_length_m: f64) -> f64 {
    model.coupler_inertia_kgm2 - model.coupler_mass_kg * coupler_length_m.powi(2) / 4.0
}

/// Γ3: the couplers' rotational inertia missed by the lumping, mapped to joint torques
/// by `(Jmᵀ)⁺`: `Γ3 = (Jmᵀ)⁺ Σᵢ ΔI J_φᵢᵀ (J_φᵢ Ẍ + φ̈ᵢ⁰)`.
#[allow(clippy::too_many_arguments)]
pub fn coupler_torque(
    kin: &Kinematics,
    model: &NominalModel,
    legs: &Legs,
    jm: &Matrix4x3<f64>,
    jm_t_pinv: &Matrix4x3<f64>,
    jm_dot_xdot: &Joints,
    x_dot: &Pose,
    x_ddot: &Pose,
) -> Joints {
    let delta_inertia = coupler_inertia_correction(model, kin.geometry().coupler_length_m);
    let j_phi = kin.coupler_jacobian(legs, jm);
    let q_dot = jm * x_dot;
    let bias = kin.coupler_accel_bias(legs, &q_dot, jm_dot_xdot, x_dot.z);
    let phi_ddot = j_phi * x_ddot + bias;
    let wrench = j_phi.transpose() * phi_ddot * delta_inertia;
    jm_t_pinv * wrench
}

/// The regressor `Y2 = (Jmᵀ)⁺ [[ẍ, 0], [ÿ, 0], [0, θ̈]]` (eq. 17): `Y2 Θ2` is the torque
/// the plate's lumped mass and inertia `Θ2 = [m_tp, I_tp]` need.
pub fn plate_regressor(jm_t_pinv: &Matrix4x3<f64>, x_ddot: &Pose) -> Matrix4x2<f64> {
    let mut y = Matrix4x2::zeros();
    y.set_column(
        0,
        &(jm_t_pinv.column(0) * x_ddot.x + jm_t_pinv.column(1) * x_ddot.y),
    );
    y.set_column(1, &(jm_t_pinv.column(2) * x_ddot.z));
    y
}

/// Fixed, known part `Y1 Θ1 = M_II (J̇m Ẋ + Jm Ẍ) + Γ3` (eq. 15), given `q̈ = J̇m Ẋ + Jm Ẍ`.
#[allow(clippy::too_many_arguments)]
pub fn known_torque(
    kin: &Kinematics,
    model: &NominalModel,
    legs: &Legs,
    jm: &Matrix4x3<f64>,
    jm_t_pinv: &Matrix4x3<f64>,
    jm_dot_xdot: &Joints,
    x_dot: &Pose,
    x_ddot: &Pose,
) -> Joints {
    let q_ddot = jm * x_ddot + jm_dot_xdot;
    q_ddot * model.crank_inertia_kgm2
        + coupler_torque(kin, model, legs, jm, jm_t_pinv, jm_dot_xdot, x_dot, x_ddot)
}

/// Full nominal inverse dynamics (3) with plate parameters `theta = [m_tp, I_tp]`.
#[allow(clippy::too_many_arguments)]
pub fn inverse_dynamics(
    kin: &Kinematics,
    model: &NominalModel,
    legs: &Legs,
    jm: &Matrix4x3<f64>,
    jm_t_pinv: &Matrix4x3<f64>,
    jm_dot_xdot: &Joints,
    x_dot: &Pose,
    x_ddot: &Pose,
    theta: &Vector2<f64>,
) -> Joints {
    known_torque(kin, model, legs, jm, jm_t_pinv, jm_dot_xdot, x_dot, x_ddot)
        + plate_regressor(jm_t_pinv, x_ddot) * theta
}

/// The joint-loss regressor at joint angles `q` (rad) and rates `q_dot` (rad/s): row i is
/// `[tanh(q̇_i / ε), q̇_i, sin(N q_i), cos(N q_i)]`, so that joint i's friction and cogging
/// torque is row i · `[Fc, Fv, a, b]` of joint i ([`JointLosses`]).
pub fn joint_loss_regressor(losses: &JointLosses, q: &Joints, q_dot: &Joints) -> Matrix4<f64> {
    let epsilon = losses.coulomb_smoothing_rad_s;
    let periods = losses.cogging_periods_per_rev;
    Matrix4::from_fn(|joint, term| match term {
        0 => (q_dot[joint] / epsilon).tanh(),
        1 => q_dot[joint],
        2 => (periods * q[joint]).sin(),
        _ => (periods * q[joint]).cos(),
    })
}

/// Per-joint loss torque (N·m): `τ_i = Σ_j regressor[i, j] · parameters[i, j]`
/// (the regressor is block-diagonal over the joints; one row of parameters per joint).
pub fn joint_loss_torque(regressor: &Matrix4<f64>, parameters: &Matrix4<f64>) -> Joints {
    Joints::from_fn(|joint, _| regressor.row(joint).dot(&parameters.row(joint)))
}

/// A [`JointLosses`]' parameter rows as a matrix (rows: joints; columns: Fc, Fv, a, b).
pub fn joint_loss_parameters(losses: &JointLosses) -> Matrix4<f64> {
    Matrix4::from_fn(|joint, term| losses.per_joint[joint][term])
}
