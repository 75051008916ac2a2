//! Semantic validation: what the numbers mean together. The trajectory is sampled (one
//! cycle: it repeats) every millisecond and each sample must be reachable in the
//! configured working modes, inside the workspace box and the joint ranges, away from
//! serial and parallel singularities, and need a nominal feedforward torque below the
//! limit; each gain set's linearised joint loop must be stable at the configured rate.

use dualv_controller::dynamics;
use dualv_controller::kinematics::{Kinematics, KinematicsError, Legs, condition_number, cross};
use dualv_controller::stability::{self, LinearFeedback, StabilityReport};
use dualv_controller::{
    CartesianSample, Gains, LawKind, NominalModel, Pose, QuinticMove, ReferenceState,
};
use nalgebra::Vector2;

use crate::convert::waypoint_pose;
use crate::error::{ConfigError, ConfigErrors, ErrorKind, three_digits};
use crate::parse::{limit_errors, sort_errors};
use crate::ranges::number;
use crate::schema::Config;
use crate::source::join_key;

/// Sampling period of the trajectory check (s).
pub const SAMPLE_PERIOD_S: f64 = 1e-3;
/// Sampling period of the inertia survey for the stability check (s).
const INERTIA_SAMPLE_PERIOD_S: f64 = 1e-2;
/// Below this damping ratio a stable loop is reported as ringing (a warning).
pub const RINGING_DAMPING_RATIO: f64 = 0.1;

/// A point of the trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryPoint {
    /// 0-based index of the move in the cycle.
    pub move_index: usize,
    /// "O→A".
    pub move_label: String,
    /// Time into the move (s).
    pub t_move_s: f64,
    /// Time into the cycle (s).
    pub t_cycle_s: f64,
    /// Desired pose (m, m, rad).
    pub pose: Pose,
}

impl TrajectoryPoint {
    /// "move O→A at t = 0.412 s (pose 12.30 mm, 20.10 mm, 7.50°)".
    pub fn describe(&self) -> String {
        format!(
            "move {} at t = {:.3} s into the move ({:.3} s into the cycle), pose ({:.2} mm, {:.2} mm, {:.2}°)",
            self.move_label,
            self.t_move_s,
            self.t_cycle_s,
            self.pose.x * 1e3,
            self.pose.y * 1e3,
            self.pose.z.to_degrees()
        )
    }
}

/// Stability of one gain set's linearised loops at the configured rate.
#[derive(Debug, Clone, PartialEq)]
pub struct GainStability {
    pub name: String,
    /// Whether this is the set `control.gains` selects.
    pub selected: bool,
    /// RISE (all three RISE laws) with the sign term dropped.
    pub rise: StabilityReport,
    /// Joint PD baseline.
    pub pd: StabilityReport,
    /// Computed torque with an exact model.
    pub computed_torque: StabilityReport,
}

impl GainStability {
    /// The loop that runs under `law`.
    pub fn for_law(&self, law: LawKind) -> &StabilityReport {
        match law {
            LawKind::Pd => &self.pd,
            LawKind::ComputedTorque => &self.computed_torque,
            LawKind::Rise | LawKind::RiseAdaptive | LawKind::RiseAdaptiveTorque => &self.rise,
        }
    }
}

/// What the semantic validation measured.
#[derive(Debug, Clone, PartialEq)]
pub struct SemanticReport {
    pub moves_per_cycle: usize,
    pub cycles: u32,
    pub move_duration_s: f64,
    pub cycle_duration_s: f64,
    pub total_duration_s: f64,
    pub sample_period_s: f64,
    /// Trajectory samples checked (one cycle).
    pub samples: usize,
    /// Largest cond(Jm) met, and where.
    pub worst_condition_number: f64,
    pub worst_conditioning_at: Option<TrajectoryPoint>,
    /// Smallest crank–coupler angle margin from 0 and π (rad), its leg (0-based) and where.
    pub min_serial_margin_rad: f64,
    pub min_serial_margin_leg: usize,
    pub min_serial_margin_at: Option<TrajectoryPoint>,
    /// `[min, max]` of each desired joint angle (rad).
    pub joint_range_rad: [[f64; 2]; 4],
    pub peak_joint_speed_rad_s: [f64; 4],
    pub peak_joint_accel_rad_s2: [f64; 4],
    /// Nominal feedforward (eq. 3) with the model's CAD plate, per axis (N·m).
    pub peak_torque_model_nm: [f64; 4],
    /// The plant's lumped equivalent with the payload, plus Coulomb and viscous friction.
    pub peak_torque_plant_nm: [f64; 4],
    pub torque_limit_nm: f64,
    /// Rate and delay of the stability analysis.
    pub stability_rate_hz: f64,
    pub stability_delay_periods: u32,
    /// Joint inertias the loops were checked for (kg·m²): the extreme modal inertias
    /// over the trajectory, nominal model without payload and plant with payload.
    pub stability_inertias_kgm2: Vec<f64>,
    pub stability: Vec<GainStability>,
    /// Things worth knowing that do not refuse the file.
    pub warnings: Vec<String>,
}

#[derive(Default)]
struct MoveFindings {
    unreachable: bool,
    outside: bool,
    joint: [bool; 4],
    serial: Option<(f64, usize, TrajectoryPoint)>,
    conditioning: Option<(f64, TrajectoryPoint)>,
}

fn pose_text(p: &Pose) -> String {
    format!(
        "({:.2} mm, {:.2} mm, {:.2}°)",
        p.x * 1e3,
        p.y * 1e3,
        p.z.to_degrees()
    )
}

/// Per leg, the crank–coupler angle's distance from 0 and π (rad).
fn serial_margins(legs: &Legs) -> [f64; 4] {
    std::array::from_fn(|i| {
        let leg = &legs[i];
        let psi = cross(&leg.u, &leg.delta).atan2(leg.u.dot(&leg.delta)).abs();
        psi.min(std::f64::consts::PI - psi)
    })
}

/// An encoder of the configuration: the key of its resolution, counts per revolution,
/// and the key and value of its noise (counts) when the file has one.
type Encoder = (&'static str, f64, Option<(&'static str, f64)>);

fn theta_of(model: &NominalModel) -> Vector2<f64> {
    Vector2::new(model.plate_mass_kg, model.plate_inertia_kgm2)
}

impl Config {
    fn error(&self, kind: ErrorKind, key: &str, message: String) -> ConfigError {
        ConfigError::new(self.origin(), kind, message)
            .with_key(key)
            .at(self.location_of(key))
    }

    /// An error about `key` of this configuration, located at the key's value (for checks
    /// made outside this crate, e.g. the daemon's host checks and simulation screen).
    pub fn key_error(&self, kind: ErrorKind, key: &str, message: impl Into<String>) -> ConfigError {
        self.error(kind, key, message.into())
    }

    /// The moves of one cycle with their labels.
    fn moves(&self) -> Result<Vec<(String, QuinticMove)>, ConfigError> {
        let poses = self.sequence_poses()?;
        let names = &self.trajectory.sequence;
        Ok((0..poses.len().saturating_sub(1))
            .map(|i| {
                (
                    format!("{}→{}", names[i], names[i + 1]),
                    QuinticMove {
                        from: poses[i],
                        to: poses[i + 1],
                        duration_s: self.trajectory.move_duration_s,
                    },
                )
            })
            .collect())
    }

    /// The joint inertias the stability check uses: min and max of the modal inertias
    /// (`stability::modal_inertias`) over the trajectory, sampled every 10 ms, for the
    /// nominal model (CAD plate) and for the plant's lumped equivalent with the payload;
    /// falls back to the home pose if the trajectory cannot be sampled.
    pub fn stability_inertias(&self) -> Result<Vec<f64>, ConfigError> {
        let kin = Kinematics::new(&self.geometry()).map_err(|e| {
            self.error(
                ErrorKind::Kinematics,
                "geometry",
                format!("unusable geometry: {e}"),
            )
        })?;
        let models = [self.nominal_model(), self.plant_lumped_model(true)];
        let mut poses = vec![Pose::zeros()];
        if let Ok(moves) = self.moves() {
            let mut seen: Vec<(Pose, Pose)> = Vec::new();
            for (_, m) in &moves {
                if seen.contains(&(m.from, m.to)) {
                    continue;
                }
                seen.push((m.from, m.to));
                let n = (m.duration_s / INERTIA_SAMPLE_PERIOD_S).ceil() as usize;
                poses.extend((0..=n).map(|k| m.sample(k as f64 * INERTIA_SAMPLE_PERIOD_S).pose));
            }
        }
        let (mut lo, mut hi) = (f64::INFINITY, 0.0_f64);
        for (i, model) in models.iter().enumerate() {
            for pose in &poses {
                if let Ok(j) = stability::modal_inertias(&kin, model, pose, &theta_of(model)) {
                    if i == 0 {
                        lo = lo.min(j[0]);
                    }
                    hi = hi.max(j[2]);
                }
            }
        }
        if !(lo.is_finite() && hi > 0.0) {
            return Err(self.error(
                ErrorKind::Kinematics,
                "geometry",
                "no joint inertia could be computed: the home pose and the trajectory are unreachable or singular"
                    .to_owned(),
            ));
        }
        Ok(if hi > lo { vec![lo, hi] } else { vec![lo] })
    }

    fn stability_of(&self, name: &str, gains: &Gains, inertias: &[f64]) -> Option<GainStability> {
        let rate = self.control.rate_hz;
        let fc = self.control.velocity_filter_hz;
        let delay = self.analysis_delay_periods();
        Some(GainStability {
            name: name.to_owned(),
            selected: name == self.control.gains,
            rise: stability::analyse_worst(
                |_| LinearFeedback::rise(gains),
                inertias,
                rate,
                fc,
                delay,
            )?,
            pd: stability::analyse_worst(|_| LinearFeedback::pd(gains), inertias, rate, fc, delay)?,
            computed_torque: stability::analyse_worst(
                |j| LinearFeedback::computed_torque(gains, j),
                inertias,
                rate,
                fc,
                delay,
            )?,
        })
    }

    /// Stability of the linearised loop of gain set `name` under `law` at the configured
    /// rate; an error (naming the set and the rate) if it is unstable. The daemon calls
    /// this for a gain set chosen on the command line.
    pub fn check_gain_stability(
        &self,
        name: &str,
        law: LawKind,
    ) -> Result<StabilityReport, ConfigError> {
        let gains = self.gain_set(name)?;
        let inertias = self.stability_inertias()?;
        let report = self
            .stability_of(name, &gains, &inertias)
            .map(|s| *s.for_law(law))
            .ok_or_else(|| {
                self.error(
                    ErrorKind::Stability,
                    "gains",
                    "no inertia to analyse".to_owned(),
                )
            })?;
        if report.stable {
            Ok(report)
        } else {
            Err(self.unstable_error(name, law, &report))
        }
    }

    fn unstable_error(&self, name: &str, law: LawKind, r: &StabilityReport) -> ConfigError {
        let delay = self.analysis_delay_periods();
        let (verdict, behaviour) = if r.spectral_radius >= 1.0 {
            (
                "is unstable",
                if r.dominant_frequency_hz > 0.5 {
                    format!(
                        "a growing {:.0} Hz oscillation (decay rate {:.1}/s)",
                        r.dominant_frequency_hz, r.decay_rate_per_s
                    )
                } else {
                    format!("a growing mode (decay rate {:.1}/s)", r.decay_rate_per_s)
                },
            )
        } else {
            (
                "has too little stability margin",
                format!(
                    "its slowest mode ({:.0} Hz) decays at only {:.2}/s (required {:.1}/s)",
                    r.dominant_frequency_hz,
                    r.decay_rate_per_s,
                    stability::MIN_DECAY_RATE_PER_S
                ),
            )
        };
        self.error(
            ErrorKind::Stability,
            &join_key("gains", name),
            format!(
                "gain set `{name}` {verdict} under law {} at control.rate_hz = {} Hz with {delay} period{} of actuation delay: the linearised joint loop (J = {:.4} kg·m²) has spectral radius {:.5} (required < {:.5}), {behaviour}; raise the rate or retune the gains",
                law.name(),
                self.control.rate_hz,
                if delay == 1 { "" } else { "s" },
                r.inertia_kgm2,
                r.spectral_radius,
                r.required_radius
            ),
        )
    }

    /// The encoders the configuration describes: (key of the resolution, counts per
    /// revolution, noise key and counts). The simulated plant's, and the drives' when a
    /// `[can]` section is present (their noise is not known: none assumed).
    fn encoders(&self) -> Vec<Encoder> {
        let mut out = vec![(
            "plant.encoder_counts_per_rev",
            self.plant.encoder_counts_per_rev as f64,
            Some((
                "plant.encoder_noise_counts",
                self.plant.encoder_noise_counts,
            )),
        )];
        if let Some(can) = &self.can {
            out.push((
                "can.encoder_increments_per_rev",
                // The coarsest axis.
                f64::from(
                    can.encoder_increments_per_rev
                        .iter()
                        .copied()
                        .min()
                        .unwrap_or(1),
                ),
                None,
            ));
        }
        out
    }

    /// Worst joint reading error (rad) of every encoder, and an error for each whose
    /// resolution alone makes the two V's disagree on |P1P2| by half the tolerance or
    /// more. Returns the largest reading error, and whether an encoder was refused.
    fn encoder_checks(
        &self,
        kin: &Kinematics,
        survey: &[Pose],
        errors: &mut Vec<ConfigError>,
    ) -> (f64, bool) {
        let tolerance_m = self.limits.encoder_consistency_mm / 1000.0;
        // At most ~2000 poses: the residual's sensitivity varies smoothly along the path.
        let stride = survey.len().div_ceil(2000).max(1);
        let poses: Vec<(Pose, dualv_controller::Joints)> = survey
            .iter()
            .step_by(stride)
            .filter_map(|p| kin.inverse(p).ok().map(|q| (*p, q)))
            .collect();
        // The largest |P1P2| disagreement over the poses when each joint reads up to
        // ±delta off (every sign combination), and where.
        let worst_residual = |delta: f64| {
            let mut worst: Option<(f64, Pose)> = None;
            for (pose, q) in &poses {
                for corner in 0..16u32 {
                    let mut qm = *q;
                    for axis in 0..4 {
                        let sign = if corner & (1 << axis) == 0 { 1.0 } else { -1.0 };
                        qm[axis] += sign * delta;
                    }
                    let residual = kin
                        .forward(&qm)
                        .map_or(f64::INFINITY, |f| f.consistency_residual_m.abs());
                    if worst.is_none_or(|(w, _)| residual > w) {
                        worst = Some((residual, *pose));
                    }
                }
            }
            worst
        };
        let mut largest = 0.0_f64;
        let mut failed = false;
        for (key, counts, noise) in self.encoders() {
            let noise_counts = noise.map_or(0.0, |(_, n)| n);
            // Rounded to the nearest count, plus the noise model's bound (± a counts;
            // 3 standard deviations for the Gaussian model; nothing for "none").
            let count_rad = std::f64::consts::TAU / counts;
            let worst_counts = if noise.is_some() {
                self.plant
                    .encoder_noise_model
                    .worst_error_counts(noise_counts)
            } else {
                0.5
            };
            let delta = worst_counts * count_rad;
            largest = largest.max(delta);
            let Some((residual, pose)) = worst_residual(delta) else {
                continue;
            };
            if residual < 0.5 * tolerance_m {
                continue;
            }
            failed = true;
            // The noise is to blame when the resolution alone would pass.
            let noise_to_blame = worst_counts > 0.5
                && worst_residual(0.5 * count_rad).is_some_and(|(r, _)| r < 0.5 * tolerance_m);
            let (named, cause) = match noise {
                Some((noise_key, n)) if noise_to_blame => (
                    noise_key,
                    format!(
                        "`{noise_key}` = {} on `{key}` = {} counts per revolution",
                        number(n),
                        number(counts)
                    ),
                ),
                Some((noise_key, n)) => (
                    key,
                    format!(
                        "`{key}` = {} counts per revolution (with `{noise_key}` = {})",
                        number(counts),
                        number(n)
                    ),
                ),
                None => (
                    key,
                    format!("`{key}` = {} increments per revolution", number(counts)),
                ),
            };
            let shown = if residual.is_finite() {
                format!("{} mm", three_digits(residual * 1e3))
            } else {
                "more than the geometry allows (no forward kinematics)".to_owned()
            };
            errors.push(self.error(
                ErrorKind::Invalid,
                named,
                format!(
                    "{cause} reads each joint only to within ±{}° (half a count plus the noise): the two V's then disagree on |P1P2| by up to {shown} (at pose {}), not below half of limits.encoder_consistency_mm = {} mm; the redundant-encoder check would fault on resolution alone",
                    three_digits(delta.to_degrees()),
                    pose_text(&pose),
                    number(self.limits.encoder_consistency_mm)
                ),
            ));
        }
        (largest, failed)
    }

    /// The following error cannot be smaller than the encoders' reading error plus the
    /// reference's motion during the sensing and actuation delay; a limit not at least
    /// twice that trips on the reference alone.
    fn following_floor_check(
        &self,
        reading_rad: f64,
        peak_speed: &[f64; 4],
        errors: &mut Vec<ConfigError>,
    ) {
        let delay = self.analysis_delay_periods();
        let speed = peak_speed.iter().copied().fold(0.0, f64::max);
        let lag_rad = speed * f64::from(delay + 1) / self.control.rate_hz;
        let floor_rad = reading_rad + lag_rad;
        let limit_rad = self.limits.following_error_deg.to_radians();
        if limit_rad < 2.0 * floor_rad {
            errors.push(self.error(
                ErrorKind::OutOfRange,
                "limits.following_error_deg",
                format!(
                    "`limits.following_error_deg` = {} is below what the reference itself demands: the encoders read to ±{}° and the reference moves up to {}° in the {} period(s) of sensing and actuation delay (peak |q̇d| {} rad/s at {} Hz), so the following error is at least {}°; allowed ≥ {}° (twice that)",
                    number(self.limits.following_error_deg),
                    three_digits(reading_rad.to_degrees()),
                    three_digits(lag_rad.to_degrees()),
                    delay + 1,
                    three_digits(speed),
                    number(self.control.rate_hz),
                    three_digits(floor_rad.to_degrees()),
                    three_digits(2.0 * floor_rad.to_degrees())
                ),
            ));
        }
    }

    /// Check the trajectory, the torques and the stability of the gain sets; `Config::load`
    /// runs this. Assumes the ranges hold (as after parsing).
    pub fn validate_semantics(&self) -> Result<SemanticReport, ConfigErrors> {
        let mut errors: Vec<ConfigError> = Vec::new();
        let mut warnings: Vec<String> = Vec::new();
        let kin = Kinematics::new(&self.geometry()).map_err(|e| {
            ConfigErrors::from(self.error(
                ErrorKind::Kinematics,
                "geometry",
                format!("unusable geometry: {e}"),
            ))
        })?;
        let limits = self.limits_si();
        let model = self.nominal_model();
        let plant = self.plant_lumped_model(true);
        let (theta_model, theta_plant) = (theta_of(&model), theta_of(&plant));
        let p = &self.plant;

        // Waypoints first: an error there names the waypoint.
        let mut bad_waypoints = std::collections::BTreeSet::new();
        for (name, point) in &self.trajectory.waypoints {
            let key = join_key("trajectory.waypoints", name);
            let used = self.trajectory.sequence.contains(name);
            let pose = waypoint_pose(point);
            let mut problems = Vec::new();
            if !limits.in_workspace(&pose) {
                problems.push((
                    ErrorKind::Kinematics,
                    format!(
                        "waypoint `{name}` {} lies outside the workspace box (limits.workspace_x_m {:?}, workspace_y_m {:?}, workspace_theta_deg {:?})",
                        pose_text(&pose),
                        self.limits.workspace_x_m,
                        self.limits.workspace_y_m,
                        self.limits.workspace_theta_deg
                    ),
                ));
            }
            match kin.inverse(&pose) {
                Err(e) => problems.push((
                    ErrorKind::Kinematics,
                    format!(
                        "waypoint `{name}` {} is unreachable in working modes {:?}: {e}",
                        pose_text(&pose),
                        self.geometry.working_modes
                    ),
                )),
                Ok(q) => {
                    for axis in 0..4 {
                        if !(limits.joint_min_rad[axis] <= q[axis]
                            && q[axis] <= limits.joint_max_rad[axis])
                        {
                            problems.push((
                                ErrorKind::Kinematics,
                                format!(
                                    "waypoint `{name}` {} needs q{} = {:.2}° outside the joint range [{}, {}]° (limits.joint_min_deg / joint_max_deg)",
                                    pose_text(&pose),
                                    axis + 1,
                                    q[axis].to_degrees(),
                                    self.limits.joint_min_deg[axis],
                                    self.limits.joint_max_deg[axis]
                                ),
                            ));
                        }
                    }
                }
            }
            if !problems.is_empty() {
                bad_waypoints.insert(name.clone());
                for (kind, message) in problems {
                    if used {
                        errors.push(self.error(kind, &key, message));
                    } else {
                        warnings.push(format!("{message} (not used by trajectory.sequence)"));
                    }
                }
            }
        }

        let moves = self.moves().map_err(ConfigErrors::from)?;
        let mut samples = 0usize;
        let mut worst_cond = 0.0_f64;
        let mut worst_cond_at = None;
        let mut min_serial = f64::INFINITY;
        let mut min_serial_leg = 0;
        let mut min_serial_at = None;
        let mut joint_range = [[f64::INFINITY, f64::NEG_INFINITY]; 4];
        let mut peak_speed = [0.0_f64; 4];
        let mut peak_accel = [0.0_f64; 4];
        let mut peak_model = [0.0_f64; 4];
        let mut peak_plant = [0.0_f64; 4];
        let mut torque_reported = [false; 4];
        let mut torque_plant_reported = [false; 4];

        // A move repeated in the sequence samples the same: check it once.
        let mut sampled_moves = std::collections::BTreeSet::new();
        // Poses every 10 ms for the encoder-resolution check.
        let mut survey: Vec<Pose> = Vec::new();
        for (index, (label, quintic)) in moves.iter().enumerate() {
            let names = &self.trajectory.sequence;
            if bad_waypoints.contains(&names[index]) || bad_waypoints.contains(&names[index + 1]) {
                continue;
            }
            if !sampled_moves.insert((&names[index], &names[index + 1])) {
                continue;
            }
            let mut found = MoveFindings::default();
            let n = (quintic.duration_s / SAMPLE_PERIOD_S).ceil() as usize;
            for k in 0..=n {
                let t = (k as f64 * SAMPLE_PERIOD_S).min(quintic.duration_s);
                let sample: CartesianSample = quintic.sample(t);
                samples += 1;
                if k % 10 == 0 {
                    survey.push(sample.pose);
                }
                let at = || TrajectoryPoint {
                    move_index: index,
                    move_label: label.clone(),
                    t_move_s: t,
                    t_cycle_s: index as f64 * quintic.duration_s + t,
                    pose: sample.pose,
                };
                if !found.outside && !limits.in_workspace(&sample.pose) {
                    found.outside = true;
                    errors.push(self.error(
                        ErrorKind::Kinematics,
                        "trajectory.sequence",
                        format!(
                            "{} leaves the workspace box (limits.workspace_x_m {:?}, workspace_y_m {:?}, workspace_theta_deg {:?})",
                            at().describe(),
                            self.limits.workspace_x_m,
                            self.limits.workspace_y_m,
                            self.limits.workspace_theta_deg
                        ),
                    ));
                }
                let reference = match ReferenceState::new(&kin, &sample) {
                    Ok(r) => r,
                    Err(e) => {
                        if !found.unreachable {
                            found.unreachable = true;
                            let what = match e {
                                KinematicsError::Singular => format!(
                                    "{} crosses a parallel singularity ({e})",
                                    at().describe()
                                ),
                                _ => format!(
                                    "{} is unreachable in working modes {:?}: {e}",
                                    at().describe(),
                                    self.geometry.working_modes
                                ),
                            };
                            errors.push(self.error(
                                ErrorKind::Kinematics,
                                "trajectory.sequence",
                                what,
                            ));
                        }
                        continue;
                    }
                };
                for axis in 0..4 {
                    let q = reference.q[axis];
                    joint_range[axis][0] = joint_range[axis][0].min(q);
                    joint_range[axis][1] = joint_range[axis][1].max(q);
                    peak_speed[axis] = peak_speed[axis].max(reference.q_dot[axis].abs());
                    peak_accel[axis] = peak_accel[axis].max(reference.q_ddot[axis].abs());
                    let outside =
                        !(limits.joint_min_rad[axis] <= q && q <= limits.joint_max_rad[axis]);
                    if outside && !found.joint[axis] {
                        found.joint[axis] = true;
                        errors.push(self.error(
                            ErrorKind::Kinematics,
                            &format!("limits.joint_max_deg[{axis}]"),
                            format!(
                                "{} needs q{} = {:.2}° outside the joint range [{}, {}]° (limits.joint_min_deg[{axis}] / joint_max_deg[{axis}])",
                                at().describe(),
                                axis + 1,
                                q.to_degrees(),
                                self.limits.joint_min_deg[axis],
                                self.limits.joint_max_deg[axis]
                            ),
                        ));
                    }
                }
                let margins = serial_margins(&reference.legs);
                for (leg, m) in margins.iter().enumerate() {
                    if *m < min_serial {
                        min_serial = *m;
                        min_serial_leg = leg;
                        min_serial_at = Some(at());
                    }
                    if *m < limits.serial_margin_rad
                        && found.serial.as_ref().is_none_or(|s| *m < s.0)
                    {
                        found.serial = Some((*m, leg, at()));
                    }
                }
                let cond = condition_number(&reference.jm);
                if cond > worst_cond || worst_cond_at.is_none() {
                    worst_cond = cond;
                    worst_cond_at = Some(at());
                }
                if 1.0 / cond < limits.min_conditioning
                    && found.conditioning.as_ref().is_none_or(|c| cond > c.0)
                {
                    found.conditioning = Some((cond, at()));
                }
                for (which, m, theta, peak) in [
                    (0, &model, &theta_model, &mut peak_model),
                    (1, &plant, &theta_plant, &mut peak_plant),
                ] {
                    let mut tau = dynamics::inverse_dynamics(
                        &kin,
                        m,
                        &reference.legs,
                        &reference.jm,
                        &reference.projection.jm_t_pinv,
                        &reference.jm_dot_xdot,
                        &sample.velocity,
                        &sample.acceleration,
                        theta,
                    );
                    if which == 1 {
                        for axis in 0..4 {
                            let v = reference.q_dot[axis];
                            // Cogging pushes either way: its amplitude adds to the need.
                            let need = tau[axis]
                                + p.coulomb_friction_nm * (v / p.coulomb_smoothing_rad_s).tanh()
                                + p.viscous_friction_nms_per_rad * v;
                            tau[axis] = need + p.cogging_amplitude_nm * need.signum();
                        }
                    }
                    for axis in 0..4 {
                        let value = tau[axis].abs();
                        peak[axis] = peak[axis].max(if value.is_finite() {
                            value
                        } else {
                            f64::INFINITY
                        });
                        let reported = if which == 0 {
                            &mut torque_reported
                        } else {
                            &mut torque_plant_reported
                        };
                        if (value.is_nan() || value > limits.torque_nm) && !reported[axis] {
                            reported[axis] = true;
                            let what = if which == 0 {
                                "the nominal feedforward torque (model, CAD plate)"
                            } else {
                                "the torque the plant needs (with payload, friction and cogging)"
                            };
                            errors.push(self.error(
                                ErrorKind::Torque,
                                "limits.torque_nm",
                                format!(
                                    "{}: {what} on axis {} is {:.1} N·m, above limits.torque_nm = {} N·m; slow the trajectory (trajectory.move_duration_s)",
                                    at().describe(),
                                    axis + 1,
                                    value,
                                    self.limits.torque_nm
                                ),
                            ));
                        }
                    }
                }
            }
            if let Some((m, leg, at)) = found.serial {
                errors.push(self.error(
                    ErrorKind::Kinematics,
                    "limits.serial_margin_deg",
                    format!(
                        "move {} comes too close to a serial singularity: leg {} crank–coupler angle margin {:.2}° < limits.serial_margin_deg = {}° (worst at {})",
                        at.move_label,
                        leg + 1,
                        m.to_degrees(),
                        self.limits.serial_margin_deg,
                        at.describe()
                    ),
                ));
            }
            if let Some((cond, at)) = found.conditioning {
                errors.push(self.error(
                    ErrorKind::Kinematics,
                    "limits.min_conditioning",
                    format!(
                        "move {} is ill-conditioned (near a parallel singularity): 1/cond(Jm) = {:.4} < limits.min_conditioning = {} (cond(Jm) = {:.1}, worst at {})",
                        at.move_label,
                        1.0 / cond,
                        self.limits.min_conditioning,
                        cond,
                        at.describe()
                    ),
                ));
            }
        }

        // Encoder resolution against the redundant-encoder tolerance and the following
        // error limit (only once the trajectory itself is sound: the poses are reachable).
        if errors.is_empty() {
            let (reading_rad, refused) = self.encoder_checks(&kin, &survey, &mut errors);
            // A refused encoder explains a following-error floor too: say it once.
            if !refused {
                self.following_floor_check(reading_rad, &peak_speed, &mut errors);
            }
        }

        // Stability of every gain set at the configured rate.
        let law = self.law().ok();
        let mut stability = Vec::new();
        let inertias = match self.stability_inertias() {
            Ok(j) => j,
            Err(e) => {
                errors.push(e);
                Vec::new()
            }
        };
        for (name, set) in &self.gains {
            let gains = Gains::from(set);
            let Some(s) = self.stability_of(name, &gains, &inertias) else {
                continue;
            };
            if let Some(law) = law {
                let r = s.for_law(law);
                if !r.stable {
                    let error = self.unstable_error(name, law, r);
                    if s.selected {
                        errors.push(error);
                    } else {
                        warnings.push(format!(
                            "{} (not the selected set, control.gains = \"{}\")",
                            error.message, self.control.gains
                        ));
                    }
                } else if r.min_damping_ratio < RINGING_DAMPING_RATIO {
                    warnings.push(format!(
                        "gain set `{name}` under law {} at {} Hz is stable but rings: damping ratio {:.3} at {:.0} Hz",
                        law.name(),
                        self.control.rate_hz,
                        r.min_damping_ratio,
                        r.least_damped_frequency_hz
                    ));
                }
            }
            stability.push(s);
        }

        if let Some(can) = &self.can {
            for (i, pdo) in can.tpdo.iter().enumerate().skip(1) {
                let names: Vec<&str> = pdo.iter().map(|o| o.name()).collect();
                warnings.push(format!(
                    "`can.tpdo[{i}]` ({}) is written to the drives' PDO mapping but never enabled: the CAN master enables only TPDO1 (`can.tpdo[0]`), and the controller estimates the joint velocity itself; remove it to silence this warning",
                    names.join(", ")
                ));
            }
        }

        if !errors.is_empty() {
            sort_errors(&mut errors);
            limit_errors(&mut errors);
            return Err(ConfigErrors { errors });
        }
        let t = &self.trajectory;
        let moves_per_cycle = moves.len();
        let cycle_duration_s = moves_per_cycle as f64 * t.move_duration_s;
        Ok(SemanticReport {
            moves_per_cycle,
            cycles: t.cycles,
            move_duration_s: t.move_duration_s,
            cycle_duration_s,
            total_duration_s: cycle_duration_s * f64::from(t.cycles),
            sample_period_s: SAMPLE_PERIOD_S,
            samples,
            worst_condition_number: worst_cond,
            worst_conditioning_at: worst_cond_at,
            min_serial_margin_rad: min_serial,
            min_serial_margin_leg: min_serial_leg,
            min_serial_margin_at: min_serial_at,
            joint_range_rad: joint_range,
            peak_joint_speed_rad_s: peak_speed,
            peak_joint_accel_rad_s2: peak_accel,
            peak_torque_model_nm: peak_model,
            peak_torque_plant_nm: peak_plant,
            torque_limit_nm: self.limits.torque_nm,
            stability_rate_hz: self.control.rate_hz,
            stability_delay_periods: self.analysis_delay_periods(),
            stability_inertias_kgm2: inertias,
            stability,
            warnings,
        })
    }
}
