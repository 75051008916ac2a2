//! The logger thread: drains the telemetry ring into a file through a caller-supplied
//! formatter. The file is written as `.<name>.partial` next to its final path and renamed
//! only after the last record is written, flushed and fsync'ed, so the final path never
//! holds a half-written file (a crash leaves the `.partial` behind, for post-mortems).
//!
//! The thread is SCHED_OTHER with a small stack; it polls the ring (sleeping
//! `idle_sleep` when it is empty), so the control thread never has to wake it.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use super::RtError;
use super::ring::TelemetryConsumer;
use super::stats::sync_dir;
use super::thread::{SMALL_STACK, spawn_helper};

/// Turns records into bytes.
pub trait RecordFormatter<R>: Send {
    /// Written once, first (e.g. a CSV header). Default: nothing.
    fn header(&mut self, _out: &mut dyn Write) -> io::Result<()> {
        Ok(())
    }
    /// One record (e.g. one CSV line, newline included).
    fn record(&mut self, record: &R, out: &mut dyn Write) -> io::Result<()>;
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

/// Logger settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggerConfig {
    /// Final path of the telemetry file.
    pub path: PathBuf,
    /// Sleep when the ring is empty. At 10 kHz, 2 ms is 20 records: keep the ring ≫ that.
    pub idle_sleep: Duration,
    /// Write buffer size, bytes.
    pub buffer: usize,
}

impl LoggerConfig {
    /// Defaults for `path`: 2 ms idle sleep, 256 KiB buffer.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            idle_sleep: Duration::from_millis(2),
            buffer: 256 * 1024,
        }
    }
}

/// What the logger did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoggerReport {
    /// The final file.
    pub path: PathBuf,
    /// Records written.
    pub written: u64,
    /// Records drained but not written because an earlier write failed.
    pub discarded_after_error: u64,
    /// Records the producer dropped (ring full).
    pub dropped: u64,
}

/// A running logger.
#[derive(Debug)]
pub struct LoggerHandle {
    stop: Arc<AtomicBool>,
    written: Arc<AtomicU64>,
    join: JoinHandle<Result<LoggerReport, RtError>>,
}

impl LoggerHandle {
    /// Records written so far.
    pub fn written(&self) -> u64 {
        self.written.load(Ordering::Relaxed)
    }

    /// Asks the logger to drain what is left, flush, fsync and rename; waits for it.
    /// Call after the producer is done (the control thread joined), or records pushed
    /// later are not logged.
    pub fn stop(self) -> Result<LoggerReport, RtError> {
        self.stop.store(true, Ordering::Release);
        self.join.thread().unpark();
        self.join
            .join()
            .map_err(|_| RtError::Panicked("telemetry logger".into()))?
    }
}

fn partial_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "telemetry".into());
    path.with_file_name(format!(".{name}.partial"))
}

/// Starts the logger thread. The temporary file is created here, so that a bad path fails
/// before the control loop starts.
pub fn spawn_logger<R, F>(
    cfg: LoggerConfig,
    mut rx: TelemetryConsumer<R>,
    mut fmt: F,
) -> Result<LoggerHandle, RtError>
where
    R: Copy + Send + 'static,
    F: RecordFormatter<R> + 'static,
{
    let tmp = partial_path(&cfg.path);
    let file = File::create(&tmp).map_err(|source| RtError::Io {
        path: tmp.clone(),
        source,
    })?;
    let stop = Arc::new(AtomicBool::new(false));
    let written = Arc::new(AtomicU64::new(0));
    let (stop2, written2) = (Arc::clone(&stop), Arc::clone(&written));
    let join = spawn_helper("dualv-logger", SMALL_STACK, move || {
        let io_err = |path: &Path, source| RtError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut w = BufWriter::with_capacity(cfg.buffer, file);
        let mut error: Option<io::Error> = fmt.header(&mut w).err();
        let mut n_written = 0u64;
        let mut discarded = 0u64;
        loop {
            // Read the flag before draining: whatever was pushed before it was set is drained.
            let stopping = stop2.load(Ordering::Acquire) || rx.is_abandoned();
            let mut n = 0usize;
            while let Some(r) = rx.pop() {
                n += 1;
                if error.is_none() {
                    match fmt.record(&r, &mut w) {
                        Ok(()) => n_written += 1,
                        Err(e) => error = Some(e),
                    }
                } else {
                    discarded += 1;
                }
            }
            written2.store(n_written, Ordering::Relaxed);
            if stopping {
                break;
            }
            if n == 0 {
                std::thread::park_timeout(cfg.idle_sleep);
            }
        }
        let finish = |w: BufWriter<File>| -> io::Result<()> {
            let f = w.into_inner().map_err(|e| e.into_error())?;
            f.sync_all()
        };
        match error {
            Some(e) => {
                let _ = w.flush();
                return Err(io_err(&tmp, e));
            }
            None => finish(w).map_err(|e| io_err(&tmp, e))?,
        }
        std::fs::rename(&tmp, &cfg.path).map_err(|e| io_err(&cfg.path, e))?;
        if let Some(dir) = cfg.path.parent().filter(|d| !d.as_os_str().is_empty()) {
            sync_dir(dir);
        }
        Ok(LoggerReport {
            path: cfg.path.clone(),
            written: n_written,
            discarded_after_error: discarded,
            dropped: rx.dropped(),
        })
    })?;
    Ok(LoggerHandle {
        stop,
        written,
        join,
    })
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
        let d = std::env::temp_dir().join(format!("dualv-logger-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("dir");
        d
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
        let rep = h.stop().expect("stop");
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
        drop(tx); // the logger ends by itself once the producer is gone and the ring is empty
        let t0 = std::time::Instant::now();
        while h.written() < 10 && t0.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(1));
        }
        let rep = h.stop().expect("stop");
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

    #[test]
    fn a_bad_path_fails_at_spawn() {
        let (_tx, rx) = telemetry_ring::<u32>(4);
        let fmt = fn_formatter(|r: &u32, out: &mut dyn Write| writeln!(out, "{r}"));
        let e = spawn_logger(LoggerConfig::new("/nonexistent-dir/x/t.csv"), rx, fmt)
            .expect_err("no such directory");
        assert!(e.to_string().contains("nonexistent-dir"), "{e}");
    }
}
