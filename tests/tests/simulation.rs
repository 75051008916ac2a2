//! What the offline runs must show (issue 3 §5), on the simulated plant with the shipped
//! configuration. These are the spec's claims as tests: they can fail if the maths, the
//! plant or the criteria change.

use dualv_config::Config;
use dualv_controller::LawKind;
use dualvd::offline::{SimulationOptions, SimulationResult, run_simulation};
use dualvd::setup::Scenario;

fn run(law: LawKind, scenario: Scenario, gains: &str, duration_s: f64) -> SimulationResult {
    let cfg = Config::embedded_default();
    let opts = SimulationOptions {
        law,
        scenario,
        gains: gains.into(),
        duration_s,
        telemetry_every: 100,
        out_dir: None,
        keep_records: false,
        progress: false,
    };
    run_simulation(&cfg, &opts).expect("simulation runs")
}

fn improvement(base: f64, new: f64) -> f64 {
    100.0 * (base - new) / base
}

/// Whole trajectory (7 cycles, 44.8 s): the comparison the paper makes.
const FULL_S: f64 = 44.8;

#[test]
fn soft_gains_adaptive_laws_beat_rise_by_15_percent_at_equal_energy_in_both_scenarios() {
    for scenario in Scenario::ALL {
        let rise = run(LawKind::Rise, scenario, "soft", FULL_S).metrics;
        for law in [LawKind::RiseAdaptive, LawKind::RiseAdaptiveTorque] {
            let m = run(law, scenario, "soft", FULL_S).metrics;
            let exy = improvement(rise.rms_exy_mm, m.rms_exy_mm);
            let eth = improvement(rise.rms_etheta_deg, m.rms_etheta_deg);
            let energy = -improvement(rise.energy_nm, m.energy_nm);
            eprintln!("{scenario:?} {law:?}: exy {exy:.1} %, eθ {eth:.1} %, E {energy:+.2} %");
            assert!(exy >= 15.0, "{scenario:?} {law:?}: RMS_exy improvement {exy:.1} %");
            assert!(eth >= 15.0, "{scenario:?} {law:?}: RMS_eθ improvement {eth:.1} %");
            assert!(energy <= 2.0, "{scenario:?} {law:?}: energy {energy:+.2} % above RISE");
        }
    }
}

#[test]
fn rise_torque_variant_identifies_the_plate_mass_and_sees_the_payload() {
    let s1 = run(LawKind::RiseAdaptiveTorque, Scenario::Nominal, "soft", FULL_S).metrics;
    let s2 = run(LawKind::RiseAdaptiveTorque, Scenario::Payload, "soft", FULL_S).metrics;
    let err = (s1.m_tp_hat_final - s1.m_tp_true_lumped) / s1.m_tp_true_lumped;
    eprintln!("m̂ {:.3} (truth {:.3}), with payload {:.3}; Î {:.5} (truth {:.5})", s1.m_tp_hat_final, s1.m_tp_true_lumped, s2.m_tp_hat_final, s1.i_tp_hat_final, s1.i_tp_true_lumped);
    assert!(err.abs() <= 0.15, "m̂_tp {:.3} kg vs truth {:.3} kg", s1.m_tp_hat_final, s1.m_tp_true_lumped);
    assert!(s2.m_tp_hat_final > s1.m_tp_hat_final, "payload raises m̂: {} vs {}", s2.m_tp_hat_final, s1.m_tp_hat_final);
    assert!(s2.m_tp_true_lumped > s1.m_tp_true_lumped);
}

#[test]
fn ten_minutes_keep_every_integrator_bounded_and_the_error_from_growing() {
    for law in [LawKind::RiseAdaptiveTorque, LawKind::RiseAdaptive] {
        let m = run(law, Scenario::Payload, "soft", 600.0).metrics;
        eprintln!(
            "{law:?}: first cycle {:.4} mm, last cycle {:.4} mm, |I| {:.3} N·m, θ̂ ({:.3}, {:.5})",
            m.rms_exy_first_cycle_mm, m.rms_exy_last_cycle_mm, m.rise_integral_final_nm, m.m_tp_hat_final, m.i_tp_hat_final
        );
        assert!(m.rms_exy_last_cycle_mm <= 1.1 * m.rms_exy_first_cycle_mm, "{law:?}: error grew");
        assert!(m.rise_integral_final_nm < 10.0, "{law:?}: RISE integral {}", m.rise_integral_final_nm);
        assert!(m.m_tp_hat_final.abs() < 10.0 && m.i_tp_hat_final.abs() < 0.1, "{law:?}: estimates bounded");
        assert!(m.peak_abs_torque_nm < 10.0);
    }
}

#[test]
fn runs_are_reproducible_bit_for_bit_with_the_same_seed() {
    let a = run(LawKind::RiseAdaptive, Scenario::Nominal, "paper", 1.0).metrics;
    let b = run(LawKind::RiseAdaptive, Scenario::Nominal, "paper", 1.0).metrics;
    assert_eq!(a.rms_exy_mm.to_bits(), b.rms_exy_mm.to_bits());
    assert_eq!(a.energy_nm.to_bits(), b.energy_nm.to_bits());
    assert_eq!(a.m_tp_hat_final.to_bits(), b.m_tp_hat_final.to_bits());
}

#[test]
fn baselines_run_and_track() {
    for law in [LawKind::Pd, LawKind::ComputedTorque] {
        let m = run(law, Scenario::Nominal, "soft", 6.4).metrics;
        assert!(m.rms_exy_mm.is_finite() && m.rms_exy_mm < 5.0, "{law:?}: {}", m.rms_exy_mm);
    }
}
