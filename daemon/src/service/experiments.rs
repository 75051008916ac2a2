//! Experiments on disk and the recorder thread.
//!
//! Each `run` gets a folder `STATE_DIR/runs/<UTC time>-<law>-<gains>/` (created by the
//! command thread before the command is queued, with `command.json` and `config.toml`);
//! the recorder thread (SCHED_OTHER) drains the control thread's record ring into that
//! folder's `telemetry.csv` while the experiment runs and, at its end, writes
//! `metrics.json` (criteria (18)–(20), the fields of `simulate`'s) and `timing.json`. Every
//! file is written as `.partial`, fsync'ed and renamed. Between experiments the records
//! go to a size-capped rolling log, `STATE_DIR/telemetry/rolling.csv` plus at most
//! `segments` older `rolling.N.csv`, each at most `segment_bytes`.

use std::collections::HashMap;
use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde_json::{Value, json};

use super::status::{ExperimentEnd, ServiceRecord};
use crate::control::TelemetryRecord;
use crate::offline::files::{AtomicFile, write_atomic};
use crate::rt::histogram::LatencyHistogram;
use crate::rt::thread::{SMALL_STACK, spawn_helper};
use crate::rt::{LogEnd, RtError, TelemetryConsumer};
use crate::telemetry::{McapRecording, RunContext, Taps};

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

/// Experiment number → its folder and description.
pub type Registry = Arc<Mutex<HashMap<u32, ExperimentInfo>>>;

/// Rolling log limits.
#[derive(Debug, Clone, Copy)]
pub struct RollingLimits {
    pub segment_bytes: u64,
    /// Older segments kept besides the current one.
    pub segments: u32,
}

impl Default for RollingLimits {
    /// 16 MiB segments, 3 old ones: at most 64 MiB.
    fn default() -> Self {
        Self {
            segment_bytes: 16 << 20,
            segments: 3,
        }
    }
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

/// One line of `dualvd ctl runs`.
pub fn list_runs(state_dir: &Path) -> Vec<Value> {
    let mut out = Vec::new();
    let Ok(entries) = fs::read_dir(state_dir.join("runs")) else {
        return out;
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    for dir in dirs {
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let metrics: Option<Value> = fs::read(dir.join("metrics.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        out.push(match metrics {
            Some(m) => json!({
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
            }),
            None => json!({
                "name": name,
                "path": dir.display().to_string(),
                "complete": false,
            }),
        });
    }
    out
}

fn csv_header() -> Vec<u8> {
    let mut v = Vec::new();
    let _ = TelemetryRecord::write_header(&mut v, true);
    v
}

/// The size-capped rolling log of the records between experiments.
struct Rolling {
    dir: PathBuf,
    limits: RollingLimits,
    file: Option<BufWriter<File>>,
    bytes: u64,
}

impl Rolling {
    fn path(&self, k: u32) -> PathBuf {
        if k == 0 {
            self.dir.join("rolling.csv")
        } else {
            self.dir.join(format!("rolling.{k}.csv"))
        }
    }

    fn open(&mut self) -> io::Result<()> {
        let path = self.path(0);
        let mut f = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)?;
        let len = f.metadata()?.len();
        if len == 0 {
            f.write_all(&csv_header())?;
        }
        self.bytes = f.metadata()?.len();
        self.file = Some(BufWriter::with_capacity(64 * 1024, f));
        Ok(())
    }

    fn rotate(&mut self) -> io::Result<()> {
        if let Some(mut f) = self.file.take() {
            f.flush()?;
        }
        if self.limits.segments == 0 {
            let _ = fs::remove_file(self.path(0));
        } else {
            let _ = fs::remove_file(self.path(self.limits.segments));
            for k in (0..self.limits.segments).rev() {
                let from = self.path(k);
                if from.exists() {
                    fs::rename(&from, self.path(k + 1))?;
                }
            }
        }
        self.open()
    }

    fn write(&mut self, r: &TelemetryRecord) -> io::Result<()> {
        if self.file.is_none() {
            self.open()?;
        }
        let mut line = Vec::with_capacity(320);
        r.write_csv(&mut line, true)?;
        if self.bytes + line.len() as u64 > self.limits.segment_bytes {
            self.rotate()?;
        }
        if let Some(f) = self.file.as_mut() {
            f.write_all(&line)?;
            self.bytes += line.len() as u64;
        }
        Ok(())
    }

    fn flush(&mut self) {
        if let Some(f) = self.file.as_mut() {
            let _ = f.flush();
        }
    }
}

/// The experiment whose telemetry is being written.
struct Open {
    id: u32,
    info: ExperimentInfo,
    telemetry: AtomicFile,
    /// telemetry.mcap and any other tap: every row of telemetry.csv goes to them too.
    taps: Taps,
    rows: u64,
    wake: LatencyHistogram,
    compute: LatencyHistogram,
    started: Instant,
    started_utc: String,
    dropped_at_start: u64,
}

/// A running recorder.
#[derive(Debug)]
pub struct RecorderHandle {
    stop: Arc<AtomicBool>,
    join: JoinHandle<RecorderReport>,
}

/// What the recorder did.
#[derive(Debug, Clone, Default)]
pub struct RecorderReport {
    pub experiments_finished: u64,
    pub rolling_rows: u64,
    pub errors: Vec<String>,
}

impl RecorderHandle {
    /// Drain what is left, finish the files, end the thread.
    pub fn stop(self) -> RecorderReport {
        self.stop.store(true, Ordering::Release);
        self.join.thread().unpark();
        self.join.join().unwrap_or_else(|_| RecorderReport {
            errors: vec!["the recorder thread panicked".into()],
            ..RecorderReport::default()
        })
    }
}

/// Starts the recorder thread on the consumer end of the control thread's record ring.
pub fn spawn_recorder(
    state_dir: &Path,
    registry: Registry,
    rx: TelemetryConsumer<ServiceRecord>,
    limits: RollingLimits,
) -> Result<RecorderHandle, RtError> {
    spawn_recorder_tapped(state_dir, registry, rx, limits, Taps::new())
}

/// [`spawn_recorder`] that also hands every CSV record (experiments and idle) to `taps`
/// (the live stream), finished when the recorder stops.
pub fn spawn_recorder_tapped(
    state_dir: &Path,
    registry: Registry,
    mut rx: TelemetryConsumer<ServiceRecord>,
    limits: RollingLimits,
    mut taps: Taps,
) -> Result<RecorderHandle, RtError> {
    let dir = state_dir.join("telemetry");
    fs::create_dir_all(&dir).map_err(|source| RtError::Io {
        path: dir.clone(),
        source,
    })?;
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = Arc::clone(&stop);
    let join = spawn_helper("dualv-recorder", SMALL_STACK, move || {
        let mut rec = Recorder {
            rolling: Rolling {
                dir,
                limits,
                file: None,
                bytes: 0,
            },
            registry,
            open: None,
            report: RecorderReport::default(),
            last_fault: 0,
        };
        let mut last_flush = Instant::now();
        loop {
            let stopping = stop2.load(Ordering::Acquire) || rx.is_abandoned();
            let mut n = 0usize;
            while let Some(r) = rx.pop() {
                n += 1;
                rec.handle(&r, rx.dropped());
                if let ServiceRecord::Cycle {
                    record, csv: true, ..
                } = &r
                {
                    taps.record(record, rx.dropped());
                }
            }
            if last_flush.elapsed() > Duration::from_secs(1) {
                rec.rolling.flush();
                last_flush = Instant::now();
            }
            if stopping {
                break;
            }
            if n == 0 {
                std::thread::park_timeout(Duration::from_millis(2));
            }
        }
        rec.finish_interrupted();
        rec.rolling.flush();
        rec.report.errors.extend(taps.finish(LogEnd::Complete));
        rec.report
    })?;
    Ok(RecorderHandle { stop, join })
}

struct Recorder {
    rolling: Rolling,
    registry: Registry,
    open: Option<Open>,
    report: RecorderReport,
    /// Fault code of the last record (a new fault is logged once).
    last_fault: u8,
}

impl Recorder {
    fn error(&mut self, what: String) {
        tracing::error!("{what}");
        self.report.errors.push(what);
    }

    fn handle(&mut self, r: &ServiceRecord, dropped: u64) {
        match r {
            ServiceRecord::Cycle {
                record,
                experiment,
                csv,
            } => {
                let new_fault = record.fault != 0 && record.fault != self.last_fault;
                self.last_fault = record.fault;
                if new_fault {
                    tracing::error!(
                        cycle = record.cycle,
                        code = record.fault,
                        "FAULT recorded in telemetry: torque zero, drives disabled"
                    );
                }
                if *experiment == 0 {
                    if *csv {
                        if let Err(e) = self.rolling.write(record) {
                            self.error(format!("rolling telemetry log: {e}"));
                        } else {
                            self.report.rolling_rows += 1;
                        }
                    }
                    return;
                }
                if self.open.as_ref().is_none_or(|o| o.id != *experiment) {
                    self.finish_interrupted();
                    self.open_experiment(*experiment, dropped, record.t_s);
                }
                if let Some(o) = self.open.as_mut() {
                    o.wake
                        .record((f64::from(record.wake_latency_us) * 1e3) as i64);
                    o.compute
                        .record((f64::from(record.compute_us) * 1e3) as i64);
                    if *csv {
                        o.taps.record(record, dropped);
                        if let Err(e) = record.write_csv(o.telemetry.writer(), true) {
                            let msg = format!("{}: telemetry.csv: {e}", o.info.dir.display());
                            self.error(msg);
                        } else {
                            o.rows += 1;
                        }
                    }
                }
            }
            ServiceRecord::End(end) => {
                if self.open.as_ref().is_none_or(|o| o.id != end.experiment) {
                    // An experiment that ended before any record reached us.
                    self.finish_interrupted();
                    self.open_experiment(end.experiment, dropped, 0.0);
                }
                if let Some(o) = self.open.take() {
                    self.finish(o, Some(end), dropped);
                }
            }
        }
    }

    /// `t_s`: the time of the experiment's first record (anchors the MCAP log times).
    fn open_experiment(&mut self, id: u32, dropped: u64, t_s: f64) {
        let info = match self.registry.lock() {
            Ok(m) => m.get(&id).cloned(),
            Err(_) => None,
        };
        let Some(info) = info else {
            self.error(format!(
                "experiment {id} is not registered: its records are lost"
            ));
            return;
        };
        let path = info.dir.join("telemetry.csv");
        match AtomicFile::create(&path) {
            Ok(mut telemetry) => {
                if let Err(e) = TelemetryRecord::write_header(telemetry.writer(), true) {
                    self.error(format!("{}: {e}", path.display()));
                }
                let mut taps = Taps::new();
                let offset_ns = if t_s.is_finite() && t_s > 0.0 {
                    (t_s * 1e9) as u64
                } else {
                    0
                };
                let ctx = RunContext {
                    source: "serve",
                    simulated: info.plant.starts_with("simulated"),
                    gain_sets: info.gain_sets.clone(),
                    start_unix_ns: crate::telemetry::mcap_file::unix_now_ns()
                        .saturating_sub(offset_ns),
                };
                if let Some(e) = McapRecording::create_into(
                    &mut taps,
                    &info.dir.join("telemetry.mcap"),
                    ctx,
                    info.mcap_metadata.clone(),
                ) {
                    self.error(format!("{}: {e}", info.dir.display()));
                }
                self.open = Some(Open {
                    id,
                    info,
                    telemetry,
                    taps,
                    rows: 0,
                    wake: LatencyHistogram::new(),
                    compute: LatencyHistogram::new(),
                    started: Instant::now(),
                    started_utc: utc_stamp(SystemTime::now()),
                    dropped_at_start: dropped,
                });
            }
            Err(e) => self.error(format!("cannot create {}: {e}", path.display())),
        }
    }

    /// An experiment whose end never came (the process is stopping): keep what there is.
    fn finish_interrupted(&mut self) {
        if let Some(o) = self.open.take() {
            self.finish(o, None, 0);
        }
    }

    fn finish(&mut self, mut o: Open, end: Option<&ExperimentEnd>, dropped: u64) {
        let dir = o.info.dir.clone();
        // As telemetry.csv: finished under its name also when the experiment's end never
        // came (the process is stopping; metrics.json says `interrupted`): it holds every
        // record that was drained.
        for p in o.taps.finish(LogEnd::Complete) {
            self.error(format!("{}: {p}", dir.display()));
        }
        let wall_s = o.started.elapsed().as_secs_f64();
        let rows = o.rows;
        if let Err(e) = o.telemetry.commit() {
            self.error(format!("{}: telemetry.csv: {e}", dir.display()));
        }
        let timing = json!({
            "rate_hz": o.info.rate_hz,
            "periods": end.map(|e| e.periods),
            "wake_latency_us": o.wake.summary(),
            "compute_us": o.compute.summary(),
            "telemetry_rows": rows,
            "telemetry_every": o.info.telemetry_every,
            "records_dropped": dropped.saturating_sub(o.dropped_at_start),
        });
        let metrics = metrics_json(&o.info, end, wall_s, &o.started_utc);
        for (name, value) in [("timing.json", timing), ("metrics.json", metrics)] {
            let bytes = serde_json::to_vec_pretty(&value).unwrap_or_default();
            if let Err(e) = write_atomic(&dir.join(name), &bytes) {
                self.error(format!("{}: {name}: {e}", dir.display()));
            }
        }
        crate::fsutil::sync_dir(&dir);
        if let Ok(mut m) = self.registry.lock() {
            m.remove(&o.id);
        }
        self.report.experiments_finished += 1;
        tracing::info!(
            "experiment {} finished ({}): {}",
            o.info.name,
            end.map_or("interrupted", |e| e.outcome.as_str()),
            dir.display()
        );
    }
}

/// `metrics.json`: `simulate`'s fields plus the outcome of the experiment.
fn metrics_json(
    info: &ExperimentInfo,
    end: Option<&ExperimentEnd>,
    wall_s: f64,
    started: &str,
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
    json!({
        "name": info.name,
        "law": info.law,
        "scenario": info.scenario,
        "gains": info.gains,
        "duration_s": e.trajectory_s,
        "rate_hz": info.rate_hz,
        "samples": e.all.samples,
        "telemetry_every": info.telemetry_every,
        "rms_exy_mm": mm(e.all.rms_exy_m),
        "rms_etheta_deg": e.all.rms_etheta_rad.to_degrees(),
        "energy_nm": e.all.energy_nm,
        "energy_summed_at_hz": info.rate_hz,
        "mean_abs_torque_nm": e.all.mean_abs_torque_nm,
        "peak_abs_torque_nm": e.all.peak_abs_torque_nm,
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
        "outcome": e.outcome.as_str(),
        "fault": e.fault.map(|f| f.to_string()),
        "periods": e.periods,
        "started_utc": started,
        "recorded": true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_stamps() {
        assert_eq!(utc_stamp(UNIX_EPOCH), "1970-01-01T00-00-00Z");
        let t = UNIX_EPOCH + Duration::from_secs(1_797_416_102);
        assert_eq!(utc_stamp(t), "2026-12-16T10-15-02Z");
    }

    #[test]
    fn the_rolling_log_stays_under_its_cap() {
        let dir = std::env::temp_dir().join(format!("dualv-rolling-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).expect("dir");
        let mut r = Rolling {
            dir: dir.clone(),
            limits: RollingLimits {
                segment_bytes: 4096,
                segments: 2,
            },
            file: None,
            bytes: 0,
        };
        for i in 0..1000 {
            r.write(&TelemetryRecord {
                cycle: i,
                ..TelemetryRecord::default()
            })
            .expect("write");
        }
        r.flush();
        let mut total = 0;
        let mut files = 0;
        for e in fs::read_dir(&dir).expect("read") {
            let e = e.expect("entry");
            total += e.metadata().expect("meta").len();
            files += 1;
        }
        assert_eq!(files, 3, "current + 2 old segments");
        assert!(total <= 3 * 4096, "{total} bytes");
        let _ = fs::remove_dir_all(&dir);
    }
}
