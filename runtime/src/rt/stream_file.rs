//! A streamed telemetry file, as the real-time logger (`dualvd run`) and the service's
//! recorder (`dualvd serve`) both write it: under `.<name>.partial` next to its final path,
//! renamed at the end to the final name when everything reached it, or to
//! `<stem>.incomplete.<ext>` when something was lost. One implementation for both, so a
//! full disk leaves the same evidence whichever command was running.
//!
//! - **Whole rows, exact counts.** Rows are collected in a buffer of whole rows and
//!   written with `write(2)`; when a write fails part-way (a full disk) the file is cut
//!   back to the last whole row that reached it, so an incomplete file never ends in half
//!   a row and [`StreamEnd::rows_written`] is exactly the number of rows in it.
//! - **First error latched.** After the first failure nothing more is written to the
//!   file (a CSV with a hole in the middle would be worse than one that stops); the rows
//!   that follow are counted as lost. The caller learns of the failure once
//!   ([`Wrote::FirstError`]), which is where it logs it: one line per episode, never one
//!   per row.
//! - **Flushed on a clock.** [`StreamFile::flush_if_older`] hands the buffer to the
//!   kernel at most every interval, so a SIGKILL loses at most that interval of rows
//!   (plus what was still in the record ring). Not fsync'ed until the end: a power loss
//!   can lose what the page cache had not written back.
//! - **A crash** leaves the `.partial` with whole rows; the next writer of the same path
//!   moves it aside to `<stem>.interrupted-<unix time>.<ext>` ([`keep_earlier_partial`]).

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::fsutil::{
    create_exclusive, incomplete_path, keep_earlier_partial, partial_path, sync_dir,
};

/// How often the writer threads hand a streamed CSV's buffer to the kernel: a SIGKILL
/// loses at most this much of it (plus the records still in the ring, a few ms).
pub const FLUSH_INTERVAL: Duration = Duration::from_millis(50);

/// How often the taps (the MCAP recording) are flushed: an MCAP file can only be cut at a
/// chunk boundary, so each flush closes the chunk being written; a SIGKILL loses at most
/// this much of the MCAP recording.
pub const TAP_FLUSH_INTERVAL: Duration = Duration::from_millis(100);

/// How a stream file is finished when its writer stops.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum LogEnd {
    /// Everything was logged: rename to the final name (unless a write failed).
    Complete = 0,
    /// The producer died (panic): keep what was written as `<stem>.incomplete.<ext>`.
    Incomplete = 1,
    /// Nothing ran: remove the temporary file.
    Abandon = 2,
}

/// What a write or flush did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Wrote {
    /// Buffered or written.
    Ok,
    /// This call hit the file's first error (the message names the file): log it now.
    FirstError(String),
    /// The file had already failed: the row was counted as lost.
    AfterError,
}

/// How a [`StreamFile`] ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamEnd {
    /// Where the rows are now: the final path when complete, `<stem>.incomplete.<ext>`
    /// when not, the `.partial` when even the rename failed; `None` when abandoned.
    pub final_path: Option<PathBuf>,
    /// Every row reached the file and it is under its final name.
    pub complete: bool,
    /// Rows in the file (the header not counted).
    pub rows_written: u64,
    /// Rows handed over that are not in the file (buffered at the error, or after it).
    pub rows_lost: u64,
    /// The first error, naming the file.
    pub error: Option<String>,
}

/// An open file taking whole rows: the buffer, the exact counts and the latched first
/// error of a [`StreamFile`], without its naming (the rolling log appends to its segments
/// through it).
#[derive(Debug)]
pub struct RowFile {
    /// Named in error messages.
    label: PathBuf,
    file: Option<File>,
    buf: Vec<u8>,
    buf_rows: u64,
    /// Newlines in the buffer that are not rows (a header not yet written).
    buf_other_newlines: u64,
    capacity: usize,
    on_disk_bytes: u64,
    rows_written: u64,
    rows_lost: u64,
    error: Option<String>,
    last_flush: Instant,
}

impl RowFile {
    /// Rows go after the `existing_bytes` already in `file` (opened for writing at its
    /// end); `label` names it in errors; `capacity`: bytes buffered before a write.
    pub fn new(file: File, label: &Path, existing_bytes: u64, capacity: usize) -> Self {
        let capacity = capacity.max(4096);
        Self {
            label: label.to_owned(),
            file: Some(file),
            buf: Vec::with_capacity(capacity + 1024),
            buf_rows: 0,
            buf_other_newlines: 0,
            capacity,
            on_disk_bytes: existing_bytes,
            rows_written: 0,
            rows_lost: 0,
            error: None,
            last_flush: Instant::now(),
        }
    }

    /// Bytes in the file plus those buffered.
    pub fn bytes(&self) -> u64 {
        self.on_disk_bytes + self.buf.len() as u64
    }

    /// The first error, if any.
    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// Rows accepted so far: in the file or in the buffer (not the lost ones).
    pub fn rows_accepted(&self) -> u64 {
        self.rows_written + self.buf_rows
    }

    /// Rows in the file.
    pub fn rows_written(&self) -> u64 {
        self.rows_written
    }

    /// Rows lost so far.
    pub fn rows_lost(&self) -> u64 {
        self.rows_lost
    }

    /// Bytes that are not rows (a header), written at once: a file that cannot take its
    /// header fails before its first row.
    pub fn header(&mut self, bytes: &[u8]) -> Wrote {
        if self.error.is_some() {
            return Wrote::AfterError;
        }
        self.buf.extend_from_slice(bytes);
        self.buf_other_newlines += bytes.iter().filter(|b| **b == b'\n').count() as u64;
        self.flush()
    }

    /// One whole row (newline included).
    pub fn row(&mut self, line: &[u8]) -> Wrote {
        if self.error.is_some() {
            self.rows_lost += 1;
            return Wrote::AfterError;
        }
        self.buf.extend_from_slice(line);
        self.buf_rows += 1;
        if self.buf.len() >= self.capacity {
            return self.flush();
        }
        Wrote::Ok
    }

    /// A row that could not be produced (its formatter failed): latches `e` as the
    /// file's error if it is the first, and counts the row as lost. The rows before it
    /// are still written.
    pub fn lose_row(&mut self, e: &io::Error) -> Wrote {
        if self.error.is_some() {
            self.rows_lost += 1;
            return Wrote::AfterError;
        }
        let flushed = self.flush();
        self.rows_lost += 1;
        match flushed {
            Wrote::FirstError(m) => Wrote::FirstError(m),
            Wrote::Ok | Wrote::AfterError => self.latch(e),
        }
    }

    fn latch(&mut self, e: &io::Error) -> Wrote {
        if self.error.is_some() {
            return Wrote::AfterError;
        }
        let m = format!("cannot write {}: {e}", self.label.display());
        self.error = Some(m.clone());
        self.rows_lost += self.buf_rows;
        self.buf_rows = 0;
        self.buf_other_newlines = 0;
        self.buf.clear();
        Wrote::FirstError(m)
    }

    /// Writes the buffer out (no fsync).
    pub fn flush(&mut self) -> Wrote {
        self.last_flush = Instant::now();
        if self.error.is_some() {
            return Wrote::AfterError;
        }
        if self.buf.is_empty() {
            return Wrote::Ok;
        }
        let Some(file) = self.file.as_mut() else {
            return Wrote::Ok;
        };
        let mut done = 0usize;
        let failure = loop {
            if done == self.buf.len() {
                break None;
            }
            match file.write(&self.buf[done..]) {
                Ok(0) => break Some(io::Error::from(io::ErrorKind::WriteZero)),
                Ok(n) => done += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => break Some(e),
            }
        };
        match failure {
            None => {
                self.on_disk_bytes += done as u64;
                self.rows_written += self.buf_rows;
                self.buf_rows = 0;
                self.buf_other_newlines = 0;
                self.buf.clear();
                Wrote::Ok
            }
            Some(e) => {
                // Keep the whole rows that reached the file; cut off a partial one.
                let whole = self.buf[..done]
                    .iter()
                    .rposition(|b| *b == b'\n')
                    .map_or(0, |i| i + 1);
                let newlines = self.buf[..whole].iter().filter(|b| **b == b'\n').count() as u64;
                // A header still in the buffer has newlines but is not a row.
                let rows_in = newlines
                    .saturating_sub(self.buf_other_newlines)
                    .min(self.buf_rows);
                if whole < done {
                    let _ = file.set_len(self.on_disk_bytes + whole as u64);
                }
                self.on_disk_bytes += whole as u64;
                self.rows_written += rows_in;
                self.buf_rows -= rows_in;
                self.latch(&e)
            }
        }
    }

    /// [`flush`](Self::flush) if the last one is `interval` old or more.
    pub fn flush_if_older(&mut self, interval: Duration) -> Wrote {
        if self.last_flush.elapsed() >= interval {
            self.flush()
        } else {
            Wrote::Ok
        }
    }

    /// Flushes, fsyncs and closes the file; returns the first error, if any.
    pub fn close(&mut self) -> Option<String> {
        let _ = self.flush();
        if let Some(f) = self.file.take()
            && let Err(e) = f.sync_all()
        {
            let _ = self.latch(&e);
        }
        self.error.clone()
    }

    /// Drops the buffer and closes the file without writing (abandoned).
    fn discard(&mut self) {
        self.rows_lost += self.buf_rows;
        self.buf_rows = 0;
        self.buf.clear();
        drop(self.file.take());
    }
}

/// See the module documentation.
#[derive(Debug)]
pub struct StreamFile {
    path: PathBuf,
    tmp: PathBuf,
    rows: RowFile,
}

impl StreamFile {
    /// Starts `path` as its `.partial` (created exclusively, after moving a crashed
    /// writer's leftover aside). `capacity`: bytes buffered before a write is forced.
    pub fn create(path: &Path, capacity: usize) -> io::Result<Self> {
        keep_earlier_partial(path)?;
        let tmp = partial_path(path);
        let file = create_exclusive(&tmp)?;
        Ok(Self {
            path: path.to_owned(),
            rows: RowFile::new(file, &tmp, 0, capacity),
            tmp,
        })
    }

    /// The temporary file being written.
    pub fn partial_path(&self) -> &Path {
        &self.tmp
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The first error, if any.
    pub fn error(&self) -> Option<&str> {
        self.rows.error()
    }

    /// Rows accepted so far: in the file or in the buffer (not the lost ones).
    pub fn rows_accepted(&self) -> u64 {
        self.rows.rows_accepted()
    }

    /// Rows lost so far.
    pub fn rows_lost(&self) -> u64 {
        self.rows.rows_lost()
    }

    /// See [`RowFile::header`].
    pub fn header(&mut self, bytes: &[u8]) -> Wrote {
        self.rows.header(bytes)
    }

    /// See [`RowFile::row`].
    pub fn row(&mut self, line: &[u8]) -> Wrote {
        self.rows.row(line)
    }

    /// See [`RowFile::lose_row`].
    pub fn lose_row(&mut self, e: &io::Error) -> Wrote {
        self.rows.lose_row(e)
    }

    /// See [`RowFile::flush`].
    pub fn flush(&mut self) -> Wrote {
        self.rows.flush()
    }

    /// See [`RowFile::flush_if_older`].
    pub fn flush_if_older(&mut self, interval: Duration) -> Wrote {
        self.rows.flush_if_older(interval)
    }

    /// Ends the file as `end` says: `Abandon` removes it; otherwise what reached it is
    /// flushed, fsync'ed and renamed — to the final name only if `end` is `Complete` and
    /// nothing was lost, else to `<stem>.incomplete.<ext>` — and the folder fsync'ed.
    pub fn finish(mut self, end: LogEnd) -> StreamEnd {
        if end == LogEnd::Abandon {
            self.rows.discard();
            let _ = std::fs::remove_file(&self.tmp);
            return StreamEnd {
                final_path: None,
                complete: false,
                rows_written: self.rows.rows_written,
                rows_lost: self.rows.rows_lost,
                error: self.rows.error.take(),
            };
        }
        // Keep whatever reached the file on disk, whatever else happened.
        let mut error = self.rows.close();
        let complete = end == LogEnd::Complete && error.is_none() && self.rows.rows_lost == 0;
        let target = if complete {
            self.path.clone()
        } else {
            incomplete_path(&self.path)
        };
        let final_path = match std::fs::rename(&self.tmp, &target) {
            Ok(()) => {
                if let Some(dir) = self.path.parent() {
                    sync_dir(dir);
                }
                Some(target)
            }
            Err(e) => {
                let m = format!(
                    "cannot rename {} to {}: {e}",
                    self.tmp.display(),
                    target.display()
                );
                tracing::error!("telemetry: {m}");
                error.get_or_insert(m);
                Some(self.tmp.clone())
            }
        };
        StreamEnd {
            complete: complete && final_path.as_deref() == Some(self.path.as_path()),
            final_path,
            rows_written: self.rows.rows_written,
            rows_lost: self.rows.rows_lost,
            error,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(tag: &str) -> PathBuf {
        dualv_testkit::fs::fresh_dir("stream", tag)
    }

    #[test]
    fn rows_reach_the_file_on_the_flush_clock_not_only_at_the_end() {
        let dir = tmpdir("clock");
        let path = dir.join("telemetry.csv");
        let mut f = StreamFile::create(&path, 1 << 20).expect("create");
        assert_eq!(f.header(b"a,b\n"), Wrote::Ok);
        for i in 0..10 {
            assert_eq!(f.row(format!("{i},x\n").as_bytes()), Wrote::Ok);
        }
        let partial = dir.join(".telemetry.csv.partial");
        let header_only = b"a,b\n".to_vec();
        assert_eq!(
            std::fs::read(&partial).expect("partial"),
            header_only,
            "rows buffered"
        );
        assert_eq!(f.flush_if_older(Duration::from_secs(3600)), Wrote::Ok);
        assert_eq!(std::fs::read(&partial).expect("partial"), header_only);
        assert_eq!(f.flush_if_older(Duration::ZERO), Wrote::Ok);
        let text = std::fs::read_to_string(&partial).expect("partial");
        assert_eq!(text.lines().count(), 11, "written by the flush: {text}");
        let end = f.finish(LogEnd::Complete);
        assert!(end.complete);
        assert_eq!((end.rows_written, end.rows_lost), (10, 0));
        assert_eq!(end.final_path.as_deref(), Some(path.as_path()));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A file system of 64 KiB (needs root for the tmpfs; skipped loudly otherwise).
    #[test]
    fn a_full_disk_keeps_whole_rows_counts_them_exactly_and_reports_once() {
        if unsafe { libc::geteuid() } != 0 {
            eprintln!("SKIPPED a_full_disk_keeps_whole_rows…: mounting a tmpfs needs root");
            return;
        }
        let dir = tmpdir("full");
        let mnt = dir.join("mnt");
        std::fs::create_dir_all(&mnt).expect("mnt");
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=64k", "tmpfs"])
            .arg(&mnt)
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            eprintln!("SKIPPED a_full_disk_keeps_whole_rows…: mount -t tmpfs failed");
            return;
        }
        let path = mnt.join("telemetry.csv");
        let mut f = StreamFile::create(&path, 4096).expect("create");
        let mut first_errors = Vec::new();
        let row = b"123456789,0.123456789,0.987654321,42\n"; // 37 bytes
        for _ in 0..10_000 {
            match f.row(row) {
                Wrote::FirstError(m) => first_errors.push(m),
                Wrote::Ok | Wrote::AfterError => {}
            }
        }
        let end = f.finish(LogEnd::Complete);
        let kept = std::fs::read(mnt.join("telemetry.incomplete.csv")).unwrap_or_default();
        let _ = std::process::Command::new("umount").arg(&mnt).status();
        assert_eq!(first_errors.len(), 1, "{first_errors:?}");
        assert!(
            first_errors[0].contains("No space left"),
            "{first_errors:?}"
        );
        assert!(!end.complete);
        assert_eq!(end.rows_written + end.rows_lost, 10_000);
        assert!(end.rows_written > 100, "{end:?}");
        assert_eq!(
            kept.len() as u64,
            end.rows_written * row.len() as u64,
            "whole rows only"
        );
        assert!(kept.ends_with(b"\n"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_abandoned_file_is_removed_and_a_crash_leftover_is_kept() {
        let dir = tmpdir("ends");
        let path = dir.join("telemetry.csv");
        let mut f = StreamFile::create(&path, 4096).expect("create");
        f.row(b"1\n");
        let _ = f.flush();
        drop(f); // a crash: the partial stays
        let mut g = StreamFile::create(&path, 4096).expect("again");
        g.row(b"2\n");
        let end = g.finish(LogEnd::Abandon);
        assert_eq!(end.final_path, None);
        let names: Vec<String> = std::fs::read_dir(&dir)
            .expect("dir")
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        assert!(names[0].starts_with("telemetry.interrupted-"), "{names:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
