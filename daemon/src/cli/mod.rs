//! The command line: one `Args` struct per subcommand ([`args`]), one dispatch, and the
//! exit status of each kind of command.

mod args;
#[cfg(feature = "lab")]
mod lab;
mod robot;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use clap::{Parser, Subcommand};
use dualv_config::Config;
use dualv_runtime::rt::StopRequests;

pub use args::*;

/// Real-time control of the Dual-V redundantly actuated parallel manipulator
/// (RISE + adaptive feedforward, Bennehar, Chemori & Pierrot, IROS 2014).
#[derive(Debug, Parser)]
#[command(name = "dualvd", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Check a configuration file (default: the embedded dual-v.toml) and print a summary:
    /// rate, trajectory, worst Jm conditioning, peak speeds and torques, stability.
    CheckConfig(CheckConfigArgs),
    /// Run one law on the simulated plant, offline, as fast as the CPU allows.
    Simulate(SimulateArgs),
    /// Drive the robot: the real-time loop (SCHED_FIFO) on a drive, hold → approach →
    /// trajectory → stop, telemetry and timing statistics in OUT.
    Run(RunArgs),
    /// Four EMULATED CiA 402 drives on a CAN interface, moving the simulated plant (for
    /// vcan tests and for trying the CAN path without hardware). Runs until SIGINT/SIGTERM.
    Emulate(EmulateArgs),
    /// Joint calibration of the CAN drives: with the plate held at a known pose (a
    /// fixture at O by default), bring the drives up WITHOUT enabling them (no torque,
    /// encoders only), average the encoders and print the `[can] joint_offset_rad`
    /// snippet that makes the measured joints equal IK(pose).
    Calibrate(CalibrateArgs),
    /// The service: the control loop runs continuously from start, Idle with torque off,
    /// and the robot moves only on a command from `dualvd ctl` (or the socket protocol,
    /// docs/control-protocol.md). Each `run` is recorded under STATE_DIR/runs/.
    Serve(ServeArgs),
    /// Command a running `dualvd serve`. Exit status 0 done, 2 refused, 1 no daemon.
    Ctl(CtlArgs),
    /// Recorded experiments (serve's STATE_DIR/runs/*) and simulated runs (simulate's
    /// output folders) side by side: OUT/report.md and OUT/report.json.
    Report(ReportArgs),
    /// Batch least-squares identification of the plate's lumped mass and inertia, the
    /// crank inertia, friction and cogging from logged runs (telemetry.csv):
    /// OUT/identify.json, model.toml, report.md, residual.png (docs/identification.md).
    Identify(IdentifyArgs),
    /// Convert a recording: `FILE.mcap --csv` gives the columns of telemetry.csv back,
    /// `FILE.csv --mcap` an MCAP file (what the CSV lacks is 0 or unknown:
    /// docs/telemetry.md).
    Export(ExportArgs),
    /// Every law in both scenarios under every gain set: the paper's Tables I–II, all
    /// laws, the estimates and the figures, in OUT/report.md (simulated plant).
    Compare(CompareArgs),
    /// Search a gain set for a law (CMA-ES, stability-constrained) on the simulated
    /// plant: OUT/best.toml, report.md, convergence.png, tune.json (docs/tuning.md).
    Tune(TuneArgs),
    /// Fit the simulated plant's effects (CMA-ES, within plausible ranges) to measured
    /// results (a targets file, or serve's experiment folders), validated on targets it
    /// was not fitted to: OUT/twin.toml, plant.toml, report.md, fit.json, figures
    /// (docs/fit-plant.md).
    FitPlant(FitPlantArgs),
}

/// Runs `command`. `stop`: the stop handler `main` installed before parsing (only for
/// the commands that stop in a controlled way).
pub fn dispatch(command: Command, stop: Option<Arc<StopRequests>>) -> ExitCode {
    let result = match command {
        Command::Ctl(a) => return robot::ctl(a),
        Command::CheckConfig(a) => return dualvd::check::run(a.file.as_deref()),
        c @ (Command::Run(_) | Command::Emulate(_) | Command::Serve(_)) => {
            return controlled(c, stop);
        }
        Command::Calibrate(a) => robot::calibrate(a),
        lab_command => lab(lab_command),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("dualvd: error: {message}");
            ExitCode::from(dualvd::exit::EXIT_USAGE)
        }
    }
}

/// The commands that drive hardware (or its emulation): logging first, then the command
/// with the stop handler; a refusal is logged as well as printed.
fn controlled(command: Command, stop: Option<Arc<StopRequests>>) -> ExitCode {
    // Logging before any real-time thread exists.
    dualv_runtime::rt::logging::init_logging("info");
    let Some(stop) = stop else {
        return ExitCode::from(dualvd::exit::EXIT_USAGE);
    };
    let result = match command {
        Command::Run(a) => robot::run(a, stop),
        Command::Serve(a) => robot::serve(a, stop),
        Command::Emulate(a) => robot::emulate(a, stop).map(|()| 0),
        _ => Err("not a command that drives the robot".into()),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(message) => {
            tracing::error!("{message}");
            eprintln!("dualvd: error: {message}");
            ExitCode::from(dualvd::exit::EXIT_USAGE)
        }
    }
}

/// The offline lab's commands.
#[cfg(feature = "lab")]
fn lab(command: Command) -> Result<(), String> {
    match command {
        Command::Simulate(a) => lab::simulate(a),
        Command::Compare(a) => lab::compare(a),
        Command::Export(a) => lab::export(a),
        Command::Tune(a) => dualv_lab::tune::run_cli(&a),
        Command::FitPlant(a) => dualv_lab::fit::run_cli(&a),
        Command::Report(a) => lab::report(a),
        Command::Identify(a) => lab::identify(a),
        _ => Err("not a command of the lab".into()),
    }
}

/// The service build has no lab: its commands are refused, naming the feature.
#[cfg(not(feature = "lab"))]
fn lab(_: Command) -> Result<(), String> {
    Err(NO_LAB.into())
}

/// Why a lab command is refused in the service build (`--no-default-features`).
#[cfg(not(feature = "lab"))]
const NO_LAB: &str = "this dualvd was built without the lab (cargo feature `lab`)";

/// Load and fully validate (syntax, ranges, trajectory, stability) the given file or the
/// embedded default.
fn load_config(path: Option<&PathBuf>) -> Result<Config, String> {
    Config::load_or_default(path.map(PathBuf::as_path))
        .map(|(cfg, _)| cfg)
        .map_err(|e| e.to_string())
}

fn parse_pose(text: &str) -> Result<dualv_controller::Pose, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("the start pose expects a pose x_m,y_m,theta_deg, got `{text}`"))?;
    match v.as_slice() {
        [x, y, t] => Ok(dualv_controller::Pose::new(*x, *y, t.to_radians())),
        _ => Err(format!(
            "the start pose expects three numbers x_m,y_m,theta_deg, got `{text}`"
        )),
    }
}
