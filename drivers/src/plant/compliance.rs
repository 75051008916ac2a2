//! The structure between each motor and its crank (docs/simulation.md, "Effects of a
//! real robot"): the rotor on its own state, a torsional spring with damping to the
//! crank, and an optional clearance (dead band) beyond the encoder, which reads the
//! motor side. Off (stiffness 0) the plant is the rigid one, by the same code path.
//!
//! With `δ_i = θ_i − q_i` (motor angle less crank angle, rad), `b` the clearance's total
//! width (rad) and `d(δ) = δ − sign(δ) b/2` outside the dead band, 0 inside it:
//!
//! - spring and damper: `τ_s,i = k d(δ_i) + c δ̇_i` in contact (`|δ_i| > b/2`), 0 in the
//!   dead band (the crank floats there);
//! - rotor: `J_r θ̈_i = τ_motor,i − τ_loss(θ_i, θ̇_i) − τ_s,i` (the drive's torque and the
//!   motor's own friction and cogging act on the rotor);
//! - chain: the rigid Dual-V with `τ_s` as its joint torques and `I_a − J_r` as the crank's
//!   inertia about the motor axis;
//! - energy: `E = ½ J_r Σ θ̇_i² + ½ Ẋᵀ M(X) Ẋ + ½ k Σ d(δ_i)²`, constant without the drive,
//!   damping and friction, and falling by `c δ̇²` with damping.
//!
//! Substeps: RK4 on an oscillator of angular frequency ω is accurate to ~(ωh)⁴ per
//! radian and stable below ωh = 2.8; the plant takes at least `ceil(20 f_hi / rate)`
//! substeps per period, i.e. h ≤ 1/(20 f_hi), ωh ≤ 0.31, with
//! `f_hi = √(k (1/J_r + 1/(I_a − J_r)))/(2π)` the two-inertia frequency of one joint
//! with the plate removed, which no mode of the assembled robot exceeds (adding the plate
//! and the couplers adds inertia only, which lowers every frequency).

use dualv_controller::Joints;
use dualv_controller::kinematics::{KinematicsError, Pose};
use nalgebra::{SMatrix, SVector, SymmetricEigen, Vector2};

use super::{JOINT_RESYNC_STEPS, Plant, PlantState, rk4_increment};

/// One elastic mode: its frequency (Hz) and its mass-normalised shape in `(θ, X)`.
pub type ElasticMode = (f64, SVector<f64, 7>);

/// The joint structure's parameters; stiffness 0 = rigid (the other keys unused).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointParams {
    /// Rotor inertia `J_r` (kg·m²), part of `crank_inertia_kgm2` (which stays the total).
    pub rotor_inertia_kgm2: f64,
    /// Torsional stiffness `k` between rotor and crank (N·m/rad); 0 = rigid.
    pub joint_stiffness_nm_per_rad: f64,
    /// Damping `c` of the spring (N·m·s/rad), acting in contact only.
    pub joint_damping_nms_per_rad: f64,
    /// Total width `b` of the dead band (mrad).
    pub joint_clearance_mrad: f64,
}

impl JointParams {
    /// Rigid joints.
    pub const OFF: Self = Self {
        rotor_inertia_kgm2: 0.0,
        joint_stiffness_nm_per_rad: 0.0,
        joint_damping_nms_per_rad: 0.0,
        joint_clearance_mrad: 0.0,
    };

    /// The joints are compliant (stiffness and rotor inertia positive).
    pub fn is_compliant(&self) -> bool {
        self.joint_stiffness_nm_per_rad > 0.0 && self.rotor_inertia_kgm2 > 0.0
    }

    /// Half the dead band (rad).
    fn half_clearance_rad(&self) -> f64 {
        0.5e-3 * self.joint_clearance_mrad
    }

    /// `d(δ)`: the spring's deflection beyond the dead band (rad).
    #[inline]
    pub fn deflection_rad(&self, delta_rad: f64) -> f64 {
        let half = self.half_clearance_rad();
        if delta_rad > half {
            delta_rad - half
        } else if delta_rad < -half {
            delta_rad + half
        } else {
            0.0
        }
    }

    /// `τ_s` (N·m) at twist `δ` and twist rate `δ̇`.
    #[inline]
    pub fn spring_torque_nm(&self, delta_rad: f64, delta_rate_rad_s: f64) -> f64 {
        let d = self.deflection_rad(delta_rad);
        if d == 0.0 {
            0.0
        } else {
            self.joint_stiffness_nm_per_rad * d + self.joint_damping_nms_per_rad * delta_rate_rad_s
        }
    }

    /// `½ k d(δ)²` (J).
    pub fn spring_energy_j(&self, delta_rad: f64) -> f64 {
        let d = self.deflection_rad(delta_rad);
        0.5 * self.joint_stiffness_nm_per_rad * d * d
    }

    /// `f_hi` of the substep rule (Hz) with crank inertia `crank_inertia_kgm2` in total.
    pub fn highest_frequency_bound_hz(&self, crank_inertia_kgm2: f64) -> f64 {
        let crank_side = crank_inertia_kgm2 - self.rotor_inertia_kgm2;
        (self.joint_stiffness_nm_per_rad * (1.0 / self.rotor_inertia_kgm2 + 1.0 / crank_side))
            .sqrt()
            / std::f64::consts::TAU
    }

    /// The substeps the rule asks for at `rate_hz`.
    pub fn required_substeps(&self, crank_inertia_kgm2: f64, rate_hz: f64) -> u32 {
        let n = (20.0 * self.highest_frequency_bound_hz(crank_inertia_kgm2) / rate_hz).ceil();
        if n.is_finite() && n >= 1.0 {
            n.min(f64::from(u32::MAX)) as u32
        } else {
            1
        }
    }
}

impl Default for JointParams {
    fn default() -> Self {
        Self::OFF
    }
}

/// The motor side's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct MotorSide {
    /// Rotor angles `θ` (rad): what the encoders read.
    pub(super) angle: Joints,
    /// Rotor rates `θ̇` (rad/s).
    pub(super) velocity: Joints,
}

/// One RK4 stage's derivatives.
struct Derivative {
    x_ddot: Pose,
    q_dot: Joints,
    theta_ddot: Joints,
}

/// The extended state of one stage.
#[derive(Clone, Copy)]
struct Stage {
    chain: PlantState,
    q: Joints,
    motor: MotorSide,
}

impl Stage {
    fn offset(&self, from: &Stage, d: &Derivative, h: f64) -> Stage {
        Stage {
            chain: PlantState {
                pose: self.chain.pose + from.chain.velocity * h,
                velocity: self.chain.velocity + d.x_ddot * h,
            },
            q: self.q + d.q_dot * h,
            motor: MotorSide {
                angle: self.motor.angle + from.motor.velocity * h,
                velocity: self.motor.velocity + d.theta_ddot * h,
            },
        }
    }
}

impl Plant {
    /// The derivatives of the compliant plant at stage `s` with the drive torque held.
    fn compliant_derivative(
        &self,
        s: &Stage,
        motor_nm: &Joints,
    ) -> Result<Derivative, KinematicsError> {
        let joint = self.params.joint;
        let mut spring_nm = Joints::zeros();
        let e = self.body.evaluate(
            &s.chain.pose,
            s.chain.pose.z.sin_cos(),
            &s.chain.velocity,
            |i, _u, q_dot| {
                let t =
                    joint.spring_torque_nm(s.motor.angle[i] - s.q[i], s.motor.velocity[i] - q_dot);
                spring_nm[i] = t;
                t
            },
        )?;
        let x_ddot = e.acceleration()?;
        let inv_jr = 1.0 / joint.rotor_inertia_kgm2;
        let theta_ddot = Joints::from_fn(|i, _| {
            let (theta, rate) = (s.motor.angle[i], s.motor.velocity[i]);
            let motor = if self.drive.has_ripple() {
                self.drive
                    .with_ripple_nm(motor_nm[i], &Vector2::new(theta.cos(), theta.sin()))
            } else {
                motor_nm[i]
            };
            (motor - self.losses.torque_nm(theta, rate) - spring_nm[i]) * inv_jr
        });
        Ok(Derivative {
            x_ddot,
            q_dot: e.q_dot,
            theta_ddot,
        })
    }

    /// One RK4 step of `h` of the compliant plant with the motor torque held.
    pub(super) fn compliant_rk4_step(
        &mut self,
        motor_nm: &Joints,
        h: f64,
    ) -> Result<(), KinematicsError> {
        let y0 = Stage {
            chain: self.state,
            q: self.joints,
            motor: self.motor,
        };
        let d1 = self.compliant_derivative(&y0, motor_nm)?;
        let y1 = y0.offset(&y0, &d1, h / 2.0);
        let d2 = self.compliant_derivative(&y1, motor_nm)?;
        let y2 = y0.offset(&y1, &d2, h / 2.0);
        let d3 = self.compliant_derivative(&y2, motor_nm)?;
        let y3 = y0.offset(&y2, &d3, h);
        let d4 = self.compliant_derivative(&y3, motor_nm)?;
        let ys = [&y0, &y1, &y2, &y3];
        let ds = [&d1, &d2, &d3, &d4];
        self.state = PlantState {
            pose: y0.chain.pose + rk4_increment(ys.map(|y| y.chain.velocity), h),
            velocity: y0.chain.velocity + rk4_increment(ds.map(|d| d.x_ddot), h),
        };
        self.joints += rk4_increment(ds.map(|d| d.q_dot), h);
        self.motor = MotorSide {
            angle: y0.motor.angle + rk4_increment(ys.map(|y| y.motor.velocity), h),
            velocity: y0.motor.velocity + rk4_increment(ds.map(|d| d.theta_ddot), h),
        };
        self.steps_since_resync += 1;
        if self.steps_since_resync >= JOINT_RESYNC_STEPS {
            self.joints = self.kin.inverse(&self.state.pose)?;
            self.steps_since_resync = 0;
        }
        Ok(())
    }

    /// Rotor angles (rad): what the encoders read; the crank angles when rigid.
    pub fn motor_angles(&self) -> Joints {
        if self.params.joint.is_compliant() {
            self.motor.angle
        } else {
            self.joints
        }
    }

    /// Rotor rates (rad/s); the crank rates when rigid.
    pub fn motor_velocities(&self) -> Result<Joints, KinematicsError> {
        if self.params.joint.is_compliant() {
            Ok(self.motor.velocity)
        } else {
            self.joint_velocities()
        }
    }

    /// Overwrite the rotor rates (tests start a compliant plant in motion); ignored when
    /// rigid.
    pub fn set_motor_velocity(&mut self, velocity: Joints) {
        self.motor.velocity = velocity;
    }

    /// The mechanical energy (J): the chain's kinetic energy, plus the rotors' and the
    /// springs' when compliant.
    pub fn mechanical_energy(&self) -> Result<f64, KinematicsError> {
        let chain = self.kinetic_energy()?;
        let joint = self.params.joint;
        if !joint.is_compliant() {
            return Ok(chain);
        }
        let rotors = 0.5 * joint.rotor_inertia_kgm2 * self.motor.velocity.norm_squared();
        let springs: f64 = (0..4)
            .map(|i| joint.spring_energy_j(self.motor.angle[i] - self.joints[i]))
            .sum();
        Ok(chain + rotors + springs)
    }

    /// The elastic modes (Hz, ascending) of the compliant robot linearised at its pose,
    /// without clearance and damping: `[J_r I₄, 0; 0, M(X)]` against
    /// `k [I₄, −Jm; −Jmᵀ, JmᵀJm]` in `(θ, X)`. Three more modes are at 0 Hz (the robot
    /// turning on its motors' free axes, which the controller holds). `None` when rigid.
    pub fn elastic_modes_hz(&self) -> Result<Option<[f64; 4]>, KinematicsError> {
        Ok(self.elastic_modes()?.map(|m| m.map(|(f, _)| f)))
    }

    /// [`Self::elastic_modes_hz`] with each mode's shape in `(θ, X)`, mass-normalised
    /// (`uᵀ diag(J_r I₄, M) u = 1`): a velocity along it excites that mode alone.
    pub fn elastic_modes(&self) -> Result<Option<[ElasticMode; 4]>, KinematicsError> {
        let joint = self.params.joint;
        if !joint.is_compliant() {
            return Ok(None);
        }
        let legs = self.kin.legs_at_pose(&self.state.pose)?;
        let jm = self.kin.inverse_jacobian(&legs);
        let e = self.body.evaluate(
            &self.state.pose,
            self.state.pose.z.sin_cos(),
            &Pose::zeros(),
            |_, _, _| 0.0,
        )?;
        let chain_mass = e.mass.to_matrix();
        let mut inv_sqrt_mass = SMatrix::<f64, 7, 7>::zeros();
        let root_jr = joint.rotor_inertia_kgm2.sqrt().recip();
        for i in 0..4 {
            inv_sqrt_mass[(i, i)] = root_jr;
        }
        // M(X)^(−1/2) from its symmetric eigen-decomposition.
        let eig = SymmetricEigen::new(chain_mass);
        let inv_root = eig.eigenvectors
            * nalgebra::Matrix3::from_diagonal(&eig.eigenvalues.map(|l| l.sqrt().recip()))
            * eig.eigenvectors.transpose();
        inv_sqrt_mass
            .fixed_view_mut::<3, 3>(4, 4)
            .copy_from(&inv_root);
        let k = joint.joint_stiffness_nm_per_rad;
        let mut stiffness = SMatrix::<f64, 7, 7>::zeros();
        for i in 0..4 {
            stiffness[(i, i)] = k;
        }
        stiffness.fixed_view_mut::<4, 3>(0, 4).copy_from(&(-k * jm));
        stiffness
            .fixed_view_mut::<3, 4>(4, 0)
            .copy_from(&(-k * jm.transpose()));
        stiffness
            .fixed_view_mut::<3, 3>(4, 4)
            .copy_from(&(k * jm.transpose() * jm));
        let modes = SymmetricEigen::new(inv_sqrt_mass * stiffness * inv_sqrt_mass);
        let mut order = [0usize, 1, 2, 3, 4, 5, 6];
        order.sort_by(|&a, &b| modes.eigenvalues[a].total_cmp(&modes.eigenvalues[b]));
        let mode = |k: usize| {
            let j = order[k];
            let hz = modes.eigenvalues[j].max(0.0).sqrt() / std::f64::consts::TAU;
            (hz, inv_sqrt_mass * modes.eigenvectors.column(j))
        };
        Ok(Some([mode(3), mode(4), mode(5), mode(6)]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dead_band_has_its_width_and_the_spring_its_energy() {
        let j = JointParams {
            rotor_inertia_kgm2: 0.01,
            joint_stiffness_nm_per_rad: 2.0e4,
            joint_damping_nms_per_rad: 3.0,
            joint_clearance_mrad: 2.0,
        };
        assert_eq!(j.deflection_rad(0.0009), 0.0);
        assert_eq!(j.deflection_rad(-0.001), 0.0);
        assert!((j.deflection_rad(0.0015) - 0.0005).abs() < 1e-15);
        assert!((j.deflection_rad(-0.003) + 0.002).abs() < 1e-15);
        // In the dead band nothing acts, not even the damper.
        assert_eq!(j.spring_torque_nm(0.0005, 10.0), 0.0);
        assert!((j.spring_torque_nm(0.002, 1.0) - (2.0e4 * 0.001 + 3.0)).abs() < 1e-12);
        assert!((j.spring_energy_j(0.002) - 0.5 * 2.0e4 * 1e-6).abs() < 1e-15);
        // The spring stores the work done on it: ∫ k d(δ) dδ from 0 to δ.
        let (mut work, n) = (0.0, 100_000);
        let end = 0.004;
        for s in 0..n {
            let mid = (f64::from(s) + 0.5) * end / f64::from(n);
            work += j.joint_stiffness_nm_per_rad * j.deflection_rad(mid) * end / f64::from(n);
        }
        assert!(
            (work - j.spring_energy_j(end)).abs() <= 1e-9 * work,
            "{work}"
        );
    }

    #[test]
    fn the_substep_rule_asks_for_h_of_a_twentieth_of_the_highest_period() {
        let j = JointParams {
            rotor_inertia_kgm2: 0.01,
            joint_stiffness_nm_per_rad: 1.0e5,
            ..JointParams::OFF
        };
        let f_hi = j.highest_frequency_bound_hz(0.034);
        let expected = (1.0e5f64 * (1.0 / 0.01 + 1.0 / 0.024)).sqrt() / std::f64::consts::TAU;
        assert!((f_hi - expected).abs() < 1e-9);
        let n = j.required_substeps(0.034, 10_000.0);
        assert_eq!(n, (20.0 * f_hi / 10_000.0).ceil() as u32);
        assert!(1e-4 / f64::from(n) <= 1.0 / (20.0 * f_hi));
        assert!(!JointParams::OFF.is_compliant());
    }
}
