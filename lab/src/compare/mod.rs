//! `dualvd compare`: every law, both scenarios, every gain set, on the simulated plant;
//! the paper's Tables I–II beside the simulation, all laws, the estimates against the
//! plant's truth, and the figures (4–9 and the path in the plane).
//!
//! Every (gain set, scenario, law) runs `--seeds N` times ([`SeedVariant`]): the tables
//! show mean ± sd over the seeds, the spec's expectations are judged on the means (the
//! worst seed stated beside), the figures of time series are seed 0's. A sweep of the
//! encoder-noise amplitude in the payload scenario shows each law's sensitivity to it.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use dualv_config::Config;
use dualv_controller::LawKind;

mod checks;
mod figures;
mod model;
mod report;

pub use model::{
    Check, CompareOptions, Comparison, Group, NOISE_SWEEP_COUNTS, PAPER, PaperRow, RunGroup,
    SweepPoint, improvement_pct,
};

use super::simulate::{SeedVariant, SimulationOptions, SimulationResult, run_simulation_variant};
use checks::expectations;
use dualv_runtime::fsutil::{prepare_output_dir, write_atomic};
use dualv_runtime::setup::Scenario;
use figures::{sweep_figure, write_figures};
use model::{Key, SWEEP_LAWS, Timing, sweep_points};
use report::report_markdown;

/// A key of the matrix (sweep None) or of the noise sweep (the amplitude's index).
type Slot = (Key, Option<usize>);
/// One seed's run.
type SeedOutcome = (u32, Result<SimulationResult, String>);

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
    let levels = sweep_levels(cfg);
    let (jobs, matrix_runs) = work_list(cfg, opts, &gain_sets, &levels, seeds);
    // The sweep's configurations, one per amplitude.
    let sweep_cfgs: Vec<Config> = levels
        .iter()
        .map(|&a| {
            let mut c = cfg.clone();
            c.plant.encoder_noise_counts = a;
            c
        })
        .collect();
    let total = jobs.len();
    eprintln!(
        "dualvd compare: {total} SIMULATED runs ({matrix_runs} = gain sets × scenarios × laws × {seeds} seed(s), {} of the noise sweep) of {:.1} s at {} Hz on {} thread(s) (simulated plant, no hardware)",
        total - matrix_runs,
        opts.duration_s,
        cfg.control.rate_hz,
        opts.jobs
    );
    let (results, wall_s, sweep_cpu_s) = run_jobs(cfg, opts, &jobs, &sweep_cfgs)?;
    let (ok, sweep_groups, failures) = group_outcomes(results, seeds, &levels);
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
        sweep_cpu_s,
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
    write_comparison_json(cfg, opts, seeds, &ok, checks, sweep)?;
    if !failures.is_empty() {
        return Err(format!(
            "{} run(s) failed (report written anyway):\n  {}",
            failures.len(),
            failures.join("\n  ")
        ));
    }
    Ok(opts.out_dir.join("report.md"))
}

/// The work list: every gain set × scenario × law × seed, then (with the sweep) the
/// payload runs of each amplitude but the configured one. Also the matrix's share.
fn work_list(
    cfg: &Config,
    opts: &CompareOptions,
    gain_sets: &[String],
    levels: &[f64],
    seeds: u32,
) -> (Vec<Job>, usize) {
    let mut jobs: Vec<Job> = Vec::new();
    for gains in gain_sets {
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
    let matrix_runs = jobs.len();
    // The sweep: the configured gain set, payload scenario, every level but the
    // configured one (the matrix has it already).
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
    (jobs, matrix_runs)
}

/// Every job on `opts.jobs` threads: the outcomes by slot, the wall time (s) and the
/// sweep's summed run time (s).
#[allow(clippy::type_complexity)]
fn run_jobs(
    cfg: &Config,
    opts: &CompareOptions,
    jobs: &[Job],
    sweep_cfgs: &[Config],
) -> Result<(BTreeMap<Slot, Vec<SeedOutcome>>, f64, f64), String> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<BTreeMap<Slot, Vec<SeedOutcome>>> = Mutex::new(BTreeMap::new());
    let bar = crate::progress::bar(jobs.len() as u64, "compare: runs done");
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
                    let t0 = std::time::Instant::now();
                    let result = run_job(cfg, opts, &key, sweep, seed, sweep_cfgs);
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
    Ok((results, wall_s, sweep_wall_ns.into_inner() as f64 * 1e-9))
}

/// One job's simulation: seed 0 of the matrix keeps its records (the figures) and, with
/// --keep-telemetry, its files; a sweep job runs on its amplitude's configuration.
fn run_job(
    cfg: &Config,
    opts: &CompareOptions,
    key: &Key,
    sweep: Option<usize>,
    seed: u32,
    sweep_cfgs: &[Config],
) -> Result<SimulationResult, String> {
    let (gains, scenario, law) = key.clone();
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
    run_simulation_variant(run_cfg, &sim, &SeedVariant::of(run_cfg, seed))
}

/// The outcomes sorted into the matrix's groups and the sweep's, each with all its seeds,
/// and one line per failed run.
#[allow(clippy::type_complexity)]
fn group_outcomes(
    results: BTreeMap<Slot, Vec<SeedOutcome>>,
    seeds: u32,
    levels: &[f64],
) -> (
    BTreeMap<Key, Group>,
    BTreeMap<(LawKind, usize), Group>,
    Vec<String>,
) {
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
    (ok, sweep_groups, failures)
}

/// OUT/comparison.json: every group's summary and per-seed metrics, the checks, the sweep.
fn write_comparison_json(
    cfg: &Config,
    opts: &CompareOptions,
    seeds: u32,
    ok: &BTreeMap<Key, Group>,
    checks: Vec<Check>,
    sweep: Vec<SweepPoint>,
) -> Result<(), String> {
    let comparison = Comparison {
        simulated: crate::simulate::simulated_note(cfg),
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
    })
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
