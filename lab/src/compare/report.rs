//! `report.md` of the comparison: the paper's tables beside the simulation, every law, the
//! estimates against the truth, the noise sweep, and a paragraph computed from the numbers.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use dualv_config::Config;
use dualv_controller::LawKind;

use super::super::simulate::SeedSummary;
use super::super::stats::Spread;
use super::super::table;
use super::model::{
    Check, CompareOptions, Group, Key, PAPER, SweepPoint, Timing, get, improvement_pct, mean_of,
    pretty_law,
};
use dualv_runtime::setup::Scenario;

/// `mean ± sd` of a criterion (the sd only with more than one seed).
fn pm(s: &Spread, seeds: usize, f: impl Fn(f64) -> String) -> String {
    if seeds > 1 {
        format!("{} ± {}", f(s.mean), f(s.sd))
    } else {
        f(s.mean)
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) fn report_markdown(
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
    write_intro(&mut r, cfg, opts, timing);
    for gains in gain_sets {
        write_paper_tables(&mut r, ok, gains, seeds);
    }
    let _ = writeln!(
        r,
        "The paper's E (8.76e4 N·m over 40 s) only fits its ±5 N·m plots if summed at about 1 kHz; the simulation sums at the control rate, so compare E in %, not in absolute value.\n"
    );
    for gains in gain_sets {
        write_all_laws_table(&mut r, ok, gains, seeds);
    }
    write_estimates_section(&mut r, ok, gain_sets, seeds);
    write_expectations_section(&mut r, checks);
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
    write_failures_and_figures(&mut r, failures, figures);
    r
}

/// The title and the two paragraphs saying what was run: rate, configuration, seeds, noise.
fn write_intro(r: &mut String, cfg: &Config, opts: &CompareOptions, timing: &Timing) {
    let seeds = opts.seeds as usize;
    let _ = writeln!(r, "# dualv comparison report (SIMULATION)\n");
    let _ = writeln!(
        r,
        "Every number below comes from the {} (loopback drive), not from the robot. \
         Runs of {:.1} s at {} Hz; criteria (18)–(20) on every control sample, so E is summed at {} Hz. \
         Configuration: `{}`.\n",
        if crate::simulate::plant_label(cfg) == crate::simulate::PLANT_RIGID {
            "simulated rigid-body Dual-V plant"
        } else {
            "simulated Dual-V plant with effects of a real robot (`[plant]`: compliance, play, drive, sensing or extra friction)"
        },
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
}

/// Tables I–II for one gain set: the paper's RISE and RISE + adaptive beside the simulation's.
fn write_paper_tables(r: &mut String, ok: &BTreeMap<Key, Group>, gains: &str, seeds: usize) {
    let _ = writeln!(
        r,
        "## Tables I–II: RISE vs RISE + adaptive, `{gains}` gains ({seeds} seed(s))\n"
    );
    table::head(
        r,
        "| scenario | criterion | paper RISE | paper RISE+adaptive | paper impr. | sim RISE | sim law (11) | impr. | sim RISE-torque variant | impr. |",
    );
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

/// One gain set's table of every law in both scenarios (criteria, torques, convergence).
fn write_all_laws_table(r: &mut String, ok: &BTreeMap<Key, Group>, gains: &str, seeds: usize) {
    let _ = writeln!(
        r,
        "## All laws, `{gains}` gains (mean ± sd over {seeds} seed(s); [min, max] of RMS_exy)\n"
    );
    table::head(
        r,
        "| scenario | law | RMS_exy (mm) | RMS_exy [min, max] | RMS_eθ (deg) | E (N·m) | mean \\|τ\\| (N·m) | peak \\|τ\\| (N·m) | RMS_exy first / last 5 cycles (mm) | real-time factor |",
    );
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

/// The adaptive laws' parameter estimates (final, last-cycle mean, swing, drift) against the truth.
fn write_estimates_section(
    r: &mut String,
    ok: &BTreeMap<Key, Group>,
    gain_sets: &[String],
    seeds: usize,
) {
    let _ = writeln!(r, "## Parameter estimates against the plant's truth\n");
    let _ = writeln!(
        r,
        "The truth is the plate's lumped equivalent (plate + half of each coupler at the plate joints, spec §2). \
         Θ̂ swings within each trajectory cycle, so the final sample is one phase of that swing: beside it, the last complete cycle's \
         mean, its swing (max − min within that cycle) and its drift (last cycle's mean minus the one before: ≈ 0 once converged). \
         Means over {seeds} seed(s) (± sd of the last-cycle mean).\n"
    );
    table::head(
        r,
        "| gains | scenario | law | m̂ final (kg) | m̂ last-cycle mean (kg) | m̂ swing | m̂ drift / cycle | true m_tp (kg) | Î final (kg·m²) | Î last-cycle mean (kg·m²) | Î swing | Î drift / cycle | true I_tp (kg·m²) |",
    );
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
}

/// The table of the spec's expectations with what was measured and whether each holds.
fn write_expectations_section(r: &mut String, checks: &[Check]) {
    let _ = writeln!(r, "\n## The spec's expectations, measured\n");
    table::head(r, "| expectation | measured | result |");
    for c in checks {
        let _ = writeln!(
            r,
            "| {} | {} | {} |",
            c.what,
            c.measured,
            if c.pass { "holds" } else { "**does not hold**" }
        );
    }
}

/// The failed runs (if any) and the list of figures with their files.
fn write_failures_and_figures(r: &mut String, failures: &[String], figures: &[(String, PathBuf)]) {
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
    table::head(
        r,
        "| a (counts) | variance (count²) | RISE RMS_exy (mm) | law (11) | impr. | RISE-torque | impr. | RISE RMS_eθ (deg) | law (11) | impr. | RISE-torque | impr. |",
    );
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
    let with_effects = ok
        .values()
        .next()
        .and_then(|g| g.runs.first())
        .is_some_and(|r| r.metrics.plant == crate::simulate::PLANT_WITH_EFFECTS);
    if let (Some(rise), Some(a), true) = (
        exy("paper", Scenario::Nominal, LawKind::Rise),
        exy("paper", Scenario::Nominal, LawKind::RiseAdaptiveTorque),
        with_effects,
    ) {
        let _ = write!(
            t,
            "With the `paper` gains, RISE alone tracks to {:.4} mm on this plant with effects of a real robot (the real robot: \
             0.2515 mm), and the best feedforward changes RMS_exy by {:.1} %: what remains is mostly the limit cycles of play, \
             friction and the sensing, which no plate-inertia feedforward removes (docs/fit-plant.md). ",
            rise,
            improvement_pct(rise, a)
        );
    } else if let (Some(rise), Some(a)) = (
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
    // RMS_exy, then RMS_eθ, of RISE, law (11) and the RISE-torque variant, soft gains.
    let errors = |s: Scenario| -> Option<[f64; 6]> {
        Some([
            exy("soft", s, r)?,
            exy("soft", s, a11)?,
            exy("soft", s, at)?,
            eth("soft", s, r)?,
            eth("soft", s, a11)?,
            eth("soft", s, at)?,
        ])
    };
    if let (Some([xr, x11, xt, tr, t11, tt]), Some(m11), Some(mt), Some(truth1)) = (
        errors(n),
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
    if let (Some([xr, x11, xt, tr, t11, tt]), Some(mt), Some(truth2)) =
        (errors(p), m_hat("soft", p, at), truth("soft", p, at))
    {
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
