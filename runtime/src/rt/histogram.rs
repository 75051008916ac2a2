//! A fixed-size latency histogram: 1 µs bins from 0 to 10 ms, one overflow bin, and the
//! exact minimum, maximum and sum. Recording is O(1), allocation-free and panic-free; the
//! bins are allocated once in [`LatencyHistogram::new`] (80 KiB, on the heap so that the
//! histogram can move between threads without a large stack copy).
//!
//! Percentiles are read as the *upper edge* of the bin that holds the rank (a conservative
//! bound, within 1 µs), capped by the exact maximum; ranks in the overflow bin report the
//! maximum. This matches how `scripts/bench-rt.sh` reads cyclictest's 1 µs histogram.

use serde::Serialize;

/// Bin width, ns.
pub const BIN_NS: i64 = 1_000;
/// Number of regular bins (0 .. 10 ms).
pub const BINS: usize = 10_000;

/// Latency histogram, values in ns.
#[derive(Clone)]
pub struct LatencyHistogram {
    bins: Box<[u64]>,
    overflow: u64,
    count: u64,
    sum_ns: u128,
    min_ns: i64,
    max_ns: i64,
}

impl std::fmt::Debug for LatencyHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LatencyHistogram")
            .field("count", &self.count)
            .field("overflow", &self.overflow)
            .field("min_ns", &self.min_ns)
            .field("max_ns", &self.max_ns)
            .finish_non_exhaustive()
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// An empty histogram (the only allocation).
    pub fn new() -> Self {
        Self {
            bins: vec![0u64; BINS].into_boxed_slice(),
            overflow: 0,
            count: 0,
            sum_ns: 0,
            min_ns: i64::MAX,
            max_ns: 0,
        }
    }

    /// Adds one sample (ns; negative values count as 0).
    #[inline]
    pub fn record(&mut self, ns: i64) {
        let ns = ns.max(0);
        let idx = (ns / BIN_NS) as usize;
        match self.bins.get_mut(idx) {
            Some(b) => *b += 1,
            None => self.overflow += 1,
        }
        self.count += 1;
        self.sum_ns += ns as u128;
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
    }

    /// Number of samples.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Samples above the last bin (≥ 10 ms).
    pub fn overflow(&self) -> u64 {
        self.overflow
    }

    /// Exact maximum, ns (0 when empty).
    pub fn max_ns(&self) -> i64 {
        self.max_ns
    }

    /// Exact minimum, ns (0 when empty).
    pub fn min_ns(&self) -> i64 {
        if self.count == 0 { 0 } else { self.min_ns }
    }

    /// Mean, ns (0 when empty).
    pub fn mean_ns(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum_ns as f64 / self.count as f64
        }
    }

    /// The value (ns) below or at which a fraction `q` (0..=1) of the samples lie: the
    /// upper edge of the bin holding rank ⌈q·n⌉, capped by the maximum. 0 when empty.
    pub fn quantile_ns(&self, q: f64) -> i64 {
        if self.count == 0 {
            return 0;
        }
        let q = if q.is_nan() { 1.0 } else { q.clamp(0.0, 1.0) };
        let rank = ((q * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut cum = 0u64;
        for (i, &c) in self.bins.iter().enumerate() {
            cum += c;
            if cum >= rank {
                let upper = (i as i64 + 1) * BIN_NS;
                return upper.min(self.max_ns);
            }
        }
        self.max_ns
    }

    /// Adds all samples of `other`.
    pub fn merge(&mut self, other: &LatencyHistogram) {
        for (a, b) in self.bins.iter_mut().zip(other.bins.iter()) {
            *a += b;
        }
        self.overflow += other.overflow;
        self.count += other.count;
        self.sum_ns += other.sum_ns;
        self.min_ns = self.min_ns.min(other.min_ns);
        self.max_ns = self.max_ns.max(other.max_ns);
    }

    /// Forgets every sample (keeps the allocation).
    pub fn reset(&mut self) {
        self.bins.iter_mut().for_each(|b| *b = 0);
        self.overflow = 0;
        self.count = 0;
        self.sum_ns = 0;
        self.min_ns = i64::MAX;
        self.max_ns = 0;
    }

    /// p50 / p99 / p99.9 / max (and count, min, mean, overflow), in µs.
    pub fn summary(&self) -> LatencySummary {
        let us = |ns: i64| ns as f64 / 1_000.0;
        LatencySummary {
            p50: us(self.quantile_ns(0.50)),
            p99: us(self.quantile_ns(0.99)),
            p999: us(self.quantile_ns(0.999)),
            max: us(self.max_ns),
            min: us(self.min_ns()),
            mean: self.mean_ns() / 1_000.0,
            count: self.count,
            overflow: self.overflow,
        }
    }
}

/// A histogram's summary, µs (`rt-stats.json`'s `wake_latency_us` and `compute_us`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LatencySummary {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub min: f64,
    pub mean: f64,
    pub count: u64,
    /// Samples ≥ 10 ms (beyond the last bin; still in `max`).
    pub overflow: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_is_zero() {
        let h = LatencyHistogram::new();
        let s = h.summary();
        assert_eq!(s.count, 0);
        assert_eq!(s.p50, 0.0);
        assert_eq!(s.max, 0.0);
    }

    #[test]
    fn percentiles_of_a_uniform_ramp() {
        let mut h = LatencyHistogram::new();
        // 1000 samples: 0.5 µs, 1.5 µs, ... 999.5 µs.
        for i in 0..1000 {
            h.record(i * 1000 + 500);
        }
        assert_eq!(h.count(), 1000);
        assert_eq!(h.quantile_ns(0.5), 500_000); // rank 500 is 499.5 µs: bin [499, 500) µs
        assert_eq!(h.quantile_ns(0.99), 990_000);
        assert_eq!(h.quantile_ns(0.999), 999_000);
        assert_eq!(h.quantile_ns(1.0), 999_500); // capped by the exact max
        assert_eq!(h.max_ns(), 999_500);
        assert_eq!(h.min_ns(), 500);
        assert!((h.mean_ns() - 500_000.0).abs() < 1e-6);
    }

    #[test]
    fn overflow_and_exact_max() {
        let mut h = LatencyHistogram::new();
        for _ in 0..999 {
            h.record(10_000);
        }
        h.record(25_000_000); // 25 ms
        h.record(-5); // clamps to 0
        let s = h.summary();
        assert_eq!(s.overflow, 1);
        assert_eq!(s.max, 25_000.0);
        // 10.000 µs lies in the bin [10, 11) µs, read as its upper edge.
        assert_eq!(s.p50, 11.0);
        assert_eq!(s.p999, 11.0);
        assert_eq!(h.quantile_ns(1.0), 25_000_000);
        assert_eq!(s.min, 0.0);
    }

    #[test]
    fn merge_and_reset() {
        let mut a = LatencyHistogram::new();
        let mut b = LatencyHistogram::new();
        a.record(1_000);
        b.record(3_000);
        a.merge(&b);
        assert_eq!(a.count(), 2);
        assert_eq!(a.max_ns(), 3_000);
        a.reset();
        assert_eq!(a.count(), 0);
        assert_eq!(a.summary().max, 0.0);
    }

    #[test]
    fn summary_serializes_with_the_stats_field_names() {
        let mut h = LatencyHistogram::new();
        h.record(42_000);
        let v = serde_json::to_value(h.summary()).expect("json");
        for k in ["p50", "p99", "p999", "max"] {
            assert!(v.get(k).is_some(), "{k} missing in {v}");
        }
    }
}
