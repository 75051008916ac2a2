//! `dualvd run --drive mock` end to end: the real-time loop on the simulated plant,
//! controlled stop on SIGTERM, and every fault class reaching `Fault` with zero torque.
//! Behaviour only: no timing is asserted (these machines are shared and noisy).

use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

use dualv_testkit::csv::{self, col};
use dualv_testkit::dualvd;
use dualv_testkit::fs::absent_dir;
use dualv_testkit::process::{self, text};

const STATE_RUNNING: u8 = 4;
const STATE_STOPPING: u8 = 5;
const STATE_DISABLED: u8 = 6;
const STATE_FAULT: u8 = 7;

fn temp_dir(name: &str) -> PathBuf {
    absent_dir("run", name)
}

fn spawn(args: &[&str]) -> Child {
    process::spawn(dualvd!(), args)
}

/// The telemetry rows as (column name → index, rows of numbers).
fn telemetry(dir: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let (header, rows) = csv::read(&dir.join("telemetry.csv"));
    csv::assert_complete(&header, &rows);
    (header, rows)
}

fn stats(dir: &Path) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(dir.join("rt-stats.json")).expect("rt-stats.json"),
    )
    .expect("json")
}

#[test]
fn ten_seconds_on_the_mock_give_complete_telemetry_and_stats() {
    let dir = temp_dir("full");
    let out = spawn(&[
        "run",
        "--drive",
        "mock",
        "--duration",
        "10",
        "--out",
        dir.to_str().expect("utf8"),
    ])
    .wait_with_output()
    .expect("waits");
    assert!(out.status.success(), "{}", text(&out));
    let (header, rows) = telemetry(&dir);
    for c in [
        "cycle",
        "t_s",
        "x_m",
        "tau1_nm",
        "m_tp_hat",
        "state",
        "wake_latency_us",
        "compute_us",
    ] {
        col(&header, c);
    }
    let state = col(&header, "state");
    assert!(rows.iter().any(|r| r[state] as u8 == STATE_RUNNING));
    assert_eq!(
        rows.last().expect("rows")[state] as u8,
        STATE_DISABLED,
        "ends disabled"
    );
    let s = stats(&dir);
    for key in ["rate_hz", "cycles", "overruns", "telemetry_dropped"] {
        assert!(s.get(key).is_some(), "{key}");
    }
    for key in ["p50", "p99", "p999", "max"] {
        assert!(
            s["wake_latency_us"].get(key).is_some() && s["compute_us"].get(key).is_some(),
            "{key}"
        );
    }
    assert_eq!(s["rate_hz"], 10000.0);
    let cycles = s["cycles"].as_u64().expect("cycles");
    assert!(
        cycles >= 100_000,
        "at least the 10 s of trajectory ran: {cycles} cycles"
    );
    // Every cycle the ring accepted is in the file (the ring never silently loses one).
    let dropped = s["telemetry_dropped"].as_u64().expect("dropped");
    let logged_cycles = rows.len() as u64 + dropped;
    assert!(
        logged_cycles >= cycles / 10,
        "{} rows + {dropped} dropped for {cycles} cycles",
        rows.len()
    );
    // Tracking on the mock is sub-millimetre while running.
    let (x, xd) = (col(&header, "x_m"), col(&header, "xd_m"));
    let worst = rows
        .iter()
        .filter(|r| r[state] as u8 == STATE_RUNNING)
        .map(|r| (r[x] - r[xd]).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-3, "worst |ex| {worst} m while running");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigterm_ramps_the_torque_to_zero_and_exits_cleanly() {
    let dir = temp_dir("sigterm");
    let child = spawn(&[
        "run",
        "--drive",
        "mock",
        "--duration",
        "30",
        "--out",
        dir.to_str().expect("utf8"),
    ]);
    std::thread::sleep(Duration::from_secs(3));
    process::sigterm(&child);
    let out = child.wait_with_output().expect("waits");
    assert!(
        out.status.success(),
        "controlled stop exits 0: {}",
        text(&out)
    );
    let (header, rows) = telemetry(&dir);
    let state = col(&header, "state");
    let taus: Vec<usize> = (1..=4)
        .map(|i| col(&header, &format!("tau{i}_nm")))
        .collect();
    let stopping: Vec<&Vec<f64>> = rows
        .iter()
        .filter(|r| r[state] as u8 == STATE_STOPPING)
        .collect();
    assert!(stopping.len() > 10, "the stop ramp is in the telemetry");
    let last = rows.last().expect("rows");
    assert_eq!(last[state] as u8, STATE_DISABLED);
    assert!(
        taus.iter().all(|&i| last[i] == 0.0),
        "last record: zero torque"
    );
    // The ramp decreases the torque magnitude toward zero.
    let peak = |r: &Vec<f64>| taus.iter().map(|&i| r[i].abs()).fold(0.0, f64::max);
    let n = stopping.len();
    assert!(
        peak(stopping[n - 1]) <= peak(stopping[0]) + 1e-9 || peak(stopping[n - 1]) < 0.01,
        "ramp goes down"
    );
    assert!(
        !dir.join("telemetry.csv.partial").exists(),
        "no half-written telemetry"
    );
    let s = stats(&dir);
    assert_eq!(s["stop_requests"], 1);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Run with `--inject-fault KIND@1.5`, return (exit code, output, header, rows).
fn faulted(kind: &str) -> (Option<i32>, String, Vec<String>, Vec<Vec<f64>>) {
    let dir = temp_dir(kind);
    let started = Instant::now();
    let out = spawn(&[
        "run",
        "--drive",
        "mock",
        "--duration",
        "20",
        "--inject-fault",
        &format!("{kind}@1.5"),
        "--out",
        dir.to_str().expect("utf8"),
    ])
    .wait_with_output()
    .expect("waits");
    assert!(
        started.elapsed() < Duration::from_secs(60),
        "ended on the fault, not on the trajectory"
    );
    let (header, rows) = telemetry(&dir);
    let _ = std::fs::remove_dir_all(&dir);
    (out.status.code(), text(&out), header, rows)
}

/// The injection happened between these two cycle counts (the daemon brackets it).
fn injected_cycles(output: &str) -> (u64, u64) {
    let line = output
        .lines()
        .find(|l| l.contains("between cycles"))
        .unwrap_or_else(|| panic!("injection logged:\n{output}"));
    let tail = line.rsplit("between cycles ").next().unwrap_or_default();
    let mut numbers = tail.split(" and ").map(|n| n.trim().parse::<u64>());
    match (numbers.next(), numbers.next()) {
        (Some(Ok(a)), Some(Ok(b))) => (a, b),
        _ => panic!("cycles in `{line}`"),
    }
}

fn check_fault(kind: &str, code: u8, max_cycles_after: u64) {
    let (status, output, header, rows) = faulted(kind);
    assert_eq!(
        status,
        Some(3),
        "{kind}: a fault exits with status 3:\n{output}"
    );
    assert!(
        output.contains("FAULT at cycle"),
        "{kind}: the fault is reported:\n{output}"
    );
    let last = rows.last().expect("rows");
    let (state, fault, cycle) = (
        col(&header, "state"),
        col(&header, "fault"),
        col(&header, "cycle"),
    );
    assert_eq!(
        last[state] as u8, STATE_FAULT,
        "{kind}: last record in Fault"
    );
    assert_eq!(last[fault] as u8, code, "{kind}: fault code");
    for i in 1..=4 {
        assert_eq!(
            last[col(&header, &format!("tau{i}_nm"))],
            0.0,
            "{kind}: zero torque in the fault cycle"
        );
    }
    let fault_cycle = last[cycle] as u64;
    let (before, after) = injected_cycles(&output);
    assert!(
        fault_cycle >= before && fault_cycle <= after + max_cycles_after,
        "{kind}: injected between cycles {before} and {after}, fault at {fault_cycle}"
    );
}

#[test]
fn a_drive_fault_flag_faults_at_the_next_read() {
    check_fault("drive-fault", 7, 2);
}

#[test]
fn an_encoder_jump_breaks_the_redundant_encoder_check() {
    check_fault("encoder-jump", 5, 2);
}

#[test]
fn a_non_finite_torque_from_a_broken_law_is_caught() {
    check_fault("nan-torque", 1, 2);
}

#[test]
fn a_silent_drive_faults_after_the_configured_cycles() {
    // watchdog_timeout_cycles = 3 in the shipped configuration.
    check_fault("silent", 7, 3 + 2);
}

#[test]
fn lost_torque_trips_the_following_error_limit_in_the_cycle_it_is_exceeded() {
    let (status, output, header, rows) = faulted("torque-loss");
    assert_eq!(status, Some(3), "{output}");
    let last = rows.last().expect("rows");
    assert_eq!(
        last[col(&header, "fault")] as u8,
        4,
        "following-error fault"
    );
    // The fault record's error just exceeds the 2° limit: caught the cycle it crossed it.
    let worst = (1..=4)
        .map(|i| {
            (last[col(&header, &format!("qd{i}_rad"))] - last[col(&header, &format!("q{i}_rad"))])
                .abs()
        })
        .fold(0.0, f64::max)
        .to_degrees();
    assert!(worst > 2.0 && worst < 2.1, "error at the fault {worst:.4}°");
}
