//! The spec's expectations (controller-spec §3) judged on the comparison's means over the
//! seeds, the worst seed stated beside.

use std::collections::BTreeMap;

use dualv_controller::LawKind;

use super::model::{Check, Group, Key, get, improvement_pct, worst_paired};
use dualv_runtime::setup::Scenario;

/// The spec's expectations (§3, issue): judged on the means over the seeds, the worst
/// seed stated beside; measured and stated pass/fail, never forced.
pub(super) fn expectations(ok: &BTreeMap<Key, Group>) -> Vec<Check> {
    let mut checks = Vec::new();
    let gains = "soft";
    for scenario in Scenario::ALL {
        let Some(rise) = get(ok, gains, scenario, LawKind::Rise) else {
            continue;
        };
        for law in [LawKind::RiseAdaptive, LawKind::RiseAdaptiveTorque] {
            let Some(m) = get(ok, gains, scenario, law) else {
                continue;
            };
            push_adaptive_vs_rise(&mut checks, scenario, law, rise, m);
        }
    }
    if let (Some(s1), Some(s2)) = (
        get(ok, gains, Scenario::Nominal, LawKind::RiseAdaptiveTorque),
        get(ok, gains, Scenario::Payload, LawKind::RiseAdaptiveTorque),
    ) {
        push_mass_estimate_checks(&mut checks, s1, s2);
    }
    push_growth_checks(&mut checks, ok);
    checks
}

/// The soft set's adaptive `law` against RISE in `scenario`: ≥ 15 % better on both RMS
/// criteria, and at most 2 % more energy.
fn push_adaptive_vs_rise(
    checks: &mut Vec<Check>,
    scenario: Scenario,
    law: LawKind,
    rise: &Group,
    m: &Group,
) {
    let seeds = rise.runs.len();
    let (rs, ms) = (&rise.summary, &m.summary);
    let exy = improvement_pct(rs.rms_exy_mm.mean, ms.rms_exy_mm.mean);
    let eth = improvement_pct(rs.rms_etheta_deg.mean, ms.rms_etheta_deg.mean);
    let energy = -improvement_pct(rs.energy_nm.mean, ms.energy_nm.mean);
    // The worst seed: the least of the two improvements, paired by seed.
    let worst = worst_paired(rise, m, |b, n| {
        improvement_pct(b.rms_exy_mm, n.rms_exy_mm)
            .min(improvement_pct(b.rms_etheta_deg, n.rms_etheta_deg))
    });
    let worst_energy = worst_paired(rise, m, |b, n| improvement_pct(b.energy_nm, n.energy_nm));
    checks.push(Check {
        what: format!(
            "soft, {}: {} beats RISE by >= 15 % on RMS_exy and RMS_eθ (means over {seeds} seed(s))",
            scenario.name(),
            law.name()
        ),
        measured: format!(
            "{exy:.1} % and {eth:.1} %{}",
            worst
                .filter(|_| seeds > 1)
                .map_or(String::new(), |(k, w)| format!(
                    "; worst seed {k}: {w:.1} % on the weaker criterion"
                ))
        ),
        pass: exy >= 15.0 && eth >= 15.0,
    });
    checks.push(Check {
        what: format!(
            "soft, {}: {} energy E at most 2 % above RISE (means over {seeds} seed(s))",
            scenario.name(),
            law.name()
        ),
        measured: format!(
            "{energy:+.2} %{}",
            worst_energy
                .filter(|_| seeds > 1)
                .map_or(String::new(), |(k, w)| format!(
                    "; worst seed {k}: {:+.2} %",
                    -w
                ))
        ),
        pass: energy <= 2.0,
    });
}

/// The soft set's torque variant's m̂_tp: within 15 % of the truth in scenario 1 (`s1`),
/// and higher with the payload (`s2`) than without.
fn push_mass_estimate_checks(checks: &mut Vec<Check>, s1: &Group, s2: &Group) {
    // Judged on the last cycle's mean (Θ̂ swings within a cycle; the final sample is
    // one phase of that swing), averaged over the seeds.
    let seeds = s1.runs.len();
    let truth = s1.runs[0].metrics.m_tp_true_lumped;
    let m1 = s1.summary.m_tp_hat_last_cycle_mean.mean;
    let err = 100.0 * (m1 - truth) / truth;
    let worst = s1
        .metrics()
        .map(|m| {
            (
                m.seed.index,
                100.0 * (m.m_tp_hat_cycles.last_cycle_mean - truth) / truth,
            )
        })
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
    checks.push(Check {
        what: format!(
            "soft, rise-adaptive-torque: m̂_tp ends within 15 % of the lumped truth in scenario 1 (last-cycle mean, mean over {seeds} seed(s))"
        ),
        measured: format!(
            "{m1:.3} kg vs {truth:.3} kg ({err:+.1} %); final sample {:.3} kg{}",
            s1.summary.m_tp_hat_final.mean,
            worst
                .filter(|_| seeds > 1)
                .map_or(String::new(), |(k, w)| format!("; worst seed {k}: {w:+.1} %"))
        ),
        pass: err.abs() <= 15.0,
    });
    let m2 = s2.summary.m_tp_hat_last_cycle_mean.mean;
    let worst = worst_paired(s1, s2, |a, b| {
        b.m_tp_hat_cycles.last_cycle_mean - a.m_tp_hat_cycles.last_cycle_mean
    });
    checks.push(Check {
        what: format!(
            "soft, rise-adaptive-torque: m̂_tp higher with the payload than without (last-cycle means over {seeds} seed(s))"
        ),
        measured: format!(
            "{m2:.3} kg vs {m1:.3} kg{}",
            worst
                .filter(|_| seeds > 1)
                .map_or(String::new(), |(k, w)| format!("; least difference, seed {k}: {w:+.3} kg"))
        ),
        pass: m2 > m1,
    });
}

/// A failed check for every group whose tracking error grows (last 5 cycles above 1.5×
/// the first 5) or whose state is not finite.
fn push_growth_checks(checks: &mut Vec<Check>, ok: &BTreeMap<Key, Group>) {
    for ((g, s, l), group) in ok {
        let sm = &group.summary;
        let finite = group
            .metrics()
            .all(|m| m.rise_integral_final_nm.is_finite() && m.m_tp_hat_final.is_finite());
        let bounded = finite
            && sm.rms_exy_last_cycles_mm.mean <= 1.5 * sm.rms_exy_first_cycles_mm.mean.max(1e-6);
        if !bounded {
            let worst = group
                .metrics()
                .map(|m| {
                    (
                        m.seed.index,
                        m.rms_exy_last_cycles_mm / m.rms_exy_first_cycles_mm.max(1e-6),
                    )
                })
                .max_by(|a, b| a.1.total_cmp(&b.1));
            checks.push(Check {
                what: format!(
                    "{g}, {}, {}: tracking error does not grow (last 5 cycles vs first 5, means over the seeds)",
                    s.name(),
                    l.name()
                ),
                measured: format!(
                    "{:.4} mm vs {:.4} mm{}",
                    sm.rms_exy_last_cycles_mm.mean,
                    sm.rms_exy_first_cycles_mm.mean,
                    worst.map_or(String::new(), |(k, r)| format!("; worst seed {k}: ×{r:.2}"))
                ),
                pass: false,
            });
        }
    }
}
