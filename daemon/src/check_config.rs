//! `dualvd check-config [FILE]`: load and validate a configuration (the embedded default
//! without FILE), print what was checked to stdout and exit 0; or print every error to
//! stderr and exit 2.

use std::path::Path;
use std::process::ExitCode;

use dualv_config::{Config, ConfigErrors, SemanticReport, TrajectoryPoint};
use dualv_controller::stability::StabilityReport;

/// Exit code for an invalid configuration.
pub const EXIT_INVALID: u8 = 2;

/// Run the check; see the module docs.
pub fn run(path: Option<&Path>) -> ExitCode {
    match Config::load_or_default(path) {
        Ok((cfg, report)) => {
            // The CAN bus-load check needs the backend's frame layout (Linux only).
            #[cfg(target_os = "linux")]
            if let Err(e) = crate::can_cmd::bus_load_summary(&cfg) {
                eprintln!("error: {e}");
                eprintln!("configuration refused");
                return ExitCode::from(EXIT_INVALID);
            }
            print!("{}", summary(&cfg, &report));
            ExitCode::SUCCESS
        }
        Err(errors) => {
            eprint!("{}", error_text(&errors));
            ExitCode::from(EXIT_INVALID)
        }
    }
}

/// Every error, one per line, and a count.
pub fn error_text(errors: &ConfigErrors) -> String {
    let mut out = String::new();
    for e in errors {
        out.push_str(&format!("error: {e}\n"));
    }
    let origin = errors
        .errors
        .first()
        .map_or("configuration", |e| e.origin.as_str());
    out.push_str(&format!(
        "{origin}: {} error{}, configuration refused\n",
        errors.len(),
        if errors.len() == 1 { "" } else { "s" }
    ));
    out
}

fn axes(values: &[f64; 4], scale: f64, precision: usize) -> String {
    values
        .iter()
        .map(|v| format!("{:.*}", precision, v * scale))
        .collect::<Vec<_>>()
        .join(" / ")
}

fn point(at: &Option<TrajectoryPoint>) -> String {
    at.as_ref()
        .map_or_else(|| "-".to_owned(), TrajectoryPoint::describe)
}

fn loop_text(r: &StabilityReport) -> String {
    let verdict = if r.stable {
        "stable"
    } else if r.spectral_radius >= 1.0 {
        "UNSTABLE"
    } else {
        "too slow"
    };
    format!(
        "radius {:.5} ({verdict}, worst J {:.4} kg·m², least damping {:.3} at {:.0} Hz)",
        r.spectral_radius, r.inertia_kgm2, r.min_damping_ratio, r.least_damped_frequency_hz
    )
}

/// The summary printed for a valid configuration.
pub fn summary(cfg: &Config, report: &SemanticReport) -> String {
    let mut out = String::new();
    let mut line = |s: String| {
        out.push_str(&s);
        out.push('\n');
    };
    line(format!(
        "configuration: {} (robot \"{}\")",
        cfg.origin(),
        cfg.robot.name
    ));
    line(format!(
        "control: {} Hz, law {}, gains \"{}\", torque projection {}, velocity filter {} Hz",
        cfg.control.rate_hz,
        cfg.control.law,
        cfg.control.gains,
        if cfg.control.project_torque {
            "on"
        } else {
            "off"
        },
        cfg.control.velocity_filter_hz
    ));
    line(format!(
        "trajectory: {} moves per cycle ({}) x {} cycles, {} s per move, {:.2} s per cycle, {:.2} s in all",
        report.moves_per_cycle,
        cfg.trajectory.sequence.join("-"),
        report.cycles,
        report.move_duration_s,
        report.cycle_duration_s,
        report.total_duration_s
    ));
    line(format!(
        "checked: {} samples of one cycle every {} ms: reachable in working modes {:?}, inside the workspace box and the joint ranges",
        report.samples,
        report.sample_period_s * 1e3,
        cfg.geometry.working_modes
    ));
    line(format!(
        "conditioning: worst cond(Jm) = {:.2} (1/cond = {:.4}, limit {}) at {}",
        report.worst_condition_number,
        1.0 / report.worst_condition_number,
        cfg.limits.min_conditioning,
        point(&report.worst_conditioning_at)
    ));
    line(format!(
        "serial margin: {:.2}° (limit {}°) on leg {} at {}",
        report.min_serial_margin_rad.to_degrees(),
        cfg.limits.serial_margin_deg,
        report.min_serial_margin_leg + 1,
        point(&report.min_serial_margin_at)
    ));
    let ranges: Vec<String> = report
        .joint_range_rad
        .iter()
        .map(|r| format!("[{:.1}, {:.1}]", r[0].to_degrees(), r[1].to_degrees()))
        .collect();
    line(format!("joint angles (deg, q1..q4): {}", ranges.join(" ")));
    line(format!(
        "peak joint speed (rad/s, q1..q4): {}",
        axes(&report.peak_joint_speed_rad_s, 1.0, 3)
    ));
    line(format!(
        "peak joint acceleration (rad/s², q1..q4): {}",
        axes(&report.peak_joint_accel_rad_s2, 1.0, 2)
    ));
    line(format!(
        "peak nominal feedforward torque (N·m, model with CAD plate): {}  (limit {} N·m)",
        axes(&report.peak_torque_model_nm, 1.0, 3),
        report.torque_limit_nm
    ));
    line(format!(
        "peak plant torque (N·m, payload + Coulomb/viscous friction): {}  (limit {} N·m)",
        axes(&report.peak_torque_plant_nm, 1.0, 3),
        report.torque_limit_nm
    ));
    let inertias: Vec<String> = report
        .stability_inertias_kgm2
        .iter()
        .map(|j| format!("{j:.4}"))
        .collect();
    line(format!(
        "stability at {} Hz, {} period(s) of actuation delay, joint inertias {} kg·m²:",
        report.stability_rate_hz,
        report.stability_delay_periods,
        inertias.join(" / ")
    ));
    for s in &report.stability {
        line(format!(
            "  gains \"{}\"{}: rise {}",
            s.name,
            if s.selected { " (selected)" } else { "" },
            loop_text(&s.rise)
        ));
        line(format!("      pd {}", loop_text(&s.pd)));
        line(format!(
            "      computed-torque {}",
            loop_text(&s.computed_torque)
        ));
    }
    match &cfg.can {
        Some(can) => {
            line(format!(
                "can: interface {}, {} bit/s, nodes {:?}, {} RPDO / {} TPDO per axis (TPDOs after the first configured but disabled)",
                can.interface,
                can.bitrate_bps,
                can.node_ids,
                can.rpdo.len(),
                can.tpdo.len()
            ));
            #[cfg(target_os = "linux")]
            match crate::can_cmd::bus_load_summary(cfg) {
                Ok(Some(l)) => line(format!("  {l}")),
                Ok(None) => {}
                Err(e) => line(format!("  {e}")),
            }
        }
        None => line("can: no [can] section (loopback drive)".to_owned()),
    }
    for w in &report.warnings {
        line(format!("warning: {w}"));
    }
    line("configuration OK".to_owned());
    out
}

#[cfg(test)]
mod tests {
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

    #[test]
    fn run_exits_2_on_a_missing_file() {
        let code = run(Some(Path::new("/nonexistent/dualv.toml")));
        assert_eq!(code, ExitCode::from(EXIT_INVALID));
    }
}
