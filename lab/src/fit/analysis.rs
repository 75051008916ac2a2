//! What the targets say about each fitted parameter, around the fit:
//!
//! - **slices**: the objective along each parameter's whole range, the others held at
//!   the fit; the set where it stays within 1 of the best (one tolerance unit, squared)
//!   is the *conditional* interval — never wider than the true one;
//! - **sensitivities** S = ∂r/∂u (central differences in the unit cube) and the
//!   linearised covariance C = (SᵀS + I)⁻¹: the bounds act as a prior of one σ = the
//!   whole range, so a parameter the targets do not see keeps σ ≈ its range instead of
//!   vanishing from a pseudo-inverse; its *marginal* interval is u* ± σ mapped back;
//! - **identifiability**: the eigen-directions of SᵀS with little information, and the
//!   pairs whose estimates are correlated by more than 0.8 (the targets trade one for
//!   the other).

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use super::model::{Evaluation, Problem};
use super::space::Scale;
use super::targets::Role;
use crate::tune::search::parallel_map;

/// Objective rise that bounds an interval (one tolerance unit on one target).
pub const DELTA_OBJECTIVE: f64 = 1.0;
/// Marginal σ (unit cube) below which a parameter counts as determined by the targets.
pub const DETERMINED_SIGMA: f64 = 0.25;
/// |correlation| above which two parameters count as not separated.
pub const CORRELATED: f64 = 0.8;
/// Eigenvalues of SᵀS below this carry less than a tenth of a tolerance unit per range.
const WEAK_EIGENVALUE: f64 = 0.01;

/// One parameter's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamResult {
    pub key: String,
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
    pub scale: Scale,
    /// Conditional interval: the slice's values with objective ≤ best + 1.
    pub slice_interval: (f64, f64),
    /// Marginal (linearised, range as prior) interval: u* ± σ.
    pub marginal_interval: (f64, f64),
    pub sigma_unit: f64,
    pub determined: bool,
    /// Within 2 % of a bound: the fit wanted to go further.
    pub at_bound: bool,
    /// (position in the range 0..1, value, objective) along the slice.
    pub slice: Vec<(f64, f64, f64)>,
}

/// The information directions and the correlated pairs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identifiability {
    /// Fitted targets and parameters.
    pub targets: usize,
    pub parameters: usize,
    /// Eigenvalues of SᵀS above the weak threshold.
    pub informative_directions: usize,
    /// Each weak direction: its eigenvalue and the parameters that make it up (|weight| ≥ 0.3).
    pub weak_directions: Vec<(f64, Vec<(String, f64)>)>,
    pub correlated_pairs: Vec<(String, String, f64)>,
    /// S: rows = fitted targets, columns = parameters.
    pub sensitivity: Vec<Vec<f64>>,
}

/// Everything [`analyse`] measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Analysis {
    pub params: Vec<ParamResult>,
    pub identifiability: Identifiability,
    pub simulated_s: f64,
    pub evaluations: usize,
}

/// Analyse the fit at `best` (values in the space's order, `best_eval` its evaluation).
pub fn analyse(
    problem: &Problem<'_>,
    best: &[f64],
    best_eval: &Evaluation,
    jobs: usize,
    slice_points: usize,
) -> Analysis {
    let space = problem.space;
    let u_best: Vec<f64> = space
        .iter()
        .zip(best)
        .map(|(s, v)| s.to_unit(*v).clamp(0.0, 1.0))
        .collect();
    let at = |j: usize, u: f64| -> Vec<f64> {
        let mut v = best.to_vec();
        v[j] = space[j].from_unit(u);
        v
    };
    // Every point the analysis needs, evaluated together on `jobs` threads.
    let mut points: Vec<(usize, f64)> = Vec::new();
    for j in 0..space.len() {
        for k in 0..slice_points {
            points.push((j, k as f64 / (slice_points.max(2) - 1) as f64));
        }
    }
    // Central differences in the unit cube, one-sided at a bound. A whole-number key
    // steps by one whole value (a smaller step would round back onto the fit), and the
    // difference is divided by the unit distance of the values actually simulated.
    let steps: Vec<(f64, f64)> = space
        .iter()
        .zip(&u_best)
        .zip(best)
        .map(|((s, &u), &v)| match s.scale {
            Scale::Integer => (
                s.to_unit((v - 1.0).max(s.lo)),
                s.to_unit((v + 1.0).min(s.hi)),
            ),
            _ => ((u - 0.05).max(0.0), (u + 0.05).min(1.0)),
        })
        .collect();
    for (j, &(a, b)) in steps.iter().enumerate() {
        points.push((j, a));
        points.push((j, b));
    }
    let evals = parallel_map(&points, jobs, |_, &(j, u)| {
        problem.evaluate(&at(j, u), &[Role::Fit])
    });
    let simulated_s = evals.iter().map(|e| e.simulated_s).sum();
    let best_obj = best_eval.objective;
    let r_best = problem.fit_residuals(best_eval);
    let n_slice = space.len() * slice_points;
    let mut sensitivity = vec![vec![0.0; space.len()]; r_best.len()];
    for (j, &(a, b)) in steps.iter().enumerate() {
        let (ea, eb) = (&evals[n_slice + 2 * j], &evals[n_slice + 2 * j + 1]);
        let (ra, rb) = (problem.fit_residuals(ea), problem.fit_residuals(eb));
        for i in 0..r_best.len() {
            let d = (rb[i] - ra[i]) / (b - a).max(1e-9);
            sensitivity[i][j] = if d.is_finite() && ea.fault.is_none() && eb.fault.is_none() {
                d
            } else {
                0.0
            };
        }
    }
    let (sigma, corr, identifiability) = information(&sensitivity, space.len());
    let params = space
        .iter()
        .enumerate()
        .map(|(j, s)| {
            let slice: Vec<(f64, f64, f64)> = (0..slice_points)
                .map(|k| {
                    let (_, u) = points[j * slice_points + k];
                    (u, s.from_unit(u), evals[j * slice_points + k].objective)
                })
                .collect();
            let inside: Vec<f64> = slice
                .iter()
                .filter(|p| p.2 <= best_obj + DELTA_OBJECTIVE)
                .map(|p| p.1)
                .chain([best[j]])
                .collect();
            let lo_in = inside.iter().copied().fold(f64::INFINITY, f64::min);
            let hi_in = inside.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let u = u_best[j];
            ParamResult {
                key: s.key.clone(),
                value: best[j],
                lo: s.lo,
                hi: s.hi,
                scale: s.scale,
                slice_interval: (lo_in, hi_in),
                marginal_interval: (s.from_unit(u - sigma[j]), s.from_unit(u + sigma[j])),
                sigma_unit: sigma[j],
                determined: sigma[j] < DETERMINED_SIGMA,
                at_bound: !(0.02..=0.98).contains(&u),
                slice,
            }
        })
        .collect();
    let mut identifiability = identifiability;
    for (a, b, r) in corr {
        identifiability
            .correlated_pairs
            .push((space[a].key.clone(), space[b].key.clone(), r));
    }
    for (_, members) in &mut identifiability.weak_directions {
        for (name, _) in members.iter_mut() {
            if let Ok(j) = name.parse::<usize>() {
                *name = space[j].key.clone();
            }
        }
    }
    identifiability.sensitivity = sensitivity;
    Analysis {
        params,
        identifiability,
        simulated_s,
        evaluations: points.len(),
    }
}

/// σ per parameter, the correlated pairs (indices) and the eigen-directions of SᵀS
/// (members named by index, renamed by the caller).
fn information(
    sensitivity: &[Vec<f64>],
    n: usize,
) -> (Vec<f64>, Vec<(usize, usize, f64)>, Identifiability) {
    let rows = sensitivity.len();
    let s = DMatrix::from_fn(rows, n, |i, j| sensitivity[i][j]);
    let f = s.transpose() * &s;
    let c = (&f + DMatrix::identity(n, n))
        .try_inverse()
        .unwrap_or_else(|| DMatrix::identity(n, n));
    let sigma: Vec<f64> = (0..n).map(|j| c[(j, j)].max(0.0).sqrt()).collect();
    let mut corr = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let r = c[(a, b)] / (sigma[a] * sigma[b]).max(1e-300);
            if r.abs() > CORRELATED {
                corr.push((a, b, r));
            }
        }
    }
    let eig = f.symmetric_eigen();
    let mut weak = Vec::new();
    let mut informative = 0;
    for k in 0..n {
        let lambda = eig.eigenvalues[k];
        if lambda > WEAK_EIGENVALUE {
            informative += 1;
            continue;
        }
        let v: DVector<f64> = eig.eigenvectors.column(k).into();
        let members: Vec<(String, f64)> = (0..n)
            .filter(|&j| v[j].abs() >= 0.3)
            .map(|j| (j.to_string(), v[j]))
            .collect();
        weak.push((lambda.max(0.0), members));
    }
    (
        sigma,
        corr,
        Identifiability {
            targets: rows,
            parameters: n,
            informative_directions: informative,
            weak_directions: weak,
            correlated_pairs: Vec::new(),
            sensitivity: Vec::new(),
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unseen_parameter_keeps_its_whole_range_and_a_seen_one_is_narrowed() {
        // Two targets see parameter 0 strongly; nothing sees parameter 1.
        let s = vec![vec![20.0, 0.0], vec![10.0, 0.0]];
        let (sigma, corr, id) = information(&s, 2);
        assert!(sigma[0] < 0.06, "seen: {}", sigma[0]);
        assert!((sigma[1] - 1.0).abs() < 1e-12, "unseen: {}", sigma[1]);
        assert!(corr.is_empty());
        assert_eq!(id.informative_directions, 1);
        assert_eq!(id.weak_directions.len(), 1);
        assert_eq!(id.weak_directions[0].1[0].0, "1");
    }

    #[test]
    fn two_parameters_seen_only_through_their_sum_are_reported_as_not_separated() {
        // One target sees u0 + u1: the difference is free.
        let s = vec![vec![10.0, 10.0]];
        let (sigma, corr, id) = information(&s, 2);
        assert_eq!(corr.len(), 1);
        assert!(corr[0].2 < -CORRELATED, "{corr:?}");
        assert!(sigma[0] > 0.5 && sigma[1] > 0.5, "{sigma:?}");
        assert_eq!(id.informative_directions, 1);
    }
}
