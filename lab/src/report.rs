//! `dualvd report`: recorded experiments (`serve`'s run folders) and simulated runs
//! (`simulate`'s output folders) side by side, from their `metrics.json` (the same
//! fields), in one Markdown table and one JSON list, and from their `telemetry.csv` the
//! figures `compare` draws (Cartesian errors, joint torques, estimates, path), drawn by
//! the same functions of `offline::plots`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::plots::{self, PlotSeries, PlotTruth};
use dualv_runtime::control::TelemetryRecord;
use dualv_runtime::control::record::BASE_COLUMNS;
use dualv_runtime::control::sequencer::RunState;
use dualv_runtime::fsutil::write_atomic;
use dualv_runtime::telemetry::csv::{CutLastRow, TelemetryCsv};

/// The telemetry file of a folder and what it is: `telemetry.csv`, else what a failed or
/// interrupted recording kept (`telemetry.incomplete.csv`, the newest
/// `telemetry.interrupted-*.csv`), labelled so.
pub fn telemetry_file(dir: &Path) -> Option<(PathBuf, &'static str)> {
    let whole = dir.join("telemetry.csv");
    if whole.is_file() {
        return Some((whole, ""));
    }
    let incomplete = dir.join("telemetry.incomplete.csv");
    if incomplete.is_file() {
        return Some((incomplete, "incomplete telemetry"));
    }
    let mut interrupted: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("telemetry.interrupted-") && n.ends_with(".csv"))
        })
        .collect();
    interrupted.sort();
    interrupted.pop().map(|p| (p, "interrupted telemetry"))
}

/// The records of a folder's telemetry ([`telemetry_file`]), either form (`simulate`'s
/// columns or the real-time loop's, with `cycle` and `state`), by column name. For a
/// recorded experiment only the trajectory rows (state Running) are kept, so that it
/// lines up with a simulated run; times start at zero at the first row kept. A last row
/// cut short (a killed recording) is left out.
pub fn read_telemetry(dir: &Path) -> Result<Vec<TelemetryRecord>, String> {
    let path = telemetry_file(dir)
        .map(|(p, _)| p)
        .unwrap_or_else(|| dir.join("telemetry.csv"));
    let csv = TelemetryCsv::open(&path, CutLastRow::Drop)?;
    // What the figures need; the joints and the estimates may be absent (they read 0).
    let needed: Vec<&str> = BASE_COLUMNS
        .split(',')
        .filter(|c| !c.starts_with('q') && !c.ends_with("_hat"))
        .collect();
    csv.require(&needed)?;
    let state = csv.has("state");
    let mut records = csv
        .map(|row| row.map(|r| r.record))
        .collect::<Result<Vec<_>, _>>()?;
    let running = RunState::Running as u8;
    if state && records.iter().any(|r| r.state == running) {
        records.retain(|r| r.state == running);
    }
    if let Some(t0) = records.first().map(|r| r.t_s) {
        for r in &mut records {
            r.t_s -= t0;
        }
    }
    Ok(records)
}

fn label(dir: &Path, m: &Value) -> String {
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let kind = if m["recorded"] == true {
        "recorded"
    } else {
        "simulated"
    };
    match telemetry_file(dir).map(|(_, what)| what) {
        Some(what) if !what.is_empty() => format!("{name} ({kind}, {what})"),
        _ => format!("{name} ({kind})"),
    }
}

/// (title, file) per figure drawn, and a note per folder that has no figures.
type Figures = (Vec<(String, PathBuf)>, Vec<String>);

/// The figures of `compare` for these folders (those with a telemetry.csv), into `out`.
fn figures(rows: &[(PathBuf, Value)], out: &Path) -> Result<Figures, String> {
    let mut notes = Vec::new();
    let mut loaded: Vec<(String, Vec<TelemetryRecord>)> = Vec::new();
    let mut truth = None;
    for (dir, m) in rows {
        match read_telemetry(dir) {
            Ok(r) if !r.is_empty() => {
                loaded.push((label(dir, m), r));
                if truth.is_none()
                    && let (Some(m_tp_kg), Some(i_tp_kgm2)) = (
                        m["m_tp_true_lumped"].as_f64(),
                        m["i_tp_true_lumped"].as_f64(),
                    )
                {
                    truth = Some(PlotTruth { m_tp_kg, i_tp_kgm2 });
                }
            }
            Ok(_) => notes.push(format!("{}: telemetry.csv has no rows", dir.display())),
            Err(e) => notes.push(format!("no figures for {e}")),
        }
    }
    let mut figs = Vec::new();
    if loaded.is_empty() {
        return Ok((figs, notes));
    }
    let series: Vec<PlotSeries> = loaded
        .iter()
        .map(|(label, records)| PlotSeries {
            label: label.clone(),
            records,
        })
        .collect();
    // Series numbered 1…n in every figure, each with its own colour, dash and marker,
    // legends below the plots (readable for a whole runs/ folder).
    let title = "Cartesian tracking errors (trajectory), recorded and simulated".to_owned();
    figs.push((
        title.clone(),
        plots::errors_compared(out, "cartesian-errors.png", &title, &series)?,
    ));
    let title = format!(
        "Path error, magnified ×{} (the ±80 mm path hides sub-mm errors)",
        plots::error_magnification(&series)
    );
    figs.push((
        title,
        plots::path_error_zoom(out, "path-error.png", "Path error", &series)?,
    ));
    let title = "Joint torques side by side (same scales)".to_owned();
    figs.push((
        title.clone(),
        plots::torques_side_by_side(out, "joint-torques-compare.png", &title, &series)?,
    ));
    for (i, s) in series.iter().enumerate() {
        let title = format!("Joint torques, {}. {}", i + 1, s.label);
        let file = format!("joint-torques-{}.png", i + 1);
        figs.push((title.clone(), plots::joint_torques(out, &file, &title, s)?));
    }
    let title = "Estimated plate parameters".to_owned();
    figs.push((
        title.clone(),
        plots::estimates_compared(out, "parameter-estimates.png", &title, &series, truth)?,
    ));
    let title = "Desired and measured path".to_owned();
    figs.push((
        title.clone(),
        plots::path_compared(out, "path.png", &title, &series)?,
    ));
    Ok((figs, notes))
}

/// One folder's metrics, or why it cannot be read.
pub use dualv_runtime::fsutil::read_metrics;

fn num(v: &Value, digits: usize) -> String {
    v.as_f64()
        .map_or_else(|| "–".to_owned(), |x| format!("{x:.digits$}"))
}

/// The Markdown table of `folders`' metrics; `unread`: folders without readable
/// metrics, each a line saying why.
pub fn table(rows: &[(PathBuf, Value)], unread: &[(PathBuf, String)]) -> String {
    let mut out = String::from(
        "| run | source | law | scenario | gains | outcome | s | RMS_exy mm | RMS_eθ deg | E N·m | mean abs τ N·m | m̂ kg |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (dir, m) in rows {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let source = if m["recorded"] == true {
            format!("recorded ({})", m["plant"].as_str().unwrap_or("?"))
        } else {
            "simulated".to_owned()
        };
        let _ = writeln!(
            out,
            "| {name} | {source} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            m["law"].as_str().unwrap_or("?"),
            m["scenario"].as_str().unwrap_or("?"),
            m["gains"].as_str().unwrap_or("?"),
            m["outcome"].as_str().unwrap_or("completed"),
            num(&m["duration_s"], 1),
            num(&m["rms_exy_mm"], 4),
            num(&m["rms_etheta_deg"], 4),
            num(&m["energy_nm"], 1),
            num(&m["mean_abs_torque_nm"], 4),
            num(&m["m_tp_hat_final"], 3),
        );
    }
    for (dir, why) in unread {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let _ = writeln!(
            out,
            "| {name} | ? | ? | ? | ? | no metrics.json ({}) | – | – | – | – | – | – |",
            why.replace('|', "/")
        );
    }
    out
}

/// Write `OUT/report.md` and `OUT/report.json` for `folders`; returns the report's path.
/// A folder without a readable `metrics.json` (an experiment in progress, or one a
/// killed daemon left) gets a line saying so and the others are compared; an argument
/// that is not a folder is an error.
pub fn run_report(folders: &[PathBuf], out: &Path) -> Result<PathBuf, String> {
    if folders.is_empty() {
        return Err("report needs at least one run folder (with a metrics.json)".into());
    }
    if let Some(d) = folders.iter().find(|d| !d.is_dir()) {
        return Err(format!("report: {} is not a folder", d.display()));
    }
    let (mut rows, mut unread) = (Vec::new(), Vec::new());
    for d in folders {
        match read_metrics(d) {
            Ok(m) => rows.push((d.clone(), m)),
            Err(why) => {
                tracing::warn!("report: {why}: listed without metrics, not compared");
                unread.push((d.clone(), why));
            }
        }
    }
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut md = format!(
        "# Runs side by side\n\nCriteria (18)–(20) from each folder's metrics.json: recorded experiments of `dualvd serve` and simulated runs of `dualvd simulate`. A recorded run on the mock drive is still a SIMULATED plant. `–`: no value (e.g. an experiment stopped before its trajectory began).\n\n{}",
        table(&rows, &unread)
    );
    let (figs, notes) = figures(&rows, out)?;
    if !figs.is_empty() {
        md.push_str("\n## Figures\n\nFrom each folder's telemetry.csv (a recorded experiment: its trajectory rows; time from the start of the trajectory).\n\n");
        for (title, file) in &figs {
            let name = file
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let _ = writeln!(md, "### {title}\n\n![{title}]({name})\n");
        }
    }
    for n in &notes {
        let _ = writeln!(md, "- {n}");
    }
    let report = out.join("report.md");
    write_atomic(&report, md.as_bytes()).map_err(|e| format!("{}: {e}", report.display()))?;
    let list: Vec<Value> = rows
        .iter()
        .map(|(d, m)| json!({"folder": d.display().to_string(), "metrics": m}))
        .chain(unread.iter().map(|(d, why)| {
            json!({"folder": d.display().to_string(), "metrics": Value::Null, "problem": why})
        }))
        .collect();
    let bytes = serde_json::to_vec_pretty(&list).unwrap_or_default();
    write_atomic(&out.join("report.json"), &bytes)
        .map_err(|e| format!("{}: {e}", out.join("report.json").display()))?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorded_and_simulated_runs_share_one_table() {
        let dir = std::env::temp_dir().join(format!("dualv-report-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (a, b) = (dir.join("rec"), dir.join("sim"));
        for (d, m) in [
            (
                &a,
                json!({"law": "rise", "scenario": "nominal", "gains": "soft", "recorded": true, "plant": "simulated (loopback drive)", "outcome": "completed", "duration_s": 1.0, "rms_exy_mm": 0.1, "rms_etheta_deg": 0.02, "energy_nm": 5.0, "mean_abs_torque_nm": 0.2, "m_tp_hat_final": 0.0}),
            ),
            (
                &b,
                json!({"law": "rise", "scenario": "nominal", "gains": "soft", "duration_s": 1.0, "rms_exy_mm": 0.09, "rms_etheta_deg": 0.02, "energy_nm": 5.1, "mean_abs_torque_nm": 0.2, "m_tp_hat_final": 0.0}),
            ),
        ] {
            std::fs::create_dir_all(d).expect("dir");
            std::fs::write(d.join("metrics.json"), m.to_string()).expect("write");
        }
        // Telemetry: the recorded one in the real-time form (approach rows before the
        // trajectory), the simulated one in simulate's.
        let mut rec = Vec::new();
        TelemetryRecord::write_header(&mut rec, true).expect("header");
        let mut sim = Vec::new();
        TelemetryRecord::write_header(&mut sim, false).expect("header");
        for i in 0..200u64 {
            let t = i as f64 * 0.01;
            let r = TelemetryRecord {
                cycle: i,
                t_s: 5.0 + t,
                pose: [0.01 * t.sin(), 0.01 * t.cos(), 0.0],
                pose_desired: [0.01 * t.sin() + 1e-5, 0.01 * t.cos(), 0.001],
                tau_nm: [0.1, -0.1, 0.2, -0.2],
                theta_hat: [0.1 * t, 0.001 * t],
                state: if i < 50 { 3 } else { 4 },
                ..TelemetryRecord::default()
            };
            r.write_csv(&mut rec, true).expect("row");
            TelemetryRecord { t_s: t, ..r }
                .write_csv(&mut sim, false)
                .expect("row");
        }
        std::fs::write(a.join("telemetry.csv"), rec).expect("write");
        std::fs::write(b.join("telemetry.csv"), sim).expect("write");
        let recorded = read_telemetry(&a).expect("recorded telemetry");
        assert_eq!(recorded.len(), 150, "the trajectory rows only");
        assert!(
            recorded[0].t_s.abs() < 1e-9,
            "time from the trajectory's start"
        );
        assert_eq!(read_telemetry(&b).expect("simulated").len(), 200);
        let report = run_report(&[a.clone(), b.clone()], &dir.join("out")).expect("report");
        for png in [
            "cartesian-errors.png",
            "joint-torques-1.png",
            "joint-torques-2.png",
            "parameter-estimates.png",
            "path.png",
        ] {
            let p = dir.join("out").join(png);
            let bytes = std::fs::read(&p).unwrap_or_default();
            assert!(bytes.starts_with(b"\x89PNG"), "{} drawn", p.display());
        }
        let text = std::fs::read_to_string(report).expect("read");
        assert!(
            text.contains("![Desired and measured path](path.png)"),
            "{text}"
        );
        assert!(
            text.contains("| rec | recorded (simulated (loopback drive))"),
            "{text}"
        );
        assert!(text.contains("| sim | simulated |"), "{text}");
        assert!(run_report(&[dir.join("missing")], &dir.join("out")).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
