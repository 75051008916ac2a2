//! `[plant]`'s effects of a real robot (docs/simulation.md): every key optional and off
//! when left out, each out-of-range value refused with the key and the allowed range,
//! and the rules that link two keys.

mod common;

use common::{ORIGIN, edited, errors_of};
use dualv_config::Config;
use dualv_config::defaults::*;

/// The shipped text with `lines` added at the end of `[plant]`.
fn with_plant_keys(lines: &str) -> String {
    edited(&[("\n[limits]", &format!("{lines}\n\n[limits]"))])
}

#[test]
fn the_shipped_file_has_every_effect_off() {
    let cfg = Config::from_str(dualv_config::EMBEDDED_TOML, ORIGIN).expect("valid");
    let p = &cfg.plant;
    assert_eq!(p.current_loop_hz, DEFAULT_CURRENT_LOOP_HZ);
    assert_eq!(p.torque_constant_error, DEFAULT_TORQUE_CONSTANT_ERROR);
    assert_eq!(p.torque_ripple_fraction, DEFAULT_TORQUE_RIPPLE_FRACTION);
    assert_eq!(
        p.measurement_delay_periods,
        DEFAULT_MEASUREMENT_DELAY_PERIODS
    );
    assert_eq!(
        p.encoder_interpolation_error_counts,
        DEFAULT_ENCODER_INTERPOLATION_ERROR_COUNTS
    );
    assert_eq!(
        p.stribeck_excess_friction_nm,
        DEFAULT_STRIBECK_EXCESS_FRICTION_NM
    );
    assert_eq!(
        p.friction_position_fraction,
        DEFAULT_FRICTION_POSITION_FRACTION
    );
    assert_eq!(
        p.joint_stiffness_nm_per_rad,
        DEFAULT_JOINT_STIFFNESS_NM_PER_RAD
    );
    assert_eq!(p.joint_clearance_mrad, DEFAULT_JOINT_CLEARANCE_MRAD);
    for off in [
        p.current_loop_hz,
        p.torque_ripple_fraction,
        p.encoder_interpolation_error_counts,
        p.stribeck_excess_friction_nm,
        p.friction_position_fraction,
        p.joint_stiffness_nm_per_rad,
        p.joint_clearance_mrad,
    ] {
        assert_eq!(off, 0.0);
    }
    assert_eq!(p.torque_constant_error, [0.0; 4]);
    assert_eq!(p.measurement_delay_periods, 0);
}

#[test]
fn a_plausible_set_of_effects_is_accepted() {
    let text = with_plant_keys(
        "current_loop_hz = 1500.0\ntorque_constant_error = [0.05, -0.05, 0.02, 0.0]\n\
         torque_ripple_fraction = 0.02\ntorque_ripple_periods_per_rev = 132\n\
         measurement_delay_periods = 1\nencoder_interpolation_error_counts = 2.0\n\
         encoder_signal_periods_per_rev = 4096\nstribeck_excess_friction_nm = 0.1\n\
         stribeck_velocity_rad_s = 0.01\nfriction_position_fraction = 0.1\n\
         friction_position_periods_per_rev = 2\nrotor_inertia_kgm2 = 0.01\n\
         joint_stiffness_nm_per_rad = 20000.0\njoint_damping_nms_per_rad = 2.0\n\
         joint_clearance_mrad = 1.5",
    );
    let cfg = Config::from_str(&text, ORIGIN).unwrap_or_else(|e| panic!("valid:\n{e}"));
    assert_eq!(cfg.plant.joint_stiffness_nm_per_rad, 20000.0);
    assert_eq!(cfg.plant.torque_constant_error, [0.05, -0.05, 0.02, 0.0]);
}

#[test]
fn each_effect_out_of_range_names_its_key_and_the_allowed_range() {
    for (line, key, allowed) in [
        (
            "current_loop_hz = -1.0",
            "plant.current_loop_hz",
            "0 ≤ current_loop_hz ≤ 100000",
        ),
        (
            "torque_constant_error = [0.0, 0.7, 0.0, 0.0]",
            "plant.torque_constant_error[1]",
            "-0.5 ≤ torque_constant_error[1] ≤ 0.5",
        ),
        (
            "torque_ripple_fraction = 0.02",
            "plant.torque_ripple_periods_per_rev",
            "1 ≤ torque_ripple_periods_per_rev ≤ 10000",
        ),
        (
            "measurement_delay_periods = 9",
            "plant.measurement_delay_periods",
            "9",
        ),
        (
            "encoder_interpolation_error_counts = 1.0",
            "plant.encoder_signal_periods_per_rev",
            "1 ≤ encoder_signal_periods_per_rev",
        ),
        (
            "stribeck_excess_friction_nm = 0.1",
            "plant.stribeck_velocity_rad_s",
            "0 < stribeck_velocity_rad_s ≤ 10",
        ),
        (
            "friction_position_fraction = 1.5",
            "plant.friction_position_fraction",
            "0 ≤ friction_position_fraction ≤ 1",
        ),
        (
            "joint_stiffness_nm_per_rad = 10000.0",
            "plant.rotor_inertia_kgm2",
            "0 < rotor_inertia_kgm2 < plant.crank_inertia_kgm2 = 0.034",
        ),
        (
            "rotor_inertia_kgm2 = 0.05",
            "plant.rotor_inertia_kgm2",
            "0 ≤ rotor_inertia_kgm2 ≤ 0.034",
        ),
        (
            "joint_clearance_mrad = 25.0",
            "plant.joint_clearance_mrad",
            "0 ≤ joint_clearance_mrad ≤ 20",
        ),
    ] {
        let errors = errors_of(&with_plant_keys(line));
        let text = errors.to_string();
        assert!(
            errors.iter().any(|e| e.key.as_deref() == Some(key)),
            "{line}: no error on {key}:\n{text}"
        );
        assert!(text.contains(allowed), "{line}: {allowed} not in:\n{text}");
    }
}

#[test]
fn a_bad_rotor_inertia_with_a_stiffness_is_one_error_not_two() {
    for rotor in ["0.05", "-0.01"] {
        let errors = errors_of(&with_plant_keys(&format!(
            "joint_stiffness_nm_per_rad = 10000.0\nrotor_inertia_kgm2 = {rotor}"
        )));
        let on_rotor: Vec<String> = errors
            .iter()
            .filter(|e| e.key.as_deref() == Some("plant.rotor_inertia_kgm2"))
            .map(|e| e.to_string())
            .collect();
        assert_eq!(on_rotor.len(), 1, "rotor {rotor}: {on_rotor:#?}");
        assert!(
            on_rotor[0].contains("0 < rotor_inertia_kgm2 < plant.crank_inertia_kgm2 = 0.034"),
            "{}",
            on_rotor[0]
        );
    }
}
