use std::path::PathBuf;

use dualv_config::Config;
use dualv_controller::LawKind;
use dualv_runtime::setup::Scenario;

use super::model::Problem;
use super::report::{ReportContext, write_all};
use super::space::{Convention, ErrorUnit, ParamSpec, TorqueUnit};
use super::targets::{Goal, Metric, Role, Target, Targets, parse};
use super::*;
use crate::simulate::{SeedVariant, SimulationOptions, run_simulation_variant};

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dualv-fit-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

const MINIMAL: &str = r#"
[source]
name = "test"
gains = "paper"
[[target]]
name = "a"
law = "rise"
scenario = "nominal"
metric = "rms_exy_mm"
value = 0.25
role = "fit"
"#;

#[test]
fn bad_targets_are_refused_naming_the_file_the_target_and_what_is_allowed() {
    assert!(parse(MINIMAL, "t.toml").is_ok());
    for (from, to, expected) in [
        (
            "role = \"fit\"",
            "role = \"maybe\"",
            "t.toml: target[0] (\"a\"): role = \"maybe\": allowed fit, held-out, check",
        ),
        (
            "role = \"fit\"",
            "role = \"check\"",
            "t.toml: no target has role = \"fit\"",
        ),
        (
            "metric = \"rms_exy_mm\"",
            "metric = \"rms\"",
            "metric = \"rms\": allowed rms_exy_mm, rms_etheta_deg",
        ),
        (
            "metric = \"rms_exy_mm\"",
            "metric = \"energy_nm\"",
            "an energy target must state summed_at_hz",
        ),
        (
            "law = \"rise\"",
            "law = \"pid\"",
            "law = \"pid\" is not a law",
        ),
        (
            "scenario = \"nominal\"",
            "scenario = \"heavy\"",
            "scenario = \"heavy\": allowed nominal, payload",
        ),
        (
            "value = 0.25",
            "value = -0.25",
            "value = -0.25 must be a positive number",
        ),
        (
            "value = 0.25",
            "value = 0.25\nat_most = 1.0",
            "give exactly one of value",
        ),
        (
            "value = 0.25",
            "value = 0.25\ntolerance = 0.0",
            "tolerance = 0 is out of range: allowed 0.001 to 10",
        ),
        (
            "gains = \"paper\"",
            "",
            "no gains (set gains here or source.gains)",
        ),
        (
            "value = 0.25",
            "value = 0.25\nunknown = 1",
            "unknown field `unknown`",
        ),
    ] {
        let text = MINIMAL.replacen(from, to, 1);
        let e = parse(&text, "t.toml").expect_err(expected);
        assert!(e.contains(expected), "{e}\nexpected: {expected}");
        assert!(e.starts_with("t.toml"), "{e}");
    }
    let bad_param = format!(
        "{MINIMAL}\n[[parameter]]\nkey = \"plant.nope\"\nlo = 0.1\nhi = 1.0\nscale = \"log\"\n"
    );
    let e = parse(&bad_param, "t.toml").expect_err("unknown key");
    assert!(
        e.contains("parameter[0] (key \"plant.nope\"): not a fittable key"),
        "{e}"
    );
    let param = "\n[[parameter]]\nkey = \"plant.coulomb_friction_nm\"\nlo = 0.1\nhi = 1.0\nscale = \"log\"\n";
    let twice = format!("{MINIMAL}{param}{param}");
    let e = parse(&twice, "t.toml").expect_err("twice");
    assert!(
        e.contains("parameter[1]: key \"plant.coulomb_friction_nm\" is searched twice"),
        "{e}"
    );
    let both = format!("{MINIMAL}\n[fixed]\n\"plant.coulomb_friction_nm\" = 0.5\n{param}");
    let e = parse(&both, "t.toml").expect_err("both");
    assert!(e.contains("is both in [fixed] and a [[parameter]]"), "{e}");
    let unknown_fixed = format!("{MINIMAL}\n[fixed]\n\"plant.nope\" = 0.5\n");
    let e = parse(&unknown_fixed, "t.toml").expect_err("unknown fixed");
    assert!(
        e.contains("fixed.\"plant.nope\": not a key fit-plant can set"),
        "{e}"
    );
    let log_zero = format!(
        "{MINIMAL}\n[[parameter]]\nkey = \"plant.coulomb_friction_nm\"\nlo = 0.0\nhi = 1.0\nscale = \"log\"\n"
    );
    let e = parse(&log_zero, "t.toml").expect_err("log from 0");
    assert!(e.contains("a log scale needs lo > 0"), "{e}");
}

#[test]
fn the_shipped_paper_targets_hold_the_rise_columns_to_fit_and_the_adaptive_ones_held_out() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/targets/iros2014.toml");
    let t = targets::load_file(&path).expect("iros2014.toml parses");
    let cfg = Config::embedded_default();
    for target in &t.targets {
        assert!(cfg.gains.contains_key(&target.gains), "{}", target.name);
        match target.law {
            LawKind::Rise => assert_ne!(target.role, Role::HeldOut, "{}", target.name),
            _ => assert_eq!(target.role, Role::HeldOut, "{}", target.name),
        }
    }
    let value = |law, scenario, metric| {
        t.targets
            .iter()
            .find(|x| x.law == law && x.scenario == scenario && x.metric == metric)
            .map(|x| x.goal.reference())
    };
    // The paper's numbers (controller-spec §5), read once more against the file.
    assert_eq!(
        value(LawKind::Rise, Scenario::Nominal, Metric::RmsExyMm),
        Some(0.2515)
    );
    assert_eq!(
        value(LawKind::Rise, Scenario::Payload, Metric::RmsEthetaDeg),
        Some(0.1247)
    );
    assert_eq!(
        value(
            LawKind::RiseAdaptive,
            Scenario::Nominal,
            Metric::RmsEthetaDeg
        ),
        Some(0.0287)
    );
    assert_eq!(
        value(LawKind::RiseAdaptive, Scenario::Payload, Metric::RmsExyMm),
        Some(0.1965)
    );
    assert_eq!(t.duration_s, Some(40.0));
}

#[test]
fn a_convention_maps_the_gains_exactly_and_si_changes_nothing() {
    let cfg = Config::embedded_default();
    let paper = &cfg.gains["paper"];
    assert_eq!(&Convention::SI.apply(paper, 127.0), paper);
    let c = Convention {
        error: ErrorUnit::Deg,
        torque: TorqueUnit::Permille,
    };
    let g = c.apply(paper, 127.0);
    let u = 180.0 / std::f64::consts::PI * 0.127;
    assert!(((g.ks + 1.0) - (paper.ks + 1.0) * u).abs() < 1e-9);
    assert!((g.beta - paper.beta * 0.127).abs() < 1e-12);
    assert_eq!(g.alpha1, paper.alpha1);
    assert_eq!(g.alpha2, paper.alpha2);
    assert!((g.adapt_gain[0] - paper.adapt_gain[0] * 180.0 / std::f64::consts::PI).abs() < 1e-9);
    assert_eq!(g.adapt_gain_torque, paper.adapt_gain_torque);
}

#[test]
fn a_goal_residual_is_one_at_the_tolerance_and_zero_inside_a_bound() {
    let eq = Goal::Equal {
        value: 2.0,
        tolerance: 0.15,
    };
    assert!((eq.residual(2.3) - 1.0).abs() < 1e-12);
    assert!(eq.met(2.29) && !eq.met(2.31) && !eq.met(1.7));
    let within = Goal::Within { lo: 3.0, hi: 5.0 };
    assert_eq!(within.residual(4.0), 0.0);
    assert!(within.residual(5.5) > 0.0 && within.residual(2.0) < 0.0);
    assert!(Goal::AtMost { value: 1.0 }.met(0.5));
    assert!(eq.residual(f64::NAN) >= 30.0);
}

/// One simulated run of the embedded default's plant with `coulomb` N·m of friction.
fn measured(
    cfg: &Config,
    scenario: Scenario,
    coulomb: f64,
    duration_s: f64,
) -> crate::simulate::Metrics {
    let mut c = cfg.clone();
    c.plant.coulomb_friction_nm = coulomb;
    let opts = SimulationOptions {
        law: LawKind::Rise,
        scenario,
        gains: "soft".into(),
        duration_s,
        telemetry_every: u32::MAX,
        out_dir: None,
        keep_records: false,
        mcap: false,
        progress: false,
    };
    run_simulation_variant(&c, &opts, &SeedVariant::of(&c, 0))
        .expect("runs")
        .metrics
}

#[test]
fn a_known_friction_is_recovered_from_its_own_simulated_measurements_and_predicts_a_held_out_cell()
{
    let cfg = Config::embedded_default();
    let duration_s = 0.8;
    let truth = 0.8;
    let nominal = measured(&cfg, Scenario::Nominal, truth, duration_s);
    let payload = measured(&cfg, Scenario::Payload, truth, duration_s);
    let target = |name: &str, scenario, metric: Metric, value: f64, role| Target {
        name: name.into(),
        law: LawKind::Rise,
        scenario,
        gains: "soft".into(),
        metric,
        goal: Goal::Equal {
            value,
            tolerance: 0.05,
        },
        role,
        summed_at_hz: None,
        source: "simulated truth".into(),
    };
    let targets = Targets {
        origin: "test".into(),
        description: "a plant with 0.8 N·m of Coulomb friction".into(),
        duration_s: Some(duration_s),
        targets: vec![
            target(
                "mean |τ|",
                Scenario::Nominal,
                Metric::MeanAbsTorqueNm,
                nominal.mean_abs_torque_nm,
                Role::Fit,
            ),
            target(
                "RMS exy",
                Scenario::Nominal,
                Metric::RmsExyMm,
                nominal.rms_exy_mm,
                Role::Fit,
            ),
            target(
                "payload mean |τ|",
                Scenario::Payload,
                Metric::MeanAbsTorqueNm,
                payload.mean_abs_torque_nm,
                Role::HeldOut,
            ),
        ],
        fixed: Vec::new(),
        parameters: vec![
            ParamSpec::new("plant.coulomb_friction_nm", 0.05, 1.5, "log", "test").expect("valid"),
        ],
    };
    let problem = Problem {
        base: &cfg,
        original: &cfg,
        targets: &targets,
        space: &targets.parameters,
        convention: Convention::SI,
        seeds: 1,
        duration_s,
    };
    let dir = temp("recover");
    let opts = FitOptions {
        evaluations: 80,
        jobs: 2,
        seeds: 1,
        search_seed: 3,
        sigma: 0.3,
        duration_s,
        convention: Convention::SI,
        slice_points: 3,
        out_dir: dir.clone(),
        progress: false,
    };
    let outcome = run_fit(&problem, &opts).expect("fits");
    let fitted = outcome.best_values[0];
    assert!(
        (fitted / truth - 1.0).abs() < 0.05,
        "fitted {fitted}, truth {truth}"
    );
    // The held-out cell was never in the objective, and is predicted.
    let held = outcome.best_eval.predictions[2].expect("predicted");
    assert!(
        (held.mean / payload.mean_abs_torque_nm - 1.0).abs() < 0.05,
        "{held:?}"
    );
    // The friction is seen: a narrow interval around the fit.
    let p = &outcome.analysis.params[0];
    assert!(p.determined, "{p:?}");
    assert!(p.marginal_interval.0 < fitted && fitted < p.marginal_interval.1);
    let ctx = ReportContext {
        problem: &problem,
        opts: &opts,
        outcome: &outcome,
        config_text: dualv_config::EMBEDDED_TOML,
        config_origin: dualv_config::EMBEDDED_ORIGIN,
    };
    // Converged: no slice point beats the fit.
    assert!(super::report::better_on_a_slice(&outcome).is_none());
    let written = write_all(&ctx).expect("writes");
    assert!(written.twin_refused.is_none(), "{:?}", written.twin_refused);
    let twin = Config::load(&written.twin).expect("twin.toml loads");
    assert!((twin.plant.coulomb_friction_nm - fitted).abs() < 1e-9 * fitted);
    let report = std::fs::read_to_string(&written.report).expect("report");
    assert!(report.contains("SIMULATED"), "{report}");
    assert!(
        report.contains("| payload mean |τ| | held-out |"),
        "{report}"
    );
    for f in [
        "plant.toml",
        "fit.json",
        "residuals.png",
        "slices.png",
        LOG_FILE,
    ] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let log = std::fs::read_to_string(dir.join(LOG_FILE)).expect("log");
    assert_eq!(log.lines().count(), 80);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_shipped_twin_is_the_default_configuration_with_only_the_fitted_keys_changed() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config");
    let twin = Config::load(&dir.join("dual-v-twin.toml")).expect("dual-v-twin.toml loads");
    let mut expected = Config::embedded_default();
    // What fit-plant writes: the [plant] effects and inertias, and the encoder check.
    expected.plant = twin.plant.clone();
    expected.limits.encoder_consistency_mm = twin.limits.encoder_consistency_mm;
    assert_eq!(twin.gains, expected.gains);
    assert_eq!(twin.control, expected.control);
    assert_eq!(twin.limits, expected.limits);
    assert_eq!(twin.trajectory, expected.trajectory);
    assert_eq!(twin.geometry, expected.geometry);
    assert_eq!(twin.model, expected.model);
    // And it is not the rigid plant.
    assert!(twin.plant.joint_clearance_mrad > 0.0 && twin.plant.joint_stiffness_nm_per_rad > 0.0);
}

#[test]
fn experiment_folders_become_targets_and_only_completed_runs_at_the_configured_rate_count() {
    let root = temp("experiments");
    let write = |name: &str, outcome: &str, rate: f64| {
        let d = root.join(name);
        std::fs::create_dir_all(&d).expect("dir");
        let m = serde_json::json!({
            "law": "rise", "scenario": "payload", "gains": "soft", "outcome": outcome,
            "rate_hz": rate, "duration_s": 12.8, "rms_exy_mm": 0.3, "rms_etheta_deg": 0.05,
            "mean_abs_torque_nm": 0.9, "peak_abs_torque_nm": 4.0, "energy_nm": 1.0e5,
        });
        std::fs::write(d.join("metrics.json"), m.to_string()).expect("write");
        d
    };
    let ok = write("exp-1", "completed", 10_000.0);
    let t = targets::from_experiments(std::slice::from_ref(&ok), 10_000.0, 0.1).expect("reads");
    assert_eq!(t.duration_s, Some(12.8));
    let fit: Vec<Metric> = t
        .targets
        .iter()
        .filter(|x| x.role == Role::Fit)
        .map(|x| x.metric)
        .collect();
    assert_eq!(
        fit,
        [
            Metric::RmsExyMm,
            Metric::RmsEthetaDeg,
            Metric::MeanAbsTorqueNm
        ]
    );
    let energy = t
        .targets
        .iter()
        .find(|x| x.metric == Metric::EnergyNm)
        .expect("E");
    assert_eq!(
        (energy.role, energy.summed_at_hz),
        (Role::Check, Some(10_000.0))
    );
    assert!(
        t.targets
            .iter()
            .all(|x| x.scenario == Scenario::Payload && x.gains == "soft")
    );
    assert_eq!(
        t.targets[0].goal,
        Goal::Equal {
            value: 0.3,
            tolerance: 0.1
        }
    );

    let stopped = write("exp-2", "stopped", 10_000.0);
    let e = targets::from_experiments(&[ok.clone(), stopped], 10_000.0, 0.1).expect_err("stopped");
    assert!(
        e.contains("exp-2/metrics.json: outcome = \"stopped\": only a completed experiment"),
        "{e}"
    );
    let lost = write("exp-3", "recording-failed", 10_000.0);
    assert!(targets::from_experiments(&[lost], 10_000.0, 0.1).is_err());
    let slow = write("exp-4", "completed", 500.0);
    let e = targets::from_experiments(&[slow], 10_000.0, 0.1).expect_err("rate");
    assert!(
        e.contains("recorded at 500 Hz, but the configuration runs at 10000 Hz"),
        "{e}"
    );
    let e = targets::from_experiments(&[root.join("missing")], 10_000.0, 0.1).expect_err("missing");
    assert!(e.contains("missing/metrics.json: cannot read"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_twin_fitted_in_another_convention_carries_the_gains_as_the_fit_read_them() {
    let cfg = Config::embedded_default();
    let duration_s = 0.2;
    let m = measured(&cfg, Scenario::Nominal, 0.2, duration_s);
    let targets = Targets {
        origin: "test".into(),
        description: "convention".into(),
        duration_s: Some(duration_s),
        targets: vec![Target {
            name: "mean |τ|".into(),
            law: LawKind::Rise,
            scenario: Scenario::Nominal,
            gains: "soft".into(),
            metric: Metric::MeanAbsTorqueNm,
            goal: Goal::Equal {
                value: m.mean_abs_torque_nm,
                tolerance: 0.1,
            },
            role: Role::Fit,
            summed_at_hz: None,
            source: "simulated".into(),
        }],
        fixed: Vec::new(),
        parameters: vec![
            ParamSpec::new("plant.coulomb_friction_nm", 0.05, 1.5, "log", "test").expect("valid"),
        ],
    };
    let convention = Convention {
        error: ErrorUnit::Rad,
        torque: TorqueUnit::Percent,
    };
    let problem = Problem {
        base: &cfg,
        original: &cfg,
        targets: &targets,
        space: &targets.parameters,
        convention,
        seeds: 1,
        duration_s,
    };
    let dir = temp("convention");
    let opts = FitOptions {
        evaluations: 4,
        jobs: 2,
        seeds: 1,
        search_seed: 1,
        sigma: 0.3,
        duration_s,
        convention,
        slice_points: 2,
        out_dir: dir.clone(),
        progress: false,
    };
    let outcome = run_fit(&problem, &opts).expect("fits");
    let ctx = ReportContext {
        problem: &problem,
        opts: &opts,
        outcome: &outcome,
        config_text: dualv_config::EMBEDDED_TOML,
        config_origin: dualv_config::EMBEDDED_ORIGIN,
    };
    let written = write_all(&ctx).expect("writes");
    assert!(written.twin_refused.is_none(), "{:?}", written.twin_refused);
    let twin = Config::load(&written.twin).expect("loads");
    let read = &twin.gains["fit-convention-soft"];
    let expected = convention.apply(&cfg.gains["soft"], cfg.limits.torque_nm);
    assert!(
        (read.ks - expected.ks).abs() < 1e-9 * expected.ks.abs().max(1.0),
        "{} vs {}",
        read.ks,
        expected.ks
    );
    assert!((read.beta - expected.beta).abs() < 1e-12);
    assert_eq!(twin.gains["soft"], cfg.gains["soft"]);
    let report = std::fs::read_to_string(&written.report).expect("report");
    assert!(report.contains("--gains fit-convention-NAME"), "{report}");
    let _ = std::fs::remove_dir_all(&dir);
}
