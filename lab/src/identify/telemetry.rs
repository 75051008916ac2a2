//! Reading logged runs for identification: `RUN_DIR/telemetry.csv` (the columns of
//! `dualv_runtime::control::record`, with or without the real-time loop's extra columns) and, when
//! present, the simulation's `metrics.json` (the plant's lumped truth). The imperative
//! shell: every error names the file.

use std::fs;
use std::path::{Path, PathBuf};

use dualv_runtime::telemetry::csv::{CutLastRow, TelemetryCsv};

/// The lumped plate truth of a simulated run (`metrics.json`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulatedTruth {
    pub m_tp_kg: f64,
    pub i_tp_kgm2: f64,
}

/// One logged run, as read.
#[derive(Debug, Clone)]
pub struct Run {
    pub dir: PathBuf,
    pub t_s: Vec<f64>,
    pub q_rad: Vec<[f64; 4]>,
    /// Commanded torque (after the controller's clamp and ramp), N·m.
    pub tau_nm: Vec<[f64; 4]>,
    /// Rows flagged with a fault (real-time loop logs only; they are left out).
    pub faulted: Vec<bool>,
    /// The median sample period (s).
    pub period_s: f64,
    pub truth: Option<SimulatedTruth>,
    /// `metrics.json` said the plant was simulated.
    pub simulated: bool,
}

/// Read `dir/telemetry.csv` (and `dir/metrics.json` if there).
pub fn read_run(dir: &Path) -> Result<Run, String> {
    if !dir.is_dir() {
        return Err(format!("run folder {} does not exist", dir.display()));
    }
    let path = dir.join("telemetry.csv");
    if !path.is_file() {
        return Err(format!(
            "{} has no telemetry.csv (expected the output of `dualvd simulate --out`, `run` or a serve experiment)",
            dir.display()
        ));
    }
    let csv = TelemetryCsv::open(&path, CutLastRow::Read)?;
    let needed = [
        "t_s", "q1_rad", "q2_rad", "q3_rad", "q4_rad", "tau1_nm", "tau2_nm", "tau3_nm", "tau4_nm",
    ];
    csv.require(&needed)?;
    let needed_at: Vec<usize> = needed
        .iter()
        .map(|n| csv.columns().iter().position(|c| c == n).unwrap_or(0))
        .collect();
    let has_fault = csv.has("fault");
    let mut run = Run {
        dir: dir.to_path_buf(),
        t_s: Vec::new(),
        q_rad: Vec::new(),
        tau_nm: Vec::new(),
        faulted: Vec::new(),
        period_s: f64::NAN,
        truth: None,
        simulated: false,
    };
    for row in csv {
        let row = row?;
        // The identification's own rule: every value it uses is finite.
        if let Some((k, _)) = needed_at
            .iter()
            .enumerate()
            .find(|(_, c)| !row.values[**c].is_finite())
        {
            return Err(format!(
                "{} line {}: column `{}` is not a finite number",
                path.display(),
                row.line,
                needed[k]
            ));
        }
        let r = &row.record;
        run.t_s.push(r.t_s);
        run.q_rad.push(r.q_rad);
        run.tau_nm.push(r.tau_nm);
        run.faulted.push(has_fault && r.fault != 0);
    }
    if run.t_s.len() < 3 {
        return Err(format!(
            "{} has {} rows: too few samples to identify anything",
            path.display(),
            run.t_s.len()
        ));
    }
    let mut dts: Vec<f64> = run.t_s.windows(2).map(|w| w[1] - w[0]).collect();
    dts.sort_by(f64::total_cmp);
    run.period_s = dts[dts.len() / 2];
    if run.period_s.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(format!(
            "{}: the time column t_s does not increase (median step {} s)",
            path.display(),
            run.period_s
        ));
    }
    let metrics = dir.join("metrics.json");
    if let Ok(bytes) = fs::read(&metrics) {
        let v: serde_json::Value = serde_json::from_slice(&bytes)
            .map_err(|e| format!("{} is not JSON: {e}", metrics.display()))?;
        if let (Some(m), Some(i)) = (
            v.get("m_tp_true_lumped")
                .and_then(serde_json::Value::as_f64),
            v.get("i_tp_true_lumped")
                .and_then(serde_json::Value::as_f64),
        ) {
            run.truth = Some(SimulatedTruth {
                m_tp_kg: m,
                i_tp_kgm2: i,
            });
        }
        run.simulated = v
            .get("plant")
            .and_then(serde_json::Value::as_str)
            .is_some_and(|p| p.contains("simulated"));
    }
    Ok(run)
}

/// Contiguous stretches `[start, end)` of a run: split where a time step is not the
/// sample period (a gap: skipped cycles, a restart) or a row carries a fault.
pub fn segments(run: &Run) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = None;
    for k in 0..run.t_s.len() {
        let continues = k > 0
            && !run.faulted[k - 1]
            && ((run.t_s[k] - run.t_s[k - 1]) / run.period_s - 1.0).abs() < 0.01;
        match (start, run.faulted[k]) {
            (_, true) => {
                if let Some(s) = start.take() {
                    out.push((s, k));
                }
            }
            (None, false) => start = Some(k),
            (Some(s), false) if !continues => {
                out.push((s, k));
                start = Some(k);
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((s, run.t_s.len()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_with(t: &[f64], faulted: &[bool]) -> Run {
        Run {
            dir: PathBuf::new(),
            t_s: t.to_vec(),
            q_rad: vec![[0.0; 4]; t.len()],
            tau_nm: vec![[0.0; 4]; t.len()],
            faulted: faulted.to_vec(),
            period_s: 1.0,
            truth: None,
            simulated: false,
        }
    }

    #[test]
    fn gaps_and_faults_split_a_run() {
        let r = run_with(&[0.0, 1.0, 2.0, 5.0, 6.0, 7.0, 8.0], &[false; 7]);
        assert_eq!(segments(&r), vec![(0, 3), (3, 7)]);
        let r = run_with(
            &[0.0, 1.0, 2.0, 3.0, 4.0],
            &[false, false, true, false, false],
        );
        assert_eq!(segments(&r), vec![(0, 2), (3, 5)]);
    }

    #[test]
    fn missing_folder_and_file_are_named() {
        let dir = std::env::temp_dir().join(format!("dualv-ident-missing-{}", std::process::id()));
        let e = read_run(&dir).expect_err("missing");
        assert!(
            e.contains("does not exist") && e.contains(&dir.display().to_string()),
            "{e}"
        );
        fs::create_dir_all(&dir).expect("mkdir");
        let e = read_run(&dir).expect_err("no csv");
        assert!(e.contains("has no telemetry.csv"), "{e}");
        fs::write(dir.join("telemetry.csv"), "t_s,q1_rad\n0,1\n").expect("write");
        let e = read_run(&dir).expect_err("columns");
        assert!(e.contains("has no column `q2_rad`"), "{e}");
        let _ = fs::remove_dir_all(&dir);
    }
}
