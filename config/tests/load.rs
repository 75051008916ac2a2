//! Loading the shipped file, and one test per error class with its specific message.

use std::path::Path;

mod common;

use common::{ORIGIN, edited, errors_of, line_of, with_can_at};
use dualv_config::{CAN_EXAMPLE_TOML, Config, ConfigErrors, ErrorKind, OverrunPolicy, PdoObject};
use dualv_controller::kinematics::condition_number;
use dualv_controller::{Gains, Geometry, Kinematics, LawKind, NominalModel, Pose};

fn messages(errors: &ConfigErrors) -> String {
    errors.to_string()
}

#[test]
fn shipped_file_loads_and_validates() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("dual-v.toml");
    let (cfg, report) = Config::load_with_report(&path).expect("the shipped file is valid");
    assert_eq!(cfg.origin(), path.display().to_string());
    assert_eq!(report.moves_per_cycle, 8);
    assert_eq!(report.cycles, 7);
    assert!((report.cycle_duration_s - 6.4).abs() < 1e-12);
    assert!((report.total_duration_s - 44.8).abs() < 1e-9);
    // The spec's worst cond(Jm) ≈ 7.3 over the Fig. 3 box is met at the corner waypoints.
    assert!(
        (7.2..7.4).contains(&report.worst_condition_number),
        "{report:?}"
    );
    let at = report.worst_conditioning_at.as_ref().expect("sampled");
    assert!(at.move_label == "O→C" || at.move_label == "O→D", "{at:?}");
    assert!(report.min_serial_margin_rad.to_degrees() > 40.0);
    for axis in 0..4 {
        assert!(report.peak_torque_model_nm[axis] > 0.01);
        assert!(report.peak_torque_model_nm[axis] < 1.0);
        assert!(report.peak_torque_plant_nm[axis] > report.peak_torque_model_nm[axis]);
        assert!(report.peak_joint_speed_rad_s[axis] > 0.1);
        assert!(report.peak_joint_accel_rad_s2[axis] > 0.1);
    }
    // paper, soft and tuned (dualvd tune's set, docs/tuning.md).
    assert_eq!(report.stability.len(), 3);
    for s in &report.stability {
        assert!(
            s.rise.stable && s.pd.stable && s.computed_torque.stable,
            "{s:?}"
        );
        assert_eq!(s.selected, s.name == "soft");
    }
    assert!(cfg.can.is_none());
    assert_eq!(cfg.realtime.overrun_policy, OverrunPolicy::Skip);
}

#[test]
fn embedded_default_converts_to_the_controller_defaults() {
    let cfg = Config::embedded_default();
    assert_eq!(cfg.geometry(), Geometry::dual_v_default());
    assert_eq!(cfg.nominal_model(), NominalModel::dual_v_default());
    assert_eq!(cfg.gain_set("paper").expect("shipped"), Gains::paper());
    assert_eq!(cfg.gain_set("soft").expect("shipped"), Gains::soft());
    assert_eq!(cfg.default_gains().expect("shipped"), Gains::soft());
    assert_eq!(cfg.law().expect("valid"), LawKind::RiseAdaptiveTorque);
    let settings = cfg.law_settings();
    assert_eq!(settings.rate_hz, 10_000.0);
    assert_eq!(settings.velocity_filter_hz, 200.0);
    assert!(settings.project_torque);
    let trajectory = cfg.trajectory().expect("valid");
    assert_eq!(trajectory.moves_per_cycle(), 8);
    assert!((trajectory.duration_s() - 44.8).abs() < 1e-9);
    let a = trajectory.waypoints()[1];
    assert!((a - Pose::new(0.02, 0.04, 15f64.to_radians())).norm() < 1e-15);
    let limits = cfg.limits_si();
    assert!((limits.following_error_rad - 2f64.to_radians()).abs() < 1e-15);
    assert!((limits.encoder_consistency_m - 0.5e-3).abs() < 1e-15);
    assert!((limits.workspace_max[2] - 30f64.to_radians()).abs() < 1e-15);
    // The spec's lumped truth: m_tp = 1.8 kg, I_tp = 0.0195 kg·m²; 2.8 / 0.0235 with payload.
    let truth = cfg.plant_lumped_model(false);
    assert!((truth.plate_mass_kg - 1.8).abs() < 1e-12);
    assert!((truth.plate_inertia_kgm2 - 0.0195).abs() < 1e-12);
    assert!((truth.crank_inertia_kgm2 - 0.040).abs() < 1e-12);
    let payload = cfg.plant_lumped_model(true);
    assert!((payload.plate_mass_kg - 2.8).abs() < 1e-12);
    assert!((payload.plate_inertia_kgm2 - 0.0235).abs() < 1e-12);
    // The embedded default validates like the file.
    let (_, report) = Config::load_or_default(None).expect("valid");
    assert!(report.samples > 6000);
}

#[test]
fn joint_ranges_and_conditioning_cover_the_whole_workspace_box() {
    let cfg = Config::embedded_default();
    let kin = Kinematics::new(&cfg.geometry()).expect("geometry");
    let limits = cfg.limits_si();
    let n = 12;
    let lerp = |r: [f64; 2], i: usize| r[0] + (r[1] - r[0]) * i as f64 / n as f64;
    for i in 0..=n {
        for j in 0..=n {
            for k in 0..=n {
                let pose = Pose::new(
                    lerp([limits.workspace_min[0], limits.workspace_max[0]], i),
                    lerp([limits.workspace_min[1], limits.workspace_max[1]], j),
                    lerp([limits.workspace_min[2], limits.workspace_max[2]], k),
                );
                let q = kin.inverse(&pose).expect("reachable");
                for axis in 0..4 {
                    let margin = 10f64.to_radians();
                    assert!(
                        limits.joint_min_rad[axis] + margin <= q[axis]
                            && q[axis] <= limits.joint_max_rad[axis] - margin,
                        "{pose:?}: q{} = {}",
                        axis + 1,
                        q[axis].to_degrees()
                    );
                }
                let jm = kin.inverse_jacobian(&kin.legs(&pose, &q));
                assert!(1.0 / condition_number(&jm) > limits.min_conditioning);
            }
        }
    }
}

#[test]
fn missing_key_names_the_key_the_file_and_the_table() {
    let text = edited(&[("crank_length_m = 0.20          # l_p\n", "")]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    let e = &errors.errors[0];
    assert_eq!(e.kind, ErrorKind::MissingKey);
    assert_eq!(e.key.as_deref(), Some("geometry.crank_length_m"));
    let shown = e.to_string();
    assert!(
        shown.contains("missing key `geometry.crank_length_m` in dual-v.toml"),
        "{shown}"
    );
    let line = line_of(&text, "[geometry]");
    assert!(
        shown.starts_with(&format!("dual-v.toml:{line}:1: ")),
        "{shown}"
    );
}

#[test]
fn missing_table_is_reported_once() {
    let text = edited(&[("[robot]\nname = \"Dual-V\"\n", "")]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    assert!(
        messages(&errors).contains("missing table `[robot]` in dual-v.toml"),
        "{errors}"
    );
}

#[test]
fn unknown_key_suggests_the_closest_valid_key() {
    let text = edited(&[("ks = 2.0\n", "kss = 2.0\n")]);
    let errors = errors_of(&text);
    let unknown: Vec<_> = errors
        .iter()
        .filter(|e| e.kind == ErrorKind::UnknownKey)
        .collect();
    assert_eq!(unknown.len(), 1, "{errors}");
    let e = unknown[0];
    assert_eq!(e.key.as_deref(), Some("gains.soft.kss"));
    assert_eq!(e.suggestion.as_deref(), Some("ks"));
    let line = line_of(&text, "kss = 2.0");
    assert_eq!(
        e.to_string(),
        format!("dual-v.toml:{line}:1: unknown key `gains.soft.kss`, did you mean `ks`?")
    );
    // `ks` itself is then missing: reported as such, nothing else.
    assert!(
        messages(&errors).contains("missing key `gains.soft.ks`"),
        "{errors}"
    );
    assert_eq!(errors.len(), 2, "{errors}");
}

#[test]
fn unknown_section_suggests_the_closest_section() {
    let text = edited(&[("[realtime]", "[realtme]")]);
    let errors = errors_of(&text);
    let shown = messages(&errors);
    assert!(
        shown.contains("unknown key `realtme`, did you mean `realtime`?"),
        "{shown}"
    );
    assert!(shown.contains("missing table `[realtime]`"), "{shown}");
}

#[test]
fn out_of_range_value_names_file_key_value_and_range() {
    let text = edited(&[("rate_hz = 10000.0", "rate_hz = 50.0")]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    let e = &errors.errors[0];
    assert_eq!(e.kind, ErrorKind::OutOfRange);
    assert_eq!(e.key.as_deref(), Some("control.rate_hz"));
    let line = line_of(&text, "rate_hz = 50.0");
    assert_eq!(
        e.to_string(),
        format!(
            "dual-v.toml:{line}:11: `control.rate_hz` = 50 is out of range: allowed 100 ≤ rate_hz ≤ 20000 (Hz)"
        )
    );
}

#[test]
fn array_element_out_of_range_points_at_the_element() {
    let text = edited(&[(
        "working_modes = [-1, 1, -1, 1]",
        "working_modes = [-1, 2, -1, 1]",
    )]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    let e = &errors.errors[0];
    assert_eq!(e.key.as_deref(), Some("geometry.working_modes[1]"));
    let line = line_of(&text, "working_modes");
    assert!(
        e.to_string().starts_with(&format!(
            "dual-v.toml:{line}:22: `geometry.working_modes[1]` = 2 is out of range"
        )),
        "{e}"
    );
}

#[test]
fn wrong_type_names_the_key_and_the_expected_type() {
    let text = edited(&[
        ("rate_hz = 10000.0", "rate_hz = \"fast\""),
        ("cycles = 7", "cycles = -1"),
    ]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 2, "{errors}");
    let shown = messages(&errors);
    assert!(
        shown.contains("`control.rate_hz`: invalid type: string \"fast\", expected f64"),
        "{shown}"
    );
    assert!(
        shown.contains("`trajectory.cycles`: invalid value: integer `-1`, expected u32"),
        "{shown}"
    );
    assert!(errors.iter().all(|e| e.kind == ErrorKind::WrongType));
}

#[test]
fn syntax_error_gives_line_and_column() {
    let text = edited(&[("rate_hz = 10000.0", "rate_hz = = 10000.0")]);
    let errors = errors_of(&text);
    assert!(errors.has(ErrorKind::Syntax), "{errors}");
    let line = line_of(&text, "rate_hz = =");
    assert!(
        messages(&errors).starts_with(&format!("dual-v.toml:{line}:")),
        "{errors}"
    );
}

#[test]
fn unreachable_waypoint_is_named() {
    let text = edited(&[
        (
            "workspace_x_m = [-0.06, 0.06]",
            "workspace_x_m = [-1.0, 1.0]",
        ),
        ("A = [0.02, 0.04, 15.0]", "A = [0.5, 0.04, 15.0]"),
    ]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    let e = &errors.errors[0];
    assert_eq!(e.kind, ErrorKind::Kinematics);
    assert_eq!(e.key.as_deref(), Some("trajectory.waypoints.A"));
    let shown = e.to_string();
    let line = line_of(&text, "A = [0.5");
    assert!(
        shown.starts_with(&format!(
            "dual-v.toml:{line}:5: waypoint `A` (500.00 mm, 40.00 mm, 15.00°) is unreachable"
        )),
        "{shown}"
    );
    assert!(shown.contains("cannot reach its plate joint"), "{shown}");
}

#[test]
fn waypoint_outside_the_workspace_box_is_named() {
    let text = edited(&[("B = [-0.02, 0.04, -15.0]", "B = [-0.02, 0.04, -35.0]")]);
    let errors = errors_of(&text);
    let shown = messages(&errors);
    assert!(shown.contains("waypoint `B`"), "{shown}");
    assert!(shown.contains("outside the workspace box"), "{shown}");
}

#[test]
fn ill_conditioned_trajectory_names_the_move() {
    // The corner moves reach cond(Jm) = 7.3, i.e. 1/cond = 0.137 < 0.2.
    let text = edited(&[("min_conditioning = 0.02", "min_conditioning = 0.2")]);
    let errors = errors_of(&text);
    let shown = messages(&errors);
    assert!(
        errors.iter().all(|e| e.kind == ErrorKind::Kinematics),
        "{shown}"
    );
    assert!(shown.contains("move O→C is ill-conditioned"), "{shown}");
    assert!(shown.contains("< limits.min_conditioning = 0.2"), "{shown}");
    assert!(
        errors
            .iter()
            .all(|e| e.key.as_deref() == Some("limits.min_conditioning"))
    );
}

#[test]
fn serial_singularity_margin_names_the_move_and_leg() {
    let text = edited(&[("serial_margin_deg = 5.0", "serial_margin_deg = 50.0")]);
    let shown = messages(&errors_of(&text));
    assert!(
        shown.contains("comes too close to a serial singularity: leg"),
        "{shown}"
    );
    assert!(shown.contains("move O→D"), "{shown}");
}

#[test]
fn joint_range_violation_names_the_waypoint_and_the_axis() {
    // The old ±180° ranges: IK angles are not wrapped and q2, q4 exceed 180° at C and D.
    let text = edited(&[
        (
            "joint_min_deg = [-65.0, 105.0, -65.0, 105.0]",
            "joint_min_deg = [-180.0, -180.0, -180.0, -180.0]",
        ),
        (
            "joint_max_deg = [75.0, 245.0, 75.0, 245.0]",
            "joint_max_deg = [180.0, 180.0, 180.0, 180.0]",
        ),
    ]);
    let shown = messages(&errors_of(&text));
    assert!(shown.contains("waypoint `C`"), "{shown}");
    assert!(
        shown.contains("needs q2 = 194.07° outside the joint range [-180, 180]°"),
        "{shown}"
    );
    assert!(shown.contains("waypoint `D`"), "{shown}");
}

#[test]
fn torque_above_the_limit_is_refused() {
    let text = edited(&[("torque_nm = 127.0", "torque_nm = 0.2")]);
    let errors = errors_of(&text);
    assert!(
        errors.iter().all(|e| e.kind == ErrorKind::Torque),
        "{errors}"
    );
    let shown = messages(&errors);
    assert!(
        shown.contains("the nominal feedforward torque (model, CAD plate) on axis 1"),
        "{shown}"
    );
    assert!(
        shown.contains("above limits.torque_nm = 0.2 N·m"),
        "{shown}"
    );
}

#[test]
fn unknown_gain_set_lists_the_available_ones() {
    let text = edited(&[("gains = \"soft\"", "gains = \"sofft\"")]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    let e = &errors.errors[0];
    assert_eq!(e.kind, ErrorKind::UnknownName);
    assert_eq!(e.suggestion.as_deref(), Some("soft"));
    let line = line_of(&text, "gains = \"sofft\"");
    assert!(
        e.to_string().starts_with(&format!(
            "dual-v.toml:{line}:9: `control.gains` = \"sofft\" is not a known gain set (a table [gains.NAME]); available: paper, soft, tuned; did you mean `soft`?"
        )),
        "{e}"
    );
    let cfg = Config::embedded_default();
    let e = cfg.gain_set("stiff").expect_err("no such set");
    assert!(
        e.to_string()
            .contains("unknown gain set \"stiff\"; available: paper, soft"),
        "{e}"
    );
}

#[test]
fn bad_law_name_lists_the_laws() {
    let text = edited(&[("law = \"rise-adaptive-torque\"", "law = \"rise-adaptiv\"")]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    let shown = messages(&errors);
    assert!(
        shown.contains("`control.law` = \"rise-adaptiv\" is not a known control law; available: pd, computed-torque, rise, rise-adaptive, rise-adaptive-torque; did you mean `rise-adaptive`?"),
        "{shown}"
    );
}

#[test]
fn unknown_overrun_policy_suggests_a_valid_one() {
    let text = edited(&[("overrun_policy = \"skip\"", "overrun_policy = \"skipp\"")]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    let e = &errors.errors[0];
    assert_eq!(e.kind, ErrorKind::UnknownName);
    assert_eq!(e.suggestion.as_deref(), Some("skip"));
    assert!(e.message.contains("allowed: skip, run-late"), "{e}");
}

#[test]
fn sequence_names_must_be_waypoints() {
    let text = edited(&[(
        "sequence = [\"O\", \"A\", \"O\", \"B\"",
        "sequence = [\"O\", \"E\", \"O\", \"B\"",
    )]);
    let shown = messages(&errors_of(&text));
    assert!(
        shown.contains("`trajectory.sequence[1]` = \"E\" is not a known waypoint"),
        "{shown}"
    );
    let short = edited(&[(
        "sequence = [\"O\", \"A\", \"O\", \"B\", \"O\", \"C\", \"O\", \"D\", \"O\"]",
        "sequence = [\"O\"]",
    )]);
    let shown = messages(&errors_of(&short));
    assert!(shown.contains("needs at least 2 waypoint names"), "{shown}");
}

#[test]
fn adaptive_initial_estimate_must_lie_within_its_bounds() {
    let text = edited(&[(
        "theta_hat_initial = [0.0, 0.0]\ntheta_hat_min = [0.0, 0.0]\ntheta_hat_max = [10.0, 0.1]\nproject_theta_hat = false\npd_kp = 120.0",
        "theta_hat_initial = [20.0, 0.0]\ntheta_hat_min = [0.0, 0.0]\ntheta_hat_max = [10.0, 0.1]\nproject_theta_hat = false\npd_kp = 120.0",
    )]);
    let shown = messages(&errors_of(&text));
    assert!(
        // The first set with these lines in the file is `tuned` (between paper and soft).
        shown.contains("`gains.tuned.theta_hat_initial[0]` = 20 is out of range: allowed 0 ≤ theta_hat_initial[0] ≤ 10 (kg)"),
        "{shown}"
    );
}

#[test]
fn multiple_errors_are_collected_at_once() {
    let text = edited(&[
        ("rate_hz = 10000.0", "rate_hz = 50000.0"),
        ("ks = 2.0\n", "ks = -1.0\n"),
        ("priority = 80", "priority = 0"),
        ("stop_ramp_s = 0.5", "stop_ramp_sec = 0.5"),
        ("substeps = 1", "substeps = 100"),
        ("coupler_length_m = 0.25        # l_d\n", ""),
    ]);
    let errors = errors_of(&text);
    let shown = messages(&errors);
    for expected in [
        "`control.rate_hz` = 50000 is out of range",
        "`gains.soft.ks` = -1 is out of range: allowed 0 ≤ ks",
        "`realtime.priority` = 0 is out of range: allowed 1 ≤ priority ≤ 99",
        "unknown key `realtime.stop_ramp_sec`, did you mean `stop_ramp_s`?",
        "missing key `realtime.stop_ramp_s`",
        "`plant.substeps` = 100 is out of range: allowed 1 ≤ substeps ≤ 64",
        "missing key `geometry.coupler_length_m`",
    ] {
        assert!(
            shown.contains(expected),
            "missing «{expected}» in:\n{shown}"
        );
    }
    assert_eq!(errors.len(), 7, "{shown}");
    // In file order, each on its own line, each naming the file.
    let lines: Vec<&str> = shown.lines().collect();
    assert_eq!(lines.len(), 7);
    assert!(lines.iter().all(|l| l.starts_with("dual-v.toml")));
}

#[test]
fn paper_gains_are_refused_at_1_khz() {
    let text = edited(&[
        ("rate_hz = 10000.0", "rate_hz = 1000.0"),
        ("gains = \"soft\"", "gains = \"paper\""),
    ]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    let e = &errors.errors[0];
    assert_eq!(e.kind, ErrorKind::Stability);
    assert_eq!(e.key.as_deref(), Some("gains.paper"));
    let shown = e.to_string();
    assert!(
        shown.contains("gain set `paper` is unstable under law rise-adaptive-torque at control.rate_hz = 1000 Hz with 1 period of actuation delay"),
        "{shown}"
    );
    let line = line_of(&text, "[gains.paper]");
    assert!(
        shown.starts_with(&format!("dual-v.toml:{line}:1: ")),
        "{shown}"
    );

    // With soft selected the file is accepted, and paper is only a warning.
    let soft = edited(&[("rate_hz = 10000.0", "rate_hz = 1000.0")]);
    let (cfg, report) =
        Config::from_str_with_report(&soft, ORIGIN).expect("soft is stable at 1 kHz");
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("gain set `paper` is unstable")),
        "{:?}",
        report.warnings
    );
    let e = cfg
        .check_gain_stability("paper", LawKind::Rise)
        .expect_err("paper oscillates at 1 kHz");
    assert!(e.to_string().contains("1000 Hz"), "{e}");
    assert!(cfg.check_gain_stability("soft", LawKind::Rise).is_ok());
}

#[test]
fn velocity_filter_must_stay_below_nyquist() {
    let text = edited(&[("rate_hz = 10000.0", "rate_hz = 300.0")]);
    let shown = messages(&errors_of(&text));
    assert!(
        shown.contains(
            "`control.velocity_filter_hz` = 200 must stay below half the control rate (150 Hz"
        ),
        "{shown}"
    );
}

#[test]
fn io_error_names_the_path() {
    let errors = Config::load(Path::new("/nonexistent/dual-v.toml")).expect_err("no such file");
    assert!(errors.has(ErrorKind::Io));
    assert!(
        messages(&errors).starts_with("/nonexistent/dual-v.toml: cannot read"),
        "{errors}"
    );
}

#[test]
fn can_section_parses_with_defaults() {
    let text = with_can_at(CAN_EXAMPLE_TOML, "rate_hz = 500.0");
    let cfg = Config::from_str(&text, ORIGIN).expect("valid CAN configuration");
    let can = cfg.can.as_ref().expect("present");
    assert_eq!(can.interface, "can0");
    assert_eq!(can.node_ids, [1, 2, 3, 4]);
    assert_eq!(
        can.rpdo,
        vec![vec![PdoObject::Controlword, PdoObject::TargetTorque]]
    );
    assert_eq!(PdoObject::PositionActual.mapping_entry(), 0x6064_0020);
    assert_eq!(PdoObject::TargetTorque.mapping_entry(), 0x6071_0010);
    let minimal = with_can_at(
        "[can]\ninterface = \"vcan0\"\nbitrate_bps = 1000000\nnode_ids = [5, 6, 7, 8]\nencoder_increments_per_rev = 1048576\nrated_torque_mnm = 127000\n",
        "rate_hz = 500.0",
    );
    let cfg = Config::from_str(&minimal, ORIGIN).expect("valid minimal CAN section");
    let can = cfg.can.expect("present");
    assert_eq!(can.max_bus_load_percent, 60.0);
    assert_eq!(can.tpdo.len(), 2);
}

#[test]
fn can_joint_calibration_keys() {
    let base = "[can]\ninterface = \"vcan0\"\nbitrate_bps = 1000000\nnode_ids = [1, 2, 3, 4]\nrated_torque_mnm = 127000\n";
    // Defaults: zero offsets, direction +1; the scalar increments stand for all axes.
    let text = with_can_at(
        &format!("{base}encoder_increments_per_rev = 1048576\n"),
        "rate_hz = 500.0",
    );
    let can = Config::from_str(&text, ORIGIN)
        .expect("valid")
        .can
        .expect("present");
    assert_eq!(can.encoder_increments_per_rev, [1048576; 4]);
    assert_eq!(can.joint_offset_rad, [0.0; 4]);
    assert_eq!(can.joint_direction, [1; 4]);
    // The per-axis forms.
    let text = with_can_at(
        &format!(
            "{base}encoder_increments_per_rev = [1048576, 2097152, 2097152, 1048576]\njoint_offset_rad = [0.1, -0.2, 0.0, 3.0]\njoint_direction = [1, -1, -1, 1]\n"
        ),
        "rate_hz = 500.0",
    );
    let can = Config::from_str(&text, ORIGIN)
        .expect("valid")
        .can
        .expect("present");
    assert_eq!(
        can.encoder_increments_per_rev,
        [1048576, 2097152, 2097152, 1048576]
    );
    assert_eq!(can.joint_offset_rad, [0.1, -0.2, 0.0, 3.0]);
    assert_eq!(can.joint_direction, [1, -1, -1, 1]);
    // Refusals, named.
    let errors = errors_of(&with_can_at(
        &format!(
            "{base}encoder_increments_per_rev = [1048576, 0, 4096, 4096]\njoint_direction = [1, 0, 1, 1]\njoint_offset_rad = [0.0, 0.0, 2000.0, 0.0]\n"
        ),
        "rate_hz = 500.0",
    ));
    let shown = messages(&errors);
    for expected in [
        "`can.encoder_increments_per_rev[1]` = 0 is out of range",
        "`can.joint_direction[1]` = 0 must be 1 or -1",
        "`can.joint_offset_rad[2]` = 2000",
    ] {
        assert!(shown.contains(expected), "{expected}\n{shown}");
    }
    let e = Config::from_str(
        &with_can_at(
            &format!("{base}encoder_increments_per_rev = [1, 2, 3]\n"),
            "rate_hz = 500.0",
        ),
        ORIGIN,
    )
    .expect_err("three values");
    assert!(e.to_string().contains("exactly 4 values"), "{e}");
}

#[test]
fn can_section_errors_are_all_reported() {
    let bad = "[can]\ninterface = \"can0\"\nbitrate_bps = 2000000\nmax_bus_load_percent = 0.5\nnode_ids = [1, 2, 2, 128]\nencoder_increments_per_rev = 0\nrated_torque_mnm = 127000\nheartbeat_producer_ms = 100\nheartbeat_consumer_ms = 50\nrpdo = [[\"controlword\", \"target_torque\", \"statusword\"]]\ntpdo = [[\"statusword\", \"position_actual\", \"velocity_actual\"]]\n";
    let errors = errors_of(&with_can_at(bad, "rate_hz = 500.0"));
    let shown = messages(&errors);
    for expected in [
        "`can.bitrate_bps` = 2000000 is out of range: allowed 10000 ≤ bitrate_bps ≤ 1000000",
        "`can.max_bus_load_percent` = 0.5 is out of range",
        "`can.node_ids[2]` = 2 is used by two axes",
        "`can.node_ids[3]` = 128 is out of range: allowed 1 ≤ node_ids[3] ≤ 127",
        "`can.encoder_increments_per_rev` = 0 is out of range",
        "`can.heartbeat_consumer_ms` = 50 must exceed `can.heartbeat_producer_ms` = 100",
        "`can.rpdo[0][2]` = \"statusword\" cannot be mapped in this direction",
        "`can.tpdo[0]` maps 10 bytes (statusword 2 B + position_actual 4 B + velocity_actual 4 B): allowed at most 8 bytes per PDO",
    ] {
        assert!(
            shown.contains(expected),
            "missing «{expected}» in:\n{shown}"
        );
    }
    let typo = "[can]\ninterface = \"can0\"\nbitrate_bps = 1000000\nnode_ids = [1, 2, 3, 4]\nencoder_increments_per_rev = 1048576\nrated_torque_mnm = 127000\ntpdo = [[\"statusword\", \"position_actul\"]]\n";
    let shown = messages(&errors_of(&with_can_at(typo, "rate_hz = 500.0")));
    assert!(
        shown.contains("`can.tpdo[0][1]` = \"position_actul\" is not a valid name"),
        "{shown}"
    );
    assert!(shown.contains("did you mean `position_actual`?"), "{shown}");
    let missing = "[can]\nbitrate_bps = 1000000\nnode_ids = [1, 2, 3, 4]\nencoder_increments_per_rev = 1048576\nrated_torque_mnm = 127000\n";
    let shown = messages(&errors_of(&with_can_at(missing, "rate_hz = 500.0")));
    assert!(
        shown.contains("missing key `can.interface` in dual-v.toml (table `[can]`)"),
        "{shown}"
    );
}

#[test]
fn can_cycle_layout_keys() {
    use dualv_config::CycleLayoutName;
    let cfg =
        Config::from_str(&with_can_at(CAN_EXAMPLE_TOML, "rate_hz = 500.0"), ORIGIN).expect("valid");
    let can = cfg.can.expect("valid");
    assert_eq!(can.cycle_layout, CycleLayoutName::PerNode, "default");
    assert_eq!(
        (can.broadcast_cob_id, can.controlword_refresh_cycles),
        (0x200, 100)
    );
    let minimal = "[can]\ninterface = \"vcan0\"\nbitrate_bps = 1000000\nnode_ids = [1, 2, 3, 4]\nencoder_increments_per_rev = 1048576\nrated_torque_mnm = 127000\n";
    let broadcast = format!(
        "{minimal}cycle_layout = \"broadcast-torque\"\nbroadcast_cob_id = 0x205\ncontrolword_refresh_cycles = 50\n"
    );
    let can = Config::from_str(&with_can_at(&broadcast, "rate_hz = 900.0"), ORIGIN)
        .expect("valid")
        .can
        .expect("valid");
    assert_eq!(can.cycle_layout, CycleLayoutName::BroadcastTorque);
    assert_eq!(
        (can.broadcast_cob_id, can.controlword_refresh_cycles),
        (0x205, 50)
    );
    // An unknown layout names the key and the allowed values.
    let typo = format!("{minimal}cycle_layout = \"broadcast\"\n");
    let shown = messages(&errors_of(&with_can_at(&typo, "rate_hz = 500.0")));
    assert!(shown.contains("can.cycle_layout"), "{shown}");
    assert!(
        shown.contains("per-node") && shown.contains("broadcast-torque"),
        "{shown}"
    );
    // Bad keys of the broadcast layout, each named.
    let bad = format!(
        "{minimal}cycle_layout = \"broadcast-torque\"\nbroadcast_cob_id = 0x202\ncontrolword_refresh_cycles = 2\nrpdo = [[\"target_torque\", \"controlword\"]]\n"
    );
    let shown = messages(&errors_of(&with_can_at(&bad, "rate_hz = 500.0")));
    for expected in [
        "`can.broadcast_cob_id` = 0x202 is the RPDO1 COB-ID of node 2",
        "`can.controlword_refresh_cycles` = 2 is out of range",
        "`can.rpdo` does not apply with `can.cycle_layout` = \"broadcast-torque\"",
    ] {
        assert!(
            shown.contains(expected),
            "missing «{expected}» in:\n{shown}"
        );
    }
    let far = format!("{minimal}cycle_layout = \"broadcast-torque\"\nbroadcast_cob_id = 0x700\n");
    let shown = messages(&errors_of(&with_can_at(&far, "rate_hz = 500.0")));
    assert!(
        shown.contains("`can.broadcast_cob_id` = 0x700 is outside 0x181..=0x57F"),
        "{shown}"
    );
    // The same keys are ignored by the per-node layout.
    let ignored = format!("{minimal}broadcast_cob_id = 0x202\n");
    assert!(Config::from_str(&with_can_at(&ignored, "rate_hz = 500.0"), ORIGIN).is_ok());
}

#[test]
fn live_telemetry_keys_are_checked_with_their_ranges() {
    let text = edited(&[
        ("address = \"127.0.0.1:8765\"", "address = \"localhost:80\""),
        ("max_clients = 4", "max_clients = 0"),
        ("rate_hz = 200", "rate_hz = 20000"),
    ]);
    let errors = errors_of(&text);
    let shown = messages(&errors);
    assert!(
        shown.contains("`telemetry.live.address` = \"localhost:80\" is not an IP address and port"),
        "{shown}"
    );
    assert!(
        shown.contains("`telemetry.live.max_clients` = 0 is out of range"),
        "{shown}"
    );
    assert!(
        shown.contains("`telemetry.live.rate_hz` = 20000 is out of range"),
        "{shown}"
    );
    assert_eq!(errors.len(), 3, "{errors}");
}

#[test]
fn encoder_noise_model_defaults_to_uniform_and_lists_the_models_when_unknown() {
    use dualv_config::EncoderNoiseModel;
    // A file without the key (as every file before it) loads with the old model.
    let without = edited(&[("encoder_noise_model = \"uniform\"\n", "")]);
    let cfg = Config::from_str(&without, ORIGIN).expect("valid without the key");
    assert_eq!(cfg.plant.encoder_noise_model, EncoderNoiseModel::Uniform);
    for model in EncoderNoiseModel::ALL {
        let text = edited(&[(
            "encoder_noise_model = \"uniform\"",
            &format!("encoder_noise_model = \"{}\"", model.name()),
        )]);
        let cfg = Config::from_str(&text, ORIGIN).expect("every model loads");
        assert_eq!(cfg.plant.encoder_noise_model, model);
    }
    let text = edited(&[(
        "encoder_noise_model = \"uniform\"",
        "encoder_noise_model = \"normal\"",
    )]);
    let errors = errors_of(&text);
    let shown = messages(&errors);
    assert!(shown.contains("plant.encoder_noise_model"), "{shown}");
    for name in ["uniform", "gaussian", "integer", "none"] {
        assert!(shown.contains(name), "{name} missing from: {shown}");
    }
}

#[test]
fn integer_noise_needs_a_whole_number_of_counts() {
    let text = edited(&[
        (
            "encoder_noise_model = \"uniform\"",
            "encoder_noise_model = \"integer\"",
        ),
        ("encoder_noise_counts = 1.0 ", "encoder_noise_counts = 1.5 "),
    ]);
    let errors = errors_of(&text);
    assert_eq!(errors.len(), 1, "{errors}");
    let e = &errors.errors[0];
    assert_eq!(e.kind, ErrorKind::OutOfRange);
    assert_eq!(e.key.as_deref(), Some("plant.encoder_noise_counts"));
    assert!(
        e.message.contains("= 1.5 must be a whole number of counts")
            && e.message.contains("uniform, gaussian, integer, none"),
        "{e}"
    );
    // 1.5 counts is fine for the other models.
    let uniform = edited(&[("encoder_noise_counts = 1.0 ", "encoder_noise_counts = 1.5 ")]);
    Config::from_str(&uniform, ORIGIN).expect("1.5 counts of uniform noise");
}

#[test]
fn start_offsets_default_when_absent_and_are_range_checked() {
    let without = edited(&[
        ("start_offset_mm = 0.1 ", "# "),
        ("start_offset_deg = 0.02 ", "# "),
    ]);
    let cfg = Config::from_str(&without, ORIGIN).expect("valid without the keys");
    assert_eq!(
        (cfg.plant.start_offset_mm, cfg.plant.start_offset_deg),
        (
            dualv_config::DEFAULT_START_OFFSET_MM,
            dualv_config::DEFAULT_START_OFFSET_DEG
        )
    );
    for (from, to, key, allowed) in [
        (
            "start_offset_mm = 0.1 ",
            "start_offset_mm = 5.0 ",
            "plant.start_offset_mm",
            "allowed 0 ≤ start_offset_mm ≤ 1",
        ),
        (
            "start_offset_mm = 0.1 ",
            "start_offset_mm = -0.1 ",
            "plant.start_offset_mm",
            "allowed 0 ≤ start_offset_mm ≤ 1",
        ),
        (
            "start_offset_deg = 0.02 ",
            "start_offset_deg = 2.0 ",
            "plant.start_offset_deg",
            "allowed 0 ≤ start_offset_deg ≤ 0.5",
        ),
    ] {
        let errors = errors_of(&edited(&[(from, to)]));
        assert_eq!(errors.len(), 1, "{errors}");
        let e = &errors.errors[0];
        assert_eq!(e.key.as_deref(), Some(key), "{e}");
        assert!(e.message.contains(allowed), "{e}");
    }
}
