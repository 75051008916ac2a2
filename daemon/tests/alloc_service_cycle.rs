//! The service's control cycle allocates nothing, commands included: `ServiceWork` on the
//! loopback drive under the real periodic loop, with a counting global allocator, while
//! the command side (on this test's thread) queues a recovery of a plate that starts
//! outside the workspace box (reset, enable, hold, move through the corridor), enable,
//! move-to, runs with a law switch and a trajectory text, disable, fault-reset, a move-to
//! superseded by an estop taken after it was sent, raises stop and estop on the stop line
//! (estop from Holding and in the middle of a run), and a controlled shutdown ends the
//! loop in the middle of a run. Taking each stop and command, switching mode, publishing
//! the status and sending the records all happen on the counted thread.

use std::time::{Duration, Instant};

use dualv_config::Config;
use dualv_drivers::LoopbackDrive;
use dualv_runtime::rt::{
    self, CycleContext, CycleOutcome, CycleWork, LoopExit, RtThreadInfo, StopRequests, Telemetry,
};
use dualv_runtime::setup::Scenario;
use dualvd::serve::commands::JobCtx;
use dualvd::serve::plan::Mode;
use dualvd::serve::protocol::Request;
use dualvd::serve::stopline::StopStamp;
use dualvd::serve::work::ServiceWork;

mod service_harness;
use service_harness::{fresh_dir, options, plant, prepare_service};

use dualv_testkit::alloc;

dualv_testkit::counting_allocator!();

/// The counter slot of the control thread (one test per binary).
const SLOT: usize = 1;

struct Counted {
    inner: ServiceWork<LoopbackDrive>,
    cycles: u64,
    counter_works: bool,
}

impl CycleWork for Counted {
    type Record = ();
    fn on_start(&mut self, info: &RtThreadInfo) -> Result<(), String> {
        self.inner.on_start(info)?;
        self.counter_works = alloc::count_on_proven(SLOT);
        Ok(())
    }
    fn cycle(&mut self, ctx: &CycleContext) -> CycleOutcome<()> {
        self.cycles += 1;
        self.inner.cycle(ctx)
    }
    fn on_exit(&mut self, exit: LoopExit) -> Option<()> {
        alloc::count_off();
        self.inner.on_exit(exit)
    }
}

#[test]
fn the_service_cycle_allocates_nothing_while_it_takes_commands() {
    let cfg = Config::embedded_default();
    let dir = fresh_dir("alloc", "serve");
    // 0.4 mm outside the box: Fault from the first period, then `recover`.
    let start = dualv_controller::Pose::new(0.005, -0.0804, 0.05);
    let opts = options(&dir, Scenario::Payload, start);
    let (plant, truth) = plant(&cfg, &opts);
    let prepared = prepare_service(
        &cfg,
        &opts,
        LoopbackDrive::new(plant),
        "payload",
        "simulated (loopback drive)",
        truth,
    );
    let recorder = prepared.recorder;
    let side = prepared.side;
    let stop = StopRequests::new();
    let work = Counted {
        inner: prepared.work,
        cycles: 0,
        counter_works: false,
    };
    let run =
        rt::start_periodic(&prepared.rt, work, Telemetry::none(), stop.clone()).expect("loop");

    let traj = "[trajectory]\nmove_duration_s = 0.4\ncycles = 1\nsequence = [\"O\", \"A\", \"O\"]\n[trajectory.waypoints]\nO = [0.0, 0.0, 0.0]\nA = [0.01, 0.02, 5.0]\n";
    let wait = |mode: Mode| {
        let t0 = Instant::now();
        while side.snapshot().mode != mode {
            assert!(t0.elapsed() < Duration::from_secs(120), "never {mode:?}");
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    let ok = |r: Request| {
        side.handle(&r)
            .unwrap_or_else(|e| panic!("{r:?} refused: {e:?}"))
    };
    let run_with = |law: &str| Request::Run {
        law: Some(law.into()),
        gains: None,
        cycles: None,
        trajectory_toml: Some(traj.to_owned()),
        trajectory_name: Some("short.toml".into()),
    };
    let mut submitted = 0u64;
    wait(Mode::Fault);
    ok(Request::Recover { confirm: true });
    submitted += 1;
    let t0 = Instant::now();
    while side.snapshot().recovering || side.snapshot().mode != Mode::Holding {
        assert!(t0.elapsed() < Duration::from_secs(120), "never recovered");
        std::thread::sleep(Duration::from_millis(5));
    }
    ok(Request::MoveTo {
        x_m: 0.0,
        y_m: 0.0,
        theta_deg: 0.0,
        duration_s: Some(1.0),
    });
    submitted += 1;
    wait(Mode::Holding);
    ok(run_with("rise"));
    submitted += 1;
    wait(Mode::Holding);
    // Another law: a controller switch on the control thread; stopped halfway (the
    // stop line, not the queue).
    ok(run_with("rise-adaptive-torque"));
    submitted += 1;
    std::thread::sleep(Duration::from_millis(300));
    ok(Request::Stop);
    wait(Mode::Holding);
    ok(Request::Disable);
    submitted += 1;
    wait(Mode::Idle);
    ok(Request::Enable);
    ok(Request::Estop);
    ok(Request::FaultReset);
    ok(Request::Enable);
    submitted += 3;
    wait(Mode::Holding);
    // An estop in the middle of a run, through the stop line.
    ok(run_with("rise"));
    submitted += 1;
    std::thread::sleep(Duration::from_millis(200));
    ok(Request::Estop);
    ok(Request::FaultReset);
    ok(Request::Enable);
    submitted += 2;
    wait(Mode::Holding);
    // A move-to sent before the last estop (its stamp): the control thread drops it.
    let stale = side.handle_job(
        &Request::MoveTo {
            x_m: 0.0,
            y_m: 0.0,
            theta_deg: 0.0,
            duration_s: Some(0.3),
        },
        &JobCtx {
            stamp: StopStamp::default(),
            cancelled: None,
        },
    );
    submitted += 1;
    let (_, why) = stale.expect_err("superseded");
    assert!(why.contains("dropped"), "{why}");
    assert_eq!(side.snapshot().mode, Mode::Holding, "nothing moved");
    ok(run_with("rise-adaptive-torque"));
    submitted += 1;
    std::thread::sleep(Duration::from_millis(200));
    let snapshot = side.snapshot();
    stop.request();
    let output = run.wait().expect("loop ends");
    let report = recorder.stop();
    let work = output.work.expect("the control thread did not panic");
    assert!(
        work.counter_works,
        "the counter sees the control thread's allocations"
    );
    assert!(work.cycles >= 10_000, "{} cycles", work.cycles);
    assert_eq!(snapshot.last_seq, submitted, "every command was taken");
    assert_eq!(snapshot.estop_taken.seq, 2, "both estops were taken");
    assert_eq!(snapshot.stop_taken.seq, 1, "the stop was taken");
    assert_eq!(work.inner.mode(), Mode::Idle, "a controlled stop to Idle");
    assert_eq!(
        alloc::events(SLOT),
        0,
        "allocations on the control thread during {} cycles",
        work.cycles
    );
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    assert!(report.experiments_finished >= 4, "{report:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
