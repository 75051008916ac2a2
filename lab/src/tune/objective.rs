//! The tuning objective: a pure function of a candidate's criteria (eqs. 18–20, mean
//! over the seeds, per scenario) and the reference set's, and the penalised values of
//! infeasible candidates.

use serde::{Deserialize, Serialize};

/// The criteria of one scenario, mean over the seeds (peak torque: the largest).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScenarioCriteria {
    pub rms_exy_mm: f64,
    pub rms_etheta_deg: f64,
    pub energy_nm: f64,
    pub peak_abs_torque_nm: f64,
    /// Per-period torque steps at steady tracking (N·m), the largest over the runs.
    #[serde(default)]
    pub torque_step_p99_nm: f64,
    #[serde(default)]
    pub torque_step_rms_nm: f64,
}

impl ScenarioCriteria {
    /// Mean (and max of the peak torque) over runs; `None` for no runs.
    pub fn mean(runs: &[ScenarioCriteria]) -> Option<ScenarioCriteria> {
        if runs.is_empty() {
            return None;
        }
        let n = runs.len() as f64;
        Some(ScenarioCriteria {
            rms_exy_mm: runs.iter().map(|r| r.rms_exy_mm).sum::<f64>() / n,
            rms_etheta_deg: runs.iter().map(|r| r.rms_etheta_deg).sum::<f64>() / n,
            energy_nm: runs.iter().map(|r| r.energy_nm).sum::<f64>() / n,
            peak_abs_torque_nm: runs
                .iter()
                .map(|r| r.peak_abs_torque_nm)
                .fold(0.0, f64::max),
            torque_step_p99_nm: runs
                .iter()
                .map(|r| r.torque_step_p99_nm)
                .fold(0.0, f64::max),
            torque_step_rms_nm: runs
                .iter()
                .map(|r| r.torque_step_rms_nm)
                .fold(0.0, f64::max),
        })
    }

    /// The worst of several ensemble members, criterion by criterion (the largest of
    /// each); `None` for none.
    pub fn worst(members: &[ScenarioCriteria]) -> Option<ScenarioCriteria> {
        let first = *members.first()?;
        Some(members[1..].iter().fold(first, |w, m| ScenarioCriteria {
            rms_exy_mm: w.rms_exy_mm.max(m.rms_exy_mm),
            rms_etheta_deg: w.rms_etheta_deg.max(m.rms_etheta_deg),
            energy_nm: w.energy_nm.max(m.energy_nm),
            peak_abs_torque_nm: w.peak_abs_torque_nm.max(m.peak_abs_torque_nm),
            torque_step_p99_nm: w.torque_step_p99_nm.max(m.torque_step_p99_nm),
            torque_step_rms_nm: w.torque_step_rms_nm.max(m.torque_step_rms_nm),
        }))
    }
}

/// Nominal, payload.
pub type Criteria = [ScenarioCriteria; 2];

/// How the normalised criteria are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Combine {
    /// The largest weighted ratio over both criteria and both scenarios.
    Worst,
    /// The weighted mean of the four ratios.
    Mean,
}

/// The objective's settings (`tune`'s flags).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Weights {
    pub exy: f64,
    pub etheta: f64,
    pub combine: Combine,
    /// E may exceed the reference's by this much (%) without a penalty.
    pub energy_tolerance_pct: f64,
    /// Added to the objective per % of E above the tolerance, per scenario.
    pub energy_penalty_per_pct: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Weights {
            exy: 1.0,
            etheta: 1.0,
            combine: Combine::Worst,
            energy_tolerance_pct: 2.0,
            energy_penalty_per_pct: 0.1,
        }
    }
}

impl Weights {
    pub fn check(&self) -> Result<(), String> {
        for (flag, v) in [
            ("--weight-exy", self.exy),
            ("--weight-etheta", self.etheta),
            ("--energy-tolerance-pct", self.energy_tolerance_pct),
            ("--energy-penalty", self.energy_penalty_per_pct),
        ] {
            if !(v.is_finite() && (0.0..=1e6).contains(&v)) {
                return Err(format!("{flag} = {v} is out of range: allowed 0 to 1e6"));
            }
        }
        if self.exy + self.etheta <= 0.0 {
            return Err("--weight-exy and --weight-etheta cannot both be 0".into());
        }
        Ok(())
    }
}

/// E above the reference's, in % (positive: more).
pub fn energy_excess_pct(candidate: f64, reference: f64) -> f64 {
    100.0 * (candidate / reference - 1.0)
}

/// The objective of a feasible candidate (lower is better; the reference scores 1 with
/// `Combine::Worst` and equal weights): each RMS divided by the reference's in the same
/// scenario, weighted, combined; plus the energy penalty.
pub fn objective(candidate: &Criteria, reference: &Criteria, w: &Weights) -> f64 {
    let mut ratios = Vec::with_capacity(4);
    let mut penalty = 0.0;
    for (c, r) in candidate.iter().zip(reference) {
        ratios.push(w.exy * c.rms_exy_mm / r.rms_exy_mm);
        ratios.push(w.etheta * c.rms_etheta_deg / r.rms_etheta_deg);
        let over = energy_excess_pct(c.energy_nm, r.energy_nm) - w.energy_tolerance_pct;
        if over > 0.0 {
            penalty += w.energy_penalty_per_pct * over;
        }
    }
    let combined = match w.combine {
        Combine::Worst => ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        Combine::Mean => ratios.iter().sum::<f64>() / (2.0 * (w.exy + w.etheta)),
    };
    let value = combined + penalty;
    // A non-finite criterion never looks good (and the log's JSON has no infinity).
    if ratios.iter().any(|r| !r.is_finite()) || !value.is_finite() {
        INFEASIBLE + 4000.0
    } else {
        value
    }
}

/// Every infeasible candidate scores at least this, above any feasible one that is not
/// absurd (the reference scores 1), so that CMA-ES ranks it last but can still order
/// infeasible candidates by how far they are from feasibility.
pub const INFEASIBLE: f64 = 1e3;

/// Why a candidate is infeasible.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Infeasible {
    /// The linear screen's least damping is below the required value at some rate
    /// (negative: a growing mode). Not simulated.
    Damping {
        rate_hz: f64,
        least_damping: f64,
        required: f64,
    },
    /// The clamp was reached (peak |τ| at the limit).
    Torque { peak_nm: f64, limit_nm: f64 },
    /// The per-period torque steps at steady tracking exceed a bound (chatter).
    Chatter {
        p99_nm: f64,
        rms_nm: f64,
        max_p99_nm: f64,
        max_rms_nm: f64,
    },
    /// A run faulted or was refused.
    Fault { message: String },
}

impl Infeasible {
    /// The penalised value: damping-infeasible candidates are ordered by their damping
    /// deficit, saturating ones by how far they hit the clamp; a fault is worst.
    pub fn value(&self) -> f64 {
        match self {
            Infeasible::Damping {
                least_damping,
                required,
                ..
            } => INFEASIBLE + 100.0 * (required - least_damping).clamp(0.0, 10.0),
            Infeasible::Torque { .. } => INFEASIBLE + 2000.0,
            // Ordered by how far the worse of the two steps is over its bound.
            Infeasible::Chatter {
                p99_nm,
                rms_nm,
                max_p99_nm,
                max_rms_nm,
            } => {
                let over = (p99_nm / max_p99_nm).max(rms_nm / max_rms_nm);
                INFEASIBLE + 100.0 * (over - 1.0).clamp(0.0, 10.0)
            }
            Infeasible::Fault { .. } => INFEASIBLE + 3000.0,
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Infeasible::Damping {
                rate_hz,
                least_damping,
                required,
            } if least_damping < required => {
                format!("least damping {least_damping:.3} < {required} at {rate_hz} Hz")
            }
            Infeasible::Damping {
                rate_hz,
                least_damping,
                ..
            } => format!(
                "linear loop unstable or too slow at {rate_hz} Hz (least damping {least_damping:.3})"
            ),
            Infeasible::Torque { peak_nm, limit_nm } => {
                format!("peak |τ| {peak_nm:.2} N·m reaches the limit {limit_nm} N·m")
            }
            Infeasible::Chatter {
                p99_nm,
                rms_nm,
                max_p99_nm,
                max_rms_nm,
            } => format!(
                "torque steps p99 {p99_nm:.3} N·m (at most {max_p99_nm}), RMS {rms_nm:.4} N·m (at most {max_rms_nm})"
            ),
            Infeasible::Fault { message } => format!("run failed: {message}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sc(exy: f64, eth: f64, e: f64) -> ScenarioCriteria {
        ScenarioCriteria {
            rms_exy_mm: exy,
            rms_etheta_deg: eth,
            energy_nm: e,
            peak_abs_torque_nm: 1.0,
            torque_step_p99_nm: 0.0,
            torque_step_rms_nm: 0.0,
        }
    }

    #[test]
    fn the_reference_scores_one_and_the_worst_ratio_counts() {
        let r = [sc(0.1, 0.02, 100.0), sc(0.2, 0.03, 120.0)];
        let w = Weights::default();
        assert!((objective(&r, &r, &w) - 1.0).abs() < 1e-12);
        // Halving everything but the payload θ error (0.9×): the worst is 0.9.
        let c = [sc(0.05, 0.01, 100.0), sc(0.1, 0.027, 120.0)];
        assert!((objective(&c, &r, &w) - 0.9).abs() < 1e-12);
        // Mean of the four ratios instead.
        let mean = Weights {
            combine: Combine::Mean,
            ..w
        };
        assert!((objective(&c, &r, &mean) - (0.5 + 0.5 + 0.5 + 0.9) / 4.0).abs() < 1e-12);
        // Weights scale the ratios: θ ignored, the worst x–y ratio is 0.5.
        let xy_only = Weights { etheta: 0.0, ..w };
        assert!((objective(&c, &r, &xy_only) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn energy_above_the_tolerance_is_penalised_per_percent() {
        let r = [sc(0.1, 0.02, 100.0), sc(0.2, 0.03, 100.0)];
        let w = Weights::default();
        let within = [sc(0.05, 0.01, 102.0), sc(0.1, 0.015, 101.0)];
        assert!((objective(&within, &r, &w) - 0.5).abs() < 1e-12);
        // +5 % in one scenario: 3 % over the tolerance, 0.1 per %.
        let over = [sc(0.05, 0.01, 105.0), sc(0.1, 0.015, 100.0)];
        assert!((objective(&over, &r, &w) - (0.5 + 0.3)).abs() < 1e-9);
        assert!((energy_excess_pct(105.0, 100.0) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn infeasible_candidates_rank_after_feasible_ones_and_by_deficit() {
        let a = Infeasible::Damping {
            rate_hz: 500.0,
            least_damping: 0.2,
            required: 0.25,
        };
        let b = Infeasible::Damping {
            rate_hz: 500.0,
            least_damping: -0.1,
            required: 0.25,
        };
        assert!(a.value() > 100.0 && a.value() < b.value());
        let t = Infeasible::Torque {
            peak_nm: 127.0,
            limit_nm: 127.0,
        };
        let f = Infeasible::Fault {
            message: "x".into(),
        };
        assert!(b.value() < t.value() && t.value() < f.value());
        assert!(
            a.describe().contains("0.200 < 0.25 at 500 Hz"),
            "{}",
            a.describe()
        );
        // A NaN criterion never looks good.
        let r = [sc(0.1, 0.02, 100.0), sc(0.2, 0.03, 100.0)];
        let nan = [sc(f64::NAN, 0.01, 100.0), sc(0.1, 0.015, 100.0)];
        assert!(objective(&nan, &r, &Weights::default()) > INFEASIBLE);
    }

    #[test]
    fn means_over_seeds() {
        let m = ScenarioCriteria::mean(&[sc(1.0, 2.0, 3.0), sc(3.0, 4.0, 5.0)]).expect("two");
        assert_eq!(
            (m.rms_exy_mm, m.rms_etheta_deg, m.energy_nm),
            (2.0, 3.0, 4.0)
        );
        assert!(ScenarioCriteria::mean(&[]).is_none());
        let w = ScenarioCriteria::worst(&[sc(1.0, 4.0, 3.0), sc(3.0, 2.0, 5.0)]).expect("two");
        assert_eq!(
            (w.rms_exy_mm, w.rms_etheta_deg, w.energy_nm),
            (3.0, 4.0, 5.0)
        );
        assert!(ScenarioCriteria::worst(&[]).is_none());
        let chatter = |p99| Infeasible::Chatter {
            p99_nm: p99,
            rms_nm: 0.01,
            max_p99_nm: 0.1,
            max_rms_nm: 0.025,
        };
        assert!(chatter(0.12).value() < chatter(0.5).value());
        assert!(
            chatter(0.5)
                .describe()
                .contains("p99 0.500 N·m (at most 0.1)")
        );
        let bad = Weights {
            exy: -1.0,
            ..Weights::default()
        };
        assert!(bad.check().expect_err("refused").contains("--weight-exy"));
    }
}
