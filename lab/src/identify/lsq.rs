//! Linear least squares `A θ ≈ b` with what an identification needs besides θ: the
//! standard errors, the conditioning and the directions the data cannot resolve.
//!
//! The columns are first scaled to unit Euclidean norm (so that units do not decide the
//! conditioning), then `A = QR` (Householder) and the SVD of the small `R` gives the
//! singular values and right singular vectors of the scaled `A`. Directions whose
//! singular value is below `rank_tolerance × σ_max` are dropped (truncated SVD: the
//! solution has no component along them). The covariance is `s² (AᵀA)⁺` with
//! `s² = |r|² / (rows − rank)`, times an optional inflation for correlated residuals.

use nalgebra::{DMatrix, DVector};

/// The solution and its statistics, in the caller's (unscaled) parameter units.
#[derive(Debug, Clone)]
pub struct Fit {
    pub theta: DVector<f64>,
    /// `s² (AᵀA)⁺` (before any inflation the caller applies).
    pub covariance: DMatrix<f64>,
    /// Singular values of the column-scaled `A`, descending.
    pub singular_values: Vec<f64>,
    /// `σ_max / σ_min` of the column-scaled `A` (∞ for a rank-deficient one).
    pub condition_number: f64,
    /// Right singular vectors (columns, scaled-parameter space) of the dropped directions,
    /// with their ratio `σ / σ_max`.
    pub dropped: Vec<(f64, DVector<f64>)>,
    /// Columns that are identically zero (nothing in the data excites them).
    pub zero_columns: Vec<usize>,
    pub residual: DVector<f64>,
    /// `s²`.
    pub sigma2: f64,
    pub rank: usize,
}

/// Solve; `None` if `A` has fewer rows than columns or non-finite entries.
pub fn solve(a: &DMatrix<f64>, b: &DVector<f64>, rank_tolerance: f64) -> Option<Fit> {
    let (rows, cols) = a.shape();
    if rows < cols || cols == 0 || b.len() != rows {
        return None;
    }
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return None;
    }
    let norms: Vec<f64> = (0..cols).map(|j| a.column(j).norm()).collect();
    let zero_columns: Vec<usize> = (0..cols).filter(|&j| norms[j] == 0.0).collect();
    let scale: Vec<f64> = norms
        .iter()
        .map(|&n| if n > 0.0 { 1.0 / n } else { 0.0 })
        .collect();
    let mut scaled = a.clone();
    for (j, s) in scale.iter().enumerate() {
        scaled.column_mut(j).scale_mut(*s);
    }
    let qr = scaled.clone().qr();
    let r = qr.r();
    let mut qtb = b.clone();
    qr.q_tr_mul(&mut qtb);
    let qtb_top = qtb.rows(0, cols).into_owned();
    let svd = r.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // Sort descending (nalgebra's order is not guaranteed).
    let mut order: Vec<usize> = (0..cols).collect();
    order.sort_by(|&i, &j| svd.singular_values[j].total_cmp(&svd.singular_values[i]));
    let singular_values: Vec<f64> = order.iter().map(|&i| svd.singular_values[i]).collect();
    let s_max = singular_values.first().copied().unwrap_or(0.0);
    let s_min = singular_values.last().copied().unwrap_or(0.0);
    let condition_number = if s_min > 0.0 {
        s_max / s_min
    } else {
        f64::INFINITY
    };
    let mut theta_scaled = DVector::zeros(cols);
    let mut cov_scaled = DMatrix::zeros(cols, cols);
    let mut dropped = Vec::new();
    let mut rank = 0;
    for &i in &order {
        let s = svd.singular_values[i];
        let v = v_t.row(i).transpose();
        if s > rank_tolerance * s_max && s > 0.0 {
            rank += 1;
            let coef = u.column(i).dot(&qtb_top) / s;
            theta_scaled += &v * coef;
            cov_scaled += &v * v.transpose() / (s * s);
        } else {
            dropped.push((if s_max > 0.0 { s / s_max } else { 0.0 }, v));
        }
    }
    let theta = DVector::from_fn(cols, |j, _| theta_scaled[j] * scale[j]);
    let residual = b - a * &theta;
    let dof = (rows - rank).max(1) as f64;
    let sigma2 = residual.norm_squared() / dof;
    let covariance = DMatrix::from_fn(cols, cols, |i, j| {
        cov_scaled[(i, j)] * scale[i] * scale[j] * sigma2
    });
    Some(Fit {
        theta,
        covariance,
        singular_values,
        condition_number,
        dropped,
        zero_columns,
        residual,
        sigma2,
        rank,
    })
}

/// Integrated autocorrelation time `1 + 2 Σ ρ_k` of a residual series, summed over the
/// initial run of lags with `ρ_k > 0.05` (at most `max_lag`): how many consecutive rows
/// carry one independent residual. Filtering the data makes neighbouring residuals
/// correlated, so `s² (AᵀA)⁻¹` alone understates the standard errors by about √ of this.
pub fn integrated_autocorrelation(x: &[f64], max_lag: usize) -> f64 {
    let n = x.len();
    if n < 4 {
        return 1.0;
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>();
    if var <= 0.0 {
        return 1.0;
    }
    let mut tau = 1.0;
    for lag in 1..max_lag.min(n - 1) {
        let c: f64 = (lag..n).map(|k| (x[k] - mean) * (x[k - lag] - mean)).sum();
        let rho = c / var;
        if rho <= 0.05 {
            break;
        }
        tau += 2.0 * rho;
    }
    tau
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reproducible pseudo-random sequence (xorshift; no RNG crate needed here).
    fn noise(seed: u64, n: usize) -> Vec<f64> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                // Uniform in [-1, 1): variance 1/3.
                (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_regression_with_honest_standard_errors() {
        let n = 20_000;
        let x1 = noise(1, n);
        let x2 = noise(2, n);
        let e = noise(3, n);
        let sigma = 0.1;
        // Columns of very different size: the scaling must not matter.
        let a = DMatrix::from_fn(n, 3, |k, j| match j {
            0 => 1.0,
            1 => 1e3 * x1[k],
            _ => 1e-3 * x2[k],
        });
        let truth = [0.5, 2e-3, 4e2];
        let b = DVector::from_fn(n, |k, _| {
            truth[0] + truth[1] * 1e3 * x1[k] + truth[2] * 1e-3 * x2[k] + sigma * e[k]
        });
        let fit = solve(&a, &b, 1e-10).expect("solves");
        assert_eq!(fit.rank, 3);
        assert!(fit.dropped.is_empty() && fit.zero_columns.is_empty());
        // Noise variance: sigma² / 3 (uniform).
        let s2 = sigma * sigma / 3.0;
        assert!((fit.sigma2 / s2 - 1.0).abs() < 0.05, "s² {}", fit.sigma2);
        // Standard errors of independent regressors of variance 1/3 (and 1e±6 scale):
        // se_j = sqrt(s² / (n var_j)).
        let expected_se = [
            (s2 / n as f64).sqrt(),
            (s2 / (n as f64 * 1e6 / 3.0)).sqrt(),
            (s2 / (n as f64 * 1e-6 / 3.0)).sqrt(),
        ];
        for j in 0..3 {
            let se = fit.covariance[(j, j)].sqrt();
            assert!(
                (se / expected_se[j] - 1.0).abs() < 0.1,
                "se {j}: {se} vs {}",
                expected_se[j]
            );
            assert!(
                (fit.theta[j] - truth[j]).abs() < 4.0 * se,
                "θ{j} = {} (truth {}, se {se})",
                fit.theta[j],
                truth[j]
            );
        }
        // Scaled columns are nearly orthogonal: condition close to 1 (not 1e6).
        assert!(fit.condition_number < 2.0, "{}", fit.condition_number);
    }

    #[test]
    fn collinear_and_zero_columns_are_reported_not_solved() {
        let n = 500;
        let x = noise(4, n);
        let a = DMatrix::from_fn(n, 4, |k, j| match j {
            0 => x[k],
            1 => 2.0 * x[k], // collinear with column 0
            2 => 1.0,
            _ => 0.0, // never excited
        });
        let b = DVector::from_fn(n, |k, _| 3.0 * x[k] + 1.0);
        let fit = solve(&a, &b, 1e-8).expect("solves");
        assert_eq!(fit.zero_columns, vec![3]);
        assert_eq!(fit.rank, 2);
        assert!(fit.condition_number.is_infinite() || fit.condition_number > 1e8);
        // The dropped directions: one mixing columns 0 and 1, one being column 3.
        let mixes = fit
            .dropped
            .iter()
            .any(|(_, v)| v[0].abs() > 0.4 && v[1].abs() > 0.4);
        assert!(mixes, "{:?}", fit.dropped);
        assert!(fit.dropped.iter().any(|(_, v)| v[3].abs() > 0.99));
        // The resolvable part still fits exactly: x (1 + 2·2)/5 ... the min-norm split.
        assert!(fit.residual.norm() < 1e-9);
        assert!((fit.theta[2] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn autocorrelation_of_white_and_smoothed_noise() {
        let white = noise(5, 20_000);
        let tau_white = integrated_autocorrelation(&white, 200);
        assert!(tau_white < 1.1, "{tau_white}");
        // A moving average of 10 samples has τ = 10 (triangular autocorrelation).
        let smooth: Vec<f64> = (0..white.len() - 10)
            .map(|k| white[k..k + 10].iter().sum::<f64>())
            .collect();
        let tau = integrated_autocorrelation(&smooth, 200);
        assert!((tau - 10.0).abs() < 1.5, "{tau}");
    }

    #[test]
    fn degenerate_inputs_are_refused() {
        let a = DMatrix::from_element(2, 3, 1.0);
        assert!(solve(&a, &DVector::zeros(2), 1e-8).is_none());
        let mut a = DMatrix::from_element(4, 1, 1.0);
        a[(2, 0)] = f64::NAN;
        assert!(solve(&a, &DVector::zeros(4), 1e-8).is_none());
    }
}
