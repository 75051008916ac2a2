//! `dualvd`: the dualv daemon's command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use dualv_config::Config;
use dualv_controller::LawKind;
use dualvd::offline::{SimulationOptions, run_simulation};
use dualvd::setup::Scenario;

/// Real-time control of the Dual-V redundantly actuated parallel manipulator
/// (RISE + adaptive feedforward, Bennehar, Chemori & Pierrot, IROS 2014).
#[derive(Debug, Parser)]
#[command(name = "dualvd", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The law names of the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Law {
    /// Joint PD baseline.
    Pd,
    /// Computed torque on the nominal model.
    ComputedTorque,
    /// RISE feedback, eq. (8).
    Rise,
    /// RISE + adaptive feedforward, law (11) as the paper states it.
    RiseAdaptive,
    /// RISE + adaptive feedforward driven by the RISE torque (the spec's variant).
    RiseAdaptiveTorque,
}

impl From<Law> for LawKind {
    fn from(l: Law) -> Self {
        match l {
            Law::Pd => LawKind::Pd,
            Law::ComputedTorque => LawKind::ComputedTorque,
            Law::Rise => LawKind::Rise,
            Law::RiseAdaptive => LawKind::RiseAdaptive,
            Law::RiseAdaptiveTorque => LawKind::RiseAdaptiveTorque,
        }
    }
}

/// The clock of the reference in `run`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum TimeBase {
    Wall,
    Cycles,
}

/// Which drive backend `run` uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum DriveKind {
    /// The loopback drive on the simulated plant.
    Mock,
    /// CiA 402 drives over SocketCAN (the `[can]` section of the configuration).
    Can,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Check a configuration file (default: the embedded dual-v.toml) and print a summary:
    /// rate, trajectory, worst Jm conditioning, peak speeds and torques, stability.
    CheckConfig {
        /// The TOML file.
        file: Option<PathBuf>,
    },
    /// Run one law on the simulated plant, offline, as fast as the CPU allows.
    Simulate {
        #[arg(long, value_enum, default_value = "rise-adaptive")]
        law: Law,
        #[arg(long, value_enum, default_value = "nominal")]
        scenario: Scenario,
        /// A gain set of the configuration (default: control.gains).
        #[arg(long)]
        gains: Option<String>,
        /// Seconds to simulate (default: the configured trajectory cycles).
        #[arg(long)]
        duration: Option<f64>,
        /// Configuration file (default: the embedded dual-v.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// One telemetry row every N control samples (default: 10).
        #[arg(long, default_value_t = 10)]
        telemetry_every: u32,
        #[arg(long)]
        out: PathBuf,
    },
    /// Drive the robot: the real-time loop (SCHED_FIFO) on a drive, hold → approach →
    /// trajectory → stop, telemetry and timing statistics in OUT.
    Run {
        #[arg(long)]
        config: Option<PathBuf>,
        /// `mock`: the simulated plant advanced in real time (no hardware).
        #[arg(long, value_enum, default_value = "mock")]
        drive: DriveKind,
        #[arg(long, value_enum)]
        law: Option<Law>,
        #[arg(long)]
        gains: Option<String>,
        /// Plant scenario of the mock drive.
        #[arg(long, value_enum, default_value = "nominal")]
        scenario: Scenario,
        /// Seconds of trajectory (default: the configured cycles).
        #[arg(long)]
        duration: Option<f64>,
        /// Run without SCHED_FIFO and locked memory (development only; warns loudly).
        #[arg(long)]
        no_rt: bool,
        /// Mock drive only: the pose the simulated plate starts from, `x_m,y_m,theta_deg`.
        #[arg(long, default_value = "0.01,-0.02,5")]
        mock_start_pose: String,
        /// `wall`: the reference follows the wall clock (real drives). `cycles`: it advances
        /// one period per executed cycle, for emulated drives on a host that cannot keep
        /// real time (the mock drive always runs this way).
        #[arg(long, value_enum, default_value = "wall")]
        time_base: TimeBase,
        /// CAN drive only: the SocketCAN interface (default: can.interface).
        #[arg(long)]
        iface: Option<String>,
        /// Mock drive only, for tests: inject a fault, `KIND@SECONDS` with KIND one of
        /// drive-fault, encoder-jump, nan-torque, silent, torque-loss.
        #[arg(long)]
        inject_fault: Option<String>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Four EMULATED CiA 402 drives on a CAN interface, moving the simulated plant (for
    /// vcan tests and for trying the CAN path without hardware). Runs until SIGINT/SIGTERM.
    Emulate {
        /// The CAN interface, e.g. vcan0.
        #[arg(long)]
        iface: String,
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "nominal")]
        scenario: Scenario,
        /// Where the simulated plate starts, `x_m,y_m,theta_deg`.
        #[arg(long, default_value = "0.01,-0.02,5")]
        start_pose: String,
        /// A FIFO to inject faults through, one command per line: `emcy NODE CODE`,
        /// `silent NODE`, `resume NODE`, `bus-off`, `bus-on` (created if missing).
        #[arg(long)]
        control: Option<PathBuf>,
    },
    /// Every law in both scenarios under every gain set: the paper's Tables I–II, all
    /// laws, the estimates and the figures, in OUT/report.md (simulated plant).
    Compare {
        /// Seconds per run (default: the configured trajectory cycles, ~45 s).
        #[arg(long)]
        duration: Option<f64>,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Parallel runs (default: the number of CPUs).
        #[arg(long)]
        jobs: Option<usize>,
        /// Also keep each run's telemetry.csv and metrics.json under OUT/runs/.
        #[arg(long)]
        keep_telemetry: bool,
        #[arg(long)]
        out: PathBuf,
    },
}

/// Load and fully validate (syntax, ranges, trajectory, stability) the given file or the
/// embedded default.
fn load_config(path: Option<&PathBuf>) -> Result<Config, String> {
    Config::load_or_default(path.map(PathBuf::as_path))
        .map(|(cfg, _)| cfg)
        .map_err(|e| e.to_string())
}

/// Subcommands that drive hardware (or its emulation) and stop in a controlled way.
const CONTROLLED_STOP_COMMANDS: [&str; 2] = ["run", "emulate"];

fn main() -> ExitCode {
    // The stop handler first, before the command line is even parsed, so that a SIGTERM
    // in the process's first milliseconds is a controlled stop rather than a kill that
    // leaves no files. Only for the commands that stop in a controlled way: a simulation
    // keeps the default Ctrl-C.
    let first_arg = std::env::args().nth(1);
    let stop = if first_arg
        .as_deref()
        .is_some_and(|a| CONTROLLED_STOP_COMMANDS.contains(&a))
    {
        match dualvd::rt::install_stop_handler() {
            Ok(s) => Some(s),
            Err(e) => {
                eprintln!("dualvd: error: {e}");
                return ExitCode::from(2);
            }
        }
    } else {
        None
    };
    let cli = Cli::parse();
    if matches!(cli.command, Command::Run { .. } | Command::Emulate { .. }) {
        // Logging before any real-time thread exists.
        dualvd::rt::logging::init_logging("info");
        let stop = match stop {
            Some(s) => s,
            None => return ExitCode::from(2),
        };
        return match run(cli.command, stop) {
            Ok(code) => ExitCode::from(code),
            Err(message) => {
                tracing::error!("{message}");
                eprintln!("dualvd: error: {message}");
                ExitCode::from(2)
            }
        };
    }
    if let Command::CheckConfig { file } = &cli.command {
        return dualvd::check_config::run(file.as_deref());
    }
    let result = match cli.command {
        Command::Simulate {
            law,
            scenario,
            gains,
            duration,
            config,
            telemetry_every,
            out,
        } => simulate(law, scenario, gains, duration, config, telemetry_every, out),
        Command::Compare {
            duration,
            config,
            jobs,
            keep_telemetry,
            out,
        } => compare(duration, config, jobs, keep_telemetry, out),
        Command::Run { .. } | Command::CheckConfig { .. } | Command::Emulate { .. } => {
            Err("handled above".into())
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("dualvd: error: {message}");
            ExitCode::from(2)
        }
    }
}

fn simulate(
    law: Law,
    scenario: Scenario,
    gains: Option<String>,
    duration: Option<f64>,
    config: Option<PathBuf>,
    telemetry_every: u32,
    out: PathBuf,
) -> Result<(), String> {
    let cfg = load_config(config.as_ref())?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let duration_s = match duration {
        Some(d) => dualvd::setup::check_duration_s(d, cfg.control.rate_hz)?,
        None => trajectory.duration_s(),
    };
    if telemetry_every == 0 {
        return Err("--telemetry-every must be at least 1 (one row every N samples)".into());
    }
    // One writer per output folder: a second simulate into it is refused.
    let _lock = dualvd::offline::files::claim_output_dir(&out)?;
    let opts = SimulationOptions {
        law: law.into(),
        scenario,
        gains: gains.unwrap_or_else(|| cfg.control.gains.clone()),
        duration_s,
        telemetry_every,
        out_dir: Some(out.clone()),
        keep_records: false,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    eprintln!(
        "dualvd: SIMULATION (simulated plant, no hardware): {} / {} / gains {} for {:.1} s at {} Hz",
        opts.law.name(),
        scenario.name(),
        opts.gains,
        opts.duration_s,
        cfg.control.rate_hz
    );
    let result = run_simulation(&cfg, &opts)?;
    let m = &result.metrics;
    println!(
        "{} {} {}: RMS_exy {:.4} mm, RMS_eθ {:.4} deg, E {:.4e} N·m (summed at {} Hz), mean |τ| {:.3} N·m, m̂ {:.3} kg, Î {:.5} kg·m², {:.0}× real time",
        m.law,
        m.scenario,
        m.gains,
        m.rms_exy_mm,
        m.rms_etheta_deg,
        m.energy_nm,
        m.energy_summed_at_hz,
        m.mean_abs_torque_nm,
        m.m_tp_hat_final,
        m.i_tp_hat_final,
        m.realtime_factor
    );
    println!(
        "wrote {}/telemetry.csv and {}/metrics.json",
        out.display(),
        out.display()
    );
    Ok(())
}

fn compare(
    duration: Option<f64>,
    config: Option<PathBuf>,
    jobs: Option<usize>,
    keep_telemetry: bool,
    out: PathBuf,
) -> Result<(), String> {
    let cfg = load_config(config.as_ref())?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let duration_s = match duration {
        Some(d) => dualvd::setup::check_duration_s(d, cfg.control.rate_hz)?,
        None => trajectory.duration_s(),
    };
    let jobs = match jobs {
        Some(j) if (1..=MAX_JOBS).contains(&j) => j,
        Some(j) => {
            return Err(format!(
                "--jobs = {j} is out of range: allowed 1 to {MAX_JOBS} parallel runs"
            ));
        }
        None => std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
    };
    let _lock = dualvd::offline::files::claim_output_dir(&out)?;
    let opts = dualvd::offline::compare::CompareOptions {
        duration_s,
        out_dir: out,
        jobs,
        telemetry_every: 10,
        keep_telemetry,
    };
    let report = dualvd::offline::compare::run_compare(&cfg, &opts)?;
    println!(
        "wrote {} (SIMULATION: simulated plant, no hardware)",
        report.display()
    );
    Ok(())
}

/// The most parallel runs `compare` starts.
const MAX_JOBS: usize = 256;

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

fn run(command: Command, stop: std::sync::Arc<dualvd::rt::StopRequests>) -> Result<u8, String> {
    if let Command::Emulate {
        iface,
        config,
        scenario,
        start_pose,
        control,
    } = command
    {
        let cfg = load_config(config.as_ref())?;
        #[cfg(target_os = "linux")]
        {
            dualvd::can_cmd::emulate(
                &cfg,
                &iface,
                scenario,
                parse_pose(&start_pose)?,
                control,
                stop,
            )?;
            return Ok(0);
        }
        #[cfg(not(target_os = "linux"))]
        {
            let _ = (cfg, iface, scenario, start_pose, control, stop);
            return Err("the CAN emulator needs Linux (SocketCAN)".into());
        }
    }
    let Command::Run {
        config,
        drive,
        law,
        gains,
        scenario,
        duration,
        no_rt,
        mock_start_pose,
        time_base,
        iface,
        inject_fault,
        out,
    } = command
    else {
        return Err("not a run command".into());
    };
    let cfg = load_config(config.as_ref())?;
    let opts = dualvd::run_cmd::RunOptions {
        law: law.map(Into::into),
        gains,
        scenario,
        duration_s: duration,
        out_dir: out,
        no_rt,
        mock_start_pose: parse_pose(&mock_start_pose)?,
        inject: inject_fault
            .as_deref()
            .map(dualvd::run_cmd::InjectedFault::parse)
            .transpose()?,
        cycle_time: time_base == TimeBase::Cycles,
    };
    match drive {
        DriveKind::Mock => dualvd::run_cmd::run_mock(&cfg, &opts, stop),
        #[cfg(target_os = "linux")]
        DriveKind::Can => dualvd::can_cmd::run_can(&cfg, &opts, iface.as_deref(), stop),
        #[cfg(not(target_os = "linux"))]
        DriveKind::Can => {
            let _ = iface;
            Err("the CAN backend needs Linux (SocketCAN)".into())
        }
    }
}
