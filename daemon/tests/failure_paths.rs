//! What a run leaves when things go wrong around the control loop (issue: faults, I/O
//! errors, signals): the real `ControlWork` on the mock drive, driven through the library
//! so that the failure can be staged precisely. Behaviour only, no timing assertions.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use dualv_testkit::csv::{col, read as rows};
use dualv_testkit::fs::fresh_dir;

use dualv_config::Config;
use dualv_drivers::{LoopbackDrive, Plant};
use dualv_runtime::control::TelemetryRecord;
use dualv_runtime::rt::{
    self, LoggerConfig, LoopExit, RecordFormatter, RtMode, RunOutput, StopRequests, StopTimeout,
    Telemetry,
};
use dualv_runtime::setup::{self, Scenario};
use dualvd::run::work::ControlWork;
use dualvd::run::{
    CsvTelemetry, EXIT_FAULT, EXIT_INCOMPLETE, PreparedRun, RunOptions, exit_status, prepare,
};

const STATE_DISABLED: f64 = 6.0;
const STATE_FAULT: f64 = 7.0;

fn temp_dir(name: &str) -> PathBuf {
    fresh_dir("fail", name)
}

fn options(out_dir: &Path, duration_s: f64) -> RunOptions {
    RunOptions {
        law: None,
        gains: None,
        scenario: Scenario::Nominal,
        duration_s: Some(duration_s),
        out_dir: out_dir.to_path_buf(),
        no_rt: true,
        mock_start_pose: dualv_controller::Pose::new(0.005, -0.01, 0.05),
        inject: None,
        cycle_time: false,
    }
}

fn mock(cfg: &Config, opts: &RunOptions) -> LoopbackDrive {
    let plant = Plant::new(
        setup::kinematics(cfg).expect("kinematics"),
        setup::plant_params(cfg, opts.scenario),
        cfg.control.rate_hz,
        opts.mock_start_pose,
    )
    .expect("plant");
    LoopbackDrive::new(plant)
}

/// The CSV formatter, but the logger is stalled: every record takes 2 ms to write, so at
/// 10 kHz the ring fills up within a second.
struct StalledCsv(CsvTelemetry);

impl RecordFormatter<TelemetryRecord> for StalledCsv {
    fn header(&mut self, out: &mut dyn Write) -> std::io::Result<()> {
        self.0.header(out)
    }
    fn record(&mut self, r: &TelemetryRecord, out: &mut dyn Write) -> std::io::Result<()> {
        std::thread::sleep(Duration::from_millis(2));
        self.0.record(r, out)
    }
}

#[test]
fn a_fault_record_survives_a_stalled_logger_and_a_full_ring() {
    let cfg = Config::embedded_default();
    let dir = temp_dir("stalled");
    let opts = options(&dir, 5.0);
    let mut prepared = prepare(&cfg, &opts, mock(&cfg, &opts)).expect("prepared");
    prepared.rt.ring_capacity = 1024;
    prepared.rt.thread.mode = RtMode::Disabled;
    // Every cycle logged, so that the ring overflows fast.
    let path = dir.join("telemetry.csv");
    let mut logger = LoggerConfig::new(&path);
    logger.finish_timeout = Duration::from_secs(60);
    let telemetry = Telemetry::to_file(logger, StalledCsv(CsvTelemetry));
    let sabotage = Arc::clone(&prepared.sabotage);
    let run = rt::start_periodic(&prepared.rt, prepared.work, telemetry, StopRequests::new())
        .expect("start");
    while run.telemetry_dropped() < 100 {
        std::thread::sleep(Duration::from_millis(5));
    }
    sabotage.nan_torque.store(true, Ordering::Relaxed);
    let out = run.wait().expect("run");
    assert!(out.stats.telemetry_dropped >= 100, "the ring did overflow");
    assert_eq!(out.stats.telemetry_critical_dropped, 0);
    assert_eq!(exit_status(&out), Ok(EXIT_FAULT));
    let (h, rows) = rows(&path);
    let last = rows.last().expect("rows");
    assert_eq!(last[col(&h, "state")], STATE_FAULT, "the fault row is last");
    assert_ne!(last[col(&h, "fault")], 0.0, "with its code");
    for i in 1..=4 {
        assert_eq!(last[col(&h, &format!("tau{i}_nm"))], 0.0);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The prepared mock run logging to `path`, a stop requested once it has run 2,000
/// cycles, and how it ended.
fn stop_after_2000_cycles(
    prepared: PreparedRun<LoopbackDrive>,
    path: &Path,
) -> RunOutput<ControlWork<LoopbackDrive>> {
    let telemetry = Telemetry::to_file(LoggerConfig::new(path), CsvTelemetry);
    let stop = StopRequests::new();
    let run = rt::start_periodic(&prepared.rt, prepared.work, telemetry, Arc::clone(&stop))
        .expect("start");
    while run.heartbeat().cycles() < 2_000 {
        std::thread::sleep(Duration::from_millis(2));
    }
    stop.request();
    run.wait().expect("run")
}

#[test]
fn a_stop_cut_short_by_its_timeout_records_zero_torque_disabled_and_is_not_a_clean_exit() {
    let cfg = Config::embedded_default();
    let dir = temp_dir("timeout");
    let opts = options(&dir, 5.0);
    let mut prepared = prepare(&cfg, &opts, mock(&cfg, &opts)).expect("prepared");
    prepared.rt.thread.mode = RtMode::Disabled;
    // The mock's ramp counts cycles (0.5 s = 5000 cycles); a 1 ms wall-clock limit, the
    // mismatch this test stages on purpose, cuts it.
    prepared.rt.stop_timeout = StopTimeout::Wall(Duration::from_millis(1));
    let path = dir.join("telemetry.csv");
    let out = stop_after_2000_cycles(prepared, &path);
    assert_eq!(out.exit, LoopExit::StopTimeout);
    assert_eq!(exit_status(&out), Ok(EXIT_INCOMPLETE));
    let (h, rows) = rows(&path);
    let last = rows.last().expect("rows");
    assert_eq!(last[col(&h, "state")], STATE_DISABLED, "ends Disabled");
    for i in 1..=4 {
        assert_eq!(last[col(&h, &format!("tau{i}_nm"))], 0.0, "zero torque");
    }
    assert!(
        rows.iter().any(|r| r[col(&h, "state")] == 5.0),
        "the ramp had started"
    );
    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("rt-stats.json")).expect("stats"))
            .expect("json");
    assert_eq!(stats["exit"], "stop-timeout");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_same_stop_counted_in_its_own_time_base_completes_cleanly() {
    let cfg = Config::embedded_default();
    let dir = temp_dir("cycles");
    let opts = options(&dir, 5.0);
    let mut prepared = prepare(&cfg, &opts, mock(&cfg, &opts)).expect("prepared");
    prepared.rt.thread.mode = RtMode::Disabled;
    assert!(
        matches!(prepared.rt.stop_timeout, StopTimeout::Cycles(_)),
        "the mock's ramp counts cycles, and so does its timeout: {:?}",
        prepared.rt.stop_timeout
    );
    let path = dir.join("telemetry.csv");
    let out = stop_after_2000_cycles(prepared, &path);
    assert_eq!(out.exit, LoopExit::Completed);
    assert_eq!(exit_status(&out), Ok(0));
    let (h, rows) = rows(&path);
    assert_eq!(rows.last().expect("rows")[col(&h, "state")], STATE_DISABLED);
    let _ = std::fs::remove_dir_all(&dir);
}
