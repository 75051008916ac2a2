//! `dualvd report`: recorded experiments (`serve`'s run folders) and simulated runs
//! (`simulate`'s output folders) side by side, from their `metrics.json` (the same
//! fields), in one Markdown table and one JSON list.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::offline::files::write_atomic;

/// One folder's metrics, or why it cannot be read.
pub fn read_metrics(dir: &Path) -> Result<Value, String> {
    let path = dir.join("metrics.json");
    let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    serde_json::from_slice(&bytes).map_err(|e| format!("{}: {e}", path.display()))
}

fn num(v: &Value, digits: usize) -> String {
    v.as_f64()
        .map_or_else(|| "–".to_owned(), |x| format!("{x:.digits$}"))
}

/// The Markdown table of `folders`' metrics.
pub fn table(rows: &[(PathBuf, Value)]) -> String {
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
    out
}

/// Write `OUT/report.md` and `OUT/report.json` for `folders`; returns the report's path.
pub fn run_report(folders: &[PathBuf], out: &Path) -> Result<PathBuf, String> {
    if folders.is_empty() {
        return Err("report needs at least one run folder (with a metrics.json)".into());
    }
    let rows = folders
        .iter()
        .map(|d| read_metrics(d).map(|m| (d.clone(), m)))
        .collect::<Result<Vec<_>, _>>()?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let md = format!(
        "# Runs side by side\n\nCriteria (18)–(20) from each folder's metrics.json: recorded experiments of `dualvd serve` and simulated runs of `dualvd simulate`. A recorded run on the mock drive is still a SIMULATED plant.\n\n{}",
        table(&rows)
    );
    let report = out.join("report.md");
    write_atomic(&report, md.as_bytes()).map_err(|e| format!("{}: {e}", report.display()))?;
    let list: Vec<Value> = rows
        .iter()
        .map(|(d, m)| json!({"folder": d.display().to_string(), "metrics": m}))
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
        let report = run_report(&[a.clone(), b.clone()], &dir.join("out")).expect("report");
        let text = std::fs::read_to_string(report).expect("read");
        assert!(
            text.contains("| rec | recorded (simulated (loopback drive))"),
            "{text}"
        );
        assert!(text.contains("| sim | simulated |"), "{text}");
        assert!(run_report(&[dir.join("missing")], &dir.join("out")).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
