//! Velocity of the joint error: `ė1 ≈ LPF((e1_k − e1_{k−1}) / Ts)`, a first-order
//! low-pass with `a = 1 − exp(−2π fc Ts)`. Filtering the difference of the *error*
//! (rather than `q̇d − LPF(Δq/Ts)`) keeps the filter lag out of the known `q̇d`: the spec's
//! prototype measured 2.15 µm RMS against 6.2 µm for the other form.

use crate::kinematics::Joints;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorRateFilter {
    period_s: f64,
    smoothing: f64,
    previous_error: Option<Joints>,
    rate: Joints,
}

impl ErrorRateFilter {
    pub fn new(rate_hz: f64, cutoff_hz: f64) -> Self {
        let period_s = 1.0 / rate_hz;
        Self {
            period_s,
            smoothing: 1.0 - (-2.0 * std::f64::consts::PI * cutoff_hz * period_s).exp(),
            previous_error: None,
            rate: Joints::zeros(),
        }
    }

    /// Feed `e1_k`, get the filtered `ė1_k`. The first sample gives zero (no history).
    pub fn update(&mut self, error: &Joints) -> Joints {
        if let Some(previous) = self.previous_error {
            let raw = (error - previous) / self.period_s;
            self.rate += (raw - self.rate) * self.smoothing;
        }
        self.previous_error = Some(*error);
        self.rate
    }

    pub fn reset(&mut self) {
        self.previous_error = None;
        self.rate = Joints::zeros();
    }
}
