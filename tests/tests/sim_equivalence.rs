//! Simulation results judged over seeds, not to the last bit (issue 20), on a short case:
//! the rule `scripts/sim-equivalence.py compare` applies to the full benchmark
//! (`scripts/bench-sim.sh`), here 8 seeds × 4 s of the payload scenario for PD and the
//! RISE-torque variant against `tests/data/sim-equivalence-539ff3f.json`.
//!
//! That file holds every seed's criteria as the code before the speed work (commit
//! 539ff3f) computed them, made with its release binary by
//! `scripts/sim-equivalence.py run DUALVD --laws pd,rise-adaptive-torque --scenarios
//! payload --duration 4 --seeds 8 --commit 539ff3f --out tests/data/sim-equivalence-539ff3f.json`
//! (each case one `dualvd simulate --seeds 8`, embedded configuration, soft gains).
//!
//! The rule: for the RISE laws each criterion's mean over the seeds within 2 combined
//! standard errors of the reference's (|z| ≤ 2, se = sd/√n); for PD (no sign term, so a
//! last-bit change in the plant stays a last-bit change) and for criteria that do not vary
//! over the seeds, the means within 1e-6 relative.

use dualv_config::Config;
use dualv_controller::LawKind;
use dualv_lab::simulate::Metrics;
use dualv_lab::{SimulationOptions, run_seeds};
use dualv_runtime::setup::Scenario;
use dualv_runtime::telemetry::Taps;

const REFERENCE: &str = include_str!("../data/sim-equivalence-539ff3f.json");
const Z_LIMIT: f64 = 2.0;
const RELATIVE_TOLERANCE: f64 = 1e-6;

/// The criteria of the reference file, by name, from one seed's metrics.
fn criteria(m: &Metrics) -> Vec<(&'static str, Option<f64>)> {
    vec![
        ("rms_exy_mm", Some(m.rms_exy_mm)),
        ("rms_etheta_deg", Some(m.rms_etheta_deg)),
        ("energy_nm", Some(m.energy_nm)),
        ("mean_abs_torque_nm", Some(m.mean_abs_torque_nm)),
        ("peak_abs_torque_nm", Some(m.peak_abs_torque_nm)),
        ("rms_exy_first_cycles_mm", Some(m.rms_exy_first_cycles_mm)),
        ("rms_exy_last_cycles_mm", Some(m.rms_exy_last_cycles_mm)),
        ("rise_integral_final_nm", Some(m.rise_integral_final_nm)),
        ("m_tp_hat_final", Some(m.m_tp_hat_final)),
        ("i_tp_hat_final", Some(m.i_tp_hat_final)),
        (
            "m_tp_hat_last_cycle_mean",
            Some(m.m_tp_hat_cycles.last_cycle_mean),
        ),
        (
            "i_tp_hat_last_cycle_mean",
            Some(m.i_tp_hat_cycles.last_cycle_mean),
        ),
        (
            "m_tp_hat_last_cycle_swing",
            Some(m.m_tp_hat_cycles.last_cycle_swing),
        ),
        (
            "i_tp_hat_last_cycle_swing",
            Some(m.i_tp_hat_cycles.last_cycle_swing),
        ),
        (
            "m_tp_hat_drift_per_cycle",
            m.m_tp_hat_cycles.drift_per_cycle,
        ),
        (
            "i_tp_hat_drift_per_cycle",
            m.i_tp_hat_cycles.drift_per_cycle,
        ),
    ]
}

/// Mean and standard error (sample sd / √n).
fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// What the rule says about one criterion: `Ok(description)` or `Err(description)`.
fn judge(deterministic: bool, current: &[f64], reference: &[f64]) -> Result<String, String> {
    let (mean, se) = mean_se(current);
    let (mean_ref, se_ref) = mean_se(reference);
    let combined = se.hypot(se_ref);
    let text = format!("{mean:.6e} ± {se:.1e} against {mean_ref:.6e} ± {se_ref:.1e}");
    if deterministic || combined == 0.0 {
        let scale = mean.abs().max(mean_ref.abs());
        let rel = if mean == mean_ref {
            0.0
        } else {
            (mean - mean_ref).abs() / scale
        };
        let text = format!("{text}: relative {rel:.1e} (≤ {RELATIVE_TOLERANCE:e})");
        if rel <= RELATIVE_TOLERANCE {
            Ok(text)
        } else {
            Err(text)
        }
    } else {
        let z = (mean - mean_ref) / combined;
        let text = format!("{text}: z {z:+.2} (|z| ≤ {Z_LIMIT})");
        if z.abs() <= Z_LIMIT {
            Ok(text)
        } else {
            Err(text)
        }
    }
}

/// Run `law` on the payload scenario like the reference and judge every criterion;
/// returns the failures (and prints every line).
fn check(law: LawKind, reference: &serde_json::Value) -> Vec<String> {
    let key = format!("{}/payload", law.name());
    let per_seed = reference["runs"][&key]["per_seed"]
        .as_array()
        .unwrap_or_else(|| panic!("the reference file has {key}"));
    let seeds = reference["seeds"].as_u64().expect("seeds") as u32;
    let duration_s = reference["duration_s"].as_f64().expect("duration_s");
    assert_eq!(per_seed.len(), seeds as usize);
    assert!(seeds >= 8, "the rule needs at least 8 seeds");
    let cfg = Config::embedded_default();
    let opts = SimulationOptions {
        law,
        scenario: Scenario::Payload,
        gains: "soft".into(),
        duration_s,
        telemetry_every: 10,
        out_dir: None,
        keep_records: false,
        mcap: false,
        progress: false,
    };
    let runs = run_seeds(&cfg, &opts, seeds, 2, &mut Taps::new(), false).expect("runs");
    let current: Vec<_> = runs.runs.iter().map(|r| criteria(&r.metrics)).collect();
    let deterministic = matches!(law, LawKind::Pd | LawKind::ComputedTorque);
    let mut failures = Vec::new();
    for (c, (name, _)) in current[0].iter().enumerate() {
        let mine: Vec<Option<f64>> = current.iter().map(|seed| seed[c].1).collect();
        let theirs: Vec<Option<f64>> = per_seed.iter().map(|s| s[*name].as_f64()).collect();
        if mine.iter().chain(&theirs).all(Option::is_none) {
            continue; // a drift over fewer than two cycles: absent in both
        }
        let (Some(mine), Some(theirs)) = (
            mine.into_iter().collect::<Option<Vec<f64>>>(),
            theirs.into_iter().collect::<Option<Vec<f64>>>(),
        ) else {
            failures.push(format!("{key} {name}: present in one run only"));
            continue;
        };
        // Not judged, shown: how far single seeds moved (0 while the code is the reference's).
        let per_seed_rel = mine
            .iter()
            .zip(&theirs)
            .map(|(a, b)| {
                if a == b {
                    0.0
                } else {
                    (a - b).abs() / a.abs().max(b.abs())
                }
            })
            .fold(0.0, f64::max);
        eprintln!("     {key} {name}: largest per-seed relative difference {per_seed_rel:.1e}");
        match judge(deterministic, &mine, &theirs) {
            Ok(line) => eprintln!("ok   {key} {name}: {line}"),
            Err(line) => {
                eprintln!("FAIL {key} {name}: {line}");
                failures.push(format!("{key} {name}: {line}"));
            }
        }
    }
    failures
}

#[test]
fn short_runs_over_eight_seeds_are_equivalent_to_the_reference_results() {
    let reference: serde_json::Value = serde_json::from_str(REFERENCE).expect("reference JSON");
    assert_eq!(reference["gains"], "soft");
    let mut failures = check(LawKind::Pd, &reference);
    failures.extend(check(LawKind::RiseAdaptiveTorque, &reference));
    assert!(
        failures.is_empty(),
        "not equivalent to the reference results (tests/data/sim-equivalence-539ff3f.json):\n  {}",
        failures.join("\n  ")
    );
}

#[test]
fn the_rule_tells_a_shifted_mean_from_seed_noise() {
    let reference = [1.0, 1.2, 0.9, 1.1, 1.05, 0.95, 1.15, 0.85];
    // The same values drawn in another order: equivalent.
    let mut shuffled = reference;
    shuffled.reverse();
    assert!(judge(false, &shuffled, &reference).is_ok());
    // Shifted by about one standard deviation of a seed: z = 2.45.
    let shifted = reference.map(|v| v + 0.15);
    assert!(judge(false, &shifted, &reference).is_err());
    // Without the sign term, 1e-6 relative decides; noise-free criteria as well.
    let tiny = reference.map(|v| v * (1.0 + 5e-7));
    assert!(judge(true, &tiny, &reference).is_ok());
    let small = reference.map(|v| v * (1.0 + 3e-6));
    assert!(judge(true, &small, &reference).is_err());
    assert!(judge(false, &[2.0; 8], &[2.0; 8]).is_ok());
    assert!(judge(false, &[2.0 + 1e-5; 8], &[2.0; 8]).is_err());
}
