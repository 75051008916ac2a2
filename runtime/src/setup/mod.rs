//! Wiring the configuration to the maths and the drives: the one place that turns a
//! validated `Config` into controllers, plants and safety limits; the CAN backend's
//! configuration ([`can`]) and the checks against this host ([`host`]).

pub mod can;
pub mod host;
pub mod rt;

use dualv_config::{Config, EncoderNoiseModel};
use dualv_controller::{Controller, Kinematics, LawKind, LawSettings};
use dualv_drivers::{
    DriveParams, EncoderNoise, FrictionParams, JointParams, PlantParams, SensingParams,
};

use crate::control::SafetyLimits;

/// The plant's scenario (spec §5).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, clap::ValueEnum, serde::Serialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Scenario {
    /// Scenario 1: the plate alone.
    Nominal,
    /// Scenario 2: an unknown payload on the plate, known only to the plant.
    Payload,
}

impl Scenario {
    pub const ALL: [Scenario; 2] = [Scenario::Nominal, Scenario::Payload];
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Nominal => "nominal",
            Scenario::Payload => "payload",
        }
    }
}

/// The simulated plant's parameters for a scenario.
pub fn plant_params(cfg: &Config, scenario: Scenario) -> PlantParams {
    let p = &cfg.plant;
    let (extra_mass, extra_inertia) = match scenario {
        Scenario::Nominal => (0.0, 0.0),
        Scenario::Payload => (p.payload_mass_kg, p.payload_inertia_kgm2),
    };
    PlantParams {
        plate_mass_kg: p.plate_mass_kg + extra_mass,
        plate_inertia_kgm2: p.plate_inertia_kgm2 + extra_inertia,
        crank_inertia_kgm2: p.crank_inertia_kgm2,
        coupler_mass_kg: p.coupler_mass_kg,
        coupler_inertia_kgm2: p.coupler_inertia_kgm2,
        coulomb_friction_nm: p.coulomb_friction_nm,
        coulomb_smoothing_rad_s: p.coulomb_smoothing_rad_s,
        viscous_friction_nms_per_rad: p.viscous_friction_nms_per_rad,
        cogging_amplitude_nm: p.cogging_amplitude_nm,
        cogging_periods_per_rev: f64::from(p.cogging_periods_per_rev),
        torque_limit_nm: cfg.limits.torque_nm,
        encoder_counts_per_rev: u32::try_from(p.encoder_counts_per_rev).unwrap_or(u32::MAX),
        encoder_noise_counts: p.encoder_noise_counts,
        encoder_noise_model: encoder_noise(p.encoder_noise_model),
        actuation_delay_periods: p.actuation_delay_periods as usize,
        substeps: p.substeps,
        seed: p.seed,
        drive: DriveParams {
            current_loop_hz: p.current_loop_hz,
            torque_constant_error: p.torque_constant_error,
            torque_ripple_fraction: p.torque_ripple_fraction,
            torque_ripple_periods_per_rev: p.torque_ripple_periods_per_rev,
        },
        sensing: SensingParams {
            measurement_delay_periods: p.measurement_delay_periods as usize,
            encoder_interpolation_error_counts: p.encoder_interpolation_error_counts,
            encoder_signal_periods_per_rev: p.encoder_signal_periods_per_rev,
        },
        friction: FrictionParams {
            stribeck_excess_friction_nm: p.stribeck_excess_friction_nm,
            stribeck_velocity_rad_s: p.stribeck_velocity_rad_s,
            friction_position_fraction: p.friction_position_fraction,
            friction_position_periods_per_rev: p.friction_position_periods_per_rev,
        },
        joint: JointParams {
            rotor_inertia_kgm2: p.rotor_inertia_kgm2,
            joint_stiffness_nm_per_rad: p.joint_stiffness_nm_per_rad,
            joint_damping_nms_per_rad: p.joint_damping_nms_per_rad,
            joint_clearance_mrad: p.joint_clearance_mrad,
        },
    }
}

/// The configuration's encoder-noise model as the plant's (the drivers crate does not
/// depend on the configuration's).
pub fn encoder_noise(model: EncoderNoiseModel) -> EncoderNoise {
    match model {
        EncoderNoiseModel::Uniform => EncoderNoise::Uniform,
        EncoderNoiseModel::Gaussian => EncoderNoise::Gaussian,
        EncoderNoiseModel::Integer => EncoderNoise::Integer,
        EncoderNoiseModel::None => EncoderNoise::None,
    }
}

/// The limits the control cycle checks, from the configuration's SI conversion (one
/// place turns degrees and millimetres into radians and metres).
pub fn safety_limits(cfg: &Config) -> SafetyLimits {
    cfg.limits_si()
}

/// Kinematics of the configured geometry (validated at load, so this cannot fail for a
/// loaded configuration; the error is still passed on rather than unwrapped).
pub fn kinematics(cfg: &Config) -> Result<Kinematics, String> {
    Kinematics::new(&cfg.geometry()).map_err(|e| e.to_string())
}

/// A controller for `law` with the named gain set.
pub fn controller(
    cfg: &Config,
    law: LawKind,
    gains: &str,
    rate_hz: f64,
) -> Result<Controller, String> {
    let gains = cfg.gain_set(gains).map_err(|e| e.to_string())?;
    let settings = LawSettings {
        rate_hz,
        ..cfg.law_settings()
    };
    Ok(Controller::new(
        law,
        gains,
        settings,
        cfg.nominal_model(),
        kinematics(cfg)?,
    ))
}

/// The law and gain set a command asked for (or the configuration's), refused unless the
/// linearised joint loop is stable at the configured rate: the robot never runs a gain set
/// that analysis says is unstable. Logs the spectral radius.
pub fn stable_law_and_gains(
    cfg: &Config,
    law: Option<LawKind>,
    gains: Option<&str>,
) -> Result<(LawKind, String), String> {
    let law = match law {
        Some(l) => l,
        None => cfg.law().map_err(|e| e.to_string())?,
    };
    let gains = gains.map_or_else(|| cfg.control.gains.clone(), str::to_owned);
    let stability = cfg
        .check_gain_stability(&gains, law)
        .map_err(|e| e.to_string())?;
    tracing::info!(
        "gain set {gains} under {} at {} Hz: spectral radius {:.5} (stable)",
        law.name(),
        cfg.control.rate_hz,
        stability.spectral_radius
    );
    Ok((law, gains))
}

/// The longest run or simulation a command line may ask for, s (one day).
pub const MAX_DURATION_S: f64 = 86_400.0;

/// Fewest control periods a run or simulation may last (fewer give no meaningful metrics).
pub const MIN_DURATION_PERIODS: f64 = 10.0;

/// A `--duration` in seconds, checked against the control rate: at least
/// [`MIN_DURATION_PERIODS`] periods, at most [`MAX_DURATION_S`].
pub fn check_duration_s(duration_s: f64, rate_hz: f64) -> Result<f64, String> {
    let min_s = MIN_DURATION_PERIODS / rate_hz;
    if duration_s.is_finite() && duration_s >= min_s && duration_s <= MAX_DURATION_S {
        Ok(duration_s)
    } else {
        Err(format!(
            "--duration = {duration_s} s is out of range: allowed {min_s} s ({MIN_DURATION_PERIODS} control periods at {rate_hz} Hz) to {MAX_DURATION_S} s (24 h)"
        ))
    }
}

/// The index of gain set `name` in the configuration's sorted `[gains.*]` names (the
/// telemetry `gain_set` code; 0 when absent, which validation has refused already).
pub fn gain_set_index(cfg: &Config, name: &str) -> u8 {
    cfg.gains.keys().position(|k| k == name).unwrap_or(0) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_configured_noise_model_maps_to_the_plant_model_with_the_same_variance() {
        for model in EncoderNoiseModel::ALL {
            for a in [0.0, 1.0, 2.0] {
                assert_eq!(
                    model.error_variance_counts2(a),
                    encoder_noise(model).error_variance_counts2(a),
                    "{}",
                    model.name()
                );
            }
        }
        let cfg = Config::parse(
            &dualv_config::EMBEDDED_TOML.replacen(
                "encoder_noise_model = \"uniform\"",
                "encoder_noise_model = \"integer\"",
                1,
            ),
            "integer.toml",
        )
        .expect("parses");
        assert_eq!(
            plant_params(&cfg, Scenario::Nominal).encoder_noise_model,
            EncoderNoise::Integer
        );
    }

    #[test]
    fn durations_outside_ten_periods_to_a_day_are_refused() {
        assert!(check_duration_s(1.0, 10_000.0).is_ok());
        assert!(check_duration_s(0.001, 10_000.0).is_ok());
        for bad in [1e-9, 0.0, -1.0, 1e12, f64::NAN, f64::INFINITY] {
            let e = check_duration_s(bad, 10_000.0).expect_err("refused");
            assert!(e.contains("allowed 0.001 s"), "{e}");
        }
    }
}
