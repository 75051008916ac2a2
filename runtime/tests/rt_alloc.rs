//! Zero-allocation proof of the control cycle.
//!
//! A counting `#[global_allocator]` counts allocations, reallocations and frees made by the
//! threads that opted in through a thread-local slot number. The dummy [`CycleWork`] opts its
//! control thread in at the end of `on_start` (after every start-up allocation) and out at
//! the start of `on_exit`, so the count covers exactly the periodic loop: the absolute
//! sleeps, the timing, both histograms, the telemetry pushes, the heartbeat, the stop
//! counter and a controlled stop with a torque ramp. The logger and supervisor threads run
//! at the same time (and allocate) without being counted.
//!
//! It runs 10 000+ cycles at 10 kHz, SCHED_FIFO 80 with memory locked when the process may
//! (root, CAP_SYS_NICE/CAP_IPC_LOCK, or the rlimits), SCHED_OTHER otherwise (`BestEffort`).
//! The second test proves that the counter sees an allocation made inside `cycle()`.

use std::io::Write;
use std::sync::Arc;
use std::time::{Duration, Instant};

use dualv_runtime::rt::supervisor::{Notice, NotifySink};
use dualv_runtime::rt::{
    CycleContext, CycleOutcome, CycleWork, LoggerConfig, LoopExit, RtConfig, RtMode,
    RtThreadConfig, RtThreadInfo, RunState, StopLevel, StopRequests, SupervisorConfig, Telemetry,
    fn_formatter, start_periodic,
};

use dualv_testkit::alloc;

// Each test counts in its own slot of the allocator (tests run in parallel).
dualv_testkit::counting_allocator!();

/// ~200-byte telemetry record, like the real one (not every field is logged here).
#[allow(dead_code)]
#[derive(Debug, Clone, Copy)]
struct Record {
    cycle: u64,
    wake_latency_ns: i64,
    q: [f64; 4],
    qd: [f64; 4],
    tau: [f64; 4],
    err: [f64; 4],
    x_op: [f64; 2],
    misc: [f64; 4],
    state: u8,
}

/// Stands in for control law + drive + safety: a bit of float work on fake joint
/// positions, a torque ramp to zero on a controlled stop, zero torque on an immediate one.
#[derive(Debug)]
struct DummyWork {
    slot: usize,
    /// Allocate inside `cycle()` at this cycle (the detection test).
    allocate_at: Option<u64>,
    q: [f64; 4],
    tau: [f64; 4],
    ramp: f64,
    started: bool,
    exit: Option<LoopExit>,
    keep: Option<Box<u64>>,
}

impl DummyWork {
    fn new(slot: usize, allocate_at: Option<u64>) -> Self {
        Self {
            slot,
            allocate_at,
            q: [0.0; 4],
            tau: [0.0; 4],
            ramp: 1.0,
            started: false,
            exit: None,
            keep: None,
        }
    }
}

impl CycleWork for DummyWork {
    type Record = Record;

    fn on_start(&mut self, _thread: &RtThreadInfo) -> Result<(), String> {
        self.started = true;
        // Last thing before the loop: count this thread from now on.
        alloc::count_on(self.slot);
        Ok(())
    }

    fn cycle(&mut self, ctx: &CycleContext) -> CycleOutcome<Record> {
        let t = ctx.cycle as f64 * 1e-4;
        let mut e = [0.0; 4];
        let joints = self.q.iter_mut().zip(self.tau.iter_mut()).zip(e.iter_mut());
        for (i, ((q, tau), e)) in joints.enumerate() {
            let reference = (t * (i as f64 + 1.0)).sin();
            *q += 0.1 * (reference - *q);
            *e = reference - *q;
            *tau = self.ramp * (50.0 * *e).clamp(-10.0, 10.0);
        }
        if self.allocate_at == Some(ctx.cycle) {
            self.keep = Some(Box::new(ctx.cycle));
        }
        let (state, done) = match ctx.stop_level() {
            StopLevel::None => (RunState::Running, false),
            StopLevel::Controlled => {
                self.ramp = (self.ramp - 0.005).max(0.0); // 200 cycles to zero
                (RunState::Stopping, self.ramp == 0.0)
            }
            StopLevel::Immediate => {
                self.ramp = 0.0;
                self.tau = [0.0; 4];
                (RunState::Stopping, true)
            }
        };
        let rec = Record {
            cycle: ctx.cycle,
            wake_latency_ns: ctx.wake_latency_ns,
            q: self.q,
            qd: [0.0; 4],
            tau: self.tau,
            err: e,
            x_op: [self.q[0] - self.q[1], self.q[2] + self.q[3]],
            misc: [self.ramp, t, 0.0, 0.0],
            state: state as u8,
        };
        if done {
            CycleOutcome::stop(RunState::Disabled, Some(rec))
        } else {
            CycleOutcome::cont(state, Some(rec))
        }
    }

    fn on_exit(&mut self, exit: LoopExit) -> Option<Record> {
        // First thing after the loop: stop counting.
        alloc::count_off();
        self.exit = Some(exit);
        None
    }
}

const CYCLES: u64 = 10_000;

struct Outcome {
    allocs: u64,
    frees: u64,
    cycles: u64,
    written: Option<u64>,
    pushed_ok: bool,
    notices: Vec<Notice>,
    summary: String,
}

/// Runs the dummy work at 10 kHz for ≥ `CYCLES` cycles, then a controlled stop.
fn run(slot: usize, allocate_at: Option<u64>) -> Outcome {
    alloc::reset(slot);
    let dir = std::env::temp_dir().join(format!("dualv-rt-alloc-{}-{slot}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let notices = Arc::new(std::sync::Mutex::new(Vec::new()));
    let cfg = RtConfig {
        rate_hz: 10_000.0,
        thread: RtThreadConfig {
            name: format!("rt-alloc-{slot}"),
            priority: 80,
            mode: RtMode::BestEffort,
            ..RtThreadConfig::default()
        },
        lock_memory: true,
        ring_capacity: 16_384,
        out_dir: Some(dir.clone()),
        supervisor: SupervisorConfig {
            enabled: true,
            watchdog: Some(Duration::from_millis(200)),
            poll: Duration::from_millis(5),
            status_every: Duration::from_millis(100),
            sink: NotifySink::Capture(Arc::clone(&notices)),
        },
        ..RtConfig::default()
    };
    let fmt = fn_formatter(|r: &Record, out: &mut dyn Write| {
        writeln!(
            out,
            "{},{},{:.6},{:.6},{:.6},{:.6},{}",
            r.cycle, r.wake_latency_ns, r.tau[0], r.tau[1], r.tau[2], r.tau[3], r.state
        )
    });
    let stop = StopRequests::new();
    let run = start_periodic(
        &cfg,
        DummyWork::new(slot, allocate_at),
        Telemetry::to_file(LoggerConfig::new(dir.join("telemetry.csv")), fmt),
        Arc::clone(&stop),
    )
    .expect("start");
    let t0 = Instant::now();
    while run.heartbeat().cycles() < CYCLES && !run.is_finished() {
        assert!(t0.elapsed() < Duration::from_secs(60), "loop too slow");
        std::thread::sleep(Duration::from_millis(5));
    }
    stop.request(); // controlled stop: the work ramps torque to zero over 200 cycles
    let out = run.wait().expect("run");
    let work = out.work.as_ref().expect("the control thread did not panic");
    assert!(work.started);
    assert_eq!(out.exit, LoopExit::Completed);
    assert_eq!(work.exit, Some(LoopExit::Completed));
    assert!(dir.join("rt-stats.json").exists());
    let telemetry = std::fs::read_to_string(dir.join("telemetry.csv")).expect("telemetry");
    let pushed_ok =
        telemetry.lines().count() as u64 + out.stats.telemetry_dropped == out.stats.cycles;
    let _ = std::fs::remove_dir_all(&dir);
    let notices = notices.lock().expect("notices").clone();
    Outcome {
        allocs: alloc::allocations(slot),
        frees: alloc::frees(slot),
        cycles: out.stats.cycles,
        written: out.stats.telemetry_written,
        pushed_ok,
        notices,
        summary: out.stats.summary_line(),
    }
}

#[test]
fn the_control_cycle_allocates_nothing() {
    let o = run(1, None);
    println!("{}", o.summary);
    assert!(o.cycles >= CYCLES + 200, "ran {} cycles", o.cycles);
    assert_eq!(
        o.allocs, 0,
        "allocations on the control thread during the loop"
    );
    assert_eq!(o.frees, 0, "frees on the control thread during the loop");
    assert_eq!(o.written, Some(o.cycles), "every record logged");
    assert!(o.pushed_ok);
    assert!(
        o.notices.contains(&Notice::Ready),
        "READY sent once the loop ran"
    );
    assert!(
        o.notices.contains(&Notice::Watchdog),
        "watchdog fed while the loop ran"
    );
    assert!(o.notices.contains(&Notice::Stopping));
}

#[test]
fn the_counter_sees_an_allocation_inside_cycle() {
    let o = run(2, Some(5_000));
    assert!(o.cycles >= CYCLES);
    assert!(
        o.allocs >= 1,
        "one Box::new inside cycle() must be counted, counted {}",
        o.allocs
    );
}
