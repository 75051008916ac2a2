//! `tune`'s outputs: best.toml (a whole `[gains.NAME]` set), convergence.png, report.md
//! (the tuned set against the reference, `soft` and `paper` under every RISE law, both
//! scenarios, mean over the seeds, at the report duration) and tune.json. Every file is
//! written atomically.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use dualv_config::{Config, GainSet};
use dualv_controller::LawKind;
use serde::Serialize;

use super::objective::{ScenarioCriteria, energy_excess_pct};
use super::search::{self, Evaluation, LogEntry, SearchOutcome, parallel_map};
use super::space::SearchSpace;
use super::{TuneOptions, TuneOutcome, TuneSettings, screen_with, simulate_set};
use crate::compare::improvement_pct;
use dualv_runtime::fsutil::write_atomic;
use dualv_runtime::setup::Scenario;

/// The laws the report compares (all share the RISE loop of the screen).
pub const REPORT_LAWS: [LawKind; 3] = [
    LawKind::Rise,
    LawKind::RiseAdaptive,
    LawKind::RiseAdaptiveTorque,
];

/// The rates a set must be stable at to "win" (docs/tuning.md).
pub const WIN_RATES_HZ: [f64; 3] = [10_000.0, 1000.0, 500.0];

/// `v` to 3 significant digits (what best.toml states, and what the report measures).
pub fn round3(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(2 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// `g` with the searched keys rounded to 3 significant digits.
pub fn rounded(g: &GainSet, space: &SearchSpace) -> GainSet {
    let values: Vec<f64> = space.values_of(g).into_iter().map(round3).collect();
    space.apply(g, &values)
}

fn num(v: f64) -> String {
    // Debug prints a decimal point or an exponent: always a TOML float.
    format!("{v:?}")
}

fn list(values: &[f64]) -> String {
    let items: Vec<String> = values.iter().map(|v| num(*v)).collect();
    format!("[{}]", items.join(", "))
}

/// A whole `[gains.NAME]` table, every key a gain set has.
pub fn gain_set_toml(name: &str, g: &GainSet, comment: &str) -> String {
    let mut s = String::new();
    for line in comment.lines() {
        let _ = writeln!(s, "# {line}");
    }
    let _ = writeln!(s, "[gains.{name}]");
    for (k, v) in [
        ("alpha1", num(g.alpha1)),
        ("ks", num(g.ks)),
        ("alpha2", num(g.alpha2)),
        ("beta", num(g.beta)),
        ("adapt_gain", list(&g.adapt_gain)),
        ("adapt_gain_torque", list(&g.adapt_gain_torque)),
        ("theta_hat_initial", list(&g.theta_hat_initial)),
        ("theta_hat_min", list(&g.theta_hat_min)),
        ("theta_hat_max", list(&g.theta_hat_max)),
        ("project_theta_hat", g.project_theta_hat.to_string()),
        ("adapt_joint_losses", g.adapt_joint_losses.to_string()),
        ("adapt_gain_losses", list(&g.adapt_gain_losses)),
        (
            "adapt_gain_losses_torque",
            list(&g.adapt_gain_losses_torque),
        ),
        ("pd_kp", num(g.pd_kp)),
        ("pd_kd", num(g.pd_kd)),
        ("ct_natural_frequency_hz", num(g.ct_natural_frequency_hz)),
        ("ct_damping", num(g.ct_damping)),
    ] {
        let _ = writeln!(s, "{k} = {v}");
    }
    s
}

/// Everything the outputs are made of.
#[derive(Debug)]
pub struct ReportContext<'a> {
    pub cfg: &'a Config,
    pub opts: &'a TuneOptions,
    pub settings: &'a TuneSettings,
    pub space: &'a SearchSpace,
    pub reference: &'a Evaluation,
    pub outcome: &'a SearchOutcome,
    pub best: &'a LogEntry,
    pub tuned: &'a GainSet,
    pub search_wall_s: f64,
    pub search_simulated_s: f64,
    pub throughput: f64,
}

/// One (set, law, scenario) of the report, mean over the seeds.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub set: String,
    pub law: String,
    pub scenario: String,
    pub criteria: Result<ScenarioCriteria, String>,
}

/// One set's screen at each rate.
#[derive(Debug, Clone, Serialize)]
pub struct Damping {
    pub set: String,
    pub rates_hz: Vec<f64>,
    pub least_damping: Vec<f64>,
    pub stable: Vec<bool>,
}

/// One measured condition of "the tuned set wins".
#[derive(Debug, Clone, Serialize)]
pub struct WinCheck {
    pub what: String,
    pub measured: String,
    pub pass: bool,
}

#[derive(Debug, Serialize)]
struct TuneJson<'a> {
    simulated: &'static str,
    settings: &'a TuneSettings,
    name: &'a str,
    best_index: usize,
    best_objective: f64,
    best_params: &'a std::collections::BTreeMap<String, f64>,
    tuned_rounded: std::collections::BTreeMap<String, f64>,
    reference: &'a Evaluation,
    evaluations: usize,
    evaluated_now: usize,
    replayed: usize,
    feasible: usize,
    search_wall_s: f64,
    search_simulated_s: f64,
    sim_s_per_wall_s: f64,
    jobs: usize,
    report_duration_s: f64,
    report: &'a [Row],
    damping: &'a [Damping],
    wins: bool,
    win_checks: &'a [WinCheck],
}

/// The sets of the report: the tuned one, the reference, `soft`, `paper` (those present).
fn report_sets(ctx: &ReportContext) -> Vec<(String, GainSet)> {
    let mut sets = vec![(ctx.opts.name.clone(), ctx.tuned.clone())];
    for name in [ctx.settings.reference_set.as_str(), "soft", "paper"] {
        if sets.iter().any(|(n, _)| n == name) {
            continue;
        }
        if let Some(g) = ctx.cfg.gains.get(name) {
            sets.push((name.to_owned(), g.clone()));
        }
    }
    sets
}

/// Simulate every report set under every RISE law, both scenarios, every seed.
fn measure(ctx: &ReportContext, sets: &[(String, GainSet)]) -> Vec<Row> {
    let mut jobs = Vec::new();
    for (si, _) in sets.iter().enumerate() {
        for law in REPORT_LAWS {
            for scenario in Scenario::ALL {
                for &seed in &ctx.settings.seeds {
                    jobs.push((si, law, scenario, seed));
                }
            }
        }
    }
    let bar = ctx
        .opts
        .progress
        .then(|| crate::progress::bar(jobs.len() as u64, "tune: report runs"));
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results = parallel_map(&jobs, ctx.opts.jobs, |_, &(si, law, scenario, seed)| {
        let r = simulate_set(
            ctx.cfg,
            &sets[si].1,
            law,
            scenario,
            seed,
            ctx.opts.report_duration_s,
        );
        let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        if let Some(b) = &bar {
            b.set_position(n as u64);
        }
        r
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let per = ctx.settings.seeds.len();
    let mut rows = Vec::new();
    for (chunk, group) in results.chunks(per).zip(jobs.chunks(per)) {
        let (si, law, scenario, _) = group[0];
        let criteria = chunk
            .iter()
            .cloned()
            .collect::<Result<Vec<_>, String>>()
            .and_then(|runs| ScenarioCriteria::mean(&runs).ok_or_else(|| "no runs".to_owned()));
        rows.push(Row {
            set: sets[si].0.clone(),
            law: law.name().to_owned(),
            scenario: scenario.name().to_owned(),
            criteria,
        });
    }
    rows
}

fn find<'a>(rows: &'a [Row], set: &str, law: LawKind, s: Scenario) -> Option<&'a ScenarioCriteria> {
    rows.iter()
        .find(|r| r.set == set && r.law == law.name() && r.scenario == s.name())
        .and_then(|r| r.criteria.as_ref().ok())
}

fn dampings(ctx: &ReportContext, sets: &[(String, GainSet)], rates: &[f64]) -> Vec<Damping> {
    let inertias = ctx.cfg.stability_inertias().unwrap_or_default();
    sets.iter()
        .map(|(name, g)| {
            let s: Vec<(f64, bool)> = rates
                .iter()
                .map(|&r| {
                    screen_with(
                        ctx.cfg,
                        g,
                        r,
                        &inertias,
                        ctx.settings
                            .screen_delay_periods
                            .unwrap_or_else(|| ctx.cfg.analysis_delay_periods()),
                        ctx.settings.screen_current_loop_hz,
                    )
                })
                .collect();
            Damping {
                set: name.clone(),
                rates_hz: rates.to_vec(),
                least_damping: s.iter().map(|x| x.0).collect(),
                stable: s.iter().map(|x| x.1).collect(),
            }
        })
        .collect()
}

/// "The tuned set wins" (issue 11): under every RISE law, better than the reference set
/// on RMS_exy and RMS_eθ in both scenarios (means over the seeds), E within +2 %, and a
/// stable linear loop at 10 kHz, 1 kHz and 500 Hz.
pub fn win_checks(
    rows: &[Row],
    damping: &[Damping],
    tuned: &str,
    reference: &str,
) -> Vec<WinCheck> {
    let mut checks = Vec::new();
    for law in REPORT_LAWS {
        for s in Scenario::ALL {
            let (Some(t), Some(r)) = (find(rows, tuned, law, s), find(rows, reference, law, s))
            else {
                checks.push(WinCheck {
                    what: format!("{} / {}: both sets simulated", law.name(), s.name()),
                    measured: "a run failed".into(),
                    pass: false,
                });
                continue;
            };
            let exy = improvement_pct(r.rms_exy_mm, t.rms_exy_mm);
            let eth = improvement_pct(r.rms_etheta_deg, t.rms_etheta_deg);
            let e = energy_excess_pct(t.energy_nm, r.energy_nm);
            checks.push(WinCheck {
                what: format!(
                    "{} / {}: RMS_exy and RMS_eθ below {reference}'s, E at most +2 %",
                    law.name(),
                    s.name()
                ),
                measured: format!("{exy:+.1} % and {eth:+.1} % better, E {e:+.2} %"),
                pass: exy > 0.0 && eth > 0.0 && e <= 2.0,
            });
        }
    }
    if let Some(d) = damping.iter().find(|d| d.set == tuned) {
        for rate in WIN_RATES_HZ {
            let at = d.rates_hz.iter().position(|r| *r == rate);
            checks.push(WinCheck {
                what: format!("linear screen stable at {rate} Hz"),
                measured: at.map_or_else(
                    || "not screened".into(),
                    |i| format!("least damping {:.3}", d.least_damping[i]),
                ),
                pass: at.is_some_and(|i| d.stable[i]),
            });
        }
    }
    checks
}

fn convergence_png(dir: &Path, entries: &[LogEntry], title: &str) -> Result<PathBuf, String> {
    let feasible: Vec<(f64, f64)> = entries
        .iter()
        .filter(|e| e.evaluation.feasible())
        .map(|e| (e.index as f64, e.evaluation.objective))
        .collect();
    let best: Vec<(f64, f64)> = search::convergence(entries)
        .iter()
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .map(|(i, v)| (i as f64, *v))
        .collect();
    // Log y: the objective falls by decades (the kit's `convergence` sets the range).
    crate::plots::convergence(
        dir,
        "convergence.png",
        title,
        entries.len(),
        &feasible,
        &best,
    )
}

fn cell(c: Option<&ScenarioCriteria>, r: Option<&ScenarioCriteria>) -> String {
    match c {
        None => "| failed | | | | ".to_owned(),
        Some(c) => {
            let vs = r.map_or_else(String::new, |r| {
                format!(
                    " ({:+.0} % / {:+.0} % / E {:+.1} %)",
                    -improvement_pct(r.rms_exy_mm, c.rms_exy_mm),
                    -improvement_pct(r.rms_etheta_deg, c.rms_etheta_deg),
                    energy_excess_pct(c.energy_nm, r.energy_nm)
                )
            });
            format!(
                "| {:.4} | {:.5} | {:.1} | {:.2}{vs} ",
                c.rms_exy_mm, c.rms_etheta_deg, c.energy_nm, c.peak_abs_torque_nm
            )
        }
    }
}

/// report.md: what was searched, the sets, their criteria, the linear screen and the verdict.
fn markdown(
    ctx: &ReportContext,
    sets: &[(String, GainSet)],
    rows: &[Row],
    damping: &[Damping],
    checks: &[WinCheck],
) -> String {
    let mut s = String::new();
    let o = ctx.opts;
    let st = ctx.settings;
    let reference = &st.reference_set;
    write_search_summary(&mut s, ctx);
    write_sets_table(&mut s, ctx, sets);
    write_criteria_table(&mut s, ctx, sets, rows);
    write_damping_table(&mut s, damping);
    let wins = checks.iter().all(|c| c.pass);
    let _ = writeln!(
        s,
        "\n## Does `{}` win against `{reference}`? **{}**\n",
        o.name,
        if wins { "yes" } else { "no" }
    );
    for c in checks {
        let _ = writeln!(
            s,
            "- [{}] {}: {}",
            if c.pass { "x" } else { " " },
            c.what,
            c.measured
        );
    }
    let _ = writeln!(
        s,
        "\nThe search ran {:.1} s per evaluation run; the table above ran {:.1} s per run (docs/tuning.md: a short search horizon favours sets that settle fast).",
        st.duration_s, o.report_duration_s
    );
    s
}

/// The title, the search's settings and objective, and the best evaluation with the throughput.
fn write_search_summary(s: &mut String, ctx: &ReportContext) {
    let o = ctx.opts;
    let st = ctx.settings;
    let reference = &st.reference_set;
    let _ = writeln!(s, "# dualvd tune: law {}, set `{}`\n", st.law, o.name);
    let _ = writeln!(
        s,
        "Every number below comes from the {} (loopback drive), not from hardware.{}\n",
        if crate::simulate::plant_label(ctx.cfg) == crate::simulate::PLANT_RIGID {
            "SIMULATED rigid-body plant"
        } else {
            "SIMULATED plant with effects of a real robot"
        },
        if st.ensemble.is_empty() {
            String::new()
        } else {
            format!(
                " The search scored each candidate on its worst case over {} plants: {}.",
                st.ensemble.len(),
                st.ensemble.join(", ")
            )
        }
    );
    if st.max_step_p99_nm.is_some()
        || st.max_step_rms_nm.is_some()
        || st.screen_current_loop_hz > 0.0
        || st.screen_delay_periods.is_some()
    {
        let _ = writeln!(
            s,
            "Robustness constraints: per-period torque steps at steady tracking p99 ≤ {} N·m and RMS ≤ {} N·m; the linear screen with {} period(s) of delay and a current loop of {} Hz (0 = none).\n",
            st.max_step_p99_nm.map_or("∞".to_owned(), |v| v.to_string()),
            st.max_step_rms_nm.map_or("∞".to_owned(), |v| v.to_string()),
            st.screen_delay_periods.map_or_else(
                || ctx.cfg.analysis_delay_periods().to_string(),
                |d| d.to_string()
            ),
            st.screen_current_loop_hz
        );
    }
    let _ = writeln!(
        s,
        "Search: CMA-ES (seed {}, σ₀ = {} in the unit cube of the log-scaled bounds) from `{reference}`, {} evaluations ({} evaluated in this run, {} replayed from the log), each both scenarios × {} seeds (plant.seed {:?}) × {:.1} s at {} Hz. Objective: {:?} of the weighted ratios RMS_exy / `{reference}`'s (weight {}) and RMS_eθ / `{reference}`'s (weight {}), + {} per % of E above +{} %. Constraints: least damping ≥ {} at {:?} Hz, peak |τ| below {} N·m, no fault.\n",
        st.search_seed,
        st.sigma,
        ctx.outcome.entries.len(),
        ctx.outcome.evaluated,
        ctx.outcome.replayed,
        st.seeds.len(),
        st.seeds,
        st.duration_s,
        ctx.cfg.control.rate_hz,
        st.weights.combine,
        st.weights.exy,
        st.weights.etheta,
        st.weights.energy_penalty_per_pct,
        st.weights.energy_tolerance_pct,
        st.min_damping,
        st.rates_hz,
        ctx.cfg.limits.torque_nm
    );
    let feasible = ctx
        .outcome
        .entries
        .iter()
        .filter(|e| e.evaluation.feasible())
        .count();
    let _ = writeln!(
        s,
        "Best: evaluation {} with objective {:.4} ({} of {} evaluations feasible); {:.0} simulated s in {:.1} wall s on {} thread(s) = **{:.1} simulated s per wall s**.\n",
        ctx.best.index,
        ctx.best.evaluation.objective,
        feasible,
        ctx.outcome.entries.len(),
        ctx.search_simulated_s,
        ctx.search_wall_s,
        o.jobs,
        ctx.throughput
    );
}

/// The searched parameters of every set, one row per set.
fn write_sets_table(s: &mut String, ctx: &ReportContext, sets: &[(String, GainSet)]) {
    let _ = writeln!(s, "## The sets\n");
    let keys: Vec<String> = ctx.space.dims.iter().map(|d| d.param.key()).collect();
    let _ = writeln!(s, "| set | {} |", keys.join(" | "));
    let _ = writeln!(s, "|---|{}", "---|".repeat(keys.len()));
    for (name, g) in sets {
        let v: Vec<String> = ctx
            .space
            .values_of(g)
            .iter()
            .map(|v| format!("{v}"))
            .collect();
        let _ = writeln!(s, "| `{name}` | {} |", v.join(" | "));
    }
}

/// Every report law × set's criteria in both scenarios against the reference set, then
/// the runs that failed.
fn write_criteria_table(
    s: &mut String,
    ctx: &ReportContext,
    sets: &[(String, GainSet)],
    rows: &[Row],
) {
    let o = ctx.opts;
    let st = ctx.settings;
    let reference = &st.reference_set;
    let _ = writeln!(
        s,
        "\n## Criteria over {:.1} s, mean over {} seeds\n\nRMS_exy (mm), RMS_eθ (deg), E (N·m, summed at {} Hz), peak |τ| (N·m); in brackets the change against `{reference}` under the same law (RMS_exy / RMS_eθ / E, negative = smaller).\n",
        o.report_duration_s,
        st.seeds.len(),
        ctx.cfg.control.rate_hz
    );
    let _ = writeln!(
        s,
        "| law | set | nominal RMS_exy | RMS_eθ | E | peak |τ| | payload RMS_exy | RMS_eθ | E | peak |τ| |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for law in REPORT_LAWS {
        for (name, _) in sets {
            let _ = write!(s, "| {} | `{name}` ", law.name());
            for sc in Scenario::ALL {
                let r = (name != reference)
                    .then(|| find(rows, reference, law, sc))
                    .flatten();
                s.push_str(&cell(find(rows, name, law, sc), r));
            }
            s.push_str("|\n");
        }
    }
    for r in rows {
        if let Err(e) = &r.criteria {
            let _ = writeln!(s, "\n- `{}` / {} / {}: {e}", r.set, r.law, r.scenario);
        }
    }
}

/// The linear screen: each set's least damping ζ at every checked rate.
fn write_damping_table(s: &mut String, damping: &[Damping]) {
    let _ = writeln!(
        s,
        "\n## Linear screen (RISE loop, every RISE law), least damping ζ\n"
    );
    let rates = damping
        .first()
        .map(|d| d.rates_hz.clone())
        .unwrap_or_default();
    let heads: Vec<String> = rates.iter().map(|r| format!("{r} Hz")).collect();
    let _ = writeln!(s, "| set | {} |", heads.join(" | "));
    let _ = writeln!(s, "|---|{}", "---|".repeat(rates.len()));
    for d in damping {
        let v: Vec<String> = d
            .least_damping
            .iter()
            .zip(&d.stable)
            .map(|(z, st)| format!("{z:.3}{}", if *st { "" } else { " UNSTABLE" }))
            .collect();
        let _ = writeln!(s, "| `{}` | {} |", d.set, v.join(" | "));
    }
}

/// Write every output; the numbers for the command's summary.
pub fn write_all(ctx: &ReportContext) -> Result<TuneOutcome, String> {
    let dir = &ctx.opts.out_dir;
    let write = |file: &str, bytes: &[u8]| -> Result<PathBuf, String> {
        let p = dir.join(file);
        write_atomic(&p, bytes).map_err(|e| format!("cannot write {}: {e}", p.display()))?;
        Ok(p)
    };
    let comment = format!(
        "dualvd tune (SIMULATED plant): law {}, from `{}`, objective {:.4} (reference = 1),\nsearched keys rounded to 3 significant digits; see report.md",
        ctx.settings.law, ctx.settings.reference_set, ctx.best.evaluation.objective
    );
    let best_toml = write(
        "best.toml",
        gain_set_toml(&ctx.opts.name, ctx.tuned, &comment).as_bytes(),
    )?;
    convergence_png(
        dir,
        &ctx.outcome.entries,
        &format!(
            "dualvd tune {} (simulated): best objective",
            ctx.settings.law
        ),
    )?;
    let sets = report_sets(ctx);
    let rows = measure(ctx, &sets);
    let mut rates = ctx.settings.rates_hz.clone();
    for r in WIN_RATES_HZ {
        if !rates.contains(&r) {
            rates.push(r);
        }
    }
    let damping = dampings(ctx, &sets, &rates);
    let checks = win_checks(&rows, &damping, &ctx.opts.name, &ctx.settings.reference_set);
    let report = write(
        "report.md",
        markdown(ctx, &sets, &rows, &damping, &checks).as_bytes(),
    )?;
    let json = TuneJson {
        simulated: crate::simulate::simulated_note(ctx.cfg),
        settings: ctx.settings,
        name: &ctx.opts.name,
        best_index: ctx.best.index,
        best_objective: ctx.best.evaluation.objective,
        best_params: &ctx.best.params,
        tuned_rounded: ctx
            .space
            .dims
            .iter()
            .map(|d| (d.param.key(), d.param.get(ctx.tuned)))
            .collect(),
        reference: ctx.reference,
        evaluations: ctx.outcome.entries.len(),
        evaluated_now: ctx.outcome.evaluated,
        replayed: ctx.outcome.replayed,
        feasible: ctx
            .outcome
            .entries
            .iter()
            .filter(|e| e.evaluation.feasible())
            .count(),
        search_wall_s: ctx.search_wall_s,
        search_simulated_s: ctx.search_simulated_s,
        sim_s_per_wall_s: ctx.throughput,
        jobs: ctx.opts.jobs,
        report_duration_s: ctx.opts.report_duration_s,
        report: &rows,
        damping: &damping,
        wins: checks.iter().all(|c| c.pass),
        win_checks: &checks,
    };
    write(
        "tune.json",
        &serde_json::to_vec_pretty(&json).map_err(|e| e.to_string())?,
    )?;
    Ok(TuneOutcome {
        best_toml,
        report,
        best_objective: ctx.best.evaluation.objective,
        evaluated: ctx.outcome.evaluated,
        replayed: ctx.outcome.replayed,
        search_wall_s: ctx.search_wall_s,
        search_simulated_s: ctx.search_simulated_s,
        sim_s_per_wall_s: ctx.throughput,
        jobs: ctx.opts.jobs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_keeps_three_significant_digits() {
        assert_eq!(round3(123.456), 123.0);
        assert_eq!(round3(0.070_649), 0.0706);
        assert_eq!(round3(-4.5678), -4.57);
        assert_eq!(round3(0.0), 0.0);
    }

    #[test]
    fn the_snippet_parses_back_into_the_same_gain_set() {
        let cfg = Config::embedded_default();
        let mut g = cfg.gains["soft"].clone();
        g.ks = 5.0;
        g.adapt_gain_torque = [61.3, 1e-5];
        let snippet = gain_set_toml("tuned_2", &g, "a comment\nover two lines");
        let text = format!("{}\n{snippet}", dualv_config::EMBEDDED_TOML);
        let back = Config::from_str(&text, "with-snippet.toml").expect("parses and validates");
        assert_eq!(back.gains["tuned_2"], g);
        back.gain_set("tuned_2").expect("usable");
    }
}
