//! `dualvd tune`'s command line: its arguments, their checks (each refusal names the flag
//! and the allowed range), and the run with its report.

use super::*;

/// The `tune` subcommand's flags (main.rs forwards them).
#[derive(Debug, Clone, clap::Args)]
pub struct TuneArgs {
    /// The law to tune for: rise, rise-adaptive or rise-adaptive-torque.
    #[arg(long)]
    pub law: String,
    /// Configuration file (default: the embedded dual-v.toml); the search starts from its
    /// control.gains set and normalises by it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Candidates to evaluate (each: both scenarios x --seeds runs).
    #[arg(long, default_value_t = 48)]
    pub evaluations: usize,
    /// Parallel candidates (default: the number of CPUs).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Plant seeds per scenario (plant.seed, plant.seed + 1, ...).
    #[arg(long, default_value_t = 2)]
    pub seeds: usize,
    /// CMA-ES's seed (a resumed search must use the same).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Initial CMA-ES step in the unit cube of the log-scaled bounds.
    #[arg(long, default_value_t = 0.15)]
    pub sigma: f64,
    /// Simulated seconds per run while searching (default: 2 trajectory cycles).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Simulated seconds per run of the final report (default: the whole trajectory).
    #[arg(long)]
    pub report_duration: Option<f64>,
    /// Least damping the linear screen must show at every rate.
    #[arg(long, default_value_t = 0.25)]
    pub min_damping: f64,
    /// Rates (Hz) the screen checks (default: the configuration's, 1000, 500).
    #[arg(long, value_delimiter = ',')]
    pub rates: Vec<f64>,
    #[arg(long, default_value_t = 1.0)]
    pub weight_exy: f64,
    #[arg(long, default_value_t = 1.0)]
    pub weight_etheta: f64,
    /// `worst`: the largest weighted ratio; `mean`: their weighted mean.
    #[arg(long, default_value = "worst")]
    pub combine: String,
    /// E may exceed the reference set's by this much (%) without a penalty.
    #[arg(long, default_value_t = 2.0)]
    pub energy_tolerance_pct: f64,
    /// Penalty per % of E beyond the tolerance.
    #[arg(long, default_value_t = 0.1)]
    pub energy_penalty: f64,
    /// The name of the tuned set in best.toml (default: `tuned`, or the first free of
    /// `tuned2`, `tuned3`, … when the configuration has a set `tuned`; a name the
    /// configuration already uses is refused).
    #[arg(long)]
    pub name: Option<String>,
    /// Continue the search logged in OUT/tune-log.jsonl.
    #[arg(long)]
    pub resume: bool,
    /// Score each candidate by its worst case over an ensemble of plants: the configured
    /// one, masses x0.7 and x1.3, two more periods of delay, 2 counts of encoder noise.
    #[arg(long)]
    pub ensemble: bool,
    /// Refuse candidates whose per-period torque steps at steady tracking have a 99th
    /// percentile above this (N·m, worst scenario and member).
    #[arg(long)]
    pub max_step_p99: Option<f64>,
    /// Likewise for the steps' RMS (N·m).
    #[arg(long)]
    pub max_step_rms: Option<f64>,
    /// Periods of delay in the linear screen (default: the configuration's).
    #[arg(long)]
    pub screen_delay: Option<u32>,
    /// A first-order current loop in the linear screen (Hz; default none).
    #[arg(long)]
    pub screen_current_loop_hz: Option<f64>,
    #[arg(long)]
    pub out: PathBuf,
}

/// Upper bound of --jobs.
const MAX_JOBS: usize = 256;

fn range_error(flag: &str, v: impl std::fmt::Display, allowed: &str) -> String {
    format!("{flag} = {v} is out of range: allowed {allowed}")
}

/// Check the flags against the configuration: [`TuneOptions`] or an error naming the flag.
pub fn options(cfg: &Config, a: &TuneArgs) -> Result<TuneOptions, String> {
    let law = tunable_law(&a.law)?;
    if !(1..=100_000).contains(&a.evaluations) {
        return Err(range_error("--evaluations", a.evaluations, "1 to 100000"));
    }
    let jobs = match a.jobs {
        Some(j) if (1..=MAX_JOBS).contains(&j) => j,
        Some(j) => return Err(range_error("--jobs", j, &format!("1 to {MAX_JOBS}"))),
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    if !(1..=100).contains(&a.seeds) {
        return Err(range_error("--seeds", a.seeds, "1 to 100"));
    }
    if !(a.sigma > 0.0 && a.sigma <= 1.0) {
        return Err(range_error("--sigma", a.sigma, "(0, 1]"));
    }
    let cycle_s = cfg
        .trajectory()
        .map_err(|e| e.to_string())?
        .cycle_duration_s();
    let rate = cfg.control.rate_hz;
    let duration_s = match a.duration {
        Some(d) => dualv_runtime::setup::check_duration_s(d, rate)?,
        None => 2.0 * cycle_s,
    };
    let report_duration_s = match a.report_duration {
        Some(d) => dualv_runtime::setup::check_duration_s(d, rate)
            .map_err(|e| e.replacen("--duration", "--report-duration", 1))?,
        None => cfg.trajectory().map_err(|e| e.to_string())?.duration_s(),
    };
    if !(a.min_damping.is_finite() && (-1.0..=1.0).contains(&a.min_damping)) {
        return Err(range_error("--min-damping", a.min_damping, "-1 to 1"));
    }
    let rates_hz = checked_rates(cfg, &a.rates)?;
    let weights = checked_weights(a)?;
    for (flag, v) in [
        ("--max-step-p99", a.max_step_p99),
        ("--max-step-rms", a.max_step_rms),
    ] {
        if let Some(v) = v
            && !(v.is_finite() && v > 0.0 && v <= 127.0)
        {
            return Err(range_error(flag, v, "(0, 127] N·m"));
        }
    }
    if let Some(d) = a.screen_delay
        && d > 16
    {
        return Err(range_error("--screen-delay", d, "0 to 16 periods"));
    }
    let screen_current_loop_hz = a.screen_current_loop_hz.unwrap_or(0.0);
    if !(screen_current_loop_hz.is_finite() && (0.0..=1e6).contains(&screen_current_loop_hz)) {
        return Err(range_error(
            "--screen-current-loop-hz",
            screen_current_loop_hz,
            "0 to 1e6 Hz",
        ));
    }
    let name = checked_set_name(cfg, a.name.as_deref())?;
    Ok(TuneOptions {
        law,
        evaluations: a.evaluations,
        jobs,
        seeds: a.seeds,
        search_seed: a.seed,
        sigma: a.sigma,
        duration_s,
        report_duration_s,
        min_damping: a.min_damping,
        rates_hz,
        weights,
        name,
        out_dir: a.out.clone(),
        resume: a.resume,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        ensemble: a.ensemble,
        max_step_p99_nm: a.max_step_p99,
        max_step_rms_nm: a.max_step_rms,
        screen_delay_periods: a.screen_delay,
        screen_current_loop_hz,
    })
}

/// `--law`: one of the laws with gains to tune (RISE and the two adaptive variants).
fn tunable_law(name: &str) -> Result<LawKind, String> {
    LawKind::from_name(name)
        .filter(|l| {
            matches!(
                l,
                LawKind::Rise | LawKind::RiseAdaptive | LawKind::RiseAdaptiveTorque
            )
        })
        .ok_or_else(|| {
            format!(
                "--law {name} cannot be tuned: allowed rise, rise-adaptive, rise-adaptive-torque"
            )
        })
}

/// `--rates` (default: [`default_rates`]), each in range and fast enough for the
/// configured velocity filter.
fn checked_rates(cfg: &Config, rates: &[f64]) -> Result<Vec<f64>, String> {
    let rates_hz = if rates.is_empty() {
        default_rates(cfg)
    } else {
        rates.to_vec()
    };
    for r in &rates_hz {
        if !(r.is_finite() && (100.0..=20_000.0).contains(r)) {
            return Err(range_error("--rates", r, "100 to 20000 Hz each"));
        }
        if cfg.control.velocity_filter_hz >= r / 2.0 {
            return Err(format!(
                "--rates: {r} Hz is too slow for control.velocity_filter_hz = {} Hz (it must stay below half the rate)",
                cfg.control.velocity_filter_hz
            ));
        }
    }
    Ok(rates_hz)
}

/// The objective's weights from `--weight-*`, `--combine` and `--energy-*`, checked.
fn checked_weights(a: &TuneArgs) -> Result<Weights, String> {
    let combine = match a.combine.as_str() {
        "worst" => Combine::Worst,
        "mean" => Combine::Mean,
        other => {
            return Err(format!(
                "--combine {other} is not known: allowed worst, mean"
            ));
        }
    };
    let weights = Weights {
        exy: a.weight_exy,
        etheta: a.weight_etheta,
        combine,
        energy_tolerance_pct: a.energy_tolerance_pct,
        energy_penalty_per_pct: a.energy_penalty,
    };
    weights.check()?;
    Ok(weights)
}

/// `--name` (default: [`free_set_name`]): a usable name no gain set of the configuration has.
fn checked_set_name(cfg: &Config, name: Option<&str>) -> Result<String, String> {
    let name = match name {
        Some(n) => n.to_owned(),
        None => free_set_name(cfg),
    };
    let name_ok = !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if !name_ok || name == CANDIDATE_NAME {
        return Err(format!(
            "--name {name:?} is not usable: 1 to 64 of A-Z a-z 0-9 _ -, not \"{CANDIDATE_NAME}\""
        ));
    }
    // The report tells the sets apart by name (the tuned one against the reference,
    // control.gains), and best.toml is pasted beside the existing sets.
    if cfg.gains.contains_key(&name) {
        return Err(format!(
            "--name {name:?} is already a gain set of the configuration ([gains.{name}]{}): choose another name",
            if name == cfg.control.gains {
                ", the reference set control.gains"
            } else {
                ""
            }
        ));
    }
    Ok(name)
}

/// The default --name: `tuned`, or `tuned2`, `tuned3`, … if the configuration has it (the
/// shipped dual-v.toml has `tuned`, dualvd tune's set of issue 11).
pub(super) fn free_set_name(cfg: &Config) -> String {
    std::iter::once("tuned".to_owned())
        .chain((2..).map(|i| format!("tuned{i}")))
        .find(|n| !cfg.gains.contains_key(n))
        .expect("a free name among infinitely many")
}

/// `dualvd tune`: load the configuration, check the flags, run, print what was written.
pub fn run_cli(a: &TuneArgs) -> Result<(), String> {
    let cfg = Config::load_or_default(a.config.as_deref())
        .map(|(cfg, _)| cfg)
        .map_err(|e| e.to_string())?;
    let opts = options(&cfg, a)?;
    let _lock = dualv_runtime::fsutil::claim_output_dir(&opts.out_dir)?;
    eprintln!(
        "dualvd tune: SIMULATED plant (no hardware): law {}, {} evaluations x 2 scenarios x {} seeds x {:.1} s at {} Hz on {} thread(s); screen: least damping >= {} at {:?} Hz",
        opts.law.name(),
        opts.evaluations,
        opts.seeds,
        opts.duration_s,
        cfg.control.rate_hz,
        opts.jobs,
        opts.min_damping,
        opts.rates_hz
    );
    let out = run_tune(&cfg, &opts)?;
    println!(
        "best objective {:.4} (reference set = 1 with the default weights); {} evaluated, {} replayed; {:.1} simulated s per wall s on {} thread(s)",
        out.best_objective, out.evaluated, out.replayed, out.sim_s_per_wall_s, out.jobs
    );
    println!(
        "wrote {}, {}, convergence.png, tune.json and {LOG_FILE} in {}",
        out.best_toml.display(),
        out.report.display(),
        opts.out_dir.display()
    );
    Ok(())
}
