//! Drive units ↔ joint units, per axis: the map the master applies every cycle to the
//! CiA 402 position actual value 0x6064 (increments), velocity actual value 0x606C
//! (increments/s) and target torque 0x6071. It sits under the master; the calibration
//! procedures that measure its offsets ([`super::calibration`]) sit above it.
//!
//! Per axis `i` (`docs/can.md`, "Joint calibration"):
//!
//! - joint angle `q_i = s_i · n_i · 2π / N_i + o_i` with `n_i` the position actual value
//!   (increments), `N_i` the increments per revolution, `s_i = ±1` the direction, `o_i`
//!   the offset (rad): `can.encoder_increments_per_rev`, `can.joint_direction`,
//!   `can.joint_offset_rad`;
//! - joint velocity `q̇_i = s_i · v_i · 2π / N_i` (increments/s);
//! - drive torque `τ_drive,i = s_i · τ_i`: a reversed axis is commanded with the sign
//!   flipped, so that a positive joint torque still turns the joint the way `q_i` grows.

use std::f64::consts::TAU;

use super::plan::config::CanBusConfig;
use crate::AXES;

/// The per-axis map between drive units and joint units (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMap {
    /// `s_i · 2π / N_i` (rad per increment, signed).
    signed_rad_per_increment: [f64; AXES],
    direction: [f64; AXES],
    offset_rad: [f64; AXES],
}

impl JointMap {
    /// The map of a configuration (`encoder_increments_per_rev`, `joint_direction`,
    /// `joint_offset_rad`). A direction other than −1 counts as +1 (validation refuses it).
    pub fn new(cfg: &CanBusConfig) -> Self {
        let direction = cfg.joint_direction.map(|d| if d < 0 { -1.0 } else { 1.0 });
        Self {
            signed_rad_per_increment: std::array::from_fn(|i| {
                direction[i] * TAU / f64::from(cfg.encoder_increments_per_rev[i].max(1))
            }),
            direction,
            offset_rad: cfg.joint_offset_rad,
        }
    }

    /// `s_i · n · 2π / N_i`: the angle without the offset (rad), for a (mean) count.
    #[inline]
    pub fn uncalibrated_rad(&self, axis: usize, counts: f64) -> f64 {
        self.signed_rad_per_increment[axis] * counts
    }

    /// The joint angle (rad) of a position actual value.
    #[inline]
    pub fn position_rad(&self, axis: usize, counts: i32) -> f64 {
        self.uncalibrated_rad(axis, f64::from(counts)) + self.offset_rad[axis]
    }

    /// The joint velocity (rad/s) of a velocity actual value (increments/s).
    #[inline]
    pub fn velocity_rad_s(&self, axis: usize, counts_per_s: i32) -> f64 {
        self.uncalibrated_rad(axis, f64::from(counts_per_s))
    }

    /// The torque to command the drive of `axis` for a joint torque (N·m): `s_i · τ`.
    #[inline]
    pub fn drive_torque_nm(&self, axis: usize, joint_torque_nm: f64) -> f64 {
        self.direction[axis] * joint_torque_nm
    }

    /// One increment of `axis` in rad.
    pub fn rad_per_increment(&self, axis: usize) -> f64 {
        self.signed_rad_per_increment[axis].abs()
    }

    /// The configured offsets (rad).
    pub fn offsets_rad(&self) -> [f64; AXES] {
        self.offset_rad
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversion_applies_direction_increments_and_offset() {
        let mut cfg = CanBusConfig::dual_v_default();
        cfg.encoder_increments_per_rev = [1 << 20, 4096, 1000, 360];
        cfg.joint_direction = [1, -1, 1, -1];
        cfg.joint_offset_rad = [0.0, 0.5, -1.0, 2.0];
        let m = JointMap::new(&cfg);
        // A quarter turn on each axis.
        assert!((m.position_rad(0, 1 << 18) - TAU / 4.0).abs() < 1e-12);
        assert!((m.position_rad(1, 1024) - (0.5 - TAU / 4.0)).abs() < 1e-12);
        assert!((m.position_rad(2, 250) - (-1.0 + TAU / 4.0)).abs() < 1e-12);
        assert!((m.position_rad(3, 90) - (2.0 - TAU / 4.0)).abs() < 1e-12);
        // Counts 0 read the offset.
        assert_eq!(m.position_rad(3, 0), 2.0);
        // Velocity: direction and scale, no offset.
        assert!((m.velocity_rad_s(1, 4096) + TAU).abs() < 1e-12);
        assert!((m.velocity_rad_s(0, 0)).abs() < 1e-15);
        // Torque: the sign of the axis.
        assert_eq!(m.drive_torque_nm(0, 2.5), 2.5);
        assert_eq!(m.drive_torque_nm(1, 2.5), -2.5);
        assert_eq!(m.drive_torque_nm(3, -1.0), 1.0);
        assert!((m.rad_per_increment(1) - TAU / 4096.0).abs() < 1e-15);
    }
}
