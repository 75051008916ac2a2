//! `dualvd simulate`: one law, one scenario, one gain set on the simulated plant.
//!
//! The loop is the daemon's: `Drive::read`, then `ControlStep::period` (reference, law,
//! clamp, `Drive::write`), on the loopback drive, without the real-time scheduler. The plant
//! starts at rest at the trajectory's first pose; the criteria (eqs. 18–20) are
//! accumulated on every control sample.
//!
//! `--seeds N` ([`run_seeds`]) repeats the run N times, in parallel, with other encoder
//! noise and a small random start offset ([`SeedVariant`]), and summarises every
//! criterion over the seeds (mean, sample standard deviation, min, max).

use std::path::PathBuf;
use std::time::Instant;

use dualv_config::Config;
use dualv_controller::{Criteria, CriteriaSummary, LawKind, Pose};
use dualv_drivers::{Drive, LoopbackDrive, Plant};
use serde::Serialize;

use super::stats::{self, CycleAccumulator, CycleStats, Spread};
use dualv_runtime::control::{ControlStep, PeriodError, TelemetryRecord};
use dualv_runtime::fsutil::{AtomicFile, prepare_output_dir, write_atomic};
use dualv_runtime::rt::LogEnd;
use dualv_runtime::setup::{self, Scenario};
use dualv_runtime::telemetry::{McapRecording, RunContext, Taps, mcap_file};

/// What to simulate.
#[derive(Debug, Clone)]
pub struct SimulationOptions {
    pub law: LawKind,
    pub scenario: Scenario,
    pub gains: String,
    pub duration_s: f64,
    /// One telemetry row every N control samples.
    pub telemetry_every: u32,
    /// Where to write `telemetry.csv` and `metrics.json`; `None` keeps results in memory.
    pub out_dir: Option<PathBuf>,
    /// Keep every logged record in memory (for plots).
    pub keep_records: bool,
    /// Also write `telemetry.mcap` (the same rows; `out_dir` only). Off by default:
    /// `compare` runs many simulations.
    pub mcap: bool,
    pub progress: bool,
}

/// The most runs `--seeds` asks for.
pub const MAX_SEEDS: u32 = 1000;

/// A `--seeds N`, checked: 1 to [`MAX_SEEDS`].
pub fn check_seeds(seeds: u32) -> Result<u32, String> {
    if (1..=MAX_SEEDS).contains(&seeds) {
        Ok(seeds)
    } else {
        Err(format!(
            "--seeds = {seeds} is out of range: allowed 1 to {MAX_SEEDS} runs (1 = the configured plant.seed alone)"
        ))
    }
}

/// Which run of `--seeds N` a simulation is: index 0 is the configured `plant.seed` with
/// the plant starting exactly at the trajectory's first pose (the run of a plain
/// `simulate`); index k ≥ 1 has a seed derived from `plant.seed` and k, and starts
/// uniformly within ± `plant.start_offset_mm` / `_deg` of that pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SeedVariant {
    pub index: u32,
    pub plant_seed: u64,
    /// The plant's start pose minus the trajectory's first pose: x (mm), y (mm), θ (deg).
    pub start_offset_mm_mm_deg: [f64; 3],
}

impl SeedVariant {
    /// Run `index` of `--seeds N` on this configuration (deterministic).
    pub fn of(cfg: &Config, index: u32) -> Self {
        let plant_seed = stats::derived_seed(cfg.plant.seed, index);
        let start_offset_mm_mm_deg = if index == 0 {
            [0.0; 3]
        } else {
            let u = stats::unit_offsets(plant_seed);
            [
                u[0] * cfg.plant.start_offset_mm,
                u[1] * cfg.plant.start_offset_mm,
                u[2] * cfg.plant.start_offset_deg,
            ]
        };
        Self {
            index,
            plant_seed,
            start_offset_mm_mm_deg,
        }
    }

    /// `pose` moved by the start offset.
    pub fn offset(&self, pose: Pose) -> Pose {
        let [x_mm, y_mm, theta_deg] = self.start_offset_mm_mm_deg;
        pose + Pose::new(x_mm * 1e-3, y_mm * 1e-3, theta_deg.to_radians())
    }
}

/// What `metrics.json` says the plant was: the rigid-body model, or that model with
/// effects of a real robot switched on (`[plant]`'s drive, sensing, friction or joint
/// keys, e.g. the fitted twin of docs/fit-plant.md).
pub const PLANT_RIGID: &str = "simulated rigid-body Dual-V (loopback drive), not hardware";
pub const PLANT_WITH_EFFECTS: &str = "simulated Dual-V with effects of a real robot (compliance, play, drive, sensing or friction beyond Coulomb + viscous; loopback drive), not hardware";

/// What a JSON summary of runs on `cfg`'s plant says about its numbers.
pub fn simulated_note(cfg: &Config) -> &'static str {
    if plant_label(cfg) == PLANT_RIGID {
        "every number comes from the simulated rigid-body plant (loopback drive), not from hardware"
    } else {
        "every number comes from the simulated plant with effects of a real robot (loopback drive), not from hardware"
    }
}

/// [`PLANT_RIGID`] or [`PLANT_WITH_EFFECTS`] for `cfg`.
pub fn plant_label(cfg: &Config) -> &'static str {
    let p = setup::plant_params(cfg, Scenario::Nominal);
    let rigid = p.drive == dualv_drivers::DriveParams::OFF
        && p.sensing == dualv_drivers::SensingParams::OFF
        && p.friction == dualv_drivers::FrictionParams::OFF
        && p.joint == dualv_drivers::JointParams::OFF;
    if rigid {
        PLANT_RIGID
    } else {
        PLANT_WITH_EFFECTS
    }
}

/// `metrics.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    pub law: String,
    pub scenario: String,
    pub gains: String,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub samples: u64,
    pub telemetry_every: u32,
    pub rms_exy_mm: f64,
    pub rms_etheta_deg: f64,
    pub energy_nm: f64,
    /// E is summed over every control sample, i.e. at this rate.
    pub energy_summed_at_hz: f64,
    pub mean_abs_torque_nm: f64,
    pub peak_abs_torque_nm: f64,
    /// Per-period torque steps |τ_k − τ_(k−1)| over every axis after the first trajectory
    /// cycle (steady tracking), RMS and 99th percentile (N·m): chatter.
    pub torque_step_rms_nm: f64,
    pub torque_step_p99_nm: f64,
    /// The error envelopes (the paper's Figs. 4 and 7): largest |ex|, |ey| (mm), |eθ| (deg).
    pub peak_abs_ex_mm: f64,
    pub peak_abs_ey_mm: f64,
    pub peak_abs_etheta_deg: f64,
    /// Θ̂ at the last sample (a phase sample: Θ̂ swings within each cycle).
    pub m_tp_hat_final: f64,
    pub i_tp_hat_final: f64,
    /// Θ̂ over the trajectory's cycles: last complete cycle's mean and swing (max − min),
    /// and the change of the cycle mean between the last two cycles.
    pub m_tp_hat_cycles: CycleStats,
    pub i_tp_hat_cycles: CycleStats,
    pub m_tp_true_lumped: f64,
    pub i_tp_true_lumped: f64,
    /// The joint-loss parameters the law used at the end, per joint `[Fc, Fv, a, b]`
    /// (N·m, N·m·s/rad, N·m, N·m): the `[model]`'s, or their estimates when the gain set
    /// adapts them; absent when the model has none and nothing adapts them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint_losses_final: Option<[[f64; 4]; 4]>,
    /// The plant's truth in the same form (the cogging is `amplitude · sin(N q)`: b = 0).
    pub joint_losses_true: [[f64; 4]; 4],
    /// Largest |RISE integral| component at the end (N·m): boundedness.
    pub rise_integral_final_nm: f64,
    /// RMS_exy over the first and the last five trajectory cycles (at most half the run
    /// each), in mm: does the error grow?
    pub rms_exy_first_cycles_mm: f64,
    pub rms_exy_last_cycles_mm: f64,
    pub wall_s: f64,
    pub realtime_factor: f64,
    pub plant: &'static str,
    pub encoder_noise_model: &'static str,
    pub encoder_noise_counts: f64,
    /// Which run of `--seeds N` this is.
    pub seed: SeedVariant,
}

#[derive(Debug, Clone)]
pub struct SimulationResult {
    pub metrics: Metrics,
    pub records: Vec<TelemetryRecord>,
    pub summary: CriteriaSummary,
}

/// Run one simulation. Errors are messages for the user; nothing half-written is left.
/// The configured `plant.seed`, at the trajectory's first pose (seed 0 of `--seeds`).
pub fn run_simulation(cfg: &Config, opts: &SimulationOptions) -> Result<SimulationResult, String> {
    run_simulation_with(cfg, opts, &mut Taps::new(), false)
}

/// [`run_simulation`] as run `variant` of `--seeds N`.
pub fn run_simulation_variant(
    cfg: &Config,
    opts: &SimulationOptions,
    variant: &SeedVariant,
) -> Result<SimulationResult, String> {
    simulate_into(cfg, opts, &mut Taps::new(), false, variant, true)
}

/// Every criterion of `metrics.json` over the seeds: mean, sample standard deviation,
/// min and max (`seeds` runs; the drifts over the runs that have two cycles).
#[derive(Debug, Clone, Serialize)]
pub struct SeedSummary {
    pub seeds: usize,
    pub rms_exy_mm: Spread,
    pub rms_etheta_deg: Spread,
    pub energy_nm: Spread,
    pub mean_abs_torque_nm: Spread,
    pub peak_abs_torque_nm: Spread,
    pub rms_exy_first_cycles_mm: Spread,
    pub rms_exy_last_cycles_mm: Spread,
    pub rise_integral_final_nm: Spread,
    pub m_tp_hat_final: Spread,
    pub i_tp_hat_final: Spread,
    pub m_tp_hat_last_cycle_mean: Spread,
    pub i_tp_hat_last_cycle_mean: Spread,
    pub m_tp_hat_last_cycle_swing: Spread,
    pub i_tp_hat_last_cycle_swing: Spread,
    pub m_tp_hat_drift_per_cycle: Option<Spread>,
    pub i_tp_hat_drift_per_cycle: Option<Spread>,
    pub realtime_factor: Spread,
}

/// The summary of `runs` (one per seed).
pub fn summarize<'a>(runs: impl IntoIterator<Item = &'a Metrics> + Clone) -> SeedSummary {
    let of = |f: &dyn Fn(&Metrics) -> f64| {
        let v: Vec<f64> = runs.clone().into_iter().map(f).collect();
        stats::spread(&v).unwrap_or(Spread {
            mean: f64::NAN,
            sd: f64::NAN,
            min: f64::NAN,
            max: f64::NAN,
        })
    };
    let drift = |f: &dyn Fn(&Metrics) -> Option<f64>| {
        let v: Vec<f64> = runs.clone().into_iter().filter_map(f).collect();
        stats::spread(&v)
    };
    SeedSummary {
        seeds: runs.clone().into_iter().count(),
        rms_exy_mm: of(&|m| m.rms_exy_mm),
        rms_etheta_deg: of(&|m| m.rms_etheta_deg),
        energy_nm: of(&|m| m.energy_nm),
        mean_abs_torque_nm: of(&|m| m.mean_abs_torque_nm),
        peak_abs_torque_nm: of(&|m| m.peak_abs_torque_nm),
        rms_exy_first_cycles_mm: of(&|m| m.rms_exy_first_cycles_mm),
        rms_exy_last_cycles_mm: of(&|m| m.rms_exy_last_cycles_mm),
        rise_integral_final_nm: of(&|m| m.rise_integral_final_nm),
        m_tp_hat_final: of(&|m| m.m_tp_hat_final),
        i_tp_hat_final: of(&|m| m.i_tp_hat_final),
        m_tp_hat_last_cycle_mean: of(&|m| m.m_tp_hat_cycles.last_cycle_mean),
        i_tp_hat_last_cycle_mean: of(&|m| m.i_tp_hat_cycles.last_cycle_mean),
        m_tp_hat_last_cycle_swing: of(&|m| m.m_tp_hat_cycles.last_cycle_swing),
        i_tp_hat_last_cycle_swing: of(&|m| m.i_tp_hat_cycles.last_cycle_swing),
        m_tp_hat_drift_per_cycle: drift(&|m| m.m_tp_hat_cycles.drift_per_cycle),
        i_tp_hat_drift_per_cycle: drift(&|m| m.i_tp_hat_cycles.drift_per_cycle),
        realtime_factor: of(&|m| m.realtime_factor),
    }
}

/// `simulate --seeds N`'s `metrics.json`: seed 0's fields at the top level (the run in
/// `telemetry.csv`, and with N = 1 exactly the single run's file), then every seed's and
/// the summary.
#[derive(Debug, Serialize)]
struct SeedsMetricsFile<'a> {
    #[serde(flatten)]
    seed_0: &'a Metrics,
    seeds: usize,
    telemetry_of: &'static str,
    per_seed: Vec<&'a Metrics>,
    summary: &'a SeedSummary,
}

/// The N runs of `--seeds N` and their summary.
#[derive(Debug, Clone)]
pub struct SeedsResult {
    /// By seed index; only seed 0 keeps records (`opts.keep_records`).
    pub runs: Vec<SimulationResult>,
    pub summary: SeedSummary,
}

/// `seeds` runs of `opts` ([`SeedVariant::of`] 0..seeds) on `jobs` threads. Seed 0 runs
/// on this thread with `taps` (and `paced`), writes `telemetry.csv` (and the MCAP file)
/// to `opts.out_dir` and keeps the records; the others keep only their metrics. With an
/// `out_dir`, `metrics.json` is written once every seed is done. One failing seed fails
/// the whole (its index in the message).
pub fn run_seeds(
    cfg: &Config,
    opts: &SimulationOptions,
    seeds: u32,
    jobs: usize,
    taps: &mut Taps,
    paced: bool,
) -> Result<SeedsResult, String> {
    let seeds = check_seeds(seeds)?;
    let others = SimulationOptions {
        out_dir: None,
        keep_records: false,
        mcap: false,
        progress: false,
        ..opts.clone()
    };
    let first_opts = SimulationOptions {
        progress: opts.progress && seeds == 1,
        ..opts.clone()
    };
    let next = std::sync::atomic::AtomicU32::new(1);
    let done = std::sync::atomic::AtomicU64::new(0);
    let results: std::sync::Mutex<Vec<(u32, Result<SimulationResult, String>)>> =
        std::sync::Mutex::new(Vec::new());
    let bar = (opts.progress && seeds > 1).then(|| {
        crate::progress::bar(
            u64::from(seeds),
            &format!("{} / {}: seeds done", opts.law.name(), opts.scenario.name()),
        )
    });
    let work = || {
        loop {
            let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if k >= seeds {
                break;
            }
            let r = run_simulation_variant(cfg, &others, &SeedVariant::of(cfg, k));
            if let Ok(mut v) = results.lock() {
                v.push((k, r));
            }
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if let Some(b) = &bar {
                b.set_position(n);
            }
        }
    };
    let first = std::thread::scope(|scope| {
        for _ in 1..jobs.max(1).min(seeds as usize) {
            scope.spawn(work);
        }
        let first = run_first(cfg, &first_opts, taps, paced);
        let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        if let Some(b) = &bar {
            b.set_position(n);
        }
        work();
        first
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let mut rest = results
        .into_inner()
        .map_err(|_| "a simulation thread panicked".to_owned())?;
    rest.sort_by_key(|(k, _)| *k);
    let mut runs = vec![first?];
    for (k, r) in rest {
        runs.push(r.map_err(|e| format!("seed {k} of {seeds}: {e}"))?);
    }
    let summary = summarize(runs.iter().map(|r| &r.metrics).collect::<Vec<_>>());
    if let Some(dir) = &opts.out_dir {
        let file = SeedsMetricsFile {
            seed_0: &runs[0].metrics,
            seeds: runs.len(),
            telemetry_of: "seed 0 only (telemetry.csv and telemetry.mcap)",
            per_seed: runs.iter().map(|r| &r.metrics).collect(),
            summary: &summary,
        };
        let json = serde_json::to_vec_pretty(&file).map_err(|e| e.to_string())?;
        write_atomic(&dir.join("metrics.json"), &json)
            .map_err(|e| format!("cannot write {}: {e}", dir.join("metrics.json").display()))?;
    }
    Ok(SeedsResult { runs, summary })
}

/// Seed 0 of [`run_seeds`]: the files and the taps, metrics.json left to the caller.
fn run_first(
    cfg: &Config,
    opts: &SimulationOptions,
    taps: &mut Taps,
    paced: bool,
) -> Result<SimulationResult, String> {
    simulate_and_finish(cfg, opts, taps, paced, false).map_err(|e| format!("seed 0: {e}"))
}

/// [`run_simulation`], handing every logged record to `taps` too (the live stream of
/// `simulate --live`), and, when `paced`, sleeping so that the simulated time keeps to
/// the wall clock (someone is watching). The taps are finished before returning.
pub fn run_simulation_with(
    cfg: &Config,
    opts: &SimulationOptions,
    taps: &mut Taps,
    paced: bool,
) -> Result<SimulationResult, String> {
    simulate_and_finish(cfg, opts, taps, paced, true)
}

/// The plain run (seed 0), then the taps finished: complete only when the run is, so a
/// failed run's recording is marked incomplete rather than passed off as whole.
fn simulate_and_finish(
    cfg: &Config,
    opts: &SimulationOptions,
    taps: &mut Taps,
    paced: bool,
    write_metrics: bool,
) -> Result<SimulationResult, String> {
    let result = simulate_into(
        cfg,
        opts,
        taps,
        paced,
        &SeedVariant::of(cfg, 0),
        write_metrics,
    );
    let end = if result.is_ok() {
        LogEnd::Complete
    } else {
        LogEnd::Incomplete
    };
    for p in taps.finish(end) {
        tracing::warn!("{p}");
    }
    result
}

/// One run of `opts` with `variant`: checks, plant and law, files, the loop, then the
/// metrics and the files committed (metrics.json only when `write_metrics`).
fn simulate_into(
    cfg: &Config,
    opts: &SimulationOptions,
    taps: &mut Taps,
    paced: bool,
    variant: &SeedVariant,
    write_metrics: bool,
) -> Result<SimulationResult, String> {
    check_run_options(cfg, opts)?;
    if let Some(dir) = &opts.out_dir {
        prepare_output_dir(dir)?;
    }
    let rate_hz = cfg.control.rate_hz;
    let period_s = 1.0 / rate_hz;
    let kin = setup::kinematics(cfg)?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let (plant, lumped_truth) = seeded_plant(cfg, opts, variant, kin, &trajectory)?;
    let mut drive = LoopbackDrive::new(plant);
    let controller = setup::controller(cfg, opts.law, &opts.gains, rate_hz)?;
    let mut step = ControlStep::new(controller, kin, setup::safety_limits(cfg));
    drive.request_enable().map_err(|e| e.to_string())?;

    let codes = (opts.law.code(), setup::gain_set_index(cfg, &opts.gains));
    let total = (opts.duration_s * rate_hz).round() as u64;
    let mut acc = RunAccumulators::new(&trajectory, rate_hz, total);
    let mut telemetry = open_telemetry_csv(opts)?;
    let mut recording = open_recording(cfg, opts)?;
    let progress = opts.progress.then(|| run_progress_bar(opts, total));
    let mut records = Vec::new();
    let started = Instant::now();
    for k in 0..total {
        let t_s = k as f64 * period_s;
        let period = one_period(opts, &mut drive, &mut step, &trajectory, t_s, &mut acc, k)?;
        if k % u64::from(opts.telemetry_every) == 0 {
            let record = period.record(k, t_s, codes);
            if !taps.is_empty() {
                if paced {
                    keep_to_wall_clock(t_s, started);
                }
                taps.record(&record, 0);
            }
            log_to_files(
                record,
                telemetry.as_mut(),
                &mut recording,
                opts,
                &mut records,
            )?;
        }
        if let Some(bar) = &progress
            && k % 10_000 == 0
        {
            bar.set_position(k);
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    if let Some(bar) = progress {
        bar.finish_and_clear();
    }
    let summary = acc.criteria.summary();
    let metrics = run_metrics(
        cfg,
        opts,
        &step,
        &acc,
        &summary,
        lumped_truth,
        wall_s,
        variant,
    );
    finish_files(opts, telemetry, recording, &metrics, write_metrics)?;
    Ok(SimulationResult {
        metrics,
        records,
        summary,
    })
}

/// The scenario's plant with the variant's seed, at rest at the trajectory's (offset) first
/// pose, and its lumped plate's (mass kg, inertia kg·m²): the truth the estimates face.
fn seeded_plant(
    cfg: &Config,
    opts: &SimulationOptions,
    variant: &SeedVariant,
    kin: dualv_controller::Kinematics,
    trajectory: &dualv_controller::Trajectory,
) -> Result<(Plant, (f64, f64)), String> {
    let params = dualv_drivers::PlantParams {
        seed: variant.plant_seed,
        ..setup::plant_params(cfg, opts.scenario)
    };
    let lumped_truth = params.lumped_plate(cfg.geometry.plate_joint_spacing_m);
    let plant = Plant::new(
        kin,
        params,
        cfg.control.rate_hz,
        variant.offset(trajectory.start()),
    )
    .map_err(|e| format!("seed {}: start pose: {e}", variant.index))?;
    Ok((plant, lumped_truth))
}

/// The options' own checks and the law's linear stability at this rate, before any file.
fn check_run_options(cfg: &Config, opts: &SimulationOptions) -> Result<(), String> {
    if !(opts.duration_s > 0.0 && opts.duration_s.is_finite()) {
        return Err(format!(
            "--duration must be a positive number of seconds, got {}",
            opts.duration_s
        ));
    }
    if opts.telemetry_every == 0 {
        return Err("--telemetry-every must be at least 1".into());
    }
    // As `run` does (run_cmd::prepare): a law and gain set whose linearised joint loop
    // is unstable at this rate are refused, also when chosen on the command line; before
    // any file is created. `compare` goes through here too.
    cfg.check_gain_stability(&opts.gains, opts.law)
        .map_err(|e| e.to_string())?;
    Ok(())
}

/// What a run accumulates on every control sample: the criteria over the whole run, over
/// its first and last windows, and Θ̂ per trajectory cycle.
struct RunAccumulators {
    criteria: Criteria,
    first_cycle: Criteria,
    last_cycle: Criteria,
    m_cycles: CycleAccumulator,
    i_cycles: CycleAccumulator,
    /// Samples in each of the first and last windows.
    window_samples: u64,
    total: u64,
    /// The per-period torque steps |τ_k − τ_(k−1)| of every axis after the first
    /// trajectory cycle (steady tracking): chatter, and what the service's bumpless
    /// switch bounds.
    steps: StepHistogram,
    last_torque_nm: Option<dualv_controller::Joints>,
    steady_from: u64,
}

/// A log-spaced histogram of torque steps: RMS exact, percentiles to one bin (2.3 %), in
/// fixed memory whatever the run's length.
struct StepHistogram {
    counts: Vec<u64>,
    /// Steps below the first bin's edge (including exact zeros).
    below: u64,
    n: u64,
    sum_sq: f64,
}

impl StepHistogram {
    /// Lowest bin edge (N·m), bins per decade, decades.
    const LO_NM: f64 = 1e-7;
    const PER_DECADE: f64 = 100.0;
    const DECADES: usize = 10;

    fn new() -> Self {
        Self {
            counts: vec![0; Self::DECADES * Self::PER_DECADE as usize],
            below: 0,
            n: 0,
            sum_sq: 0.0,
        }
    }

    fn push(&mut self, step_nm: f64) {
        self.n += 1;
        self.sum_sq += step_nm * step_nm;
        if !step_nm.is_finite() {
            // Never hidden below the smallest bin: a non-finite step is the worst.
            let last = self.counts.len() - 1;
            self.counts[last] += 1;
            return;
        }
        if step_nm < Self::LO_NM {
            self.below += 1;
            return;
        }
        let bin = ((step_nm / Self::LO_NM).log10() * Self::PER_DECADE) as usize;
        let last = self.counts.len() - 1;
        self.counts[bin.min(last)] += 1;
    }

    /// (RMS, 99th percentile) in N·m; the percentile is its bin's upper edge.
    fn rms_p99(&self) -> (f64, f64) {
        if self.n == 0 {
            return (0.0, 0.0);
        }
        let rms = (self.sum_sq / self.n as f64).sqrt();
        let want = (0.99 * self.n as f64).ceil() as u64;
        let mut seen = self.below;
        if seen >= want {
            return (rms, Self::LO_NM);
        }
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= want {
                return (
                    rms,
                    Self::LO_NM * 10f64.powf((i + 1) as f64 / Self::PER_DECADE),
                );
            }
        }
        (rms, f64::INFINITY)
    }
}

impl RunAccumulators {
    /// Empty accumulators for a run of `total` samples on `trajectory` at `rate_hz`.
    fn new(trajectory: &dualv_controller::Trajectory, rate_hz: f64, total: u64) -> Self {
        // Windows for "does the error grow": the first and the last five trajectory cycles
        // (one cycle alone fluctuates by ~10 % with the soft gains), at most half the run each.
        let window_samples = ((5.0 * trajectory.cycle_duration_s() * rate_hz).round() as u64)
            .min(total / 2)
            .max(1);
        // Θ̂ per trajectory cycle (cycles start at t = 0, as the trajectory's).
        let period_samples = (trajectory.cycle_duration_s() * rate_hz).round() as u64;
        Self {
            criteria: Criteria::default(),
            first_cycle: Criteria::default(),
            last_cycle: Criteria::default(),
            m_cycles: CycleAccumulator::new(period_samples),
            i_cycles: CycleAccumulator::new(period_samples),
            window_samples,
            total,
            steps: StepHistogram::new(),
            last_torque_nm: None,
            steady_from: period_samples.min(total / 2),
        }
    }

    /// Sample `k`'s desired pose, measured pose, torques and Θ̂ into every accumulator.
    fn add(&mut self, k: u64, desired: &Pose, out: &dualv_runtime::control::CycleOutput) {
        self.criteria.add(desired, &out.pose, &out.torque_nm);
        if k >= self.steady_from
            && let Some(last) = self.last_torque_nm
        {
            for d in (out.torque_nm - last).iter() {
                self.steps.push(d.abs());
            }
        }
        self.last_torque_nm = Some(out.torque_nm);
        self.m_cycles.push(out.law.theta_hat.x);
        self.i_cycles.push(out.law.theta_hat.y);
        if k < self.window_samples {
            self.first_cycle.add(desired, &out.pose, &out.torque_nm);
        }
        if self.total >= self.window_samples && k >= self.total - self.window_samples {
            self.last_cycle.add(desired, &out.pose, &out.torque_nm);
        }
    }
}

/// Control period `k` at `t_s`: read the drive, run the step, accumulate the sample.
fn one_period(
    opts: &SimulationOptions,
    drive: &mut LoopbackDrive,
    step: &mut ControlStep,
    trajectory: &dualv_controller::Trajectory,
    t_s: f64,
    acc: &mut RunAccumulators,
    k: u64,
) -> Result<dualv_runtime::control::Period, String> {
    let feedback = drive
        .read()
        .map_err(|e| format!("drive: {e} at t = {t_s:.4} s"))?;
    let desired = trajectory.sample(t_s);
    let period = step
        .period(drive, &feedback, &desired, 1.0, None)
        .map_err(|e| match e {
            PeriodError::Reference(e) => format!("reference at t = {t_s:.4} s: {e}"),
            PeriodError::Law(fault) => {
                format!("{} law faulted at t = {t_s:.4} s: {fault}", opts.law.name())
            }
            PeriodError::Drive(e) => format!("drive: {e} at t = {t_s:.4} s"),
        })?;
    acc.add(k, &desired.pose, &period.out);
    Ok(period)
}

/// The bar of a run's `total` samples, labelled law / scenario / gain set.
fn run_progress_bar(opts: &SimulationOptions, total: u64) -> indicatif::ProgressBar {
    crate::progress::bar(
        total,
        &format!(
            "{} / {} / {}",
            opts.law.name(),
            opts.scenario.name(),
            opts.gains
        ),
    )
}

/// One logged record into telemetry.csv (if written), the files' taps and, with
/// `opts.keep_records`, memory.
fn log_to_files(
    record: TelemetryRecord,
    telemetry: Option<&mut AtomicFile>,
    recording: &mut Taps,
    opts: &SimulationOptions,
    records: &mut Vec<TelemetryRecord>,
) -> Result<(), String> {
    if let Some(f) = telemetry {
        record
            .write_csv(f.writer(), false)
            .map_err(|e| e.to_string())?;
    }
    recording.record(&record, 0);
    if opts.keep_records {
        records.push(record);
    }
    Ok(())
}

/// Sleeps until the wall clock since `started` reaches the simulated time `t_s`.
fn keep_to_wall_clock(t_s: f64, started: Instant) {
    let ahead = t_s - started.elapsed().as_secs_f64();
    if ahead > 0.0 {
        std::thread::sleep(std::time::Duration::from_secs_f64(ahead));
    }
}

/// `telemetry.csv` in `opts.out_dir` (header written), or `None` without an output folder.
fn open_telemetry_csv(opts: &SimulationOptions) -> Result<Option<AtomicFile>, String> {
    let Some(dir) = &opts.out_dir else {
        return Ok(None);
    };
    let mut f = AtomicFile::create(&dir.join("telemetry.csv"))
        .map_err(|e| format!("cannot write {}: {e}", dir.join("telemetry.csv").display()))?;
    TelemetryRecord::write_header(f.writer(), false).map_err(|e| e.to_string())?;
    Ok(Some(f))
}

/// The files' taps (telemetry.mcap with `opts.mcap`), finished with the CSV; the caller's
/// `taps` (the live stream) are not among them.
fn open_recording(cfg: &Config, opts: &SimulationOptions) -> Result<Taps, String> {
    let mut recording = Taps::new();
    if let (Some(dir), true) = (&opts.out_dir, opts.mcap) {
        let ctx = RunContext {
            source: "simulate",
            simulated: true,
            gain_sets: cfg.gains.keys().cloned().collect(),
            // Offline: the message times are the simulated time from 0.
            start_unix_ns: 0,
        };
        let mut metadata = mcap_file::run_metadata(
            cfg,
            opts.law.name(),
            &opts.gains,
            opts.telemetry_every,
            "everything: an offline simulation (loopback drive on the rigid-body plant, simulated time)",
        );
        metadata.insert("scenario".into(), opts.scenario.name().to_owned());
        metadata.insert("duration_s".into(), opts.duration_s.to_string());
        let m = McapRecording::create(&dir.join("telemetry.mcap"), ctx, metadata)?.remove_on_drop();
        recording.push(Box::new(m));
    }
    Ok(recording)
}

/// The run's [`Metrics`] from its accumulators, the controller's final state and the truth.
#[allow(clippy::too_many_arguments)]
fn run_metrics(
    cfg: &Config,
    opts: &SimulationOptions,
    step: &ControlStep,
    acc: &RunAccumulators,
    summary: &CriteriaSummary,
    (m_true, i_true): (f64, f64),
    wall_s: f64,
    variant: &SeedVariant,
) -> Metrics {
    let rate_hz = cfg.control.rate_hz;
    let period_s = 1.0 / rate_hz;
    let total = acc.total;
    let theta = step.controller.theta_hat();
    let (step_rms_nm, step_p99_nm) = acc.steps.rms_p99();
    Metrics {
        law: opts.law.name().into(),
        scenario: opts.scenario.name().into(),
        gains: opts.gains.clone(),
        duration_s: total as f64 * period_s,
        rate_hz,
        samples: summary.samples,
        telemetry_every: opts.telemetry_every,
        rms_exy_mm: summary.rms_exy_m * 1e3,
        rms_etheta_deg: summary.rms_etheta_rad.to_degrees(),
        energy_nm: summary.energy_nm,
        energy_summed_at_hz: rate_hz,
        mean_abs_torque_nm: summary.mean_abs_torque_nm,
        peak_abs_torque_nm: summary.peak_abs_torque_nm,
        torque_step_rms_nm: step_rms_nm,
        torque_step_p99_nm: step_p99_nm,
        peak_abs_ex_mm: summary.peak_abs_ex_m * 1e3,
        peak_abs_ey_mm: summary.peak_abs_ey_m * 1e3,
        peak_abs_etheta_deg: summary.peak_abs_etheta_rad.to_degrees(),
        m_tp_hat_final: theta.x,
        i_tp_hat_final: theta.y,
        m_tp_hat_cycles: acc.m_cycles.finish(),
        i_tp_hat_cycles: acc.i_cycles.finish(),
        m_tp_true_lumped: m_true,
        i_tp_true_lumped: i_true,
        joint_losses_final: step.controller.uses_joint_losses().then(|| {
            let hat = step.controller.joint_losses();
            std::array::from_fn(|joint| std::array::from_fn(|term| hat[(joint, term)]))
        }),
        joint_losses_true: cfg.plant_lumped_model(false).joint_losses.per_joint,
        rise_integral_final_nm: step.controller.rise_integral().amax(),
        rms_exy_first_cycles_mm: acc.first_cycle.summary().rms_exy_m * 1e3,
        rms_exy_last_cycles_mm: acc.last_cycle.summary().rms_exy_m * 1e3,
        wall_s,
        realtime_factor: total as f64 * period_s / wall_s.max(1e-9),
        plant: plant_label(cfg),
        encoder_noise_model: cfg.plant.encoder_noise_model.name(),
        encoder_noise_counts: cfg.plant.encoder_noise_counts,
        seed: *variant,
    }
}

/// Commits telemetry.csv, finishes the recording and (with `write_metrics`) writes
/// metrics.json; nothing without an output folder.
fn finish_files(
    opts: &SimulationOptions,
    telemetry: Option<AtomicFile>,
    mut recording: Taps,
    metrics: &Metrics,
    write_metrics: bool,
) -> Result<(), String> {
    if let (Some(dir), Some(f)) = (&opts.out_dir, telemetry) {
        f.commit()
            .map_err(|e| format!("cannot finish {}: {e}", dir.join("telemetry.csv").display()))?;
        let problems = recording.finish(LogEnd::Complete);
        if !problems.is_empty() {
            return Err(problems.join("; "));
        }
        if write_metrics {
            let json = serde_json::to_vec_pretty(metrics).map_err(|e| e.to_string())?;
            write_atomic(&dir.join("metrics.json"), &json)
                .map_err(|e| format!("cannot write {}: {e}", dir.join("metrics.json").display()))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_torque_step_histogram_gives_the_exact_rms_and_the_p99_to_one_bin() {
        let mut h = StepHistogram::new();
        // 990 small steps of 0.01 N·m, 10 large of 1 N·m, and 1 of exactly 0.
        for _ in 0..990 {
            h.push(0.01);
        }
        for _ in 0..10 {
            h.push(1.0);
        }
        h.push(0.0);
        let (rms, p99) = h.rms_p99();
        let exact = ((990.0 * 1e-4 + 10.0) / 1001.0_f64).sqrt();
        assert!((rms - exact).abs() < 1e-12, "{rms} vs {exact}");
        // The 99th percentile of 1001 steps is the 991st smallest: 1 zero + 990 small
        // steps, so 0.01 N·m within a bin.
        assert!((0.01..=0.01 * 1.024).contains(&p99), "{p99}");
        let mut h = StepHistogram::new();
        for i in 0..100 {
            h.push(if i < 98 { 0.001 } else { 0.5 });
        }
        let (_, p99) = h.rms_p99();
        assert!((0.5..=0.5 * 1.024).contains(&p99), "{p99}");
        assert_eq!(StepHistogram::new().rms_p99(), (0.0, 0.0));
    }

    #[test]
    fn an_unstable_law_and_gain_set_are_refused_before_any_file() {
        // The `paper` gains are unstable at 1 kHz (config crate test); `run` refuses them.
        let text = dualv_config::EMBEDDED_TOML.replacen("rate_hz = 10000.0", "rate_hz = 1000.0", 1);
        let cfg = Config::parse(&text, "slow.toml").expect("parses");
        let out = std::env::temp_dir().join(format!("dualv-sim-unstable-{}", std::process::id()));
        let opts = SimulationOptions {
            law: LawKind::RiseAdaptive,
            scenario: Scenario::Nominal,
            gains: "paper".into(),
            duration_s: 0.1,
            telemetry_every: 10,
            out_dir: Some(out.clone()),
            keep_records: false,
            progress: false,
            mcap: false,
        };
        let e = run_simulation(&cfg, &opts).expect_err("refused");
        assert!(
            e.contains(
                "gain set `paper` is unstable under law rise-adaptive at control.rate_hz = 1000 Hz"
            ),
            "{e}"
        );
        assert!(!out.exists(), "nothing is created for a refused run");
        // The same rate with the stable `soft` set runs.
        let soft = SimulationOptions {
            gains: "soft".into(),
            out_dir: None,
            ..opts
        };
        run_simulation(&cfg, &soft).expect("soft is stable at 1 kHz");
    }

    fn short(law: LawKind, out_dir: Option<PathBuf>) -> SimulationOptions {
        SimulationOptions {
            law,
            scenario: Scenario::Payload,
            gains: "soft".into(),
            duration_s: 0.5,
            telemetry_every: 50,
            out_dir,
            keep_records: true,
            progress: false,
            mcap: false,
        }
    }

    #[test]
    fn seeds_out_of_range_are_refused_naming_the_flag() {
        let cfg = Config::parse(dualv_config::EMBEDDED_TOML, "dual-v.toml").expect("parses");
        for bad in [0, MAX_SEEDS + 1] {
            let e = run_seeds(
                &cfg,
                &short(LawKind::Rise, None),
                bad,
                2,
                &mut Taps::new(),
                false,
            )
            .expect_err("refused");
            assert!(
                e.contains(&format!(
                    "--seeds = {bad} is out of range: allowed 1 to 1000"
                )),
                "{e}"
            );
        }
        assert_eq!(check_seeds(1), Ok(1));
    }

    #[test]
    fn n_seeds_give_n_distinct_runs_and_a_summary_of_them() {
        let cfg = Config::parse(dualv_config::EMBEDDED_TOML, "dual-v.toml").expect("parses");
        let out = std::env::temp_dir().join(format!("dualv-sim-seeds-{}", std::process::id()));
        let opts = short(LawKind::RiseAdaptiveTorque, Some(out.clone()));
        let all = run_seeds(&cfg, &opts, 4, 2, &mut Taps::new(), false).expect("runs");
        assert_eq!(all.runs.len(), 4);
        let exy: Vec<f64> = all.runs.iter().map(|r| r.metrics.rms_exy_mm).collect();
        let distinct: std::collections::BTreeSet<u64> = exy.iter().map(|v| v.to_bits()).collect();
        assert_eq!(distinct.len(), 4, "every seed differs: {exy:?}");
        for (k, r) in all.runs.iter().enumerate() {
            assert_eq!(r.metrics.seed, SeedVariant::of(&cfg, k as u32));
        }
        // Seed 0 is the plain run, bit for bit; only it keeps records.
        let plain = run_simulation(&cfg, &short(LawKind::RiseAdaptiveTorque, None)).expect("runs");
        assert_eq!(plain.metrics.rms_exy_mm.to_bits(), exy[0].to_bits());
        assert_eq!(
            plain.metrics.energy_nm.to_bits(),
            all.runs[0].metrics.energy_nm.to_bits()
        );
        assert!(
            !all.runs[0].records.is_empty() && all.runs[1..].iter().all(|r| r.records.is_empty())
        );
        // The summary is the recomputation from the per-seed values.
        let mean = exy.iter().sum::<f64>() / 4.0;
        let sd = (exy.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 3.0).sqrt();
        let s = &all.summary;
        assert_eq!(s.seeds, 4);
        assert!((s.rms_exy_mm.mean - mean).abs() < 1e-15 && (s.rms_exy_mm.sd - sd).abs() < 1e-15);
        assert!(s.rms_exy_mm.sd > 0.0);
        assert_eq!(
            s.rms_exy_mm.min,
            exy.iter().copied().fold(f64::INFINITY, f64::min)
        );
        assert_eq!(
            s.rms_exy_mm.max,
            exy.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        );
        // metrics.json: seed 0's fields on top, every seed's and the summary.
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("metrics.json")).expect("written"))
                .expect("json");
        assert_eq!(json["rms_exy_mm"].as_f64(), Some(exy[0]));
        assert_eq!(json["seeds"].as_u64(), Some(4));
        let per_seed = json["per_seed"].as_array().expect("per_seed");
        assert_eq!(per_seed.len(), 4);
        for (k, m) in per_seed.iter().enumerate() {
            assert_eq!(m["rms_exy_mm"].as_f64(), Some(exy[k]));
            assert_eq!(m["seed"]["index"].as_u64(), Some(k as u64));
        }
        assert_eq!(
            json["summary"]["rms_exy_mm"]["mean"].as_f64(),
            Some(s.rms_exy_mm.mean)
        );
        assert!(json["m_tp_hat_cycles"]["last_cycle_mean"].is_number());
        assert!(out.join("telemetry.csv").exists());
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn seeds_start_within_the_configured_offset_and_seed_zero_on_the_pose() {
        let cfg = Config::parse(dualv_config::EMBEDDED_TOML, "dual-v.toml").expect("parses");
        assert_eq!(SeedVariant::of(&cfg, 0).start_offset_mm_mm_deg, [0.0; 3]);
        assert_eq!(SeedVariant::of(&cfg, 0).plant_seed, cfg.plant.seed);
        let (mm, deg) = (cfg.plant.start_offset_mm, cfg.plant.start_offset_deg);
        let mut any_far = false;
        for k in 1..50 {
            let [x, y, t] = SeedVariant::of(&cfg, k).start_offset_mm_mm_deg;
            assert!(
                x.abs() <= mm && y.abs() <= mm && t.abs() <= deg,
                "{k}: {x} {y} {t}"
            );
            any_far |= x.abs() > 0.5 * mm;
        }
        assert!(any_far, "the offsets use the range");
    }

    #[test]
    fn theta_statistics_cover_the_trajectory_cycles() {
        // Two cycles of the shipped 6.4 s trajectory, at 1 kHz to keep the test short.
        let text = dualv_config::EMBEDDED_TOML.replacen("rate_hz = 10000.0", "rate_hz = 1000.0", 1);
        let cfg = Config::parse(&text, "slow.toml").expect("parses");
        let opts = SimulationOptions {
            duration_s: 12.8,
            scenario: Scenario::Nominal,
            keep_records: false,
            ..short(LawKind::RiseAdaptiveTorque, None)
        };
        let m = run_simulation(&cfg, &opts).expect("runs").metrics;
        let c = m.m_tp_hat_cycles;
        assert_eq!(c.complete_cycles, 2);
        assert!(
            c.last_cycle_swing > 0.0 && c.drift_per_cycle.is_some(),
            "{c:?}"
        );
        // The final sample lies within the last cycle's range.
        assert!(
            (m.m_tp_hat_final - c.last_cycle_mean).abs() <= c.last_cycle_swing,
            "{m:?}"
        );
    }
}
