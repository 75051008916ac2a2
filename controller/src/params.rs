//! Plain parameter structs of the robot and the laws, in SI units. The configuration
//! crate builds them from the TOML file; the maths reads them and nothing else.

/// Geometry of a Dual-V-like 4-RRR: two five-bar "V"s sharing the travelling plate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Base joints A1..A4 (m), workspace-centre frame.
    pub base_joints_m: [[f64; 2]; 4],
    /// d = |P1 P2| (m); legs 1-2 meet at P1 = p - (d/2) e_x(θ), legs 3-4 at P2 = p + (d/2) e_x(θ).
    pub plate_joint_spacing_m: f64,
    /// l_p (m).
    pub crank_length_m: f64,
    /// l_d (m).
    pub coupler_length_m: f64,
    /// σ_i ∈ {−1, +1} in q_i = atan2(C_i − A_i) + σ_i acos(...).
    pub working_modes: [i8; 4],
}

impl Geometry {
    /// The spec's default Dual-V-like layout (controller-spec §1).
    pub fn dual_v_default() -> Self {
        Self {
            base_joints_m: [[-0.25, -0.25], [-0.05, -0.25], [0.05, -0.25], [0.25, -0.25]],
            plate_joint_spacing_m: 0.30,
            crank_length_m: 0.20,
            coupler_length_m: 0.25,
            working_modes: [-1, 1, -1, 1],
        }
    }
}

/// The controller's nominal (lumped) model, eq. (3)/(15).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalModel {
    /// I_a per crank (kg·m²): crank, rotor, counter-mass and the coupler half at the crank tip.
    pub crank_inertia_kgm2: f64,
    /// Coupler mass (kg); with its inertia it gives Γ3.
    pub coupler_mass_kg: f64,
    /// Coupler inertia about its centre of mass (kg·m²).
    pub coupler_inertia_kgm2: f64,
    /// Lumped plate mass m_tp (kg): used by computed torque only (the adaptive laws estimate it).
    pub plate_mass_kg: f64,
    /// Lumped plate inertia I_tp (kg·m²): computed torque only.
    pub plate_inertia_kgm2: f64,
    /// Friction and cogging of each joint (zero: not modelled, the laws as the paper has them).
    pub joint_losses: JointLosses,
}

/// Per-joint friction and cogging, in the form `dualvd identify` estimates them:
/// `τ_loss,i = Fc,i tanh(q̇_i / ε) + Fv,i q̇_i + a_i sin(N q_i) + b_i cos(N q_i)`.
/// It is linear in the per-joint parameters `[Fc, Fv, a, b]`, so the adaptive laws can
/// also estimate them (`Gains::adapt_joint_losses`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLosses {
    /// Row i = joint i: `[Fc (N·m), Fv (N·m·s/rad), a (N·m), b (N·m)]`.
    pub per_joint: [[f64; JOINT_LOSS_TERMS]; 4],
    /// ε (rad/s) of the smoothed Coulomb term.
    pub coulomb_smoothing_rad_s: f64,
    /// N, cogging periods per motor revolution.
    pub cogging_periods_per_rev: f64,
}

/// Parameters per joint in [`JointLosses`]: Coulomb, viscous, cogging sine, cogging cosine.
pub const JOINT_LOSS_TERMS: usize = 4;

impl JointLosses {
    /// No friction, no cogging (ε and N are then unused).
    pub fn none() -> Self {
        Self {
            per_joint: [[0.0; JOINT_LOSS_TERMS]; 4],
            coulomb_smoothing_rad_s: 0.01,
            cogging_periods_per_rev: 32.0,
        }
    }

    /// Whether any term is non-zero (the laws skip the whole computation otherwise, so a
    /// model without losses gives the paper's laws bit for bit).
    pub fn any(&self) -> bool {
        self.per_joint.iter().flatten().any(|v| *v != 0.0)
    }
}

impl NominalModel {
    pub fn dual_v_default() -> Self {
        Self {
            crank_inertia_kgm2: 0.038,
            coupler_mass_kg: 0.30,
            coupler_inertia_kgm2: 0.0016,
            plate_mass_kg: 1.8,
            plate_inertia_kgm2: 0.0195,
            joint_losses: JointLosses::none(),
        }
    }
}

/// One named gain set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    pub alpha1: f64,
    pub ks: f64,
    pub alpha2: f64,
    pub beta: f64,
    /// K of law (11), diag(m, I).
    pub adapt_gain: [f64; 2],
    /// K' of the RISE-torque variant, diag(m, I).
    pub adapt_gain_torque: [f64; 2],
    pub theta_hat_initial: [f64; 2],
    pub theta_hat_min: [f64; 2],
    pub theta_hat_max: [f64; 2],
    /// Project Θ̂ onto [min, max] after every update (the paper's future work).
    pub project_theta_hat: bool,
    /// Also adapt the 16 joint-loss parameters of the nominal model (friction and cogging,
    /// [`JointLosses`]), starting from the model's values; the paper's laws when false.
    pub adapt_joint_losses: bool,
    /// Gains `[Fc, Fv, a, b]` of the joint-loss estimates under law (11) (driven by e2).
    pub adapt_gain_losses: [f64; JOINT_LOSS_TERMS],
    /// The same under the RISE-torque variant (driven by R Γ_RISE).
    pub adapt_gain_losses_torque: [f64; JOINT_LOSS_TERMS],
    /// Joint PD baseline (N·m/rad, N·m·s/rad).
    pub pd_kp: f64,
    pub pd_kd: f64,
    /// Computed-torque baseline: joint error dynamics ë + 2ζω ė + ω² e = 0.
    pub ct_natural_frequency_hz: f64,
    pub ct_damping: f64,
}

impl Gains {
    /// The paper's gains.
    pub fn paper() -> Self {
        Self {
            alpha1: 40.0,
            ks: 25.5,
            alpha2: 124.0,
            beta: 75.0,
            adapt_gain: [75.0, 0.025],
            adapt_gain_torque: [60.0, 0.0706],
            theta_hat_initial: [0.0, 0.0],
            theta_hat_min: [0.0, 0.0],
            theta_hat_max: [10.0, 0.1],
            project_theta_hat: false,
            adapt_joint_losses: false,
            adapt_gain_losses: [0.0; JOINT_LOSS_TERMS],
            adapt_gain_losses_torque: [0.0; JOINT_LOSS_TERMS],
            pd_kp: 1060.0,
            pd_kd: 26.5,
            ct_natural_frequency_hz: 30.0,
            ct_damping: 1.0,
        }
    }
    /// The spec's softer set.
    pub fn soft() -> Self {
        Self {
            ks: 2.0,
            alpha2: 10.0,
            beta: 2.0,
            pd_kp: 120.0,
            pd_kd: 3.0,
            ct_natural_frequency_hz: 10.0,
            ..Self::paper()
        }
    }
}

/// Which control law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum LawKind {
    /// Joint PD.
    Pd,
    /// Computed torque on the nominal model.
    ComputedTorque,
    /// RISE feedback, eq. (8).
    Rise,
    /// RISE + adaptive feedforward with law (11) exactly as the paper states it.
    RiseAdaptive,
    /// RISE + adaptive feedforward driven by the RISE torque (the spec's variant).
    RiseAdaptiveTorque,
}

impl LawKind {
    pub const ALL: [LawKind; 5] = [
        LawKind::Pd,
        LawKind::ComputedTorque,
        LawKind::Rise,
        LawKind::RiseAdaptive,
        LawKind::RiseAdaptiveTorque,
    ];

    /// The law's number in telemetry and in the service's status: its index in
    /// [`LawKind::ALL`] (the `law` column of telemetry.csv, docs/telemetry.md).
    pub fn code(self) -> u8 {
        LawKind::ALL.iter().position(|k| *k == self).unwrap_or(0) as u8
    }

    /// The law of a [`LawKind::code`]; an unknown code reads as RISE, the law the
    /// service falls back on.
    pub fn from_code(c: u8) -> LawKind {
        LawKind::ALL
            .get(usize::from(c))
            .copied()
            .unwrap_or(LawKind::Rise)
    }

    /// The name used on the command line and in the configuration.
    pub fn name(self) -> &'static str {
        match self {
            LawKind::Pd => "pd",
            LawKind::ComputedTorque => "computed-torque",
            LawKind::Rise => "rise",
            LawKind::RiseAdaptive => "rise-adaptive",
            LawKind::RiseAdaptiveTorque => "rise-adaptive-torque",
        }
    }
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|l| l.name() == name)
    }
}

/// Settings shared by every law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawSettings {
    pub rate_hz: f64,
    pub velocity_filter_hz: f64,
    /// Apply R (eq. 13/14) to the output torque.
    pub project_torque: bool,
}
