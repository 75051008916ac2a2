use super::*;
use crate::{SimulationOptions, run_simulation};
use dualv_controller::LawKind;
use dualv_runtime::setup::Scenario;

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dualv-identify-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A simulation written to a temporary folder, as `dualvd simulate --out` does.
fn simulate(cfg: &Config, scenario: Scenario, duration_s: f64, every: u32, name: &str) -> PathBuf {
    let dir = temp(name);
    let opts = SimulationOptions {
        law: LawKind::RiseAdaptiveTorque,
        scenario,
        gains: "soft".into(),
        duration_s,
        telemetry_every: every,
        out_dir: Some(dir.clone()),
        keep_records: false,
        mcap: false,
        progress: false,
    };
    run_simulation(cfg, &opts).expect("simulates");
    dir
}

fn value(r: &Identification, name: &str) -> f64 {
    let e = r.estimate(name).expect("estimated");
    e.value
        .unwrap_or_else(|| panic!("{name} not identified: {:?}", e.reason))
}

fn within(name: &str, got: f64, truth: f64, tol: f64) {
    let rel = (got / truth - 1.0).abs();
    assert!(
        rel <= tol,
        "{name}: {got} vs truth {truth} ({:.1} %, limit {:.0} %)",
        100.0 * rel,
        100.0 * tol
    );
}

/// The plant's truth in the regression's terms: lumped plate (PlantParams::lumped_plate),
/// crank inertia plus the coupler half at the crank tip, friction per joint.
fn check_truth(cfg: &Config, scenario: Scenario, r: &Identification) {
    let plant = dualv_runtime::setup::plant_params(cfg, scenario);
    let (m, i) = plant.lumped_plate(cfg.geometry.plate_joint_spacing_m);
    within("m_tp", value(r, "m_tp_kg"), m, 0.05);
    within("I_tp", value(r, "i_tp_kgm2"), i, 0.05);
    let i_a = plant.crank_inertia_kgm2
        + plant.coupler_mass_kg / 2.0 * cfg.geometry.crank_length_m.powi(2);
    within("I_a", value(r, "crank_inertia_kgm2"), i_a, 0.10);
    for j in 1..=4 {
        within(
            "Coulomb",
            value(r, &format!("coulomb_friction_nm[{j}]")),
            plant.coulomb_friction_nm,
            0.10,
        );
        within(
            "viscous",
            value(r, &format!("viscous_friction_nms_per_rad[{j}]")),
            plant.viscous_friction_nms_per_rad,
            0.10,
        );
    }
}

#[test]
fn recovers_the_nominal_plant_from_a_simulated_run_and_writes_the_files() {
    let cfg = Config::embedded_default();
    let run = simulate(&cfg, Scenario::Nominal, 44.8, 10, "nominal");
    let out = temp("nominal-out");
    let opts = IdentifyOptions {
        runs: vec![run.clone()],
        out: out.clone(),
        settings: Settings::from_config(&cfg),
    };
    let (r, written) = run_identify(&cfg, &opts).expect("identifies");
    eprintln!("{}", output::to_markdown(&cfg, &r));
    check_truth(&cfg, Scenario::Nominal, &r);
    assert!(r.condition_number.is_finite() && r.condition_number > 1.0);
    assert_eq!(written.len(), 4);
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("identify.json")).expect("json"))
            .expect("parses");
    for key in [
        "m_tp_kg",
        "m_tp_kg_std_error",
        "i_tp_kgm2",
        "i_tp_kgm2_std_error",
        "condition_number",
    ] {
        assert!(json[key].is_number(), "{key}: {}", json[key]);
    }
    assert_eq!(json["runs"][0]["path"], run.display().to_string());
    // The [model] snippet parses as TOML with the section's keys.
    let toml_text = std::fs::read_to_string(out.join("model.toml")).expect("toml");
    let snippet: toml::Table = toml_text.parse().expect("valid TOML");
    let model = snippet["model"].as_table().expect("[model]");
    for key in [
        "crank_inertia_kgm2",
        "coupler_mass_kg",
        "coupler_inertia_kgm2",
        "plate_mass_kg",
        "plate_inertia_kgm2",
    ] {
        assert!(model[key].is_float(), "{key}");
    }
    // And it is a valid [model] for the laws: put into the shipped file in place of its
    // [model], the configuration loads, with the plant's friction and cogging.
    let mut merged: toml::Table = dualv_config::EMBEDDED_TOML.parse().expect("shipped");
    merged.insert("model".into(), snippet["model"].clone());
    let text = toml::to_string(&merged).expect("serialises");
    let with_identified = Config::parse(&text, "identified").expect("the snippet validates");
    let losses = with_identified.nominal_model().joint_losses;
    let plant = dualv_runtime::setup::plant_params(&cfg, Scenario::Nominal);
    for (joint, row) in losses.per_joint.iter().enumerate() {
        within("model Coulomb", row[0], plant.coulomb_friction_nm, 0.10);
        within(
            "model viscous",
            row[1],
            plant.viscous_friction_nms_per_rad,
            0.10,
        );
        within("model cogging a", row[2], plant.cogging_amplitude_nm, 0.10);
        assert!(
            row[3].abs() < 0.1 * plant.cogging_amplitude_nm,
            "joint {joint}: cogging b = {} (truth 0)",
            row[3]
        );
    }
    assert_eq!(
        losses.cogging_periods_per_rev,
        plant.cogging_periods_per_rev
    );
    // Fed back to the laws (the question): with the identified plate and crank
    // inertia as the start and the model, Î's last-cycle mean settles within 10 % of the
    // truth only when the identified friction and cogging are in the model too; without
    // them those torques project onto Y2 and pull Î away.
    let theta0 = [value(&r, "m_tp_kg"), value(&r, "i_tp_kgm2")];
    let start_identified = |c: &Config| -> Config {
        let mut c = c.clone();
        c.gains.get_mut("soft").expect("soft").theta_hat_initial = theta0;
        c
    };
    let mut plate_only = with_identified.clone();
    plate_only.model.coulomb_friction_nm = [0.0; 4];
    plate_only.model.viscous_friction_nms_per_rad = [0.0; 4];
    plate_only.model.cogging_sin_nm = [0.0; 4];
    plate_only.model.cogging_cos_nm = [0.0; 4];
    let i_truth = cfg.plant_lumped_model(false).plate_inertia_kgm2;
    let settle = |c: &Config| -> f64 {
        let opts = SimulationOptions {
            law: LawKind::RiseAdaptiveTorque,
            scenario: Scenario::Nominal,
            gains: "soft".into(),
            duration_s: 19.2,
            telemetry_every: 10,
            out_dir: None,
            keep_records: false,
            mcap: false,
            progress: false,
        };
        let m = run_simulation(c, &opts).expect("simulates").metrics;
        m.i_tp_hat_cycles.last_cycle_mean
    };
    let with_losses = settle(&start_identified(&with_identified));
    let without = settle(&start_identified(&plate_only));
    eprintln!("Θ̂ from {theta0:?}: last-cycle Î {with_losses} with the losses, {without} without");
    within("Î with the identified losses", with_losses, i_truth, 0.10);
    assert!(
        (without / i_truth - 1.0).abs() > 0.10,
        "without the losses Î {without} was expected off by > 10 % of {i_truth}"
    );
    let png = std::fs::read(out.join("residual.png")).expect("png");
    assert_eq!(&png[1..4], b"PNG");
    let _ = std::fs::remove_dir_all(&run);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn recovers_the_payload_from_a_run_logged_every_sample() {
    let cfg = Config::embedded_default();
    let run = simulate(&cfg, Scenario::Payload, 25.6, 1, "payload");
    let kin = dualv_runtime::setup::kinematics(&cfg).expect("kinematics");
    let data = read_run(&run).expect("reads");
    assert!(
        (data.period_s - 1e-4).abs() < 1e-9,
        "period from the data: {}",
        data.period_s
    );
    let r = identify(&kin, &Settings::from_config(&cfg), &[data]).expect("identifies");
    eprintln!("{}", output::to_markdown(&cfg, &r));
    check_truth(&cfg, Scenario::Payload, &r);
    let _ = std::fs::remove_dir_all(&run);
}

#[test]
fn pure_translation_without_cogging_reports_i_tp_and_cogging_as_not_identifiable() {
    // Waypoints with θ = 0: the plate never turns, θ̈ only carries tracking noise.
    let text = dualv_config::EMBEDDED_TOML
        .replace(", 15.0]", ", 0.0]")
        .replace(", -15.0]", ", 0.0]")
        .replace("cogging_amplitude_nm = 0.05", "cogging_amplitude_nm = 0.0");
    let cfg = Config::parse(&text, "translation.toml").expect("parses");
    let run = simulate(&cfg, Scenario::Nominal, 25.6, 10, "translation");
    let kin = dualv_runtime::setup::kinematics(&cfg).expect("kinematics");
    let r = identify(
        &kin,
        &Settings::from_config(&cfg),
        &[read_run(&run).expect("reads")],
    )
    .expect("identifies");
    eprintln!("{}", output::to_markdown(&cfg, &r));
    let i = r.estimate("i_tp_kgm2").expect("listed");
    assert!(
        i.value.is_none() && i.std_error.is_none(),
        "I_tp printed: {i:?}"
    );
    assert!(i.reason.as_deref().is_some_and(|s| !s.is_empty()));
    for j in 1..=4 {
        let c = r
            .estimate(&format!("cogging_amplitude_nm[{j}]"))
            .expect("listed");
        assert!(c.value.is_none(), "cogging {j} printed: {c:?}");
        assert!(
            r.estimate(&format!("cogging_phase_rad[{j}]"))
                .expect("listed")
                .value
                .is_none()
        );
    }
    // What the data do excite is still found.
    let (m, _) = dualv_runtime::setup::plant_params(&cfg, Scenario::Nominal)
        .lumped_plate(cfg.geometry.plate_joint_spacing_m);
    within("m_tp", value(&r, "m_tp_kg"), m, 0.05);
    // identify.json writes null with the reason.
    let json = output::to_json(&cfg, &r);
    assert!(json["i_tp_kgm2"].is_null() && json["i_tp_kgm2_std_error"].is_null());
    assert!(json["i_tp_kgm2_reason"].is_string());
    let _ = std::fs::remove_dir_all(&run);
}

#[test]
fn bad_inputs_give_errors_naming_the_run() {
    let cfg = Config::embedded_default();
    let kin = dualv_runtime::setup::kinematics(&cfg).expect("kinematics");
    let settings = Settings::from_config(&cfg);
    let a = simulate(&cfg, Scenario::Nominal, 0.5, 10, "short-a");
    let b = simulate(&cfg, Scenario::Nominal, 0.5, 5, "short-b");
    let ra = read_run(&a).expect("reads");
    let rb = read_run(&b).expect("reads");
    let e = identify(&kin, &settings, &[ra.clone(), rb]).expect_err("periods differ");
    assert!(
        e.contains(&b.display().to_string()) && e.contains("sample period"),
        "{e}"
    );
    // Runs of two plants: the payload scenario's plate is not the nominal one.
    let p = simulate(&cfg, Scenario::Payload, 0.5, 10, "short-payload");
    let rp = read_run(&p).expect("reads");
    assert!(rp.truth.is_some() && rp.truth != ra.truth, "{:?}", rp.truth);
    let e = identify(&kin, &settings, &[ra.clone(), rp.clone()]).expect_err("two plants");
    assert!(
        e.contains("different plants") && e.contains(&p.display().to_string()),
        "{e}"
    );
    // A logged (not simulated) run beside a simulated one.
    let logged = Run {
        simulated: false,
        truth: None,
        dir: PathBuf::from("/lab/run-7"),
        ..rp.clone()
    };
    let e = identify(&kin, &settings, &[ra.clone(), logged.clone()]).expect_err("mixed");
    assert!(
        e.contains("simulated plant but /lab/run-7 is not marked simulated"),
        "{e}"
    );
    // Real-robot experiments carry a configured reference, not a truth: two of them
    // with different references are not refused for it (only as too short here).
    let reference = |m_tp_kg| {
        Some(telemetry::SimulatedTruth {
            m_tp_kg,
            i_tp_kgm2: 0.0195,
        })
    };
    let lab_a = Run {
        truth: reference(1.8),
        ..logged.clone()
    };
    let lab_b = Run {
        truth: reference(2.8),
        dir: PathBuf::from("/lab/run-8"),
        ..logged
    };
    let e = identify(&kin, &settings, &[lab_a, lab_b]).expect_err("too short");
    assert!(e.contains("too few samples"), "{e}");
    // A first run without a truth does not hide two different plants after it.
    let no_truth = Run {
        truth: None,
        ..ra.clone()
    };
    let e = identify(&kin, &settings, &[no_truth, ra.clone(), rp])
        .expect_err("two plants after a run without truth");
    assert!(e.contains("different plants"), "{e}");
    let e = identify(&kin, &settings, &[ra]).expect_err("too short");
    assert!(
        e.contains("too few samples") && e.contains(&a.display().to_string()),
        "{e}"
    );
    let missing = temp("missing");
    let opts = IdentifyOptions {
        runs: vec![missing.clone()],
        out: temp("missing-out"),
        settings,
    };
    let e = run_identify(&cfg, &opts).expect_err("missing");
    assert!(e.contains(&missing.display().to_string()), "{e}");
    assert!(
        !opts.out.exists(),
        "nothing is written for a failed identification"
    );
    // A run that reads but cannot be identified (too short) leaves no --out either.
    let opts = IdentifyOptions {
        runs: vec![a.clone()],
        out: temp("short-out"),
        settings,
    };
    let e = run_identify(&cfg, &opts).expect_err("too short");
    assert!(e.contains("too few samples"), "{e}");
    assert!(
        !opts.out.exists(),
        "no empty --out after a failed identification"
    );
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
    let _ = std::fs::remove_dir_all(&p);
}
