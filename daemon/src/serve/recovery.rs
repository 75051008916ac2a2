//! At start-up, before the loop runs: experiment folders a killed or crashed daemon left
//! without `metrics.json` are finished as `interrupted`, the way the one-shot `run` keeps
//! a crashed run's files:
//!
//! - `.telemetry.csv.partial` → `telemetry.interrupted-<unix time>.csv`, and
//!   `.telemetry.mcap.partial` → `telemetry.interrupted-<unix time>.mcap` (the MCAP file
//!   has no summary: `mcap recover` indexes it); a `telemetry.csv.partial` of an older
//!   dualvd is renamed the same way;
//! - the reserve file and half-written `*.json.partial` files are removed (they hold no
//!   evidence: the reserve is zeros, a `metrics.json.partial` is rewritten here);
//! - `metrics.json` says `interrupted`, with what is known: the law, gains and scenario
//!   from `command.json`, the CSV's rows and the time of its last whole row, the files'
//!   new names; the criteria are `null` (the control thread's sums died with it).
//!
//! Counting the rows reads the CSV once (about 1 GB/s; a 10-minute experiment is
//! ~200 MB). The state folder is locked by then, so no other daemon writes there.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use serde_json::{Value, json};

use super::experiments::{experiment_summary, read_metrics, run_folders, utc_stamp};
use dualv_runtime::fsutil::{keep_earlier_partial, partial_path, with_suffix, write_atomic};

/// What the start-up found.
#[derive(Debug, Default)]
pub struct Recovered {
    /// Folders finished as interrupted now.
    pub finished: Vec<PathBuf>,
    /// The newest folder's summary (for the status' `last_experiment`).
    pub last: Option<Value>,
}

/// Rows of a CSV (lines after the header) and the first field… of its last whole row.
#[derive(Debug, Default, Clone, PartialEq)]
struct CsvTail {
    rows: u64,
    last_cycle: Option<u64>,
    last_t_s: Option<f64>,
    /// The file ends in the middle of a row (kept as it is).
    partial_last_row: bool,
}

fn csv_tail(path: &Path) -> std::io::Result<CsvTail> {
    let mut f = fs::File::open(path)?;
    let mut buf = vec![0u8; 1 << 20];
    let (mut lines, mut last_line, mut current) = (0u64, Vec::new(), Vec::new());
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        for chunk in buf[..n].split_inclusive(|b| *b == b'\n') {
            if chunk.last() == Some(&b'\n') {
                lines += 1;
                current.extend_from_slice(&chunk[..chunk.len() - 1]);
                std::mem::swap(&mut last_line, &mut current);
                current.clear();
            } else {
                current.extend_from_slice(chunk);
            }
        }
    }
    let text = String::from_utf8_lossy(&last_line);
    let mut fields = text.split(',');
    let (cycle, t) = if lines > 1 {
        (
            fields.next().and_then(|c| c.parse().ok()),
            fields.next().and_then(|t| t.parse().ok()),
        )
    } else {
        (None, None)
    };
    Ok(CsvTail {
        rows: lines.saturating_sub(1),
        last_cycle: cycle,
        last_t_s: t,
        partial_last_row: !current.is_empty(),
    })
}

fn name_of(p: &Path) -> Value {
    p.file_name()
        .map_or(Value::Null, |n| json!(n.to_string_lossy()))
}

/// Moves a leftover `.NAME.partial` (or an older dualvd's `NAME.partial`) aside as
/// `stem.interrupted-<unix time>.ext`; returns the new path.
fn keep_leftover(final_path: &Path) -> std::io::Result<Option<PathBuf>> {
    let legacy = with_suffix(final_path, ".partial");
    if legacy.is_file() && !partial_path(final_path).exists() {
        fs::rename(&legacy, partial_path(final_path))?;
    }
    keep_earlier_partial(final_path)
}

/// Finishes one folder without `metrics.json`; returns its new metrics.
fn finish_folder(dir: &Path) -> Result<Value, String> {
    let named = |e: std::io::Error| format!("{}: {e}", dir.display());
    let _ = fs::remove_file(dir.join(".reserve"));
    for leftover in [
        "metrics.json.partial",
        "timing.json.partial",
        "command.json.partial",
    ] {
        let _ = fs::remove_file(dir.join(leftover));
    }
    let csv = keep_leftover(&dir.join("telemetry.csv")).map_err(named)?;
    let mcap = keep_leftover(&dir.join("telemetry.mcap")).map_err(named)?;
    // A folder killed after telemetry.csv was committed but before metrics.json.
    let csv = csv.or_else(|| Some(dir.join("telemetry.csv")).filter(|p| p.is_file()));
    let mcap = mcap.or_else(|| Some(dir.join("telemetry.mcap")).filter(|p| p.is_file()));
    let tail = match &csv {
        Some(p) => Some(csv_tail(p).map_err(|e| format!("{}: {e}", p.display()))?),
        None => None,
    };
    let command: Value = fs::read(dir.join("command.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or(Value::Null);
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let metrics = json!({
        "name": name,
        "law": command["law"],
        "gains": command["gains"],
        "scenario": command["scenario"],
        "plant": command["plant"],
        "rate_hz": command["rate_hz"],
        "outcome": "interrupted",
        "interrupted": {
            "why": "the daemon ended before the experiment did (killed, crashed or powered off); finished at the next start-up",
            "finished_utc": utc_stamp(SystemTime::now()),
        },
        "duration_s": Value::Null,
        "rms_exy_mm": Value::Null,
        "rms_etheta_deg": Value::Null,
        "energy_nm": Value::Null,
        "recorded": true,
        "recording": {
            "telemetry_csv": csv.as_ref().map(|p| json!({
                "file": name_of(p),
                "rows_written": tail.as_ref().map(|t| t.rows),
                "rows_lost": Value::Null,
                "last_cycle": tail.as_ref().and_then(|t| t.last_cycle),
                "last_t_s": tail.as_ref().and_then(|t| t.last_t_s),
                "partial_last_row": tail.as_ref().map(|t| t.partial_last_row),
                "first_error": Value::Null,
            })),
            "telemetry_mcap": mcap.as_ref().map(|p| json!({
                "file": name_of(p),
                "summary": false,
            })),
        },
    });
    let bytes = serde_json::to_vec_pretty(&metrics).unwrap_or_default();
    write_atomic(&dir.join("metrics.json"), &bytes)
        .map_err(|e| format!("{}: metrics.json: {e}", dir.display()))?;
    Ok(metrics)
}

/// Finishes every folder of `STATE_DIR/runs` without a `metrics.json` as interrupted
/// (each logged), and reads the newest folder's outcome. Problems are logged; none stops
/// the service from starting.
pub fn finish_leftovers(state_dir: &Path) -> Recovered {
    let mut out = Recovered::default();
    let Some(dirs) = run_folders(state_dir) else {
        return out;
    };
    for dir in &dirs {
        if dir.join("metrics.json").exists() {
            continue;
        }
        match finish_folder(dir) {
            Ok(m) => {
                tracing::warn!(
                    "experiment {} was interrupted (the daemon ended before it did): finished as interrupted, {} telemetry rows kept as {}",
                    dir.display(),
                    m["recording"]["telemetry_csv"]["rows_written"],
                    m["recording"]["telemetry_csv"]["file"]
                );
                out.finished.push(dir.clone());
            }
            Err(e) => tracing::error!("cannot finish the interrupted experiment: {e}"),
        }
    }
    out.last = dirs.last().and_then(|d| {
        read_metrics(d)
            .ok()
            .map(|m| experiment_summary(d, &m, true))
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_killed_experiment_is_finished_as_interrupted_with_its_rows_counted() {
        let state = std::env::temp_dir().join(format!("dualv-recovery-{}", std::process::id()));
        let _ = fs::remove_dir_all(&state);
        let runs = state.join("runs");
        let killed = runs.join("2026-01-01T00-00-00Z-rise-soft");
        let done = runs.join("2026-01-01T00-00-01Z-rise-soft");
        fs::create_dir_all(&killed).expect("dir");
        fs::create_dir_all(&done).expect("dir");
        fs::write(
            killed.join("command.json"),
            r#"{"law": "rise", "gains": "soft", "scenario": "nominal"}"#,
        )
        .expect("command");
        let csv = "cycle,t_s,x\n10,0.001,1\n20,0.002,2\n30,0.003,3\n40,0.0";
        fs::write(killed.join(".telemetry.csv.partial"), csv).expect("csv");
        fs::write(killed.join(".telemetry.mcap.partial"), b"\x89MCAP0\r\n").expect("mcap");
        fs::write(killed.join(".reserve"), [0u8; 64]).expect("reserve");
        fs::write(
            done.join("metrics.json"),
            r#"{"outcome": "completed", "name": "d"}"#,
        )
        .expect("metrics");

        let r = finish_leftovers(&state);
        assert_eq!(r.finished, std::slice::from_ref(&killed));
        assert_eq!(
            r.last.as_ref().map(|l| l["outcome"].clone()),
            Some(json!("completed"))
        );
        let m = read_metrics(&killed).expect("metrics written");
        assert_eq!(m["outcome"], "interrupted");
        assert_eq!(m["law"], "rise");
        let rec = &m["recording"]["telemetry_csv"];
        assert_eq!(rec["rows_written"], 3, "{m}");
        assert_eq!(rec["last_cycle"], 30);
        assert_eq!(rec["partial_last_row"], true);
        let file = rec["file"].as_str().expect("file");
        assert!(
            file.starts_with("telemetry.interrupted-") && file.ends_with(".csv"),
            "{file}"
        );
        assert_eq!(fs::read_to_string(killed.join(file)).expect("kept"), csv);
        let mcap = m["recording"]["telemetry_mcap"]["file"]
            .as_str()
            .expect("mcap");
        assert!(
            mcap.ends_with(".mcap") && mcap.contains("interrupted-"),
            "{mcap}"
        );
        assert!(!killed.join(".telemetry.csv.partial").exists());
        assert!(!killed.join(".reserve").exists());
        // Finished once: a second start leaves it as it is.
        assert!(finish_leftovers(&state).finished.is_empty());
        let _ = fs::remove_dir_all(&state);
    }
}
