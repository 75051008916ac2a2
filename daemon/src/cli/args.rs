//! One `Args` struct per subcommand: the flags, their defaults and their help. What each
//! command does with them is in `robot.rs` and `lab.rs`.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use dualv_controller::LawKind;
use dualv_runtime::setup::Scenario;

/// The law names of the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Law {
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
pub enum TimeBase {
    Wall,
    Cycles,
}

/// Which drive backend `run` uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DriveKind {
    /// The loopback drive on the simulated plant.
    Mock,
    /// CiA 402 drives over SocketCAN (the `[can]` section of the configuration).
    Can,
}

#[derive(Debug, Args)]
pub struct CheckConfigArgs {
    /// The TOML file.
    pub file: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// `mock`: the simulated plant advanced in real time (no hardware).
    #[arg(long, value_enum, default_value = "mock")]
    pub drive: DriveKind,
    #[arg(long, value_enum)]
    pub law: Option<Law>,
    #[arg(long)]
    pub gains: Option<String>,
    /// Plant scenario of the mock drive.
    #[arg(long, value_enum, default_value = "nominal")]
    pub scenario: Scenario,
    /// Seconds of trajectory (default: the configured cycles).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Run without SCHED_FIFO and locked memory (development only; warns loudly).
    #[arg(long)]
    pub no_rt: bool,
    /// Mock drive only: the pose the simulated plate starts from, `x_m,y_m,theta_deg`.
    #[arg(long, default_value = "0.01,-0.02,5")]
    pub mock_start_pose: String,
    /// `wall`: the reference follows the wall clock (real drives). `cycles`: it advances
    /// one period per executed cycle, for emulated drives on a host that cannot keep
    /// real time (the mock drive always runs this way).
    #[arg(long, value_enum, default_value = "wall")]
    pub time_base: TimeBase,
    /// CAN drive only: the SocketCAN interface (default: can.interface).
    #[arg(long)]
    pub iface: Option<String>,
    /// Mock drive only, for tests: inject a fault, `KIND@SECONDS` with KIND one of
    /// drive-fault, encoder-jump, nan-torque, silent, torque-loss (cargo feature
    /// `fault-injection`).
    #[arg(long)]
    pub inject_fault: Option<String>,
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct EmulateArgs {
    /// The CAN interface, e.g. vcan0.
    #[arg(long)]
    pub iface: String,
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "nominal")]
    pub scenario: Scenario,
    /// Where the simulated plate starts, `x_m,y_m,theta_deg`.
    #[arg(long, default_value = "0.01,-0.02,5")]
    pub start_pose: String,
    /// A FIFO to inject faults through, one command per line: `emcy NODE CODE`,
    /// `silent NODE`, `resume NODE`, `bus-off`, `bus-on` (created if missing).
    #[arg(long)]
    pub control: Option<PathBuf>,
    /// Shift every position actual value by `a,b,c,d` increments (an uncalibrated
    /// robot, for testing `dualvd calibrate` and the start-up encoder check).
    #[arg(long, default_value = "0,0,0,0", allow_hyphen_values = true)]
    pub encoder_offset_counts: String,
    /// 0x1017 (heartbeat producer time, ms) of the emulated drives at power on and
    /// after an NMT reset, before the master writes its own; 0 = off (CiA 301 default).
    #[arg(long, default_value_t = 0)]
    pub heartbeat_default_ms: u16,
}

#[derive(Debug, Args)]
pub struct CalibrateArgs {
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Only `can` (the mock drive has nothing to calibrate).
    #[arg(long, value_enum, default_value = "can")]
    pub drive: DriveKind,
    /// CAN interface (default: can.interface).
    #[arg(long)]
    pub iface: Option<String>,
    /// The pose the plate is held at, `x_m,y_m,theta_deg`.
    #[arg(long, default_value = "0,0,0", allow_hyphen_values = true)]
    pub pose: String,
    /// Encoder samples averaged (one per bring-up period, 5 ms).
    #[arg(long, default_value_t = 200)]
    pub samples: usize,
    /// Also write the snippet to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct ServeArgs {
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// `mock`: the simulated plant advanced in real time (no hardware). `can`: CiA 402
    /// drives over SocketCAN, brought up at start (torque off), enabled on command.
    #[arg(long, value_enum, default_value = "mock")]
    pub drive: DriveKind,
    /// CAN drive only: the SocketCAN interface (default: can.interface).
    #[arg(long)]
    pub iface: Option<String>,
    /// `wall`: the references follow the wall clock (real drives). `cycles`: they
    /// advance one period per executed cycle, for emulated drives on a host that
    /// cannot keep real time (the mock drive always runs this way).
    #[arg(long, value_enum, default_value = "wall")]
    pub time_base: TimeBase,
    /// Plant scenario of the mock drive.
    #[arg(long, value_enum, default_value = "nominal")]
    pub scenario: Scenario,
    /// The law and gain set the service starts with (default: the configuration's).
    #[arg(long, value_enum)]
    pub law: Option<Law>,
    #[arg(long)]
    pub gains: Option<String>,
    /// The command socket (mode 0660, group dualv).
    #[arg(long, default_value = dualvd::serve::DEFAULT_SOCKET)]
    pub socket: PathBuf,
    /// Experiments (runs/), the rolling telemetry log (telemetry/), rt-stats.json.
    #[arg(long, default_value = dualvd::serve::DEFAULT_STATE_DIR)]
    pub state_dir: PathBuf,
    /// Run without SCHED_FIFO and locked memory (development only; warns loudly).
    #[arg(long)]
    pub no_rt: bool,
    /// Mock drive only: the pose the simulated plate starts from, `x_m,y_m,theta_deg`.
    #[arg(long, default_value = "0.01,-0.02,5")]
    pub mock_start_pose: String,
    /// Size of one rolling-log segment (KiB) and how many old segments are kept.
    #[arg(long, default_value_t = 16 * 1024)]
    pub rolling_segment_kib: u64,
    #[arg(long, default_value_t = 3)]
    pub rolling_segments: u32,
}

#[derive(Debug, Args)]
pub struct CtlArgs {
    #[arg(long, default_value = dualvd::serve::DEFAULT_SOCKET)]
    pub socket: PathBuf,
    /// Print the daemon's reply as one JSON object (before or after the command).
    #[arg(long, global = true)]
    pub json: bool,
    #[command(subcommand)]
    pub command: dualvd::serve::ctl::CtlCommand,
}

#[cfg(feature = "lab")]
pub use lab_args::*;

/// The lab's flags (cargo feature `lab`).
#[cfg(feature = "lab")]
mod lab_args {
    use super::*;

    #[derive(Debug, Args)]
    pub struct SimulateArgs {
        #[arg(long, value_enum, default_value = "rise-adaptive")]
        pub law: Law,
        #[arg(long, value_enum, default_value = "nominal")]
        pub scenario: Scenario,
        /// A gain set of the configuration (default: control.gains).
        #[arg(long)]
        pub gains: Option<String>,
        /// Seconds to simulate (default: the configured trajectory cycles).
        #[arg(long)]
        pub duration: Option<f64>,
        /// Configuration file (default: the embedded dual-v.toml).
        #[arg(long)]
        pub config: Option<PathBuf>,
        /// One telemetry row every N control samples (default: 10).
        #[arg(long, default_value_t = 10)]
        pub telemetry_every: u32,
        /// Also write OUT/telemetry.mcap (the same rows as telemetry.csv, docs/telemetry.md).
        #[arg(long)]
        pub mcap: bool,
        /// Stream the run live (Foxglove WebSocket on telemetry.live.address, whether or
        /// not [telemetry.live] is enabled).
        #[arg(long)]
        pub live: bool,
        /// With --live: keep the simulated time to the wall clock, so it can be watched
        /// (without it the simulation runs as fast as it can; a slow client drops).
        #[arg(long, requires = "live")]
        pub paced: bool,
        /// Runs differing in the encoder noise's seed and a small start offset
        /// (plant.start_offset_mm / _deg), in parallel: metrics.json gains every seed's
        /// criteria and their mean, sd, min and max; telemetry is seed 0's only.
        #[arg(long, default_value_t = 1)]
        pub seeds: u32,
        #[arg(long)]
        pub out: PathBuf,
    }

    #[derive(Debug, Args)]
    pub struct ReportArgs {
        #[arg(long)]
        pub out: PathBuf,
        /// Folders holding a metrics.json.
        #[arg(required = true)]
        pub folders: Vec<PathBuf>,
    }

    #[derive(Debug, Args)]
    pub struct IdentifyArgs {
        /// Run folders holding a telemetry.csv (simulate, run or serve experiments).
        #[arg(required = true)]
        pub runs: Vec<PathBuf>,
        #[arg(long)]
        pub config: Option<PathBuf>,
        /// Cut-off of the zero-phase low-pass on positions and torques (Hz).
        #[arg(long, default_value_t = 25.0)]
        pub cutoff_hz: f64,
        /// Actuation delay in control periods (default: plant.actuation_delay_periods).
        #[arg(long)]
        pub delay_periods: Option<u32>,
        /// ε of the Coulomb model tanh(q̇/ε), 0 = sign (default: plant.coulomb_smoothing_rad_s).
        #[arg(long)]
        pub coulomb_smoothing: Option<f64>,
        /// Cogging periods per revolution N (default: plant.cogging_periods_per_rev).
        #[arg(long)]
        pub cogging_periods: Option<u32>,
        #[arg(long)]
        pub out: PathBuf,
    }

    #[derive(Debug, Args)]
    pub struct ExportArgs {
        /// A telemetry.mcap, or a telemetry.csv of run, serve or simulate.
        pub file: PathBuf,
        /// MCAP → CSV.
        #[arg(long, conflicts_with = "mcap", required_unless_present = "mcap")]
        pub csv: bool,
        /// CSV → MCAP.
        #[arg(long)]
        pub mcap: bool,
        /// Output file (default: FILE with the other extension; never overwritten then).
        #[arg(short, long)]
        pub out: Option<PathBuf>,
    }

    /// `compare`'s default `--seeds`: keeps the README's first command near a minute on
    /// two cores (docs/simulation.md, "Seeds").
    pub const DEFAULT_COMPARE_SEEDS: u32 = 3;

    #[derive(Debug, Args)]
    pub struct CompareArgs {
        /// Seconds per run (default: the configured trajectory cycles, ~45 s).
        #[arg(long)]
        pub duration: Option<f64>,
        #[arg(long)]
        pub config: Option<PathBuf>,
        /// Parallel runs (default: the number of CPUs).
        #[arg(long)]
        pub jobs: Option<usize>,
        /// Also keep each run's telemetry.csv and metrics.json under OUT/runs/ (seed 0).
        #[arg(long)]
        pub keep_telemetry: bool,
        /// Runs per law, scenario and gain set, differing in the encoder noise's seed and
        /// a small start offset; the tables show mean ± sd, the expectations are judged
        /// on the means.
        #[arg(long, default_value_t = DEFAULT_COMPARE_SEEDS)]
        pub seeds: u32,
        /// Skip the sweep of the encoder-noise amplitude (payload scenario).
        #[arg(long)]
        pub no_noise_sweep: bool,
        #[arg(long)]
        pub out: PathBuf,
    }

    pub use dualv_lab::fit::FitPlantArgs;
    pub use dualv_lab::tune::TuneArgs;
}

#[cfg(not(feature = "lab"))]
pub use no_lab_args::*;

/// The service build (`--no-default-features`) has no lab: its subcommands still parse,
/// whatever their flags, so that they can be refused naming the missing feature.
#[cfg(not(feature = "lab"))]
mod no_lab_args {
    use super::*;

    /// The flags of a lab command in a build without the lab, kept unread.
    #[derive(Debug, Args)]
    pub struct WithoutLab {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
        pub ignored: Vec<String>,
    }

    pub type SimulateArgs = WithoutLab;
    pub type ReportArgs = WithoutLab;
    pub type IdentifyArgs = WithoutLab;
    pub type ExportArgs = WithoutLab;
    pub type CompareArgs = WithoutLab;
    pub type TuneArgs = WithoutLab;
    pub type FitPlantArgs = WithoutLab;
}
