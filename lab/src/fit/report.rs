//! The fit's outputs: `plant.toml` (the fitted keys, each with its intervals), `twin.toml`
//! (the whole configuration with them, loaded back before it is written), `report.md`
//! (the targets against the twin, the held-out improvements, the parameters, what the
//! targets cannot separate), `fit.json`, `residuals.png` and `slices.png`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use dualv_config::Config;
use serde_json::json;

use super::model::{Prediction, Problem};
use super::targets::{Role, Target};
use super::{FitOptions, FitOutcome};
use crate::plots::{self, SweepSeries};

/// The inertias `masses.scale` scales.
const MASS_KEYS: [&str; 5] = [
    "plate_mass_kg",
    "plate_inertia_kgm2",
    "crank_inertia_kgm2",
    "coupler_mass_kg",
    "coupler_inertia_kgm2",
];

/// Keys stored as whole numbers.
const INTEGER_KEYS: [&str; 6] = [
    "actuation_delay_periods",
    "torque_ripple_periods_per_rev",
    "measurement_delay_periods",
    "encoder_signal_periods_per_rev",
    "friction_position_periods_per_rev",
    "substeps",
];

/// What the report needs besides the outcome.
pub struct ReportContext<'a> {
    pub problem: &'a Problem<'a>,
    pub opts: &'a FitOptions,
    pub outcome: &'a FitOutcome,
    /// The configuration file's text the twin is written from, and its name.
    pub config_text: &'a str,
    pub config_origin: &'a str,
}

/// The twin's file name; [`TWIN_REJECTED_FILE`] when it does not load back.
pub const TWIN_FILE: &str = "twin.toml";
pub const TWIN_REJECTED_FILE: &str = "twin-rejected.toml";

/// The files written.
#[derive(Debug, Clone)]
pub struct Written {
    pub twin: PathBuf,
    /// Why the twin does not load as a configuration (then it is `twin-rejected.toml`).
    pub twin_refused: Option<String>,
    pub report: PathBuf,
}

fn toml_number(key: &str, v: f64) -> String {
    if INTEGER_KEYS.contains(&key) {
        format!("{}", v.round() as i64)
    } else {
        let s = format!("{v}");
        if s.contains('.') || s.contains('e') || s.contains("inf") || s.contains("NaN") {
            s
        } else {
            format!("{s}.0")
        }
    }
}

/// (section, key, value) of every configuration key the fit sets: the fixed ones, then
/// the fitted ones (`masses.scale` written out as the five inertias it scales).
fn entries(ctx: &ReportContext<'_>) -> Vec<(String, String, f64)> {
    let o = &ctx.problem.original.plant;
    let mut out = Vec::new();
    let mut push = |key: &str, v: f64| {
        if key == "masses.scale" {
            let bases = [
                o.plate_mass_kg,
                o.plate_inertia_kgm2,
                o.crank_inertia_kgm2,
                o.coupler_mass_kg,
                o.coupler_inertia_kgm2,
            ];
            for (k, base) in MASS_KEYS.into_iter().zip(bases) {
                out.push(("plant".to_owned(), k.to_owned(), base * v));
            }
        } else if let Some((section, k)) = key.split_once('.') {
            out.push((section.to_owned(), k.to_owned(), v));
        }
    };
    for (k, v) in &ctx.problem.targets.fixed {
        push(k, *v);
    }
    for (s, v) in ctx.problem.space.iter().zip(&ctx.outcome.best_values) {
        push(&s.key, *v);
    }
    out
}

/// `text` with `key = value` in `[section]`: the existing line's value replaced (its
/// comment kept), or a new line after the header.
pub fn set_in_section(text: &str, section: &str, key: &str, value: &str) -> Result<String, String> {
    let lines: Vec<&str> = text.lines().collect();
    let header = format!("[{section}]");
    let start = lines
        .iter()
        .position(|l| l.split('#').next().unwrap_or("").trim() == header)
        .ok_or_else(|| format!("the configuration has no {header} section"))?;
    let end = lines[start + 1..]
        .iter()
        .position(|l| l.trim_start().starts_with('['))
        .map_or(lines.len(), |i| start + 1 + i);
    let mut out: Vec<String> = lines.iter().map(|l| (*l).to_owned()).collect();
    let found = (start + 1..end).find(|&i| {
        let t = lines[i].trim_start();
        t.strip_prefix(key)
            .is_some_and(|rest| rest.trim_start().starts_with('='))
    });
    match found {
        Some(i) => {
            let comment = lines[i].find('#').map(|c| &lines[i][c..]).unwrap_or("");
            let mut line = format!("{key} = {value}");
            if !comment.is_empty() {
                line = format!("{line:<30} {comment}");
            }
            out[i] = line;
        }
        None => out.insert(
            start + 1,
            format!("{key} = {value}  # set by dualvd fit-plant"),
        ),
    }
    let mut s = out.join("\n");
    s.push('\n');
    Ok(s)
}

/// The twin's configuration text, and why it does not load back if it does not (e.g. a
/// gain set of the file unstable on the fitted, heavier plant).
fn twin_text(ctx: &ReportContext<'_>) -> Result<(String, Option<String>), String> {
    let mut text = format!(
        "# A plant FITTED by `dualvd fit-plant` to {} ({}): a simulation calibrated to\n# measurements, not the robot. See report.md beside this file for its residuals.\n{}",
        ctx.problem.targets.origin, ctx.problem.targets.description, ctx.config_text
    );
    for (section, key, v) in entries(ctx) {
        text = set_in_section(&text, &section, &key, &toml_number(&key, v))?;
    }
    text.push_str(&converted_sets(ctx));
    let refused = Config::from_str(&text, TWIN_FILE)
        .err()
        .map(|e| e.to_string());
    Ok((text, refused))
}

/// With a non-SI convention, the measured gain sets as the fit simulated them, as
/// `[gains.fit-convention-NAME]` sections (the raw sets would not reproduce report.md).
fn converted_sets(ctx: &ReportContext<'_>) -> String {
    let p = ctx.problem;
    if p.convention == super::space::Convention::SI {
        return String::new();
    }
    let mut names: Vec<&str> = p.targets.targets.iter().map(|t| t.gains.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    let mut s = String::new();
    for name in names {
        let Some(g) = p.base.gains.get(name) else {
            continue;
        };
        let c = p.convention.apply(g, p.base.limits.torque_nm);
        let _ = writeln!(
            s,
            "\n# `{name}` as the fit read it ({}): simulate with --gains {}{name}.\n[gains.{}{name}]\nalpha1 = {}\nks = {}\nalpha2 = {}\nbeta = {}\nadapt_gain = [{}, {}]\nadapt_gain_torque = [{}, {}]\ntheta_hat_initial = [{}, {}]\ntheta_hat_min = [{}, {}]\ntheta_hat_max = [{}, {}]\nproject_theta_hat = {}\nadapt_joint_losses = {}\nadapt_gain_losses = [{}]\nadapt_gain_losses_torque = [{}]\npd_kp = {}\npd_kd = {}\nct_natural_frequency_hz = {}\nct_damping = {}",
            p.convention.describe(),
            super::model::FIT_GAINS_PREFIX,
            super::model::FIT_GAINS_PREFIX,
            toml_number("", c.alpha1),
            toml_number("", c.ks),
            toml_number("", c.alpha2),
            toml_number("", c.beta),
            toml_number("", c.adapt_gain[0]),
            toml_number("", c.adapt_gain[1]),
            toml_number("", c.adapt_gain_torque[0]),
            toml_number("", c.adapt_gain_torque[1]),
            toml_number("", c.theta_hat_initial[0]),
            toml_number("", c.theta_hat_initial[1]),
            toml_number("", c.theta_hat_min[0]),
            toml_number("", c.theta_hat_min[1]),
            toml_number("", c.theta_hat_max[0]),
            toml_number("", c.theta_hat_max[1]),
            c.project_theta_hat,
            c.adapt_joint_losses,
            c.adapt_gain_losses.map(|v| toml_number("", v)).join(", "),
            c.adapt_gain_losses_torque
                .map(|v| toml_number("", v))
                .join(", "),
            toml_number("", c.pd_kp),
            toml_number("", c.pd_kd),
            toml_number("", c.ct_natural_frequency_hz),
            toml_number("", c.ct_damping),
        );
    }
    s
}

fn plant_toml(ctx: &ReportContext<'_>) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Fitted by dualvd fit-plant to {} ({}), {}.\n# Set these keys in your copy of the configuration ({} was used); twin.toml has them set.\n# Intervals: conditional (objective within +1 along the key, the others at the fit) and marginal (linearised).",
        ctx.problem.targets.origin,
        ctx.problem.targets.description,
        ctx.opts.convention.describe(),
        ctx.config_origin
    );
    let results = &ctx.outcome.analysis.params;
    let all = entries(ctx);
    let scaled = ctx.problem.space.iter().any(|p| p.key == "masses.scale");
    let mut sections: Vec<&str> = Vec::new();
    for (sec, _, _) in &all {
        if !sections.contains(&sec.as_str()) {
            sections.push(sec);
        }
    }
    for sec in sections {
        let _ = writeln!(s, "\n[{sec}]");
        for (_, key, v) in all.iter().filter(|(x, _, _)| x == sec) {
            let full = format!("{sec}.{key}");
            let note = match results.iter().find(|r| r.key == full) {
                Some(r) => format!(
                    "conditional [{}, {}], marginal [{}, {}]{}{}",
                    sig(r.slice_interval.0),
                    sig(r.slice_interval.1),
                    sig(r.marginal_interval.0),
                    sig(r.marginal_interval.1),
                    if r.determined {
                        ""
                    } else {
                        "; NOT determined by the targets"
                    },
                    if r.at_bound {
                        "; at a bound of its range"
                    } else {
                        ""
                    }
                ),
                None if scaled && MASS_KEYS.contains(&key.as_str()) => {
                    "the configuration's × masses.scale".to_owned()
                }
                None => "fixed".to_owned(),
            };
            let _ = writeln!(s, "{key} = {}  # {note}", toml_number(key, *v));
        }
    }
    if let Some(r) = results.iter().find(|r| r.key == "masses.scale") {
        let _ = writeln!(
            s,
            "# masses.scale = {} (the five inertias above); conditional [{}, {}]{}",
            sig(r.value),
            sig(r.slice_interval.0),
            sig(r.slice_interval.1),
            if r.determined {
                ""
            } else {
                "; NOT determined by the targets"
            }
        );
    }
    s
}

/// Four significant digits.
fn sig(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let digits = (3 - v.abs().log10().floor() as i32).max(0) as usize;
    format!("{v:.digits$}")
}

fn pred_text(p: Option<&Prediction>) -> String {
    p.map_or_else(
        || "—".to_owned(),
        |p| format!("{} ± {}", sig(p.mean), sig(p.sd)),
    )
}

fn target_rows(ctx: &ReportContext<'_>) -> String {
    let mut s = String::from(
        "| # | target | role | law | scenario | criterion | measured | twin (mean ± sd over seeds) | twin / measured | residual | met |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (i, (t, p)) in ctx
        .problem
        .targets
        .targets
        .iter()
        .zip(&ctx.outcome.best_eval.predictions)
        .enumerate()
    {
        let ratio = p.map_or(f64::NAN, |p| p.mean / t.goal.reference());
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            i + 1,
            t.name,
            t.role.name(),
            t.law.name(),
            t.scenario.name(),
            metric_label(t),
            t.goal.describe(),
            pred_text(p.as_ref()),
            if ratio.is_finite() {
                format!("{ratio:.2}")
            } else {
                "—".into()
            },
            p.map_or("—".into(), |p| format!("{:+.2}", p.residual)),
            p.map_or("—", |p| if t.goal.met(p.mean) { "yes" } else { "**no**" }),
        );
    }
    s
}

fn metric_label(t: &Target) -> String {
    match t.summed_at_hz {
        Some(r) => format!("{} (summed at {r} Hz)", t.metric.name()),
        None => t.metric.name().to_owned(),
    }
}

/// For every (scenario, criterion, gains) with an equality target under RISE and under
/// another law: the measured and the predicted change of that law against RISE.
fn improvements(ctx: &ReportContext<'_>) -> Vec<(String, f64, f64)> {
    let targets = &ctx.problem.targets.targets;
    let preds = &ctx.outcome.best_eval.predictions;
    let mut out = Vec::new();
    for (i, t) in targets.iter().enumerate() {
        if t.law != dualv_controller::LawKind::Rise {
            continue;
        }
        for (j, u) in targets.iter().enumerate() {
            if u.law == t.law
                || u.scenario != t.scenario
                || u.metric != t.metric
                || u.gains != t.gains
            {
                continue;
            }
            let (
                super::targets::Goal::Equal { value: a, .. },
                super::targets::Goal::Equal { value: b, .. },
            ) = (t.goal, u.goal)
            else {
                continue;
            };
            if let (Some(pa), Some(pb)) = (preds[i], preds[j]) {
                out.push((
                    format!(
                        "{} {} {} vs rise",
                        t.scenario.name(),
                        t.metric.name(),
                        u.law.name()
                    ),
                    100.0 * (b - a) / a,
                    100.0 * (pb.mean - pa.mean) / pa.mean,
                ));
            }
        }
    }
    out
}

fn param_rows(ctx: &ReportContext<'_>) -> String {
    let mut s = String::from(
        "| key | fitted | conditional interval | marginal interval | σ (share of range) | range | determined? | source of the range |\n|---|---|---|---|---|---|---|---|\n",
    );
    for (r, spec) in ctx.outcome.analysis.params.iter().zip(ctx.problem.space) {
        let _ = writeln!(
            s,
            "| {} | {}{} | [{}, {}] | [{}, {}] | {:.2} | [{}, {}] {:?} | {} | {} |",
            r.key,
            sig(r.value),
            if r.at_bound { " (at a bound)" } else { "" },
            sig(r.slice_interval.0),
            sig(r.slice_interval.1),
            sig(r.marginal_interval.0),
            sig(r.marginal_interval.1),
            r.sigma_unit,
            sig(r.lo),
            sig(r.hi),
            r.scale,
            if r.determined { "yes" } else { "**no**" },
            spec.source
        );
    }
    s
}

/// The slice point with the lowest objective, if it is below the fit's (by more than
/// rounding): the search stopped before the optimum.
pub fn better_on_a_slice(o: &FitOutcome) -> Option<(String, f64, f64)> {
    o.analysis
        .params
        .iter()
        .flat_map(|r| {
            r.slice
                .iter()
                .map(move |&(_, v, obj)| (r.key.clone(), v, obj))
        })
        .filter(|(_, _, obj)| *obj < o.best_eval.objective * (1.0 - 1e-6))
        .min_by(|a, b| a.2.total_cmp(&b.2))
}

fn report_md(ctx: &ReportContext<'_>) -> String {
    let o = ctx.outcome;
    let p = ctx.problem;
    let fit_best = &o.search.entries[o.search.best.unwrap_or(0)];
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# dualvd fit-plant: a SIMULATED twin fitted to measurements\n"
    );
    let _ = writeln!(
        s,
        "Targets: {} ({}). Gains read as: {}. Configuration: {}. {} seed(s) per cell, {} s per run, {} CMA-ES evaluations (best objective {:.3}, Σ r² over the fitted targets, r = 1 at a tolerance's edge), analysis {} more; {:.0} s wall.\n",
        p.targets.origin,
        p.targets.description,
        ctx.opts.convention.describe(),
        ctx.config_origin,
        p.seeds,
        p.duration_s,
        o.search.entries.len(),
        fit_best.objective,
        o.analysis.evaluations,
        o.wall_s
    );
    let fitted = p
        .targets
        .targets
        .iter()
        .zip(&o.best_eval.predictions)
        .filter(|(t, _)| t.role == Role::Fit);
    let (n_fit, met_fit) = fitted.fold((0, 0), |(n, m), (t, pr)| {
        (
            n + 1,
            m + usize::from(pr.is_some_and(|pr| t.goal.met(pr.mean))),
        )
    });
    let _ = writeln!(
        s,
        "**{met_fit} of {n_fit} fitted targets met.** Held-out targets were never in the objective: they are the validation.\n"
    );
    if p.convention != super::space::Convention::SI {
        let _ = writeln!(
            s,
            "The measured gains were simulated as read in this convention: twin.toml holds them as `[gains.{}NAME]`; run the twin with `--gains {}NAME` to reproduce these numbers (the plain sets are the SI reading).\n",
            super::model::FIT_GAINS_PREFIX,
            super::model::FIT_GAINS_PREFIX
        );
    }
    let _ = writeln!(s, "## Targets\n\n{}", target_rows(ctx));
    let imp = improvements(ctx);
    if !imp.is_empty() {
        let _ = writeln!(
            s,
            "## Improvements against RISE (measured vs the twin)\n\n| change | measured | twin | same sign |\n|---|---|---|---|"
        );
        for (name, m, t) in &imp {
            let _ = writeln!(
                s,
                "| {name} | {m:+.1} % | {t:+.1} % | {} |",
                if m.signum() == t.signum() {
                    "yes"
                } else {
                    "**no**"
                }
            );
        }
        s.push('\n');
    }
    let _ = writeln!(s, "## Parameters\n\n{}", param_rows(ctx));
    if let Some((key, value, obj)) = better_on_a_slice(o) {
        let _ = writeln!(
            s,
            "**The search had not converged:** the slice of {key} reaches objective {obj:.3} at {} (the fit: {:.3}). Rerun with more --evaluations; the intervals above are around a point that is not the optimum.\n",
            sig(value),
            o.best_eval.objective
        );
    }
    let id = &o.analysis.identifiability;
    let _ = writeln!(
        s,
        "## What the targets can and cannot separate\n\n{} fitted target(s), {} parameter(s): {} informative direction(s) of SᵀS (S = ∂r/∂u at the fit).",
        id.targets, id.parameters, id.informative_directions
    );
    for (lambda, members) in &id.weak_directions {
        let names: Vec<String> = members
            .iter()
            .map(|(k, w)| format!("{k} ({w:+.2})"))
            .collect();
        let _ = writeln!(
            s,
            "- not seen (eigenvalue {lambda:.2e}): {}",
            names.join(", ")
        );
    }
    for (a, b, r) in &id.correlated_pairs {
        let _ = writeln!(s, "- not separated: {a} and {b} (correlation {r:+.2})");
    }
    let _ = writeln!(
        s,
        "\n![residuals](residuals.png)\n\n![slices](slices.png)\n"
    );
    s
}

fn fit_json(ctx: &ReportContext<'_>) -> serde_json::Value {
    let targets: Vec<serde_json::Value> = ctx
        .problem
        .targets
        .targets
        .iter()
        .zip(&ctx.outcome.best_eval.predictions)
        .map(|(t, p)| {
            json!({
                "name": t.name, "role": t.role.name(), "law": t.law.name(),
                "scenario": t.scenario.name(), "gains": t.gains, "metric": t.metric.name(),
                "goal": t.goal, "summed_at_hz": t.summed_at_hz, "source": t.source,
                "prediction": p, "met": p.map(|p| t.goal.met(p.mean)),
            })
        })
        .collect();
    let o = ctx.outcome;
    json!({
        "simulated": true,
        "targets_origin": ctx.problem.targets.origin,
        "convention": ctx.opts.convention,
        "seeds": ctx.problem.seeds,
        "duration_s": ctx.problem.duration_s,
        "evaluations": o.search.entries.len(),
        "best_index": o.search.best,
        "objective": o.best_eval.objective,
        "converged_along_every_slice": better_on_a_slice(o).is_none(),
        "fixed": ctx.problem.targets.fixed,
        "targets": targets,
        "parameters": o.analysis.params,
        "identifiability": o.analysis.identifiability,
        "improvements": improvements(ctx).iter().map(|(n, m, t)| json!({"change": n, "measured_pct": m, "twin_pct": t})).collect::<Vec<_>>(),
        "wall_s": o.wall_s,
        "search_simulated_s": o.search.simulated_s,
        "analysis_simulated_s": o.analysis.simulated_s,
    })
}

fn figures(ctx: &ReportContext<'_>, dir: &Path) -> Result<(), String> {
    let mut groups: Vec<(String, Vec<(String, f64)>)> = Vec::new();
    for (i, (t, p)) in ctx
        .problem
        .targets
        .targets
        .iter()
        .zip(&ctx.outcome.best_eval.predictions)
        .enumerate()
    {
        let Some(p) = p else { continue };
        // Numbered as report.md's table: sixteen names side by side do not fit an axis.
        let label = format!("{}", i + 1);
        groups.push((
            label,
            vec![(t.role.name().to_owned(), p.mean / t.goal.reference())],
        ));
    }
    plots::bar_chart(
        dir,
        "residuals.png",
        "twin / measured per target, numbered as in report.md (SIMULATED twin)",
        "twin / measured",
        &groups,
    )?;
    let series: Vec<SweepSeries> = ctx
        .outcome
        .analysis
        .params
        .iter()
        .map(|r| SweepSeries {
            label: r.key.trim_start_matches("plant.").to_owned(),
            points: r
                .slice
                .iter()
                .map(|&(u, _, obj)| (u, obj.clamp(1e-6, 1e3).log10(), 0.0))
                .collect(),
        })
        .collect();
    plots::noise_sweep(
        dir,
        "slices.png",
        "objective along each parameter, the others at the fit",
        "position in the parameter's range (0 = lower bound, 1 = upper)",
        &[("log10 objective".to_owned(), series)],
    )?;
    Ok(())
}

/// Write every output into `opts.out_dir`.
pub fn write_all(ctx: &ReportContext<'_>) -> Result<Written, String> {
    let dir = &ctx.opts.out_dir;
    let write = |name: &str, text: &str| -> Result<PathBuf, String> {
        let path = dir.join(name);
        dualv_runtime::fsutil::write_atomic(&path, text.as_bytes())
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
        Ok(path)
    };
    let (text, twin_refused) = twin_text(ctx)?;
    let twin = match &twin_refused {
        None => write(TWIN_FILE, &text)?,
        Some(why) => write(
            TWIN_REJECTED_FILE,
            &format!(
                "# NOT LOADABLE as written: {}\n{text}",
                why.replace('\n', "\n# ")
            ),
        )?,
    };
    write("plant.toml", &plant_toml(ctx))?;
    let json = serde_json::to_string_pretty(&fit_json(ctx)).map_err(|e| e.to_string())?;
    write("fit.json", &json)?;
    figures(ctx, dir)?;
    let mut md = report_md(ctx);
    if let Some(why) = &twin_refused {
        md.push_str(&format!(
            "## The twin does not load as a configuration\n\nWritten as `{TWIN_REJECTED_FILE}`, not `{TWIN_FILE}`: {why}\n\nEdit it (e.g. drop or retune the gain set named) before using it.\n"
        ));
    }
    let report = write("report.md", &md)?;
    Ok(Written {
        twin,
        twin_refused,
        report,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_is_replaced_in_its_section_only_and_a_missing_one_is_added() {
        let text = "[a]\nx = 1.0 # keep\n[plant]\nx = 2.0   # the comment\ny = 3\n[b]\nx = 4\n";
        let out = set_in_section(text, "plant", "x", "9.5").expect("valid");
        assert!(out.contains("[a]\nx = 1.0 # keep\n"), "{out}");
        assert!(out.contains("x = 9.5"), "{out}");
        assert!(out.contains("# the comment"), "{out}");
        assert!(out.contains("[b]\nx = 4\n"), "{out}");
        let out = set_in_section(&out, "plant", "z", "1").expect("valid");
        assert!(out.contains("[plant]\nz = 1"), "{out}");
        // `xy` is not `x`.
        let out = set_in_section("[plant]\nxy = 1\n", "plant", "x", "2").expect("valid");
        assert!(out.contains("xy = 1") && out.contains("x = 2"), "{out}");
        assert!(set_in_section(text, "nope", "x", "1").is_err());
    }

    #[test]
    fn numbers_are_written_as_toml_floats_or_whole_numbers() {
        assert_eq!(toml_number("coulomb_friction_nm", 1.0), "1.0");
        assert_eq!(toml_number("coulomb_friction_nm", 0.25), "0.25");
        assert_eq!(toml_number("actuation_delay_periods", 2.0), "2");
        assert_eq!(toml_number("joint_stiffness_nm_per_rad", 1e5), "100000.0");
    }
}
