//! The files of `dualvd identify`: `identify.json`, `model.toml` (a `[model]` snippet),
//! `report.md` and `residual.png`. Every file is written atomically; an estimate that
//! is not identifiable is written as `null` with its reason, never as a number.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use dualv_config::Config;
use serde_json::{Value, json};

use super::{Estimate, Identification};
use dualv_runtime::fsutil::write_atomic;

fn number(v: Option<f64>) -> Value {
    v.filter(|x| x.is_finite()).map_or(Value::Null, Value::from)
}

/// `identify.json`.
pub fn to_json(cfg: &Config, r: &Identification) -> Value {
    let mut top = serde_json::Map::new();
    top.insert("tool".into(), json!("dualvd identify"));
    top.insert(
        "data".into(),
        json!(if r.runs.iter().all(|s| s.simulated) {
            "simulated runs (metrics.json says: simulated plant)"
        } else {
            "logged runs (not all say they are simulated)"
        }),
    );
    // The headline parameters flat, as `<name>`, `<name>_std_error`, `<name>_reason`.
    for (key, name) in [
        ("m_tp_kg", "m_tp_kg"),
        ("i_tp_kgm2", "i_tp_kgm2"),
        ("crank_inertia_kgm2", "crank_inertia_kgm2"),
    ] {
        if let Some(e) = r.estimate(name) {
            top.insert(key.into(), number(e.value));
            top.insert(format!("{key}_std_error"), number(e.std_error));
            top.insert(
                format!("{key}_reason"),
                e.reason.clone().map_or(Value::Null, Value::from),
            );
        }
    }
    top.insert(
        "crank_inertia_nominal_kgm2".into(),
        json!(cfg.model.crank_inertia_kgm2),
    );
    top.insert("condition_number".into(), number(Some(r.condition_number)));
    top.insert(
        "condition_number_scaling".into(),
        json!("sigma_max / sigma_min of the regressor after weighting each equation by 1 / its residual RMS and scaling every column to unit Euclidean norm"),
    );
    top.insert("singular_values_scaled".into(), json!(r.singular_values));
    top.insert(
        "residual_rms".into(),
        json!({"x_n": r.residual_rms[0], "y_n": r.residual_rms[1], "theta_nm": r.residual_rms[2]}),
    );
    top.insert(
        "fitted_rms".into(),
        json!({"x_n": r.measured_rms[0], "y_n": r.measured_rms[1], "theta_nm": r.measured_rms[2]}),
    );
    top.insert(
        "parameters".into(),
        Value::Array(r.estimates.iter().map(estimate_json).collect()),
    );
    let s = &r.settings;
    top.insert(
        "method".into(),
        json!({
            "model": "Jm^T tau - Gamma3 = m_tp [xdd, ydd, 0] + I_tp [0, 0, thdd] + I_a Jm^T qdd + sum_i Jm_i^T (Fc_i s(qd_i) + Fv_i qd_i + a_i sin(N q_i) + b_i cos(N q_i))",
            "filter": "2nd-order Butterworth low-pass, forward-backward (zero phase, -6 dB at the cut-off), on q and tau, then again on every regressor entry and the left side (parallel filtering); derivatives by central differences",
            "cutoff_hz": s.cutoff_hz,
            "trim_s_each_end": s.trim_s(),
            "row_rate_hz": r.row_rate_hz,
            "samples": r.samples,
            "torque_shift_s": s.torque_shift_s(),
            "actuation_delay_periods": s.delay_periods,
            "control_period_s": s.control_period_s,
            "saturation_nm": s.torque_limit_nm,
            "coulomb": if s.choices.coulomb_smoothing_rad_s > 0.0 { format!("tanh(qdot / {} rad/s)", s.choices.coulomb_smoothing_rad_s) } else { "sign(qdot)".to_string() },
            "cogging_periods_per_rev": s.choices.cogging_periods_per_rev,
            "coupler_delta_inertia_kgm2_known": s.choices.coupler_delta_inertia_kgm2,
            "weights": "each equation (x, y, theta) weighted by 1 / its first-pass residual RMS",
            "std_error": "sqrt of the diagonal of s^2 (A^T A)^-1 times the residuals' integrated autocorrelation time",
            "std_error_inflation": r.std_error_inflation,
            "not_identifiable_rules": [
                format!("a component > 0.1 in a singular direction with sigma / sigma_max < {:e} (column-scaled regressor), or a zero column", s.rank_tolerance),
                format!("m, I, I_a, Coulomb, viscous, cogging amplitude: standard error > {:.0} % of the value", 100.0 * s.max_relative_std_error),
                format!("the same: share of the fit (RMS, weighted rows) < {} x the residual RMS ('excitation')", s.min_excitation),
            ],
        }),
    );
    top.insert(
        "runs".into(),
        Value::Array(
            r.runs
                .iter()
                .map(|run| {
                    json!({
                        "path": run.dir.display().to_string(),
                        "rows_logged": run.rows_logged,
                        "sample_period_s": run.sample_period_s,
                        "duration_s": run.duration_s,
                        "stretches": run.stretches,
                        "samples_used": run.samples_used,
                        "saturated_samples": run.saturated_samples,
                        "faulted_samples": run.faulted_samples,
                        "simulated": run.simulated,
                        "truth_lumped": run.truth.map(|t| json!({"m_tp_kg": t.m_tp_kg, "i_tp_kgm2": t.i_tp_kgm2})),
                    })
                })
                .collect(),
        ),
    );
    Value::Object(top)
}

fn estimate_json(e: &Estimate) -> Value {
    json!({
        "name": e.name,
        "unit": e.unit,
        "value": number(e.value),
        "std_error": number(e.std_error),
        "identifiable": e.value.is_some(),
        "excitation": number(Some(e.excitation)),
        "reason": e.reason,
    })
}

/// `model.toml`: the `[model]` keys; unidentified values keep the configuration's.
pub fn to_toml(cfg: &Config, r: &Identification) -> String {
    let runs: Vec<String> = r.runs.iter().map(|s| s.dir.display().to_string()).collect();
    let mut t = String::new();
    let _ = writeln!(t, "# dualvd identify, from {}", runs.join(", "));
    let _ = writeln!(
        t,
        "# Least-squares estimates (docs/identification.md); condition number {:.1}.",
        r.condition_number
    );
    let _ = writeln!(t, "[model]");
    let line =
        |t: &mut String, key: &str, est: Option<&Estimate>, fallback: f64, what: &str| match est
            .and_then(|e| e.value.zip(e.std_error))
        {
            Some((v, se)) => {
                let _ = writeln!(t, "{key} = {v:.6}  # ± {se:.2e} (1 s.e.), identified");
            }
            None => {
                let why = est
                    .and_then(|e| e.reason.clone())
                    .unwrap_or_else(|| "not estimated".into());
                let _ = writeln!(t, "{key} = {fallback}  # {what}; NOT identified: {why}");
            }
        };
    line(
        &mut t,
        "crank_inertia_kgm2",
        r.estimate("crank_inertia_kgm2"),
        cfg.model.crank_inertia_kgm2,
        "configuration's value kept",
    );
    let _ = writeln!(
        t,
        "coupler_mass_kg = {}  # not identified (known: Gamma_3 uses it)",
        cfg.model.coupler_mass_kg
    );
    let _ = writeln!(
        t,
        "coupler_inertia_kgm2 = {}  # not identified (known)",
        cfg.model.coupler_inertia_kgm2
    );
    line(
        &mut t,
        "plate_mass_kg",
        r.estimate("m_tp_kg"),
        cfg.model.plate_mass_kg,
        "configuration's value kept",
    );
    line(
        &mut t,
        "plate_inertia_kgm2",
        r.estimate("i_tp_kgm2"),
        cfg.model.plate_inertia_kgm2,
        "configuration's value kept",
    );
    let (m, i) = (
        r.estimate("m_tp_kg").and_then(|e| e.value),
        r.estimate("i_tp_kgm2").and_then(|e| e.value),
    );
    if let (Some(m), Some(i)) = (m, i) {
        let _ = writeln!(
            t,
            "# For a [gains.*] set: theta_hat_initial = [{m:.4}, {i:.6}]"
        );
    }
    // The joint losses, per joint 1..4, as the `[model]` keys the laws read (their
    // feedforward and, with `adapt_joint_losses`, the starting point of their estimates).
    // A term that was not identified is written as 0 (not modelled) and says why; so is
    // a friction estimate below zero, which no joint has.
    let _ = writeln!(
        t,
        "# Joint losses per joint 1..4: Fc tanh(qdot / eps) + Fv qdot + a sin(N q) + b cos(N q)."
    );
    for (key, physical_floor) in [
        ("coulomb_friction_nm", true),
        ("viscous_friction_nms_per_rad", true),
        ("cogging_sin_nm", false),
        ("cogging_cos_nm", false),
    ] {
        let mut values = Vec::new();
        let mut notes = Vec::new();
        for j in 1..=4 {
            let est = r.estimate(&format!("{key}[{j}]"));
            match est.and_then(|e| e.value.zip(e.std_error)) {
                Some((v, _)) if physical_floor && v < 0.0 => {
                    values.push("0.0".to_string());
                    notes.push(format!("joint {j}: estimate {v:.4} < 0, 0 kept"));
                }
                Some((v, se)) => {
                    values.push(format!("{v:.6}"));
                    notes.push(format!("± {se:.1e}"));
                }
                None => {
                    values.push("0.0".to_string());
                    let why = est
                        .and_then(|e| e.reason.clone())
                        .unwrap_or_else(|| "not estimated".into());
                    notes.push(format!("joint {j} NOT identified ({why})"));
                }
            }
        }
        let _ = writeln!(t, "{key} = [{}]  # {}", values.join(", "), notes.join("; "));
    }
    let epsilon = r.settings.choices.coulomb_smoothing_rad_s;
    if epsilon > 0.0 {
        let _ = writeln!(t, "coulomb_smoothing_rad_s = {epsilon}");
    } else {
        let _ = writeln!(
            t,
            "coulomb_smoothing_rad_s = {}  # identified with sign(qdot); the laws need eps > 0",
            cfg.model.coulomb_smoothing_rad_s
        );
    }
    let _ = writeln!(
        t,
        "cogging_periods_per_rev = {}",
        r.settings.choices.cogging_periods_per_rev
    );
    t
}

/// `report.md`.
pub fn to_markdown(cfg: &Config, r: &Identification) -> String {
    let mut t = String::new();
    let _ = writeln!(t, "# Identification (`dualvd identify`)\n");
    let simulated = r.runs.iter().all(|s| s.simulated);
    let _ = writeln!(
        t,
        "Data: {} run(s), {} regression samples at {:.1} Hz{}.\n",
        r.runs.len(),
        r.samples,
        r.row_rate_hz,
        if simulated {
            " — SIMULATED runs (the rigid-body plant, no hardware)"
        } else {
            ""
        }
    );
    for run in &r.runs {
        let _ = writeln!(
            t,
            "- `{}`: {} rows every {:.4} ms over {:.2} s, {} stretch(es), {} samples used, {} saturated, {} faulted{}",
            run.dir.display(),
            run.rows_logged,
            run.sample_period_s * 1e3,
            run.duration_s,
            run.stretches,
            run.samples_used,
            run.saturated_samples,
            run.faulted_samples,
            run.truth.map_or(String::new(), |tr| format!(
                "; the plant's lumped truth (metrics.json): m_tp {} kg, I_tp {} kg·m²",
                tr.m_tp_kg, tr.i_tp_kgm2
            ))
        );
    }
    let _ = writeln!(
        t,
        "\nCondition number {:.1} (weighted rows, unit-norm columns); standard errors include a factor {:.1} for the residuals' correlation.\n",
        r.condition_number, r.std_error_inflation
    );
    let _ = writeln!(
        t,
        "| parameter | estimate | std. error | excitation | note |\n|---|---|---|---|---|"
    );
    for e in &r.estimates {
        match (e.value, e.std_error) {
            (Some(v), Some(se)) => {
                let _ = writeln!(
                    t,
                    "| {} ({}) | {v:.5} | {se:.2e} | {:.1} | |",
                    e.name, e.unit, e.excitation
                );
            }
            _ => {
                let _ = writeln!(
                    t,
                    "| {} ({}) | not identifiable | | {:.2} | {} |",
                    e.name,
                    e.unit,
                    e.excitation,
                    e.reason.clone().unwrap_or_default()
                );
            }
        }
    }
    let _ = writeln!(
        t,
        "\nThe nominal crank inertia in the configuration: {} kg·m².\n",
        cfg.model.crank_inertia_kgm2
    );
    let _ = writeln!(
        t,
        "Residual RMS: x {:.4} N, y {:.4} N, θ {:.5} N·m (of fitted RMS {:.4} N, {:.4} N, {:.5} N·m).\n",
        r.residual_rms[0],
        r.residual_rms[1],
        r.residual_rms[2],
        r.measured_rms[0],
        r.measured_rms[1],
        r.measured_rms[2]
    );
    let _ = writeln!(
        t,
        "![residual](residual.png)\n\nFilter: 2nd-order Butterworth, forward–backward, cut-off {} Hz (−6 dB), {:.3} s trimmed at each end; the torque shifted by {:.3} ms (delay {} periods + half a period). Method: docs/identification.md.",
        r.settings.cutoff_hz,
        r.settings.trim_s(),
        r.settings.torque_shift_s() * 1e3,
        r.settings.delay_periods
    );
    t
}

/// Write the four files into `dir` (which exists). The PNG is drawn to a temporary name
/// and renamed, like the other files.
pub fn write_all(cfg: &Config, r: &Identification, dir: &Path) -> Result<Vec<PathBuf>, String> {
    let mut written = Vec::new();
    let json_path = dir.join("identify.json");
    let json = serde_json::to_vec_pretty(&to_json(cfg, r)).map_err(|e| e.to_string())?;
    write_atomic(&json_path, &json)
        .map_err(|e| format!("cannot write {}: {e}", json_path.display()))?;
    written.push(json_path);
    let toml_path = dir.join("model.toml");
    write_atomic(&toml_path, to_toml(cfg, r).as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", toml_path.display()))?;
    written.push(toml_path);
    let png = dir.join("residual.png");
    let tmp = crate::plots::residuals(
        dir,
        ".residual.png.tmp.png",
        "Identification: measured Jmᵀτ − Γ3, model, residual (first run)",
        &r.trace,
    )?;
    std::fs::rename(&tmp, &png).map_err(|e| format!("cannot write {}: {e}", png.display()))?;
    written.push(png);
    let md = dir.join("report.md");
    write_atomic(&md, to_markdown(cfg, r).as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", md.display()))?;
    written.push(md);
    Ok(written)
}
