//! The five control laws behind one interface, [`Controller::step`]: from the measured
//! joints and the period's [`ReferenceState`] to joint torques. Joint space, n = 4.
//!
//! - `pd`: `Γ = R (Kp e1 + Kd ė1)`.
//! - `computed-torque`: the nominal model (3) at the *measured* state with the
//!   commanded acceleration `q̈d + 2ζω ė1 + ω² e1`, CAD plate parameters.
//! - `rise` (8): `Γ = R Γ_RISE`, `Γ_RISE = (ks+1)(e2 − e2(t0)) + ∫ (ks+1) α2 e2 + β sgn(e2)`.
//! - `rise-adaptive` (14) with law (11): `Γ = R (Γ_RISE + Y1d Θ1 + Y2d Θ̂2)`,
//!   `dΘ̂2/dt = K Y2dᵀ e2`, exactly as the paper states it.
//! - `rise-adaptive-torque`: the same feedforward with the spec's feedback-error-learning
//!   variant `dΘ̂2/dt = K' Y2dᵀ R Γ_RISE`.
//!
//! Both adaptive laws integrate with the midpoint (trapezoidal) rule on the sampled
//! integrand (paper §V) and optionally project Θ̂ onto configured bounds.
//! The RISE integral is re-projected onto the range of `Jm` every step,
//! `I ← R (I + Ts f)`: the part of `∫ β sgn(e2)` in the null space of `Jmᵀ` is fed back by
//! no error and would wind up (spec §3), and projecting only the integrand is not enough
//! because `R` turns with the pose.

use nalgebra::{Matrix4, SMatrix, Vector2};

use crate::dynamics;
use crate::estimator::ErrorRateFilter;
use crate::kinematics::{Joints, Kinematics, KinematicsError};
use crate::params::{Gains, LawKind, LawSettings, NominalModel};
use crate::projector::Projection;
use crate::reference::ReferenceState;

/// What one step computed, for the drive and for the telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    /// The torque to command (N·m), projected by R when configured.
    pub torque_nm: Joints,
    /// Γ_RISE (zero for the baselines).
    pub rise_torque_nm: Joints,
    /// The model-based part before projection (N·m).
    pub feedforward_nm: Joints,
    /// Θ̂2 = [m̂_tp (kg), Î_tp (kg·m²)] after this step (the CAD values for computed torque).
    pub theta_hat: Vector2<f64>,
    /// e1 = qd − q (rad).
    pub e1: Joints,
    /// e2 = ė1 + α1 e1 (rad/s).
    pub e2: Joints,
}

/// `sgn` with sgn(0) = 0 (`f64::signum` gives 1 at +0).
#[inline]
fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// A parameter estimate integrated by the trapezoid over its sampled rate (paper §V):
/// `x ← x + Ts (ẋ_k + ẋ_{k−1}) / 2`, the first step taking `ẋ_{−1} = ẋ_0`. Used for Θ̂
/// (whose box projection its caller applies) and for the joint-loss estimates.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Trapezoid<const R: usize, const C: usize> {
    value: SMatrix<f64, R, C>,
    previous_rate: Option<SMatrix<f64, R, C>>,
}

impl<const R: usize, const C: usize> Trapezoid<R, C> {
    fn starting_at(value: SMatrix<f64, R, C>) -> Self {
        Self {
            value,
            previous_rate: None,
        }
    }

    fn integrate(&mut self, rate: SMatrix<f64, R, C>, period_s: f64) {
        let previous = self.previous_rate.unwrap_or(rate);
        self.value += (rate + previous) * (0.5 * period_s);
        self.previous_rate = Some(rate);
    }
}

/// Θ̂2 = [m̂, Î] from the gain set's initial values.
fn plate_estimate(gains: &Gains) -> Trapezoid<2, 1> {
    Trapezoid::starting_at(Vector2::from(gains.theta_hat_initial))
}

/// Θ̂ after one step, projected onto the configured box when the gain set asks for it.
fn integrate_plate_estimate(
    estimate: &mut Trapezoid<2, 1>,
    rate: Vector2<f64>,
    period_s: f64,
    gains: &Gains,
) {
    estimate.integrate(rate, period_s);
    if gains.project_theta_hat {
        for i in 0..2 {
            estimate.value[i] =
                estimate.value[i].clamp(gains.theta_hat_min[i], gains.theta_hat_max[i]);
        }
    }
}

/// Joint-loss estimates (rows: joints; columns: Fc, Fv, a, b) from the nominal model's
/// values; not projected (a loss parameter has no physical bound worth enforcing here).
fn loss_estimate(model: &NominalModel) -> Trapezoid<4, 4> {
    Trapezoid::starting_at(dynamics::joint_loss_parameters(&model.joint_losses))
}

/// RISE feedback (8) with the re-projected integral.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rise {
    initial_e2: Option<Joints>,
    integral: Joints,
}

impl Rise {
    fn new() -> Self {
        Self {
            initial_e2: None,
            integral: Joints::zeros(),
        }
    }

    fn step(
        &mut self,
        e2: &Joints,
        projector: &Matrix4<f64>,
        gains: &Gains,
        period_s: f64,
    ) -> Joints {
        let gain = gains.ks + 1.0;
        let initial = *self.initial_e2.get_or_insert(*e2);
        let integrand = e2 * (gain * gains.alpha2) + e2.map(sign) * gains.beta;
        self.integral = projector * (self.integral + integrand * period_s);
        (e2 - initial) * gain + self.integral
    }
}

/// One control law with its state. Plain data: cloning a controller clones its state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Controller {
    kind: LawKind,
    gains: Gains,
    settings: LawSettings,
    model: NominalModel,
    kin: Kinematics,
    period_s: f64,
    filter: ErrorRateFilter,
    rise: Rise,
    /// Whether the nominal model has any joint loss: fixed with the model, so the cycle
    /// tests a bool instead of 16 values.
    model_has_losses: bool,
    adaptation: Trapezoid<2, 1>,
    losses: Trapezoid<4, 4>,
}

impl Controller {
    pub fn new(
        kind: LawKind,
        gains: Gains,
        settings: LawSettings,
        model: NominalModel,
        kin: Kinematics,
    ) -> Self {
        Self {
            kind,
            gains,
            settings,
            model,
            kin,
            period_s: 1.0 / settings.rate_hz,
            filter: ErrorRateFilter::new(settings.rate_hz, settings.velocity_filter_hz),
            rise: Rise::new(),
            model_has_losses: model.joint_losses.any(),
            adaptation: plate_estimate(&gains),
            losses: loss_estimate(&model),
        }
    }

    pub fn kind(&self) -> LawKind {
        self.kind
    }

    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// Current Θ̂2 (the CAD plate parameters for computed torque, which does not adapt).
    pub fn theta_hat(&self) -> Vector2<f64> {
        match self.kind {
            LawKind::ComputedTorque => {
                Vector2::new(self.model.plate_mass_kg, self.model.plate_inertia_kgm2)
            }
            _ => self.adaptation.value,
        }
    }

    /// Whether this law adds joint losses to its torque: the model has some, or the gain set
    /// adapts them (both fixed at [`Controller::new`]). When false the laws are the paper's,
    /// bit for bit.
    pub fn uses_joint_losses(&self) -> bool {
        self.model_has_losses || self.gains.adapt_joint_losses
    }

    /// The joint-loss parameters in use (rows: joints; columns: Fc, Fv, a, b): the nominal
    /// model's, or their estimates when the gain set adapts them.
    pub fn joint_losses(&self) -> Matrix4<f64> {
        self.losses.value
    }

    /// The RISE integral state (N·m), for boundedness checks.
    pub fn rise_integral(&self) -> Joints {
        self.rise.integral
    }

    /// Forget every integrator and filter (a new start from rest).
    pub fn reset(&mut self) {
        self.filter.reset();
        self.rise = Rise::new();
        self.adaptation = plate_estimate(&self.gains);
        self.losses = loss_estimate(&self.model);
    }

    /// Bumpless restart of the feedback from the measured state: forget the error-rate
    /// filter's history and RISE's `e2(t0)` (captured again at the next step, so the
    /// `(ks+1)(e2 − e2(t0))` term starts at zero), start RISE's integral at `integral_nm`
    /// (the torque being applied, so that the first output continues it; zero from torque
    /// off), and keep Θ̂ (the plate's parameters do not change when the robot stops).
    pub fn restart_feedback(&mut self, integral_nm: Joints) {
        self.filter.reset();
        self.rise = Rise::new();
        self.rise.integral = integral_nm;
    }

    /// One control period. Fails only when the computed-torque law cannot solve the
    /// forward kinematics of the measured joints (the caller turns that into a fault).
    pub fn step(
        &mut self,
        q_measured: &Joints,
        reference: &ReferenceState,
    ) -> Result<LawOutput, KinematicsError> {
        let gains = self.gains;
        let e1 = reference.q - q_measured;
        let e1_dot = self.filter.update(&e1);
        let e2 = e1_dot + e1 * gains.alpha1;
        let projector = &reference.projection.projector;
        let desired = &reference.cartesian;

        let mut rise_torque = Joints::zeros();
        let (raw, feedforward) = match self.kind {
            LawKind::Pd => (e1 * gains.pd_kp + e1_dot * gains.pd_kd, Joints::zeros()),
            LawKind::ComputedTorque => {
                let torque = self.computed_torque(q_measured, reference, &e1, &e1_dot)?;
                (torque, torque)
            }
            LawKind::Rise => {
                rise_torque = self.rise.step(&e2, projector, &gains, self.period_s);
                (rise_torque, Joints::zeros())
            }
            LawKind::RiseAdaptive | LawKind::RiseAdaptiveTorque => {
                rise_torque = self.rise.step(&e2, projector, &gains, self.period_s);
                let jm_t_pinv = &reference.projection.jm_t_pinv;
                let regressor = dynamics::plate_regressor(jm_t_pinv, &desired.acceleration);
                let known = dynamics::known_torque(
                    &self.kin,
                    &self.model,
                    &reference.legs,
                    &reference.jm,
                    jm_t_pinv,
                    &reference.jm_dot_xdot,
                    &desired.velocity,
                    &desired.acceleration,
                );
                let mut feedforward = known + regressor * self.adaptation.value;
                // What drives the estimates: e2 (law 11) or R Γ_RISE (the variant).
                let (signal, plate_gain, loss_gain) = if self.kind == LawKind::RiseAdaptive {
                    (e2, gains.adapt_gain, gains.adapt_gain_losses)
                } else {
                    (
                        projector * rise_torque,
                        gains.adapt_gain_torque,
                        gains.adapt_gain_losses_torque,
                    )
                };
                let rate =
                    (regressor.transpose() * signal).component_mul(&Vector2::from(plate_gain));
                if self.uses_joint_losses() {
                    // Skipped entirely without losses: the paper's laws stay bit for bit.
                    let loss_regressor = dynamics::joint_loss_regressor(
                        &self.model.joint_losses,
                        &reference.q,
                        &reference.q_dot,
                    );
                    feedforward += dynamics::joint_loss_torque(&loss_regressor, &self.losses.value);
                    if gains.adapt_joint_losses {
                        let loss_rate = Matrix4::from_fn(|joint, term| {
                            loss_regressor[(joint, term)] * signal[joint] * loss_gain[term]
                        });
                        self.losses.integrate(loss_rate, self.period_s);
                    }
                }
                integrate_plate_estimate(&mut self.adaptation, rate, self.period_s, &gains);
                (rise_torque + feedforward, feedforward)
            }
        };
        let torque = if self.settings.project_torque {
            projector * raw
        } else {
            raw
        };
        let theta_hat = match self.kind {
            LawKind::ComputedTorque => {
                Vector2::new(self.model.plate_mass_kg, self.model.plate_inertia_kgm2)
            }
            _ => self.adaptation.value,
        };
        Ok(LawOutput {
            torque_nm: torque,
            rise_torque_nm: rise_torque,
            feedforward_nm: feedforward,
            theta_hat,
            e1,
            e2,
        })
    }

    /// Nominal model at the measured pose with the commanded joint acceleration.
    fn computed_torque(
        &self,
        q_measured: &Joints,
        reference: &ReferenceState,
        e1: &Joints,
        e1_dot: &Joints,
    ) -> Result<Joints, KinematicsError> {
        let omega = 2.0 * std::f64::consts::PI * self.gains.ct_natural_frequency_hz;
        let pose = self.kin.forward(q_measured)?.pose;
        let legs = self.kin.legs(&pose, q_measured);
        let jm = self.kin.inverse_jacobian(&legs);
        let projection = Projection::new(&jm)?;
        // (Jmᵀ)⁺ᵀ = (Jmᵀ Jm)⁻¹ Jmᵀ is the least-squares inverse of Jm.
        let jm_left_inverse = projection.jm_t_pinv.transpose();
        let q_dot = reference.q_dot - e1_dot;
        let x_dot = jm_left_inverse * q_dot;
        let jm_dot_xdot = self.kin.jm_dot_xdot(&legs, &jm, &x_dot);
        let q_ddot_cmd = reference.q_ddot
            + e1_dot * (2.0 * self.gains.ct_damping * omega)
            + e1 * (omega * omega);
        let x_ddot = jm_left_inverse * (q_ddot_cmd - jm_dot_xdot);
        let theta = Vector2::new(self.model.plate_mass_kg, self.model.plate_inertia_kgm2);
        let mut torque = dynamics::inverse_dynamics(
            &self.kin,
            &self.model,
            &legs,
            &jm,
            &projection.jm_t_pinv,
            &jm_dot_xdot,
            &x_dot,
            &x_ddot,
            &theta,
        );
        if self.model_has_losses {
            let regressor =
                dynamics::joint_loss_regressor(&self.model.joint_losses, q_measured, &q_dot);
            torque += dynamics::joint_loss_torque(&regressor, &self.losses.value);
        }
        Ok(torque)
    }
}
