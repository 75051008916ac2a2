//! The real control cycle allocates nothing: `ControlWork` on the loopback drive (read →
//! reference → RISE + adaptive law → projector → safety checks → write → telemetry
//! record into the ring) through hold, approach, trajectory and the controlled stop,
//! under the real periodic loop, with a counting global allocator.

use dualv_config::Config;
use dualv_drivers::{LoopbackDrive, Plant};
use dualv_runtime::control::TelemetryRecord;
use dualv_runtime::rt::{
    self, CycleContext, CycleOutcome, CycleWork, LoggerConfig, LoopExit, RtMode, RtThreadInfo,
    StopRequests, Telemetry,
};
use dualv_runtime::setup::{self, Scenario};
use dualvd::run::work::ControlWork;
use dualvd::run::{CsvTelemetry, RunOptions, prepare};

use dualv_testkit::alloc;

dualv_testkit::counting_allocator!();

/// The counter slot of the control thread (one test per binary).
const SLOT: usize = 1;

/// Counts the control thread's allocations from the first cycle to the last.
struct Counted {
    inner: ControlWork<LoopbackDrive>,
    cycles: u64,
    counter_works: bool,
}

impl CycleWork for Counted {
    type Record = TelemetryRecord;
    fn on_start(&mut self, info: &RtThreadInfo) -> Result<(), String> {
        self.inner.on_start(info)?;
        // Prove the counter sees this thread's allocations before trusting a zero.
        self.counter_works = alloc::count_on_proven(SLOT);
        Ok(())
    }
    fn cycle(&mut self, ctx: &CycleContext) -> CycleOutcome<TelemetryRecord> {
        self.cycles += 1;
        self.inner.cycle(ctx)
    }
    fn on_exit(&mut self, exit: LoopExit) -> Option<TelemetryRecord> {
        alloc::count_off();
        self.inner.on_exit(exit)
    }
}

#[test]
fn the_control_cycle_allocates_nothing_over_more_than_ten_thousand_cycles() {
    let cfg = Config::embedded_default();
    let out_dir = std::env::temp_dir().join(format!("dualv-alloc-{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).expect("dir");
    let opts = RunOptions {
        law: Some(dualv_controller::LawKind::RiseAdaptiveTorque),
        gains: Some("soft".into()),
        scenario: Scenario::Payload,
        duration_s: Some(1.0),
        out_dir: out_dir.clone(),
        no_rt: true,
        mock_start_pose: dualv_controller::Pose::new(0.005, -0.01, 0.05),
        inject: None,
        cycle_time: false,
    };
    let kin = setup::kinematics(&cfg).expect("kinematics");
    let plant = Plant::new(
        kin,
        setup::plant_params(&cfg, Scenario::Payload),
        cfg.control.rate_hz,
        opts.mock_start_pose,
    )
    .expect("plant");
    let mut prepared = prepare(&cfg, &opts, LoopbackDrive::new(plant)).expect("prepared");
    prepared.rt.thread.mode = RtMode::BestEffort;
    let stop = StopRequests::new();
    let work = Counted {
        inner: prepared.work,
        cycles: 0,
        counter_works: false,
    };
    let telemetry = Telemetry::to_file(
        LoggerConfig::new(out_dir.join("telemetry.csv")),
        CsvTelemetry,
    );
    let output = rt::start_periodic(&prepared.rt, work, telemetry, stop)
        .and_then(rt::PeriodicRun::wait)
        .expect("loop runs");
    let work = output.work.expect("the control thread did not panic");
    assert!(
        work.counter_works,
        "the counting allocator sees the control thread's allocations"
    );
    assert!(work.cycles >= 10_000, "{} cycles", work.cycles);
    assert!(
        work.inner.fault.is_none(),
        "ran without fault: {:?}",
        work.inner.fault
    );
    assert!(work.inner.running_cycles > 0, "the trajectory ran");
    assert_eq!(
        alloc::events(SLOT),
        0,
        "allocations on the control thread during {} cycles",
        work.cycles
    );
    let _ = std::fs::remove_dir_all(&out_dir);
}
