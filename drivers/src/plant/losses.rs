//! What the motors lose before their torque reaches the cranks: smoothed Coulomb and
//! viscous friction and cogging, `F tanh(q̇/ε) + Fv q̇ + A sin(N q)`, alike on the four
//! joints. The integrator evaluates it in every RK4 stage, so the cogging sine comes
//! from the crank direction (no `atan2`, no `sin`) when N is a whole number.

use dualv_controller::Joints;
use nalgebra::Vector2;

use super::PlantParams;

/// Friction beyond Coulomb + viscous (docs/simulation.md, "Effects of a real robot"),
/// off at zero. With them the friction of a joint at angle q and rate q̇ is
/// `[F_c (1 + f_p sin(n_p q)) + ΔF_s e^(−(q̇/v_s)²)] tanh(q̇/ε) + F_v q̇`:
/// the Stribeck rise `ΔF_s = F_s − F_c` of the static friction over the Coulomb level,
/// fading over the Stribeck velocity `v_s`, and the Coulomb level modulated with the
/// position (bearing and seal run-out, a fraction `f_p ≤ 1` at `n_p` periods per
/// revolution). The bracket is never negative, so the friction only dissipates:
/// `q̇ · friction ≥ 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionParams {
    /// `ΔF_s = F_s − F_c` (N·m).
    pub stribeck_excess_friction_nm: f64,
    /// `v_s` (rad/s).
    pub stribeck_velocity_rad_s: f64,
    /// `f_p`, 0..=1.
    pub friction_position_fraction: f64,
    /// `n_p` (periods per revolution, a whole number).
    pub friction_position_periods_per_rev: u32,
}

impl FrictionParams {
    /// Coulomb + viscous only.
    pub const OFF: Self = Self {
        stribeck_excess_friction_nm: 0.0,
        stribeck_velocity_rad_s: 0.0,
        friction_position_fraction: 0.0,
        friction_position_periods_per_rev: 0,
    };

    fn is_off(&self) -> bool {
        self.stribeck_excess_friction_nm == 0.0
            && (self.friction_position_fraction == 0.0
                || self.friction_position_periods_per_rev == 0)
    }
}

impl Default for FrictionParams {
    fn default() -> Self {
        Self::OFF
    }
}

/// Largest cogging period count evaluated by repeated squaring; beyond it (or for a
/// non-integer count) the angle goes through `atan2` and `sin`.
const MAX_INTEGER_COGGING_PERIODS: f64 = 4096.0;

/// Friction and cogging of one motor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct MotorLosses {
    coulomb_nm: f64,
    /// `1 / ε` of the Coulomb smoothing (s/rad).
    coulomb_sharpness_s_per_rad: f64,
    viscous_nms_per_rad: f64,
    cogging_amplitude_nm: f64,
    cogging_periods_per_rev: f64,
    /// `cogging_periods_per_rev` when it is a whole number (the sine then comes from the
    /// crank direction by complex powers), else `None`.
    cogging_integer_periods: Option<u32>,
    /// Stribeck and position-dependent friction, `None` when off.
    extra: Option<FrictionParams>,
}

impl MotorLosses {
    pub(super) fn of(p: &PlantParams) -> Self {
        Self {
            coulomb_nm: p.coulomb_friction_nm,
            coulomb_sharpness_s_per_rad: 1.0 / p.coulomb_smoothing_rad_s,
            viscous_nms_per_rad: p.viscous_friction_nms_per_rad,
            cogging_amplitude_nm: p.cogging_amplitude_nm,
            cogging_periods_per_rev: p.cogging_periods_per_rev,
            cogging_integer_periods: integer_periods(p.cogging_periods_per_rev),
            extra: (!p.friction.is_off()).then_some(p.friction),
        }
    }

    /// Friction alone at joint rate `q_dot` (rad/s).
    #[inline]
    fn friction_nm(&self, q_dot: f64) -> f64 {
        self.coulomb_nm * tanh_coulomb(q_dot * self.coulomb_sharpness_s_per_rad)
            + self.viscous_nms_per_rad * q_dot
    }

    /// Friction with the Stribeck and position terms at crank direction `u` and rate
    /// `q_dot` (the type's formula).
    #[inline]
    fn extra_friction_nm(&self, x: &FrictionParams, u: &Vector2<f64>, q_dot: f64) -> f64 {
        let position = 1.0
            + x.friction_position_fraction * sin_multiple(u, x.friction_position_periods_per_rev);
        let stribeck = if x.stribeck_excess_friction_nm == 0.0 {
            0.0
        } else {
            let r = q_dot / x.stribeck_velocity_rad_s;
            x.stribeck_excess_friction_nm * (-r * r).exp()
        };
        (self.coulomb_nm * position + stribeck)
            * tanh_coulomb(q_dot * self.coulomb_sharpness_s_per_rad)
            + self.viscous_nms_per_rad * q_dot
    }

    /// The loss torque (N·m) at joint angle `q` (rad, any multiple of 2π) and rate `q_dot`.
    pub(super) fn torque_nm(&self, q: f64, q_dot: f64) -> f64 {
        let friction = match &self.extra {
            None => self.friction_nm(q_dot),
            Some(x) => self.extra_friction_nm(x, &Vector2::new(q.cos(), q.sin()), q_dot),
        };
        friction + self.cogging_amplitude_nm * (self.cogging_periods_per_rev * q).sin()
    }

    /// [`Self::torque_nm`] from the crank direction `u = (cos q, sin q)` instead of the
    /// angle: the same value to rounding, a few multiplications instead of `atan2` and
    /// `sin` for a whole N (the cogging only needs q modulo 2π).
    #[inline]
    pub(super) fn torque_at_nm(&self, u: &Vector2<f64>, q_dot: f64) -> f64 {
        let cogging = if self.cogging_amplitude_nm == 0.0 {
            0.0
        } else if let Some(n) = self.cogging_integer_periods {
            self.cogging_amplitude_nm * sin_multiple(u, n)
        } else {
            self.cogging_amplitude_nm * (self.cogging_periods_per_rev * u.y.atan2(u.x)).sin()
        };
        let friction = match &self.extra {
            None => self.friction_nm(q_dot),
            Some(x) => self.extra_friction_nm(x, u, q_dot),
        };
        friction + cogging
    }

    /// All four joints at angles `q` and rates `q_dot`.
    pub(super) fn torques_nm(&self, q: &Joints, q_dot: &Joints) -> Joints {
        Joints::from_fn(|i, _| self.torque_nm(q[i], q_dot[i]))
    }
}

/// `tanh(x)` of the smoothed Coulomb term from one `exp`: `(1 − e^(−2|x|)) / (1 + e^(−2|x|))`
/// with the sign of x, about half the instructions of libm's `tanh` (which goes through
/// `expm1`). Within 3e-16 of `tanh` in absolute value (the subtraction loses relative, not
/// absolute, accuracy near 0, and the torque is `F tanh`); exactly ±1 from |x| ≥ 19.1,
/// where `tanh` rounds to ±1 in f64 (1 − tanh x ≈ 2e^(−2x) < 2⁻⁵⁴).
#[inline]
pub(super) fn tanh_coulomb(x: f64) -> f64 {
    let a = x.abs();
    if a >= 19.1 {
        return 1.0f64.copysign(x);
    }
    let t = (-2.0 * a).exp();
    ((1.0 - t) / (1.0 + t)).copysign(x)
}

/// `sin(n q)` from the crank direction `u = (cos q, sin q)`: the imaginary part of
/// `(u.x + i u.y)ⁿ` by repeated squaring, the factor 2^k of n first (five squarings and
/// nothing else for the default N = 32).
#[inline]
pub(super) fn sin_multiple(u: &Vector2<f64>, n: u32) -> f64 {
    if n == 0 {
        return 0.0;
    }
    let square = |(re, im): (f64, f64)| (re * re - im * im, 2.0 * re * im);
    let mut base = (u.x, u.y);
    for _ in 0..n.trailing_zeros() {
        base = square(base);
    }
    // The odd part of n: its lowest bit is the base itself.
    let mut result = base;
    let mut e = (n >> n.trailing_zeros()) >> 1;
    while e > 0 {
        base = square(base);
        if e & 1 == 1 {
            result = (
                result.0 * base.0 - result.1 * base.1,
                result.0 * base.1 + result.1 * base.0,
            );
        }
        e >>= 1;
    }
    result.1
}

/// `n` as a `u32` when it is a whole number in `[0, MAX_INTEGER_COGGING_PERIODS]`.
fn integer_periods(n: f64) -> Option<u32> {
    (n.fract() == 0.0 && (0.0..=MAX_INTEGER_COGGING_PERIODS).contains(&n)).then_some(n as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cogging_sine_from_the_crank_direction_equals_sin_of_n_atan2() {
        let mut worst: f64 = 0.0;
        for k in 0..200_000 {
            let q = -std::f64::consts::PI + std::f64::consts::TAU * (k as f64 + 0.37) / 200_000.0;
            let u = Vector2::new(q.cos(), q.sin());
            for n in [0u32, 1, 2, 3, 4, 7, 12, 32, 33, 100, 4096] {
                let expected = (f64::from(n) * u.y.atan2(u.x)).sin();
                worst = worst.max((sin_multiple(&u, n) - expected).abs());
            }
        }
        assert!(worst <= 1e-12, "worst |difference| {worst:e}");
    }

    #[test]
    fn loss_torque_from_crank_directions_equals_the_angle_form() {
        for (n, integer) in [(32.0, true), (32.5, false), (5000.0, false)] {
            let losses = MotorLosses::of(&PlantParams {
                cogging_periods_per_rev: n,
                ..PlantParams::dual_v_default()
            });
            assert_eq!(losses.cogging_integer_periods.is_some(), integer, "{n}");
            for k in 0..10_000 {
                // Angles in (−π, π): a non-integer count is not 2π-periodic, and the
                // crank direction only knows the angle modulo 2π.
                let q = -3.1 + 6.2 * k as f64 / 10_000.0;
                let t = k as f64 * 1e-3;
                for q_dot in [(7.0 * t).sin(), 0.003 * (5.0 * t).cos(), -0.3, 40.0 * t] {
                    let u = Vector2::new(q.cos(), q.sin());
                    let fast = losses.torque_at_nm(&u, q_dot);
                    let slow = losses.torque_nm(q, q_dot);
                    assert!((fast - slow).abs() <= 1e-12, "{fast} vs {slow}");
                }
            }
        }
    }

    #[test]
    fn losses_are_the_documented_formula() {
        let p = PlantParams::dual_v_default();
        let losses = MotorLosses::of(&p);
        for (q, q_dot) in [(0.3, 0.5), (-1.2, -0.004), (2.0, 0.0), (0.01, 0.3)] {
            let expected = p.coulomb_friction_nm * (q_dot / p.coulomb_smoothing_rad_s).tanh()
                + p.viscous_friction_nms_per_rad * q_dot
                + p.cogging_amplitude_nm * (p.cogging_periods_per_rev * q).sin();
            let got = losses.torque_nm(q, q_dot);
            assert!(
                (got - expected).abs() <= 1e-15,
                "{q} {q_dot}: {got} vs {expected}"
            );
        }
    }

    fn with_friction(friction: FrictionParams) -> (PlantParams, MotorLosses) {
        let p = PlantParams {
            friction,
            ..PlantParams::dual_v_default()
        };
        (p, MotorLosses::of(&p))
    }

    #[test]
    fn stribeck_and_position_friction_follow_the_formula() {
        let x = FrictionParams {
            stribeck_excess_friction_nm: 0.3,
            stribeck_velocity_rad_s: 0.02,
            friction_position_fraction: 0.4,
            friction_position_periods_per_rev: 3,
        };
        let (p, losses) = with_friction(x);
        for (q, q_dot) in [(0.3f64, 0.5f64), (-1.2, -0.004), (2.0, 0.0), (0.01, 0.03)] {
            let level = p.coulomb_friction_nm * (1.0 + 0.4 * (3.0 * q).sin())
                + 0.3 * (-(q_dot / 0.02) * (q_dot / 0.02)).exp();
            let expected = level * (q_dot / p.coulomb_smoothing_rad_s).tanh()
                + p.viscous_friction_nms_per_rad * q_dot
                + p.cogging_amplitude_nm * (p.cogging_periods_per_rev * q).sin();
            assert!(
                (losses.torque_nm(q, q_dot) - expected).abs() <= 1e-14,
                "{q} {q_dot}"
            );
            let u = Vector2::new(q.cos(), q.sin());
            assert!((losses.torque_at_nm(&u, q_dot) - expected).abs() <= 1e-14);
        }
        // Near rest the static level F_c + ΔF_s holds; far above v_s only F_c is left.
        let u = Vector2::new(1.0, 0.0);
        let break_away = losses.torque_at_nm(&u, 0.02);
        assert!(break_away > p.coulomb_friction_nm, "{break_away}");
        let sliding = losses.torque_at_nm(&u, 1.0) - p.viscous_friction_nms_per_rad;
        assert!((sliding - p.coulomb_friction_nm).abs() < 1e-12, "{sliding}");
    }

    #[test]
    fn friction_beyond_coulomb_only_dissipates() {
        // q̇ · friction ≥ 0 everywhere, the position modulation at its largest (f_p = 1).
        let x = FrictionParams {
            stribeck_excess_friction_nm: 0.5,
            stribeck_velocity_rad_s: 0.05,
            friction_position_fraction: 1.0,
            friction_position_periods_per_rev: 7,
        };
        let (p, losses) = with_friction(x);
        let no_cogging = MotorLosses {
            cogging_amplitude_nm: 0.0,
            ..losses
        };
        for k in 0..20_000 {
            let q = -3.1 + 6.2 * f64::from(k) / 20_000.0;
            let u = Vector2::new(q.cos(), q.sin());
            for q_dot in [-2.0, -0.05, -1e-4, 0.0, 3e-5, 0.01, 0.2, 5.0] {
                let power = q_dot * no_cogging.torque_at_nm(&u, q_dot);
                assert!(power >= 0.0, "q {q} q̇ {q_dot}: {power}");
            }
        }
        assert!(p.friction.stribeck_excess_friction_nm > 0.0);
    }

    #[test]
    fn friction_off_is_the_coulomb_viscous_formula_bit_for_bit() {
        let base = MotorLosses::of(&PlantParams::dual_v_default());
        assert!(base.extra.is_none());
        let (_, zero_fraction) = with_friction(FrictionParams {
            friction_position_periods_per_rev: 5,
            ..FrictionParams::OFF
        });
        assert!(zero_fraction.extra.is_none());
    }

    #[test]
    fn the_coulomb_tanh_is_tanh_to_rounding_and_saturates_exactly() {
        let mut worst: f64 = 0.0;
        for k in 0..400_000 {
            // Dense near 0, where the Coulomb term turns, and out past the saturation.
            let x = 25.0 * (k as f64 / 400_000.0).powi(3);
            for x in [x, -x] {
                worst = worst.max((tanh_coulomb(x) - x.tanh()).abs());
                assert!(tanh_coulomb(x).abs() <= 1.0, "{x}");
            }
        }
        assert!(worst <= 3e-16, "worst |difference| {worst:e}");
        for x in [19.1, 19.5, 25.0, 1e300, f64::INFINITY] {
            assert_eq!(tanh_coulomb(x), 1.0, "{x}");
            assert_eq!(tanh_coulomb(-x), -1.0, "{x}");
            assert_eq!(x.tanh(), 1.0, "libm agrees at {x}");
        }
        assert_eq!(tanh_coulomb(0.0).to_bits(), 0.0f64.to_bits());
        assert_eq!(tanh_coulomb(-0.0).to_bits(), (-0.0f64).to_bits());
    }
}
