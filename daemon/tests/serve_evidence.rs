//! `dualvd serve` keeps every experiment's evidence and says what became of it
//! (docs/service.md, "Experiments on disk"): a SIGKILL mid-trajectory loses at most a
//! flush interval of telemetry and the next start finishes the folder as `interrupted`;
//! a state disk that fills during an experiment keeps the partial CSV as
//! `telemetry.incomplete.csv`, says `recording-failed` in metrics.json, `ctl runs` and
//! the status, logs one line per failure episode, refuses the next `run` for want of
//! space, and exits 4 on SIGTERM with rt-stats.json written. The full-disk test needs
//! root (a tmpfs); without it, it is skipped and says so.
//!
//! Time is only a hang guard here, except where the bound is the property under test
//! (the rows a kill loses), and there it is read from the telemetry's own clock.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;

mod serve_harness;
use serve_harness::Daemon;

/// The recorder's CSV flush interval (`rt::stream_file::FLUSH_INTERVAL`).
const FLUSH_INTERVAL_S: f64 = 0.05;
/// What a kill may lose (the task's bound), plus one flush interval of slack.
const KILL_LOSS_BOUND_S: f64 = 0.1 + FLUSH_INTERVAL_S;

fn fresh_dir(tag: &str) -> PathBuf {
    dualv_testkit::fs::fresh_dir("evidence", tag)
}

fn metrics(folder: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(folder.join("metrics.json")).expect("metrics.json"))
        .expect("json")
}

/// (rows, cycle and t_s of the last whole row) of a telemetry CSV.
fn csv_rows(path: &Path) -> (usize, u64, f64) {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let whole = text.rfind('\n').map_or("", |i| &text[..i]);
    let mut lines = whole.lines();
    let _header = lines.next();
    let rows: Vec<&str> = lines.collect();
    let last = rows.last().copied().unwrap_or("");
    let mut f = last.split(',');
    let cycle = f.next().and_then(|c| c.parse().ok()).unwrap_or(0);
    let t = f.next().and_then(|t| t.parse().ok()).unwrap_or(f64::NAN);
    (rows.len(), cycle, t)
}

/// A seed that changes from run to run (printed, to replay a failure).
fn seed() -> u64 {
    std::env::var("DUALV_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(1, |d| d.subsec_nanos().into())
        })
}

/// A mock service on `<tmp>/…-CASE/state`, enabled (holding).
fn enabled(case: &str) -> (PathBuf, PathBuf, Daemon) {
    let dir = fresh_dir(case);
    let state = dir.join("state");
    let d = Daemon::start_in(&dir, &state, &[]);
    let (code, _, text) = d.ctl(&["enable"]);
    assert_eq!(code, 0, "{text}");
    (dir, state, d)
}

#[test]
fn a_sigkill_loses_at_most_a_flush_interval_and_the_restart_finishes_the_folder_as_interrupted() {
    let (dir, state, mut d) = enabled("kill");
    let (code, reply, text) = d.ctl(&["run", "--cycles", "1"]);
    assert_eq!(code, 0, "{text}");
    let folder = PathBuf::from(reply["path"].as_str().expect("path"));
    // A random time at least 1 s into the experiment (the run lasts ~7 s).
    let s = seed();
    let kill_at = 1.0 + (s % 3000) as f64 / 1000.0;
    eprintln!("seed {s} (DUALV_TEST_SEED): SIGKILL {kill_at:.3} s into the experiment");
    d.wait_for("far enough into the experiment", |s| {
        s["experiment"]["elapsed_s"].as_f64().unwrap_or(0.0) >= kill_at
    });
    let before = d.status();
    let asked = Instant::now();
    d.kill();
    let since_status_s = asked.elapsed().as_secs_f64();
    // The control clock at the kill: the status' time plus what passed until the kill.
    let t_kill = before["t_s"].as_f64().expect("t_s") + since_status_s;

    let partial = folder.join(".telemetry.csv.partial");
    assert!(partial.exists(), "the crash file is kept: {partial:?}");
    let (rows, _, last_t) = csv_rows(&partial);
    let lost_s = t_kill - last_t;
    eprintln!(
        "killed at t = {t_kill:.3} s: {rows} rows, last row t = {last_t:.3} s, lost {lost_s:.3} s"
    );
    assert!(
        lost_s <= KILL_LOSS_BOUND_S,
        "a kill lost {lost_s:.3} s of telemetry (bound {KILL_LOSS_BOUND_S} s)"
    );
    // The rows account for the experiment's time: one per telemetry_every periods.
    let elapsed_s = before["experiment"]["elapsed_s"].as_f64().expect("elapsed");
    let expected = ((elapsed_s - KILL_LOSS_BOUND_S) * 1000.0) as usize;
    assert!(
        rows >= expected,
        "{rows} rows for {elapsed_s:.3} s of experiment (at least {expected})"
    );
    let kept = std::fs::read(&partial).expect("partial");

    // The next start finishes it as interrupted, the files named as `run` names them.
    let d2 = Daemon::start_in(&dir, &state, &[]);
    let m = metrics(&folder);
    assert_eq!(m["outcome"], "interrupted", "{m}");
    let csv_name = m["recording"]["telemetry_csv"]["file"]
        .as_str()
        .expect("file");
    assert!(
        csv_name.starts_with("telemetry.interrupted-") && csv_name.ends_with(".csv"),
        "{csv_name}"
    );
    assert_eq!(std::fs::read(folder.join(csv_name)).expect("kept"), kept);
    assert_eq!(
        m["recording"]["telemetry_csv"]["rows_written"], rows as u64,
        "{m}"
    );
    assert!(!partial.exists());
    let mcap = m["recording"]["telemetry_mcap"]["file"]
        .as_str()
        .expect("mcap");
    assert!(
        mcap.contains("interrupted-") && mcap.ends_with(".mcap"),
        "{mcap}"
    );
    let (code, runs, text) = d2.ctl(&["runs"]);
    assert_eq!(code, 0, "{text}");
    assert_eq!(runs["runs"][0]["outcome"], "interrupted", "{runs}");
    let s = d2.status();
    assert_eq!(
        s["recording"]["last_experiment"]["outcome"], "interrupted",
        "{s}"
    );
    drop(d2);
    let _ = std::fs::remove_dir_all(&dir);
}

fn mount_tmpfs(at: &Path, size: &str) -> bool {
    std::fs::create_dir_all(at).expect("mount point");
    Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
        .arg(at)
        .status()
        .is_ok_and(|s| s.success())
}

/// Writes zeros into `path` until the file system is full.
fn fill(path: &Path) -> u64 {
    let mut f = std::fs::File::create(path).expect("filler");
    let block = vec![0u8; 64 * 1024];
    let mut n = 0u64;
    loop {
        match f.write(&block) {
            Ok(0) | Err(_) => break,
            Ok(k) => n += k as u64,
        }
    }
    let _ = f.sync_all();
    n
}

#[test]
fn a_full_state_disk_keeps_the_partial_csv_says_recording_failed_and_exits_4() {
    if unsafe { libc::geteuid() } != 0 {
        eprintln!(
            "SKIPPED a_full_state_disk…: mounting a tmpfs needs root (the reliability campaign runs it as root)"
        );
        return;
    }
    let dir = fresh_dir("full");
    let state = dir.join("state");
    if !mount_tmpfs(&state, "24m") {
        eprintln!("SKIPPED a_full_state_disk…: mount -t tmpfs failed");
        return;
    }
    struct Unmount(PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg("-l").arg(&self.0).status();
        }
    }
    let _unmount = Unmount(state.clone());
    let mut d = Daemon::start_in(&dir, &state, &[]);
    let (code, _, text) = d.ctl(&["enable"]);
    assert_eq!(code, 0, "{text}");
    let (code, reply, text) = d.ctl(&["run", "--cycles", "1"]);
    assert_eq!(code, 0, "{text}");
    let folder = PathBuf::from(reply["path"].as_str().expect("path"));
    d.wait_for("1.5 s into the experiment", |s| {
        s["experiment"]["elapsed_s"].as_f64().unwrap_or(0.0) >= 1.5
    });
    // Something else fills the disk during the experiment.
    let filled = fill(&state.join("filler"));
    eprintln!("filled the state disk with {filled} bytes");
    let s = d.wait_for("the experiment committed", |s| {
        s["experiment"].is_null() && s["recording"]["last_experiment"]["name"].is_string()
    });
    let last = &s["recording"]["last_experiment"];
    assert_eq!(last["outcome"], "recording-failed", "{s}");
    assert_eq!(last["motion_outcome"], "completed", "{s}");

    // The evidence: the partial CSV kept (never deleted), metrics saying what was lost.
    assert!(!folder.join("telemetry.csv").exists());
    let kept = folder.join("telemetry.incomplete.csv");
    let (rows, _, _) = csv_rows(&kept);
    let m = metrics(&folder);
    assert_eq!(m["outcome"], "recording-failed", "{m}");
    let csv = &m["recording"]["telemetry_csv"];
    assert_eq!(csv["file"], "telemetry.incomplete.csv", "{m}");
    assert_eq!(csv["rows_written"], rows as u64, "exact count: {m}");
    assert!(rows > 1000, "{rows} rows before the disk filled");
    assert!(csv["rows_lost"].as_u64().unwrap_or(0) > 1000, "{m}");
    assert!(
        csv["first_error"]
            .as_str()
            .is_some_and(|e| e.contains("No space left")),
        "{m}"
    );
    assert!(
        m["rms_exy_mm"].as_f64().is_some(),
        "the control thread's criteria: {m}"
    );
    let (_, runs, _) = d.ctl(&["runs"]);
    assert_eq!(runs["runs"][0]["outcome"], "recording-failed", "{runs}");

    // The next run is refused for want of space, with the formula; nothing moves.
    let (code, reply, text) = d.ctl(&["run", "--cycles", "1"]);
    assert_ne!(code, 0, "{text}");
    assert!(
        text.contains("not enough free space") && text.contains("records ×"),
        "{text}"
    );
    assert_eq!(d.status()["state"], "holding", "{reply}");

    // Some idle seconds on the full disk: the rolling log fails too, as one episode.
    std::thread::sleep(Duration::from_secs(3));
    let out = d.terminate();
    let (code, stderr) = (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    // The log proper, and the exit summary (the recorder's kept errors, at most 33).
    let (summary, log): (Vec<&str>, Vec<&str>) = stderr
        .lines()
        .partition(|l| l.starts_with("dualvd: recorder error:"));
    let space = log.iter().filter(|l| l.contains("No space left")).count();
    eprintln!(
        "exit {code}; {} log lines, {space} naming the full disk; {} summary lines",
        log.len(),
        summary.len()
    );
    assert_eq!(code, 4, "SIGTERM after lost evidence exits 4:\n{stderr}");
    // CSV, MCAP, the experiment's end, the rolling log's episode and its end at exit.
    assert!(
        space <= 6,
        "one line per failure episode, not one per row: {space} lines\n{stderr}"
    );
    assert!(summary.len() <= 33, "{} summary lines", summary.len());
    assert!(log.len() < 60, "{} log lines:\n{stderr}", log.len());
    assert!(
        state.join("rt-stats.json").exists(),
        "rt-stats.json written into the space set aside for it:\n{stderr}"
    );
    drop(_unmount);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_run_the_state_disk_cannot_hold_is_refused_before_anything_moves() {
    let (dir, state, d) = enabled("space");
    // 10⁶ cycles of 6.4 s: ~5 TB of telemetry.
    let (code, _, text) = d.ctl(&["run", "--cycles", "1000000"]);
    assert_ne!(code, 0, "{text}");
    assert!(text.contains("not enough free space"), "{text}");
    assert!(text.contains("telemetry_every"), "the formula: {text}");
    let s = d.status();
    assert_eq!(s["state"], "holding", "{s}");
    let runs = std::fs::read_dir(state.join("runs")).map_or(0, |r| r.count());
    assert_eq!(runs, 0, "no experiment folder");
    drop(d);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_experiment_stopped_before_its_trajectory_has_null_criteria_and_report_goes_past_a_broken_folder()
 {
    let (dir, state, d) = enabled("report");
    let (code, reply, text) = d.ctl(&["run", "--cycles", "1"]);
    assert_eq!(code, 0, "{text}");
    let stopped = PathBuf::from(reply["path"].as_str().expect("path"));
    // `stop` right away: still in the approach (the trajectory never began).
    let (code, _, text) = d.ctl(&["stop"]);
    assert_eq!(code, 0, "{text}");
    let name = reply["experiment"].as_str().expect("name").to_owned();
    d.wait_for("the stopped experiment committed", |s| {
        s["recording"]["last_experiment"]["name"] == name.as_str()
    });
    let m = metrics(&stopped);
    assert_eq!(m["outcome"], "stopped", "{m}");
    assert_eq!(m["samples"], 0, "{m}");
    for k in [
        "rms_exy_mm",
        "rms_etheta_deg",
        "energy_nm",
        "mean_abs_torque_nm",
    ] {
        assert!(m[k].is_null(), "{k} must be null, not 0: {m}");
    }
    drop(d);

    // A simulated run, the stopped experiment and a folder a crash left without metrics.
    let sim = dir.join("sim");
    let out = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .args(["simulate", "--duration", "1", "--out"])
        .arg(&sim)
        .output()
        .expect("simulate");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let broken = state.join("runs").join("2026-01-01T00-00-00Z-rise-soft");
    std::fs::create_dir_all(&broken).expect("broken");
    std::fs::write(broken.join("command.json"), "{}").expect("command");
    let report = dir.join("report");
    let out = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .args(["report", "--out"])
        .arg(&report)
        .arg(&sim)
        .arg(&broken)
        .arg(&stopped)
        .output()
        .expect("report");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "one broken folder does not abort the report: {text}"
    );
    let md = std::fs::read_to_string(report.join("report.md")).expect("report.md");
    let line = md
        .lines()
        .find(|l| l.contains("2026-01-01T00-00-00Z-rise-soft"))
        .expect("the broken folder has a line");
    assert!(line.contains("no metrics.json"), "{line}");
    let stopped_line = md
        .lines()
        .find(|l| l.contains(&name))
        .expect("the stopped experiment has a line");
    assert!(
        !stopped_line.contains("0.0000"),
        "null criteria are shown as –, not 0: {stopped_line}"
    );
    for png in [
        "path-error.png",
        "joint-torques-compare.png",
        "cartesian-errors.png",
    ] {
        assert!(report.join(png).exists(), "{png} drawn");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
