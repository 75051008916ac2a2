use super::*;
use std::io::Write;

#[derive(Debug)]
struct Counter {
    n: u64,
    started: bool,
    exit: Option<LoopExit>,
    saw_stop: Option<u64>,
}

impl Counter {
    fn new(n: u64) -> Self {
        Self {
            n,
            started: false,
            exit: None,
            saw_stop: None,
        }
    }
}

impl CycleWork for Counter {
    type Record = (u64, i64);
    fn on_start(&mut self, _t: &RtThreadInfo) -> Result<(), String> {
        self.started = true;
        Ok(())
    }
    fn cycle(&mut self, ctx: &CycleContext) -> CycleOutcome<(u64, i64)> {
        if ctx.stop_requests > 0 && self.saw_stop.is_none() {
            self.saw_stop = Some(ctx.cycle);
        }
        let rec = Some((ctx.cycle, ctx.wake_latency_ns));
        if ctx.cycle + 1 >= self.n {
            CycleOutcome::stop(RunState::Disabled, rec)
        } else {
            CycleOutcome::cont(RunState::Running, rec)
        }
    }
    fn on_exit(&mut self, exit: LoopExit) -> Option<(u64, i64)> {
        self.exit = Some(exit);
        // The final record a cut-short loop leaves (cycle u64::MAX marks it).
        (exit != LoopExit::Completed).then_some((u64::MAX, 0))
    }
}

fn test_cfg(dir: Option<PathBuf>) -> RtConfig {
    RtConfig {
        rate_hz: 2_000.0,
        thread: RtThreadConfig {
            mode: RtMode::BestEffort,
            priority: 20,
            stack_size: 512 * 1024,
            prefault_bytes: 128 * 1024,
            ..RtThreadConfig::default()
        },
        lock_memory: false,
        out_dir: dir,
        supervisor: SupervisorConfig {
            enabled: false,
            ..SupervisorConfig::from_env()
        },
        ..RtConfig::default()
    }
}

#[test]
fn runs_n_cycles_logs_them_and_writes_stats() {
    let dir = std::env::temp_dir().join(format!("dualv-rt-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("telemetry.csv");
    let fmt = fn_formatter(|r: &(u64, i64), out: &mut dyn Write| writeln!(out, "{},{}", r.0, r.1));
    let out = start_periodic(
        &test_cfg(Some(dir.clone())),
        Counter::new(500),
        Telemetry::to_file(LoggerConfig::new(&path), fmt),
        StopRequests::new(),
    )
    .and_then(PeriodicRun::wait)
    .expect("run");
    assert_eq!(out.exit, LoopExit::Completed);
    let work = out.work.as_ref().expect("work");
    assert!(work.started);
    assert_eq!(work.exit, Some(LoopExit::Completed));
    assert_eq!(out.stats.cycles, 500);
    assert_eq!(out.stats.wake_latency_us.count, 500);
    assert_eq!(out.stats.compute_us.count, 500);
    assert_eq!(out.logger.as_ref().map(|l| l.written), Some(500));
    assert_eq!(out.stats.telemetry_written, Some(500));
    assert_eq!(out.stats.telemetry_dropped, 0);
    // 500 cycles at 2 kHz: ~0.25 s on an absolute schedule.
    assert!(
        out.stats.duration_s > 0.2 && out.stats.duration_s < 2.0,
        "{}",
        out.stats.duration_s
    );
    let text = std::fs::read_to_string(&path).expect("telemetry");
    assert_eq!(text.lines().count(), 500);
    assert!(text.starts_with("0,"));
    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("rt-stats.json")).expect("stats"))
            .expect("json");
    assert_eq!(stats["cycles"], 500);
    assert_eq!(stats["exit"], "completed");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A counter that never ends by itself, `requests` stop requests once it has run
/// `cycles` cycles, and how the loop ended.
fn stop_after<F: RecordFormatter<(u64, i64)> + 'static>(
    cfg: &RtConfig,
    telemetry: Telemetry<F>,
    stop: &Arc<StopRequests>,
    cycles: u64,
    requests: u32,
) -> RunOutput<Counter> {
    let run =
        start_periodic(cfg, Counter::new(u64::MAX), telemetry, Arc::clone(stop)).expect("start");
    while run.heartbeat().cycles() < cycles {
        std::thread::sleep(Duration::from_millis(1));
    }
    for _ in 0..requests {
        stop.request();
    }
    run.wait().expect("run")
}

#[test]
fn controlled_stop_is_seen_by_the_work_and_times_out() {
    let stop = StopRequests::new();
    let mut cfg = test_cfg(None);
    cfg.stop_timeout = StopTimeout::Wall(Duration::from_millis(50));
    let out = stop_after(&cfg, Telemetry::none(), &stop, 20, 1);
    // The work ignores the request: the loop ends on its own after the timeout.
    assert_eq!(out.exit, LoopExit::StopTimeout);
    let work = out.work.expect("work");
    assert_eq!(work.exit, Some(LoopExit::StopTimeout));
    assert!(work.saw_stop.is_some());
    assert_eq!(out.stats.stop_requests, 1);
}

#[test]
fn a_cycle_counted_stop_timeout_ignores_wall_time_and_keeps_the_final_record() {
    let dir = std::env::temp_dir().join(format!("dualv-rt-cycles-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("t.csv");
    let stop = StopRequests::new();
    let mut cfg = test_cfg(None);
    // 40 cycles at 2 kHz = 20 ms of loop; a wall limit this short would have cut it
    // at once, the cycle count must not.
    cfg.stop_timeout = StopTimeout::Cycles(40);
    let fmt = fn_formatter(|r: &(u64, i64), out: &mut dyn Write| writeln!(out, "{},{}", r.0, r.1));
    let out = stop_after(
        &cfg,
        Telemetry::to_file(LoggerConfig::new(&path), fmt),
        &stop,
        20,
        1,
    );
    assert_eq!(out.exit, LoopExit::StopTimeout);
    let seen = out
        .work
        .as_ref()
        .and_then(|w| w.saw_stop)
        .expect("saw stop");
    assert_eq!(
        out.stats.cycles,
        seen + 42,
        "ends 41 cycles after the one that saw the request"
    );
    let text = std::fs::read_to_string(&path).expect("telemetry");
    assert_eq!(
        text.lines().last(),
        Some(format!("{},0", u64::MAX).as_str()),
        "on_exit's final record is the last line"
    );
    assert!(out.telemetry_complete());
    let _ = std::fs::remove_dir_all(&dir);
}

#[derive(Debug)]
struct Panicky;

impl CycleWork for Panicky {
    type Record = u64;
    fn cycle(&mut self, ctx: &CycleContext) -> CycleOutcome<u64> {
        assert!(ctx.cycle < 10, "deliberate panic at cycle 10");
        CycleOutcome::cont(RunState::Running, Some(ctx.cycle))
    }
}

#[test]
fn a_panicking_control_thread_is_reported_and_its_telemetry_marked_incomplete() {
    let dir = std::env::temp_dir().join(format!("dualv-rt-panic-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("t.csv");
    let fmt = fn_formatter(|r: &u64, out: &mut dyn Write| writeln!(out, "{r}"));
    let out = start_periodic(
        &test_cfg(Some(dir.clone())),
        Panicky,
        Telemetry::to_file(LoggerConfig::new(&path), fmt),
        StopRequests::new(),
    )
    .and_then(PeriodicRun::wait)
    .expect("a panic is an outcome, not a set-up error");
    assert_eq!(out.exit, LoopExit::Panicked);
    assert!(out.work.is_none());
    assert!(!out.telemetry_complete());
    assert!(!path.exists(), "never under the complete name");
    let incomplete = dir.join("t.incomplete.csv");
    assert_eq!(
        std::fs::read_to_string(&incomplete)
            .expect("incomplete file")
            .lines()
            .count(),
        10
    );
    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("rt-stats.json")).expect("stats"))
            .expect("json");
    assert_eq!(stats["exit"], "panicked");
    assert_eq!(stats["telemetry_complete"], false);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn immediate_stop_ends_after_one_cycle() {
    let stop = StopRequests::new();
    let out = stop_after(&test_cfg(None), Telemetry::none(), &stop, 5, 2);
    assert_eq!(out.exit, LoopExit::ImmediateStop);
    let seen = out
        .work
        .as_ref()
        .and_then(|w| w.saw_stop)
        .expect("saw the stop");
    assert!(
        out.stats.cycles <= seen + 2,
        "ended {} cycles after the stop",
        out.stats.cycles - seen
    );
}

#[test]
fn bad_rate_is_refused_before_anything_starts() {
    let mut cfg = test_cfg(None);
    cfg.rate_hz = 0.0;
    let e = start_periodic(
        &cfg,
        Counter::new(1),
        Telemetry::none(),
        StopRequests::new(),
    )
    .and_then(PeriodicRun::wait)
    .expect_err("rate 0");
    assert!(matches!(e, RtError::Config(_)), "{e}");
}
