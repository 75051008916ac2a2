//! From the file's sections to the controller's plain structs, in SI units (radians).

use dualv_controller::{
    Gains, Geometry, JointLosses, LawKind, LawSettings, NominalModel, Pose, Trajectory,
};

use crate::error::{ConfigError, ErrorKind, available_and_suggestion, closest};
use crate::schema::{Config, GainSet};

pub use dualv_controller::SafetyLimits;

impl From<&GainSet> for Gains {
    fn from(g: &GainSet) -> Self {
        Gains {
            alpha1: g.alpha1,
            ks: g.ks,
            alpha2: g.alpha2,
            beta: g.beta,
            adapt_gain: g.adapt_gain,
            adapt_gain_torque: g.adapt_gain_torque,
            theta_hat_initial: g.theta_hat_initial,
            theta_hat_min: g.theta_hat_min,
            theta_hat_max: g.theta_hat_max,
            project_theta_hat: g.project_theta_hat,
            adapt_joint_losses: g.adapt_joint_losses,
            adapt_gain_losses: g.adapt_gain_losses,
            adapt_gain_losses_torque: g.adapt_gain_losses_torque,
            pd_kp: g.pd_kp,
            pd_kd: g.pd_kd,
            ct_natural_frequency_hz: g.ct_natural_frequency_hz,
            ct_damping: g.ct_damping,
        }
    }
}

/// `[x_m, y_m, theta_deg]` → pose (m, m, rad).
pub fn waypoint_pose(point: &[f64; 3]) -> Pose {
    Pose::new(point[0], point[1], point[2].to_radians())
}

impl Config {
    /// Where this configuration came from (file name, or the embedded default's name).
    pub fn origin(&self) -> &str {
        self.source.origin()
    }

    /// Line and column of a dotted key's value in the file, when known.
    pub fn location_of(&self, key: &str) -> Option<crate::source::Location> {
        self.source.location(key)
    }

    pub fn geometry(&self) -> Geometry {
        let g = &self.geometry;
        Geometry {
            base_joints_m: g.base_joints_m,
            plate_joint_spacing_m: g.plate_joint_spacing_m,
            crank_length_m: g.crank_length_m,
            coupler_length_m: g.coupler_length_m,
            working_modes: g.working_modes,
        }
    }

    pub fn nominal_model(&self) -> NominalModel {
        let m = &self.model;
        NominalModel {
            crank_inertia_kgm2: m.crank_inertia_kgm2,
            coupler_mass_kg: m.coupler_mass_kg,
            coupler_inertia_kgm2: m.coupler_inertia_kgm2,
            plate_mass_kg: m.plate_mass_kg,
            plate_inertia_kgm2: m.plate_inertia_kgm2,
            joint_losses: JointLosses {
                per_joint: std::array::from_fn(|joint| {
                    [
                        m.coulomb_friction_nm[joint],
                        m.viscous_friction_nms_per_rad[joint],
                        m.cogging_sin_nm[joint],
                        m.cogging_cos_nm[joint],
                    ]
                }),
                coulomb_smoothing_rad_s: m.coulomb_smoothing_rad_s,
                cogging_periods_per_rev: f64::from(m.cogging_periods_per_rev),
            },
        }
    }

    /// The plant ("truth") expressed as the lumped model of spec §2 (which equals the
    /// rigid-body plant for exact parameters): half of each coupler at the crank tip,
    /// `I_a = I_crank + (m_c / 2) l_p²`; the other half at the plate joint,
    /// `m_tp = m_plate + 4 (m_c / 2)`, `I_tp = I_plate + 4 (m_c / 2) (d / 2)²`; with the
    /// payload (scenario 2) added to the plate when `with_payload`.
    pub fn plant_lumped_model(&self, with_payload: bool) -> NominalModel {
        let p = &self.plant;
        let g = &self.geometry;
        let half = p.coupler_mass_kg / 2.0;
        let (payload_m, payload_i) = if with_payload {
            (p.payload_mass_kg, p.payload_inertia_kgm2)
        } else {
            (0.0, 0.0)
        };
        NominalModel {
            crank_inertia_kgm2: p.crank_inertia_kgm2 + half * g.crank_length_m.powi(2),
            coupler_mass_kg: p.coupler_mass_kg,
            coupler_inertia_kgm2: p.coupler_inertia_kgm2,
            plate_mass_kg: p.plate_mass_kg + payload_m + 4.0 * half,
            plate_inertia_kgm2: p.plate_inertia_kgm2
                + payload_i
                + 4.0 * half * (g.plate_joint_spacing_m / 2.0).powi(2),
            // The plant's cogging is `amplitude · sin(N q)`: a = amplitude, b = 0.
            joint_losses: JointLosses {
                per_joint: [[
                    p.coulomb_friction_nm,
                    p.viscous_friction_nms_per_rad,
                    p.cogging_amplitude_nm,
                    0.0,
                ]; 4],
                coulomb_smoothing_rad_s: p.coulomb_smoothing_rad_s,
                cogging_periods_per_rev: f64::from(p.cogging_periods_per_rev),
            },
        }
    }

    /// The names of the gain sets, sorted.
    pub fn gain_set_names(&self) -> Vec<&str> {
        self.gains.keys().map(String::as_str).collect()
    }

    /// One gain set by name; the error lists the available names.
    pub fn gain_set(&self, name: &str) -> Result<Gains, ConfigError> {
        match self.gains.get(name) {
            Some(set) => Ok(set.into()),
            None => {
                let names = self.gain_set_names();
                let suggestion = closest(name, names.iter().copied());
                let message = format!(
                    "unknown gain set \"{name}\"; available: {}",
                    available_and_suggestion(&names, suggestion.as_deref())
                );
                Err(
                    ConfigError::new(self.origin(), ErrorKind::UnknownName, message)
                        .with_key(format!("gains.{name}"))
                        .suggest(suggestion),
                )
            }
        }
    }

    /// The gain set named by `control.gains`.
    pub fn default_gains(&self) -> Result<Gains, ConfigError> {
        self.gain_set(&self.control.gains).map_err(|e| {
            e.with_key("control.gains")
                .at(self.source.location("control.gains"))
        })
    }

    /// `control.law` as a law.
    pub fn law(&self) -> Result<LawKind, ConfigError> {
        LawKind::from_name(&self.control.law).ok_or_else(|| {
            let names: Vec<&str> = LawKind::ALL.iter().map(|l| l.name()).collect();
            ConfigError::new(
                self.origin(),
                ErrorKind::UnknownName,
                format!(
                    "`control.law` = \"{}\" is not a known control law; available: {}",
                    self.control.law,
                    names.join(", ")
                ),
            )
            .with_key("control.law")
            .at(self.source.location("control.law"))
            .suggest(closest(&self.control.law, names))
        })
    }

    pub fn law_settings(&self) -> LawSettings {
        LawSettings {
            rate_hz: self.control.rate_hz,
            velocity_filter_hz: self.control.velocity_filter_hz,
            project_torque: self.control.project_torque,
        }
    }

    /// The poses of one cycle (m, m, rad), in sequence order; the error names the first
    /// sequence entry that is not a waypoint.
    pub fn sequence_poses(&self) -> Result<Vec<Pose>, ConfigError> {
        self.trajectory
            .sequence
            .iter()
            .enumerate()
            .map(|(i, name)| {
                self.trajectory
                    .waypoints
                    .get(name)
                    .map(waypoint_pose)
                    .ok_or_else(|| {
                        let key = format!("trajectory.sequence[{i}]");
                        ConfigError::new(
                            self.origin(),
                            ErrorKind::UnknownName,
                            format!(
                                "`{key}` = \"{name}\" is not a waypoint of [trajectory.waypoints]"
                            ),
                        )
                        .at(self.source.location(&key))
                        .with_key(key)
                    })
            })
            .collect()
    }

    /// The trajectory (degrees converted to radians).
    pub fn trajectory(&self) -> Result<Trajectory, ConfigError> {
        let poses = self.sequence_poses()?;
        let t = &self.trajectory;
        Trajectory::new(poses, t.move_duration_s, t.cycles).ok_or_else(|| {
            ConfigError::new(
                self.origin(),
                ErrorKind::Invalid,
                format!(
                    "the trajectory needs at least 2 waypoints and move_duration_s > 0 (got {} and {})",
                    t.sequence.len(),
                    t.move_duration_s
                ),
            )
            .with_key("trajectory")
        })
    }

    /// The safety limits in SI units.
    pub fn limits_si(&self) -> SafetyLimits {
        let l = &self.limits;
        SafetyLimits {
            torque_nm: l.torque_nm,
            joint_min_rad: l.joint_min_deg.map(f64::to_radians),
            joint_max_rad: l.joint_max_deg.map(f64::to_radians),
            workspace_min: [
                l.workspace_x_m[0],
                l.workspace_y_m[0],
                l.workspace_theta_deg[0].to_radians(),
            ],
            workspace_max: [
                l.workspace_x_m[1],
                l.workspace_y_m[1],
                l.workspace_theta_deg[1].to_radians(),
            ],
            following_error_rad: l.following_error_deg.to_radians(),
            encoder_consistency_m: l.encoder_consistency_mm / 1000.0,
            min_conditioning: l.min_conditioning,
            serial_margin_rad: l.serial_margin_deg.to_radians(),
            corridor: None,
        }
    }

    /// The actuation delay the stability check assumes: the plant's, never less than one
    /// period (the real drives always apply a command one period after it is computed).
    pub fn analysis_delay_periods(&self) -> u32 {
        self.plant.actuation_delay_periods.max(1)
    }
}
