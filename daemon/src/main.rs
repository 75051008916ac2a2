//! `dualvd`: the dualv daemon's command line.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use dualv_config::Config;
use dualv_controller::LawKind;
use dualv_lab::SimulationOptions;
use dualv_runtime::setup::Scenario;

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
        /// Also write OUT/telemetry.mcap (the same rows as telemetry.csv, docs/telemetry.md).
        #[arg(long)]
        mcap: bool,
        /// Stream the run live (Foxglove WebSocket on telemetry.live.address, whether or
        /// not [telemetry.live] is enabled).
        #[arg(long)]
        live: bool,
        /// With --live: keep the simulated time to the wall clock, so it can be watched
        /// (without it the simulation runs as fast as it can; a slow client drops).
        #[arg(long, requires = "live")]
        paced: bool,
        /// Runs differing in the encoder noise's seed and a small start offset
        /// (plant.start_offset_mm / _deg), in parallel: metrics.json gains every seed's
        /// criteria and their mean, sd, min and max; telemetry is seed 0's only.
        #[arg(long, default_value_t = 1)]
        seeds: u32,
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
        /// Shift every position actual value by `a,b,c,d` increments (an uncalibrated
        /// robot, for testing `dualvd calibrate` and the start-up encoder check).
        #[arg(long, default_value = "0,0,0,0", allow_hyphen_values = true)]
        encoder_offset_counts: String,
        /// 0x1017 (heartbeat producer time, ms) of the emulated drives at power on and
        /// after an NMT reset, before the master writes its own; 0 = off (CiA 301 default).
        #[arg(long, default_value_t = 0)]
        heartbeat_default_ms: u16,
    },
    /// Joint calibration of the CAN drives: with the plate held at a known pose (a
    /// fixture at O by default), bring the drives up WITHOUT enabling them (no torque,
    /// encoders only), average the encoders and print the `[can] joint_offset_rad`
    /// snippet that makes the measured joints equal IK(pose).
    Calibrate {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Only `can` (the mock drive has nothing to calibrate).
        #[arg(long, value_enum, default_value = "can")]
        drive: DriveKind,
        /// CAN interface (default: can.interface).
        #[arg(long)]
        iface: Option<String>,
        /// The pose the plate is held at, `x_m,y_m,theta_deg`.
        #[arg(long, default_value = "0,0,0", allow_hyphen_values = true)]
        pose: String,
        /// Encoder samples averaged (one per bring-up period, 5 ms).
        #[arg(long, default_value_t = 200)]
        samples: usize,
        /// Also write the snippet to this file.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The service: the control loop runs continuously from start, Idle with torque off,
    /// and the robot moves only on a command from `dualvd ctl` (or the socket protocol,
    /// docs/control-protocol.md). Each `run` is recorded under STATE_DIR/runs/.
    Serve {
        #[arg(long)]
        config: Option<PathBuf>,
        /// `mock`: the simulated plant advanced in real time (no hardware). `can`: CiA 402
        /// drives over SocketCAN, brought up at start (torque off), enabled on command.
        #[arg(long, value_enum, default_value = "mock")]
        drive: DriveKind,
        /// CAN drive only: the SocketCAN interface (default: can.interface).
        #[arg(long)]
        iface: Option<String>,
        /// `wall`: the references follow the wall clock (real drives). `cycles`: they
        /// advance one period per executed cycle, for emulated drives on a host that
        /// cannot keep real time (the mock drive always runs this way).
        #[arg(long, value_enum, default_value = "wall")]
        time_base: TimeBase,
        /// Plant scenario of the mock drive.
        #[arg(long, value_enum, default_value = "nominal")]
        scenario: Scenario,
        /// The law and gain set the service starts with (default: the configuration's).
        #[arg(long, value_enum)]
        law: Option<Law>,
        #[arg(long)]
        gains: Option<String>,
        /// The command socket (mode 0660, group dualv).
        #[arg(long, default_value = dualvd::serve::DEFAULT_SOCKET)]
        socket: PathBuf,
        /// Experiments (runs/), the rolling telemetry log (telemetry/), rt-stats.json.
        #[arg(long, default_value = dualvd::serve::DEFAULT_STATE_DIR)]
        state_dir: PathBuf,
        /// Run without SCHED_FIFO and locked memory (development only; warns loudly).
        #[arg(long)]
        no_rt: bool,
        /// Mock drive only: the pose the simulated plate starts from, `x_m,y_m,theta_deg`.
        #[arg(long, default_value = "0.01,-0.02,5")]
        mock_start_pose: String,
        /// Size of one rolling-log segment (KiB) and how many old segments are kept.
        #[arg(long, default_value_t = 16 * 1024)]
        rolling_segment_kib: u64,
        #[arg(long, default_value_t = 3)]
        rolling_segments: u32,
    },
    /// Command a running `dualvd serve`. Exit status 0 done, 2 refused, 1 no daemon.
    Ctl {
        #[arg(long, default_value = dualvd::serve::DEFAULT_SOCKET)]
        socket: PathBuf,
        /// Print the daemon's reply as one JSON object (before or after the command).
        #[arg(long, global = true)]
        json: bool,
        #[command(subcommand)]
        command: CtlCmd,
    },
    /// Recorded experiments (serve's STATE_DIR/runs/*) and simulated runs (simulate's
    /// output folders) side by side: OUT/report.md and OUT/report.json.
    Report {
        #[arg(long)]
        out: PathBuf,
        /// Folders holding a metrics.json.
        #[arg(required = true)]
        folders: Vec<PathBuf>,
    },
    /// Batch least-squares identification of the plate's lumped mass and inertia, the
    /// crank inertia, friction and cogging from logged runs (telemetry.csv):
    /// OUT/identify.json, model.toml, report.md, residual.png (docs/identification.md).
    Identify {
        /// Run folders holding a telemetry.csv (simulate, run or serve experiments).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        #[arg(long)]
        config: Option<PathBuf>,
        /// Cut-off of the zero-phase low-pass on positions and torques (Hz).
        #[arg(long, default_value_t = 25.0)]
        cutoff_hz: f64,
        /// Actuation delay in control periods (default: plant.actuation_delay_periods).
        #[arg(long)]
        delay_periods: Option<u32>,
        /// ε of the Coulomb model tanh(q̇/ε), 0 = sign (default: plant.coulomb_smoothing_rad_s).
        #[arg(long)]
        coulomb_smoothing: Option<f64>,
        /// Cogging periods per revolution N (default: plant.cogging_periods_per_rev).
        #[arg(long)]
        cogging_periods: Option<u32>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Convert a recording: `FILE.mcap --csv` gives the columns of telemetry.csv back,
    /// `FILE.csv --mcap` an MCAP file (what the CSV lacks is 0 or unknown:
    /// docs/telemetry.md).
    Export {
        /// A telemetry.mcap, or a telemetry.csv of run, serve or simulate.
        file: PathBuf,
        /// MCAP → CSV.
        #[arg(long, conflicts_with = "mcap", required_unless_present = "mcap")]
        csv: bool,
        /// CSV → MCAP.
        #[arg(long)]
        mcap: bool,
        /// Output file (default: FILE with the other extension; never overwritten then).
        #[arg(short, long)]
        out: Option<PathBuf>,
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
        /// Also keep each run's telemetry.csv and metrics.json under OUT/runs/ (seed 0).
        #[arg(long)]
        keep_telemetry: bool,
        /// Runs per law, scenario and gain set, differing in the encoder noise's seed and
        /// a small start offset; the tables show mean ± sd, the expectations are judged
        /// on the means.
        #[arg(long, default_value_t = DEFAULT_COMPARE_SEEDS)]
        seeds: u32,
        /// Skip the sweep of the encoder-noise amplitude (payload scenario).
        #[arg(long)]
        no_noise_sweep: bool,
        #[arg(long)]
        out: PathBuf,
    },
    /// Search a gain set for a law (CMA-ES, stability-constrained) on the simulated
    /// plant: OUT/best.toml, report.md, convergence.png, tune.json (docs/tuning.md).
    Tune(dualv_lab::tune::TuneArgs),
}

/// `dualvd ctl` commands.
#[derive(Debug, Subcommand)]
enum CtlCmd {
    /// State, fault, pose, torques, law, Θ̂, cycle statistics, the current experiment.
    Status {
        /// Refresh once a second.
        #[arg(long)]
        watch: bool,
    },
    /// Drives to operation enabled; hold the measured pose.
    Enable,
    /// Ramp the torque to zero and disable the drives (from Holding).
    Disable,
    /// Brake any motion to rest and hold there.
    Hold,
    /// A quintic move from the held pose to X_M Y_M THETA_DEG.
    #[command(allow_negative_numbers = true)]
    MoveTo {
        #[arg(value_parser = finite_f64)]
        x_m: f64,
        #[arg(value_parser = finite_f64)]
        y_m: f64,
        #[arg(value_parser = finite_f64)]
        theta_deg: f64,
        /// Seconds, in [0.05, 60] (the range of trajectory.move_duration_s; default: the
        /// approach speeds of [realtime]).
        #[arg(long, value_parser = finite_f64)]
        duration: Option<f64>,
    },
    /// One experiment: approach, trajectory, back to Holding; recorded in its own folder.
    Run {
        #[arg(long, value_enum)]
        law: Option<Law>,
        #[arg(long)]
        gains: Option<String>,
        #[arg(long)]
        cycles: Option<u32>,
        /// A TOML file with a [trajectory] section (default: the configuration's). `ctl`
        /// reads it and sends its text (at most 32 KiB); the daemon opens no path.
        #[arg(long)]
        trajectory: Option<PathBuf>,
    },
    /// Brake the motion to rest and hold (ends an experiment as `stopped`).
    Stop,
    /// Zero torque and drives disabled in the next period; Fault until fault-reset.
    Estop,
    /// Leave Fault, to Idle (never to motion).
    FaultReset,
    /// Bring a plate just outside the workspace box back in: reset, enable, hold, a slow
    /// move into the box, Holding. Without --confirm it only says what it would do.
    Recover {
        #[arg(long)]
        confirm: bool,
    },
    /// The recorded experiments.
    Runs,
}

/// A number that must be finite (`nan`, `inf` are refused by `ctl` itself, naming the
/// argument, rather than sent as JSON `null`).
fn finite_f64(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err("not a finite number".into()),
        Err(e) => Err(format!("not a number ({e})")),
    }
}

fn ctl(socket: &std::path::Path, json: bool, command: CtlCmd) -> ExitCode {
    use dualvd::serve::ctl::CtlCommand as C;
    let command = match command {
        CtlCmd::Status { watch } => C::Status { watch },
        CtlCmd::Enable => C::Enable,
        CtlCmd::Disable => C::Disable,
        CtlCmd::Hold => C::Hold,
        CtlCmd::MoveTo {
            x_m,
            y_m,
            theta_deg,
            duration,
        } => C::MoveTo {
            x_m,
            y_m,
            theta_deg,
            duration_s: duration,
        },
        CtlCmd::Run {
            law,
            gains,
            cycles,
            trajectory,
        } => C::Run {
            law: law.map(|l| LawKind::from(l).name().to_owned()),
            gains,
            cycles,
            trajectory,
        },
        CtlCmd::Stop => C::Stop,
        CtlCmd::Estop => C::Estop,
        CtlCmd::FaultReset => C::FaultReset,
        CtlCmd::Recover { confirm } => C::Recover { confirm },
        CtlCmd::Runs => C::Runs,
    };
    ExitCode::from(dualvd::serve::ctl::run(socket, json, &command))
}

/// Load and fully validate (syntax, ranges, trajectory, stability) the given file or the
/// embedded default.
fn load_config(path: Option<&PathBuf>) -> Result<Config, String> {
    Config::load_or_default(path.map(PathBuf::as_path))
        .map(|(cfg, _)| cfg)
        .map_err(|e| e.to_string())
}

/// Subcommands that drive hardware (or its emulation) and stop in a controlled way.
const CONTROLLED_STOP_COMMANDS: [&str; 3] = ["run", "emulate", "serve"];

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
        match dualv_runtime::rt::install_stop_handler() {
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
    if let Command::Ctl {
        socket,
        json,
        command,
    } = cli.command
    {
        return ctl(&socket, json, command);
    }
    if matches!(
        cli.command,
        Command::Run { .. } | Command::Emulate { .. } | Command::Serve { .. }
    ) {
        // Logging before any real-time thread exists.
        dualv_runtime::rt::logging::init_logging("info");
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
        return dualvd::check::run(file.as_deref());
    }
    let result = match cli.command {
        command @ Command::Simulate { .. } => simulate(command),
        Command::Compare {
            duration,
            config,
            jobs,
            keep_telemetry,
            seeds,
            no_noise_sweep,
            out,
        } => compare(
            duration,
            config,
            jobs,
            CompareRuns {
                keep_telemetry,
                seeds,
                noise_sweep: !no_noise_sweep,
            },
            out,
        ),
        Command::Export {
            file,
            csv,
            mcap: _,
            out,
        } => {
            let to = if csv {
                dualv_lab::export::ExportTo::Csv
            } else {
                dualv_lab::export::ExportTo::Mcap
            };
            dualv_lab::export::export(&file, to, out.as_deref())
                .map(|p| println!("wrote {}", p.display()))
        }
        Command::Tune(args) => dualv_lab::tune::run_cli(&args),
        Command::Report { out, folders } => {
            dualv_lab::report::run_report(&folders, &out).map(|p| println!("wrote {}", p.display()))
        }
        Command::Identify {
            runs,
            config,
            cutoff_hz,
            delay_periods,
            coulomb_smoothing,
            cogging_periods,
            out,
        } => identify(
            runs,
            config,
            cutoff_hz,
            (delay_periods, coulomb_smoothing, cogging_periods),
            out,
        ),
        Command::Run { .. }
        | Command::CheckConfig { .. }
        | Command::Emulate { .. }
        | Command::Serve { .. }
        | Command::Ctl { .. } => Err("handled above".into()),
        Command::Calibrate {
            config,
            drive,
            iface,
            pose,
            samples,
            out,
        } => calibrate(config, drive, iface, &pose, samples, out),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("dualvd: error: {message}");
            ExitCode::from(2)
        }
    }
}

fn simulate(command: Command) -> Result<(), String> {
    let Command::Simulate {
        law,
        scenario,
        gains,
        duration,
        config,
        telemetry_every,
        mcap,
        live,
        paced,
        seeds,
        out,
    } = command
    else {
        return Err("not a simulate command".into());
    };
    let seeds = dualv_lab::simulate::check_seeds(seeds)?;
    let cfg = load_config(config.as_ref())?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let duration_s = match duration {
        Some(d) => dualv_runtime::setup::check_duration_s(d, cfg.control.rate_hz)?,
        None => trajectory.duration_s(),
    };
    if telemetry_every == 0 {
        return Err("--telemetry-every must be at least 1 (one row every N samples)".into());
    }
    // One writer per output folder: a second simulate into it is refused.
    let _lock = dualv_runtime::fsutil::claim_output_dir(&out)?;
    let opts = SimulationOptions {
        law: law.into(),
        scenario,
        gains: gains.unwrap_or_else(|| cfg.control.gains.clone()),
        duration_s,
        telemetry_every,
        out_dir: Some(out.clone()),
        keep_records: false,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        mcap,
    };
    eprintln!(
        "dualvd: SIMULATION (simulated plant, no hardware): {} / {} / gains {} for {:.1} s at {} Hz",
        opts.law.name(),
        scenario.name(),
        opts.gains,
        opts.duration_s,
        cfg.control.rate_hz
    );
    let mut taps = dualv_runtime::telemetry::Taps::new();
    if live {
        // As `run` does: the stream's address, its clients' connects and ends, on stderr.
        dualv_runtime::rt::logging::init_logging("info");
    }
    if live
        && let Some(server) = dualv_runtime::telemetry::live::start_if_enabled(
            &cfg,
            true,
            dualv_runtime::telemetry::live::run_context(&cfg, "simulate", true, false),
        )?
    {
        taps.push(Box::new(server.feed()));
    }
    let jobs = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let all = dualv_lab::simulate::run_seeds(&cfg, &opts, seeds, jobs, &mut taps, paced)?;
    let m = &all.runs[0].metrics;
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
        "  Θ̂ over the last cycle: m̂ {:.3} kg (swing {:.3}, drift {} per cycle), Î {:.5} kg·m² (swing {:.5}, drift {} per cycle)",
        m.m_tp_hat_cycles.last_cycle_mean,
        m.m_tp_hat_cycles.last_cycle_swing,
        m.m_tp_hat_cycles
            .drift_per_cycle
            .map_or("–".to_owned(), |d| format!("{d:+.4}")),
        m.i_tp_hat_cycles.last_cycle_mean,
        m.i_tp_hat_cycles.last_cycle_swing,
        m.i_tp_hat_cycles
            .drift_per_cycle
            .map_or("–".to_owned(), |d| format!("{d:+.6}")),
    );
    if seeds > 1 {
        let s = &all.summary;
        println!(
            "over {seeds} seeds (mean ± sd [min, max]): RMS_exy {:.4} ± {:.4} [{:.4}, {:.4}] mm, RMS_eθ {:.4} ± {:.4} [{:.4}, {:.4}] deg, E {:.4e} ± {:.2e} N·m, m̂ last cycle {:.3} ± {:.3} kg",
            s.rms_exy_mm.mean,
            s.rms_exy_mm.sd,
            s.rms_exy_mm.min,
            s.rms_exy_mm.max,
            s.rms_etheta_deg.mean,
            s.rms_etheta_deg.sd,
            s.rms_etheta_deg.min,
            s.rms_etheta_deg.max,
            s.energy_nm.mean,
            s.energy_nm.sd,
            s.m_tp_hat_last_cycle_mean.mean,
            s.m_tp_hat_last_cycle_mean.sd,
        );
    }
    println!(
        "wrote {}/telemetry.csv{} (seed 0) and {}/metrics.json",
        out.display(),
        if mcap {
            format!(", {}/telemetry.mcap", out.display())
        } else {
            String::new()
        },
        out.display()
    );
    Ok(())
}

/// `compare`'s default `--seeds`: keeps the README's first command near a minute on two
/// cores (docs/simulation.md, "Seeds").
const DEFAULT_COMPARE_SEEDS: u32 = 3;

/// `compare`'s switches beside the duration, configuration and threads.
struct CompareRuns {
    keep_telemetry: bool,
    seeds: u32,
    noise_sweep: bool,
}

fn compare(
    duration: Option<f64>,
    config: Option<PathBuf>,
    jobs: Option<usize>,
    runs: CompareRuns,
    out: PathBuf,
) -> Result<(), String> {
    let seeds = dualv_lab::simulate::check_seeds(runs.seeds)?;
    let cfg = load_config(config.as_ref())?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let duration_s = match duration {
        Some(d) => dualv_runtime::setup::check_duration_s(d, cfg.control.rate_hz)?,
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
    let _lock = dualv_runtime::fsutil::claim_output_dir(&out)?;
    let opts = dualv_lab::compare::CompareOptions {
        duration_s,
        out_dir: out,
        jobs,
        telemetry_every: 10,
        keep_telemetry: runs.keep_telemetry,
        seeds,
        noise_sweep: runs.noise_sweep,
    };
    let report = dualv_lab::compare::run_compare(&cfg, &opts)?;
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

fn run(
    command: Command,
    stop: std::sync::Arc<dualv_runtime::rt::StopRequests>,
) -> Result<u8, String> {
    if let Command::Serve { .. } = command {
        return serve(command, stop);
    }
    if let Command::Emulate {
        iface,
        config,
        scenario,
        start_pose,
        control,
        encoder_offset_counts,
        heartbeat_default_ms,
    } = command
    {
        let cfg = load_config(config.as_ref())?;
        #[cfg(all(target_os = "linux", feature = "emulator"))]
        {
            dualvd::can_cmd::emulate(
                &cfg,
                &iface,
                scenario,
                parse_pose(&start_pose)?,
                control,
                dualvd::can_cmd::EmulatedDrives {
                    start_offset_increments: dualvd::calibrate::parse_counts(
                        &encoder_offset_counts,
                    )?,
                    heartbeat_producer_default_ms: heartbeat_default_ms,
                },
                stop,
            )?;
            return Ok(0);
        }
        #[cfg(not(all(target_os = "linux", feature = "emulator")))]
        {
            let _ = (
                cfg,
                iface,
                scenario,
                start_pose,
                control,
                encoder_offset_counts,
                heartbeat_default_ms,
                stop,
            );
            return Err(if cfg!(target_os = "linux") {
                "this dualvd was built without the CAN emulator (cargo feature `emulator`)".into()
            } else {
                "the CAN emulator needs Linux (SocketCAN)".into()
            });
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
    let opts = dualvd::run::RunOptions {
        law: law.map(Into::into),
        gains,
        scenario,
        duration_s: duration,
        out_dir: out,
        no_rt,
        mock_start_pose: parse_pose(&mock_start_pose)?,
        inject: inject_fault
            .as_deref()
            .map(dualvd::run::InjectedFault::parse)
            .transpose()?,
        cycle_time: time_base == TimeBase::Cycles,
    };
    match drive {
        DriveKind::Mock => dualvd::run::run_mock(&cfg, &opts, stop),
        #[cfg(target_os = "linux")]
        DriveKind::Can => dualvd::can_cmd::run_can(&cfg, &opts, iface.as_deref(), stop),
        #[cfg(not(target_os = "linux"))]
        DriveKind::Can => {
            let _ = iface;
            Err("the CAN backend needs Linux (SocketCAN)".into())
        }
    }
}

fn serve(
    command: Command,
    stop: std::sync::Arc<dualv_runtime::rt::StopRequests>,
) -> Result<u8, String> {
    let Command::Serve {
        config,
        drive,
        iface,
        time_base,
        scenario,
        law,
        gains,
        socket,
        state_dir,
        no_rt,
        mock_start_pose,
        rolling_segment_kib,
        rolling_segments,
    } = command
    else {
        return Err("not a serve command".into());
    };
    let cfg = load_config(config.as_ref())?;
    let text = match &config {
        Some(path) => std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?,
        None => dualv_config::EMBEDDED_TOML.to_owned(),
    };
    let opts = dualvd::serve::ServeOptions {
        law: law.map(Into::into),
        gains,
        scenario,
        socket,
        state_dir,
        no_rt,
        mock_start_pose: parse_pose(&mock_start_pose)?,
        rolling: dualvd::serve::experiments::RollingLimits {
            segment_bytes: rolling_segment_kib.max(1) * 1024,
            segments: rolling_segments,
        },
        cycle_time: time_base == TimeBase::Cycles,
    };
    match drive {
        DriveKind::Mock => dualvd::serve::serve_mock(&cfg, &text, &opts, stop),
        #[cfg(target_os = "linux")]
        DriveKind::Can => dualvd::can_cmd::serve_can(&cfg, &text, &opts, iface.as_deref(), stop),
        #[cfg(not(target_os = "linux"))]
        DriveKind::Can => {
            let _ = iface;
            Err("the CAN backend needs Linux (SocketCAN)".into())
        }
    }
}

fn identify(
    runs: Vec<PathBuf>,
    config: Option<PathBuf>,
    cutoff_hz: f64,
    (delay, smoothing, cogging): (Option<u32>, Option<f64>, Option<u32>),
    out: PathBuf,
) -> Result<(), String> {
    let cfg = load_config(config.as_ref())?;
    let mut settings = dualv_lab::identify::Settings::from_config(&cfg);
    settings.cutoff_hz = cutoff_hz;
    if let Some(d) = delay {
        settings.delay_periods = f64::from(d);
    }
    if let Some(e) = smoothing {
        if !(e >= 0.0 && e.is_finite()) {
            return Err(format!("--coulomb-smoothing must be >= 0 rad/s, got {e}"));
        }
        settings.choices.coulomb_smoothing_rad_s = e;
    }
    if let Some(n) = cogging {
        settings.choices.cogging_periods_per_rev = f64::from(n);
    }
    // run_identify claims `out` once there is a result to write in it.
    let opts = dualv_lab::identify::IdentifyOptions {
        runs,
        out,
        settings,
    };
    let (r, written) = dualv_lab::identify::run_identify(&cfg, &opts)?;
    let show = |name: &str| {
        r.estimate(name)
            .map_or("?".to_string(), |e| match (e.value, e.std_error) {
                (Some(v), Some(se)) => format!("{v:.5} ± {se:.1e}"),
                _ => "not identifiable".into(),
            })
    };
    println!(
        "m_tp {} kg, I_tp {} kg·m², I_a {} kg·m², condition number {:.1}, {} samples",
        show("m_tp_kg"),
        show("i_tp_kgm2"),
        show("crank_inertia_kgm2"),
        r.condition_number,
        r.samples
    );
    for p in written {
        println!("wrote {}", p.display());
    }
    Ok(())
}

fn calibrate(
    config: Option<PathBuf>,
    drive: DriveKind,
    iface: Option<String>,
    pose: &str,
    samples: usize,
    out: Option<PathBuf>,
) -> Result<(), String> {
    if drive != DriveKind::Can {
        return Err("calibrate needs --drive can (the mock drive has no encoder offsets)".into());
    }
    let cfg = load_config(config.as_ref())?;
    let pose = parse_pose(pose)?;
    #[cfg(target_os = "linux")]
    {
        let opts = dualvd::calibrate::CalibrateOptions {
            pose,
            samples,
            out,
            interface: iface,
        };
        dualvd::calibrate::calibrate(&cfg, &opts).map(|_| ())
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (cfg, pose, samples, out, iface);
        Err("the CAN backend needs Linux (SocketCAN)".into())
    }
}
