//! The rolling log of `dualvd serve`: the records between experiments (one every
//! `telemetry_every` periods, every switch and every stop period) in
//! `STATE_DIR/telemetry/rolling.csv`, rotated at `segment_bytes` to `rolling.1.csv` … and
//! the oldest beyond `segments` deleted, so never an unbounded file. Written by the
//! recorder thread through a [`RowFile`] (whole rows, exact counts). A failed write
//! starts a failure episode: the rows are counted, not written, the segment is tried
//! again once a second once its disk has 1 MiB free, and the episode's start and end
//! are one event each for the log.

use std::fs::{self, OpenOptions};
use std::io;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use dualv_runtime::control::TelemetryRecord;
use dualv_runtime::rt::stream_file::{RowFile, Wrote};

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

/// How long a failed rolling-log segment rests before it is tried again.
pub(super) const ROLLING_RETRY: Duration = Duration::from_secs(1);
/// Free space the rolling log's disk must have before a failed log is tried again.
const ROLLING_RESUME_FREE_BYTES: u64 = 1 << 20;

fn csv_header() -> Vec<u8> {
    let mut v = Vec::new();
    let _ = TelemetryRecord::write_header(&mut v, true);
    v
}

/// A failure episode of the rolling log.
#[derive(Debug)]
struct Episode {
    first_error: String,
    since: Instant,
    lost: u64,
}

/// What a rolling-log write says to the log (one line per episode start and end).
#[derive(Debug, PartialEq, Eq)]
pub(super) enum RollingEvent {
    Quiet,
    Failed(String),
    Recovered(String),
}

/// The size-capped rolling log of the records between experiments.
pub(super) struct Rolling {
    dir: PathBuf,
    limits: RollingLimits,
    file: Option<RowFile>,
    failing: Option<Episode>,
    retry_at: Instant,
    line: Vec<u8>,
    pub(super) rows_written: u64,
    pub(super) rows_lost: u64,
}

impl Rolling {
    pub(super) fn new(dir: PathBuf, limits: RollingLimits) -> Self {
        Self {
            dir,
            limits,
            file: None,
            failing: None,
            retry_at: Instant::now(),
            line: Vec::with_capacity(512),
            rows_written: 0,
            rows_lost: 0,
        }
    }

    fn path(&self, k: u32) -> PathBuf {
        if k == 0 {
            self.dir.join("rolling.csv")
        } else {
            self.dir.join(format!("rolling.{k}.csv"))
        }
    }

    /// Appends to `rolling.csv` (after the whole rows already in it).
    fn open(&mut self) -> Result<(), String> {
        let path = self.path(0);
        let named = |e: io::Error| format!("cannot open {}: {e}", path.display());
        let f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(named)?;
        let len = f.metadata().map_err(named)?.len();
        let mut rows = RowFile::new(f, &path, len, 64 * 1024);
        if len == 0
            && let Wrote::FirstError(m) = rows.header(&csv_header())
        {
            return Err(m);
        }
        self.file = Some(rows);
        Ok(())
    }

    pub(super) fn close_file(&mut self) -> Option<String> {
        let mut f = self.file.take()?;
        let e = f.close();
        self.rows_written += f.rows_written();
        self.rows_lost += f.rows_lost();
        e
    }

    fn rotate(&mut self) -> Result<(), String> {
        if let Some(e) = self.close_file() {
            return Err(e);
        }
        if self.limits.segments == 0 {
            let _ = fs::remove_file(self.path(0));
        } else {
            let _ = fs::remove_file(self.path(self.limits.segments));
            for k in (0..self.limits.segments).rev() {
                let from = self.path(k);
                if from.exists() {
                    fs::rename(&from, self.path(k + 1))
                        .map_err(|e| format!("cannot rotate {}: {e}", from.display()))?;
                }
            }
        }
        self.open()
    }

    /// `Err((why, counted))`: `counted` when the row is already among the file's lost
    /// rows (it reached the file's buffer before the write failed).
    fn try_write(&mut self) -> Result<(), (String, bool)> {
        if self.file.is_none() {
            self.open().map_err(|m| (m, false))?;
        }
        let full = self
            .file
            .as_ref()
            .is_some_and(|f| f.bytes() + self.line.len() as u64 > self.limits.segment_bytes);
        if full {
            self.rotate().map_err(|m| (m, false))?;
        }
        match self.file.as_mut().map(|f| f.row(&self.line)) {
            Some(Wrote::Ok) | None => Ok(()),
            Some(Wrote::FirstError(m)) => Err((m, true)),
            Some(Wrote::AfterError) => Err(("the rolling log had failed".into(), true)),
        }
    }

    /// The file failed with `m`: drop it (it was cut back to its last whole row), count
    /// what it lost, rest until the retry; the episode's first failure is returned.
    /// `lost_before`: rows lost before this failure.
    fn failed(&mut self, m: String, lost_before: u64) -> RollingEvent {
        let _ = self.close_file();
        self.retry_at = Instant::now() + ROLLING_RETRY;
        if self.failing.is_some() {
            return RollingEvent::Quiet;
        }
        self.failing = Some(Episode {
            first_error: m.clone(),
            since: Instant::now(),
            lost: lost_before,
        });
        RollingEvent::Failed(m)
    }

    fn recovered(&mut self) -> RollingEvent {
        match self.failing.take() {
            None => RollingEvent::Quiet,
            Some(ep) => RollingEvent::Recovered(format!(
                "rolling telemetry log: writing again after {} rows lost in {:.1} s (since: {})",
                self.rows_lost - ep.lost,
                ep.since.elapsed().as_secs_f64(),
                ep.first_error
            )),
        }
    }

    pub(super) fn write(&mut self, r: &TelemetryRecord) -> RollingEvent {
        let retrying = self.failing.is_some();
        if retrying && Instant::now() < self.retry_at {
            self.rows_lost += 1;
            return RollingEvent::Quiet;
        }
        // Not on a disk that is still (nearly) full: a row squeezed into the last page
        // would end the episode only for the next flush to start another.
        if retrying
            && dualv_runtime::fsutil::free_bytes(&self.dir)
                .is_ok_and(|f| f < ROLLING_RESUME_FREE_BYTES)
        {
            self.rows_lost += 1;
            self.retry_at = Instant::now() + ROLLING_RETRY;
            return RollingEvent::Quiet;
        }
        let before = self.rows_lost;
        self.line.clear();
        let _ = r.write_csv(&mut self.line, true);
        let mut wrote = self.try_write();
        // Written again only once a row has reached the file, not just its buffer.
        if retrying
            && wrote.is_ok()
            && let Some(Wrote::FirstError(m)) = self.file.as_mut().map(RowFile::flush)
        {
            wrote = Err((m, true));
        }
        match wrote {
            Ok(()) => self.recovered(),
            Err((m, counted)) => {
                if !counted {
                    self.rows_lost += 1;
                }
                self.failed(m, before)
            }
        }
    }

    pub(super) fn flush(&mut self, interval: Duration) -> RollingEvent {
        let before = self.rows_lost;
        match self.file.as_mut().map(|f| f.flush_if_older(interval)) {
            Some(Wrote::FirstError(m)) => self.failed(m, before),
            _ => RollingEvent::Quiet,
        }
    }

    /// Rows lost in the failure episode in progress.
    pub(super) fn episode_lost(&self) -> Option<(u64, &str)> {
        self.failing
            .as_ref()
            .map(|ep| (self.rows_lost - ep.lost, ep.first_error.as_str()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(tag: &str) -> PathBuf {
        dualv_testkit::fs::fresh_dir("rolling", tag)
    }

    #[test]
    fn the_rolling_log_stays_under_its_cap() {
        let dir = tmpdir("cap");
        let mut r = Rolling::new(
            dir.clone(),
            RollingLimits {
                segment_bytes: 4096,
                segments: 2,
            },
        );
        for i in 0..1000 {
            let ev = r.write(&TelemetryRecord {
                cycle: i,
                ..TelemetryRecord::default()
            });
            assert_eq!(ev, RollingEvent::Quiet);
        }
        let _ = r.close_file();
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

    #[test]
    fn a_rolling_log_that_cannot_be_written_is_one_episode_not_one_error_per_row() {
        let dir = tmpdir("rolling-gone");
        // The log's folder is a file: every open fails.
        let blocked = dir.join("telemetry");
        fs::write(&blocked, "not a folder").expect("file");
        let mut r = Rolling::new(blocked.clone(), RollingLimits::default());
        let mut failed = 0;
        for i in 0..5000 {
            match r.write(&TelemetryRecord {
                cycle: i,
                ..TelemetryRecord::default()
            }) {
                RollingEvent::Failed(_) => failed += 1,
                RollingEvent::Recovered(_) => panic!("cannot recover"),
                RollingEvent::Quiet => {}
            }
        }
        assert_eq!(failed, 1, "one line for the episode");
        assert_eq!(r.rows_lost, 5000);
        assert_eq!(r.episode_lost().map(|e| e.0), Some(5000));
        // The folder comes back: the next try after the rest writes and says so, once.
        fs::remove_file(&blocked).expect("rm");
        fs::create_dir_all(&blocked).expect("dir");
        r.retry_at = Instant::now();
        let ev = r.write(&TelemetryRecord::default());
        match ev {
            RollingEvent::Recovered(m) => assert!(m.contains("5000 rows lost"), "{m}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(r.write(&TelemetryRecord::default()), RollingEvent::Quiet);
        let _ = fs::remove_dir_all(&dir);
    }
}
