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
//!
//! One room per effect: [`rigid`] the rigid-body dynamics, [`losses`] friction and
//! cogging, [`encoder`] the encoder model; this file holds the state, the integrator, the
//! actuation (saturation, delay) and the readings.

mod compliance;
mod drive;
mod encoder;
mod losses;
mod rigid;

pub use compliance::JointParams;
pub use drive::DriveParams;
pub use encoder::{EncoderNoise, SensingParams};
pub use losses::FrictionParams;

use dualv_controller::Joints;
use dualv_controller::kinematics::{Kinematics, KinematicsError, Pose};
use rand_chacha::ChaCha8Rng;
use rand_core::SeedableRng;

use compliance::MotorSide;
use drive::DriveDynamics;
use losses::MotorLosses;
use rigid::RigidBody;

/// Longest actuation delay the plant models (periods).
pub const MAX_DELAY_PERIODS: usize = 8;

/// RK4 steps after which the integrated joint angles are set back to the inverse
/// kinematics of the pose (their drift from it is ~1e-15 rad per step, see
/// [`Plant::advance`]); 0.1 s at 10 kHz.
const JOINT_RESYNC_STEPS: u32 = 1000;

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
    /// Current loop, torque-constant error and ripple ([`DriveParams`]; off in
    /// [`PlantParams::ideal`] and by default).
    pub drive: DriveParams,
    /// Measurement delay and interpolation error ([`SensingParams`]; off likewise).
    pub sensing: SensingParams,
    /// Stribeck and position-dependent friction ([`FrictionParams`]; off likewise).
    pub friction: FrictionParams,
    /// Compliance and clearance between motor and crank ([`JointParams`]; rigid likewise).
    pub joint: JointParams,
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
            drive: DriveParams::OFF,
            sensing: SensingParams::OFF,
            friction: FrictionParams::OFF,
            joint: JointParams::OFF,
        }
    }

    /// An ideal plant: no friction, cogging, delay, quantization or noise, and none of
    /// the effects of a real robot (drive, sensing, friction beyond Coulomb + viscous, joint compliance).
    pub fn ideal(mut self) -> Self {
        self.drive = DriveParams::OFF;
        self.sensing = SensingParams::OFF;
        self.friction = FrictionParams::OFF;
        self.joint = JointParams::OFF;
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

/// The rigid-body Dual-V.
#[derive(Debug, Clone)]
pub struct Plant {
    kin: Kinematics,
    params: PlantParams,
    body: RigidBody,
    losses: MotorLosses,
    drive: DriveDynamics,
    period_s: f64,
    state: PlantState,
    /// The true crank angles, integrated with the pose (what the encoders read when the
    /// joints are rigid).
    joints: Joints,
    /// The rotors' angles and rates (integrated only when the joints are compliant).
    motor: MotorSide,
    /// RK4 steps since `joints` was last set from the inverse kinematics.
    steps_since_resync: u32,
    /// Commands waiting out the actuation delay (ring of `delay + 1` slots).
    delay_line: [Joints; MAX_DELAY_PERIODS + 1],
    delay_head: usize,
    /// The encoder-side angles of the last `MAX_DELAY_PERIODS + 1` periods (ring, newest
    /// at `history_head`), for the measurement delay.
    history: [Joints; MAX_DELAY_PERIODS + 1],
    history_head: usize,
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
        let joints = kin.inverse(&pose)?;
        kin.legs_at_pose(&pose)?;
        let compliant = params.joint.is_compliant();
        // The chain carries the crank side; the rotor has its own state.
        let chain = PlantParams {
            crank_inertia_kgm2: params.crank_inertia_kgm2 - params.joint.rotor_inertia_kgm2,
            ..params
        };
        let substeps = if compliant {
            params.substeps.max(
                params
                    .joint
                    .required_substeps(params.crank_inertia_kgm2, rate_hz),
            )
        } else {
            params.substeps.max(1)
        };
        Ok(Self {
            kin,
            params: PlantParams {
                actuation_delay_periods: params.actuation_delay_periods.min(MAX_DELAY_PERIODS),
                sensing: SensingParams {
                    measurement_delay_periods: params
                        .sensing
                        .measurement_delay_periods
                        .min(MAX_DELAY_PERIODS),
                    ..params.sensing
                },
                substeps,
                ..params
            },
            body: RigidBody::of(if compliant { &chain } else { &params }, &kin),
            losses: MotorLosses::of(&params),
            drive: DriveDynamics::new(params.drive),
            period_s: 1.0 / rate_hz,
            state: PlantState {
                pose,
                velocity: Pose::zeros(),
            },
            joints,
            motor: MotorSide {
                angle: joints,
                velocity: Joints::zeros(),
            },
            steps_since_resync: 0,
            delay_line: [Joints::zeros(); MAX_DELAY_PERIODS + 1],
            delay_head: 0,
            history: [joints; MAX_DELAY_PERIODS + 1],
            history_head: 0,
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

    /// True joint angles (rad): the inverse kinematics of the pose. The encoders read
    /// the angles integrated with the motion, equal to these to ~1e-13 rad.
    pub fn joint_positions(&self) -> Result<Joints, KinematicsError> {
        self.kin.inverse(&self.state.pose)
    }

    /// What the encoders read: the true angle of `measurement_delay_periods` periods ago
    /// in counts of the configured resolution, plus the interpolation error, with noise of
    /// amplitude `encoder_noise_counts` as `encoder_noise_model` says, quantized to a
    /// whole count ([`EncoderNoise::read_counts`]).
    pub fn encoder_reading(&mut self) -> Result<Joints, KinematicsError> {
        let counts_per_rad = f64::from(self.params.encoder_counts_per_rev) / std::f64::consts::TAU;
        let (model, noise, sensing) = (
            self.params.encoder_noise_model,
            self.params.encoder_noise_counts,
            self.params.sensing,
        );
        let delay = sensing.measurement_delay_periods;
        let angles = if delay == 0 {
            self.motor_angles()
        } else {
            self.history[(self.history_head + self.history.len() - delay) % self.history.len()]
        };
        Ok(angles.map(|angle| {
            let mut counts = angle * counts_per_rad;
            if sensing.encoder_interpolation_error_counts != 0.0 {
                counts += sensing.interpolation_error_counts(angle);
            }
            model.read_counts(counts, noise, &mut self.rng) / counts_per_rad
        }))
    }

    /// Kinetic energy `½ Ẋᵀ M(X) Ẋ` (J).
    pub fn kinetic_energy(&self) -> Result<f64, KinematicsError> {
        let v = &self.state.velocity;
        let e = self.evaluate(&self.state, self.state.pose.z.sin_cos(), &Joints::zeros())?;
        Ok(0.5 * v.dot(&(e.mass.to_matrix() * v)))
    }

    /// Joint velocities `Jm Ẋ` (rad/s).
    pub fn joint_velocities(&self) -> Result<Joints, KinematicsError> {
        Ok(self
            .evaluate(&self.state, self.state.pose.z.sin_cos(), &Joints::zeros())?
            .q_dot)
    }

    /// Friction and cogging torque the motors lose at joint state (q, q̇).
    /// The cogging term is periodic in q, so q may be given modulo 2π.
    pub fn loss_torque(&self, q: &Joints, q_dot: &Joints) -> Joints {
        self.losses.torques_nm(q, q_dot)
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
        if self.drive.is_transparent() {
            self.advance(&applied, self.period_s)?;
        } else {
            // The current loop and the torque constant act substep by substep.
            let h = self.period_s / f64::from(self.params.substeps);
            let compliant = self.params.joint.is_compliant();
            for _ in 0..self.params.substeps {
                let torque = self.drive.substep_torque_nm(&applied, h);
                if compliant {
                    self.compliant_rk4_step(&torque, h)?;
                } else {
                    self.rk4_step(&torque, h)?;
                }
            }
        }
        if self.params.sensing.measurement_delay_periods > 0 {
            self.history_head = (self.history_head + 1) % self.history.len();
            self.history[self.history_head] = self.motor_angles();
        }
        self.time_s += self.period_s;
        Ok(())
    }

    /// The current loop's output torque (N·m) after the last substep, before the torque
    /// constant and ripple: the last torque that acted when the drive is transparent.
    pub fn drive_torque_nm(&self) -> &Joints {
        self.drive.lag_nm()
    }

    /// Integrate the motion for `duration_s` with the applied joint torque held constant
    /// (no delay, no saturation, no current loop or torque-constant error; ripple acts,
    /// as it depends on the angle), by RK4 in `substeps` steps.
    ///
    /// The joint angles are integrated with the pose, from the stages' `q̇ = Jm Ẋ`: the
    /// RK4 solution of the same system with `q` added to the state, so the encoders need
    /// no inverse kinematics (four `atan2` and `acos`) per period. They differ from the
    /// inverse kinematics of the integrated pose by RK4's truncation and rounding, ~1e-15
    /// rad per step; every [`JOINT_RESYNC_STEPS`] steps they are set back to it.
    pub fn advance(&mut self, applied_nm: &Joints, duration_s: f64) -> Result<(), KinematicsError> {
        let h = duration_s / f64::from(self.params.substeps);
        if self.params.joint.is_compliant() {
            for _ in 0..self.params.substeps {
                self.compliant_rk4_step(applied_nm, h)?;
            }
            return Ok(());
        }
        for _ in 0..self.params.substeps {
            self.rk4_step(applied_nm, h)?;
        }
        Ok(())
    }

    /// One RK4 step of `h` with the applied joint torque held.
    #[inline]
    fn rk4_step(&mut self, applied_nm: &Joints, h: f64) -> Result<(), KinematicsError> {
        let s0 = self.state;
        let sc0 = s0.pose.z.sin_cos();
        let e1 = self.evaluate(&s0, sc0, applied_nm)?;
        let k1 = e1.acceleration()?;
        let s1 = Self::offset(&s0, &s0.velocity, &k1, h / 2.0);
        let e2 = self.evaluate(&s1, rotated(sc0, s0.velocity.z * (h / 2.0)), applied_nm)?;
        let k2 = e2.acceleration()?;
        let s2 = Self::offset(&s0, &s1.velocity, &k2, h / 2.0);
        let e3 = self.evaluate(&s2, rotated(sc0, s1.velocity.z * (h / 2.0)), applied_nm)?;
        let k3 = e3.acceleration()?;
        let s3 = Self::offset(&s0, &s2.velocity, &k3, h);
        let e4 = self.evaluate(&s3, rotated(sc0, s2.velocity.z * h), applied_nm)?;
        let k4 = e4.acceleration()?;
        self.state = PlantState {
            pose: s0.pose + rk4_increment([s0.velocity, s1.velocity, s2.velocity, s3.velocity], h),
            velocity: s0.velocity + rk4_increment([k1, k2, k3, k4], h),
        };
        self.joints += rk4_increment([e1.q_dot, e2.q_dot, e3.q_dot, e4.q_dot], h);
        self.steps_since_resync += 1;
        if self.steps_since_resync >= JOINT_RESYNC_STEPS {
            self.joints = self.kin.inverse(&self.state.pose)?;
            self.steps_since_resync = 0;
        }
        Ok(())
    }

    fn offset(s: &PlantState, velocity: &Pose, acceleration: &Pose, h: f64) -> PlantState {
        PlantState {
            pose: s.pose + velocity * h,
            velocity: s.velocity + acceleration * h,
        }
    }

    /// The equations of motion at state `s` (`(sin θ, cos θ)` of its pose given) with the
    /// applied torque less friction and cogging.
    #[inline]
    fn evaluate(
        &self,
        s: &PlantState,
        sin_cos_theta: (f64, f64),
        applied_nm: &Joints,
    ) -> Result<rigid::Evaluation, KinematicsError> {
        self.body
            .evaluate(&s.pose, sin_cos_theta, &s.velocity, |i, u, q_dot| {
                if self.drive.has_ripple() {
                    self.drive.with_ripple_nm(applied_nm[i], u) - self.losses.torque_at_nm(u, q_dot)
                } else {
                    applied_nm[i] - self.losses.torque_at_nm(u, q_dot)
                }
            })
    }

    /// Put the plant at rest at `pose` (tests and resets).
    pub fn reset_to(&mut self, pose: Pose) -> Result<(), KinematicsError> {
        self.joints = self.kin.inverse(&pose)?;
        self.kin.legs_at_pose(&pose)?;
        self.steps_since_resync = 0;
        self.state = PlantState {
            pose,
            velocity: Pose::zeros(),
        };
        self.delay_line = [Joints::zeros(); MAX_DELAY_PERIODS + 1];
        self.motor = MotorSide {
            angle: self.joints,
            velocity: Joints::zeros(),
        };
        self.history = [self.joints; MAX_DELAY_PERIODS + 1];
        self.drive.reset();
        Ok(())
    }

    /// Overwrite the velocity (tests of energy conservation start from motion).
    pub fn set_velocity(&mut self, velocity: Pose) {
        self.state.velocity = velocity;
    }
}

/// `(sin, cos)` of `θ + δ` from `(sin θ, cos θ)`: an RK4 stage turns the plate by
/// `δ = ω h/2` or `ω h`, ~1e-5 rad at 10 kHz, whose sine and cosine the Taylor series
/// gives to the last bit (the first term left out is below 2e-25 for |δ| < 1e-3), so
/// one `sin_cos` per step serves its four stages.
#[inline]
/// The RK4 increment `(k1 + 2 k2 + 2 k3 + k4) · h/6` of the four stage slopes `k`, in
/// this order of operations (the rigid and the compliant steps share it, bit for bit).
pub(crate) fn rk4_increment<T>([k1, k2, k3, k4]: [T; 4], h: f64) -> T
where
    T: std::ops::Add<Output = T> + std::ops::Mul<f64, Output = T>,
{
    (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

fn rotated((s, c): (f64, f64), delta: f64) -> (f64, f64) {
    let (sd, cd) = if delta.abs() < 1e-3 {
        let d2 = delta * delta;
        (
            delta * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0)),
            1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0)),
        )
    } else {
        delta.sin_cos()
    };
    (s * cd + c * sd, c * cd - s * sd)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualv_controller::Geometry;

    fn plant(params: PlantParams) -> Plant {
        let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
        Plant::new(kin, params, 10_000.0, Pose::new(0.01, -0.02, 0.1)).expect("reachable")
    }

    #[test]
    fn a_stage_rotation_is_the_sine_and_cosine_of_the_sum() {
        let mut worst: f64 = 0.0;
        for k in 0..20_000 {
            let theta = -0.6 + 1.2 * k as f64 / 20_000.0;
            // Stage angles of every size the integrator can meet, both branches.
            for delta in [0.0, 1e-9, -3e-6, 2.5e-5, -4e-4, 9.99e-4, -1.5e-3, 0.2] {
                let (s, c) = rotated(theta.sin_cos(), delta);
                let (se, ce) = (theta + delta).sin_cos();
                worst = worst.max((s - se).abs()).max((c - ce).abs());
            }
        }
        assert!(worst <= 4e-16, "worst difference {worst:e}");
    }

    #[test]
    fn integrated_joint_angles_follow_the_inverse_kinematics_of_the_pose() {
        // Friction, cogging and a torque that moves the plate over the workspace; the
        // joint angles the encoders read stay with IK(X) between resynchronisations.
        let mut p = plant(PlantParams::dual_v_default());
        let mut worst: f64 = 0.0;
        let mut travelled: f64 = 0.0;
        let start = p.state().pose;
        for k in 0..3 * JOINT_RESYNC_STEPS {
            let t = f64::from(k) * 1e-4;
            let tau = Joints::new(
                0.8 * (7.0 * t).sin(),
                -0.6 * (5.0 * t).cos(),
                0.5 * (3.0 * t).sin(),
                0.4 * (11.0 * t).sin() - 0.1,
            );
            p.step(&tau).expect("reachable");
            let ik = p.joint_positions().expect("reachable");
            worst = worst.max((p.joints - ik).amax());
            travelled = travelled.max((p.state().pose - start).amax());
        }
        assert!(travelled > 1e-3, "the plate moved: {travelled:e}");
        assert!(worst <= 1e-12, "integrated joints off IK by {worst:e} rad");
        // One encoder count is 6e-6 rad: the readings are those of the IK angles.
        let lsb = std::f64::consts::TAU / f64::from(p.params().encoder_counts_per_rev);
        assert!(worst < 1e-6 * lsb);
    }
}
