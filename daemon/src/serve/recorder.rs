//! The recorder thread of `dualvd serve` (SCHED_OTHER): drains the control thread's
//! record ring into the experiment in progress — its `telemetry.csv` (a
//! [`StreamFile`], the one-shot `run`'s file mechanism) and `telemetry.mcap` — and, at the
//! experiment's end, `timing.json` and `metrics.json`; between experiments into the
//! size-capped rolling log ([`super::rolling`]).
//!
//! Evidence first:
//! - every file is handed to the kernel every [`FLUSH_INTERVAL`] (the CSVs) or
//!   [`TAP_FLUSH_INTERVAL`] (the MCAP file, cut at a chunk boundary), so a SIGKILL loses
//!   at most that much;
//! - a write error is one log line for the whole failure episode (the file, the first
//!   error) and the rows after it are counted, not logged; the experiment's CSV stops at
//!   its first error and what reached it is kept as `telemetry.incomplete.csv`;
//!   `metrics.json` then says `recording-failed` with the rows written and lost, and it
//!   is written into space set aside for it when the experiment started
//!   ([`Reserve`]) so that a full disk does not take it too;
//! - the rolling log retries a failed segment once a second, once its disk has 1 MiB
//!   free, and logs one line when it writes again, with the rows lost in between;
//! - the error list kept for the exit report is bounded ([`ErrorList`]).
//!
//! Nothing here touches the control thread: the ring is its only link, and a recorder
//! that falls behind makes the ring drop routine rows (counted), never the robot wait.

use std::fs;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use serde_json::json;

use super::experiments::{
    ExperimentInfo, FileOutcome, METRICS_RESERVE_BYTES, RecordingOutcome, RecordingView, Registry,
    experiment_summary, metrics_json, utc_stamp,
};
use super::rolling::{ROLLING_RETRY, Rolling, RollingEvent, RollingLimits};
use super::status::{ExperimentEnd, ServiceRecord};
use dualv_runtime::control::TelemetryRecord;
use dualv_runtime::fsutil::{Reserve, write_atomic};
use dualv_runtime::rt::histogram::LatencyHistogram;
use dualv_runtime::rt::stream_file::{FLUSH_INTERVAL, StreamFile, TAP_FLUSH_INTERVAL, Wrote};
use dualv_runtime::rt::thread::{SMALL_STACK, spawn_helper};
use dualv_runtime::rt::{LogEnd, RtError, TelemetryConsumer};
use dualv_runtime::telemetry::{McapRecording, RecordTap, RunContext, Taps};
/// Buffer of the experiment's CSV, bytes (written out at least every [`FLUSH_INTERVAL`]).
const CSV_BUFFER_BYTES: usize = 256 * 1024;
/// Errors kept in memory for the exit report; the rest are counted.
pub const MAX_KEPT_ERRORS: usize = 32;

/// The recorder's errors for the exit report: the first [`MAX_KEPT_ERRORS`], then a
/// count (each was logged when it happened, once per failure episode).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ErrorList {
    kept: Vec<String>,
    more: u64,
}

impl ErrorList {
    pub fn push(&mut self, e: String) {
        if self.kept.len() < MAX_KEPT_ERRORS {
            self.kept.push(e);
        } else {
            self.more += 1;
        }
    }

    pub fn is_empty(&self) -> bool {
        self.kept.is_empty()
    }

    /// Errors pushed in all.
    pub fn total(&self) -> u64 {
        self.kept.len() as u64 + self.more
    }

    /// The kept errors, and a last line counting the others.
    pub fn lines(&self) -> Vec<String> {
        let mut v = self.kept.clone();
        if self.more > 0 {
            v.push(format!("… and {} more (in the log)", self.more));
        }
        v
    }

    pub fn extend(&mut self, errors: impl IntoIterator<Item = String>) {
        for e in errors {
            self.push(e);
        }
    }
}

/// What the recorder did.
#[derive(Debug, Clone, Default)]
pub struct RecorderReport {
    pub experiments_finished: u64,
    /// Experiments whose telemetry or metrics did not all reach the disk.
    pub recordings_failed: u64,
    pub rolling_rows: u64,
    pub rolling_rows_lost: u64,
    pub errors: ErrorList,
}

impl RecorderReport {
    /// Some telemetry or metrics of this session are not on disk (serve exits 4).
    pub fn evidence_lost(&self) -> bool {
        self.recordings_failed > 0 || self.rolling_rows_lost > 0 || !self.errors.is_empty()
    }
}

fn csv_header() -> Vec<u8> {
    let mut v = Vec::new();
    let _ = TelemetryRecord::write_header(&mut v, true);
    v
}

/// The experiment whose telemetry is being written.
struct Open {
    id: u32,
    info: ExperimentInfo,
    csv: Option<StreamFile>,
    /// Why there is no CSV (it could not be created), and the rows it would have had.
    csv_missing: Option<String>,
    csv_missed_rows: u64,
    csv_error_logged: bool,
    mcap: Option<McapRecording>,
    mcap_missing: Option<String>,
    mcap_error_seen: bool,
    reserve: Option<Reserve>,
    wake: LatencyHistogram,
    compute: LatencyHistogram,
    started: Instant,
    started_utc: String,
    dropped_at_start: u64,
    last_tap_flush: Instant,
}

/// A running recorder.
#[derive(Debug)]
pub struct RecorderHandle {
    stop: Arc<AtomicBool>,
    join: JoinHandle<RecorderReport>,
}

impl RecorderHandle {
    /// Drain what is left, finish the files, end the thread.
    pub fn stop(self) -> RecorderReport {
        self.stop.store(true, Ordering::Release);
        self.join.thread().unpark();
        self.join.join().unwrap_or_else(|_| {
            let mut r = RecorderReport::default();
            r.errors.push("the recorder thread panicked".into());
            r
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
            rolling: Rolling::new(dir, limits),
            registry,
            open: None,
            report: RecorderReport::default(),
            last_fault: 0,
            unregistered: None,
            line: Vec::with_capacity(512),
        };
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
                // A long backlog must not hold the flushes back.
                if n.is_multiple_of(256) {
                    rec.tick();
                }
            }
            rec.tick();
            if stopping {
                break;
            }
            if n == 0 {
                std::thread::park_timeout(Duration::from_millis(2));
            }
        }
        rec.finish_interrupted();
        rec.rolling_event(|r| r.flush(Duration::ZERO));
        if let Some(e) = rec.rolling.close_file() {
            rec.error(format!("rolling telemetry log: {e}"));
        }
        if let Some((lost, first)) = rec.rolling.episode_lost() {
            tracing::error!(
                "rolling telemetry log: still failing at exit, {lost} rows lost since: {first}"
            );
        }
        rec.report.rolling_rows = rec.rolling.rows_written;
        rec.report.rolling_rows_lost = rec.rolling.rows_lost;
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
    /// An experiment number with no registration (its records are counted, logged once).
    unregistered: Option<u32>,
    line: Vec<u8>,
}

impl Recorder {
    /// Logged once, kept for the exit report.
    fn error(&mut self, what: String) {
        tracing::error!("{what}");
        self.report.errors.push(what);
    }

    fn view(&self, f: impl FnOnce(&mut RecordingView)) {
        match self.registry.lock() {
            Ok(mut r) => f(&mut r.recording),
            Err(p) => f(&mut p.into_inner().recording),
        }
    }

    fn rolling_event(&mut self, f: impl FnOnce(&mut Rolling) -> RollingEvent) {
        match f(&mut self.rolling) {
            RollingEvent::Quiet => {}
            RollingEvent::Failed(m) => {
                self.error(format!(
                    "rolling telemetry log: {m}; the rows between experiments are counted, not written, until a write succeeds (tried again every {} s)",
                    ROLLING_RETRY.as_secs()
                ));
                self.view(|v| v.problems.push(format!("rolling telemetry log: {m}")));
            }
            RollingEvent::Recovered(m) => {
                tracing::warn!("{m}");
                self.view(|v| {
                    v.problems
                        .retain(|p| !p.starts_with("rolling telemetry log:"))
                });
            }
        }
    }

    /// The flush clock: the experiment's CSV, its MCAP file (a chunk boundary), the
    /// rolling log.
    fn tick(&mut self) {
        let mut failure = None;
        if let Some(o) = self.open.as_mut() {
            if let Some(Wrote::FirstError(m)) =
                o.csv.as_mut().map(|c| c.flush_if_older(FLUSH_INTERVAL))
            {
                failure = Some(m);
            }
            if o.last_tap_flush.elapsed() >= TAP_FLUSH_INTERVAL {
                o.last_tap_flush = Instant::now();
                if let Some(m) = o.mcap.as_mut() {
                    RecordTap::flush(m);
                }
            }
        }
        if let Some(m) = failure {
            self.csv_failed(m);
        }
        self.check_mcap();
        self.rolling_event(|r| r.flush(FLUSH_INTERVAL));
    }

    /// The experiment's CSV hit its first error: one line for the whole episode.
    fn csv_failed(&mut self, m: String) {
        let Some(o) = self.open.as_mut() else {
            return;
        };
        o.csv_error_logged = true;
        let name = o.info.name.clone();
        self.error(format!(
            "experiment {name}: {m}; the experiment goes on, its telemetry.csv stops here: the rows from now on are counted as lost and what was written is kept as telemetry.incomplete.csv (outcome recording-failed)"
        ));
        self.view(|v| v.problems.push(format!("telemetry.csv of {name}: {m}")));
    }

    /// The MCAP recording logs its own first error; the status and the report get it here.
    fn check_mcap(&mut self) {
        let Some(o) = self.open.as_mut() else {
            return;
        };
        if o.mcap_error_seen {
            return;
        }
        let Some(e) = o.mcap.as_ref().and_then(|m| m.error()) else {
            return;
        };
        o.mcap_error_seen = true;
        let line = format!("telemetry.mcap of {}: {e}", o.info.name);
        self.report.errors.push(line.clone());
        self.view(|v| v.problems.push(line));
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
                        self.rolling_event(|ro| ro.write(record));
                    }
                    return;
                }
                if self.unregistered == Some(*experiment) {
                    return;
                }
                if self.open.as_ref().is_none_or(|o| o.id != *experiment) {
                    self.finish_interrupted();
                    self.open_experiment(*experiment, dropped, record.t_s);
                }
                if *csv {
                    self.experiment_row(record, dropped);
                } else if let Some(o) = self.open.as_mut() {
                    o.wake
                        .record((f64::from(record.wake_latency_us) * 1e3) as i64);
                    o.compute
                        .record((f64::from(record.compute_us) * 1e3) as i64);
                }
            }
            ServiceRecord::End(end) => {
                if self.unregistered == Some(end.experiment) {
                    self.unregistered = None;
                    return;
                }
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

    fn experiment_row(&mut self, record: &TelemetryRecord, dropped: u64) {
        let Some(o) = self.open.as_mut() else {
            return;
        };
        o.wake
            .record((f64::from(record.wake_latency_us) * 1e3) as i64);
        o.compute
            .record((f64::from(record.compute_us) * 1e3) as i64);
        if let Some(m) = o.mcap.as_mut() {
            m.record(record, dropped);
        }
        let wrote = match o.csv.as_mut() {
            Some(csv) => {
                self.line.clear();
                let _ = record.write_csv(&mut self.line, true);
                csv.row(&self.line)
            }
            None => {
                o.csv_missed_rows += 1;
                Wrote::AfterError
            }
        };
        if let Wrote::FirstError(m) = wrote {
            self.csv_failed(m);
        }
        self.check_mcap();
    }

    /// `t_s`: the time of the experiment's first record (anchors the MCAP log times).
    fn open_experiment(&mut self, id: u32, dropped: u64, t_s: f64) {
        let info = match self.registry.lock() {
            Ok(m) => m.get(&id).cloned(),
            Err(_) => None,
        };
        let Some(info) = info else {
            self.unregistered = Some(id);
            self.error(format!(
                "experiment {id} is not registered: its records are lost"
            ));
            return;
        };
        let dir = info.dir.clone();
        let reserve = match Reserve::create(&dir.join(".reserve"), METRICS_RESERVE_BYTES) {
            Ok(r) => Some(r),
            Err(e) => {
                tracing::warn!(
                    "{}: cannot set {} kB aside for metrics.json: {e}",
                    dir.display(),
                    METRICS_RESERVE_BYTES / 1024
                );
                None
            }
        };
        let (mut csv, mut csv_missing) = (None, None);
        match StreamFile::create(&dir.join("telemetry.csv"), CSV_BUFFER_BYTES) {
            Ok(mut f) => {
                // A failure here (a full disk) is reported below, once the experiment
                // is open.
                let _ = f.header(&csv_header());
                csv = Some(f);
            }
            Err(e) => {
                let m = format!("cannot create {}: {e}", dir.join("telemetry.csv").display());
                self.error(format!(
                    "experiment {}: {m}; it goes on without its CSV",
                    info.name
                ));
                csv_missing = Some(m);
            }
        }
        let offset_ns = if t_s.is_finite() && t_s > 0.0 {
            (t_s * 1e9) as u64
        } else {
            0
        };
        let ctx = RunContext {
            source: "serve",
            simulated: info.plant.starts_with("simulated"),
            gain_sets: info.gain_sets.clone(),
            start_unix_ns: dualv_runtime::telemetry::mcap_file::unix_now_ns()
                .saturating_sub(offset_ns),
        };
        let (mut mcap, mut mcap_missing) = (None, None);
        match McapRecording::create(&dir.join("telemetry.mcap"), ctx, info.mcap_metadata.clone()) {
            Ok(m) => mcap = Some(m),
            Err(e) => {
                self.error(format!(
                    "experiment {}: {e}; it goes on without its MCAP recording",
                    info.name
                ));
                mcap_missing = Some(e);
            }
        }
        let name = info.name.clone();
        self.open = Some(Open {
            id,
            info,
            csv,
            csv_missing,
            csv_missed_rows: 0,
            csv_error_logged: false,
            mcap,
            mcap_missing,
            mcap_error_seen: false,
            reserve,
            wake: LatencyHistogram::new(),
            compute: LatencyHistogram::new(),
            started: Instant::now(),
            started_utc: utc_stamp(SystemTime::now()),
            dropped_at_start: dropped,
            last_tap_flush: Instant::now(),
        });
        // The CSV's header may already have failed (a full disk).
        if let Some(m) = self
            .open
            .as_ref()
            .and_then(|o| o.csv.as_ref())
            .and_then(|c| c.error().map(str::to_owned))
        {
            self.csv_failed(m);
        }
        self.view(|v| v.writing = Some(name));
    }

    /// An experiment whose end never came (the process is stopping): keep what there is.
    fn finish_interrupted(&mut self) {
        if let Some(o) = self.open.take() {
            self.finish(o, None, 0);
        }
    }

    /// The telemetry files, closed; what became of them.
    fn close_files(&mut self, o: &mut Open) -> RecordingOutcome {
        let file_name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned());
        let mcap = match (o.mcap.take(), o.mcap_missing.take()) {
            (Some(mut m), _) => {
                let problems = m.finish(LogEnd::Complete);
                let out = FileOutcome {
                    file: m.final_path().and_then(file_name),
                    written: m.records(),
                    lost: m.records_lost(),
                    error: m
                        .error()
                        .map(str::to_owned)
                        .or_else(|| problems.first().cloned()),
                };
                if !o.mcap_error_seen {
                    for p in problems {
                        self.error(format!("experiment {}: {p}", o.info.name));
                    }
                }
                Some(out)
            }
            (None, Some(e)) => Some(FileOutcome {
                file: None,
                error: Some(e),
                ..FileOutcome::default()
            }),
            (None, None) => None,
        };
        let csv = match o.csv.take() {
            Some(f) => {
                let end = f.finish(LogEnd::Complete);
                if let (Some(e), false) = (&end.error, o.csv_error_logged) {
                    self.error(format!(
                        "experiment {}: {e}; what was written is kept as telemetry.incomplete.csv",
                        o.info.name
                    ));
                }
                FileOutcome {
                    file: end.final_path.as_deref().and_then(file_name),
                    written: end.rows_written,
                    lost: end.rows_lost,
                    error: end.error,
                }
            }
            None => FileOutcome {
                file: None,
                written: 0,
                lost: o.csv_missed_rows,
                error: o.csv_missing.take(),
            },
        };
        RecordingOutcome { csv, mcap }
    }

    fn finish(&mut self, mut o: Open, end: Option<&ExperimentEnd>, dropped: u64) {
        let dir = o.info.dir.clone();
        let wall_s = o.started.elapsed().as_secs_f64();
        let recording = self.close_files(&mut o);
        let timing = json!({
            "rate_hz": o.info.rate_hz,
            "periods": end.map(|e| e.periods),
            "wake_latency_us": o.wake.summary(),
            "compute_us": o.compute.summary(),
            "telemetry_rows": recording.csv.written,
            "telemetry_rows_lost": recording.csv.lost,
            "telemetry_every": o.info.telemetry_every,
            "records_dropped": dropped.saturating_sub(o.dropped_at_start),
        });
        let metrics = metrics_json(&o.info, end, wall_s, &o.started_utc, &recording);
        // Into the space set aside at the start: a full disk does not take these too.
        if let Some(r) = o.reserve.take() {
            r.release();
        }
        let mut committed = true;
        for (name, value) in [("timing.json", &timing), ("metrics.json", &metrics)] {
            let bytes = serde_json::to_vec_pretty(value).unwrap_or_default();
            if let Err(e) = write_atomic(&dir.join(name), &bytes) {
                committed = false;
                self.error(format!("{}: {name}: {e}", dir.display()));
            }
        }
        dualv_runtime::fsutil::sync_dir(&dir);
        let failed = recording.failed() || !committed;
        self.report.experiments_finished += 1;
        if failed {
            self.report.recordings_failed += 1;
        }
        let summary = experiment_summary(&dir, &metrics, committed);
        let name = o.info.name.clone();
        if let Ok(mut m) = self.registry.lock() {
            m.remove(&o.id);
            let v = &mut m.recording;
            v.writing = None;
            let tag = format!(" of {name}: ");
            v.problems.retain(|p| !p.contains(&tag));
            v.last = Some(summary);
        }
        let lost = if recording.failed() {
            format!(
                "; telemetry.csv: {} rows written, {} lost ({})",
                recording.csv.written,
                recording.csv.lost,
                recording.csv.error.as_deref().unwrap_or("no CSV error")
            )
        } else {
            String::new()
        };
        tracing::info!(
            "experiment {name} finished ({}){lost}: {}",
            metrics["outcome"].as_str().unwrap_or("?"),
            dir.display()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::serve::status::Outcome;
    use dualv_runtime::rt::telemetry_ring;

    fn tmpdir(tag: &str) -> std::path::PathBuf {
        dualv_testkit::fs::fresh_dir("recorder", tag)
    }

    #[test]
    fn the_error_list_is_bounded() {
        let mut l = ErrorList::default();
        for i in 0..100_000 {
            l.push(format!("error {i}"));
        }
        assert_eq!(l.total(), 100_000);
        let lines = l.lines();
        assert_eq!(lines.len(), MAX_KEPT_ERRORS + 1);
        assert_eq!(lines[0], "error 0");
        assert!(lines[MAX_KEPT_ERRORS].contains("99968 more"), "{lines:?}");
    }

    fn info(dir: &Path) -> ExperimentInfo {
        ExperimentInfo {
            name: "exp".into(),
            dir: dir.to_owned(),
            law: "rise".into(),
            gains: "soft".into(),
            scenario: "nominal".into(),
            rate_hz: 10_000.0,
            telemetry_every: 10,
            m_tp_true: 1.0,
            i_tp_true: 0.01,
            plant: "simulated (test)",
            gain_sets: vec!["soft".into()],
            mcap_metadata: Default::default(),
        }
    }

    fn end(id: u32, samples: u64) -> ExperimentEnd {
        let all = dualv_controller::CriteriaSummary {
            samples,
            ..Default::default()
        };
        ExperimentEnd {
            experiment: id,
            outcome: Outcome::Stopped,
            fault: None,
            all,
            first: all,
            last: all,
            theta_hat: [0.0; 2],
            rise_integral_max_nm: 0.0,
            trajectory_s: 0.0,
            periods: 10,
        }
    }

    #[test]
    fn an_experiment_is_streamed_committed_and_then_shown_as_the_last_one() {
        let state = tmpdir("exp");
        let dir = state.join("runs").join("exp");
        fs::create_dir_all(&dir).expect("dir");
        let registry: Registry = Arc::default();
        registry.lock().expect("lock").insert(1, info(&dir));
        let (mut tx, rx) = telemetry_ring::<ServiceRecord>(1 << 12);
        let h = spawn_recorder(&state, Arc::clone(&registry), rx, RollingLimits::default())
            .expect("spawn");
        for i in 0..100u64 {
            assert!(tx.push(ServiceRecord::Cycle {
                record: TelemetryRecord {
                    cycle: i,
                    t_s: i as f64 * 1e-3,
                    ..TelemetryRecord::default()
                },
                experiment: 1,
                csv: true,
            }));
        }
        // Flushed on the clock, before the end: the rows are in the partial file.
        let partial = dir.join(".telemetry.csv.partial");
        let t0 = Instant::now();
        while fs::read_to_string(&partial).map_or(0, |t| t.lines().count()) < 101 {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "never flushed: {:?} {:?}",
                fs::read_dir(&dir).map(|d| d
                    .filter_map(Result::ok)
                    .map(|e| e.file_name())
                    .collect::<Vec<_>>()),
                fs::read_to_string(&partial).map(|t| t.lines().count())
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(recording_status_of(&registry)["experiment"] == "exp");
        assert!(tx.push(ServiceRecord::End(end(1, 0))));
        let t0 = Instant::now();
        while recording_status_of(&registry)["last_experiment"].is_null() {
            assert!(t0.elapsed() < Duration::from_secs(10), "never committed");
            std::thread::sleep(Duration::from_millis(5));
        }
        // Once shown as the last experiment, its files are there.
        let metrics: serde_json::Value =
            serde_json::from_slice(&fs::read(dir.join("metrics.json")).expect("metrics"))
                .expect("json");
        assert_eq!(metrics["outcome"], "stopped");
        assert_eq!(metrics["recording"]["telemetry_csv"]["rows_written"], 100);
        assert!(
            metrics["rms_exy_mm"].is_null(),
            "no trajectory sample: {metrics}"
        );
        assert!(dir.join("telemetry.csv").exists());
        assert!(dir.join("telemetry.mcap").exists());
        assert!(!dir.join(".reserve").exists());
        let status = recording_status_of(&registry);
        assert!(status["experiment"].is_null(), "{status}");
        assert_eq!(status["last_experiment"]["outcome"], "stopped");
        let report = h.stop();
        assert_eq!(report.experiments_finished, 1);
        assert!(!report.evidence_lost(), "{report:?}");
        let _ = fs::remove_dir_all(&state);
    }

    fn recording_status_of(registry: &Registry) -> serde_json::Value {
        super::super::experiments::recording_status(registry)
    }

    #[test]
    fn records_of_an_unregistered_experiment_are_one_error_not_one_per_record() {
        let state = tmpdir("unregistered");
        let registry: Registry = Arc::default();
        let (mut tx, rx) = telemetry_ring::<ServiceRecord>(1 << 12);
        let h = spawn_recorder(&state, registry, rx, RollingLimits::default()).expect("spawn");
        for i in 0..2000u64 {
            let _ = tx.push(ServiceRecord::Cycle {
                record: TelemetryRecord {
                    cycle: i,
                    ..TelemetryRecord::default()
                },
                experiment: 7,
                csv: true,
            });
        }
        drop(tx);
        let report = h.stop();
        assert_eq!(report.errors.total(), 1, "{:?}", report.errors);
        let _ = fs::remove_dir_all(&state);
    }
}
