//! `dualvd check-config [FILE]`: load and validate a configuration (the embedded default
//! without FILE), print what was checked to stdout and exit 0; or print every error to
//! stderr and exit 2.
//!
//! Beyond the config crate's checks (syntax, schema, ranges, trajectory, torque,
//! stability), which are host-independent, this adds:
//! - [`host_checks`](dualv_runtime::setup::host::host_checks): what the configuration asks of this host (`realtime.cpu` must be a
//!   CPU the process may run on); `run` calls it too;
//! - the CAN bus load (Linux);
//! - [`screen`]: a short closed-loop simulation of the configured trajectory (the first
//!   cycle, at most [`SCREEN_MAX_S`]) with the configured law and gain set on the
//!   simulated plant. A fault there is a configuration error naming the key most likely
//!   at fault: the screen is re-run with each key that differs from the shipped default
//!   set back to its shipped value, and a key whose reset removes the fault is named.

use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use dualv_config::{
    Config, ConfigError, ConfigErrors, EMBEDDED_TOML, ErrorKind, SemanticReport, TrajectoryPoint,
};
use dualv_controller::Joints;
use dualv_controller::stability::StabilityReport;
use dualv_drivers::{Drive, LoopbackDrive, Plant};

use dualv_runtime::control::{ControlStep, FaultReason};
use dualv_runtime::setup::host::host_errors;
#[cfg(test)]
use dualv_runtime::setup::host::{allowed_cpus, cpu_list, host_checks};
use dualv_runtime::setup::{self, Scenario};

pub use crate::exit::EXIT_INVALID;

/// Longest stretch (s) of the trajectory the closed-loop screen simulates: the first
/// cycle visits every waypoint of the sequence; a longer cycle is screened up to here.
pub const SCREEN_MAX_S: f64 = 20.0;

/// How long past the first fault a diagnostic re-run must stay fault-free (s).
const DIAGNOSIS_MARGIN_S: f64 = 0.1;

/// Most keys tried by the diagnosis of a screen fault.
const DIAGNOSIS_MAX_KEYS: usize = 24;

/// Run the check; see the module docs.
pub fn run(path: Option<&Path>) -> ExitCode {
    match check(path) {
        Ok(text) => {
            print!("{text}");
            ExitCode::SUCCESS
        }
        Err(text) => {
            eprint!("{text}");
            ExitCode::from(EXIT_INVALID)
        }
    }
}

/// Everything `check-config` checks: the summary on success, the error listing if not.
pub fn check(path: Option<&Path>) -> Result<String, String> {
    let (cfg, report) = Config::load_or_default(path).map_err(|e| error_text(&e))?;
    let mut errors = host_errors(&cfg);
    // `serve` does not start without a box for its targets.
    if let Err(e) = cfg.workspace_margin() {
        errors.push(e);
    }
    // The CAN bus-load check needs the backend's frame layout (Linux only).
    #[cfg(target_os = "linux")]
    if let Err(e) = dualv_runtime::setup::can::bus_load_summary(&cfg) {
        // The message starts with the origin, which the error's display adds again.
        let prefix = format!("{}: ", cfg.origin());
        let message = e.strip_prefix(&prefix).unwrap_or(&e).to_owned();
        let key = if message.contains("control.rate_hz =") {
            "control.rate_hz"
        } else {
            "can"
        };
        errors.push(cfg.key_error(ErrorKind::Invalid, key, message));
    }
    let screened = if errors.is_empty() {
        match screen(&cfg) {
            Ok(s) => Some(s),
            Err(e) => {
                errors.push(e);
                None
            }
        }
    } else {
        None
    };
    match screened {
        Some(s) if errors.is_empty() => Ok(summary_with_screen(&cfg, &report, Some(&s))),
        _ => Err(error_text(&ConfigErrors { errors })),
    }
}

/// What the closed-loop screen measured.
#[derive(Debug, Clone, PartialEq)]
pub struct ScreenReport {
    pub law: String,
    pub gains: String,
    /// Simulated time (s) and whether that is the whole first cycle.
    pub simulated_s: f64,
    pub whole_cycle: bool,
    pub peak_following_error_rad: f64,
    /// Peak |measured − desired| pose: x, y (m), θ (rad).
    pub peak_pose_error: [f64; 3],
    /// Smallest distance (m, m, rad) of the measured pose to the workspace box faces.
    pub min_workspace_margin: [f64; 3],
    pub peak_torque_nm: f64,
    /// Worst | |P1P2| − d | of the measured joints (m).
    pub peak_consistency_residual_m: f64,
    pub wall_s: f64,
}

/// The first fault of a screen run.
#[derive(Debug, Clone, PartialEq)]
struct ScreenFault {
    t_s: f64,
    reason: FaultReason,
}

/// Simulate `duration_s` of the configured trajectory with the configured law and gain set
/// on the simulated plant (nominal scenario), from rest at the first waypoint.
fn screen_run(cfg: &Config, duration_s: f64) -> Result<Result<ScreenReport, ScreenFault>, String> {
    let rate_hz = cfg.control.rate_hz;
    let law = cfg.law().map_err(|e| e.to_string())?;
    let gains = cfg.control.gains.clone();
    let kin = setup::kinematics(cfg)?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let params = setup::plant_params(cfg, Scenario::Nominal);
    let plant = Plant::new(kin, params, rate_hz, trajectory.start()).map_err(|e| e.to_string())?;
    let mut drive = LoopbackDrive::new(plant);
    let controller = setup::controller(cfg, law, &gains, rate_hz)?;
    let limits = setup::safety_limits(cfg);
    let mut step = ControlStep::new(controller, kin, limits);
    drive.request_enable().map_err(|e| e.to_string())?;
    let started = Instant::now();
    let total = (duration_s * rate_hz).round() as u64;
    let mut report = ScreenReport {
        law: law.name().to_owned(),
        gains,
        simulated_s: total as f64 / rate_hz,
        whole_cycle: false,
        peak_following_error_rad: 0.0,
        peak_pose_error: [0.0; 3],
        min_workspace_margin: [f64::INFINITY; 3],
        peak_torque_nm: 0.0,
        peak_consistency_residual_m: 0.0,
        wall_s: 0.0,
    };
    let fault = |t_s: f64, reason: FaultReason| Ok(Err(ScreenFault { t_s, reason }));
    for k in 0..total {
        let t_s = k as f64 / rate_hz;
        let feedback = match drive.read() {
            Ok(f) => f,
            Err(e) => return fault(t_s, FaultReason::Drive(e)),
        };
        let desired = trajectory.sample(t_s);
        let out = match step.period(&mut drive, &feedback, &desired, 1.0, None) {
            Ok(p) => p.out,
            Err(e) => return fault(t_s, e.reason()),
        };
        let q = Joints::from(feedback.position_rad);
        if let Ok(fk) = kin.forward(&q) {
            report.peak_consistency_residual_m = report
                .peak_consistency_residual_m
                .max(fk.consistency_residual_m.abs());
        }
        report.peak_following_error_rad = report.peak_following_error_rad.max(out.law.e1.amax());
        for i in 0..3 {
            let error = (out.pose[i] - desired.pose[i]).abs();
            report.peak_pose_error[i] = report.peak_pose_error[i].max(error);
            let margin =
                (out.pose[i] - limits.workspace_min[i]).min(limits.workspace_max[i] - out.pose[i]);
            report.min_workspace_margin[i] = report.min_workspace_margin[i].min(margin);
        }
        report.peak_torque_nm = report.peak_torque_nm.max(out.torque_nm.amax());
    }
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(Ok(report))
}

/// The closed-loop screen (see the module docs): its measurements, or a configuration
/// error naming the key most likely at fault.
// Built once per check, never in the control loop (as in the config crate).
#[allow(clippy::result_large_err)]
pub fn screen(cfg: &Config) -> Result<ScreenReport, ConfigError> {
    let cycle_s = cfg
        .trajectory()
        .map_err(|e| cfg.key_error(ErrorKind::Simulation, "trajectory", e.to_string()))?
        .cycle_duration_s();
    let duration_s = cycle_s.min(SCREEN_MAX_S);
    let started = Instant::now();
    let outcome = screen_run(cfg, duration_s).map_err(|e| {
        cfg.key_error(
            ErrorKind::Simulation,
            "trajectory.sequence",
            format!("the closed-loop screen could not start: {e}"),
        )
    })?;
    match outcome {
        Ok(mut report) => {
            report.whole_cycle = duration_s >= cycle_s;
            report.wall_s = started.elapsed().as_secs_f64();
            Ok(report)
        }
        Err(fault) => Err(diagnose(cfg, &fault)),
    }
}

/// A key of the configuration the diagnosis can set back to its shipped value.
struct Candidate {
    key: String,
    /// The shipped value, as the file would write it.
    shipped: String,
    reset: Box<dyn Fn(&mut Config)>,
}

/// The screened keys whose values differ from the shipped default (the selected gain set
/// against the shipped set of the same name, or `soft`; waypoints by name).
fn candidates(cfg: &Config) -> Vec<Candidate> {
    let shipped = match Config::parse(EMBEDDED_TOML, "shipped") {
        Ok(c) => c,
        Err(_) => return Vec::new(),
    };
    let mut out: Vec<Candidate> = Vec::new();
    macro_rules! field {
        ($key:expr, $($path:tt)+) => {
            if cfg.$($path)+ != shipped.$($path)+ {
                let value = shipped.$($path)+.clone();
                out.push(Candidate {
                    key: $key.to_string(),
                    shipped: format!("{:?}", value),
                    reset: Box::new(move |c: &mut Config| c.$($path)+ = value.clone()),
                });
            }
        };
    }
    // The keys `section.leaf`, in the order given (the diagnosis tries the first ones).
    macro_rules! fields {
        ($section:ident: $($leaf:ident),+) => {$(
            field!(concat!(stringify!($section), ".", stringify!($leaf)), $section.$leaf);
        )+};
    }
    let sel = cfg.control.gains.clone();
    let shipped_set = shipped
        .gains
        .get(&sel)
        .or_else(|| shipped.gains.get("soft"))
        .cloned();
    if let (Some(mine), Some(theirs)) = (cfg.gains.get(&sel), shipped_set) {
        macro_rules! gain {
            ($($leaf:ident),+) => {$(
                if mine.$leaf != theirs.$leaf {
                    let value = theirs.$leaf.clone();
                    let name = sel.clone();
                    out.push(Candidate {
                        key: format!("gains.{sel}.{}", stringify!($leaf)),
                        shipped: format!("{:?}", value),
                        reset: Box::new(move |c: &mut Config| {
                            if let Some(set) = c.gains.get_mut(&name) {
                                set.$leaf = value.clone();
                            }
                        }),
                    });
                }
            )+};
        }
        gain!(
            beta,
            alpha1,
            alpha2,
            ks,
            adapt_gain,
            adapt_gain_torque,
            theta_hat_initial,
            theta_hat_min,
            theta_hat_max,
            project_theta_hat,
            adapt_joint_losses,
            adapt_gain_losses,
            adapt_gain_losses_torque,
            pd_kp,
            pd_kd,
            ct_natural_frequency_hz,
            ct_damping
        );
    }
    field!("trajectory.move_duration_s", trajectory.move_duration_s);
    for name in &cfg.trajectory.sequence {
        let key = format!("trajectory.waypoints.{name}");
        if out.iter().any(|c| c.key == key) {
            continue;
        }
        if let (Some(mine), Some(theirs)) = (
            cfg.trajectory.waypoints.get(name),
            shipped.trajectory.waypoints.get(name),
        ) && mine != theirs
        {
            let value = *theirs;
            let name = name.clone();
            out.push(Candidate {
                key,
                shipped: format!("{value:?}"),
                reset: Box::new(move |c: &mut Config| {
                    c.trajectory.waypoints.insert(name.clone(), value);
                }),
            });
        }
    }
    fields!(limits: following_error_deg, encoder_consistency_mm, workspace_x_m, workspace_y_m, workspace_theta_deg, torque_nm, joint_min_deg, joint_max_deg);
    fields!(plant: cogging_amplitude_nm, cogging_periods_per_rev, coulomb_friction_nm, coulomb_smoothing_rad_s, viscous_friction_nms_per_rad, encoder_counts_per_rev, encoder_noise_counts, actuation_delay_periods, plate_mass_kg, plate_inertia_kgm2, crank_inertia_kgm2, coupler_mass_kg, coupler_inertia_kgm2, substeps);
    fields!(model: crank_inertia_kgm2, plate_mass_kg, plate_inertia_kgm2, coulomb_friction_nm, viscous_friction_nms_per_rad, cogging_sin_nm, cogging_cos_nm);
    fields!(control: velocity_filter_hz, project_torque, law);
    out
}

/// The keys to look at first for each kind of fault, when no single reset clears it.
fn keys_for(reason: &FaultReason, gains: &str) -> String {
    match reason {
        FaultReason::FollowingError { .. } => format!(
            "`limits.following_error_deg`, `trajectory.move_duration_s`, `gains.{gains}.*`, `plant.cogging_amplitude_nm` or the friction of `[plant]`"
        ),
        FaultReason::Workspace { .. } => "`limits.workspace_*` or a waypoint near the box's edge in `[trajectory.waypoints]` (the measured pose overshoots the reference)".to_owned(),
        FaultReason::EncoderConsistency { .. } => "`plant.encoder_counts_per_rev`, `plant.encoder_noise_counts` or `limits.encoder_consistency_mm`".to_owned(),
        FaultReason::JointRange { .. } => "`limits.joint_min_deg` / `limits.joint_max_deg`".to_owned(),
        FaultReason::NonFinite { .. } => format!("the gains of `[gains.{gains}]`"),
        FaultReason::Kinematics | FaultReason::Reference => "`[geometry]` or `[trajectory.waypoints]`".to_owned(),
        FaultReason::Drive(_) => "`[plant]`".to_owned(),
    }
}

/// The key a screen fault is most likely due to, as a configuration error.
fn diagnose(cfg: &Config, fault: &ScreenFault) -> ConfigError {
    let horizon = fault.t_s + DIAGNOSIS_MARGIN_S;
    let mut cleared: Vec<(String, String)> = Vec::new();
    for candidate in candidates(cfg).into_iter().take(DIAGNOSIS_MAX_KEYS) {
        let mut trial = cfg.clone();
        (candidate.reset)(&mut trial);
        if matches!(screen_run(&trial, horizon), Ok(Ok(_))) {
            cleared.push((candidate.key, candidate.shipped));
            break;
        }
    }
    let what = format!(
        "the closed-loop screen (law {}, gains \"{}\", nominal scenario, simulated plant) faulted at t = {:.4} s of the trajectory: {}",
        cfg.control.law, cfg.control.gains, fault.t_s, fault.reason
    );
    match cleared.first() {
        Some((key, shipped)) => cfg.key_error(
            ErrorKind::Simulation,
            key,
            format!(
                "{what}; with `{key}` at its shipped value {shipped} the screen runs past that point without a fault: `{key}` is the likely cause"
            ),
        ),
        None => {
            let key = match &fault.reason {
                FaultReason::FollowingError { .. } => "limits.following_error_deg",
                FaultReason::Workspace { .. } => "trajectory.waypoints",
                FaultReason::EncoderConsistency { .. } => "limits.encoder_consistency_mm",
                FaultReason::JointRange { .. } => "limits.joint_max_deg",
                FaultReason::NonFinite { .. } => "control.gains",
                FaultReason::Kinematics | FaultReason::Reference => "trajectory.sequence",
                FaultReason::Drive(_) => "plant",
            };
            cfg.key_error(
                ErrorKind::Simulation,
                key,
                format!(
                    "{what}; no single key reset to its shipped value removes the fault: look at {}",
                    keys_for(&fault.reason, &cfg.control.gains)
                ),
            )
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

/// The summary printed for a valid configuration (without a screen).
pub fn summary(cfg: &Config, report: &SemanticReport) -> String {
    summary_with_screen(cfg, report, None)
}

/// The summary, with what the closed-loop screen measured.
pub fn summary_with_screen(
    cfg: &Config,
    report: &SemanticReport,
    screened: Option<&ScreenReport>,
) -> String {
    let mut out = String::new();
    let mut line = |s: String| {
        out.push_str(&s);
        out.push('\n');
    };
    motion_lines(cfg, report, &mut line);
    joint_lines(report, &mut line);
    stability_lines(report, &mut line);
    for l in crate::serve::targets::check_config_lines(cfg) {
        line(l);
    }
    can_lines(cfg, &mut line);
    if let Some(s) = screened {
        screen_lines(cfg, s, &mut line);
    }
    for w in &report.warnings {
        line(format!("warning: {w}"));
    }
    line("configuration OK".to_owned());
    out
}

/// The file, the control settings, the trajectory and its reach, conditioning and margins.
fn motion_lines(cfg: &Config, report: &SemanticReport, line: &mut impl FnMut(String)) {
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
}

/// The joints' ranges, peak speeds and accelerations, and the torques the trajectory needs.
fn joint_lines(report: &SemanticReport, line: &mut impl FnMut(String)) {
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
        "peak plant torque (N·m, payload + Coulomb/viscous friction + cogging): {}  (limit {} N·m)",
        axes(&report.peak_torque_plant_nm, 1.0, 3),
        report.torque_limit_nm
    ));
}

/// The linearised joint loop's stability of every gain set, per law.
fn stability_lines(report: &SemanticReport, line: &mut impl FnMut(String)) {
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
}

/// The fieldbus: interface, nodes, mapping and bus load (or the loopback drive).
fn can_lines(cfg: &Config, line: &mut impl FnMut(String)) {
    match &cfg.can {
        Some(can) => {
            line(format!(
                "can: interface {}, {} bit/s, nodes {:?} (master {}), {} / {} TPDO per axis (only TPDO1 is enabled), cycle layout {}",
                can.interface,
                can.bitrate_bps,
                can.node_ids,
                can.master_node_id,
                match can.cycle_layout {
                    dualv_config::CycleLayoutName::PerNode => format!("{} RPDO", can.rpdo.len()),
                    dualv_config::CycleLayoutName::BroadcastTorque => {
                        "RPDO1 shared torque + RPDO2 controlword".to_owned()
                    }
                },
                can.tpdo.len(),
                can.cycle_layout.name()
            ));
            #[cfg(target_os = "linux")]
            match dualv_runtime::setup::can::bus_load_summary(cfg) {
                Ok(Some(l)) => line(format!("  {l}")),
                Ok(None) => {}
                Err(e) => line(format!("  {e}")),
            }
        }
        None => line("can: no [can] section (loopback drive)".to_owned()),
    }
}

/// What the closed-loop screen measured.
fn screen_lines(cfg: &Config, s: &ScreenReport, line: &mut impl FnMut(String)) {
    line(format!(
        "closed-loop screen: law {}, gains \"{}\", {:.2} s ({}) on the simulated plant (nominal scenario), no fault, took {:.2} s",
        s.law,
        s.gains,
        s.simulated_s,
        if s.whole_cycle {
            "the whole first cycle"
        } else {
            "the start of the first cycle"
        },
        s.wall_s
    ));
    line(format!(
        "  peak following error {:.4}° (limit {}°), peak pose error {:.3} mm / {:.3} mm / {:.4}°, smallest workspace margin {:.2} mm / {:.2} mm / {:.2}°, peak |τ| {:.3} N·m, peak encoder residual {:.4} mm (limit {} mm)",
        s.peak_following_error_rad.to_degrees(),
        cfg.limits.following_error_deg,
        s.peak_pose_error[0] * 1e3,
        s.peak_pose_error[1] * 1e3,
        s.peak_pose_error[2].to_degrees(),
        s.min_workspace_margin[0] * 1e3,
        s.min_workspace_margin[1] * 1e3,
        s.min_workspace_margin[2].to_degrees(),
        s.peak_torque_nm,
        s.peak_consistency_residual_m * 1e3,
        cfg.limits.encoder_consistency_mm
    ));
}

#[cfg(test)]
mod tests;
