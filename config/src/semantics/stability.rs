//! The stability of the gain sets: each set's linearised joint loop at the configured
//! rate, over the joint inertias the trajectory meets.

use dualv_controller::kinematics::Kinematics;
use dualv_controller::stability::{self, LinearFeedback, StabilityReport};
use dualv_controller::{Gains, LawKind, Pose};

use super::{GainStability, INERTIA_SAMPLE_PERIOD_S, RINGING_DAMPING_RATIO};
use crate::error::{ConfigError, ErrorKind};
use crate::schema::Config;
use crate::source::join_key;

impl Config {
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
        // One function classifies a pose for this check and for the stable region.
        let (mut lo, mut hi) = (f64::INFINITY, 0.0_f64);
        for pose in &poses {
            if let Some(j) = self.pose_inertias(&kin, pose) {
                lo = lo.min(j.low_kgm2);
                hi = hi.max(j.high_kgm2);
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

    /// Every gain set's stability under `control.law`: an error for the selected set if
    /// it is unstable, a warning for another set (or for a stable one that rings).
    /// Returns the inertias analysed and each set's stability.
    pub(super) fn gain_stabilities(
        &self,
        errors: &mut Vec<ConfigError>,
        warnings: &mut Vec<String>,
    ) -> (Vec<f64>, Vec<GainStability>) {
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
        (inertias, stability)
    }
}
