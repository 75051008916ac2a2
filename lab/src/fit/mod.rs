//! `dualvd fit-plant`: the simulated plant's effects fitted (CMA-ES, within their
//! plausible ranges) so that simulations with the gains that produced a measurement
//! reproduce it; then validated on targets it was not fitted to (docs/fit-plant.md).
//!
//! - [`targets`]: the measured cells, from a targets file or `serve`'s experiment folders;
//! - [`space`]: the searched keys, their bounds and scales, the gain conventions;
//! - [`model`]: one candidate's simulations, predictions, residuals and objective;
//! - this module: the search and its log; [`analysis`]: uncertainty and identifiability;
//! - `report`: twin.toml, plant.toml, report.md, fit.json and the figures.

pub mod analysis;
mod cli;
pub mod model;
mod report;
pub mod space;
pub mod targets;

use std::collections::BTreeMap;
use std::fs::OpenOptions;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use serde::Serialize;

pub use cli::{FitPlantArgs, run_cli};

use self::model::{Evaluation, Problem};
use self::space::Convention;
use self::targets::Role;
use crate::tune::cmaes::CmaEs;
use crate::tune::search::parallel_map;

/// The log's file name in the output folder.
pub const LOG_FILE: &str = "fit-log.jsonl";

/// How the fit runs.
#[derive(Debug, Clone)]
pub struct FitOptions {
    pub evaluations: usize,
    pub jobs: usize,
    pub seeds: u32,
    pub search_seed: u64,
    /// Initial CMA-ES step in the unit cube.
    pub sigma: f64,
    pub duration_s: f64,
    pub convention: Convention,
    /// Points along each parameter's slice.
    pub slice_points: usize,
    pub out_dir: PathBuf,
    pub progress: bool,
}

/// One line of the log: one candidate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogEntry {
    pub index: usize,
    pub generation: usize,
    pub params: BTreeMap<String, f64>,
    /// In the space's order.
    pub values: Vec<f64>,
    /// Where CMA-ES sampled it (may lie outside the cube: `values` are clamped).
    pub unit: Vec<f64>,
    pub objective: f64,
    /// What CMA-ES was told: the objective plus the distance outside the cube.
    pub told: f64,
    pub fault: Option<String>,
}

/// The search's result.
#[derive(Debug, Clone)]
pub struct SearchResult {
    pub entries: Vec<LogEntry>,
    /// Index of the lowest objective without a fault.
    pub best: Option<usize>,
    pub simulated_s: f64,
}

/// Penalty per squared unit outside the cube (keeps CMA-ES's mean inside).
const OUTSIDE_PENALTY: f64 = 100.0;

/// The CMA-ES search over `problem`'s fitted targets, from `start` (values), each
/// candidate appended to `log` as it finishes.
pub fn search(
    problem: &Problem<'_>,
    start: &[f64],
    opts: &FitOptions,
    log: &(dyn Fn(&LogEntry) -> Result<(), String> + Sync),
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SearchResult, String> {
    let space = problem.space;
    let start_unit: Vec<f64> = space
        .iter()
        .zip(start)
        .map(|(s, v)| {
            let u = s.to_unit(*v);
            if u.is_finite() {
                u.clamp(0.0, 1.0)
            } else {
                0.5
            }
        })
        .collect();
    let mut es = CmaEs::new(&start_unit, opts.sigma, opts.search_seed)?;
    let mut entries: Vec<LogEntry> = Vec::with_capacity(opts.evaluations);
    let log_error: Mutex<Option<String>> = Mutex::new(None);
    let mut simulated_s = 0.0;
    let mut generation = 0;
    while entries.len() < opts.evaluations {
        let units = es.ask();
        let take = units.len().min(opts.evaluations - entries.len());
        let first = entries.len();
        let fresh = parallel_map(&units[..take], opts.jobs, |k, unit| {
            let values: Vec<f64> = space
                .iter()
                .zip(unit)
                .map(|(s, u)| s.from_unit(*u))
                .collect();
            let e = problem.evaluate(&values, &[Role::Fit]);
            let outside: f64 = unit
                .iter()
                .map(|u| ((-u).max(0.0) + (u - 1.0).max(0.0)).powi(2))
                .sum::<f64>();
            let entry = LogEntry {
                index: first + k,
                generation,
                params: space
                    .iter()
                    .zip(&values)
                    .map(|(s, v)| (s.key.clone(), *v))
                    .collect(),
                values,
                unit: unit.clone(),
                objective: e.objective,
                told: e.objective + OUTSIDE_PENALTY * outside,
                fault: e.fault.clone(),
            };
            if let Err(err) = log(&entry)
                && let Ok(mut slot) = log_error.lock()
            {
                slot.get_or_insert(err);
            }
            (entry, e.simulated_s)
        });
        if let Some(err) = log_error.lock().ok().and_then(|mut s| s.take()) {
            return Err(err);
        }
        let mut told: Vec<f64> = Vec::with_capacity(units.len());
        for (entry, s) in fresh {
            simulated_s += s;
            told.push(entry.told);
            entries.push(entry);
        }
        progress(entries.len());
        if take < units.len() {
            break;
        }
        es.tell(&told)?;
        generation += 1;
    }
    let best = entries
        .iter()
        .filter(|e| e.fault.is_none())
        .min_by(|a, b| a.objective.total_cmp(&b.objective))
        .map(|e| e.index);
    Ok(SearchResult {
        entries,
        best,
        simulated_s,
    })
}

/// What a finished fit measured.
#[derive(Debug, Clone)]
pub struct FitOutcome {
    pub search: SearchResult,
    /// The best candidate over every target (fitted, held-out and checked).
    pub best_eval: Evaluation,
    pub best_values: Vec<f64>,
    pub analysis: analysis::Analysis,
    pub wall_s: f64,
}

/// Search, then evaluate the best on every target and analyse it.
pub fn run_fit(problem: &Problem<'_>, opts: &FitOptions) -> Result<FitOutcome, String> {
    let log_path = opts.out_dir.join(LOG_FILE);
    let file = OpenOptions::new()
        .create_new(true)
        .write(true)
        .open(&log_path)
        .map_err(|e| {
            format!(
                "cannot create {}: {e} (choose an --out without a fit in it)",
                log_path.display()
            )
        })?;
    let file = Mutex::new(file);
    let log = |entry: &LogEntry| -> Result<(), String> {
        let mut text = serde_json::to_string(entry).map_err(|e| e.to_string())?;
        text.push('\n');
        let mut f = file.lock().map_err(|_| "fit log poisoned".to_owned())?;
        f.write_all(text.as_bytes())
            .and_then(|()| f.flush())
            .map_err(|e| format!("cannot append to {}: {e}", log_path.display()))
    };
    let bar = opts
        .progress
        .then(|| crate::progress::bar(opts.evaluations as u64, "fit-plant: evaluations"));
    let progress = |n: usize| {
        if let Some(b) = &bar {
            b.set_position(n as u64);
        }
    };
    let started = Instant::now();
    let start: Vec<f64> = problem.space.iter().map(|s| s.from_unit(0.5)).collect();
    let result = search(problem, &start, opts, &log, &progress)?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let Some(best) = result.best else {
        return Err(format!(
            "every one of the {} candidates faulted: the first said {}; the log is in {}",
            result.entries.len(),
            result
                .entries
                .first()
                .and_then(|e| e.fault.clone())
                .unwrap_or_default(),
            log_path.display()
        ));
    };
    let best_values = result.entries[best].values.clone();
    eprintln!(
        "dualvd fit-plant: best objective {:.3} after {} evaluations; predicting every target and analysing the fit",
        result.entries[best].objective,
        result.entries.len()
    );
    let best_eval = problem.evaluate(&best_values, &[Role::Fit, Role::HeldOut, Role::Check]);
    if let Some(f) = &best_eval.fault {
        return Err(format!(
            "the best fit faults on the held-out or checked targets: {f}"
        ));
    }
    let analysis = analysis::analyse(
        problem,
        &best_values,
        &best_eval,
        opts.jobs,
        opts.slice_points,
    );
    Ok(FitOutcome {
        search: result,
        best_eval,
        best_values,
        analysis,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests;
