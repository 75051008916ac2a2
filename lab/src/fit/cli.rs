//! `dualvd fit-plant`'s command line: its flags, their checks (each refusal names the
//! flag and the allowed range), the problem built from the configuration and the
//! targets, and the run with its outputs.

use std::path::PathBuf;

use dualv_config::{Config, EMBEDDED_ORIGIN, EMBEDDED_TOML};

use super::model::Problem;
use super::space::{Convention, ErrorUnit, TorqueUnit, plausible_fixed, plausible_space, set_key};
use super::targets::{self, Targets};
use super::{FitOptions, LOG_FILE, report, run_fit};

/// The `fit-plant` subcommand's flags.
#[derive(Debug, Clone, clap::Args)]
pub struct FitPlantArgs {
    /// A targets file (config/targets/iros2014.toml: the paper's Tables I–II and figure
    /// envelopes).
    #[arg(long, conflicts_with = "experiment")]
    pub targets: Option<PathBuf>,
    /// An experiment folder recorded by `serve` (STATE_DIR/runs/NAME): its metrics.json
    /// becomes targets (RMS errors and mean |τ| fitted; peak |τ| and E checked).
    /// Repeat for several.
    #[arg(long)]
    pub experiment: Vec<PathBuf>,
    /// Relative tolerance of the experiments' targets.
    #[arg(long, default_value_t = 0.15)]
    pub tolerance: f64,
    /// Configuration file (default: the embedded dual-v.toml): its plant is the start,
    /// its gain sets are the ones the targets name.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The unit the measured gains saw the errors in (a hypothesis, one fit each).
    #[arg(long, value_enum, default_value = "rad")]
    pub error_unit: ErrorUnit,
    /// The unit the measured gains' output was in (N·m, or % / ‰ of the torque limit).
    #[arg(long, value_enum, default_value = "nm")]
    pub torque_unit: TorqueUnit,
    /// CMA-ES candidates to evaluate (each: every fitted cell x --seeds runs).
    #[arg(long, default_value_t = 120)]
    pub evaluations: usize,
    /// Parallel candidates (default: the number of CPUs).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Plant seeds per cell (noise stream and start offset, as simulate --seeds).
    #[arg(long, default_value_t = 2)]
    pub seeds: u32,
    /// CMA-ES's seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Initial CMA-ES step in the unit cube.
    #[arg(long, default_value_t = 0.25)]
    pub sigma: f64,
    /// Simulated seconds per run (default: the targets' duration, else the trajectory's).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Points along each parameter's slice in the analysis.
    #[arg(long, default_value_t = 7)]
    pub slice_points: usize,
    #[arg(long)]
    pub out: PathBuf,
}

fn range_error(flag: &str, v: impl std::fmt::Display, allowed: &str) -> String {
    format!("{flag} = {v} is out of range: allowed {allowed}")
}

/// The targets, with the built-in space (and its fixed keys) when they list no parameters.
fn read_targets(cfg: &Config, a: &FitPlantArgs) -> Result<Targets, String> {
    let mut t = match (&a.targets, a.experiment.is_empty()) {
        (Some(path), true) => targets::load_file(path)?,
        (None, false) => {
            if !(a.tolerance.is_finite() && (0.001..=10.0).contains(&a.tolerance)) {
                return Err(range_error("--tolerance", a.tolerance, "0.001 to 10"));
            }
            targets::from_experiments(&a.experiment, cfg.control.rate_hz, a.tolerance)?
        }
        _ => return Err("give --targets FILE or one or more --experiment DIR".into()),
    };
    if t.parameters.is_empty() {
        // The built-in space, without what the targets file fixes.
        t.parameters = plausible_space();
        t.parameters
            .retain(|p| !t.fixed.iter().any(|(k, _)| k == &p.key));
        let mut fixed = plausible_fixed();
        fixed.retain(|(k, _)| !t.fixed.iter().any(|(f, _)| f == k));
        t.fixed.extend(fixed);
    }
    for target in &t.targets {
        if !cfg.gains.contains_key(&target.gains) {
            return Err(format!(
                "{}: target \"{}\" names gain set \"{}\", which the configuration does not have",
                t.origin, target.name, target.gains
            ));
        }
    }
    Ok(t)
}

/// Check the flags: the options, or an error naming the flag.
fn options(cfg: &Config, a: &FitPlantArgs, targets: &Targets) -> Result<FitOptions, String> {
    if !(1..=100_000).contains(&a.evaluations) {
        return Err(range_error("--evaluations", a.evaluations, "1 to 100000"));
    }
    let jobs = match a.jobs {
        Some(j) if (1..=256).contains(&j) => j,
        Some(j) => return Err(range_error("--jobs", j, "1 to 256")),
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    if !(1..=100).contains(&a.seeds) {
        return Err(range_error("--seeds", a.seeds, "1 to 100"));
    }
    if !(a.sigma > 0.0 && a.sigma <= 1.0) {
        return Err(range_error("--sigma", a.sigma, "(0, 1]"));
    }
    if !(2..=50).contains(&a.slice_points) {
        return Err(range_error("--slice-points", a.slice_points, "2 to 50"));
    }
    let rate = cfg.control.rate_hz;
    let duration_s = match a.duration.or(targets.duration_s) {
        Some(d) => dualv_runtime::setup::check_duration_s(d, rate)?,
        None => cfg.trajectory().map_err(|e| e.to_string())?.duration_s(),
    };
    Ok(FitOptions {
        evaluations: a.evaluations,
        jobs,
        seeds: a.seeds,
        search_seed: a.seed,
        sigma: a.sigma,
        duration_s,
        convention: Convention {
            error: a.error_unit,
            torque: a.torque_unit,
        },
        slice_points: a.slice_points,
        out_dir: a.out.clone(),
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    })
}

/// The configuration with the fixed keys, and each parameter's bounds checked against
/// the configuration's own ranges (a bound the configuration refuses is refused here,
/// naming the targets file).
fn fixed_config(cfg: &Config, t: &Targets) -> Result<Config, String> {
    let mut base = cfg.clone();
    for (k, v) in &t.fixed {
        set_key(&mut base, cfg, k, *v).map_err(|e| format!("{}: fixed: {e}", t.origin))?;
    }
    if let Some(e) = base.range_errors().first() {
        return Err(format!(
            "{}: the fixed keys make the configuration invalid: {e}",
            t.origin
        ));
    }
    for spec in &t.parameters {
        for (edge, v) in [("lo", spec.lo), ("hi", spec.hi)] {
            let mut c = base.clone();
            set_key(&mut c, cfg, &spec.key, v).map_err(|e| format!("{}: {e}", t.origin))?;
            if let Some(e) = c.range_errors().first() {
                return Err(format!(
                    "{}: parameter {} {edge} = {v} is outside what the configuration allows: {e}",
                    t.origin, spec.key
                ));
            }
        }
    }
    Ok(base)
}

/// `dualvd fit-plant`: read, check, fit, write, print what was written.
pub fn run_cli(a: &FitPlantArgs) -> Result<(), String> {
    let (cfg, _) = Config::load_or_default(a.config.as_deref()).map_err(|e| e.to_string())?;
    let (config_text, config_origin) = match &a.config {
        Some(p) => (
            std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()))?,
            p.display().to_string(),
        ),
        None => (EMBEDDED_TOML.to_owned(), EMBEDDED_ORIGIN.to_owned()),
    };
    let targets = read_targets(&cfg, a)?;
    let opts = options(&cfg, a, &targets)?;
    let base = fixed_config(&cfg, &targets)?;
    let _lock = dualv_runtime::fsutil::claim_output_dir(&opts.out_dir)?;
    let problem = Problem {
        base: &base,
        original: &cfg,
        targets: &targets,
        space: &targets.parameters,
        convention: opts.convention,
        seeds: opts.seeds,
        duration_s: opts.duration_s,
    };
    let fitted = targets
        .targets
        .iter()
        .filter(|t| t.role == super::targets::Role::Fit)
        .count();
    eprintln!(
        "dualvd fit-plant: SIMULATED plant fitted to {} ({} targets, {fitted} fitted): {} parameters, {} evaluations x {} seeds x {:.1} s at {} Hz on {} thread(s); gains read as {}",
        targets.origin,
        targets.targets.len(),
        targets.parameters.len(),
        opts.evaluations,
        opts.seeds,
        opts.duration_s,
        cfg.control.rate_hz,
        opts.jobs,
        opts.convention.describe()
    );
    let outcome = run_fit(&problem, &opts)?;
    let ctx = report::ReportContext {
        problem: &problem,
        opts: &opts,
        outcome: &outcome,
        config_text: &config_text,
        config_origin: &config_origin,
    };
    let written = report::write_all(&ctx)?;
    if let Some((key, value, obj)) = report::better_on_a_slice(&outcome) {
        eprintln!(
            "dualvd fit-plant: warning: not converged: {key} = {value} gives objective {obj:.3} < {:.3}; rerun with more --evaluations",
            outcome.best_eval.objective
        );
    }
    if let Some(why) = &written.twin_refused {
        eprintln!(
            "dualvd fit-plant: warning: the fitted configuration does not load back, written as {}: {why}",
            written.twin.display()
        );
    }
    println!(
        "best objective {:.3} over the fitted targets; wrote {}, {}, plant.toml, fit.json, residuals.png, slices.png and {LOG_FILE} in {}",
        outcome.best_eval.objective,
        written.twin.display(),
        written.report.display(),
        opts.out_dir.display()
    );
    Ok(())
}
