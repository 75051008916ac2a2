//! `[plant]`: the effects of a real robot beyond the rigid plant (docs/simulation.md,
//! "Effects of a real robot"). Every key is off at 0; the upper bounds are generous
//! around the plausible ranges of the table there (ETEL-class direct-drive torque
//! motors and drives, sin/cos encoders, PKM flexibility), so that a sensitivity study can
//! go past them, yet keep the plant integrable.

use super::{Checker, Incl, number};
use crate::error::ErrorKind;
use crate::schema::PlantSection;

/// Largest measurement delay (periods): the plant's history ring.
const MAX_MEASUREMENT_DELAY_PERIODS: u32 = 8;

/// The drive's, the sensing's and the friction's extra keys.
pub(super) fn check_plant_effects(c: &mut Checker<'_>, p: &PlantSection) {
    c.real(
        "plant.current_loop_hz",
        p.current_loop_hz,
        Incl(0.0),
        Incl(100_000.0),
        "Hz, 0 = off",
    );
    for (i, e) in p.torque_constant_error.iter().enumerate() {
        c.real(
            &format!("plant.torque_constant_error[{i}]"),
            *e,
            Incl(-0.5),
            Incl(0.5),
            "fraction of the nominal torque constant",
        );
    }
    c.real(
        "plant.torque_ripple_fraction",
        p.torque_ripple_fraction,
        Incl(0.0),
        Incl(0.5),
        "fraction of |τ|",
    );
    c.int(
        "plant.torque_ripple_periods_per_rev",
        p.torque_ripple_periods_per_rev.into(),
        0,
        10_000,
        "periods per revolution",
    );
    needs_periods(
        c,
        ("plant.torque_ripple_fraction", p.torque_ripple_fraction),
        (
            "plant.torque_ripple_periods_per_rev",
            p.torque_ripple_periods_per_rev,
        ),
    );
    c.int(
        "plant.measurement_delay_periods",
        p.measurement_delay_periods.into(),
        0,
        MAX_MEASUREMENT_DELAY_PERIODS.into(),
        "control periods",
    );
    c.real(
        "plant.encoder_interpolation_error_counts",
        p.encoder_interpolation_error_counts,
        Incl(0.0),
        Incl(1000.0),
        "counts",
    );
    c.int(
        "plant.encoder_signal_periods_per_rev",
        p.encoder_signal_periods_per_rev.into(),
        0,
        1 << 24,
        "signal periods per revolution",
    );
    needs_periods(
        c,
        (
            "plant.encoder_interpolation_error_counts",
            p.encoder_interpolation_error_counts,
        ),
        (
            "plant.encoder_signal_periods_per_rev",
            p.encoder_signal_periods_per_rev,
        ),
    );
    check_friction(c, p);
    check_joints(c, p);
}

fn check_joints(c: &mut Checker<'_>, p: &PlantSection) {
    c.real(
        "plant.joint_stiffness_nm_per_rad",
        p.joint_stiffness_nm_per_rad,
        Incl(0.0),
        Incl(1.0e7),
        "N·m/rad, 0 = rigid",
    );
    c.real(
        "plant.joint_damping_nms_per_rad",
        p.joint_damping_nms_per_rad,
        Incl(0.0),
        Incl(1000.0),
        "N·m·s/rad",
    );
    c.real(
        "plant.joint_clearance_mrad",
        p.joint_clearance_mrad,
        Incl(0.0),
        Incl(20.0),
        "mrad, total width of the dead band",
    );
    // One error for one bad value: with a stiffness the compliant rule (stricter, and
    // false for a non-finite value too) replaces the plain range.
    if p.joint_stiffness_nm_per_rad <= 0.0 {
        c.real(
            "plant.rotor_inertia_kgm2",
            p.rotor_inertia_kgm2,
            Incl(0.0),
            Incl(p.crank_inertia_kgm2.max(0.0)),
            "kg·m², the rotor's share of plant.crank_inertia_kgm2",
        );
    } else if !(p.rotor_inertia_kgm2 > 0.0 && p.rotor_inertia_kgm2 < p.crank_inertia_kgm2) {
        c.push(
            ErrorKind::OutOfRange,
            "plant.rotor_inertia_kgm2",
            format!(
                "`plant.rotor_inertia_kgm2` = {} with `plant.joint_stiffness_nm_per_rad` = {}: compliant joints need the rotor on its own side of the spring; allowed 0 < rotor_inertia_kgm2 < plant.crank_inertia_kgm2 = {} (kg·m²)",
                number(p.rotor_inertia_kgm2),
                number(p.joint_stiffness_nm_per_rad),
                number(p.crank_inertia_kgm2)
            ),
        );
    }
}

fn check_friction(c: &mut Checker<'_>, p: &PlantSection) {
    c.real(
        "plant.stribeck_excess_friction_nm",
        p.stribeck_excess_friction_nm,
        Incl(0.0),
        Incl(100.0),
        "N·m, static less Coulomb friction",
    );
    c.real(
        "plant.stribeck_velocity_rad_s",
        p.stribeck_velocity_rad_s,
        Incl(0.0),
        Incl(10.0),
        "rad/s",
    );
    if p.stribeck_excess_friction_nm > 0.0 && p.stribeck_velocity_rad_s == 0.0 {
        c.push(
            ErrorKind::OutOfRange,
            "plant.stribeck_velocity_rad_s",
            format!(
                "`plant.stribeck_velocity_rad_s` = 0 with `plant.stribeck_excess_friction_nm` = {}: a Stribeck rise needs its velocity; allowed 0 < stribeck_velocity_rad_s ≤ 10 (rad/s)",
                number(p.stribeck_excess_friction_nm)
            ),
        );
    }
    c.real(
        "plant.friction_position_fraction",
        p.friction_position_fraction,
        Incl(0.0),
        Incl(1.0),
        "fraction of the Coulomb friction; ≤ 1 keeps the friction dissipative",
    );
    c.int(
        "plant.friction_position_periods_per_rev",
        p.friction_position_periods_per_rev.into(),
        0,
        10_000,
        "periods per revolution",
    );
    needs_periods(
        c,
        (
            "plant.friction_position_fraction",
            p.friction_position_fraction,
        ),
        (
            "plant.friction_position_periods_per_rev",
            p.friction_position_periods_per_rev,
        ),
    );
}

/// An amplitude that is on needs its period count ≥ 1.
fn needs_periods(c: &mut Checker<'_>, (amp_key, amp): (&str, f64), (key, periods): (&str, u32)) {
    if amp > 0.0 && periods == 0 {
        c.push(
            ErrorKind::OutOfRange,
            key,
            format!(
                "`{key}` = 0 with `{amp_key}` = {}: the effect needs its period; allowed 1 ≤ {} ≤ 10000 (periods per revolution), or `{amp_key}` = 0 (off)",
                number(amp),
                key.rsplit('.').next().unwrap_or(key)
            ),
        );
    }
}
