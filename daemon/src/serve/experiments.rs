//! Experiments on disk: the folders, what `ctl runs` and the status say about them, the
//! space an experiment needs, and `metrics.json`.
//!
//! Each `run` gets a folder `STATE_DIR/runs/<UTC time>-<law>-<gains>/` (created by the
//! command thread before the command is queued, with `command.json` and `config.toml`,
//! and only if the state disk has room for the experiment: [`check_free_space`]). The
//! recorder thread ([`super::recorder`]) streams its `telemetry.csv` and `telemetry.mcap`
//! and writes `metrics.json` and `timing.json` at its end. A folder a killed daemon left
//! unfinished is finished as `interrupted` at the next start ([`super::recovery`]).
//!
//! Outcome words (`metrics.json`'s `outcome`, `ctl runs`): the motion's own end —
//! `completed`, `stopped`, `shutdown`, `estop`, `fault` — unless the evidence is not
//! whole: `recording-failed` (the daemon ran to the end but a file could not be fully
//! written; `motion_outcome` keeps the motion's end, `recording` says what was lost) or
//! `interrupted` (the daemon ended before the experiment did). Without a readable
//! `metrics.json`, `ctl runs` says `in-progress` (the recorder has not committed it yet)
//! or `no-metrics` (nothing will: the file is missing or unreadable).

use std::collections::HashMap;
use std::fs;
use std::io;
use std::ops::{Deref, DerefMut};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use serde_json::{Value, json};

use super::status::ExperimentEnd;

pub use super::rolling::RollingLimits;

/// What the recorder needs to know about an experiment (registered before it starts).
#[derive(Debug, Clone)]
pub struct ExperimentInfo {
    pub name: String,
    pub dir: PathBuf,
    pub law: String,
    pub gains: String,
    /// The mock's plant scenario, or `robot`.
    pub scenario: String,
    pub rate_hz: f64,
    pub telemetry_every: u32,
    /// The plant's lumped plate (mock only; NaN on a real robot).
    pub m_tp_true: f64,
    pub i_tp_true: f64,
    pub plant: &'static str,
    /// The configuration's gain-set names, sorted (a record's `gain_set` indexes them).
    pub gain_sets: Vec<String>,
    /// The `dualv` metadata of the experiment's telemetry.mcap (law, gains, rate, config…).
    pub mcap_metadata: std::collections::BTreeMap<String, String>,
}

/// The experiments registered with the recorder (number → folder and description), and
/// what the recorder says about them. Derefs to the map, which is what the command
/// thread registers runs in.
#[derive(Debug, Default)]
pub struct Experiments {
    map: HashMap<u32, ExperimentInfo>,
    /// Written by the recorder only, read by `status`.
    pub recording: RecordingView,
}

impl Deref for Experiments {
    type Target = HashMap<u32, ExperimentInfo>;
    fn deref(&self) -> &Self::Target {
        &self.map
    }
}

impl DerefMut for Experiments {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.map
    }
}

/// Shared by the command thread and the recorder (both slow threads; the recorder holds
/// the lock only to copy a few fields, never across I/O).
pub type Registry = Arc<Mutex<Experiments>>;

/// The recorder's side of the status.
#[derive(Debug, Clone, Default)]
pub struct RecordingView {
    /// The experiment whose files are open: from its first record until its
    /// `metrics.json` is committed (after the control thread has ended it).
    pub writing: Option<String>,
    /// Failure episodes in progress, one line each (the file, the first error, rows lost).
    pub problems: Vec<String>,
    /// The last experiment whose files are committed ([`experiment_summary`]): this
    /// session's, or at start the newest folder on disk.
    pub last: Option<Value>,
}

/// The `recording` object of `status`.
pub fn recording_status(registry: &Registry) -> Value {
    let view = match registry.lock() {
        Ok(r) => r.recording.clone(),
        Err(p) => p.into_inner().recording.clone(),
    };
    json!({
        "experiment": view.writing,
        "problems": view.problems,
        "last_experiment": view.last,
    })
}

/// `YYYY-MM-DDTHH-MM-SSZ` (UTC; colons would need quoting in shells and are not allowed
/// on every file system).
pub fn utc_stamp(t: SystemTime) -> String {
    let secs = t.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil from days (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}-{:02}-{:02}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

/// Creates `STATE_DIR/runs/<stamp>-<law>-<gains>[-k]/` and returns its name and path.
pub fn create_experiment_dir(
    state_dir: &Path,
    law: &str,
    gains: &str,
) -> io::Result<(String, PathBuf)> {
    let runs = state_dir.join("runs");
    fs::create_dir_all(&runs)?;
    let base = format!("{}-{law}-{gains}", utc_stamp(SystemTime::now()));
    for k in 1..1000 {
        let name = if k == 1 {
            base.clone()
        } else {
            format!("{base}-{k}")
        };
        let dir = runs.join(&name);
        match fs::create_dir(&dir) {
            Ok(()) => return Ok((name, dir)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    Err(io::Error::other("too many experiments with the same name"))
}

/// The experiment folders of `STATE_DIR/runs`, oldest first (their names start with the
/// UTC time); `None` when there is no such folder or it cannot be read.
pub fn run_folders(state_dir: &Path) -> Option<Vec<PathBuf>> {
    let entries = fs::read_dir(state_dir.join("runs")).ok()?;
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    Some(dirs)
}

/// One entry per folder of `STATE_DIR/runs` for `dualvd ctl runs` (oldest first), each
/// with an outcome word (module documentation).
pub fn list_runs(state_dir: &Path, registry: &Registry) -> Vec<Value> {
    let mut out = Vec::new();
    let Some(dirs) = run_folders(state_dir) else {
        return out;
    };
    let in_progress: Vec<PathBuf> = match registry.lock() {
        Ok(r) => r.values().map(|i| i.dir.clone()).collect(),
        Err(p) => p.into_inner().values().map(|i| i.dir.clone()).collect(),
    };
    for dir in dirs {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let metrics = read_metrics(&dir);
        out.push(match metrics {
            Ok(m) => json!({
                "name": name,
                "path": dir.display().to_string(),
                "complete": true,
                "outcome": m["outcome"],
                "law": m["law"],
                "gains": m["gains"],
                "duration_s": m["duration_s"],
                "rms_exy_mm": m["rms_exy_mm"],
                "rms_etheta_deg": m["rms_etheta_deg"],
                "energy_nm": m["energy_nm"],
                "rows_lost": m["recording"]["telemetry_csv"]["rows_lost"],
            }),
            Err(why) => json!({
                "name": name,
                "path": dir.display().to_string(),
                "complete": false,
                "outcome": if in_progress.contains(&dir) { "in-progress" } else { "no-metrics" },
                "problem": why,
            }),
        });
    }
    out
}

pub use dualv_runtime::fsutil::read_metrics;

/// The summary of an experiment the status shows as `last_experiment`.
pub fn experiment_summary(dir: &Path, metrics: &Value, committed: bool) -> Value {
    json!({
        "name": metrics["name"],
        "path": dir.display().to_string(),
        "outcome": metrics["outcome"],
        "motion_outcome": metrics["motion_outcome"],
        "recording": metrics["recording"],
        "metrics_committed": committed,
    })
}

// ---------------------------------------------------------------------------------------
// The space an experiment needs

/// CSV bytes per record, an upper bound: on a mock run at the default configuration (a
/// moving plate at 10 kHz, docs/service.md) the rows are 259 B on average and at most
/// 268 B; rounded up with room for longer numbers.
pub const CSV_BYTES_PER_RECORD: u64 = 330;
/// MCAP bytes per record (five JSON messages, zstd level 1, one chunk per flush): 443 B
/// on average on the same mock run, rounded up (the compression varies with the motion).
pub const MCAP_BYTES_PER_RECORD: u64 = 480;
/// The folder's other files (command.json, config.toml, trajectory.toml, metrics.json,
/// timing.json and the reserve for the last two), bytes, an upper bound.
pub const FIXED_BYTES_PER_EXPERIMENT: u64 = 512 * 1024;
/// Space set aside in each experiment folder for `metrics.json` and `timing.json`
/// ([`dualv_runtime::fsutil::Reserve`]), bytes.
pub const METRICS_RESERVE_BYTES: usize = 64 * 1024;

/// What an experiment is expected to write.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpaceEstimate {
    /// Records: `duration_s × rate_hz / telemetry_every`, plus one per period of a stop
    /// (`stop_ramp_s × rate_hz`: a stop is recorded at every period).
    pub records: u64,
    /// `records × (CSV + MCAP bytes per record) + the folder's other files`.
    pub bytes: u64,
}

/// The expected size of an experiment of `duration_s` (approach and trajectory).
pub fn expected_size(
    duration_s: f64,
    rate_hz: f64,
    telemetry_every: u32,
    stop_ramp_s: f64,
) -> SpaceEstimate {
    let every = f64::from(telemetry_every.max(1));
    let rows = (duration_s.max(0.0) * rate_hz / every).ceil();
    let stop = (stop_ramp_s.max(0.0) * rate_hz).ceil();
    let records = (rows + stop).min(u64::MAX as f64 / 1e4) as u64;
    let per = CSV_BYTES_PER_RECORD + MCAP_BYTES_PER_RECORD;
    SpaceEstimate {
        records,
        bytes: records
            .saturating_mul(per)
            .saturating_add(FIXED_BYTES_PER_EXPERIMENT),
    }
}

/// Refuses an experiment the state disk has no room for, saying how much it needs and
/// how that was computed. A disk whose free space cannot be read is not a refusal (the
/// recorder still keeps what it can).
pub fn check_free_space(
    state_dir: &Path,
    duration_s: f64,
    rate_hz: f64,
    telemetry_every: u32,
    stop_ramp_s: f64,
) -> Result<SpaceEstimate, String> {
    let need = expected_size(duration_s, rate_hz, telemetry_every, stop_ramp_s);
    let free = match dualv_runtime::fsutil::free_bytes(state_dir) {
        Ok(f) => f,
        Err(e) => {
            tracing::warn!(
                "cannot read the free space of {}: {e}; the experiment is not checked against it",
                state_dir.display()
            );
            return Ok(need);
        }
    };
    if free >= need.bytes {
        return Ok(need);
    }
    let mb = |b: u64| b as f64 / 1e6;
    Err(format!(
        "not enough free space on the state disk for this experiment: {:.1} MB free under {}, \
         {:.1} MB expected = {} records × {} B ({} B CSV + {} B MCAP per record) + {} kB of \
         other files, records = {duration_s:.1} s × {rate_hz} Hz / telemetry_every {telemetry_every} \
         + a stop recorded at every period ({stop_ramp_s} s × {rate_hz} Hz); free some space \
         (old runs/ folders) or shorten the run (--cycles)",
        mb(free),
        state_dir.display(),
        mb(need.bytes),
        need.records,
        CSV_BYTES_PER_RECORD + MCAP_BYTES_PER_RECORD,
        CSV_BYTES_PER_RECORD,
        MCAP_BYTES_PER_RECORD,
        FIXED_BYTES_PER_EXPERIMENT / 1024,
    ))
}

// ---------------------------------------------------------------------------------------
// metrics.json

/// What became of one of an experiment's telemetry files.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FileOutcome {
    /// Its name in the folder (`telemetry.csv`, `telemetry.incomplete.csv`…), `None` when
    /// it could not be created.
    pub file: Option<String>,
    /// Rows (CSV) or records (MCAP) in the file.
    pub written: u64,
    /// Handed to the recorder but not in the file.
    pub lost: u64,
    /// The first error, naming the file.
    pub error: Option<String>,
}

impl FileOutcome {
    fn failed(&self) -> bool {
        self.error.is_some() || self.lost > 0
    }
}

/// What became of an experiment's telemetry.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordingOutcome {
    pub csv: FileOutcome,
    /// `None`: no MCAP recording was started.
    pub mcap: Option<FileOutcome>,
}

impl RecordingOutcome {
    /// Something the experiment produced is not on disk.
    pub fn failed(&self) -> bool {
        self.csv.failed() || self.mcap.as_ref().is_some_and(FileOutcome::failed)
    }

    /// `metrics.json`'s `recording` object.
    pub fn json(&self) -> Value {
        json!({
            "telemetry_csv": {
                "file": self.csv.file,
                "rows_written": self.csv.written,
                "rows_lost": self.csv.lost,
                "first_error": self.csv.error,
            },
            "telemetry_mcap": self.mcap.as_ref().map(|m| json!({
                "file": m.file,
                "records_written": m.written,
                "records_lost": m.lost,
                "first_error": m.error,
            })),
        })
    }
}

/// `metrics.json`: `simulate`'s fields, the outcome (module documentation) and what was
/// recorded. `end: None`: the experiment's end never came (the recorder is stopping).
/// Criteria over no trajectory sample (stopped during the approach) are `null`, not 0.
pub fn metrics_json(
    info: &ExperimentInfo,
    end: Option<&ExperimentEnd>,
    wall_s: f64,
    started: &str,
    recording: &RecordingOutcome,
) -> Value {
    let Some(e) = end else {
        return json!({
            "name": info.name,
            "law": info.law,
            "gains": info.gains,
            "scenario": info.scenario,
            "outcome": "interrupted",
            "plant": info.plant,
            "started_utc": started,
            "recorded": true,
            "recording": recording.json(),
        });
    };
    let mm = |m: f64| m * 1e3;
    let window = |s: &dualv_controller::CriteriaSummary| {
        if s.samples == 0 {
            Value::Null
        } else {
            json!(mm(s.rms_exy_m))
        }
    };
    let any = e.all.samples > 0;
    let criterion = |v: f64| if any { json!(v) } else { Value::Null };
    let motion = e.outcome.as_str();
    json!({
        "name": info.name,
        "law": info.law,
        "scenario": info.scenario,
        "gains": info.gains,
        "duration_s": e.trajectory_s,
        "rate_hz": info.rate_hz,
        "samples": e.all.samples,
        "telemetry_every": info.telemetry_every,
        "rms_exy_mm": criterion(mm(e.all.rms_exy_m)),
        "rms_etheta_deg": criterion(e.all.rms_etheta_rad.to_degrees()),
        "energy_nm": criterion(e.all.energy_nm),
        "energy_summed_at_hz": info.rate_hz,
        "mean_abs_torque_nm": criterion(e.all.mean_abs_torque_nm),
        "peak_abs_torque_nm": criterion(e.all.peak_abs_torque_nm),
        "peak_abs_ex_mm": criterion(mm(e.all.peak_abs_ex_m)),
        "peak_abs_ey_mm": criterion(mm(e.all.peak_abs_ey_m)),
        "peak_abs_etheta_deg": criterion(e.all.peak_abs_etheta_rad.to_degrees()),
        "m_tp_hat_final": e.theta_hat[0],
        "i_tp_hat_final": e.theta_hat[1],
        "m_tp_true_lumped": info.m_tp_true,
        "i_tp_true_lumped": info.i_tp_true,
        "rise_integral_final_nm": e.rise_integral_max_nm,
        "rms_exy_first_cycles_mm": window(&e.first),
        "rms_exy_last_cycles_mm": window(&e.last),
        "wall_s": wall_s,
        "realtime_factor": if wall_s > 0.0 { e.periods as f64 / info.rate_hz / wall_s } else { 0.0 },
        "plant": info.plant,
        "outcome": if recording.failed() { "recording-failed" } else { motion },
        "motion_outcome": motion,
        "fault": e.fault.map(|f| f.to_string()),
        "periods": e.periods,
        "started_utc": started,
        "recorded": true,
        "recording": recording.json(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn utc_stamps() {
        assert_eq!(utc_stamp(UNIX_EPOCH), "1970-01-01T00-00-00Z");
        let t = UNIX_EPOCH + Duration::from_secs(1_797_416_102);
        assert_eq!(utc_stamp(t), "2026-12-16T10-15-02Z");
    }

    #[test]
    fn the_expected_size_follows_the_stated_formula() {
        // 45 s at 10 kHz, one row every 10 periods, a 0.5 s stop at every period.
        let e = expected_size(45.0, 10_000.0, 10, 0.5);
        assert_eq!(e.records, 45_000 + 5_000);
        assert_eq!(
            e.bytes,
            50_000 * (CSV_BYTES_PER_RECORD + MCAP_BYTES_PER_RECORD) + FIXED_BYTES_PER_EXPERIMENT
        );
        assert!(
            (30e6..45e6).contains(&(e.bytes as f64)),
            "a 45 s run is about 35 MB: {}",
            e.bytes
        );
        assert_eq!(expected_size(f64::NAN, 10_000.0, 0, -1.0).records, 0);
    }

    #[test]
    fn an_experiment_the_disk_cannot_hold_is_refused_with_the_formula() {
        // 10⁷ s of telemetry is more than any disk here.
        let e =
            check_free_space(&std::env::temp_dir(), 1e7, 10_000.0, 10, 0.5).expect_err("refused");
        for part in [
            "not enough free space",
            "MB free",
            "records",
            "telemetry_every 10",
            "--cycles",
        ] {
            assert!(e.contains(part), "{part}: {e}");
        }
        assert!(check_free_space(&std::env::temp_dir(), 0.001, 10_000.0, 10, 0.0).is_ok());
    }

    #[test]
    fn runs_give_each_kind_of_unfinished_folder_its_own_word() {
        let state = std::env::temp_dir().join(format!("dualv-runs-{}", std::process::id()));
        let _ = fs::remove_dir_all(&state);
        for (name, metrics) in [
            ("a-done", Some(json!({"outcome": "completed"}))),
            (
                "b-failed",
                Some(
                    json!({"outcome": "recording-failed", "recording": {"telemetry_csv": {"rows_lost": 7}}}),
                ),
            ),
            ("c-running", None),
            ("d-orphan", None),
        ] {
            let d = state.join("runs").join(name);
            fs::create_dir_all(&d).expect("dir");
            if let Some(m) = metrics {
                fs::write(d.join("metrics.json"), m.to_string()).expect("metrics");
            }
        }
        let registry: Registry = Arc::default();
        registry.lock().expect("lock").insert(
            1,
            ExperimentInfo {
                name: "c-running".into(),
                dir: state.join("runs").join("c-running"),
                law: "rise".into(),
                gains: "soft".into(),
                scenario: "nominal".into(),
                rate_hz: 10_000.0,
                telemetry_every: 10,
                m_tp_true: f64::NAN,
                i_tp_true: f64::NAN,
                plant: "robot",
                gain_sets: Vec::new(),
                mcap_metadata: Default::default(),
            },
        );
        let runs = list_runs(&state, &registry);
        let words: Vec<&str> = runs
            .iter()
            .map(|r| r["outcome"].as_str().unwrap_or("?"))
            .collect();
        assert_eq!(
            words,
            ["completed", "recording-failed", "in-progress", "no-metrics"]
        );
        assert_eq!(runs[1]["rows_lost"], 7);
        assert!(
            runs[3]["problem"]
                .as_str()
                .is_some_and(|p| p.contains("metrics.json"))
        );
        let _ = fs::remove_dir_all(&state);
    }
}
