//! `rt-stats.json`: what the real-time loop measured, written once at stop (atomically: a
//! temporary file in the same directory, fsync, rename, fsync of the directory), and the
//! one-line summary for the log.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::RtError;
use super::clock::{OverrunPolicy, TimerCounters};
use super::histogram::LatencySummary;
use super::thread::RtThreadInfo;

/// File name inside the output directory.
pub const RT_STATS_FILE: &str = "rt-stats.json";

/// The statistics of one run of the periodic loop.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RtStats {
    pub rate_hz: f64,
    /// Cycles executed.
    pub cycles: u64,
    /// Wake-ups whose deadline had passed before the sleep.
    pub overruns: u64,
    /// Telemetry records dropped because the ring was full.
    pub telemetry_dropped: u64,
    /// Wake-up latency (now − deadline), µs.
    pub wake_latency_us: LatencySummary,
    /// Time in `CycleWork::cycle`, µs.
    pub compute_us: LatencySummary,

    /// Periods skipped by the `skip` overrun policy.
    pub skipped_periods: u64,
    pub overrun_policy: OverrunPolicy,
    /// Telemetry records written by the logger (`None`: no logger).
    pub telemetry_written: Option<u64>,
    /// SCHED_FIFO priority of the control thread (0: not real-time).
    pub priority: u8,
    pub realtime: bool,
    /// CPU the control thread was pinned to, -1 for none.
    pub cpu: i32,
    /// `mlockall` succeeded.
    pub memory_locked: bool,
    /// `EINTR` returns of `clock_nanosleep` (resumed).
    pub interrupted_sleeps: u64,
    /// Other `clock_nanosleep` errors.
    pub sleep_errors: u64,
    /// Wall time of the loop, s.
    pub duration_s: f64,
    /// Why the loop ended (`completed`, `stop-timeout`, `immediate-stop`).
    pub exit: String,
    /// Stop requests received (signals).
    pub stop_requests: u32,
    /// Peak resident set size of the process (VmHWM), KiB.
    pub peak_rss_kib: Option<u64>,
    /// Critical records (state changes, faults, the final record) lost because even the
    /// ring's reserve was full. 0 in every healthy run.
    pub telemetry_critical_dropped: u64,
    /// Records drained after a write error and not written.
    pub telemetry_discarded_after_error: u64,
    /// The telemetry file holds every record pushed and is under its final name.
    pub telemetry_complete: bool,
    /// Where the telemetry is (its final name, or `*.incomplete.*`).
    pub telemetry_file: Option<String>,
    /// Why the work refused to start (no cycle ran).
    pub start_error: Option<String>,
    /// Everything else that went wrong (telemetry I/O, helper threads), as logged.
    pub problems: Vec<String>,
    /// The live telemetry stream's statistics (`telemetry::LiveStats`), when it ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<serde_json::Value>,
}

/// Inputs of [`RtStats::new`] that are not histograms.
#[derive(Debug, Clone, Copy)]
pub struct StatsInputs<'a> {
    pub rate_hz: f64,
    pub cycles: u64,
    pub timer: TimerCounters,
    pub policy: OverrunPolicy,
    pub telemetry_dropped: u64,
    pub telemetry_written: Option<u64>,
    pub thread: RtThreadInfo,
    pub memory_locked: bool,
    pub duration_s: f64,
    pub exit: &'a str,
    pub stop_requests: u32,
}

impl RtStats {
    /// Builds the statistics (reads VmHWM from /proc/self/status).
    pub fn new(i: StatsInputs<'_>, wake: LatencySummary, compute: LatencySummary) -> Self {
        Self {
            rate_hz: i.rate_hz,
            cycles: i.cycles,
            overruns: i.timer.overruns,
            telemetry_dropped: i.telemetry_dropped,
            wake_latency_us: wake,
            compute_us: compute,
            skipped_periods: i.timer.skipped_periods,
            overrun_policy: i.policy,
            telemetry_written: i.telemetry_written,
            priority: i.thread.priority,
            realtime: i.thread.realtime,
            cpu: i.thread.cpu,
            memory_locked: i.memory_locked,
            interrupted_sleeps: i.timer.interrupted_sleeps,
            sleep_errors: i.timer.sleep_errors,
            duration_s: i.duration_s,
            exit: i.exit.to_string(),
            stop_requests: i.stop_requests,
            peak_rss_kib: super::privileges::proc_status_kib_field("VmHWM").map(|b| b / 1024),
            telemetry_critical_dropped: 0,
            telemetry_discarded_after_error: 0,
            telemetry_complete: i.telemetry_written.is_none(),
            telemetry_file: None,
            start_error: None,
            problems: Vec::new(),
            live: None,
        }
    }

    /// Writes `dir/rt-stats.json` atomically; returns its path.
    pub fn write_atomic(&self, dir: &Path) -> Result<PathBuf, RtError> {
        let json = serde_json::to_vec_pretty(self).map_err(|e| RtError::Io {
            path: dir.join(RT_STATS_FILE),
            source: std::io::Error::other(e),
        })?;
        write_file_atomic(&dir.join(RT_STATS_FILE), &json)
    }

    /// [`write_atomic`](Self::write_atomic) into `dir`; if that fails (full disk, folder
    /// gone), into the fallback place `$TMPDIR/dualvd-rt-stats-<pid>-<unix time>.json`
    /// (created exclusively); if that fails too, the JSON goes to stderr (the journal under
    /// systemd). Every failure is logged; `Err` names both.
    pub fn write_with_fallback(&self, dir: &Path) -> Result<PathBuf, String> {
        let first = match self.write_atomic(dir) {
            Ok(p) => return Ok(p),
            Err(e) => e.to_string(),
        };
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let fallback = std::env::temp_dir().join(format!(
            "dualvd-rt-stats-{}-{secs}.json",
            std::process::id()
        ));
        let json = serde_json::to_vec_pretty(self).unwrap_or_default();
        let second = crate::fsutil::create_exclusive(&fallback)
            .and_then(|mut f| f.write_all(&json).and_then(|()| f.sync_all()));
        match second {
            Ok(()) => {
                tracing::error!(
                    "cannot write {} ({first}): rt-stats written to {} instead",
                    dir.join(RT_STATS_FILE).display(),
                    fallback.display()
                );
                Ok(fallback)
            }
            Err(e) => {
                let m = format!(
                    "cannot write rt-stats: {first}; fallback {} failed too: {e}",
                    fallback.display()
                );
                tracing::error!("{m}; the statistics follow on stderr");
                eprintln!("{}", String::from_utf8_lossy(&json));
                Err(m)
            }
        }
    }

    /// One line for the log.
    pub fn summary_line(&self) -> String {
        format!(
            "rt: {} cycles at {} Hz in {:.1} s ({}{}), overruns {} (skipped {}), telemetry dropped {}{}; \
             wake latency µs p50 {:.0} p99 {:.0} p99.9 {:.0} max {:.0}; compute µs p50 {:.1} p99 {:.1} \
             p99.9 {:.1} max {:.1}; exit {}",
            self.cycles,
            self.rate_hz,
            self.duration_s,
            if self.realtime {
                format!("SCHED_FIFO {}", self.priority)
            } else {
                "NOT real-time".to_string()
            },
            if self.memory_locked {
                ", memory locked"
            } else {
                ", memory NOT locked"
            },
            self.overruns,
            self.skipped_periods,
            self.telemetry_dropped,
            if self.telemetry_complete {
                ""
            } else {
                " (telemetry INCOMPLETE)"
            },
            self.wake_latency_us.p50,
            self.wake_latency_us.p99,
            self.wake_latency_us.p999,
            self.wake_latency_us.max,
            self.compute_us.p50,
            self.compute_us.p99,
            self.compute_us.p999,
            self.compute_us.max,
            self.exit,
        )
    }
}

/// Writes `path` so that it is either absent/old or complete ([`crate::fsutil::write_atomic`]:
/// an exclusive `PATH.partial`, fsync, rename, fsync of the directory; the temporary is
/// removed on failure).
pub fn write_file_atomic(path: &Path, bytes: &[u8]) -> Result<PathBuf, RtError> {
    crate::fsutil::write_atomic(path, bytes).map_err(|source| RtError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(path.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> RtStats {
        RtStats::new(
            StatsInputs {
                rate_hz: 10_000.0,
                cycles: 12,
                timer: TimerCounters {
                    overruns: 1,
                    skipped_periods: 2,
                    ..TimerCounters::default()
                },
                policy: OverrunPolicy::Skip,
                telemetry_dropped: 3,
                telemetry_written: Some(9),
                thread: RtThreadInfo {
                    realtime: true,
                    priority: 80,
                    cpu: 1,
                    prefaulted_bytes: 0,
                    tid: 1,
                },
                memory_locked: true,
                duration_s: 0.0012,
                exit: "completed",
                stop_requests: 0,
            },
            LatencySummary {
                p50: 35.0,
                p99: 93.0,
                p999: 153.0,
                max: 529.0,
                ..LatencySummary::default()
            },
            LatencySummary::default(),
        )
    }

    #[test]
    fn json_has_the_required_fields_and_is_written_atomically() {
        let dir = std::env::temp_dir().join(format!("dualv-rt-stats-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = sample().write_atomic(&dir).expect("write");
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&p).expect("read")).expect("json");
        for k in ["rate_hz", "cycles", "overruns", "telemetry_dropped"] {
            assert!(v.get(k).is_some(), "{k}");
        }
        for h in ["wake_latency_us", "compute_us"] {
            for k in ["p50", "p99", "p999", "max"] {
                assert!(v[h].get(k).is_some(), "{h}.{k}");
            }
        }
        assert_eq!(v["cycles"], 12);
        assert_eq!(v["wake_latency_us"]["p999"], 153.0);
        assert!(!dir.join("rt-stats.json.partial").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn stats_go_to_the_fallback_place_when_the_folder_cannot_take_them() {
        let missing = std::env::temp_dir().join(format!(
            "dualv-rt-stats-gone-{}/not/here",
            std::process::id()
        ));
        let p = sample().write_with_fallback(&missing).expect("fallback");
        assert!(p.starts_with(std::env::temp_dir()));
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&p).expect("read")).expect("json");
        assert_eq!(v["cycles"], 12);
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn summary_line_is_one_line() {
        let s = sample().summary_line();
        assert!(!s.contains('\n'));
        assert!(s.contains("SCHED_FIFO 80"));
        assert!(s.contains("p99.9 153"));
    }
}
