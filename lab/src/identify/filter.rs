//! Zero-phase smoothing and differentiation of logged signals (pure functions).
//!
//! A second-order Butterworth low-pass run forward and then backward (`filtfilt`): the
//! two passes cancel each other's phase, so the smoothed signal is not delayed, which
//! matters because torque and acceleration must line up in time; the magnitude is the
//! Butterworth's squared, −6 dB at the cut-off (−3 dB at ≈ 0.80 × the cut-off), flat to
//! < 1e-4 below 0.3 × the cut-off. The ends are extended by odd reflection (as
//! `scipy.signal.filtfilt` does) and the filter starts in its steady state, so the edge
//! transients are small; the callers still trim the ends. Derivatives are central
//! differences of the smoothed signal, also zero-phase, with a relative error of
//! `(ω Ts)² / 6` (first) and `(ω Ts)² / 12` (second) at angular frequency ω.

/// A second-order section `H(z) = (b0 + b1 z⁻¹ + b2 z⁻²) / (1 + a1 z⁻¹ + a2 z⁻²)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    /// Butterworth low-pass of cut-off `cutoff_hz` at `sample_hz` (bilinear transform with
    /// pre-warping). `None` unless 0 < cutoff < Nyquist.
    pub fn butterworth_lowpass(cutoff_hz: f64, sample_hz: f64) -> Option<Self> {
        if !(cutoff_hz > 0.0 && sample_hz > 0.0 && cutoff_hz < 0.5 * sample_hz) {
            return None;
        }
        let k = (std::f64::consts::PI * cutoff_hz / sample_hz).tan();
        let sqrt2 = std::f64::consts::SQRT_2;
        let norm = 1.0 / (1.0 + sqrt2 * k + k * k);
        let b0 = k * k * norm;
        Some(Self {
            b: [b0, 2.0 * b0, b0],
            a: [2.0 * (k * k - 1.0) * norm, (1.0 - sqrt2 * k + k * k) * norm],
        })
    }

    /// One causal pass (direct form II transposed), started in the steady state of `x[0]`.
    fn pass(&self, x: &mut [f64]) {
        let Some(&first) = x.first() else { return };
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        // Steady state of a constant input (the DC gain is 1).
        let mut z2 = (b2 - a2) * first;
        let mut z1 = (b1 - a1) * first + z2;
        for v in x.iter_mut() {
            let input = *v;
            let y = b0 * input + z1;
            z1 = b1 * input - a1 * y + z2;
            z2 = b2 * input - a2 * y;
            *v = y;
        }
    }
}

/// Zero-phase filtering: odd-reflection padding of `pad` samples (at most `len − 1`) at
/// each end, a forward and a backward pass, the padding removed.
pub fn filtfilt(filter: &Biquad, x: &[f64], pad: usize) -> Vec<f64> {
    let n = x.len();
    if n < 2 {
        return x.to_vec();
    }
    let pad = pad.min(n - 1);
    let (first, last) = (x[0], x[n - 1]);
    let mut ext = Vec::with_capacity(n + 2 * pad);
    ext.extend((1..=pad).rev().map(|i| 2.0 * first - x[i]));
    ext.extend_from_slice(x);
    ext.extend((1..=pad).map(|i| 2.0 * last - x[n - 1 - i]));
    filter.pass(&mut ext);
    ext.reverse();
    filter.pass(&mut ext);
    ext.reverse();
    ext[pad..pad + n].to_vec()
}

/// First and second derivatives by central differences (one-sided at the two ends,
/// which the callers trim): `ẋ_k = (x_{k+1} − x_{k−1}) / 2Ts`, `ẍ_k = (x_{k+1} − 2x_k + x_{k−1}) / Ts²`.
pub fn derivatives(x: &[f64], period_s: f64) -> (Vec<f64>, Vec<f64>) {
    let n = x.len();
    let mut d1 = vec![0.0; n];
    let mut d2 = vec![0.0; n];
    if n < 3 {
        return (d1, d2);
    }
    for k in 1..n - 1 {
        d1[k] = (x[k + 1] - x[k - 1]) / (2.0 * period_s);
        d2[k] = (x[k + 1] - 2.0 * x[k] + x[k - 1]) / (period_s * period_s);
    }
    d1[0] = (x[1] - x[0]) / period_s;
    d1[n - 1] = (x[n - 1] - x[n - 2]) / period_s;
    d2[0] = d2[1];
    d2[n - 1] = d2[n - 2];
    (d1, d2)
}

/// Linear interpolation of a uniformly sampled `x` at fractional index `at` (clamped to
/// the ends).
pub fn interpolate(x: &[f64], at: f64) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    let max = (x.len() - 1) as f64;
    let at = at.clamp(0.0, max);
    let i = at.floor() as usize;
    if i as f64 >= max {
        return x[x.len() - 1];
    }
    let frac = at - i as f64;
    x[i] * (1.0 - frac) + x[i + 1] * frac
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    fn sine(f_hz: f64, fs: f64, n: usize, phase: f64) -> Vec<f64> {
        (0..n)
            .map(|k| (TAU * f_hz * k as f64 / fs + phase).sin())
            .collect()
    }

    #[test]
    fn filtfilt_passes_a_slow_sinusoid_without_delay_and_removes_a_fast_one() {
        let fs = 1000.0;
        let n = 4000;
        let f = Biquad::butterworth_lowpass(25.0, fs).expect("valid");
        let slow = sine(2.0, fs, n, 0.3);
        let fast = sine(200.0, fs, n, 0.0);
        let mixed: Vec<f64> = slow.iter().zip(&fast).map(|(a, b)| a + 0.5 * b).collect();
        let out = filtfilt(&f, &mixed, 120);
        // Away from the ends: the slow wave is kept in amplitude AND phase (a causal
        // Butterworth at 25 Hz would lag a 2 Hz wave by ~5 ms, 0.06 rad, error ~0.06).
        let worst = (200..n - 200)
            .map(|k| (out[k] - slow[k]).abs())
            .fold(0.0, f64::max);
        assert!(worst < 2e-3, "zero phase, unit gain: worst error {worst}");
        // A one-pass filter does lag: the test can tell the difference.
        let mut causal = mixed.clone();
        f.pass(&mut causal);
        let lag = (200..n - 200)
            .map(|k| (causal[k] - slow[k]).abs())
            .fold(0.0, f64::max);
        assert!(lag > 0.03, "the causal pass lags ({lag})");
        // −6 dB at the cut-off after both passes.
        let at_cut = filtfilt(&f, &sine(25.0, fs, n, 0.0), 120);
        let amp = (1000..3000).map(|k| at_cut[k].abs()).fold(0.0, f64::max);
        assert!((amp - 0.5).abs() < 0.01, "gain at the cut-off {amp}");
    }

    #[test]
    fn derivatives_of_a_smoothed_sinusoid_match_the_analytic_ones() {
        let fs = 1000.0;
        let n = 3000;
        let w = TAU * 3.0;
        let x: Vec<f64> = (0..n).map(|k| (w * k as f64 / fs).sin()).collect();
        let f = Biquad::butterworth_lowpass(30.0, fs).expect("valid");
        let (d1, d2) = derivatives(&filtfilt(&f, &x, 100), 1.0 / fs);
        for k in 300..n - 300 {
            let t = k as f64 / fs;
            assert!((d1[k] - w * (w * t).cos()).abs() < 1e-3 * w, "ẋ at {k}");
            assert!(
                (d2[k] + w * w * (w * t).sin()).abs() < 2e-3 * w * w,
                "ẍ at {k}"
            );
        }
    }

    #[test]
    fn invalid_cutoffs_are_refused_and_short_inputs_pass_through() {
        assert!(Biquad::butterworth_lowpass(0.0, 1000.0).is_none());
        assert!(Biquad::butterworth_lowpass(500.0, 1000.0).is_none());
        let f = Biquad::butterworth_lowpass(10.0, 1000.0).expect("valid");
        assert_eq!(filtfilt(&f, &[1.5], 10), vec![1.5]);
        // A constant stays constant (steady-state start, odd padding).
        let c = filtfilt(&f, &[2.0; 50], 200);
        assert!(c.iter().all(|v| (v - 2.0).abs() < 1e-12));
        assert_eq!(interpolate(&[0.0, 1.0, 4.0], 1.5), 2.5);
        assert_eq!(interpolate(&[0.0, 1.0, 4.0], -3.0), 0.0);
        assert_eq!(interpolate(&[0.0, 1.0, 4.0], 7.0), 4.0);
    }
}
