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
use dualv_controller::kinematics::{Kinematics, KinematicsError, Legs, Pose, perp};
use nalgebra::{Matrix2x3, Matrix3, RowVector3, Vector2};
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};

/// Longest actuation delay the plant models (periods).
pub const MAX_DELAY_PERIODS: usize = 8;

/// How the noise of amplitude `a` counts enters an encoder reading; `x` is the true angle
/// in counts. The variances (count²) hold for a true angle whose fraction of a count is
/// uniformly distributed, the rounding then adding 1/12
/// ([`EncoderNoise::error_variance_counts2`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EncoderNoise {
    /// `round(x + u)`, u uniform in [−a, a]: variance a²/3 + 1/12 (0.417 at a = 1).
    #[default]
    Uniform,
    /// `round(x + n)`, n normal with standard deviation a: variance a² + 1/12.
    Gaussian,
    /// `round(x) + k`, k uniform in the integers {−n..n}, n = round(a): variance
    /// n(n+1)/3 + 1/12 (0.75 at a = 1).
    Integer,
    /// `round(x)`: quantisation only, variance 1/12; `a` is ignored.
    None,
}

impl EncoderNoise {
    /// Variance of the reading error `r − x` (count²) for amplitude `a`.
    pub fn error_variance_counts2(self, a: f64) -> f64 {
        1.0 / 12.0
            + match self {
                EncoderNoise::Uniform => a * a / 3.0,
                EncoderNoise::Gaussian => a * a,
                EncoderNoise::Integer => {
                    let n = a.round();
                    n * (n + 1.0) / 3.0
                }
                EncoderNoise::None => 0.0,
            }
    }

    /// The reading (counts, a whole number) of the true angle `x_counts` with noise of
    /// amplitude `a`, drawing from `rng`. Uniform draws one u64 per reading when `a > 0`
    /// (the plant's stream before the other models existed), Gaussian two, Integer one.
    pub fn read_counts(self, x_counts: f64, a: f64, rng: &mut impl Rng) -> f64 {
        match self {
            EncoderNoise::Uniform => {
                let jitter = if a > 0.0 {
                    a * (2.0 * unit_interval(rng) - 1.0)
                } else {
                    0.0
                };
                (x_counts + jitter).round()
            }
            EncoderNoise::Gaussian => {
                let jitter = if a > 0.0 {
                    // Box–Muller; 1 − u keeps the logarithm's argument in (0, 1].
                    let u1 = 1.0 - unit_interval(rng);
                    let u2 = unit_interval(rng);
                    a * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
                } else {
                    0.0
                };
                (x_counts + jitter).round()
            }
            EncoderNoise::Integer => {
                let n = a.round().max(0.0) as u64;
                let offset = if n > 0 {
                    // Uniform in 0..=2n by rejection-free widening multiply (bias < 2⁻⁵⁰).
                    let k = ((u128::from(rng.next_u64()) * u128::from(2 * n + 1)) >> 64) as f64;
                    k - n as f64
                } else {
                    0.0
                };
                x_counts.round() + offset
            }
            EncoderNoise::None => x_counts.round(),
        }
    }
}

/// A uniform number in [0, 1) from the top 53 bits of one draw.
fn unit_interval(rng: &mut impl Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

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
    /// The amplitude `a` of the encoder noise (counts; 0 = none), see [`EncoderNoise`].
    pub encoder_noise_counts: f64,
    pub encoder_noise_model: EncoderNoise,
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
            encoder_noise_model: EncoderNoise::Uniform,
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

/// `tanh` with its saturation taken early: for |x| ≥ 19.1, `tanh(x)` rounds to exactly
/// ±1 in f64 (1 − tanh x ≈ 2e^(−2x) < 2⁻⁵⁴), which libm finds only after its own test at 22
/// (through `expm1`). Bit for bit the same values: the Coulomb term is mostly saturated.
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

/// Mass matrix, velocity-product bias and kinematics at one state.
struct Dynamics {
    mass: Matrix3<f64>,
    bias: Pose,
    jm: nalgebra::Matrix4x3<f64>,
    q_dot: Joints,
    crank_dir: [Vector2<f64>; 4],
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

    /// What the encoders read: the true angle in counts of the configured resolution,
    /// with noise of amplitude `encoder_noise_counts` as `encoder_noise_model` says,
    /// quantized to a whole count ([`EncoderNoise::read_counts`]).
    pub fn encoder_reading(&mut self) -> Result<Joints, KinematicsError> {
        let q = self.joint_positions()?;
        let counts_per_rad = f64::from(self.params.encoder_counts_per_rev) / std::f64::consts::TAU;
        let (model, noise) = (
            self.params.encoder_noise_model,
            self.params.encoder_noise_counts,
        );
        Ok(q.map(|angle| {
            model.read_counts(angle * counts_per_rad, noise, &mut self.rng) / counts_per_rad
        }))
    }

    /// Kinetic energy `½ Ẋᵀ M(X) Ẋ` (J).
    pub fn kinetic_energy(&self) -> Result<f64, KinematicsError> {
        let d = self.dynamics(&self.state)?;
        Ok(0.5 * self.state.velocity.dot(&(d.mass * self.state.velocity)))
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
            p.coulomb_friction_nm * tanh_saturating(q_dot[i] / p.coulomb_smoothing_rad_s)
                + p.viscous_friction_nms_per_rad * q_dot[i]
                + p.cogging_amplitude_nm * (p.cogging_periods_per_rev * q[i]).sin()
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
        // Cogging only needs the crank angle modulo 2π, so atan2 of the crank direction
        // suffices (no full IK inside the integrator).
        let q = if self.params.cogging_amplitude_nm != 0.0 {
            Joints::from_fn(|i, _| d.crank_dir[i].y.atan2(d.crank_dir[i].x))
        } else {
            Joints::zeros()
        };
        let net = applied_nm - self.loss_torque(&q, &d.q_dot);
        let force = d.jm.transpose() * net - d.bias;
        d.mass
            .cholesky()
            .map(|c| c.solve(&force))
            .ok_or(KinematicsError::Singular)
    }

    /// `M(X)` and `Σ J_bᵀ M_b J̇_b Ẋ` summed over the plate, cranks and couplers.
    fn dynamics(&self, s: &PlantState) -> Result<Dynamics, KinematicsError> {
        let p = &self.params;
        let lp = self.kin.geometry().crank_length_m;
        let legs: Legs = self.kin.legs_at_pose(&s.pose)?;
        let jm = self.kin.inverse_jacobian(&legs);
        let x_dot = &s.velocity;
        let q_dot = jm * x_dot;
        let jdx = self.kin.jm_dot_xdot(&legs, &jm, x_dot);
        let j_phi = self.kin.coupler_jacobian(&legs, &jm);
        let phi_bias = self.kin.coupler_accel_bias(&legs, &q_dot, &jdx, x_dot.z);
        let omega = x_dot.z;

        // Plate: twist = Ẋ, no velocity-product term in these coordinates.
        let mut mass = Matrix3::from_diagonal(&Pose::new(
            p.plate_mass_kg,
            p.plate_mass_kg,
            p.plate_inertia_kgm2,
        ));
        // Cranks: rotation about the motor axis, q̇ = Jm Ẋ.
        mass += jm.transpose() * jm * p.crank_inertia_kgm2;
        let mut bias = jm.transpose() * jdx * p.crank_inertia_kgm2;
        // Couplers: centre of mass at mid-length, v_G = (Ḃ + Ċ)/2, ω = φ̇.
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
        Ok(Dynamics {
            mass,
            bias,
            jm,
            q_dot,
            crank_dir: legs.map(|l| l.u),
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

    /// Mean and variance of the reading error over `n` readings of true angles whose
    /// fraction of a count is spread uniformly (a golden-ratio sequence over 1000 counts).
    fn error_moments(model: EncoderNoise, a: f64, n: usize) -> (f64, f64) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut sum, mut sum2) = (0.0, 0.0);
        for i in 0..n {
            let x = 1000.0 * ((i as f64 * 0.618_033_988_749_895) % 1.0) - 500.0;
            let e = model.read_counts(x, a, &mut rng) - x;
            sum += e;
            sum2 += e * e;
        }
        let mean = sum / n as f64;
        (mean, sum2 / n as f64 - mean * mean)
    }

    #[test]
    fn each_noise_models_empirical_variance_matches_its_formula() {
        let n = 400_000;
        for (model, a, expected) in [
            (EncoderNoise::Uniform, 1.0, 1.0 / 3.0 + 1.0 / 12.0),
            (EncoderNoise::Uniform, 2.0, 4.0 / 3.0 + 1.0 / 12.0),
            (EncoderNoise::Gaussian, 1.0, 1.0 + 1.0 / 12.0),
            (EncoderNoise::Gaussian, 0.5, 0.25 + 1.0 / 12.0),
            (EncoderNoise::Integer, 1.0, 0.75),
            (EncoderNoise::Integer, 2.0, 2.0 + 1.0 / 12.0),
            (EncoderNoise::None, 1.0, 1.0 / 12.0),
            (EncoderNoise::Uniform, 0.0, 1.0 / 12.0),
        ] {
            assert!(
                (model.error_variance_counts2(a) - expected).abs() < 1e-12,
                "{model:?} a = {a}: formula"
            );
            let (mean, var) = error_moments(model, a, n);
            // Standard error of a variance estimate ~ var·sqrt(2/n) ≈ 0.2 % here; 2 % allowed.
            assert!(
                (var - expected).abs() < 0.02 * expected,
                "{model:?} a = {a}: variance {var} against {expected}"
            );
            assert!(
                mean.abs() < 0.01,
                "{model:?} a = {a}: unbiased, mean {mean}"
            );
        }
    }

    #[test]
    fn readings_are_whole_counts_and_integer_offsets_stay_within_a() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..10_000 {
            let x = i as f64 * 0.37;
            for model in [
                EncoderNoise::Uniform,
                EncoderNoise::Gaussian,
                EncoderNoise::Integer,
                EncoderNoise::None,
            ] {
                let r = model.read_counts(x, 2.0, &mut rng);
                assert_eq!(r, r.round(), "{model:?}");
            }
            let r = EncoderNoise::Integer.read_counts(x, 2.0, &mut rng);
            seen.insert((r - x.round()) as i64);
        }
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), vec![-2, -1, 0, 1, 2]);
    }

    #[test]
    fn the_uniform_model_draws_the_stream_it_always_drew() {
        // The reading before the models existed: round(x + a (2u − 1)), u from one draw.
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(42), ChaCha8Rng::seed_from_u64(42));
        for i in 0..1000 {
            let x = 1234.5678 + i as f64 * 0.01;
            let unit = (b.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            let before = (x + 1.0 * (2.0 * unit - 1.0)).round();
            assert_eq!(
                EncoderNoise::Uniform.read_counts(x, 1.0, &mut a).to_bits(),
                before.to_bits()
            );
        }
    }

    #[test]
    fn early_tanh_saturation_is_exact() {
        for k in 0..100_000 {
            let x = 19.0 + k as f64 * 1e-4;
            assert_eq!(tanh_saturating(x), x.tanh(), "{x}");
            assert_eq!(tanh_saturating(-x), (-x).tanh(), "{x}");
        }
        for x in [0.0, -0.0, 0.3, -7.5, 19.09] {
            assert_eq!(tanh_saturating(x).to_bits(), x.tanh().to_bits(), "{x}");
        }
    }
}
