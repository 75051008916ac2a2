//! The searched plant parameters (configuration keys with bounds and a scale), the map
//! to the unit cube CMA-ES works in, the built-in plausible space (docs/simulation.md,
//! "Effects of a real robot"), and the conventions the measured gains could have been
//! applied in (a discrete hypothesis: one fit each, never a free factor).

use dualv_config::{Config, GainSet};
use serde::Serialize;

/// How a parameter maps to the unit cube.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Scale {
    /// u = ln(v / lo) / ln(hi / lo): a step is a factor (lo > 0).
    Log,
    /// u = (v − lo) / (hi − lo).
    Linear,
    /// Linear, rounded to a whole number when applied.
    Integer,
}

/// One searched key.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamSpec {
    pub key: String,
    pub lo: f64,
    pub hi: f64,
    pub scale: Scale,
    /// Where the range comes from.
    pub source: String,
}

impl ParamSpec {
    pub fn new(key: &str, lo: f64, hi: f64, scale: &str, source: &str) -> Result<Self, String> {
        let scale = match scale {
            "log" => Scale::Log,
            "linear" => Scale::Linear,
            "integer" => Scale::Integer,
            other => return Err(format!("scale = \"{other}\": allowed log, linear, integer")),
        };
        if !KEYS.contains(&key) {
            return Err(format!("not a fittable key: allowed {}", KEYS.join(", ")));
        }
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(format!("lo = {lo}, hi = {hi}: need finite lo < hi"));
        }
        if scale == Scale::Log && lo <= 0.0 {
            return Err(format!("lo = {lo}: a log scale needs lo > 0"));
        }
        Ok(Self {
            key: key.to_owned(),
            lo,
            hi,
            scale,
            source: source.to_owned(),
        })
    }

    pub fn to_unit(&self, v: f64) -> f64 {
        match self.scale {
            Scale::Log => (v.max(self.lo * 1e-12) / self.lo).ln() / (self.hi / self.lo).ln(),
            Scale::Linear | Scale::Integer => (v - self.lo) / (self.hi - self.lo),
        }
    }

    /// The value at `u`, clamped into the bounds (and rounded for an integer).
    pub fn from_unit(&self, u: f64) -> f64 {
        let u = if u.is_finite() {
            u.clamp(0.0, 1.0)
        } else {
            0.5
        };
        match self.scale {
            Scale::Log => self.lo * (self.hi / self.lo).powf(u),
            Scale::Linear => self.lo + u * (self.hi - self.lo),
            Scale::Integer => (self.lo + u * (self.hi - self.lo)).round(),
        }
    }
}

/// The keys a fit may search or fix: every effect of `[plant]` with a number, the
/// payload (the paper's is unknown), `masses.scale` (every inertia of the plant × this),
/// and `limits.encoder_consistency_mm` (a plant with play needs it wider).
pub const KEYS: [&str; 24] = [
    "masses.scale",
    "plant.payload_mass_kg",
    "plant.payload_inertia_kgm2",
    "plant.coulomb_friction_nm",
    "plant.viscous_friction_nms_per_rad",
    "plant.cogging_amplitude_nm",
    "plant.encoder_noise_counts",
    "plant.actuation_delay_periods",
    "plant.current_loop_hz",
    "plant.torque_ripple_fraction",
    "plant.torque_ripple_periods_per_rev",
    "plant.measurement_delay_periods",
    "plant.encoder_interpolation_error_counts",
    "plant.encoder_signal_periods_per_rev",
    "plant.stribeck_excess_friction_nm",
    "plant.stribeck_velocity_rad_s",
    "plant.friction_position_fraction",
    "plant.friction_position_periods_per_rev",
    "plant.rotor_inertia_kgm2",
    "plant.joint_stiffness_nm_per_rad",
    "plant.joint_damping_nms_per_rad",
    "plant.joint_clearance_mrad",
    "plant.substeps",
    "limits.encoder_consistency_mm",
];

/// Set `key` to `v` in `cfg`; `base` supplies the unscaled inertias of `masses.scale`.
pub fn set_key(cfg: &mut Config, base: &Config, key: &str, v: f64) -> Result<(), String> {
    let whole = |v: f64| -> Result<u32, String> {
        if v.is_finite() && v >= 0.0 && v <= f64::from(u32::MAX) {
            Ok(v.round() as u32)
        } else {
            Err(format!("{key} = {v} is not a whole number >= 0"))
        }
    };
    let p = &mut cfg.plant;
    match key {
        "masses.scale" => {
            let b = &base.plant;
            p.plate_mass_kg = b.plate_mass_kg * v;
            p.plate_inertia_kgm2 = b.plate_inertia_kgm2 * v;
            p.crank_inertia_kgm2 = b.crank_inertia_kgm2 * v;
            p.coupler_mass_kg = b.coupler_mass_kg * v;
            p.coupler_inertia_kgm2 = b.coupler_inertia_kgm2 * v;
            p.rotor_inertia_kgm2 = p.rotor_inertia_kgm2.min(p.crank_inertia_kgm2);
        }
        "plant.payload_mass_kg" => p.payload_mass_kg = v,
        "plant.payload_inertia_kgm2" => p.payload_inertia_kgm2 = v,
        "plant.coulomb_friction_nm" => p.coulomb_friction_nm = v,
        "plant.viscous_friction_nms_per_rad" => p.viscous_friction_nms_per_rad = v,
        "plant.cogging_amplitude_nm" => p.cogging_amplitude_nm = v,
        "plant.encoder_noise_counts" => p.encoder_noise_counts = v,
        "plant.actuation_delay_periods" => p.actuation_delay_periods = whole(v)?,
        "plant.current_loop_hz" => p.current_loop_hz = v,
        "plant.torque_ripple_fraction" => p.torque_ripple_fraction = v,
        "plant.torque_ripple_periods_per_rev" => p.torque_ripple_periods_per_rev = whole(v)?,
        "plant.measurement_delay_periods" => p.measurement_delay_periods = whole(v)?,
        "plant.encoder_interpolation_error_counts" => p.encoder_interpolation_error_counts = v,
        "plant.encoder_signal_periods_per_rev" => p.encoder_signal_periods_per_rev = whole(v)?,
        "plant.stribeck_excess_friction_nm" => p.stribeck_excess_friction_nm = v,
        "plant.stribeck_velocity_rad_s" => p.stribeck_velocity_rad_s = v,
        "plant.friction_position_fraction" => p.friction_position_fraction = v,
        "plant.friction_position_periods_per_rev" => {
            p.friction_position_periods_per_rev = whole(v)?;
        }
        "plant.rotor_inertia_kgm2" => p.rotor_inertia_kgm2 = v,
        "plant.joint_stiffness_nm_per_rad" => p.joint_stiffness_nm_per_rad = v,
        "plant.joint_damping_nms_per_rad" => p.joint_damping_nms_per_rad = v,
        "plant.joint_clearance_mrad" => p.joint_clearance_mrad = v,
        "plant.substeps" => p.substeps = whole(v)?,
        "limits.encoder_consistency_mm" => cfg.limits.encoder_consistency_mm = v,
        other => {
            return Err(format!(
                "{other} is not a fittable key: allowed {}",
                KEYS.join(", ")
            ));
        }
    }
    Ok(())
}

/// The built-in space: the effects that move the criteria at stiff gains, each over the
/// plausible range of docs/simulation.md's table (the study sorted the others —
/// delay ≤ 6 periods, a current loop ≥ 500 Hz, ripple, K_t error, noise — into
/// "invisible at the paper's gains"; they are searched only if a targets file lists them).
pub fn plausible_space() -> Vec<ParamSpec> {
    let p = |key: &str, lo, hi, scale: Scale, source: &str| ParamSpec {
        key: key.to_owned(),
        lo,
        hi,
        scale,
        source: source.to_owned(),
    };
    vec![
        p(
            "plant.coulomb_friction_nm",
            0.05,
            1.5,
            Scale::Log,
            "bearings and seals of a direct-drive axis: 0.1–1 N·m (engineering estimate, docs/simulation.md)",
        ),
        p(
            "plant.cogging_amplitude_nm",
            0.02,
            2.5,
            Scale::Log,
            "0.1–2 % of the 127 N·m peak of a slotted torque motor (engineering estimate)",
        ),
        p(
            "plant.viscous_friction_nms_per_rad",
            0.0,
            1.0,
            Scale::Linear,
            "engineering estimate",
        ),
        p(
            "plant.encoder_interpolation_error_counts",
            0.0,
            3.0,
            Scale::Linear,
            "±1 % of a sin/cos signal period at 2^20 counts/rev: 0.3–3 counts (TI TIDUA05B; docs/simulation.md)",
        ),
        p(
            "plant.joint_clearance_mrad",
            0.0,
            2.0,
            Scale::Linear,
            "play in the crank clamp and passive joints, lumped at the crank: 0.5–2 mrad (docs/simulation.md)",
        ),
        p(
            "plant.joint_stiffness_nm_per_rad",
            2.0e3,
            1.0e5,
            Scale::Log,
            "first structural modes 30–200 Hz (docs/simulation.md)",
        ),
        p(
            "plant.actuation_delay_periods",
            1.0,
            3.0,
            Scale::Integer,
            "one period of ZOH and computation, up to two more through a drive",
        ),
        p(
            "masses.scale",
            0.7,
            1.3,
            Scale::Linear,
            "±30 % of the CAD masses (the issue)",
        ),
        p(
            "plant.payload_mass_kg",
            0.5,
            5.0,
            Scale::Log,
            "the paper's payload is not stated",
        ),
    ]
}

/// Keys the built-in space needs set for its parameters to mean something.
pub fn plausible_fixed() -> Vec<(String, f64)> {
    vec![
        ("plant.encoder_signal_periods_per_rev".into(), 4096.0),
        ("plant.rotor_inertia_kgm2".into(), 0.01),
        ("plant.joint_damping_nms_per_rad".into(), 0.3),
        ("limits.encoder_consistency_mm".into(), 5.0),
    ]
}

/// The units the measured gains were applied in: the error's (e1, e2) and the command's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Convention {
    pub error: ErrorUnit,
    pub torque: TorqueUnit,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ErrorUnit {
    Rad,
    Deg,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TorqueUnit {
    /// N·m.
    Nm,
    /// % of the 127 N·m peak.
    Percent,
    /// ‰ of the 127 N·m peak.
    Permille,
}

impl Convention {
    pub const SI: Convention = Convention {
        error: ErrorUnit::Rad,
        torque: TorqueUnit::Nm,
    };

    /// Radians (or N·m) per unit the gains saw.
    fn factors(self, torque_limit_nm: f64) -> (f64, f64) {
        let u_e = match self.error {
            ErrorUnit::Rad => 1.0,
            ErrorUnit::Deg => 180.0 / std::f64::consts::PI,
        };
        let u_t = match self.torque {
            TorqueUnit::Nm => 1.0,
            TorqueUnit::Percent => torque_limit_nm / 100.0,
            TorqueUnit::Permille => torque_limit_nm / 1000.0,
        };
        (u_e, u_t)
    }

    /// The SI gain set that acts as `g` did in this convention. RISE (eq. 8) is
    /// (ks+1)e2 + ∫[(ks+1)α2 e2 + β sgn e2]: with the error read in units u_e per rad and
    /// the output written in units of u_t N·m, (ks+1) → (ks+1)·u_e·u_t, β → β·u_t, the
    /// α's are rates and stay. Law (11)'s Θ̂ update K·Y2dᵀe2 sees e2 in u_e: K → K·u_e
    /// (Θ̂ itself in SI: Fig. 6 shows kg). The torque-driven variant's K' sees N·m.
    pub fn apply(self, g: &GainSet, torque_limit_nm: f64) -> GainSet {
        let (u_e, u_t) = self.factors(torque_limit_nm);
        let mut out = g.clone();
        out.ks = (g.ks + 1.0) * u_e * u_t - 1.0;
        out.beta = g.beta * u_t;
        out.adapt_gain = [g.adapt_gain[0] * u_e, g.adapt_gain[1] * u_e];
        out
    }

    pub fn describe(self) -> String {
        let e = match self.error {
            ErrorUnit::Rad => "errors in rad",
            ErrorUnit::Deg => "errors in deg",
        };
        let t = match self.torque {
            TorqueUnit::Nm => "torque in N·m",
            TorqueUnit::Percent => "torque in % of the peak",
            TorqueUnit::Permille => "torque in ‰ of the peak",
        };
        format!("{e}, {t}")
    }
}
