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
    /// The plants every candidate is scored on, worst case (empty: the configured one).
    #[serde(default)]
    pub ensemble: Vec<String>,
    /// Chatter bounds at steady tracking (N·m): per-period torque steps' p99 and RMS.
    #[serde(default)]
    pub max_step_p99_nm: Option<f64>,
    #[serde(default)]
    pub max_step_rms_nm: Option<f64>,
    /// The linear screen's delay (periods; `None`: the configuration's) and current
    /// loop (Hz; 0: none).
    #[serde(default)]
    pub screen_delay_periods: Option<u32>,
    #[serde(default)]
    pub screen_current_loop_hz: f64,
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
    screen_with(
        cfg,
        gains,
        rate_hz,
        inertias,
        cfg.analysis_delay_periods(),
        0.0,
    )
}

/// [`screen`] with `delay_periods` of delay and a current loop of `current_loop_hz`.
pub fn screen_with(
    cfg: &Config,
    gains: &GainSet,
    rate_hz: f64,
    inertias: &[f64],
    delay_periods: u32,
    current_loop_hz: f64,
) -> (f64, bool) {
    let g = Gains::from(gains);
    match stability::analyse_worst_with_lag(
        |_| LinearFeedback::rise(&g),
        inertias,
        rate_hz,
        cfg.control.velocity_filter_hz,
        delay_periods,
        current_loop_hz,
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
        torque_step_p99_nm: m.torque_step_p99_nm,
        torque_step_rms_nm: m.torque_step_rms_nm,
    })
}

/// The robust ensemble (issue 21): the configured plant, its masses ×0.7 and ×1.3, two
/// more periods of actuation delay, and 2 counts of encoder noise; each with its name.
pub fn robust_ensemble(cfg: &Config) -> Result<Vec<(String, Config)>, String> {
    use crate::fit::space::set_key;
    let mut out = vec![("as configured".to_owned(), cfg.clone())];
    let delay = f64::from(cfg.plant.actuation_delay_periods) + 2.0;
    for (name, key, v) in [
        ("masses x0.7", "masses.scale", 0.7),
        ("masses x1.3", "masses.scale", 1.3),
        ("delay +2 periods", "plant.actuation_delay_periods", delay),
        ("encoder noise 2 counts", "plant.encoder_noise_counts", 2.0),
    ] {
        let mut c = cfg.clone();
        set_key(&mut c, cfg, key, v)?;
        if let Some(e) = c.range_errors().first() {
            return Err(format!(
                "ensemble member \"{name}\" is not a valid plant: {e}"
            ));
        }
        out.push((name.to_owned(), c));
    }
    Ok(out)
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
    /// The plants scored, worst case; the configuration alone when empty.
    pub members: Vec<(String, Config)>,
}

impl SimEvaluator<'_> {
    /// Evaluate a whole gain set.
    pub fn evaluate_set(&self, gains: &GainSet) -> Evaluation {
        let s = self.settings;
        let mut least_damping = Vec::with_capacity(s.rates_hz.len());
        let mut infeasible = None;
        let delay = s
            .screen_delay_periods
            .unwrap_or_else(|| self.cfg.analysis_delay_periods());
        for &rate in &s.rates_hz {
            let (zeta, stable) = screen_with(
                self.cfg,
                gains,
                rate,
                &self.inertias,
                delay,
                s.screen_current_loop_hz,
            );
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
        let own = [("as configured".to_owned(), self.cfg.clone())];
        let members: &[(String, Config)] = if self.members.is_empty() {
            &own
        } else {
            &self.members
        };
        let mut per_scenario = Vec::with_capacity(2);
        for scenario in Scenario::ALL {
            let mut worst = Vec::with_capacity(members.len());
            for (name, cfg) in members {
                let mut runs = Vec::with_capacity(s.seeds.len());
                for &seed in &s.seeds {
                    match simulate_set(cfg, gains, self.law, scenario, seed, s.duration_s) {
                        Ok(c) => runs.push(c),
                        Err(message) => {
                            let on = if members.len() > 1 {
                                format!(" ({name})")
                            } else {
                                String::new()
                            };
                            let why = Infeasible::Fault {
                                message: format!("{} seed {seed}{on}: {message}", scenario.name()),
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
                worst.extend(ScenarioCriteria::mean(&runs));
            }
            per_scenario.push(ScenarioCriteria::worst(&worst).unwrap_or(ScenarioCriteria {
                rms_exy_mm: f64::NAN,
                rms_etheta_deg: f64::NAN,
                energy_nm: f64::NAN,
                peak_abs_torque_nm: f64::NAN,
                torque_step_p99_nm: f64::NAN,
                torque_step_rms_nm: f64::NAN,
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
        if infeasible.is_none() {
            infeasible = chatter(&criteria, s);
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

/// The chatter bounds' verdict on the worst scenario, if any bound is set and passed.
fn chatter(criteria: &Criteria, s: &TuneSettings) -> Option<Infeasible> {
    let p99 = criteria[0]
        .torque_step_p99_nm
        .max(criteria[1].torque_step_p99_nm);
    let rms = criteria[0]
        .torque_step_rms_nm
        .max(criteria[1].torque_step_rms_nm);
    let (max_p99, max_rms) = (
        s.max_step_p99_nm.unwrap_or(f64::INFINITY),
        s.max_step_rms_nm.unwrap_or(f64::INFINITY),
    );
    (!(p99 <= max_p99 && rms <= max_rms)).then_some(Infeasible::Chatter {
        p99_nm: p99,
        rms_nm: rms,
        max_p99_nm: max_p99,
        max_rms_nm: max_rms,
    })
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
    /// Score every candidate by its worst case over [`robust_ensemble`].
    pub ensemble: bool,
    pub max_step_p99_nm: Option<f64>,
    pub max_step_rms_nm: Option<f64>,
    pub screen_delay_periods: Option<u32>,
    pub screen_current_loop_hz: f64,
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
    let members = if opts.ensemble {
        robust_ensemble(cfg)?
    } else {
        Vec::new()
    };
    let settings = tune_settings(cfg, opts, &space, &reference_set, &members);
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
        members,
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
    members: &[(String, Config)],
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
        ensemble: members.iter().map(|(n, _)| n.clone()).collect(),
        max_step_p99_nm: opts.max_step_p99_nm,
        max_step_rms_nm: opts.max_step_rms_nm,
        screen_delay_periods: opts.screen_delay_periods,
        screen_current_loop_hz: opts.screen_current_loop_hz,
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
