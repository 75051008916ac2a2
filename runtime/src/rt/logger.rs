//! The logger thread: drains the telemetry ring into a file through a caller-supplied
//! formatter. The file is a [`StreamFile`] (shared with `serve`'s recorder): written as
//! `.<name>.partial` next to its final path and renamed only after the last record is
//! written, flushed and fsync'ed, so the final path never holds a half-written file. What
//! can go wrong, and what it leaves:
//!
//! - **a crash** (SIGKILL, power loss) leaves the `.partial` behind, for post-mortems; its
//!   rows are whole (each record is formatted into a line buffer first and handed to the
//!   file in one piece), and it holds every row up to the last flush: the buffer is
//!   handed to the kernel every [`FLUSH_INTERVAL`] (50 ms), the taps (the MCAP file) are
//!   flushed every [`TAP_FLUSH_INTERVAL`]. The next run into the same folder renames it to
//!   `<stem>.interrupted-<unix time>.<ext>` instead of overwriting it;
//! - **a write error** (full disk, I/O error): logged once with the path, the records
//!   from the ones buffered at the error on are counted as `discarded_after_error` (still
//!   passed to the formatter's taps, so that a formatter that reports faults to the log
//!   keeps doing so), and, under [`TelemetryErrorPolicy::Stop`], a controlled stop is
//!   requested; at the end what was written — whole rows, exactly `written` of them — is
//!   kept as `<stem>.incomplete.<ext>`;
//! - **a control thread that panicked** ([`LogEnd::Incomplete`]): the same
//!   `<stem>.incomplete.<ext>`;
//! - **a run that never started** ([`LogEnd::Abandon`]): the temporary file is removed;
//! - **records the ring dropped** (a logger that cannot keep up): a warning at most once a
//!   second while the run goes on, with the running count.
//!
//! [`LoggerHandle::stop`] waits at most [`LoggerConfig::finish_timeout`] for the thread
//! (a hung disk must not hold the process until systemd's SIGKILL).
//!
//! The thread is SCHED_OTHER with a small stack; it polls the ring (sleeping
//! `idle_sleep` when it is empty), so the control thread never has to wake it.

use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::RtError;
use super::ring::TelemetryConsumer;
use super::signals::StopRequests;
use super::stream_file::{FLUSH_INTERVAL, StreamFile, TAP_FLUSH_INTERVAL, Wrote};
use super::thread::{SMALL_STACK, spawn_helper};
use crate::fsutil::partial_path;

/// Turns records into bytes.
pub trait RecordFormatter<R>: Send {
    /// Written once, first (e.g. a CSV header). Default: nothing.
    fn header(&mut self, _out: &mut dyn Write) -> io::Result<()> {
        Ok(())
    }
    /// One record (e.g. one CSV line, newline included).
    fn record(&mut self, record: &R, out: &mut dyn Write) -> io::Result<()>;
    /// Called right after [`record`](Self::record) with the same record (also after a
    /// write error of the file: the other consumers must not suffer from it) and the
    /// ring's running count of dropped records: where a formatter hands the records to
    /// its [`Taps`](crate::telemetry::Taps) (MCAP, live stream). Default: nothing.
    fn tap(&mut self, _record: &R, _telemetry_dropped: u64) {}
    /// The file is being finished as `end` says (the same end as the file's): finish the
    /// taps. Returns their problems, reported with the file's. Default: none.
    fn finish(&mut self, _end: LogEnd) -> Vec<String> {
        Vec::new()
    }
    /// Hand what the taps hold to the kernel (an MCAP recording closes its chunk), called
    /// every [`TAP_FLUSH_INTERVAL`]. Default: nothing.
    fn flush(&mut self) {}
}

/// A closure as a [`RecordFormatter`] (no header).
#[derive(Debug, Clone, Copy)]
pub struct FnFormatter<F>(pub F);

impl<R, F> RecordFormatter<R> for FnFormatter<F>
where
    F: FnMut(&R, &mut dyn Write) -> io::Result<()> + Send,
{
    fn record(&mut self, record: &R, out: &mut dyn Write) -> io::Result<()> {
        (self.0)(record, out)
    }
}

/// Wraps a closure `FnMut(&R, &mut dyn Write) -> io::Result<()>` as a formatter.
pub fn fn_formatter<R, F>(f: F) -> FnFormatter<F>
where
    F: FnMut(&R, &mut dyn Write) -> io::Result<()> + Send,
{
    FnFormatter(f)
}

/// What to do when the telemetry cannot be written any more (`realtime.on_telemetry_error`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TelemetryErrorPolicy {
    /// Request a controlled stop (the default: an experiment without its record is lost).
    #[default]
    Stop,
    /// Keep running; the loss is logged and in `rt-stats.json`.
    Continue,
}

/// How the file is finished when the logger stops (defined beside the file it finishes,
/// so that the stream file does not import its logger).
pub use super::stream_file::LogEnd;

/// Logger settings.
#[derive(Debug, Clone)]
pub struct LoggerConfig {
    /// Final path of the telemetry file.
    pub path: PathBuf,
    /// Sleep when the ring is empty. At 10 kHz, 2 ms is 20 records: keep the ring ≫ that.
    pub idle_sleep: Duration,
    /// Write buffer size, bytes.
    pub buffer: usize,
    pub on_error: TelemetryErrorPolicy,
    /// Where [`TelemetryErrorPolicy::Stop`] requests the controlled stop (set by
    /// `start_periodic` to the run's own counter when `None`).
    pub stop: Option<Arc<StopRequests>>,
    /// How long [`LoggerHandle::stop`] waits for the thread to finish.
    pub finish_timeout: Duration,
}

impl LoggerConfig {
    /// Defaults for `path`: 2 ms idle sleep, 256 KiB buffer, stop on a write error, 5 s to
    /// finish.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            idle_sleep: Duration::from_millis(2),
            buffer: 256 * 1024,
            on_error: TelemetryErrorPolicy::Stop,
            stop: None,
            finish_timeout: Duration::from_secs(5),
        }
    }
}

/// What the logger did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggerReport {
    /// The intended final file.
    pub path: PathBuf,
    /// Where the records are now: `path` when complete, `<stem>.incomplete.<ext>` when
    /// not, `None` when nothing was kept (abandoned, or the thread did not finish).
    pub final_path: Option<PathBuf>,
    /// Every record pushed was written and the file is under its final name.
    pub complete: bool,
    /// Records written.
    pub written: u64,
    /// Records drained but not written because an earlier write failed.
    pub discarded_after_error: u64,
    /// Records the producer dropped (ring full).
    pub dropped: u64,
    /// The first write error, with its path.
    pub error: Option<String>,
    /// The thread did not finish within [`LoggerConfig::finish_timeout`].
    pub timed_out: bool,
    /// Problems of the formatter's taps (e.g. the MCAP recording), from
    /// [`RecordFormatter::finish`].
    pub tap_problems: Vec<String>,
}

impl LoggerReport {
    /// One line per problem, for the run's report.
    pub fn problems(&self) -> Vec<String> {
        let mut p = self.tap_problems.clone();
        if self.timed_out {
            p.push(format!(
                "the telemetry logger did not finish writing {} in time (disk hung?)",
                self.path.display()
            ));
        }
        if let Some(e) = &self.error {
            p.push(format!(
                "telemetry incomplete: {e}; {} records written, {} discarded after the error{}",
                self.written,
                self.discarded_after_error,
                self.final_path
                    .as_ref()
                    .map(|f| format!(", kept as {}", f.display()))
                    .unwrap_or_default()
            ));
        }
        p
    }
}

/// A running logger.
#[derive(Debug)]
pub struct LoggerHandle {
    stop: Arc<AtomicBool>,
    end: Arc<AtomicU8>,
    written: Arc<AtomicU64>,
    path: PathBuf,
    finish_timeout: Duration,
    join: JoinHandle<LoggerReport>,
}

impl LoggerHandle {
    /// Records written so far.
    pub fn written(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// Asks the logger to drain what is left and finish the file as `end` says; waits for
    /// it at most [`LoggerConfig::finish_timeout`]. Call after the producer is done (the
    /// control thread joined), or records pushed later are not logged.
    pub fn stop(self, end: LogEnd) -> LoggerReport {
        self.end.store(end as u8, Ordering::Release);
        self.stop.store(true, Ordering::Release);
        self.join.thread().unpark();
        let deadline = Instant::now() + self.finish_timeout;
        while !self.join.is_finished() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        let timed_out = LoggerReport {
            path: self.path.clone(),
            final_path: None,
            complete: false,
            written: self.written(),
            discarded_after_error: 0,
            dropped: 0,
            error: None,
            timed_out: true,
            tap_problems: Vec::new(),
        };
        if !self.join.is_finished() {
            tracing::error!(
                "the telemetry logger did not finish within {:?}: leaving it behind",
                self.finish_timeout
            );
            return timed_out;
        }
        self.join.join().unwrap_or_else(|_| LoggerReport {
            error: Some("the telemetry logger panicked".into()),
            timed_out: false,
            ..timed_out
        })
    }
}

/// The path an incomplete telemetry file is kept under.
pub use crate::fsutil::incomplete_path;

/// Starts the logger thread. The temporary file is created here, so that a bad path fails
/// before the control loop starts.
pub fn spawn_logger<R, F>(
    cfg: LoggerConfig,
    rx: TelemetryConsumer<R>,
    fmt: F,
) -> Result<LoggerHandle, RtError>
where
    R: Copy + Send + 'static,
    F: RecordFormatter<R> + 'static,
{
    let io_err = |path: &Path, source| RtError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = StreamFile::create(&cfg.path, cfg.buffer)
        .map_err(|e| io_err(&partial_path(&cfg.path), e))?;
    let stop = Arc::new(AtomicBool::new(false));
    let end = Arc::new(AtomicU8::new(LogEnd::Complete as u8));
    let written = Arc::new(AtomicU64::new(0));
    let path = cfg.path.clone();
    let finish_timeout = cfg.finish_timeout;
    let thread = LoggerThread {
        stop: Arc::clone(&stop),
        end: Arc::clone(&end),
        written: Arc::clone(&written),
        cfg,
        rx,
        fmt,
        file,
        line: Vec::with_capacity(1024),
    };
    let join = spawn_helper("dualv-logger", SMALL_STACK, move || thread.run())?;
    Ok(LoggerHandle {
        stop,
        end,
        written,
        path,
        finish_timeout,
        join,
    })
}

/// The logger thread: the ring's consumer, the formatter (CSV row and taps), the file,
/// and the flags it shares with its [`LoggerHandle`].
struct LoggerThread<R, F> {
    cfg: LoggerConfig,
    rx: TelemetryConsumer<R>,
    fmt: F,
    file: StreamFile,
    stop: Arc<AtomicBool>,
    end: Arc<AtomicU8>,
    written: Arc<AtomicU64>,
    /// The row being formatted (reused: no allocation per row).
    line: Vec<u8>,
}

impl<R: Copy + Send, F: RecordFormatter<R>> LoggerThread<R, F> {
    /// The file's first error, once: log it and apply the policy.
    fn on_first_error(cfg: &LoggerConfig, m: &str) {
        tracing::error!(
            "telemetry: {m}; {}",
            match cfg.on_error {
                TelemetryErrorPolicy::Stop =>
                    "requesting a controlled stop (realtime.on_telemetry_error = \"stop\")",
                TelemetryErrorPolicy::Continue =>
                    "the run goes on without telemetry (realtime.on_telemetry_error = \"continue\")",
            }
        );
        if cfg.on_error == TelemetryErrorPolicy::Stop
            && let Some(s) = &cfg.stop
        {
            s.request_controlled();
        }
    }

    fn check(&self, w: Wrote) {
        if let Wrote::FirstError(m) = w {
            Self::on_first_error(&self.cfg, &m);
        }
    }

    /// The header, then rows until stopped, then the file finished as the handle says.
    fn run(mut self) -> LoggerReport {
        let w = match self.fmt.header(&mut self.line) {
            Ok(()) => self.file.header(&self.line),
            Err(e) => self.file.lose_row(&e),
        };
        self.check(w);
        let mut reported_drops = 0u64;
        let mut next_drop_warning = Instant::now();
        let mut last_tap_flush = Instant::now();
        loop {
            // Read the flag before draining: whatever was pushed before it was set is drained.
            // An abandoned ring alone does not end the thread: only `stop` says how the file
            // is to be finished (a producer that died in a panic abandons it too).
            let stopping = self.stop.load(Ordering::Acquire);
            let n = self.drain();
            let w = self.file.flush_if_older(FLUSH_INTERVAL);
            self.check(w);
            if last_tap_flush.elapsed() >= TAP_FLUSH_INTERVAL {
                self.fmt.flush();
                last_tap_flush = Instant::now();
            }
            self.written
                .store(self.file.rows_accepted(), Ordering::Relaxed);
            let dropped = self.rx.dropped();
            if dropped > reported_drops && Instant::now() >= next_drop_warning {
                tracing::warn!(
                    "telemetry: {dropped} records dropped so far ({} since the last warning): the logger cannot keep up with the ring; faults and state changes are kept",
                    dropped - reported_drops
                );
                reported_drops = dropped;
                next_drop_warning = Instant::now() + Duration::from_secs(1);
            }
            if stopping {
                break;
            }
            if n == 0 {
                std::thread::park_timeout(self.cfg.idle_sleep);
            }
        }
        self.finish()
    }

    /// Every record in the ring formatted and written, one whole row per call (a flush
    /// never splits a row); returns how many.
    fn drain(&mut self) -> usize {
        let mut n = 0usize;
        while let Some(r) = self.rx.pop() {
            n += 1;
            self.line.clear();
            let formatted = self.fmt.record(&r, &mut self.line);
            self.fmt.tap(&r, self.rx.dropped());
            let w = match formatted {
                Ok(()) => self.file.row(&self.line),
                Err(e) => self.file.lose_row(&e),
            };
            self.check(w);
            if n.is_multiple_of(256) {
                let w = self.file.flush_if_older(FLUSH_INTERVAL);
                self.check(w);
            }
        }
        n
    }

    /// The taps and the file ended as the handle said (complete, incomplete, abandoned).
    fn finish(mut self) -> LoggerReport {
        let end = match self.end.load(Ordering::Acquire) {
            0 => LogEnd::Complete,
            1 => LogEnd::Incomplete,
            _ => LogEnd::Abandon,
        };
        let dropped = self.rx.dropped();
        // The taps end as the file does, whatever becomes of the file.
        let tap_problems = self.fmt.finish(end);
        for p in &tap_problems {
            tracing::error!("telemetry: {p}");
        }
        let had_error = self.file.error().is_some();
        let ended = self.file.finish(end);
        if !had_error && let Some(e) = &ended.error {
            Self::on_first_error(&self.cfg, e);
        }
        LoggerReport {
            path: self.cfg.path.clone(),
            final_path: ended.final_path,
            complete: ended.complete,
            written: ended.rows_written,
            discarded_after_error: ended.rows_lost,
            dropped,
            error: ended.error,
            timed_out: false,
            tap_problems,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::ring::telemetry_ring;
    use super::*;

    struct Csv;
    impl RecordFormatter<(u64, f64)> for Csv {
        fn header(&mut self, out: &mut dyn Write) -> io::Result<()> {
            writeln!(out, "cycle,value")
        }
        fn record(&mut self, r: &(u64, f64), out: &mut dyn Write) -> io::Result<()> {
            writeln!(out, "{},{}", r.0, r.1)
        }
    }

    fn tmpdir(tag: &str) -> PathBuf {
        dualv_testkit::fs::fresh_dir("logger", tag)
    }

    #[test]
    fn drains_everything_then_renames() {
        let dir = tmpdir("all");
        let path = dir.join("telemetry.csv");
        let (mut tx, rx) = telemetry_ring::<(u64, f64)>(1 << 16);
        let h = spawn_logger(LoggerConfig::new(&path), rx, Csv).expect("spawn");
        assert!(dir.join(".telemetry.csv.partial").exists());
        assert!(!path.exists());
        for i in 0..50_000u64 {
            assert!(tx.push((i, i as f64 * 0.5)));
        }
        let rep = h.stop(LogEnd::Complete);
        assert_eq!(rep.written, 50_000);
        assert_eq!(rep.dropped, 0);
        let text = std::fs::read_to_string(&path).expect("read");
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 50_001);
        assert_eq!(lines[0], "cycle,value");
        assert_eq!(lines[50_000], "49999,24999.5");
        assert!(text.ends_with('\n'));
        assert!(!dir.join(".telemetry.csv.partial").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn closure_formatter_and_abandoned_producer() {
        let dir = tmpdir("fn");
        let path = dir.join("t.txt");
        let (mut tx, rx) = telemetry_ring::<u32>(64);
        let fmt = fn_formatter(|r: &u32, out: &mut dyn Write| writeln!(out, "{r}"));
        let h = spawn_logger(LoggerConfig::new(&path), rx, fmt).expect("spawn");
        for i in 0..10 {
            tx.push(i);
        }
        drop(tx); // the logger drains what the producer left, then waits for `stop`
        let t0 = std::time::Instant::now();
        while h.written() < 10 && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(1));
        }
        let rep = h.stop(LogEnd::Complete);
        assert_eq!(rep.written, 10);
        assert_eq!(
            std::fs::read_to_string(&path)
                .expect("read")
                .lines()
                .count(),
            10
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Fails every record from the `fail_at`-th on (as a full disk would).
    struct FailingCsv {
        n: u64,
        fail_at: u64,
    }
    impl RecordFormatter<(u64, f64)> for FailingCsv {
        fn record(&mut self, r: &(u64, f64), out: &mut dyn Write) -> io::Result<()> {
            self.n += 1;
            if self.n >= self.fail_at {
                return Err(io::Error::other("No space left on device (simulated)"));
            }
            writeln!(out, "{},{}", r.0, r.1)
        }
    }

    #[test]
    fn a_write_error_keeps_what_was_written_as_incomplete_and_requests_a_stop() {
        let dir = tmpdir("err");
        let path = dir.join("telemetry.csv");
        let stop = StopRequests::new();
        let mut cfg = LoggerConfig::new(&path);
        cfg.stop = Some(Arc::clone(&stop));
        let (mut tx, rx) = telemetry_ring::<(u64, f64)>(1024);
        let h = spawn_logger(cfg, rx, FailingCsv { n: 0, fail_at: 101 }).expect("spawn");
        for i in 0..300u64 {
            assert!(tx.push((i, 0.0)));
        }
        drop(tx);
        let rep = h.stop(LogEnd::Complete);
        assert!(!rep.complete);
        assert_eq!(rep.written, 100);
        assert_eq!(rep.discarded_after_error, 200);
        assert!(
            rep.error.as_deref().is_some_and(|e| e.contains("No space")),
            "{rep:?}"
        );
        assert_eq!(stop.count(), 1, "a controlled stop was requested, once");
        assert!(!path.exists(), "never under the complete name");
        let kept = dir.join("telemetry.incomplete.csv");
        assert_eq!(rep.final_path.as_deref(), Some(kept.as_path()));
        assert_eq!(
            std::fs::read_to_string(&kept)
                .expect("kept")
                .lines()
                .count(),
            100
        );
        assert!(!rep.problems().is_empty());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_earlier_runs_partial_file_is_kept_not_truncated() {
        let dir = tmpdir("evidence");
        let path = dir.join("telemetry.csv");
        std::fs::write(dir.join(".telemetry.csv.partial"), "cycle,value\n1,2\n").expect("old");
        let (tx, rx) = telemetry_ring::<(u64, f64)>(16);
        let h = spawn_logger(LoggerConfig::new(&path), rx, Csv).expect("spawn");
        drop(tx);
        let _ = h.stop(LogEnd::Complete);
        let kept: Vec<_> = std::fs::read_dir(&dir)
            .expect("dir")
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("telemetry.interrupted-") && n.ends_with(".csv"))
            .collect();
        assert_eq!(kept.len(), 1, "{kept:?}");
        assert_eq!(
            std::fs::read_to_string(dir.join(&kept[0])).expect("kept"),
            "cycle,value\n1,2\n"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Counts what reaches the tap hooks.
    struct Tapping {
        tapped: Arc<AtomicU64>,
        ended: Arc<AtomicU8>,
    }
    impl RecordFormatter<(u64, f64)> for Tapping {
        fn record(&mut self, r: &(u64, f64), out: &mut dyn Write) -> io::Result<()> {
            writeln!(out, "{}", r.0)
        }
        fn tap(&mut self, _r: &(u64, f64), _dropped: u64) {
            self.tapped.fetch_add(1, Ordering::Relaxed);
        }
        fn finish(&mut self, end: LogEnd) -> Vec<String> {
            self.ended.store(end as u8 + 10, Ordering::Relaxed);
            vec!["tap problem (test)".into()]
        }
    }

    #[test]
    fn every_record_reaches_the_taps_which_end_as_the_file_does() {
        let dir = tmpdir("taps");
        let path = dir.join("telemetry.csv");
        let (tapped, ended) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU8::new(0)));
        let fmt = Tapping {
            tapped: Arc::clone(&tapped),
            ended: Arc::clone(&ended),
        };
        let (mut tx, rx) = telemetry_ring::<(u64, f64)>(1024);
        let h = spawn_logger(LoggerConfig::new(&path), rx, fmt).expect("spawn");
        for i in 0..500u64 {
            assert!(tx.push((i, 0.0)));
        }
        drop(tx);
        let rep = h.stop(LogEnd::Incomplete);
        assert_eq!(rep.written, 500);
        assert_eq!(tapped.load(Ordering::Relaxed), 500);
        assert_eq!(ended.load(Ordering::Relaxed), LogEnd::Incomplete as u8 + 10);
        assert_eq!(rep.tap_problems, ["tap problem (test)"]);
        assert!(rep.problems().iter().any(|p| p == "tap problem (test)"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_abandoned_log_leaves_no_file() {
        let dir = tmpdir("abandon");
        let path = dir.join("telemetry.csv");
        let (_tx, rx) = telemetry_ring::<(u64, f64)>(16);
        let h = spawn_logger(LoggerConfig::new(&path), rx, Csv).expect("spawn");
        let rep = h.stop(LogEnd::Abandon);
        assert_eq!(rep.final_path, None);
        assert_eq!(std::fs::read_dir(&dir).expect("dir").count(), 0);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_bad_path_fails_at_spawn() {
        let (_tx, rx) = telemetry_ring::<u32>(4);
        let fmt = fn_formatter(|r: &u32, out: &mut dyn Write| writeln!(out, "{r}"));
        let e = spawn_logger(LoggerConfig::new("/nonexistent-dir/x/t.csv"), rx, fmt)
            .expect_err("no such directory");
        assert!(e.to_string().contains("nonexistent-dir"), "{e}");
    }
}
