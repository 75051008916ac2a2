//! The drive between the command and the motor's air-gap torque (docs/simulation.md,
//! "Effects of a real robot"): the current loop as a first-order lag, the error of the
//! torque constant per axis, and torque ripple. Every effect is off at zero; then the
//! torque passes through untouched (bit for bit the plant without this module).
//!
//! - Current loop: `τ̇_lag = ω_c (τ_cmd − τ_lag)`, `ω_c = 2π current_loop_hz`. The command
//!   is held over an RK4 substep of length h, so the lag is integrated exactly: at the
//!   substep's end `τ_lag ← τ_cmd + (τ_lag − τ_cmd) e^(−ω_c h)`, and the mechanics sees
//!   over the substep the lag's exact mean `τ_cmd + (τ_lag − τ_cmd) (1 − e^(−ω_c h))/(ω_c h)`
//!   (the impulse the continuous lag delivers; its step response reaches 1 − 1/e = 63.2 %
//!   at `t = 1/ω_c`).
//! - Torque constant: `τ = (1 + torque_constant_error_i) τ_lag` (a fraction per axis).
//! - Ripple: `τ_motor = τ + torque_ripple_fraction |τ| sin(n_ripple q)`: proportional to
//!   the current, position dependent, zero without current (unlike cogging).

use dualv_controller::Joints;
use nalgebra::Vector2;

use super::losses::sin_multiple;

/// The drive's parameters (all off at zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveParams {
    /// Current-loop bandwidth f_c (Hz) of the first-order lag; 0 = off (no lag).
    pub current_loop_hz: f64,
    /// Torque-constant error per axis (fraction): the torque is `(1 + this)` times the
    /// command.
    pub torque_constant_error: [f64; 4],
    /// Ripple amplitude as a fraction of |τ|.
    pub torque_ripple_fraction: f64,
    /// Ripple periods per motor revolution (a whole number).
    pub torque_ripple_periods_per_rev: u32,
}

impl DriveParams {
    /// Every drive effect off.
    pub const OFF: Self = Self {
        current_loop_hz: 0.0,
        torque_constant_error: [0.0; 4],
        torque_ripple_fraction: 0.0,
        torque_ripple_periods_per_rev: 0,
    };
}

impl Default for DriveParams {
    fn default() -> Self {
        Self::OFF
    }
}

/// The drive's state: the current loop's output torque.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct DriveDynamics {
    params: DriveParams,
    /// `ω_c` (rad/s), 0 when the lag is off.
    omega_c_rad_s: f64,
    /// The lag's output at the start of the next substep (N·m).
    lag_nm: Joints,
    /// Some torque-constant error is not zero.
    scaled: bool,
}

impl DriveDynamics {
    pub(super) fn new(params: DriveParams) -> Self {
        Self {
            params,
            omega_c_rad_s: std::f64::consts::TAU * params.current_loop_hz,
            lag_nm: Joints::zeros(),
            scaled: params.torque_constant_error.iter().any(|&e| e != 0.0),
        }
    }

    /// The lag and the torque constant leave the torque as it is.
    pub(super) fn is_transparent(&self) -> bool {
        self.omega_c_rad_s == 0.0 && !self.scaled
    }

    /// The ripple is on.
    #[inline]
    pub(super) fn has_ripple(&self) -> bool {
        self.params.torque_ripple_fraction != 0.0 && self.params.torque_ripple_periods_per_rev > 0
    }

    /// The current loop's output torque now (N·m); the command itself when the lag is off.
    pub(super) fn lag_nm(&self) -> &Joints {
        &self.lag_nm
    }

    /// Zero current (a reset).
    pub(super) fn reset(&mut self) {
        self.lag_nm = Joints::zeros();
    }

    /// The torque that acts over the next substep of `h_s` for the command `command_nm`
    /// held over it (lag mean, then torque constant), advancing the lag to the substep's
    /// end.
    pub(super) fn substep_torque_nm(&mut self, command_nm: &Joints, h_s: f64) -> Joints {
        let mean = if self.omega_c_rad_s > 0.0 {
            let a = self.omega_c_rad_s * h_s;
            let decay = (-a).exp();
            // (1 − e^(−a))/a, by expm1 so that a small a keeps its digits.
            let mean_factor = -(-a).exp_m1() / a;
            let start = self.lag_nm;
            self.lag_nm = command_nm + (start - command_nm) * decay;
            command_nm + (start - command_nm) * mean_factor
        } else {
            self.lag_nm = *command_nm;
            *command_nm
        };
        if self.scaled {
            Joints::from_fn(|i, _| mean[i] * (1.0 + self.params.torque_constant_error[i]))
        } else {
            mean
        }
    }

    /// The motor torque with ripple at the crank direction `u = (cos q, sin q)`.
    #[inline]
    pub(super) fn with_ripple_nm(&self, torque_nm: f64, u: &Vector2<f64>) -> f64 {
        torque_nm
            + self.params.torque_ripple_fraction
                * torque_nm.abs()
                * sin_multiple(u, self.params.torque_ripple_periods_per_rev)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drive(current_loop_hz: f64) -> DriveDynamics {
        DriveDynamics::new(DriveParams {
            current_loop_hz,
            ..DriveParams::OFF
        })
    }

    #[test]
    fn the_current_loops_step_response_reaches_63_percent_at_one_time_constant() {
        // 10 kHz, 4 substeps; f_c so that 1/ω_c is exactly 10 periods = 1 ms.
        let (period_s, substeps) = (1e-4, 4);
        let f_c = 1.0 / (std::f64::consts::TAU * 10.0 * period_s);
        let mut d = drive(f_c);
        let step = Joints::new(1.0, -2.0, 0.5, 3.0);
        let mut previous = 0.0;
        for _ in 0..10 * substeps {
            d.substep_torque_nm(&step, period_s / f64::from(substeps));
            // First order: rises monotonically towards the step, never past it.
            let fraction = d.lag_nm()[0] / step[0];
            assert!(fraction > previous && fraction < 1.0, "{fraction}");
            previous = fraction;
        }
        let expected = step * (1.0 - (-1.0f64).exp());
        assert!(
            (d.lag_nm() - expected).amax() <= 1e-12,
            "{} vs {expected}",
            d.lag_nm()
        );
        assert!((d.lag_nm()[0] - 0.632_120_558_8).abs() < 1e-9);
    }

    #[test]
    fn the_lag_delivers_the_impulse_of_the_continuous_lag_and_never_overshoots() {
        // ∫τ dt of the continuous lag to a unit step: t − (1 − e^(−ω t))/ω.
        let f_c = 500.0;
        let omega = std::f64::consts::TAU * f_c;
        let h = 2.5e-5;
        let mut d = drive(f_c);
        let mut impulse = 0.0;
        let cmd = Joints::repeat(1.0);
        for k in 1..=400 {
            let tau = d.substep_torque_nm(&cmd, h);
            assert!(tau[0] > 0.0 && tau[0] <= 1.0, "bounded by the command");
            impulse += tau[0] * h;
            let t = f64::from(k) * h;
            let exact = t - (1.0 - (-omega * t).exp()) / omega;
            assert!((impulse - exact).abs() <= 1e-15 + 1e-12 * exact, "{k}");
        }
    }

    #[test]
    fn a_lag_with_zero_command_injects_nothing_and_off_passes_through() {
        let mut d = drive(1000.0);
        for _ in 0..100 {
            assert_eq!(d.substep_torque_nm(&Joints::zeros(), 1e-4), Joints::zeros());
        }
        let mut off = DriveDynamics::new(DriveParams::OFF);
        assert!(off.is_transparent() && !off.has_ripple());
        let cmd = Joints::new(0.1, -0.0, 3.0, -7.5);
        let out = off.substep_torque_nm(&cmd, 1e-4);
        for i in 0..4 {
            assert_eq!(out[i].to_bits(), cmd[i].to_bits());
        }
    }

    #[test]
    fn torque_constant_error_scales_each_axis_and_ripple_follows_the_formula() {
        let mut d = DriveDynamics::new(DriveParams {
            torque_constant_error: [0.05, -0.1, 0.0, 0.02],
            torque_ripple_fraction: 0.03,
            torque_ripple_periods_per_rev: 6,
            ..DriveParams::OFF
        });
        let out = d.substep_torque_nm(&Joints::repeat(2.0), 1e-4);
        assert_eq!(out, Joints::new(2.1, 1.8, 2.0, 2.04));
        for q in [0.0, 0.3, -1.1, 2.9] {
            let u = Vector2::new(f64::cos(q), f64::sin(q));
            for tau in [-2.0, 0.0, 1.5] {
                let expected = tau + 0.03 * f64::abs(tau) * (6.0 * q).sin();
                assert!((d.with_ripple_nm(tau, &u) - expected).abs() <= 1e-14);
            }
        }
    }
}
