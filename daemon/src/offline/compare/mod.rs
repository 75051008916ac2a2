//! `dualvd compare`: every law, both scenarios, every gain set, on the simulated plant;
//! the paper's Tables I–II beside the simulation, all laws, the estimates against the
//! plant's truth, and the figures (4–9 and the path in the plane).
//!
//! Every (gain set, scenario, law) runs `--seeds N` times ([`SeedVariant`]): the tables
//! show mean ± sd over the seeds, the spec's expectations are judged on the means (the
//! worst seed stated beside), the figures of time series are seed 0's. A sweep of the
//! encoder-noise amplitude in the payload scenario shows each law's sensitivity to it.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use dualv_config::Config;
use dualv_controller::LawKind;
use serde::Serialize;

use super::files::{prepare_output_dir, write_atomic};
use super::plots::SweepSeries;
use super::plots::{self, PlotSeries, PlotTruth};
use super::simulate::{
    Metrics, SeedSummary, SeedVariant, SimulationOptions, SimulationResult, run_simulation_variant,
    summarize,
};
use super::stats::Spread;
use crate::setup::Scenario;

/// The paper's measured numbers on the real robot (Tables I and II).
#[derive(Debug)]
pub struct PaperRow {
    pub scenario: Scenario,
    pub rise_exy_mm: f64,
    pub adaptive_exy_mm: f64,
    pub rise_etheta_deg: f64,
    pub adaptive_etheta_deg: f64,
}

pub const PAPER: [PaperRow; 2] = [
    PaperRow {
        scenario: Scenario::Nominal,
        rise_exy_mm: 0.2515,
        adaptive_exy_mm: 0.1652,
        rise_etheta_deg: 0.0708,
        adaptive_etheta_deg: 0.0287,
    },
    PaperRow {
        scenario: Scenario::Payload,
        rise_exy_mm: 0.4145,
        adaptive_exy_mm: 0.1965,
        rise_etheta_deg: 0.1247,
        adaptive_etheta_deg: 0.0592,
    },
];

/// Improvement of `new` over `base` in % (positive = smaller).
pub fn improvement_pct(base: f64, new: f64) -> f64 {
    100.0 * (base - new) / base
}

/// `comparison.json`.
#[derive(Debug, Serialize)]
pub struct Comparison {
    pub simulated: &'static str,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub seeds: u32,
    /// One entry per (gain set, scenario, law): the summary over the seeds and every
    /// seed's metrics.
    pub runs: Vec<RunGroup>,
    pub checks: Vec<Check>,
    /// Empty when skipped (`--no-noise-sweep`).
    pub noise_sweep: Vec<SweepPoint>,
}

/// Every seed of one (gain set, scenario, law).
#[derive(Debug, Clone, Serialize)]
pub struct RunGroup {
    pub gains: String,
    pub scenario: Scenario,
    pub law: String,
    pub summary: SeedSummary,
    pub per_seed: Vec<Metrics>,
}

/// One law at one noise amplitude of the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SweepPoint {
    pub gains: String,
    pub scenario: Scenario,
    pub law: String,
    pub encoder_noise_model: &'static str,
    pub encoder_noise_counts: f64,
    pub summary: SeedSummary,
    pub rms_exy_mm_per_seed: Vec<f64>,
    pub rms_etheta_deg_per_seed: Vec<f64>,
}

/// The amplitudes (counts) of the noise sweep; the configured one is added if absent.
pub const NOISE_SWEEP_COUNTS: [f64; 5] = [0.0, 0.5, 1.0, 1.41, 2.0];

/// The laws of the noise sweep: those of Tables I–II.
const SWEEP_LAWS: [LawKind; 3] = [
    LawKind::Rise,
    LawKind::RiseAdaptive,
    LawKind::RiseAdaptiveTorque,
];

/// One expectation of the spec, measured.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    pub what: String,
    pub measured: String,
    pub pass: bool,
}

#[derive(Debug, Clone)]
pub struct CompareOptions {
    pub duration_s: f64,
    pub out_dir: PathBuf,
    pub jobs: usize,
    pub telemetry_every: u32,
    pub keep_telemetry: bool,
    /// Runs per (gain set, scenario, law), differing in the noise seed and start offset.
    pub seeds: u32,
    /// Also sweep the encoder-noise amplitude in the payload scenario.
    pub noise_sweep: bool,
}

type Key = (String, Scenario, LawKind);

/// A key of the matrix (sweep None) or of the noise sweep (the amplitude's index).
type Slot = (Key, Option<usize>);
/// One seed's run.
type SeedOutcome = (u32, Result<SimulationResult, String>);

/// Every seed of one key, by seed index, with the summary over them.
#[derive(Debug)]
pub struct Group {
    pub runs: Vec<SimulationResult>,
    pub summary: SeedSummary,
}

impl Group {
    fn new(runs: Vec<SimulationResult>) -> Self {
        let summary = summarize(runs.iter().map(|r| &r.metrics).collect::<Vec<_>>());
        Self { runs, summary }
    }

    fn metrics(&self) -> impl Iterator<Item = &Metrics> + Clone {
        self.runs.iter().map(|r| &r.metrics)
    }
}

/// One simulation of the work list: a key of the matrix (`sweep` None) or of the noise
/// sweep (`sweep` = the index of the amplitude), and a seed.
#[derive(Debug, Clone)]
struct Job {
    key: Key,
    sweep: Option<usize>,
    seed: u32,
}

/// The sweep's amplitudes: [`NOISE_SWEEP_COUNTS`] and the configured one, sorted.
fn sweep_levels(cfg: &Config) -> Vec<f64> {
    let mut levels = NOISE_SWEEP_COUNTS.to_vec();
    if !levels.contains(&cfg.plant.encoder_noise_counts) {
        levels.push(cfg.plant.encoder_noise_counts);
    }
    levels.sort_by(f64::total_cmp);
    levels
}

/// Run the whole matrix and write the report. Returns the report path.
pub fn run_compare(cfg: &Config, opts: &CompareOptions) -> Result<PathBuf, String> {
    prepare_output_dir(&opts.out_dir)?;
    let gain_sets: Vec<String> = cfg
        .gain_set_names()
        .into_iter()
        .map(str::to_owned)
        .collect();
    let seeds = super::simulate::check_seeds(opts.seeds)?;
    let mut jobs: Vec<Job> = Vec::new();
    for gains in &gain_sets {
        for scenario in Scenario::ALL {
            for law in LawKind::ALL {
                for seed in 0..seeds {
                    jobs.push(Job {
                        key: (gains.clone(), scenario, law),
                        sweep: None,
                        seed,
                    });
                }
            }
        }
    }
    // The sweep: the configured gain set, payload scenario, every level but the
    // configured one (the matrix has it already).
    let levels = sweep_levels(cfg);
    let sweep_cfgs: Vec<Config> = levels
        .iter()
        .map(|&a| {
            let mut c = cfg.clone();
            c.plant.encoder_noise_counts = a;
            c
        })
        .collect();
    let matrix_runs = jobs.len();
    if opts.noise_sweep {
        for (i, &a) in levels.iter().enumerate() {
            if a == cfg.plant.encoder_noise_counts {
                continue;
            }
            for law in SWEEP_LAWS {
                for seed in 0..seeds {
                    jobs.push(Job {
                        key: (cfg.control.gains.clone(), Scenario::Payload, law),
                        sweep: Some(i),
                        seed,
                    });
                }
            }
        }
    }
    let total = jobs.len();
    eprintln!(
        "dualvd compare: {total} SIMULATED runs ({matrix_runs} = gain sets × scenarios × laws × {seeds} seed(s), {} of the noise sweep) of {:.1} s at {} Hz on {} thread(s) (simulated plant, no hardware)",
        total - matrix_runs,
        opts.duration_s,
        cfg.control.rate_hz,
        opts.jobs
    );
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<BTreeMap<Slot, Vec<SeedOutcome>>> = Mutex::new(BTreeMap::new());
    let bar = crate::progress::bar(total as u64, "compare: runs done");
    let started = std::time::Instant::now();
    let sweep_wall_ns = std::sync::atomic::AtomicU64::new(0);
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(Job { key, sweep, seed }) = jobs.get(i).cloned() else {
                        break;
                    };
                    let (gains, scenario, law) = key.clone();
                    // Seed 0 of the matrix keeps its records (the figures) and, with
                    // --keep-telemetry, its files.
                    let first = seed == 0 && sweep.is_none();
                    let run_dir = (opts.keep_telemetry && first).then(|| {
                        opts.out_dir
                            .join("runs")
                            .join(&gains)
                            .join(scenario.name())
                            .join(law.name())
                    });
                    let sim = SimulationOptions {
                        law,
                        scenario,
                        gains,
                        duration_s: opts.duration_s,
                        telemetry_every: opts.telemetry_every,
                        out_dir: run_dir,
                        keep_records: first,
                        mcap: false,
                        progress: false,
                    };
                    let run_cfg = sweep.map_or(cfg, |l| &sweep_cfgs[l]);
                    let t0 = std::time::Instant::now();
                    let result =
                        run_simulation_variant(run_cfg, &sim, &SeedVariant::of(run_cfg, seed));
                    if sweep.is_some() {
                        sweep_wall_ns.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
                    }
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    bar.set_position(n as u64);
                    if let Ok(mut map) = results.lock() {
                        map.entry((key, sweep)).or_default().push((seed, result));
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    let results = results
        .into_inner()
        .map_err(|_| "a simulation thread panicked".to_owned())?;
    let wall_s = started.elapsed().as_secs_f64();
    let mut ok: BTreeMap<Key, Group> = BTreeMap::new();
    let mut sweep_groups: BTreeMap<(LawKind, usize), Group> = BTreeMap::new();
    let mut failures = Vec::new();
    for ((key, sweep), mut runs) in results {
        runs.sort_by_key(|(seed, _)| *seed);
        let mut good = Vec::new();
        for (seed, r) in runs {
            match r {
                Ok(r) => good.push(r),
                Err(e) => failures.push(format!(
                    "{} / {} / {}{} / seed {seed}: {e}",
                    key.0,
                    key.1.name(),
                    key.2.name(),
                    sweep.map_or(String::new(), |l| format!(" / noise {} counts", levels[l]))
                )),
            }
        }
        // A key with a failed seed is left out of the tables: the seeds are paired
        // across laws, and a mean over fewer seeds would not compare.
        if good.len() != seeds as usize {
            continue;
        }
        match sweep {
            None => {
                ok.insert(key, Group::new(good));
            }
            Some(l) => {
                sweep_groups.insert((key.2, l), Group::new(good));
            }
        }
    }
    let sweep = if opts.noise_sweep {
        sweep_points(cfg, &ok, &sweep_groups, &levels)
    } else {
        Vec::new()
    };
    let checks = expectations(&ok);
    let mut figures = write_figures(&opts.out_dir, &ok, &gain_sets)?;
    if !sweep.is_empty() {
        figures.push(sweep_figure(&opts.out_dir, cfg, &sweep)?);
    }
    let timing = Timing {
        wall_s,
        sweep_cpu_s: sweep_wall_ns.into_inner() as f64 * 1e-9,
        runs: total,
        sweep_runs: total - matrix_runs,
    };
    let report = report_markdown(
        cfg, opts, &ok, &gain_sets, &checks, &failures, &figures, &sweep, &timing,
    );
    write_atomic(&opts.out_dir.join("report.md"), report.as_bytes()).map_err(|e| {
        format!(
            "cannot write {}: {e}",
            opts.out_dir.join("report.md").display()
        )
    })?;
    let comparison = Comparison {
        simulated: "every number comes from the simulated rigid-body plant (loopback drive), not from hardware",
        duration_s: opts.duration_s,
        rate_hz: cfg.control.rate_hz,
        seeds,
        runs: ok
            .iter()
            .map(|((g, s, l), group)| RunGroup {
                gains: g.clone(),
                scenario: *s,
                law: l.name().to_owned(),
                summary: group.summary.clone(),
                per_seed: group.metrics().cloned().collect(),
            })
            .collect(),
        checks,
        noise_sweep: sweep,
    };
    let json = serde_json::to_vec_pretty(&comparison).map_err(|e| e.to_string())?;
    write_atomic(&opts.out_dir.join("comparison.json"), &json).map_err(|e| {
        format!(
            "cannot write {}: {e}",
            opts.out_dir.join("comparison.json").display()
        )
    })?;
    if !failures.is_empty() {
        return Err(format!(
            "{} run(s) failed (report written anyway):\n  {}",
            failures.len(),
            failures.join("\n  ")
        ));
    }
    Ok(opts.out_dir.join("report.md"))
}

fn get<'a>(
    ok: &'a BTreeMap<Key, Group>,
    gains: &str,
    s: Scenario,
    l: LawKind,
) -> Option<&'a Group> {
    ok.get(&(gains.to_owned(), s, l))
}

/// The mean over the seeds of one key's criterion.
fn mean_of(
    ok: &BTreeMap<Key, Group>,
    gains: &str,
    s: Scenario,
    l: LawKind,
    f: impl Fn(&SeedSummary) -> f64,
) -> Option<f64> {
    get(ok, gains, s, l).map(|g| f(&g.summary))
}

/// The seed (index, value) at which `f(base_i, new_i)`, paired by seed, is least.
fn worst_paired(
    base: &Group,
    new: &Group,
    f: impl Fn(&Metrics, &Metrics) -> f64,
) -> Option<(u32, f64)> {
    base.metrics()
        .zip(new.metrics())
        .map(|(b, n)| (n.seed.index, f(b, n)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// The spec's expectations (§3, issue): judged on the means over the seeds, the worst
/// seed stated beside; measured and stated pass/fail, never forced.
fn expectations(ok: &BTreeMap<Key, Group>) -> Vec<Check> {
    let mut checks = Vec::new();
    let gains = "soft";
    for scenario in Scenario::ALL {
        let Some(rise) = get(ok, gains, scenario, LawKind::Rise) else {
            continue;
        };
        let seeds = rise.runs.len();
        for law in [LawKind::RiseAdaptive, LawKind::RiseAdaptiveTorque] {
            let Some(m) = get(ok, gains, scenario, law) else {
                continue;
            };
            let (rs, ms) = (&rise.summary, &m.summary);
            let exy = improvement_pct(rs.rms_exy_mm.mean, ms.rms_exy_mm.mean);
            let eth = improvement_pct(rs.rms_etheta_deg.mean, ms.rms_etheta_deg.mean);
            let energy = -improvement_pct(rs.energy_nm.mean, ms.energy_nm.mean);
            // The worst seed: the least of the two improvements, paired by seed.
            let worst = worst_paired(rise, m, |b, n| {
                improvement_pct(b.rms_exy_mm, n.rms_exy_mm)
                    .min(improvement_pct(b.rms_etheta_deg, n.rms_etheta_deg))
            });
            let worst_energy =
                worst_paired(rise, m, |b, n| improvement_pct(b.energy_nm, n.energy_nm));
            checks.push(Check {
                what: format!(
                    "soft, {}: {} beats RISE by >= 15 % on RMS_exy and RMS_eθ (means over {seeds} seed(s))",
                    scenario.name(),
                    law.name()
                ),
                measured: format!(
                    "{exy:.1} % and {eth:.1} %{}",
                    worst
                        .filter(|_| seeds > 1)
                        .map_or(String::new(), |(k, w)| format!(
                            "; worst seed {k}: {w:.1} % on the weaker criterion"
                        ))
                ),
                pass: exy >= 15.0 && eth >= 15.0,
            });
            checks.push(Check {
                what: format!(
                    "soft, {}: {} energy E at most 2 % above RISE (means over {seeds} seed(s))",
                    scenario.name(),
                    law.name()
                ),
                measured: format!(
                    "{energy:+.2} %{}",
                    worst_energy
                        .filter(|_| seeds > 1)
                        .map_or(String::new(), |(k, w)| format!(
                            "; worst seed {k}: {:+.2} %",
                            -w
                        ))
                ),
                pass: energy <= 2.0,
            });
        }
    }
    if let (Some(s1), Some(s2)) = (
        get(ok, gains, Scenario::Nominal, LawKind::RiseAdaptiveTorque),
        get(ok, gains, Scenario::Payload, LawKind::RiseAdaptiveTorque),
    ) {
        // Judged on the last cycle's mean (Θ̂ swings within a cycle; the final sample is
        // one phase of that swing), averaged over the seeds.
        let seeds = s1.runs.len();
        let truth = s1.runs[0].metrics.m_tp_true_lumped;
        let m1 = s1.summary.m_tp_hat_last_cycle_mean.mean;
        let err = 100.0 * (m1 - truth) / truth;
        let worst = s1
            .metrics()
            .map(|m| {
                (
                    m.seed.index,
                    100.0 * (m.m_tp_hat_cycles.last_cycle_mean - truth) / truth,
                )
            })
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
        checks.push(Check {
            what: format!(
                "soft, rise-adaptive-torque: m̂_tp ends within 15 % of the lumped truth in scenario 1 (last-cycle mean, mean over {seeds} seed(s))"
            ),
            measured: format!(
                "{m1:.3} kg vs {truth:.3} kg ({err:+.1} %); final sample {:.3} kg{}",
                s1.summary.m_tp_hat_final.mean,
                worst
                    .filter(|_| seeds > 1)
                    .map_or(String::new(), |(k, w)| format!("; worst seed {k}: {w:+.1} %"))
            ),
            pass: err.abs() <= 15.0,
        });
        let m2 = s2.summary.m_tp_hat_last_cycle_mean.mean;
        let worst = worst_paired(s1, s2, |a, b| {
            b.m_tp_hat_cycles.last_cycle_mean - a.m_tp_hat_cycles.last_cycle_mean
        });
        checks.push(Check {
            what: format!(
                "soft, rise-adaptive-torque: m̂_tp higher with the payload than without (last-cycle means over {seeds} seed(s))"
            ),
            measured: format!(
                "{m2:.3} kg vs {m1:.3} kg{}",
                worst
                    .filter(|_| seeds > 1)
                    .map_or(String::new(), |(k, w)| format!("; least difference, seed {k}: {w:+.3} kg"))
            ),
            pass: m2 > m1,
        });
    }
    for ((g, s, l), group) in ok {
        let sm = &group.summary;
        let finite = group
            .metrics()
            .all(|m| m.rise_integral_final_nm.is_finite() && m.m_tp_hat_final.is_finite());
        let bounded = finite
            && sm.rms_exy_last_cycles_mm.mean <= 1.5 * sm.rms_exy_first_cycles_mm.mean.max(1e-6);
        if !bounded {
            let worst = group
                .metrics()
                .map(|m| {
                    (
                        m.seed.index,
                        m.rms_exy_last_cycles_mm / m.rms_exy_first_cycles_mm.max(1e-6),
                    )
                })
                .max_by(|a, b| a.1.total_cmp(&b.1));
            checks.push(Check {
                what: format!(
                    "{g}, {}, {}: tracking error does not grow (last 5 cycles vs first 5, means over the seeds)",
                    s.name(),
                    l.name()
                ),
                measured: format!(
                    "{:.4} mm vs {:.4} mm{}",
                    sm.rms_exy_last_cycles_mm.mean,
                    sm.rms_exy_first_cycles_mm.mean,
                    worst.map_or(String::new(), |(k, r)| format!("; worst seed {k}: ×{r:.2}"))
                ),
                pass: false,
            });
        }
    }
    checks
}

/// The sweep's points: the matrix's group at the configured amplitude, the sweep's at
/// the others, for each law of [`SWEEP_LAWS`].
fn sweep_points(
    cfg: &Config,
    ok: &BTreeMap<Key, Group>,
    sweep: &BTreeMap<(LawKind, usize), Group>,
    levels: &[f64],
) -> Vec<SweepPoint> {
    let gains = &cfg.control.gains;
    let mut points = Vec::new();
    for law in SWEEP_LAWS {
        for (i, &a) in levels.iter().enumerate() {
            let group = if a == cfg.plant.encoder_noise_counts {
                get(ok, gains, Scenario::Payload, law)
            } else {
                sweep.get(&(law, i))
            };
            if let Some(g) = group {
                points.push(SweepPoint {
                    gains: gains.clone(),
                    scenario: Scenario::Payload,
                    law: law.name().to_owned(),
                    encoder_noise_model: cfg.plant.encoder_noise_model.name(),
                    encoder_noise_counts: a,
                    summary: g.summary.clone(),
                    rms_exy_mm_per_seed: g.metrics().map(|m| m.rms_exy_mm).collect(),
                    rms_etheta_deg_per_seed: g.metrics().map(|m| m.rms_etheta_deg).collect(),
                });
            }
        }
    }
    points
}

fn sweep_figure(
    dir: &Path,
    cfg: &Config,
    sweep: &[SweepPoint],
) -> Result<(String, PathBuf), String> {
    let series = |f: &dyn Fn(&SeedSummary) -> (f64, f64)| -> Vec<SweepSeries> {
        SWEEP_LAWS
            .iter()
            .map(|l| SweepSeries {
                label: pretty_law(*l).to_owned(),
                points: sweep
                    .iter()
                    .filter(|p| p.law == l.name())
                    .map(|p| {
                        let (m, sd) = f(&p.summary);
                        (p.encoder_noise_counts, m, sd)
                    })
                    .collect(),
            })
            .collect()
    };
    let seeds = sweep.first().map_or(0, |p| p.summary.seeds);
    let title = format!(
        "Encoder-noise sweep, payload, {} gains, mean ± sd of {seeds} seeds (simulated)",
        cfg.control.gains
    );
    let x_desc = format!(
        "{} encoder noise amplitude a (counts)",
        cfg.plant.encoder_noise_model.name()
    );
    let path = plots::noise_sweep(
        dir,
        "noise-sweep.png",
        &title,
        &x_desc,
        &[
            (
                "RMS_exy (mm)".to_owned(),
                series(&|s| (s.rms_exy_mm.mean, s.rms_exy_mm.sd)),
            ),
            (
                "RMS_eθ (deg)".to_owned(),
                series(&|s| (s.rms_etheta_deg.mean, s.rms_etheta_deg.sd)),
            ),
        ],
    )?;
    Ok((title, path))
}

/// What the run cost (the report states it).
#[derive(Debug, Clone, Copy)]
struct Timing {
    wall_s: f64,
    /// CPU time of the sweep's runs, summed over the threads.
    sweep_cpu_s: f64,
    runs: usize,
    sweep_runs: usize,
}

fn pretty_law(l: LawKind) -> &'static str {
    match l {
        LawKind::Pd => "PD",
        LawKind::ComputedTorque => "Computed torque",
        LawKind::Rise => "RISE",
        LawKind::RiseAdaptive => "RISE + adaptive (11)",
        LawKind::RiseAdaptiveTorque => "RISE + adaptive (RISE-torque)",
    }
}

fn write_figures(
    dir: &Path,
    ok: &BTreeMap<Key, Group>,
    gain_sets: &[String],
) -> Result<Vec<(String, PathBuf)>, String> {
    let mut figures = Vec::new();
    let compared = [
        LawKind::Rise,
        LawKind::RiseAdaptive,
        LawKind::RiseAdaptiveTorque,
    ];
    for gains in gain_sets {
        for scenario in Scenario::ALL {
            let series: Vec<PlotSeries> = compared
                .iter()
                .filter_map(|l| {
                    ok.get(&(gains.clone(), scenario, *l)).map(|g| PlotSeries {
                        label: pretty_law(*l).to_owned(),
                        records: &g.runs[0].records,
                    })
                })
                .collect();
            if series.is_empty() {
                continue;
            }
            let tag = format!("{gains}-{}", scenario.name());
            let fig = if scenario == Scenario::Nominal {
                (4, 5, 6)
            } else {
                (7, 8, 9)
            };
            let name = format!("cartesian-errors-{tag}.png");
            let title = format!(
                "Fig. {}: Cartesian tracking errors, {} scenario, {gains} gains (simulated, seed 0)",
                fig.0,
                scenario.name()
            );
            figures.push((
                title.clone(),
                plots::cartesian_errors(dir, &name, &title, &series)?,
            ));
            for (law, label) in [
                (LawKind::Rise, "rise"),
                (LawKind::RiseAdaptiveTorque, "rise-adaptive-torque"),
                (LawKind::RiseAdaptive, "rise-adaptive"),
            ] {
                if let Some(g) = ok.get(&(gains.clone(), scenario, law)) {
                    let name = format!("joint-torques-{label}-{tag}.png");
                    let title = format!(
                        "Fig. {}: joint torques, {}, {} scenario, {gains} gains (simulated, seed 0)",
                        fig.1,
                        pretty_law(law),
                        scenario.name()
                    );
                    let s = PlotSeries {
                        label: pretty_law(law).to_owned(),
                        records: &g.runs[0].records,
                    };
                    figures.push((title.clone(), plots::joint_torques(dir, &name, &title, &s)?));
                }
            }
            let adaptive: Vec<PlotSeries> = series
                .iter()
                .filter(|s| s.label.contains("adaptive"))
                .map(|s| PlotSeries {
                    label: s.label.clone(),
                    records: s.records,
                })
                .collect();
            let truth = ok
                .get(&(gains.clone(), scenario, LawKind::RiseAdaptive))
                .map(|g| PlotTruth {
                    m_tp_kg: g.runs[0].metrics.m_tp_true_lumped,
                    i_tp_kgm2: g.runs[0].metrics.i_tp_true_lumped,
                });
            let name = format!("parameter-estimates-{tag}.png");
            let title = format!(
                "Fig. {}: estimated plate parameters, {} scenario, {gains} gains (simulated, seed 0)",
                fig.2,
                scenario.name()
            );
            figures.push((
                title.clone(),
                plots::parameter_estimates(dir, &name, &title, &adaptive, truth)?,
            ));
            let name = format!("path-{tag}.png");
            let title = format!(
                "Desired and measured path, {} scenario, {gains} gains (simulated, seed 0)",
                scenario.name()
            );
            figures.push((
                title.clone(),
                plots::path_in_plane(dir, &name, &title, &series)?,
            ));
        }
        let groups: Vec<(String, Vec<(String, f64)>)> = Scenario::ALL
            .iter()
            .map(|s| {
                let bars = LawKind::ALL
                    .iter()
                    .filter_map(|l| {
                        get(ok, gains, *s, *l)
                            .map(|g| (pretty_law(*l).to_owned(), g.summary.rms_exy_mm.mean))
                    })
                    .collect();
                (s.name().to_owned(), bars)
            })
            .collect();
        let name = format!("rms-exy-all-laws-{gains}.png");
        let title = format!("RMS_exy of every law, {gains} gains, mean over the seeds (simulated)");
        figures.push((
            title.clone(),
            plots::bar_chart(dir, &name, &title, "RMS_exy (mm)", &groups)?,
        ));
    }
    Ok(figures)
}

/// `mean ± sd` of a criterion (the sd only with more than one seed).
fn pm(s: &Spread, seeds: usize, f: impl Fn(f64) -> String) -> String {
    if seeds > 1 {
        format!("{} ± {}", f(s.mean), f(s.sd))
    } else {
        f(s.mean)
    }
}

#[allow(clippy::too_many_arguments)]
fn report_markdown(
    cfg: &Config,
    opts: &CompareOptions,
    ok: &BTreeMap<Key, Group>,
    gain_sets: &[String],
    checks: &[Check],
    failures: &[String],
    figures: &[(String, PathBuf)],
    sweep: &[SweepPoint],
    timing: &Timing,
) -> String {
    let seeds = opts.seeds as usize;
    let mut r = String::new();
    let _ = writeln!(r, "# dualv comparison report (SIMULATION)\n");
    let _ = writeln!(
        r,
        "Every number below comes from the simulated rigid-body Dual-V plant (loopback drive), not from the robot. \
         Runs of {:.1} s at {} Hz; criteria (18)–(20) on every control sample, so E is summed at {} Hz. \
         Configuration: `{}`.\n",
        opts.duration_s,
        cfg.control.rate_hz,
        cfg.control.rate_hz,
        cfg.origin()
    );
    let _ = writeln!(
        r,
        "**{seeds} seed(s)** per law, scenario and gain set: seed 0 is `plant.seed` = {} with the plant starting on the trajectory's first pose; \
         seeds 1…{} draw other encoder noise and start within ±{} mm (x, y) and ±{}° of it (`plant.start_offset_mm`, `_deg`). \
         Tables show mean ± sample standard deviation over the seeds (paired: every law sees the same seeds); improvements are of the means; \
         the expectations are judged on the means, the worst seed stated beside. Time-series figures are seed 0's. \
         Encoder model `{}` with a = {} counts (reading-error variance {:.3} count², docs/simulation.md). \
         {} runs in {:.1} s on {} thread(s).\n",
        cfg.plant.seed,
        seeds.saturating_sub(1),
        cfg.plant.start_offset_mm,
        cfg.plant.start_offset_deg,
        cfg.plant.encoder_noise_model.name(),
        cfg.plant.encoder_noise_counts,
        cfg.plant
            .encoder_noise_model
            .error_variance_counts2(cfg.plant.encoder_noise_counts),
        timing.runs,
        timing.wall_s,
        opts.jobs
    );
    for gains in gain_sets {
        let _ = writeln!(
            r,
            "## Tables I–II: RISE vs RISE + adaptive, `{gains}` gains ({seeds} seed(s))\n"
        );
        let _ = writeln!(
            r,
            "| scenario | criterion | paper RISE | paper RISE+adaptive | paper impr. | sim RISE | sim law (11) | impr. | sim RISE-torque variant | impr. |"
        );
        let _ = writeln!(r, "|---|---|---|---|---|---|---|---|---|---|");
        for paper in &PAPER {
            let s = paper.scenario;
            let (Some(rise), Some(a11), Some(at)) = (
                get(ok, gains, s, LawKind::Rise),
                get(ok, gains, s, LawKind::RiseAdaptive),
                get(ok, gains, s, LawKind::RiseAdaptiveTorque),
            ) else {
                continue;
            };
            let nominal = s == Scenario::Nominal;
            type Pick = fn(&SeedSummary) -> Spread;
            let rows: [(&str, f64, f64, Pick); 3] = [
                (
                    "RMS_exy (mm)",
                    paper.rise_exy_mm,
                    paper.adaptive_exy_mm,
                    |m| m.rms_exy_mm,
                ),
                (
                    "RMS_eθ (deg)",
                    paper.rise_etheta_deg,
                    paper.adaptive_etheta_deg,
                    |m| m.rms_etheta_deg,
                ),
                (
                    "E (N·m)",
                    if nominal { 8.76e4 } else { f64::NAN },
                    if nominal { 8.50e4 } else { f64::NAN },
                    |m| m.energy_nm,
                ),
            ];
            for (name, pr, pa, pick) in rows {
                let paper_cells = if pr.is_nan() {
                    "| – | – | – ".to_owned()
                } else {
                    format!(
                        "| {} | {} | {:.2} % ",
                        fmt_num(pr),
                        fmt_num(pa),
                        improvement_pct(pr, pa)
                    )
                };
                let (sr, s11, st) = (pick(&rise.summary), pick(&a11.summary), pick(&at.summary));
                let _ = writeln!(
                    r,
                    "| {} | {name} {paper_cells}| {} | {} | {:.2} % | {} | {:.2} % |",
                    s.name(),
                    pm(&sr, seeds, fmt_criterion),
                    pm(&s11, seeds, fmt_criterion),
                    improvement_pct(sr.mean, s11.mean),
                    pm(&st, seeds, fmt_criterion),
                    improvement_pct(sr.mean, st.mean)
                );
            }
        }
        let _ = writeln!(r);
    }
    let _ = writeln!(
        r,
        "The paper's E (8.76e4 N·m over 40 s) only fits its ±5 N·m plots if summed at about 1 kHz; the simulation sums at the control rate, so compare E in %, not in absolute value.\n"
    );
    for gains in gain_sets {
        let _ = writeln!(
            r,
            "## All laws, `{gains}` gains (mean ± sd over {seeds} seed(s); [min, max] of RMS_exy)\n"
        );
        let _ = writeln!(
            r,
            "| scenario | law | RMS_exy (mm) | RMS_exy [min, max] | RMS_eθ (deg) | E (N·m) | mean \\|τ\\| (N·m) | peak \\|τ\\| (N·m) | RMS_exy first / last 5 cycles (mm) | real-time factor |"
        );
        let _ = writeln!(r, "|---|---|---|---|---|---|---|---|---|---|");
        for s in Scenario::ALL {
            for l in LawKind::ALL {
                if let Some(g) = get(ok, gains, s, l) {
                    let m = &g.summary;
                    let _ = writeln!(
                        r,
                        "| {} | {} | {} | [{:.4}, {:.4}] | {} | {} | {} | {} | {:.4} / {:.4} | {:.0}× |",
                        s.name(),
                        pretty_law(l),
                        pm(&m.rms_exy_mm, seeds, |v| format!("{v:.4}")),
                        m.rms_exy_mm.min,
                        m.rms_exy_mm.max,
                        pm(&m.rms_etheta_deg, seeds, |v| format!("{v:.4}")),
                        pm(&m.energy_nm, seeds, |v| format!("{v:.4e}")),
                        pm(&m.mean_abs_torque_nm, seeds, |v| format!("{v:.3}")),
                        pm(&m.peak_abs_torque_nm, seeds, |v| format!("{v:.3}")),
                        m.rms_exy_first_cycles_mm.mean,
                        m.rms_exy_last_cycles_mm.mean,
                        m.realtime_factor.mean
                    );
                }
            }
        }
        let _ = writeln!(r);
    }
    let _ = writeln!(r, "## Parameter estimates against the plant's truth\n");
    let _ = writeln!(
        r,
        "The truth is the plate's lumped equivalent (plate + half of each coupler at the plate joints, spec §2). \
         Θ̂ swings within each trajectory cycle, so the final sample is one phase of that swing: beside it, the last complete cycle's \
         mean, its swing (max − min within that cycle) and its drift (last cycle's mean minus the one before: ≈ 0 once converged). \
         Means over {seeds} seed(s) (± sd of the last-cycle mean).\n"
    );
    let _ = writeln!(
        r,
        "| gains | scenario | law | m̂ final (kg) | m̂ last-cycle mean (kg) | m̂ swing | m̂ drift / cycle | true m_tp (kg) | Î final (kg·m²) | Î last-cycle mean (kg·m²) | Î swing | Î drift / cycle | true I_tp (kg·m²) |"
    );
    let _ = writeln!(r, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let drift = |d: &Option<Spread>, decimals: usize| {
        d.map_or("–".to_owned(), |d| format!("{:+.*}", decimals, d.mean))
    };
    for gains in gain_sets {
        for s in Scenario::ALL {
            for l in [LawKind::RiseAdaptive, LawKind::RiseAdaptiveTorque] {
                if let Some(g) = get(ok, gains, s, l) {
                    let m = &g.summary;
                    let first = &g.runs[0].metrics;
                    let _ = writeln!(
                        r,
                        "| {gains} | {} | {} | {:.4} | {} | {:.4} | {} | {:.4} | {:.5} | {} | {:.5} | {} | {:.5} |",
                        s.name(),
                        pretty_law(l),
                        m.m_tp_hat_final.mean,
                        pm(&m.m_tp_hat_last_cycle_mean, seeds, |v| format!("{v:.4}")),
                        m.m_tp_hat_last_cycle_swing.mean,
                        drift(&m.m_tp_hat_drift_per_cycle, 4),
                        first.m_tp_true_lumped,
                        m.i_tp_hat_final.mean,
                        pm(&m.i_tp_hat_last_cycle_mean, seeds, |v| format!("{v:.5}")),
                        m.i_tp_hat_last_cycle_swing.mean,
                        drift(&m.i_tp_hat_drift_per_cycle, 6),
                        first.i_tp_true_lumped
                    );
                }
            }
        }
    }
    let _ = writeln!(r, "\n## The spec's expectations, measured\n");
    let _ = writeln!(r, "| expectation | measured | result |");
    let _ = writeln!(r, "|---|---|---|");
    for c in checks {
        let _ = writeln!(
            r,
            "| {} | {} | {} |",
            c.what,
            c.measured,
            if c.pass { "holds" } else { "**does not hold**" }
        );
    }
    if !sweep.is_empty() {
        write_sweep_section(&mut r, cfg, sweep, timing);
    } else {
        let _ = writeln!(
            r,
            "\n(The encoder-noise sweep was skipped: `--no-noise-sweep`.)"
        );
    }
    let _ = writeln!(r, "\n## Reading the results\n");
    let _ = writeln!(r, "{}", interpretation(ok));
    if !failures.is_empty() {
        let _ = writeln!(r, "\n## Failed runs\n");
        let _ = writeln!(
            r,
            "A law, scenario and gain set with a failed seed is left out of the tables.\n"
        );
        for f in failures {
            let _ = writeln!(r, "- {f}");
        }
    }
    let _ = writeln!(r, "\n## Figures\n");
    for (title, path) in figures {
        let file = path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        let _ = writeln!(r, "### {title}\n\n![{title}]({file})\n");
    }
    r
}

/// The sweep's table: one row per amplitude, mean ± sd of RMS_exy and RMS_eθ per law and
/// each adaptive law's improvement over RISE (of the means).
fn write_sweep_section(r: &mut String, cfg: &Config, sweep: &[SweepPoint], timing: &Timing) {
    let seeds = sweep.first().map_or(0, |p| p.summary.seeds);
    let _ = writeln!(
        r,
        "\n## Sensitivity to the encoder noise (payload scenario, `{}` gains, `{}` model, {seeds} seed(s))\n",
        cfg.control.gains,
        cfg.plant.encoder_noise_model.name()
    );
    let _ = writeln!(
        r,
        "The amplitude a of `plant.encoder_noise_counts` swept, everything else as configured (a = {} is the matrix's run). \
         Mean ± sd over the seeds; improvements of the means over RISE. The sweep's {} runs took {:.1} s of run time summed over the threads \
         (of {:.1} s for all {} runs; `--no-noise-sweep` skips it).\n",
        cfg.plant.encoder_noise_counts,
        timing.sweep_runs,
        timing.sweep_cpu_s,
        timing.wall_s,
        timing.runs
    );
    let _ = writeln!(
        r,
        "| a (counts) | variance (count²) | RISE RMS_exy (mm) | law (11) | impr. | RISE-torque | impr. | RISE RMS_eθ (deg) | law (11) | impr. | RISE-torque | impr. |"
    );
    let _ = writeln!(r, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut levels: Vec<f64> = sweep.iter().map(|p| p.encoder_noise_counts).collect();
    levels.sort_by(f64::total_cmp);
    levels.dedup();
    for a in levels {
        let at = |l: LawKind| {
            sweep
                .iter()
                .find(|p| p.encoder_noise_counts == a && p.law == l.name())
        };
        let (Some(rise), Some(a11), Some(tq)) = (
            at(LawKind::Rise),
            at(LawKind::RiseAdaptive),
            at(LawKind::RiseAdaptiveTorque),
        ) else {
            continue;
        };
        let f4 = |v: f64| format!("{v:.4}");
        let (x0, x1, x2) = (
            rise.summary.rms_exy_mm,
            a11.summary.rms_exy_mm,
            tq.summary.rms_exy_mm,
        );
        let (t0, t1, t2) = (
            rise.summary.rms_etheta_deg,
            a11.summary.rms_etheta_deg,
            tq.summary.rms_etheta_deg,
        );
        let _ = writeln!(
            r,
            "| {a} | {:.3} | {} | {} | {:.1} % | {} | {:.1} % | {} | {} | {:.1} % | {} | {:.1} % |",
            cfg.plant.encoder_noise_model.error_variance_counts2(a),
            pm(&x0, seeds, f4),
            pm(&x1, seeds, f4),
            improvement_pct(x0.mean, x1.mean),
            pm(&x2, seeds, f4),
            improvement_pct(x0.mean, x2.mean),
            pm(&t0, seeds, f4),
            pm(&t1, seeds, f4),
            improvement_pct(t0.mean, t1.mean),
            pm(&t2, seeds, f4),
            improvement_pct(t0.mean, t2.mean),
        );
    }
}

/// A table cell of a criterion: values ≥ 100 (energies and their spread over the seeds)
/// in scientific notation with five digits, the rest as [`fmt_num`].
fn fmt_criterion(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.4e}")
    } else {
        fmt_num(v)
    }
}

fn fmt_num(v: f64) -> String {
    if v.abs() >= 1e4 {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// A paragraph that states what the numbers show, computed from them (means over the
/// seeds).
fn interpretation(ok: &BTreeMap<Key, Group>) -> String {
    let exy = |g: &str, s, l| mean_of(ok, g, s, l, |m| m.rms_exy_mm.mean);
    let eth = |g: &str, s, l| mean_of(ok, g, s, l, |m| m.rms_etheta_deg.mean);
    let m_hat = |g: &str, s, l| mean_of(ok, g, s, l, |m| m.m_tp_hat_last_cycle_mean.mean);
    let truth = |g: &str, s, l| get(ok, g, s, l).map(|g| g.runs[0].metrics.m_tp_true_lumped);
    let mut t = String::new();
    if let (Some(rise), Some(a)) = (
        exy("paper", Scenario::Nominal, LawKind::Rise),
        exy("paper", Scenario::Nominal, LawKind::RiseAdaptiveTorque),
    ) {
        let _ = write!(
            t,
            "With the `paper` gains, RISE alone tracks to {:.4} mm on the simulated plant (the real robot: 0.2515 mm), and the best \
             feedforward changes RMS_exy by only {:.1} %: these gains are very stiff for a plant with no unmodelled flexibility, \
             backlash or sensor dynamics, so the feedback leaves almost nothing for a feedforward to remove. This is the \
             simulation being easier than the robot, not the feedforward failing. ",
            rise,
            improvement_pct(rise, a)
        );
    }
    let (n, p) = (Scenario::Nominal, Scenario::Payload);
    let (r, a11, at) = (
        LawKind::Rise,
        LawKind::RiseAdaptive,
        LawKind::RiseAdaptiveTorque,
    );
    if let (
        Some(xr),
        Some(x11),
        Some(xt),
        Some(tr),
        Some(t11),
        Some(tt),
        Some(m11),
        Some(mt),
        Some(truth1),
    ) = (
        exy("soft", n, r),
        exy("soft", n, a11),
        exy("soft", n, at),
        eth("soft", n, r),
        eth("soft", n, a11),
        eth("soft", n, at),
        m_hat("soft", n, a11),
        m_hat("soft", n, at),
        truth("soft", n, a11),
    ) {
        let _ = write!(
            t,
            "With the `soft` gains RISE tracks to {xr:.4} mm / {tr:.4}° (paper-sized errors) and the feedforward's effect becomes \
             visible: law (11) {:.1} % / {:.1} %, the RISE-torque variant {:.1} % / {:.1} %. Law (11) identifies the plate only slowly \
             (m̂_tp = {m11:.3} kg over the last cycle, truth {truth1:.3} kg): next to RISE, e2 carries mostly the derivative of the torque shortfall, \
             which is nearly orthogonal to Y2d over a cycle (spec §3). The variant driven by the RISE torque reaches m̂_tp = {mt:.3} kg. ",
            improvement_pct(xr, x11),
            improvement_pct(tr, t11),
            improvement_pct(xr, xt),
            improvement_pct(tr, tt),
        );
    }
    if let (Some(xr), Some(x11), Some(xt), Some(tr), Some(t11), Some(tt), Some(mt), Some(truth2)) = (
        exy("soft", p, r),
        exy("soft", p, a11),
        exy("soft", p, at),
        eth("soft", p, r),
        eth("soft", p, a11),
        eth("soft", p, at),
        m_hat("soft", p, at),
        truth("soft", p, at),
    ) {
        let _ = write!(
            t,
            "In scenario 2 (soft gains) the adaptive laws improve RMS_eθ by {:.1} % / {:.1} % but RMS_exy by only {:.1} % / {:.1} %, \
             although the RISE-torque variant's m̂_tp ({mt:.3} kg) is close to the truth ({truth2:.3} kg): with the heavier plate the soft gains \
             leave a lightly damped closed-loop mode of a few hertz (see `dualvd check-config`), and the x error of RISE is mostly \
             that mode ringing, which a plate-inertia feedforward cannot remove. docs/simulation.md gives the measurements behind this. ",
            improvement_pct(tr, t11),
            improvement_pct(tr, tt),
            improvement_pct(xr, x11),
            improvement_pct(xr, xt),
        );
    }
    if let (Some(pd), Some(ct)) = (
        exy("soft", n, LawKind::Pd),
        exy("soft", n, LawKind::ComputedTorque),
    ) {
        let _ = write!(
            t,
            "Baselines (soft gains, scenario 1): joint PD {pd:.4} mm, computed torque on the nominal model {ct:.4} mm.",
        );
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compare_over_seeds_reports_means_and_carries_every_seed() {
        let cfg = Config::parse(dualv_config::EMBEDDED_TOML, "dual-v.toml").expect("parses");
        let out = std::env::temp_dir().join(format!("dualv-compare-seeds-{}", std::process::id()));
        let opts = CompareOptions {
            duration_s: 0.2,
            out_dir: out.clone(),
            jobs: 2,
            telemetry_every: 20,
            keep_telemetry: false,
            seeds: 2,
            noise_sweep: true,
        };
        // The short runs miss the spec's expectations; the report is written anyway.
        let report = run_compare(&cfg, &opts).expect("report");
        let text = std::fs::read_to_string(&report).expect("report.md");
        assert!(text.contains("**2 seed(s)**"), "{text}");
        assert!(text.contains(" ± "), "mean ± sd cells");
        assert!(
            text.contains("## Sensitivity to the encoder noise"),
            "{text}"
        );
        assert!(text.contains("m̂ last-cycle mean"), "{text}");
        assert!(out.join("noise-sweep.png").exists());
        let json: serde_json::Value = serde_json::from_slice(
            &std::fs::read(out.join("comparison.json")).expect("comparison.json"),
        )
        .expect("json");
        let runs = json["runs"].as_array().expect("runs");
        // paper, soft and tuned × both scenarios × the five laws.
        assert_eq!(runs.len(), 3 * 2 * 5, "gain sets × scenarios × laws");
        for g in runs {
            let per_seed = g["per_seed"].as_array().expect("per_seed");
            assert_eq!(per_seed.len(), 2);
            let exy: Vec<f64> = per_seed
                .iter()
                .map(|m| m["rms_exy_mm"].as_f64().expect("number"))
                .collect();
            let mean = g["summary"]["rms_exy_mm"]["mean"].as_f64().expect("mean");
            assert!((mean - (exy[0] + exy[1]) / 2.0).abs() < 1e-12, "{g}");
        }
        let sweep = json["noise_sweep"].as_array().expect("sweep");
        assert_eq!(sweep.len(), NOISE_SWEEP_COUNTS.len() * SWEEP_LAWS.len());
        // More noise, another result: the sweep really changes the plant.
        let rise: Vec<f64> = sweep
            .iter()
            .filter(|p| p["law"] == "rise")
            .map(|p| p["summary"]["rms_exy_mm"]["mean"].as_f64().expect("mean"))
            .collect();
        assert!(rise.windows(2).any(|w| w[0] != w[1]), "{rise:?}");
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn the_sweep_levels_include_the_configured_amplitude() {
        let cfg = Config::parse(dualv_config::EMBEDDED_TOML, "dual-v.toml").expect("parses");
        assert_eq!(sweep_levels(&cfg), NOISE_SWEEP_COUNTS.to_vec());
        let mut other = cfg.clone();
        other.plant.encoder_noise_counts = 0.75;
        assert_eq!(sweep_levels(&other), vec![0.0, 0.5, 0.75, 1.0, 1.41, 2.0]);
    }
}
