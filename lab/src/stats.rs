//! Statistics of the offline runs, as pure functions: the spread of a criterion over
//! seeds, the per-cycle statistics of a periodic signal (Θ̂ over trajectory cycles), and
//! the deterministic derivation of `--seeds N`'s plant seeds and start offsets.

use serde::Serialize;

/// Mean, sample standard deviation (N − 1; 0 for one value), min and max of a criterion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub mean: f64,
    pub sd: f64,
    pub min: f64,
    pub max: f64,
}

/// The spread of `values` (None when there are none).
pub fn spread(values: &[f64]) -> Option<Spread> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let sd = if n > 1 {
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    Some(Spread {
        mean,
        sd,
        min: values.iter().copied().fold(f64::INFINITY, f64::min),
        max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    })
}

/// A signal over the cycles of a periodic trajectory: its mean over the last complete
/// cycle, its swing (max − min) within that cycle, and the change of the cycle mean
/// between the last two complete cycles (a convergence indicator: 0 once settled).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleStats {
    /// Complete cycles seen. With none (a run shorter than one cycle) the mean and swing
    /// are over the whole run.
    pub complete_cycles: u64,
    pub last_cycle_mean: f64,
    pub last_cycle_swing: f64,
    /// Last cycle's mean minus the one before (None with fewer than two cycles).
    pub drift_per_cycle: Option<f64>,
}

/// Streams samples into [`CycleStats`] without storing them: cycles of `cycle_samples`
/// samples counted from the first (the trajectory's cycles start at t = 0).
#[derive(Debug, Clone)]
pub struct CycleAccumulator {
    cycle_samples: u64,
    in_cycle: u64,
    sum: f64,
    min: f64,
    max: f64,
    complete: u64,
    /// (mean, swing) of the last two complete cycles, newest last.
    last: Option<(f64, f64)>,
    before_last_mean: Option<f64>,
}

impl CycleAccumulator {
    pub fn new(cycle_samples: u64) -> Self {
        Self {
            cycle_samples: cycle_samples.max(1),
            in_cycle: 0,
            sum: 0.0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            complete: 0,
            last: None,
            before_last_mean: None,
        }
    }

    pub fn push(&mut self, value: f64) {
        self.sum += value;
        self.min = self.min.min(value);
        self.max = self.max.max(value);
        self.in_cycle += 1;
        if self.in_cycle == self.cycle_samples {
            self.before_last_mean = self.last.map(|(mean, _)| mean);
            self.last = Some((self.sum / self.in_cycle as f64, self.max - self.min));
            self.complete += 1;
            self.in_cycle = 0;
            self.sum = 0.0;
            self.min = f64::INFINITY;
            self.max = f64::NEG_INFINITY;
        }
    }

    pub fn finish(&self) -> CycleStats {
        let (mean, swing) = self.last.unwrap_or(if self.in_cycle > 0 {
            (self.sum / self.in_cycle as f64, self.max - self.min)
        } else {
            (f64::NAN, f64::NAN)
        });
        CycleStats {
            complete_cycles: self.complete,
            last_cycle_mean: mean,
            last_cycle_swing: swing,
            drift_per_cycle: self
                .before_last_mean
                .zip(self.last)
                .map(|(before, (last, _))| last - before),
        }
    }
}

/// The CycleStats of a whole sampled signal (the pure form of [`CycleAccumulator`]).
pub fn cycle_stats(samples: &[f64], cycle_samples: u64) -> CycleStats {
    let mut acc = CycleAccumulator::new(cycle_samples);
    for &v in samples {
        acc.push(v);
    }
    acc.finish()
}

/// SplitMix64 (Steele, Lea & Flood 2014): one step of a well-mixed 64-bit sequence.
pub fn splitmix64(state: u64) -> u64 {
    let mut z = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The plant seed of run `index` of `--seeds N`: the configured seed for index 0 (so one
/// seed is the run before `--seeds` existed), a SplitMix64 mix of (seed, index) otherwise.
pub fn derived_seed(base_seed: u64, index: u32) -> u64 {
    if index == 0 {
        base_seed
    } else {
        splitmix64(base_seed ^ splitmix64(u64::from(index)))
    }
}

/// Three numbers uniform in [−1, 1) drawn from `seed` (the start offset's direction; an
/// own stream, distinct from the plant's ChaCha noise stream of the same seed).
pub fn unit_offsets(seed: u64) -> [f64; 3] {
    let mut state = seed ^ 0x5DEE_CE66_D1CE_B00C;
    std::array::from_fn(|_| {
        state = splitmix64(state);
        2.0 * ((state >> 11) as f64 / (1u64 << 53) as f64) - 1.0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_is_the_sample_mean_sd_min_and_max() {
        let s = spread(&[1.0, 2.0, 3.0, 6.0]).expect("values");
        assert_eq!(s.mean, 3.0);
        // Σ(v − 3)² = 4 + 1 + 0 + 9 = 14, over N − 1 = 3.
        assert!((s.sd - (14.0_f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!((s.min, s.max), (1.0, 6.0));
        let one = spread(&[0.25]).expect("one value");
        assert_eq!(
            (one.mean, one.sd, one.min, one.max),
            (0.25, 0.0, 0.25, 0.25)
        );
        assert!(spread(&[]).is_none());
    }

    #[test]
    fn cycle_stats_of_a_drifting_sine_give_its_mean_swing_and_drift() {
        // 100 samples per cycle: v = 2 + 0.1 k/100 + 0.5 sin(2π k/100) over 5 cycles. The
        // last cycle (k = 400..499) has mean 2 + 0.1·449.5/100 (the sine averages out),
        // the samples' max − min as swing; the drift is the ramp's rise per cycle, 0.1.
        let n = 100;
        let v: Vec<f64> = (0..5 * n)
            .map(|k| {
                let k = k as f64;
                2.0 + 0.1 * k / n as f64 + 0.5 * (std::f64::consts::TAU * k / n as f64).sin()
            })
            .collect();
        let s = cycle_stats(&v, n as u64);
        assert_eq!(s.complete_cycles, 5);
        let expected_mean = 2.0 + 0.1 * 449.5 / 100.0;
        assert!((s.last_cycle_mean - expected_mean).abs() < 1e-12, "{s:?}");
        let last = &v[400..500];
        let swing = last.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - last.iter().copied().fold(f64::INFINITY, f64::min);
        assert!((s.last_cycle_swing - swing).abs() < 1e-12, "{s:?}");
        // The sine's swing of 1 less the ramp's 0.05 between its peak (k = 425) and its
        // trough (k = 475).
        assert!((s.last_cycle_swing - 0.95).abs() < 1e-3, "{s:?}");
        assert!(
            (s.drift_per_cycle.expect("two cycles") - 0.1).abs() < 1e-12,
            "{s:?}"
        );
        // A settled signal (no ramp) has no drift; a partial trailing cycle is ignored.
        let settled: Vec<f64> = (0..(3 * n + 37))
            .map(|k| 1.0 + (std::f64::consts::TAU * k as f64 / n as f64).cos())
            .collect();
        let s = cycle_stats(&settled, n as u64);
        assert_eq!(s.complete_cycles, 3);
        assert!(s.drift_per_cycle.expect("cycles").abs() < 1e-12, "{s:?}");
        assert!((s.last_cycle_mean - 1.0).abs() < 1e-12, "{s:?}");
        assert!((s.last_cycle_swing - 2.0).abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn shorter_than_a_cycle_reports_the_whole_run_and_no_drift() {
        let s = cycle_stats(&[1.0, 3.0, 2.0], 10);
        assert_eq!(s.complete_cycles, 0);
        assert_eq!((s.last_cycle_mean, s.last_cycle_swing), (2.0, 2.0));
        assert_eq!(s.drift_per_cycle, None);
        let one = cycle_stats(&[1.0, 3.0], 2);
        assert_eq!((one.complete_cycles, one.drift_per_cycle), (1, None));
    }

    #[test]
    fn seed_zero_is_the_configured_seed_and_the_others_differ() {
        assert_eq!(derived_seed(42, 0), 42);
        let seeds: std::collections::BTreeSet<u64> =
            (0..100).map(|k| derived_seed(42, k)).collect();
        assert_eq!(seeds.len(), 100, "all distinct");
        assert_ne!(derived_seed(42, 1), derived_seed(43, 1));
        let o = unit_offsets(derived_seed(42, 1));
        assert!(o.iter().all(|v| (-1.0..1.0).contains(v)), "{o:?}");
        assert_ne!(o, unit_offsets(derived_seed(42, 2)));
        assert_eq!(o, unit_offsets(derived_seed(42, 1)), "deterministic");
    }
}
