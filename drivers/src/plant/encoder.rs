//! The encoder model of the plant: the true angle in counts, noise of amplitude `a` as
//! one of four models, quantised to a whole count (docs/simulation.md, "The encoder model").

use rand_core::Rng;

/// Sensing beyond quantisation and noise (docs/simulation.md, "Effects of a real
/// robot"); all off at zero.
///
/// - Measurement delay: the reading handed to the controller at period k is the angle of
///   period `k − measurement_delay_periods` (the drive's position latch and its transfer:
///   the controller acts on an older state than the one the torque meets).
/// - Interpolation error: a sin/cos encoder interpolated within each of its signal
///   periods reads `x + A sin(L q)` counts, A = `encoder_interpolation_error_counts`,
///   L = `encoder_signal_periods_per_rev`, q the true angle (rad): the error repeats once
///   per line of the scale and has no mean.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensingParams {
    /// Periods between the angle and its reading (0..=MAX_DELAY_PERIODS).
    pub measurement_delay_periods: usize,
    /// Amplitude A of the interpolation error (counts).
    pub encoder_interpolation_error_counts: f64,
    /// Signal periods (lines) L of the scale per revolution.
    pub encoder_signal_periods_per_rev: u32,
}

impl SensingParams {
    /// Every sensing effect off.
    pub const OFF: Self = Self {
        measurement_delay_periods: 0,
        encoder_interpolation_error_counts: 0.0,
        encoder_signal_periods_per_rev: 0,
    };

    /// The interpolation error (counts) at the true angle `angle_rad`; exactly 0 when off.
    #[inline]
    pub fn interpolation_error_counts(&self, angle_rad: f64) -> f64 {
        if self.encoder_interpolation_error_counts == 0.0 {
            0.0
        } else {
            self.encoder_interpolation_error_counts
                * (f64::from(self.encoder_signal_periods_per_rev) * angle_rad).sin()
        }
    }
}

impl Default for SensingParams {
    fn default() -> Self {
        Self::OFF
    }
}

/// How the noise of amplitude `a` counts enters an encoder reading; `x` is the true angle
/// in counts. The variances (count²) hold for a true angle whose fraction of a count is
/// uniformly distributed, the rounding then adding 1/12
/// ([`EncoderNoise::error_variance_counts2`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EncoderNoise {
    /// `round(x + u)`, u uniform in [−a, a]: variance a²/3 + 1/12 (0.417 at a = 1).
    #[default]
    Uniform,
    /// `round(x + n)`, n normal with standard deviation a: variance a² + 1/12.
    Gaussian,
    /// `round(x) + k`, k uniform in the integers {−n..n}, n = round(a): variance
    /// n(n+1)/3 + 1/12 (0.75 at a = 1).
    Integer,
    /// `round(x)`: quantisation only, variance 1/12; `a` is ignored.
    None,
}

impl EncoderNoise {
    /// Variance of the reading error `r − x` (count²) for amplitude `a`.
    pub fn error_variance_counts2(self, a: f64) -> f64 {
        1.0 / 12.0
            + match self {
                EncoderNoise::Uniform => a * a / 3.0,
                EncoderNoise::Gaussian => a * a,
                EncoderNoise::Integer => {
                    let n = a.round();
                    n * (n + 1.0) / 3.0
                }
                EncoderNoise::None => 0.0,
            }
    }

    /// The reading (counts, a whole number) of the true angle `x_counts` with noise of
    /// amplitude `a`, drawing from `rng`. Uniform draws one u64 per reading when `a > 0`
    /// (the plant's stream before the other models existed), Gaussian two, Integer one.
    pub fn read_counts(self, x_counts: f64, a: f64, rng: &mut impl Rng) -> f64 {
        match self {
            EncoderNoise::Uniform => {
                let jitter = if a > 0.0 {
                    a * (2.0 * unit_interval(rng) - 1.0)
                } else {
                    0.0
                };
                (x_counts + jitter).round()
            }
            EncoderNoise::Gaussian => {
                let jitter = if a > 0.0 {
                    // Box–Muller; 1 − u keeps the logarithm's argument in (0, 1].
                    let u1 = 1.0 - unit_interval(rng);
                    let u2 = unit_interval(rng);
                    a * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
                } else {
                    0.0
                };
                (x_counts + jitter).round()
            }
            EncoderNoise::Integer => {
                let n = a.round().max(0.0) as u64;
                let offset = if n > 0 {
                    // Uniform in 0..=2n by rejection-free widening multiply (bias < 2⁻⁵⁰).
                    let k = ((u128::from(rng.next_u64()) * u128::from(2 * n + 1)) >> 64) as f64;
                    k - n as f64
                } else {
                    0.0
                };
                x_counts.round() + offset
            }
            EncoderNoise::None => x_counts.round(),
        }
    }
}

/// A uniform number in [0, 1) from the top 53 bits of one draw.
fn unit_interval(rng: &mut impl Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_chacha::ChaCha8Rng;
    use rand_core::SeedableRng;

    /// Mean and variance of the reading error over `n` readings of true angles whose
    /// fraction of a count is spread uniformly (a golden-ratio sequence over 1000 counts).
    fn error_moments(model: EncoderNoise, a: f64, n: usize) -> (f64, f64) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (mut sum, mut sum2) = (0.0, 0.0);
        for i in 0..n {
            let x = 1000.0 * ((i as f64 * 0.618_033_988_749_895) % 1.0) - 500.0;
            let e = model.read_counts(x, a, &mut rng) - x;
            sum += e;
            sum2 += e * e;
        }
        let mean = sum / n as f64;
        (mean, sum2 / n as f64 - mean * mean)
    }

    #[test]
    fn each_noise_models_empirical_variance_matches_its_formula() {
        let n = 400_000;
        for (model, a, expected) in [
            (EncoderNoise::Uniform, 1.0, 1.0 / 3.0 + 1.0 / 12.0),
            (EncoderNoise::Uniform, 2.0, 4.0 / 3.0 + 1.0 / 12.0),
            (EncoderNoise::Gaussian, 1.0, 1.0 + 1.0 / 12.0),
            (EncoderNoise::Gaussian, 0.5, 0.25 + 1.0 / 12.0),
            (EncoderNoise::Integer, 1.0, 0.75),
            (EncoderNoise::Integer, 2.0, 2.0 + 1.0 / 12.0),
            (EncoderNoise::None, 1.0, 1.0 / 12.0),
            (EncoderNoise::Uniform, 0.0, 1.0 / 12.0),
        ] {
            assert!(
                (model.error_variance_counts2(a) - expected).abs() < 1e-12,
                "{model:?} a = {a}: formula"
            );
            let (mean, var) = error_moments(model, a, n);
            // Standard error of a variance estimate ~ var·sqrt(2/n) ≈ 0.2 % here; 2 % allowed.
            assert!(
                (var - expected).abs() < 0.02 * expected,
                "{model:?} a = {a}: variance {var} against {expected}"
            );
            assert!(
                mean.abs() < 0.01,
                "{model:?} a = {a}: unbiased, mean {mean}"
            );
        }
    }

    #[test]
    fn readings_are_whole_counts_and_integer_offsets_stay_within_a() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..10_000 {
            let x = i as f64 * 0.37;
            for model in [
                EncoderNoise::Uniform,
                EncoderNoise::Gaussian,
                EncoderNoise::Integer,
                EncoderNoise::None,
            ] {
                let r = model.read_counts(x, 2.0, &mut rng);
                assert_eq!(r, r.round(), "{model:?}");
            }
            let r = EncoderNoise::Integer.read_counts(x, 2.0, &mut rng);
            seen.insert((r - x.round()) as i64);
        }
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), vec![-2, -1, 0, 1, 2]);
    }

    #[test]
    fn the_interpolation_error_repeats_once_per_line_with_its_amplitude_and_no_mean() {
        let sensing = SensingParams {
            encoder_interpolation_error_counts: 2.5,
            encoder_signal_periods_per_rev: 4096,
            ..SensingParams::OFF
        };
        let line_rad = std::f64::consts::TAU / 4096.0;
        let (mut peak, mut sum): (f64, f64) = (0.0, 0.0);
        let n = 1000;
        for k in 0..n {
            let q = 0.3 + line_rad * f64::from(k) / f64::from(n);
            let e = sensing.interpolation_error_counts(q);
            assert!((e - sensing.interpolation_error_counts(q + line_rad)).abs() < 1e-9);
            peak = peak.max(e.abs());
            sum += e;
        }
        assert!((peak - 2.5).abs() < 1e-4, "amplitude {peak}");
        assert!(
            (sum / f64::from(n)).abs() < 1e-12,
            "mean {}",
            sum / f64::from(n)
        );
        assert_eq!(SensingParams::OFF.interpolation_error_counts(0.7), 0.0);
    }

    #[test]
    fn the_uniform_model_draws_the_stream_it_always_drew() {
        // The reading before the models existed: round(x + a (2u − 1)), u from one draw.
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(42), ChaCha8Rng::seed_from_u64(42));
        for i in 0..1000 {
            let x = 1234.5678 + i as f64 * 0.01;
            let unit = (b.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            let before = (x + 1.0 * (2.0 * unit - 1.0)).round();
            assert_eq!(
                EncoderNoise::Uniform.read_counts(x, 1.0, &mut a).to_bits(),
                before.to_bits()
            );
        }
    }
}
