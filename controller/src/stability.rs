//! Discrete-time stability of the linearised joint loop (offline: configuration checks
//! and reports, never on the hot path).
//!
//! One joint is modelled as a rigid inertia `J q̈ = τ`, held by a zero-order hold over
//! each period `Ts`, with `delay_periods` whole periods of actuation delay between the
//! sample `q_k` and the period in which the torque computed from it acts. The law is the
//! RISE feedback (8) with the sign term dropped (a PI-D), exactly as the controller
//! discretises it (controller-spec §3):
//!
//! ```text
//! e1_k = qd_k − q_k
//! d_k  = d_{k−1} + a ((e1_k − e1_{k−1}) / Ts − d_{k−1}),   a = 1 − exp(−2π fc Ts)
//! e2_k = d_k + α1 e1_k
//! I_k  = I_{k−1} + Ts kI e2_k
//! τ_k  = kP e2_k + I_k
//! ```
//!
//! with `kP = ks + 1`, `kI = (ks + 1) α2` for RISE; the joint PD baseline is the same loop
//! with `kP = kd`, `α1 = kp / kd`, `kI = 0`, and computed torque (with an exact model) is
//! `kP = 2ζω J`, `α1 = ω / (2ζ)`, `kI = 0`.
//!
//! The closed loop is the linear recursion `x_{k+1} = A x_k` on
//! `x = [q, q̇, u_1..u_D, q_{k−1}, d_{k−1}, I_{k−1}]` (`u_1` is the torque acting in the
//! current period, `u_D` the newest); its spectral radius decides stability.
//!
//! The coupled, redundantly actuated robot with the same scalar law on all four joints
//! decouples along the eigenvectors of `G = Jm M_X⁻¹ Jmᵀ` (joint acceleration per joint
//! torque): three modes with inertia `1 / g_j` and one null-space mode with `g = 0` that
//! feedback cannot move (the projector's business). [`modal_inertias`] gives those three
//! inertias from the nominal model; the loop is stable when all three modes are.

use nalgebra::{DMatrix, Matrix3, Matrix4, Vector2};

use crate::dynamics;
use crate::kinematics::{Kinematics, KinematicsError, Pose};
use crate::params::{Gains, NominalModel};
use crate::projector::Projection;

/// Default required stability margin, expressed as a decay rate (1/s): the slowest
/// closed-loop mode must decay at least as fast as `exp(−σ t)`. In the z-plane this is
/// `ρ ≤ exp(−σ Ts)`, so the radius threshold follows the rate instead of being a fixed
/// `1 − margin` (a fixed 0.02 would flag every well-damped loop at 10 kHz, where even a
/// 40 rad/s pole sits at z = 0.996).
pub const MIN_DECAY_RATE_PER_S: f64 = 1.0;

/// The linear feedback of one joint: `τ = kP e2 + ∫ kI e2`, `e2 = ė1 + α1 e1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearFeedback {
    pub alpha1: f64,
    pub proportional: f64,
    pub integral: f64,
}

impl LinearFeedback {
    /// RISE (8) with β sgn(e2) dropped: `kP = ks + 1`, `kI = (ks + 1) α2`.
    pub fn rise(gains: &Gains) -> Self {
        Self {
            alpha1: gains.alpha1,
            proportional: gains.ks + 1.0,
            integral: (gains.ks + 1.0) * gains.alpha2,
        }
    }

    /// Joint PD `τ = kp e1 + kd ė1`.
    pub fn pd(gains: &Gains) -> Self {
        Self {
            alpha1: gains.pd_kp / gains.pd_kd,
            proportional: gains.pd_kd,
            integral: 0.0,
        }
    }

    /// Computed torque with an exact model of inertia `inertia_kgm2`:
    /// `τ = J (ω² e1 + 2ζω ė1)`.
    pub fn computed_torque(gains: &Gains, inertia_kgm2: f64) -> Self {
        let omega = 2.0 * std::f64::consts::PI * gains.ct_natural_frequency_hz;
        Self {
            alpha1: omega / (2.0 * gains.ct_damping),
            proportional: 2.0 * gains.ct_damping * omega * inertia_kgm2,
            integral: 0.0,
        }
    }
}

/// The sampled loop around one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLoop {
    /// `J` (kg·m²).
    pub inertia_kgm2: f64,
    pub rate_hz: f64,
    /// Cut-off of the first-order filter on the backward difference of e1.
    pub velocity_filter_hz: f64,
    /// Whole periods between sampling q and the period in which the resulting torque acts.
    pub delay_periods: u32,
    /// Bandwidth of a first-order current loop between the held command and the torque
    /// (Hz; 0 = none, the torque follows the command at once).
    pub current_loop_hz: f64,
}

/// Stability of one closed loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StabilityReport {
    /// Largest |λ| of the closed-loop state matrix.
    pub spectral_radius: f64,
    /// `spectral_radius < exp(−σ_min Ts)` (see [`MIN_DECAY_RATE_PER_S`]); a NaN radius
    /// (eigen-solver failure, non-finite input) is never stable.
    pub stable: bool,
    /// `1 − spectral_radius` (negative when unstable).
    pub margin: f64,
    /// The radius the check required, `exp(−σ_min Ts)`.
    pub required_radius: f64,
    /// Equivalent continuous decay rate of the slowest mode, `−ln(ρ) · f_s` (1/s;
    /// negative: growth).
    pub decay_rate_per_s: f64,
    /// Oscillation frequency of the dominant eigenvalue, `|arg λ| f_s / 2π` (Hz).
    pub dominant_frequency_hz: f64,
    /// Smallest damping ratio `ζ = −Re s / |s|` over the eigenvalues mapped to the
    /// s-plane (`s = ln λ · f_s`; eigenvalues at 0, pure delays, are skipped). Negative
    /// for a growing mode; a stable loop with ζ < 0.1 still rings.
    pub min_damping_ratio: f64,
    /// Frequency (Hz) of that least-damped mode.
    pub least_damped_frequency_hz: f64,
    /// The inertia this report was computed for.
    pub inertia_kgm2: f64,
}

/// The closed-loop state matrix `A` (dimension `5 + delay_periods`).
pub fn closed_loop_matrix(law: &LinearFeedback, plant: &JointLoop) -> DMatrix<f64> {
    let ts = 1.0 / plant.rate_hz;
    let j = plant.inertia_kgm2;
    let a = 1.0 - (-2.0 * std::f64::consts::PI * plant.velocity_filter_hz * ts).exp();
    let nd = plant.delay_periods as usize;
    // A current loop adds one state, the torque produced (τa), after the delay line.
    let lag = plant.current_loop_hz > 0.0;
    let n = 5 + nd + usize::from(lag);
    // State indices.
    let (iq, iv) = (0, 1);
    let iu = |i: usize| 2 + i; // delay line, i = 0 is the torque acting now
    let (iqp, idp, iip) = (2 + nd, 3 + nd, 4 + nd);
    let ia = 5 + nd;

    // Controller outputs as row vectors over the state (reference at zero: e1 = −q).
    let mut d_row = vec![0.0; n];
    d_row[idp] = 1.0 - a;
    d_row[iq] = -a / ts;
    d_row[iqp] = a / ts;
    let mut e2_row = d_row.clone();
    e2_row[iq] -= law.alpha1;
    // Without an integral term the integral state is dropped (held at zero) rather than
    // left as an uncontrollable eigenvalue at 1.
    let mut i_row = vec![0.0; n];
    if law.integral != 0.0 {
        i_row[iip] = 1.0;
        for (k, e) in e2_row.iter().enumerate() {
            i_row[k] += ts * law.integral * e;
        }
    }
    let tau_row: Vec<f64> = (0..n)
        .map(|k| law.proportional * e2_row[k] + i_row[k])
        .collect();

    // The command held during this period: the oldest in the delay line, or τ_k itself.
    let mut u_row = vec![0.0; n];
    if nd == 0 {
        u_row.copy_from_slice(&tau_row);
    } else {
        u_row[iu(0)] = 1.0;
    }

    let mut m = DMatrix::zeros(n, n);
    // The double integrator over one period. Without a current loop the torque is the
    // held command (zero-order hold). With one, τ(s) = u + (τa − u) e^(−ω s) over the
    // period, integrated exactly: Δv = (u Ts + (τa − u) g1) / J and
    // Δq = v Ts + (u Ts²/2 + (τa − u) g2) / J, g1 = (1 − e^(−ωTs))/ω,
    // g2 = Ts/ω − (1 − e^(−ωTs))/ω²; and τa' = u + (τa − u) e^(−ωTs).
    m[(iq, iq)] = 1.0;
    m[(iq, iv)] = ts;
    m[(iv, iv)] = 1.0;
    let (g1, g2, decay) = if lag {
        let w = 2.0 * std::f64::consts::PI * plant.current_loop_hz;
        let x = w * ts;
        // 1 − e^(−x) without cancellation; g2 = Ts²·(x − (1 − e^(−x)))/x², by its series
        // for a slow loop (x < 1e-3), where the difference cancels.
        let one_minus_e = -(-x).exp_m1();
        let g2 = if x < 1e-3 {
            ts * ts * (0.5 - x / 6.0 + x * x / 24.0)
        } else {
            ts * ts * (x - one_minus_e) / (x * x)
        };
        (one_minus_e / w, g2, 1.0 - one_minus_e)
    } else {
        (0.0, 0.0, 0.0)
    };
    for k in 0..n {
        m[(iq, k)] += (ts * ts / 2.0 - g2) / j * u_row[k];
        m[(iv, k)] += (ts - g1) / j * u_row[k];
    }
    if lag {
        m[(iq, ia)] += g2 / j;
        m[(iv, ia)] += g1 / j;
        for k in 0..n {
            m[(ia, k)] = (1.0 - decay) * u_row[k];
        }
        m[(ia, ia)] += decay;
    }
    // Delay line shifts, the newest entry is τ_k.
    for i in 0..nd {
        if i + 1 < nd {
            m[(iu(i), iu(i + 1))] = 1.0;
        } else {
            for k in 0..n {
                m[(iu(i), k)] = tau_row[k];
            }
        }
    }
    m[(iqp, iq)] = 1.0;
    for k in 0..n {
        m[(idp, k)] = d_row[k];
        m[(iip, k)] = i_row[k];
    }
    m
}

/// Diagonal similarity scaling (Parlett–Reinsch) so that the eigen-solver does not meet
/// entries spanning ten orders of magnitude (Ts² / J next to a / Ts).
fn balance(mut m: DMatrix<f64>) -> DMatrix<f64> {
    let n = m.nrows();
    for _ in 0..100 {
        let mut converged = true;
        for i in 0..n {
            let c: f64 = (0..n).filter(|&k| k != i).map(|k| m[(k, i)].abs()).sum();
            let r: f64 = (0..n).filter(|&k| k != i).map(|k| m[(i, k)].abs()).sum();
            if c == 0.0 || r == 0.0 || !c.is_finite() || !r.is_finite() {
                continue;
            }
            let mut f = 1.0;
            let (mut c2, mut r2) = (c, r);
            while c2 < r2 / 2.0 {
                c2 *= 2.0;
                r2 /= 2.0;
                f *= 2.0;
            }
            while c2 > r2 * 2.0 {
                c2 /= 2.0;
                r2 *= 2.0;
                f /= 2.0;
            }
            if (c2 + r2) < 0.95 * (c + r) {
                converged = false;
                for k in 0..n {
                    m[(i, k)] /= f;
                    m[(k, i)] *= f;
                }
            }
        }
        if converged {
            break;
        }
    }
    m
}

/// Eigenvalues `(re, im)` of the closed-loop matrix, or `None` if the solver fails.
pub fn closed_loop_eigenvalues(law: &LinearFeedback, plant: &JointLoop) -> Option<Vec<(f64, f64)>> {
    let m = closed_loop_matrix(law, plant);
    if m.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let schur = nalgebra::Schur::try_new(balance(m), 1e-14, 100_000)?;
    Some(
        schur
            .complex_eigenvalues()
            .iter()
            .map(|z| (z.re, z.im))
            .collect(),
    )
}

/// Stability of one joint loop with the rate-following threshold of
/// [`MIN_DECAY_RATE_PER_S`].
pub fn analyse(law: &LinearFeedback, plant: &JointLoop) -> StabilityReport {
    analyse_with_decay(law, plant, MIN_DECAY_RATE_PER_S)
}

/// Stability of one joint loop; `min_decay_rate_per_s` sets the required radius
/// `exp(−σ_min Ts)`.
pub fn analyse_with_decay(
    law: &LinearFeedback,
    plant: &JointLoop,
    min_decay_rate_per_s: f64,
) -> StabilityReport {
    let required_radius = (-min_decay_rate_per_s / plant.rate_hz).exp();
    let to_hz = plant.rate_hz / (2.0 * std::f64::consts::PI);
    let eig = closed_loop_eigenvalues(law, plant);
    let (radius, freq) = match &eig {
        Some(eig) => eig
            .iter()
            .map(|&(re, im)| (re.hypot(im), im.atan2(re).abs()))
            .fold(
                (0.0_f64, 0.0_f64),
                |best, (r, arg)| {
                    if r > best.0 { (r, arg) } else { best }
                },
            ),
        None => (f64::NAN, f64::NAN),
    };
    let (min_damping_ratio, least_damped_frequency_hz) = match &eig {
        Some(eig) => eig
            .iter()
            .filter(|(re, im)| re.hypot(*im) > 1e-9)
            .map(|&(re, im)| {
                // s / f_s = ln λ = ln |λ| + i arg λ
                let (sr, si) = (re.hypot(im).ln(), im.atan2(re).abs());
                (-sr / sr.hypot(si), si * to_hz)
            })
            .fold((f64::INFINITY, 0.0), |best, (zeta, f)| {
                if zeta < best.0 { (zeta, f) } else { best }
            }),
        None => (f64::NAN, f64::NAN),
    };
    StabilityReport {
        min_damping_ratio,
        least_damped_frequency_hz,
        spectral_radius: radius,
        stable: radius < required_radius,
        margin: 1.0 - radius,
        required_radius,
        decay_rate_per_s: -radius.ln() * plant.rate_hz,
        dominant_frequency_hz: freq * to_hz,
        inertia_kgm2: plant.inertia_kgm2,
    }
}

/// The worst (largest-radius) report over several joint inertias (e.g. the extreme modal
/// inertias over a trajectory), with `min_damping_ratio` and `least_damped_frequency_hz`
/// taken over all of them. `None` for an empty list.
pub fn analyse_worst(
    law_for: impl Fn(f64) -> LinearFeedback,
    inertias_kgm2: &[f64],
    rate_hz: f64,
    velocity_filter_hz: f64,
    delay_periods: u32,
) -> Option<StabilityReport> {
    analyse_worst_with_lag(
        law_for,
        inertias_kgm2,
        rate_hz,
        velocity_filter_hz,
        delay_periods,
        0.0,
    )
}

/// [`analyse_worst`] with a first-order current loop of `current_loop_hz` (0 = none)
/// between the command and the torque.
pub fn analyse_worst_with_lag(
    law_for: impl Fn(f64) -> LinearFeedback,
    inertias_kgm2: &[f64],
    rate_hz: f64,
    velocity_filter_hz: f64,
    delay_periods: u32,
    current_loop_hz: f64,
) -> Option<StabilityReport> {
    let reports: Vec<StabilityReport> = inertias_kgm2
        .iter()
        .map(|&inertia_kgm2| {
            let plant = JointLoop {
                inertia_kgm2,
                rate_hz,
                velocity_filter_hz,
                delay_periods,
                current_loop_hz,
            };
            analyse(&law_for(inertia_kgm2), &plant)
        })
        .collect();
    let least_damped = reports.iter().copied().reduce(|a, b| {
        if b.min_damping_ratio < a.min_damping_ratio {
            b
        } else {
            a
        }
    });
    reports
        .into_iter()
        .reduce(|a, b| {
            // NaN radius counts as the worst.
            if a.spectral_radius.is_nan() || b.spectral_radius <= a.spectral_radius {
                a
            } else {
                b
            }
        })
        .zip(least_damped)
        .map(|(mut worst, damped)| {
            worst.min_damping_ratio = damped.min_damping_ratio;
            worst.least_damped_frequency_hz = damped.least_damped_frequency_hz;
            worst
        })
}

/// The three modal joint inertias (kg·m², ascending) of the nominal model at rest at
/// `pose` with plate parameters `theta = [m_tp, I_tp]`: the inverses of the non-zero
/// eigenvalues of `G = Jm M_X⁻¹ Jmᵀ`, where `M_X` is the operational-space inertia of
/// (3)/(15), coupler correction Γ3 included.
pub fn modal_inertias(
    kin: &Kinematics,
    model: &NominalModel,
    pose: &Pose,
    theta: &Vector2<f64>,
) -> Result<[f64; 3], KinematicsError> {
    let (jm, _, t) = torque_per_acceleration_at_rest(kin, model, pose, theta)?;
    // M_X = Jmᵀ T, column by column.
    let mut m_x = Matrix3::zeros();
    for axis in 0..3 {
        m_x.set_column(axis, &(jm.transpose() * t.column(axis)));
    }
    let m_x = (m_x + m_x.transpose()) / 2.0;
    let m_x_inv = m_x.try_inverse().ok_or(KinematicsError::Singular)?;
    let g: Matrix4<f64> = jm * m_x_inv * jm.transpose();
    let g = (g + g.transpose()) / 2.0;
    let mut eig: Vec<f64> = g.symmetric_eigen().eigenvalues.iter().copied().collect();
    eig.sort_by(|a, b| b.total_cmp(a));
    if eig[2] <= 0.0 {
        return Err(KinematicsError::Singular);
    }
    Ok([1.0 / eig[0], 1.0 / eig[1], 1.0 / eig[2]])
}

/// Diagonal of the nominal joint-space inertia `M_q = (Jmᵀ)⁺ M_X Jm⁺` at rest at `pose`:
/// what one joint feels when the others follow consistently (a simpler, rougher choice
/// than [`modal_inertias`]).
pub fn diagonal_inertias(
    kin: &Kinematics,
    model: &NominalModel,
    pose: &Pose,
    theta: &Vector2<f64>,
) -> Result<[f64; 4], KinematicsError> {
    let (_, projection, t) = torque_per_acceleration_at_rest(kin, model, pose, theta)?;
    // Jm⁺ = (Jmᵀ Jm)⁻¹ Jmᵀ = ((Jmᵀ)⁺)ᵀ.
    let m_q = t * projection.jm_t_pinv.transpose();
    Ok([m_q[(0, 0)], m_q[(1, 1)], m_q[(2, 2)], m_q[(3, 3)]])
}

/// At rest at `pose`: `Jm`, its projection, and `T` with `τ = T Ẍ` (the nominal inverse
/// dynamics, one column per unit operational acceleration).
fn torque_per_acceleration_at_rest(
    kin: &Kinematics,
    model: &NominalModel,
    pose: &Pose,
    theta: &Vector2<f64>,
) -> Result<
    (
        nalgebra::Matrix4x3<f64>,
        Projection,
        nalgebra::Matrix4x3<f64>,
    ),
    KinematicsError,
> {
    let q = kin.inverse(pose)?;
    let legs = kin.legs(pose, &q);
    let jm = kin.inverse_jacobian(&legs);
    let projection = Projection::new(&jm)?;
    let zero = Pose::zeros();
    let zero_q = jm * zero;
    let mut t = nalgebra::Matrix4x3::zeros();
    for axis in 0..3 {
        let mut x_ddot = Pose::zeros();
        x_ddot[axis] = 1.0;
        let tau = dynamics::inverse_dynamics(
            kin,
            model,
            &legs,
            &jm,
            &projection.jm_t_pinv,
            &zero_q,
            &zero,
            &x_ddot,
            theta,
        );
        t.set_column(axis, &tau);
    }
    Ok((jm, projection, t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Geometry;

    fn home_inertias() -> [f64; 3] {
        let kin = Kinematics::new(&Geometry::dual_v_default()).expect("default geometry");
        let model = NominalModel::dual_v_default();
        modal_inertias(
            &kin,
            &model,
            &Pose::zeros(),
            &Vector2::new(model.plate_mass_kg, model.plate_inertia_kgm2),
        )
        .expect("home pose")
    }

    fn radius(gains: &Gains, rate_hz: f64, inertias: &[f64]) -> StabilityReport {
        analyse_worst(|_| LinearFeedback::rise(gains), inertias, rate_hz, 200.0, 1)
            .expect("non-empty")
    }

    /// Time-domain check: iterate the recursion and compare the growth with the radius.
    fn simulated_growth(law: &LinearFeedback, plant: &JointLoop, steps: usize) -> f64 {
        let a = closed_loop_matrix(law, plant);
        let mut x = nalgebra::DVector::from_element(a.nrows(), 1.0);
        // Renormalise every step (the norm would under- or overflow) and measure the
        // asymptotic growth over the second half.
        let mut log_growth = 0.0;
        for step in 0..steps {
            x = &a * x;
            let norm = x.norm();
            x /= norm;
            if step >= steps / 2 {
                log_growth += norm.ln();
            }
        }
        log_growth / (steps - steps / 2) as f64
    }

    #[test]
    fn modal_inertias_are_positive_and_ordered() {
        let j = home_inertias();
        assert!(j[0] > 0.0 && j[0] <= j[1] && j[1] <= j[2], "{j:?}");
        // I_a = 0.038 is a lower bound: the plate only adds inertia.
        assert!(j[0] >= 0.038 * 0.9, "{j:?}");
    }

    #[test]
    fn soft_and_paper_are_stable_at_10_khz() {
        let j = home_inertias();
        for gains in [Gains::soft(), Gains::paper()] {
            let r = radius(&gains, 10_000.0, &j);
            assert!(r.stable, "{gains:?}: {r:?}");
            assert!(r.spectral_radius < 1.0);
        }
    }

    #[test]
    fn paper_gains_oscillate_at_1_khz_with_one_period_of_delay() {
        // The spec's prototype saw the paper's gains oscillate at 1 kHz; the linear
        // analysis agrees for the lightest mode (the others are stable, but ring).
        let j = home_inertias();
        let r = radius(&Gains::paper(), 1_000.0, &j);
        assert!(r.spectral_radius > 1.0 && !r.stable, "{r:?}");
        assert!((50.0..150.0).contains(&r.dominant_frequency_hz), "{r:?}");
        assert!(r.min_damping_ratio < 0.0, "{r:?}");
        // Stable at 2 kHz, as the spec reports.
        assert!(radius(&Gains::paper(), 2_000.0, &j).stable);
        assert!(radius(&Gains::paper(), 5_000.0, &j).stable);
    }

    #[test]
    fn soft_gains_stay_stable_down_to_250_hz() {
        let j = home_inertias();
        for rate in [10_000.0, 2_000.0, 1_000.0, 500.0, 250.0] {
            let r = radius(&Gains::soft(), rate, &j);
            assert!(r.stable, "{rate} Hz: {r:?}");
        }
    }

    #[test]
    fn radius_matches_a_time_domain_run() {
        let j = home_inertias();
        for (gains, rate) in [
            (Gains::paper(), 10_000.0),
            (Gains::paper(), 1_000.0),
            (Gains::soft(), 1_000.0),
            (Gains::paper(), 500.0),
        ] {
            let plant = JointLoop {
                inertia_kgm2: j[0],
                rate_hz: rate,
                velocity_filter_hz: 200.0,
                delay_periods: 1,
                current_loop_hz: 0.0,
            };
            let law = LinearFeedback::rise(&gains);
            let report = analyse(&law, &plant);
            let growth = simulated_growth(&law, &plant, 200_000);
            let predicted = report.spectral_radius.ln();
            assert!(
                (growth - predicted).abs() < 2e-3 + 0.05 * predicted.abs(),
                "rate {rate}: simulated {growth}, predicted {predicted}"
            );
        }
    }

    #[test]
    fn no_delay_and_no_gain_edge_cases() {
        let plant = JointLoop {
            inertia_kgm2: 0.05,
            rate_hz: 1000.0,
            velocity_filter_hz: 200.0,
            delay_periods: 0,
            current_loop_hz: 0.0,
        };
        let zero = LinearFeedback {
            alpha1: 0.0,
            proportional: 0.0,
            integral: 0.0,
        };
        // Open loop: a double integrator, radius 1 (not stable with margin).
        let r = analyse(&zero, &plant);
        assert!((r.spectral_radius - 1.0).abs() < 1e-6, "{r:?}");
        assert!(!r.stable);
        let nan = JointLoop {
            inertia_kgm2: f64::NAN,
            ..plant
        };
        assert!(!analyse(&LinearFeedback::rise(&Gains::soft()), &nan).stable);
    }

    #[test]
    fn a_fast_current_loop_changes_nothing_and_a_1_khz_one_costs_damping() {
        let j = home_inertias();
        let g = Gains::paper();
        let none =
            analyse_worst(|_| LinearFeedback::rise(&g), &j, 10_000.0, 200.0, 1).expect("non-empty");
        let fast =
            analyse_worst_with_lag(|_| LinearFeedback::rise(&g), &j, 10_000.0, 200.0, 1, 1e8)
                .expect("non-empty");
        assert!(
            (fast.spectral_radius - none.spectral_radius).abs() < 1e-6,
            "{fast:?} vs {none:?}"
        );
        assert!(
            (fast.min_damping_ratio - none.min_damping_ratio).abs() < 1e-4,
            "{fast:?} vs {none:?}"
        );
        let slow =
            analyse_worst_with_lag(|_| LinearFeedback::rise(&g), &j, 10_000.0, 200.0, 1, 1000.0)
                .expect("non-empty");
        assert!(
            slow.min_damping_ratio < none.min_damping_ratio - 1e-3,
            "{slow:?} vs {none:?}"
        );
        // A lag is nearly a delay of 1/ω: 1 kHz ≈ 1.6 periods at 10 kHz, so it costs
        // about as much damping as one or two more periods of delay.
        let delayed = |d| {
            analyse_worst(|_| LinearFeedback::rise(&g), &j, 10_000.0, 200.0, d)
                .expect("non-empty")
                .min_damping_ratio
        };
        assert!(
            slow.min_damping_ratio < delayed(2) && slow.min_damping_ratio > delayed(4),
            "{} in ({}, {})",
            slow.min_damping_ratio,
            delayed(4),
            delayed(2)
        );
    }

    #[test]
    fn the_current_loop_state_follows_a_held_command_exactly() {
        // Open loop (no feedback): one period from rest with τa = 0 and the command held
        // in the delay line: Δv = (Ts − g1)/J per unit command, against the closed form.
        let plant = JointLoop {
            inertia_kgm2: 0.5,
            rate_hz: 1000.0,
            velocity_filter_hz: 100.0,
            delay_periods: 1,
            current_loop_hz: 200.0,
        };
        let zero = LinearFeedback {
            alpha1: 0.0,
            proportional: 0.0,
            integral: 0.0,
        };
        let m = closed_loop_matrix(&zero, &plant);
        let (ts, jj) = (1e-3, 0.5);
        let w = 2.0 * std::f64::consts::PI * 200.0;
        let e = (-w * ts).exp();
        // Column of the held command u (delay slot 0) into v, and into τa.
        let dv_du = m[(1, 2)];
        assert!((dv_du - (ts - (1.0 - e) / w) / jj).abs() < 1e-12, "{dv_du}");
        assert!((m[(6, 2)] - (1.0 - e)).abs() < 1e-12);
        assert!((m[(6, 6)] - e).abs() < 1e-12);
        // The torque's impulse over many periods tends to u·t: Δv from u and from τa
        // sum to Ts/J per period once τa has reached u.
        assert!((m[(1, 2)] + m[(1, 6)] - ts / jj).abs() < 1e-12);
    }

    #[test]
    fn pd_and_computed_torque_baselines_are_stable_at_10_khz() {
        let j = home_inertias();
        for gains in [Gains::soft(), Gains::paper()] {
            let pd = analyse_worst(|_| LinearFeedback::pd(&gains), &j, 10_000.0, 200.0, 1)
                .expect("non-empty");
            assert!(pd.stable, "{pd:?}");
            let ct = analyse_worst(
                |inertia| LinearFeedback::computed_torque(&gains, inertia),
                &j,
                10_000.0,
                200.0,
                1,
            )
            .expect("non-empty");
            assert!(ct.stable, "{ct:?}");
        }
    }

    #[test]
    fn very_high_gain_is_unstable() {
        let plant = JointLoop {
            inertia_kgm2: 0.04,
            rate_hz: 1000.0,
            velocity_filter_hz: 200.0,
            delay_periods: 1,
            current_loop_hz: 0.0,
        };
        let law = LinearFeedback {
            alpha1: 40.0,
            proportional: 500.0,
            integral: 500.0 * 124.0,
        };
        let r = analyse(&law, &plant);
        assert!(r.spectral_radius > 1.0 && !r.stable, "{r:?}");
    }
}
