//! `dualvd tune`: a stability-constrained, derivative-free search (CMA-ES) over one gain
//! set's RISE and adaptation gains on the SIMULATED plant (docs/tuning.md).
//!
//! - [`space`]: the searched keys, their bounds, the log-space map;
//! - [`objective`]: the pure objective and the penalties;
//! - [`cmaes`]: the strategy; [`search`]: the generic loop (replay, threads);
//! - this module: the simulation evaluator, the log, the command;
//! - [`report`]: best.toml, report.md, convergence.png, tune.json.

pub mod cmaes;
pub mod objective;
pub mod report;
pub mod search;
pub mod space;

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use dualv_config::{Config, GainSet};
use dualv_controller::stability::{self, LinearFeedback};
use dualv_controller::{Gains, LawKind};
use serde::{Deserialize, Serialize};

use self::objective::{Combine, Criteria, Infeasible, ScenarioCriteria, Weights};
use self::search::{Evaluate, Evaluation, LogEntry, SearchSettings};
use self::space::SearchSpace;
use super::simulate::{SimulationOptions, run_simulation};
use dualv_runtime::setup::Scenario;

/// The name candidates are inserted under in a cloned configuration.
pub const CANDIDATE_NAME: &str = "tune-candidate";

/// The log's file name in the output folder.
pub const LOG_FILE: &str = "tune-log.jsonl";

/// What to tune, and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TuneSettings {
    pub law: String,
    /// The gain set the search starts from and normalises by (control.gains).
    pub reference_set: String,
    pub evaluations: usize,
    /// Plant seeds: cfg.plant.seed, +1, ...
    pub seeds: Vec<u64>,
    /// CMA-ES's seed.
    pub search_seed: u64,
    pub sigma: f64,
    /// Simulated seconds per run of an evaluation.
    pub duration_s: f64,
    pub min_damping: f64,
    pub rates_hz: Vec<f64>,
    pub weights: Weights,
    /// The searched keys and their bounds.
    pub bounds: Vec<(String, f64, f64)>,
}

impl TuneSettings {
    /// Whether a log written with `other` can be resumed with these settings (the budget
    /// may grow).
    fn same_search(&self, other: &TuneSettings) -> bool {
        TuneSettings {
            evaluations: 0,
            ..self.clone()
        } == TuneSettings {
            evaluations: 0,
            ..other.clone()
        }
    }
}

/// One line of the log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum LogLine {
    Settings(TuneSettings),
    Reference(Evaluation),
    Candidate(LogEntry),
}

/// The least damping and stability of the RISE loop (all three RISE laws share it) of
/// `gains` at `rate_hz`, over the configuration's extreme joint inertias.
pub fn screen(cfg: &Config, gains: &GainSet, rate_hz: f64, inertias: &[f64]) -> (f64, bool) {
    let g = Gains::from(gains);
    match stability::analyse_worst(
        |_| LinearFeedback::rise(&g),
        inertias,
        rate_hz,
        cfg.control.velocity_filter_hz,
        cfg.analysis_delay_periods(),
    ) {
        Some(r) if r.min_damping_ratio.is_finite() => (r.min_damping_ratio, r.stable),
        _ => (f64::NAN, false),
    }
}

/// One simulated run of `gains` (inserted under [`CANDIDATE_NAME`] in a clone of `cfg`
/// with plant.seed = `seed`), in memory.
pub fn simulate_set(
    cfg: &Config,
    gains: &GainSet,
    law: LawKind,
    scenario: Scenario,
    seed: u64,
    duration_s: f64,
) -> Result<ScenarioCriteria, String> {
    let mut c = cfg.clone();
    c.gains.insert(CANDIDATE_NAME.to_owned(), gains.clone());
    c.plant.seed = seed;
    let opts = SimulationOptions {
        law,
        scenario,
        gains: CANDIDATE_NAME.to_owned(),
        duration_s,
        // Only the criteria are used: one record at t = 0, not kept.
        telemetry_every: u32::MAX,
        out_dir: None,
        keep_records: false,
        mcap: false,
        progress: false,
    };
    // The candidate's temporary name means nothing to the reader of a report that also
    // evaluates `soft` and `paper` through here.
    let m = run_simulation(&c, &opts)
        .map_err(|e| e.replace(&format!("gain set `{CANDIDATE_NAME}`"), "the gain set"))?
        .metrics;
    Ok(ScenarioCriteria {
        rms_exy_mm: m.rms_exy_mm,
        rms_etheta_deg: m.rms_etheta_deg,
        energy_nm: m.energy_nm,
        peak_abs_torque_nm: m.peak_abs_torque_nm,
    })
}

/// The simulation evaluator: screen, then both scenarios × every seed.
#[derive(Debug)]
pub struct SimEvaluator<'a> {
    pub cfg: &'a Config,
    pub base: GainSet,
    pub space: &'a SearchSpace,
    pub law: LawKind,
    pub settings: &'a TuneSettings,
    pub inertias: Vec<f64>,
    /// `None` while evaluating the reference itself.
    pub reference: Option<Criteria>,
}

impl SimEvaluator<'_> {
    /// Evaluate a whole gain set.
    pub fn evaluate_set(&self, gains: &GainSet) -> Evaluation {
        let s = self.settings;
        let mut least_damping = Vec::with_capacity(s.rates_hz.len());
        let mut infeasible = None;
        for &rate in &s.rates_hz {
            let (zeta, stable) = screen(self.cfg, gains, rate, &self.inertias);
            least_damping.push(zeta);
            if infeasible.is_none() && !(stable && zeta >= s.min_damping) {
                infeasible = Some(Infeasible::Damping {
                    rate_hz: rate,
                    least_damping: if zeta.is_finite() { zeta } else { -1.0 },
                    required: s.min_damping,
                });
            }
        }
        // The reference is simulated whatever its damping (it only normalises).
        if let (Some(why), Some(_)) = (&infeasible, &self.reference) {
            return Evaluation {
                objective: why.value(),
                infeasible,
                criteria: None,
                least_damping,
                simulated_s: 0.0,
            };
        }
        let mut simulated_s = 0.0;
        let mut per_scenario = Vec::with_capacity(2);
        for scenario in Scenario::ALL {
            let mut runs = Vec::with_capacity(s.seeds.len());
            for &seed in &s.seeds {
                match simulate_set(self.cfg, gains, self.law, scenario, seed, s.duration_s) {
                    Ok(c) => runs.push(c),
                    Err(message) => {
                        let why = Infeasible::Fault {
                            message: format!("{} seed {seed}: {message}", scenario.name()),
                        };
                        return Evaluation {
                            objective: why.value(),
                            infeasible: Some(why),
                            criteria: None,
                            least_damping,
                            simulated_s: simulated_s + s.duration_s,
                        };
                    }
                }
                simulated_s += s.duration_s;
            }
            per_scenario.push(ScenarioCriteria::mean(&runs).unwrap_or(ScenarioCriteria {
                rms_exy_mm: f64::NAN,
                rms_etheta_deg: f64::NAN,
                energy_nm: f64::NAN,
                peak_abs_torque_nm: f64::NAN,
            }));
        }
        let criteria: Criteria = [per_scenario[0], per_scenario[1]];
        let limit = self.cfg.limits.torque_nm;
        let peak = criteria[0]
            .peak_abs_torque_nm
            .max(criteria[1].peak_abs_torque_nm);
        let saturated = peak.is_nan() || peak >= limit * (1.0 - 1e-9);
        if infeasible.is_none() && saturated {
            infeasible = Some(Infeasible::Torque {
                peak_nm: peak,
                limit_nm: limit,
            });
        }
        let objective = match (&infeasible, &self.reference) {
            (Some(why), _) => why.value(),
            (None, Some(r)) => objective::objective(&criteria, r, &s.weights),
            (None, None) => 1.0,
        };
        Evaluation {
            objective,
            infeasible,
            criteria: Some(criteria),
            least_damping,
            simulated_s,
        }
    }
}

impl Evaluate for SimEvaluator<'_> {
    fn evaluate(&self, values: &[f64]) -> Evaluation {
        self.evaluate_set(&self.space.apply(&self.base, values))
    }
}

/// `tune`'s options once the flags are checked.
#[derive(Debug, Clone)]
pub struct TuneOptions {
    pub law: LawKind,
    pub evaluations: usize,
    pub jobs: usize,
    pub seeds: usize,
    pub search_seed: u64,
    pub sigma: f64,
    pub duration_s: f64,
    pub report_duration_s: f64,
    pub min_damping: f64,
    pub rates_hz: Vec<f64>,
    pub weights: Weights,
    pub name: String,
    pub out_dir: PathBuf,
    pub resume: bool,
    pub progress: bool,
}

/// What a finished tune measured (also in tune.json).
#[derive(Debug, Clone, Serialize)]
pub struct TuneOutcome {
    pub best_toml: PathBuf,
    pub report: PathBuf,
    pub best_objective: f64,
    pub evaluated: usize,
    pub replayed: usize,
    pub search_wall_s: f64,
    pub search_simulated_s: f64,
    pub sim_s_per_wall_s: f64,
    pub jobs: usize,
}

fn read_log(path: &Path) -> Result<Vec<LogLine>, String> {
    let f = File::open(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let mut lines = Vec::new();
    let all: Vec<String> = BufReader::new(f)
        .lines()
        .collect::<Result<_, _>>()
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let n = all.len();
    for (i, text) in all.into_iter().enumerate() {
        if text.trim().is_empty() {
            continue;
        }
        match serde_json::from_str(&text) {
            Ok(l) => lines.push(l),
            // The last line of a killed run may be cut short: dropped, re-evaluated.
            Err(_) if i + 1 == n => {}
            Err(e) => {
                return Err(format!(
                    "{}:{}: not a tune log line: {e}",
                    path.display(),
                    i + 1
                ));
            }
        }
    }
    Ok(lines)
}

/// Appends lines, each flushed whole (a crash loses at most the line being written).
struct LogWriter(Mutex<File>);

impl LogWriter {
    fn write(&self, line: &LogLine) -> Result<(), String> {
        let mut text = serde_json::to_string(line).map_err(|e| e.to_string())?;
        text.push('\n');
        let mut f = self
            .0
            .lock()
            .map_err(|_| "log writer poisoned".to_owned())?;
        f.write_all(text.as_bytes())
            .and_then(|()| f.flush())
            .map_err(|e| format!("cannot append to {LOG_FILE}: {e}"))
    }
}

/// The default rates: the configuration's, 1 kHz and 500 Hz (once each).
pub fn default_rates(cfg: &Config) -> Vec<f64> {
    let mut rates = vec![cfg.control.rate_hz];
    for r in [1000.0, 500.0] {
        if !rates.contains(&r) {
            rates.push(r);
        }
    }
    rates
}

/// Run the whole command: search, then the outputs.
pub fn run_tune(cfg: &Config, opts: &TuneOptions) -> Result<TuneOutcome, String> {
    dualv_runtime::fsutil::prepare_output_dir(&opts.out_dir)?;
    let reference_set = cfg.control.gains.clone();
    let base = cfg
        .gains
        .get(&reference_set)
        .cloned()
        .ok_or_else(|| format!("control.gains = \"{reference_set}\" is not a gain set"))?;
    let space = SearchSpace::for_law(opts.law, &base)?;
    let settings = tune_settings(cfg, opts, &space, &reference_set);
    let inertias = cfg.stability_inertias().map_err(|e| e.to_string())?;
    let log_path = opts.out_dir.join(LOG_FILE);
    let (replay, reference) = read_resumed_log(&log_path, opts, &settings)?;
    let file = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|e| format!("cannot write {}: {e}", log_path.display()))?;
    let log = LogWriter(Mutex::new(file));
    log.write(&LogLine::Settings(settings.clone()))?;

    let started = Instant::now();
    let mut evaluator = SimEvaluator {
        cfg,
        base: base.clone(),
        space: &space,
        law: opts.law,
        settings: &settings,
        inertias,
        reference: None,
    };
    let (reference, mut simulated_s) =
        reference_evaluation(&evaluator, opts, &base, reference, &log)?;
    evaluator.reference = reference.criteria;

    let outcome = run_search(opts, &space, &base, &evaluator, &replay, &log)?;
    let search_wall_s = started.elapsed().as_secs_f64();
    simulated_s += fresh_simulated_s(&outcome, &replay);
    let throughput = simulated_s / search_wall_s.max(1e-9);
    let best = outcome.best.map(|i| &outcome.entries[i]);
    eprintln!(
        "dualvd tune: {} evaluations ({} replayed from the log), {:.0} simulated s in {:.1} wall s on {} thread(s): {:.1} simulated s per wall s",
        outcome.entries.len(),
        outcome.replayed,
        simulated_s,
        search_wall_s,
        opts.jobs,
        throughput
    );
    let Some(best) = best else {
        return Err(format!(
            "no feasible candidate in {} evaluations (least damping >= {} at {:?} Hz, torque below the limit, no fault): widen the budget or lower --min-damping; the log is in {}",
            outcome.entries.len(),
            opts.min_damping,
            opts.rates_hz,
            log_path.display()
        ));
    };
    let tuned = report::rounded(&space.apply(&base, &best.values), &space);
    let ctx = report::ReportContext {
        cfg,
        opts,
        settings: &settings,
        space: &space,
        reference: &reference,
        outcome: &outcome,
        best,
        tuned: &tuned,
        search_wall_s,
        search_simulated_s: simulated_s,
        throughput,
    };
    report::write_all(&ctx)
}

/// The reference set's evaluation (replayed from the log, or simulated now and logged) and
/// the simulated seconds spent; refused when it has no criteria (it faulted).
fn reference_evaluation(
    evaluator: &SimEvaluator<'_>,
    opts: &TuneOptions,
    base: &GainSet,
    logged: Option<Evaluation>,
    log: &LogWriter,
) -> Result<(Evaluation, f64), String> {
    let reference_set = &evaluator.settings.reference_set;
    let mut simulated_s = 0.0;
    let reference = match logged {
        Some(r) => r,
        None => {
            eprintln!(
                "dualvd tune: the reference set \"{reference_set}\" under {} ({} seeds x 2 scenarios)",
                opts.law.name(),
                evaluator.settings.seeds.len()
            );
            let r = evaluator.evaluate_set(base);
            simulated_s += r.simulated_s;
            log.write(&LogLine::Reference(r.clone()))?;
            r
        }
    };
    // The reference only normalises: its damping and torque do not matter, a fault does.
    if reference.criteria.is_none() {
        return Err(format!(
            "the reference set \"{reference_set}\" cannot be simulated under {}: {}",
            opts.law.name(),
            reference
                .infeasible
                .as_ref()
                .map_or_else(|| "no criteria".to_owned(), Infeasible::describe)
        ));
    }
    Ok((reference, simulated_s))
}

/// The search's settings as logged (a resumed search must match them).
fn tune_settings(
    cfg: &Config,
    opts: &TuneOptions,
    space: &SearchSpace,
    reference_set: &str,
) -> TuneSettings {
    let base_seed = cfg.plant.seed;
    TuneSettings {
        law: opts.law.name().to_owned(),
        reference_set: reference_set.to_owned(),
        evaluations: opts.evaluations,
        seeds: (0..opts.seeds as u64)
            .map(|i| base_seed.wrapping_add(i))
            .collect(),
        search_seed: opts.search_seed,
        sigma: opts.sigma,
        duration_s: opts.duration_s,
        min_damping: opts.min_damping,
        rates_hz: opts.rates_hz.clone(),
        weights: opts.weights,
        bounds: space
            .dims
            .iter()
            .map(|d| (d.param.key(), d.lo, d.hi))
            .collect(),
    }
}

/// With `--resume`, the existing log's candidates and reference (refused when written
/// with other settings); without it, nothing, and an existing log is refused.
fn read_resumed_log(
    log_path: &Path,
    opts: &TuneOptions,
    settings: &TuneSettings,
) -> Result<(Vec<LogEntry>, Option<Evaluation>), String> {
    let mut replay = Vec::new();
    let mut reference: Option<Evaluation> = None;
    if log_path.exists() {
        if !opts.resume {
            return Err(format!(
                "{} exists: pass --resume to continue that search, or choose another --out",
                log_path.display()
            ));
        }
        for line in read_log(log_path)? {
            match line {
                LogLine::Settings(s) if !s.same_search(settings) => {
                    return Err(format!(
                        "{} was written with other settings (law, seeds, duration, weights, rates, bounds or --seed differ): resume with the same flags and configuration, or choose another --out",
                        log_path.display()
                    ));
                }
                LogLine::Settings(_) => {}
                LogLine::Reference(r) => reference = Some(r),
                LogLine::Candidate(e) => replay.push(e),
            }
        }
    } else if opts.resume {
        return Err(format!(
            "--resume: {} does not exist, there is nothing to resume",
            log_path.display()
        ));
    }
    Ok((replay, reference))
}

/// The CMA-ES search from the base set, every candidate logged, with a progress bar.
fn run_search(
    opts: &TuneOptions,
    space: &SearchSpace,
    base: &GainSet,
    evaluator: &SimEvaluator<'_>,
    replay: &[LogEntry],
    log: &LogWriter,
) -> Result<search::SearchOutcome, String> {
    let bar = opts
        .progress
        .then(|| crate::progress::bar(opts.evaluations as u64, "tune: evaluations"));
    let search_settings = SearchSettings {
        evaluations: opts.evaluations,
        jobs: opts.jobs,
        seed: opts.search_seed,
        sigma: opts.sigma,
    };
    let sink = |e: &LogEntry| log.write(&LogLine::Candidate(e.clone()));
    let progress = |n: usize| {
        if let Some(b) = &bar {
            b.set_position(n as u64);
        }
    };
    let start_values = space.values_of(base);
    let outcome = search::search(
        space,
        &start_values,
        evaluator,
        &search_settings,
        replay,
        &sink,
        &progress,
    )?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(outcome)
}

/// Simulated seconds of the candidates evaluated now (not replayed from the log).
fn fresh_simulated_s(outcome: &search::SearchOutcome, replay: &[LogEntry]) -> f64 {
    let replayed_indices: std::collections::BTreeSet<usize> =
        replay.iter().map(|e| e.index).collect();
    outcome
        .entries
        .iter()
        .filter(|e| !replayed_indices.contains(&e.index))
        .map(|e| e.evaluation.simulated_s)
        .sum::<f64>()
}

mod cli;
#[cfg(test)]
use cli::free_set_name;
pub use cli::{TuneArgs, options, run_cli};

#[cfg(test)]
mod tests;
