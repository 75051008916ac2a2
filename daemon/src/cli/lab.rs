//! The offline lab's commands (cargo feature `lab`): `simulate`, `compare`, `identify`,
//! `export` and `report`; `tune` goes straight to `dualv_lab::tune::run_cli`.

use std::path::PathBuf;

use dualv_config::Config;
use dualv_lab::SimulationOptions;

use super::{CompareArgs, ExportArgs, IdentifyArgs, ReportArgs, SimulateArgs, load_config};

pub fn simulate(a: SimulateArgs) -> Result<(), String> {
    let SimulateArgs {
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
    } = a;
    let seeds = dualv_lab::simulate::check_seeds(seeds)?;
    let (cfg, duration_s) = config_and_duration(config.as_ref(), duration)?;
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
    print_simulation(&all, seeds, &out, mcap);
    Ok(())
}

/// What `simulate` prints when done: seed 0's criteria and Θ̂, the spread over the seeds,
/// the files written.
fn print_simulation(all: &dualv_lab::SeedsResult, seeds: u32, out: &std::path::Path, mcap: bool) {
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
}

/// The most parallel runs `compare` starts.
const MAX_JOBS: usize = 256;

/// The configuration (`--config`, else the embedded one; its trajectory must build) and
/// the duration to run: `--duration` checked against the control rate, else the trajectory's.
fn config_and_duration(
    config: Option<&PathBuf>,
    duration: Option<f64>,
) -> Result<(Config, f64), String> {
    let cfg = load_config(config)?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let duration_s = match duration {
        Some(d) => dualv_runtime::setup::check_duration_s(d, cfg.control.rate_hz)?,
        None => trajectory.duration_s(),
    };
    Ok((cfg, duration_s))
}

pub fn compare(a: CompareArgs) -> Result<(), String> {
    let CompareArgs {
        duration,
        config,
        jobs,
        keep_telemetry,
        seeds,
        no_noise_sweep,
        out,
    } = a;
    let seeds = dualv_lab::simulate::check_seeds(seeds)?;
    let (cfg, duration_s) = config_and_duration(config.as_ref(), duration)?;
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
        keep_telemetry,
        seeds,
        noise_sweep: !no_noise_sweep,
    };
    let report = dualv_lab::compare::run_compare(&cfg, &opts)?;
    println!(
        "wrote {} (SIMULATION: simulated plant, no hardware)",
        report.display()
    );
    Ok(())
}

pub fn export(a: ExportArgs) -> Result<(), String> {
    let to = if a.csv {
        dualv_lab::export::ExportTo::Csv
    } else {
        dualv_lab::export::ExportTo::Mcap
    };
    dualv_lab::export::export(&a.file, to, a.out.as_deref())
        .map(|p| println!("wrote {}", p.display()))
}

pub fn report(a: ReportArgs) -> Result<(), String> {
    dualv_lab::report::run_report(&a.folders, &a.out).map(|p| println!("wrote {}", p.display()))
}

pub fn identify(a: IdentifyArgs) -> Result<(), String> {
    let IdentifyArgs {
        runs,
        config,
        cutoff_hz,
        delay_periods: delay,
        coulomb_smoothing: smoothing,
        cogging_periods: cogging,
        out,
    } = a;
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
