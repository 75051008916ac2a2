use super::*;

#[test]
fn summary_of_the_embedded_default_names_what_was_checked() {
    let (cfg, report) = Config::load_or_default(None).expect("the shipped file is valid");
    let text = summary(&cfg, &report);
    for expected in [
        "configuration: dual-v.toml (embedded default)",
        "control: 10000 Hz, law rise-adaptive-torque, gains \"soft\"",
        "trajectory: 8 moves per cycle (O-A-O-B-O-C-O-D-O) x 7 cycles",
        "worst cond(Jm) = 7.30",
        "serial margin:",
        "peak joint speed",
        "peak nominal feedforward torque",
        "(limit 127 N·m)",
        "gains \"paper\": rise radius",
        "gains \"soft\" (selected): rise radius",
        "can: no [can] section",
        "configuration OK",
    ] {
        assert!(text.contains(expected), "missing «{expected}» in:\n{text}");
    }
}

#[test]
fn errors_are_listed_with_a_count() {
    let text = dualv_config::EMBEDDED_TOML
        .replacen("rate_hz = 10000.0", "rate_hz = 5.0", 1)
        .replacen("priority = 80", "priority = 100", 1);
    let errors = Config::from_str(&text, "bad.toml").expect_err("refused");
    let shown = error_text(&errors);
    assert!(shown.contains("error: bad.toml:"), "{shown}");
    assert!(
        shown.contains("`control.rate_hz` = 5 is out of range"),
        "{shown}"
    );
    assert!(
        shown.contains("`realtime.priority` = 100 is out of range"),
        "{shown}"
    );
    assert!(
        shown.ends_with("bad.toml: 2 errors, configuration refused\n"),
        "{shown}"
    );
}

fn shipped(file: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config")
        .join(file)
}

#[test]
fn the_shipped_files_pass_with_the_screen() {
    // Both pin the control thread to CPU 1: a host without it must refuse them.
    if !allowed_cpus().contains(&1) {
        let e = check(Some(&shipped("dual-v.toml"))).expect_err("no CPU 1 here");
        assert!(e.contains("`realtime.cpu` = 1 is not a CPU"), "{e}");
        return;
    }
    // Each file's default set (control.gains) is the one screened.
    for (file, gains) in [
        ("dual-v.toml", "soft"),
        ("dual-v-can.toml", "can500"),
        ("dual-v-can-broadcast.toml", "can500"),
    ] {
        let text = check(Some(&shipped(file))).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert!(
            text.contains(&format!(
                "closed-loop screen: law rise-adaptive-torque, gains \"{gains}\""
            )) && text.contains("(the whole first cycle)")
                && text.contains("no fault"),
            "{text}"
        );
        assert!(text.ends_with("configuration OK\n"), "{text}");
    }
}

/// The shipped file edited, the screen's error.
fn screened(from: &str, to: &str) -> ConfigError {
    assert!(dualv_config::EMBEDDED_TOML.contains(from), "{from}");
    let text = dualv_config::EMBEDDED_TOML.replacen(from, to, 1);
    let cfg = Config::from_str(&text, "edited.toml")
        .unwrap_or_else(|e| panic!("the config crate accepts {to}: {e}"));
    match screen(&cfg) {
        Ok(r) => panic!("{to}: the screen ran without a fault: {r:?}"),
        Err(e) => e,
    }
}

#[test]
fn the_screen_names_the_key_of_a_configuration_that_faults() {
    for (from, to, key, fault) in [
        (
            "adapt_gain_torque = [60.0, 0.0706]\ntheta_hat_initial = [0.0, 0.0]\ntheta_hat_min = [0.0, 0.0]\ntheta_hat_max = [10.0, 0.1]\nproject_theta_hat = false\npd_kp = 120.0",
            "adapt_gain_torque = [1e7, 1e7]\ntheta_hat_initial = [0.0, 0.0]\ntheta_hat_min = [0.0, 0.0]\ntheta_hat_max = [10.0, 0.1]\nproject_theta_hat = false\npd_kp = 120.0",
            "gains.soft.adapt_gain_torque",
            "following error",
        ),
        (
            "move_duration_s = 0.8",
            "move_duration_s = 0.05",
            "trajectory.move_duration_s",
            "following error",
        ),
        (
            "A = [0.02, 0.04, 15.0]",
            "A = [0.02, 0.04, 30.0]",
            "trajectory.waypoints.A",
            "out of the workspace",
        ),
        (
            "cogging_amplitude_nm = 0.05",
            "cogging_amplitude_nm = 100.0",
            "plant.cogging_amplitude_nm",
            "following error",
        ),
    ] {
        let e = screened(from, to);
        assert_eq!(e.kind, ErrorKind::Simulation, "{e}");
        assert_eq!(e.key.as_deref(), Some(key), "{e}");
        assert!(e.location.is_some(), "{e}");
        assert!(
            e.message.contains(fault) && e.message.contains("is the likely cause"),
            "{e}"
        );
        assert!(e.to_string().starts_with("edited.toml:"), "{e}");
    }
}

#[test]
fn a_cpu_the_host_does_not_have_is_refused_with_its_line() {
    let mut cfg = Config::embedded_default();
    let allowed = allowed_cpus();
    let beyond = allowed.iter().max().map_or(1023, |m| m + 1).min(1023);
    cfg.realtime.cpu = beyond as i32;
    let e = host_checks(&cfg).expect_err("refused");
    assert!(
        e.contains(&format!(
            "`realtime.cpu` = {beyond} is not a CPU this process may run on"
        )) && e.contains("dual-v.toml (embedded default):")
            && e.contains("set -1 (no pinning)"),
        "{e}"
    );
    cfg.realtime.cpu = -1;
    host_checks(&cfg).expect("no pinning always fits");
    if let Some(&first) = allowed.first() {
        cfg.realtime.cpu = first as i32;
        host_checks(&cfg).expect("an allowed CPU fits");
    }
    assert_eq!(cpu_list(&[0, 1, 2, 5, 7, 8]), "CPUs 0-2, CPU 5, CPUs 7-8");
}

#[test]
fn run_exits_2_on_a_missing_file() {
    let code = run(Some(Path::new("/nonexistent/dualv.toml")));
    assert_eq!(code, ExitCode::from(EXIT_INVALID));
}
