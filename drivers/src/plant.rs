//! The simulated Dual-V (controller-spec §2): the rigid-body "truth" behind the loopback
//! drive. Plate (with the optional payload), four cranks with rotor and counter-mass
//! inertia, four couplers as rigid bodies with their own mass and inertia; smoothed
//! Coulomb and viscous friction, cogging, torque saturation, actuation delay, encoder
//! quantization and seeded noise. It is deliberately *not* the controller's lumped model.
//!
//! Equations of motion in the operational coordinates `X` (Kane / virtual work): with
//! every body's planar twist `v_b = J_b Ẋ` and constant inertia `M_b`,
//! `M(X) Ẍ + Σ J_bᵀ M_b (J̇_b Ẋ) = Jmᵀ (Γ − Γ_friction − Γ_cogging)`, `M = Σ J_bᵀ M_b J_b`,
//! integrated by fixed-step RK4 with the torque held over the control period.

use dualv_controller::Joints;
use dualv_controller::kinematics::{Kinematics, KinematicsError, Pose, cross, perp};
use nalgebra::{Matrix3, Vector2};
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};

/// Longest actuation delay the plant models (periods).
pub const MAX_DELAY_PERIODS: usize = 8;

/// Physical parameters of the simulated plant ("truth"), SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantParams {
    /// Plate mass (kg), payload included when the scenario has one.
    pub plate_mass_kg: f64,
    /// Plate inertia about its centre (kg·m²), payload included.
    pub plate_inertia_kgm2: f64,
    /// Crank + rotor + counter-mass about the motor axis (kg·m²).
    pub crank_inertia_kgm2: f64,
    pub coupler_mass_kg: f64,
    /// Coupler inertia about its centre of mass (kg·m²), which sits at mid-length.
    pub coupler_inertia_kgm2: f64,
    pub coulomb_friction_nm: f64,
    /// Coulomb friction is `F tanh(q̇ / this)` (rad/s).
    pub coulomb_smoothing_rad_s: f64,
    pub viscous_friction_nms_per_rad: f64,
    /// Cogging `A sin(N q)`.
    pub cogging_amplitude_nm: f64,
    pub cogging_periods_per_rev: f64,
    /// Commanded torque is saturated at ± this (N·m).
    pub torque_limit_nm: f64,
    pub encoder_counts_per_rev: u32,
    /// Uniform noise of ± this many counts on every reading (0 = none).
    pub encoder_noise_counts: f64,
    /// Periods between a torque command and its effect (0..=MAX_DELAY_PERIODS).
    pub actuation_delay_periods: usize,
    /// RK4 steps per control period.
    pub substeps: u32,
    pub seed: u64,
}

impl PlantParams {
    /// The spec's default plant, scenario 1 (no payload).
    pub fn dual_v_default() -> Self {
        Self {
            plate_mass_kg: 1.2,
            plate_inertia_kgm2: 0.006,
            crank_inertia_kgm2: 0.034,
            coupler_mass_kg: 0.30,
            coupler_inertia_kgm2: 0.0016,
            coulomb_friction_nm: 0.2,
            coulomb_smoothing_rad_s: 0.01,
            viscous_friction_nms_per_rad: 0.3,
            cogging_amplitude_nm: 0.05,
            cogging_periods_per_rev: 32.0,
            torque_limit_nm: 127.0,
            encoder_counts_per_rev: 1 << 20,
            encoder_noise_counts: 1.0,
            actuation_delay_periods: 1,
            substeps: 4,
            seed: 42,
        }
    }

    /// An ideal plant: no friction, cogging, delay, quantization or noise.
    pub fn ideal(mut self) -> Self {
        self.coulomb_friction_nm = 0.0;
        self.viscous_friction_nms_per_rad = 0.0;
        self.cogging_amplitude_nm = 0.0;
        self.encoder_noise_counts = 0.0;
        self.actuation_delay_periods = 0;
        self
    }

    /// The plate's lumped equivalent (spec §2): `m_tp = m_p + 4 m_c/2`,
    /// `I_tp = I_p + 4 (m_c/2) (d/2)²`: what the adaptation should find.
    pub fn lumped_plate(&self, plate_joint_spacing_m: f64) -> (f64, f64) {
        let half_couplers = 4.0 * self.coupler_mass_kg / 2.0;
        (
            self.plate_mass_kg + half_couplers,
            self.plate_inertia_kgm2 + half_couplers * (plate_joint_spacing_m / 2.0).powi(2),
        )
    }
}

/// Position and velocity of the plate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    pub pose: Pose,
    pub velocity: Pose,
}

/// Mass matrix, velocity-product bias and kinematics at one state.
#[derive(Debug, Clone, Copy)]
struct Dynamics {
    /// Upper triangle of the symmetric `M(X)`: `[m00, m01, m02, m11, m12, m22]`.
    mass: [f64; 6],
    bias: Pose,
    jm: nalgebra::Matrix4x3<f64>,
    q_dot: Joints,
    crank_dir: [Vector2<f64>; 4],
}

/// The full symmetric matrix from its upper triangle.
fn full_mass(m: &[f64; 6]) -> Matrix3<f64> {
    Matrix3::new(m[0], m[1], m[2], m[1], m[3], m[4], m[2], m[4], m[5])
}

/// `M += w v vᵀ` on the upper triangle.
#[inline(always)]
fn add_outer(mass: &mut [f64; 6], v: &Pose, w: f64) {
    let (wx, wy, wz) = (w * v.x, w * v.y, w * v.z);
    mass[0] += wx * v.x;
    mass[1] += wx * v.y;
    mass[2] += wx * v.z;
    mass[3] += wy * v.y;
    mass[4] += wy * v.z;
    mass[5] += wz * v.z;
}

/// Solve `M a = f` for a symmetric positive definite 3×3 `M` (upper triangle) by
/// Cholesky; `None` when `M` is not positive definite (as nalgebra's `cholesky()`).
#[inline]
fn solve_spd3(m: &[f64; 6], f: &Pose) -> Option<Pose> {
    if !(m[0] > 0.0) {
        return None;
    }
    let l00 = m[0].sqrt();
    let l10 = m[1] / l00;
    let l20 = m[2] / l00;
    let d11 = m[3] - l10 * l10;
    if !(d11 > 0.0) {
        return None;
    }
    let l11 = d11.sqrt();
    let l21 = (m[4] - l20 * l10) / l11;
    let d22 = m[5] - l20 * l20 - l21 * l21;
    if !(d22 > 0.0) {
        return None;
    }
    let l22 = d22.sqrt();
    // L y = f, then Lᵀ a = y.
    let y0 = f.x / l00;
    let y1 = (f.y - l10 * y0) / l11;
    let y2 = (f.z - l20 * y0 - l21 * y1) / l22;
    let a2 = y2 / l22;
    let a1 = (y1 - l21 * a2) / l11;
    let a0 = (y0 - l10 * a1 - l20 * a2) / l00;
    Some(Pose::new(a0, a1, a2))
}

/// `sin(n q)` from the crank direction `u = (cos q, sin q)`: the imaginary part of
/// `(u.x + i u.y)ⁿ` by repeated squaring, a few multiplications instead of `atan2` and
/// `sin` (the cogging term is evaluated in every RK4 stage).
#[inline]
fn sin_multiple(u: &Vector2<f64>, n: u32) -> f64 {
    let (mut re, mut im) = (1.0, 0.0);
    let (mut base_re, mut base_im) = (u.x, u.y);
    let mut e = n;
    while e > 0 {
        if e & 1 == 1 {
            (re, im) = (re * base_re - im * base_im, re * base_im + im * base_re);
        }
        e >>= 1;
        if e > 0 {
            (base_re, base_im) = (
                base_re * base_re - base_im * base_im,
                2.0 * base_re * base_im,
            );
        }
    }
    im
}

/// Largest cogging period count evaluated by repeated squaring; beyond it (or for a
/// non-integer count) the angle goes through `atan2` and `sin`.
const MAX_INTEGER_COGGING_PERIODS: f64 = 4096.0;

/// `tanh` with its saturation taken early: for |x| ≥ 19.1, `tanh(x)` rounds to exactly
/// ±1 in f64 (1 − tanh x ≈ 2e^(−2x) < 2⁻⁵⁴), which libm finds only after its own test at 22.
#[inline]
fn tanh_saturating(x: f64) -> f64 {
    if x >= 19.1 {
        1.0
    } else if x <= -19.1 {
        -1.0
    } else {
        x.tanh()
    }
}

/// `n` as a `u32` when it is a whole number in `[0, MAX_INTEGER_COGGING_PERIODS]`.
fn integer_periods(n: f64) -> Option<u32> {
    (n.fract() == 0.0 && (0.0..=MAX_INTEGER_COGGING_PERIODS).contains(&n)).then_some(n as u32)
}

/// The rigid-body Dual-V.
#[derive(Debug, Clone)]
pub struct Plant {
    kin: Kinematics,
    params: PlantParams,
    period_s: f64,
    state: PlantState,
    /// Commands waiting out the actuation delay (ring of `delay + 1` slots).
    delay_line: [Joints; MAX_DELAY_PERIODS + 1],
    delay_head: usize,
    rng: ChaCha8Rng,
    time_s: f64,
    /// `cogging_periods_per_rev` when it is a whole number (the cogging sine then comes
    /// from the crank direction by complex powers), else `None`.
    cogging_integer_periods: Option<u32>,
}

impl Plant {
    /// A plant at rest at `pose`.
    pub fn new(
        kin: Kinematics,
        params: PlantParams,
        rate_hz: f64,
        pose: Pose,
    ) -> Result<Self, KinematicsError> {
        kin.legs_at_pose(&pose)?;
        Ok(Self {
            kin,
            params: PlantParams {
                actuation_delay_periods: params.actuation_delay_periods.min(MAX_DELAY_PERIODS),
                substeps: params.substeps.max(1),
                ..params
            },
            period_s: 1.0 / rate_hz,
            state: PlantState {
                pose,
                velocity: Pose::zeros(),
            },
            delay_line: [Joints::zeros(); MAX_DELAY_PERIODS + 1],
            delay_head: 0,
            rng: ChaCha8Rng::seed_from_u64(params.seed),
            time_s: 0.0,
            cogging_integer_periods: integer_periods(params.cogging_periods_per_rev),
        })
    }

    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    pub fn state(&self) -> &PlantState {
        &self.state
    }

    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    pub fn kinematics(&self) -> &Kinematics {
        &self.kin
    }

    /// True joint angles (rad).
    pub fn joint_positions(&self) -> Result<Joints, KinematicsError> {
        self.kin.inverse(&self.state.pose)
    }

    /// What the encoders read: the true angle quantized to the configured counts per
    /// revolution, plus uniform noise of ± `encoder_noise_counts` counts.
    pub fn encoder_reading(&mut self) -> Result<Joints, KinematicsError> {
        let q = self.joint_positions()?;
        let counts_per_rad = f64::from(self.params.encoder_counts_per_rev) / std::f64::consts::TAU;
        let noise = self.params.encoder_noise_counts;
        Ok(q.map(|angle| {
            let jitter = if noise > 0.0 {
                let unit = (self.rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
                noise * (2.0 * unit - 1.0)
            } else {
                0.0
            };
            (angle * counts_per_rad + jitter).round() / counts_per_rad
        }))
    }

    /// Kinetic energy `½ Ẋᵀ M(X) Ẋ` (J).
    pub fn kinetic_energy(&self) -> Result<f64, KinematicsError> {
        let d = self.dynamics(&self.state)?;
        Ok(0.5
            * self
                .state
                .velocity
                .dot(&(full_mass(&d.mass) * self.state.velocity)))
    }

    /// Joint velocities `Jm Ẋ` (rad/s).
    pub fn joint_velocities(&self) -> Result<Joints, KinematicsError> {
        Ok(self.dynamics(&self.state)?.q_dot)
    }

    /// Friction and cogging torque the motors lose at joint state (q, q̇).
    /// The cogging term is periodic in q, so q may be given modulo 2π.
    pub fn loss_torque(&self, q: &Joints, q_dot: &Joints) -> Joints {
        let p = &self.params;
        Joints::from_fn(|i, _| {
            p.coulomb_friction_nm * (q_dot[i] / p.coulomb_smoothing_rad_s).tanh()
                + p.viscous_friction_nms_per_rad * q_dot[i]
                + p.cogging_amplitude_nm * (p.cogging_periods_per_rev * q[i]).sin()
        })
    }

    /// [`Self::loss_torque`] from the crank directions `u_i = (cos q_i, sin q_i)` instead
    /// of the angles: the same values (to rounding) without `atan2` in the integrator.
    fn loss_torque_at(&self, crank_dir: &[Vector2<f64>; 4], q_dot: &Joints) -> Joints {
        let p = &self.params;
        Joints::from_fn(|i, _| {
            let cogging = if p.cogging_amplitude_nm == 0.0 {
                0.0
            } else if let Some(n) = self.cogging_integer_periods {
                p.cogging_amplitude_nm * sin_multiple(&crank_dir[i], n)
            } else {
                let q = crank_dir[i].y.atan2(crank_dir[i].x);
                p.cogging_amplitude_nm * (p.cogging_periods_per_rev * q).sin()
            };
            p.coulomb_friction_nm * tanh_saturating(q_dot[i] / p.coulomb_smoothing_rad_s)
                + p.viscous_friction_nms_per_rad * q_dot[i]
                + cogging
        })
    }

    /// Saturate a command at the torque limit (non-finite values become zero torque).
    pub fn saturate(&self, torque_nm: &Joints) -> Joints {
        let limit = self.params.torque_limit_nm;
        torque_nm.map(|t| {
            if t.is_finite() {
                t.clamp(-limit, limit)
            } else {
                0.0
            }
        })
    }

    /// Advance one control period with the commanded torque; the torque that acts is the
    /// command of `actuation_delay_periods` periods ago, saturated.
    pub fn step(&mut self, commanded_nm: &Joints) -> Result<(), KinematicsError> {
        let slots = self.params.actuation_delay_periods + 1;
        self.delay_line[self.delay_head] = self.saturate(commanded_nm);
        let applied = self.delay_line[(self.delay_head + 1) % slots];
        self.delay_head = (self.delay_head + 1) % slots;
        self.advance(&applied, self.period_s)?;
        self.time_s += self.period_s;
        Ok(())
    }

    /// Integrate the motion for `duration_s` with the applied joint torque held constant
    /// (no delay, no saturation), by RK4 in `substeps` steps.
    pub fn advance(&mut self, applied_nm: &Joints, duration_s: f64) -> Result<(), KinematicsError> {
        let h = duration_s / f64::from(self.params.substeps);
        for _ in 0..self.params.substeps {
            let s0 = self.state;
            let k1 = self.acceleration(&s0, applied_nm)?;
            let s1 = Self::offset(&s0, &s0.velocity, &k1, h / 2.0);
            let k2 = self.acceleration(&s1, applied_nm)?;
            let s2 = Self::offset(&s0, &s1.velocity, &k2, h / 2.0);
            let k3 = self.acceleration(&s2, applied_nm)?;
            let s3 = Self::offset(&s0, &s2.velocity, &k3, h);
            let k4 = self.acceleration(&s3, applied_nm)?;
            self.state = PlantState {
                pose: s0.pose
                    + (s0.velocity + 2.0 * s1.velocity + 2.0 * s2.velocity + s3.velocity)
                        * (h / 6.0),
                velocity: s0.velocity + (k1 + 2.0 * k2 + 2.0 * k3 + k4) * (h / 6.0),
            };
        }
        Ok(())
    }

    fn offset(s: &PlantState, velocity: &Pose, acceleration: &Pose, h: f64) -> PlantState {
        PlantState {
            pose: s.pose + velocity * h,
            velocity: s.velocity + acceleration * h,
        }
    }

    /// Ẍ from the equations of motion.
    #[inline]
    fn acceleration(&self, s: &PlantState, applied_nm: &Joints) -> Result<Pose, KinematicsError> {
        let d = self.dynamics(s)?;
        // Cogging only needs the crank angle modulo 2π: it comes from the crank direction
        // (no full IK inside the integrator).
        let net = applied_nm - self.loss_torque_at(&d.crank_dir, &d.q_dot);
        let force = d.jm.tr_mul(&net) - d.bias;
        solve_spd3(&d.mass, &force).ok_or(KinematicsError::Singular)
    }

    /// `M(X)` and `Σ J_bᵀ M_b J̇_b Ẋ` summed over the plate, cranks and couplers, leg by
    /// leg as rank-one updates of the symmetric `M` (the same sums as
    /// `Σ J_bᵀ M_b J_b`, without forming the 2×3 and 3×3 products).
    #[inline]
    fn dynamics(&self, s: &PlantState) -> Result<Dynamics, KinematicsError> {
        let p = &self.params;
        let lp = self.kin.geometry().crank_length_m;
        let ld2 = self.kin.geometry().coupler_length_m.powi(2);
        let sin_cos_theta = s.pose.z.sin_cos();
        let x_dot = &s.velocity;
        let omega = x_dot.z;
        let p_dot = Vector2::new(x_dot.x, x_dot.y);

        // Plate: twist = Ẋ, no velocity-product term in these coordinates.
        let mut mass = [
            p.plate_mass_kg,
            0.0,
            0.0,
            p.plate_mass_kg,
            0.0,
            p.plate_inertia_kgm2,
        ];
        let mut bias = Pose::zeros();
        let mut jm = nalgebra::Matrix4x3::zeros();
        let mut q_dot = Joints::zeros();
        let mut crank_dir = [Vector2::zeros(); 4];
        for i in 0..4 {
            // One leg at a time (no array of legs to build and copy).
            let (leg, _, _) = self.kin.leg_at_pose(&s.pose, sin_cos_theta, i)?;
            let d = &leg.delta;
            // Crank: q̇ᵢ = Jmᵢ Ẋ (eq. 1) and q̈ᵢ at Ẍ = 0 (Kinematics::jm_dot_xdot).
            let den = lp * cross(&leg.u, d);
            let jm_i = Pose::new(d.x, d.y, cross(&leg.r, d)) / den;
            let qd = jm_i.dot(x_dot);
            let eu = perp(&leg.u);
            let er = perp(&leg.r);
            let delta_dot = p_dot + omega * er - lp * qd * eu;
            let d_dot_u = d.dot(&leg.u);
            let jdx = (delta_dot.norm_squared() - omega * omega * d.dot(&leg.r)
                + lp * qd * qd * d_dot_u)
                / den;
            add_outer(&mut mass, &jm_i, p.crank_inertia_kgm2);
            bias += jm_i * (jdx * p.crank_inertia_kgm2);
            // Coupler rotation φ̇ᵢ = J_φᵢ Ẋ and φ̈ᵢ at Ẍ = 0 (Kinematics::coupler_jacobian,
            // coupler_accel_bias).
            let j_rot = (Pose::new(-d.y, d.x, d.dot(&leg.r)) - jm_i * (lp * d_dot_u)) / ld2;
            let phi_bias = (-omega * omega * cross(d, &leg.r) - lp * jdx * d_dot_u
                + lp * qd * qd * cross(d, &leg.u))
                / ld2;
            add_outer(&mut mass, &j_rot, p.coupler_inertia_kgm2);
            bias += j_rot * (phi_bias * p.coupler_inertia_kgm2);
            // Coupler translation: centre of mass at mid-length, v_G = (Ḃ + Ċ)/2; the rows
            // of J_G = ½ (e_u l_p Jmᵢ + [I₂ | e_r]) and a_G at Ẍ = 0.
            let com_x = (jm_i * (eu.x * lp) + Pose::new(1.0, 0.0, er.x)) * 0.5;
            let com_y = (jm_i * (eu.y * lp) + Pose::new(0.0, 1.0, er.y)) * 0.5;
            let a_com = (eu * (lp * jdx) - leg.u * (lp * qd * qd) - leg.r * (omega * omega)) * 0.5;
            add_outer(&mut mass, &com_x, p.coupler_mass_kg);
            add_outer(&mut mass, &com_y, p.coupler_mass_kg);
            bias += (com_x * a_com.x + com_y * a_com.y) * p.coupler_mass_kg;
            jm.set_row(i, &jm_i.transpose());
            q_dot[i] = qd;
            crank_dir[i] = leg.u;
        }
        Ok(Dynamics {
            mass,
            bias,
            jm,
            q_dot,
            crank_dir,
        })
    }

    /// Put the plant at rest at `pose` (tests and resets).
    pub fn reset_to(&mut self, pose: Pose) -> Result<(), KinematicsError> {
        self.kin.legs_at_pose(&pose)?;
        self.state = PlantState {
            pose,
            velocity: Pose::zeros(),
        };
        self.delay_line = [Joints::zeros(); MAX_DELAY_PERIODS + 1];
        Ok(())
    }

    /// Overwrite the velocity (tests of energy conservation start from motion).
    pub fn set_velocity(&mut self, velocity: Pose) {
        self.state.velocity = velocity;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualv_controller::Geometry;
    use nalgebra::{Matrix2x3, RowVector3};

    fn plant() -> Plant {
        let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
        Plant::new(kin, PlantParams::dual_v_default(), 10_000.0, Pose::zeros()).expect("home")
    }

    /// The textbook assembly `M = Σ J_bᵀ M_b J_b`, `b = Σ J_bᵀ M_b J̇_b Ẋ` with the
    /// kinematics' own Jacobians (the plant's form before it was fused leg by leg).
    fn reference_dynamics(plant: &Plant, s: &PlantState) -> (Matrix3<f64>, Pose) {
        let p = &plant.params;
        let kin = &plant.kin;
        let lp = kin.geometry().crank_length_m;
        let legs = kin.legs_at_pose(&s.pose).expect("reachable");
        let jm = kin.inverse_jacobian(&legs);
        let x_dot = &s.velocity;
        let q_dot = jm * x_dot;
        let jdx = kin.jm_dot_xdot(&legs, &jm, x_dot);
        let j_phi = kin.coupler_jacobian(&legs, &jm);
        let phi_bias = kin.coupler_accel_bias(&legs, &q_dot, &jdx, x_dot.z);
        let omega = x_dot.z;
        let mut mass = Matrix3::from_diagonal(&Pose::new(
            p.plate_mass_kg,
            p.plate_mass_kg,
            p.plate_inertia_kgm2,
        ));
        mass += jm.transpose() * jm * p.crank_inertia_kgm2;
        let mut bias = jm.transpose() * jdx * p.crank_inertia_kgm2;
        for (i, leg) in legs.iter().enumerate() {
            let eu = perp(&leg.u);
            let er = perp(&leg.r);
            let jm_row: RowVector3<f64> = jm.row(i).into_owned();
            let j_elbow: Matrix2x3<f64> = eu * jm_row * lp;
            let j_joint = Matrix2x3::new(1.0, 0.0, er.x, 0.0, 1.0, er.y);
            let j_com = (j_elbow + j_joint) * 0.5;
            let a_elbow: Vector2<f64> = eu * (lp * jdx[i]) - leg.u * (lp * q_dot[i] * q_dot[i]);
            let a_joint: Vector2<f64> = -leg.r * (omega * omega);
            let a_com = (a_elbow + a_joint) * 0.5;
            let j_rot = j_phi.row(i);
            mass += j_com.transpose() * j_com * p.coupler_mass_kg
                + j_rot.transpose() * j_rot * p.coupler_inertia_kgm2;
            bias += j_com.transpose() * a_com * p.coupler_mass_kg
                + j_rot.transpose() * (phi_bias[i] * p.coupler_inertia_kgm2);
        }
        (mass, bias)
    }

    /// States over the workspace, deterministic.
    fn states() -> impl Iterator<Item = PlantState> {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut unit = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
        (0..2000).map(move |_| PlantState {
            pose: Pose::new(0.04 * unit(), 0.04 * unit(), 0.3 * unit()),
            velocity: Pose::new(0.5 * unit(), 0.5 * unit(), 3.0 * unit()),
        })
    }

    #[test]
    fn fused_mass_matrix_and_bias_equal_the_body_by_body_assembly() {
        let plant = plant();
        let mut checked = 0;
        for s in states() {
            let Ok(d) = plant.dynamics(&s) else { continue };
            let (mass, bias) = reference_dynamics(&plant, &s);
            let fused = full_mass(&d.mass);
            assert!(
                (fused - mass).amax() <= 1e-12 * mass.amax(),
                "M differs at {s:?}: {fused} vs {mass}"
            );
            assert!(
                (d.bias - bias).amax() <= 1e-12 * bias.amax().max(1e-9),
                "bias differs at {s:?}: {} vs {bias}",
                d.bias
            );
            let legs = plant.kin.legs_at_pose(&s.pose).expect("reachable");
            let jm = plant.kin.inverse_jacobian(&legs);
            assert!((d.jm - jm).amax() <= 1e-12 * jm.amax());
            assert!((d.q_dot - jm * s.velocity).amax() <= 1e-12 * d.q_dot.amax().max(1e-9));
            // And the hand-written Cholesky solves like nalgebra's.
            let f = Pose::new(1.0, -2.0, 0.3);
            let a = solve_spd3(&d.mass, &f).expect("positive definite");
            let expected = mass.cholesky().expect("positive definite").solve(&f);
            assert!((a - expected).amax() <= 1e-10 * expected.amax());
            checked += 1;
        }
        assert!(
            checked > 1000,
            "most sampled states are reachable: {checked}"
        );
    }

    #[test]
    fn solve_refuses_a_matrix_that_is_not_positive_definite() {
        let f = Pose::new(1.0, 1.0, 1.0);
        assert!(solve_spd3(&[1.0, 0.0, 0.0, 1.0, 0.0, 0.0], &f).is_none());
        assert!(solve_spd3(&[1.0, 2.0, 0.0, 1.0, 0.0, 1.0], &f).is_none());
        assert!(solve_spd3(&[-1.0, 0.0, 0.0, 1.0, 0.0, 1.0], &f).is_none());
        assert!(solve_spd3(&[f64::NAN, 0.0, 0.0, 1.0, 0.0, 1.0], &f).is_none());
    }

    #[test]
    fn cogging_sine_from_the_crank_direction_equals_sin_of_n_atan2() {
        let mut worst: f64 = 0.0;
        for k in 0..200_000 {
            let q = -std::f64::consts::PI + std::f64::consts::TAU * (k as f64 + 0.37) / 200_000.0;
            let u = Vector2::new(q.cos(), q.sin());
            for n in [0u32, 1, 2, 3, 7, 32, 33, 100] {
                let expected = (f64::from(n) * u.y.atan2(u.x)).sin();
                worst = worst.max((sin_multiple(&u, n) - expected).abs());
            }
        }
        assert!(worst <= 1e-12, "worst |difference| {worst:e}");
    }

    #[test]
    fn loss_torque_from_crank_directions_equals_the_angle_form() {
        let mut p = plant();
        for (n, integer) in [(32.0, true), (32.5, false), (5000.0, false)] {
            p.params.cogging_periods_per_rev = n;
            p.cogging_integer_periods = integer_periods(n);
            assert_eq!(p.cogging_integer_periods.is_some(), integer, "{n}");
            for k in 0..10_000 {
                // Angles in (−π, π): a non-integer count is not 2π-periodic, and the
                // crank direction only knows the angle modulo 2π (as the old atan2 form).
                let a = -3.1 + 6.2 * k as f64 / 10_000.0;
                let t = k as f64 * 1e-3;
                let q = Joints::new(a, -a, 0.9 * a, -0.5 * a);
                let q_dot = Joints::new((7.0 * t).sin(), 0.003 * (5.0 * t).cos(), -0.3, 40.0 * t);
                let dirs = std::array::from_fn(|i| Vector2::new(q[i].cos(), q[i].sin()));
                let fast = p.loss_torque_at(&dirs, &q_dot);
                let slow = p.loss_torque(&q, &q_dot);
                assert!((fast - slow).amax() <= 1e-12, "{fast} vs {slow}");
            }
        }
    }

    #[test]
    fn early_tanh_saturation_is_exact() {
        for k in 0..100_000 {
            let x = 19.0 + k as f64 * 1e-4;
            assert_eq!(tanh_saturating(x), x.tanh(), "{x}");
            assert_eq!(tanh_saturating(-x), (-x).tanh(), "{x}");
        }
        assert_eq!(tanh_saturating(0.3), 0.3f64.tanh());
    }
}
