//! The real-time machinery of `dualvd`, generic over the work done per cycle.
//!
//! The control law, the drives and the safety supervisor plug in as one [`CycleWork`];
//! [`start_periodic`] (then [`PeriodicRun::wait`]) does the rest:
//!
//! 1. locks memory (`mlockall`), per [`RtConfig::lock_memory`] and [`RtMode`];
//! 2. creates the telemetry ring and starts the logger thread (if telemetry is wanted);
//! 3. starts the supervisor thread (sd_notify READY / WATCHDOG / STATUS, only under systemd);
//! 4. spawns the control thread: SCHED_FIFO at the configured priority, pinned, stack
//!    pre-faulted; calls [`CycleWork::on_start`]; then, every period, sleeps to the absolute
//!    deadline, measures the wake-up latency, runs [`CycleWork::cycle`] (timed with
//!    `CLOCK_MONOTONIC` before/after), records both histograms, pushes the record, bumps
//!    the heartbeat, and checks the stop counter (which the work sees in [`CycleContext`]);
//!    ends when the work returns [`Next::Stop`] (or on an immediate stop, or when a
//!    controlled stop takes longer than [`RtConfig::stop_timeout`], counted in the same
//!    time base as the work's own ramp: wall time or executed cycles); calls
//!    [`CycleWork::on_exit`], whose final record (zero torque, the end state) is pushed
//!    into the ring's critical reserve so that it is never lost;
//! 5. stops the logger (drain, flush, fsync, rename; bounded in time) and the supervisor,
//!    writes `rt-stats.json` atomically (to a fallback place if the folder cannot take it)
//!    and logs the one-line summary. Nothing that fails here hides what the loop did: the
//!    work is handed back with every problem listed in [`RunOutput::problems`], and a
//!    control thread that panicked is reported as [`LoopExit::Panicked`].
//!
//! The per-cycle path allocates nothing, takes no lock, formats nothing, logs nothing and
//! makes no syscall other than `clock_nanosleep` (and whatever the work does); the
//! `daemon/tests/rt_alloc.rs` test proves the "allocates nothing" part.
//!
//! Install the signal handler ([`signals::install_stop_handler`]) and the logging
//! ([`logging::init_logging`]) from `main` before any of this.

pub mod clock;
pub mod histogram;
pub mod logger;
pub mod logging;
pub mod privileges;
pub mod ring;
pub mod signals;
pub mod stats;
pub mod stream_file;
pub mod supervisor;
pub mod thread;
pub mod triple;

use std::path::PathBuf;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

pub use clock::{OverrunPolicy, PeriodicTimer, TimerCounters, monotonic_ns};
pub use histogram::{LatencyHistogram, LatencySummary};
pub use logger::{LogEnd, TelemetryErrorPolicy};
pub use logger::{LoggerConfig, LoggerReport, RecordFormatter, fn_formatter};
pub use ring::{TelemetryConsumer, TelemetryProducer, telemetry_ring};
pub use signals::{StopLevel, StopRequests, install_stop_handler};
pub use stats::RtStats;
pub use supervisor::{Heartbeat, RunState, SupervisorConfig, SupervisorReport};
pub use thread::{RtMode, RtThreadConfig, RtThreadInfo};

/// Errors of the real-time set-up. Each message names the cause and the fix.
#[derive(Debug, thiserror::Error)]
pub enum RtError {
    #[error("cannot lock memory (mlockall): {detail}")]
    MemoryLock { errno: i32, detail: String },
    #[error("cannot run the control thread as SCHED_FIFO priority {priority}: {detail}")]
    Realtime {
        priority: u8,
        errno: Option<i32>,
        detail: String,
    },
    #[error("cannot pin the control thread to CPU {cpu}: {detail}")]
    Affinity { cpu: i32, detail: String },
    #[error("invalid real-time configuration: {0}")]
    Config(String),
    #[error("cannot spawn the {name} thread: {source}")]
    Spawn {
        name: String,
        #[source]
        source: std::io::Error,
    },
    #[error("the {0} thread panicked")]
    Panicked(String),
    #[error("cannot install the SIGINT/SIGTERM/SIGHUP handler: {0}")]
    Signals(String),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// What the work sees at each cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleContext {
    /// Index of this cycle among the executed ones (0, 1, 2, ...).
    pub cycle: u64,
    /// The deadline this cycle was scheduled for (`CLOCK_MONOTONIC`, ns).
    pub deadline_ns: i64,
    /// Wake-up time − deadline, ns.
    pub wake_latency_ns: i64,
    /// The control period, ns (time since the previous cycle's deadline is
    /// `period_ns · (1 + skipped_periods)`).
    pub period_ns: i64,
    /// The previous cycle overran this deadline.
    pub overrun: bool,
    /// Periods skipped before this cycle (overrun policy `skip`).
    pub skipped_periods: u64,
    /// Stop requests so far (signals): 1 = controlled stop (ramp torque down, then return
    /// [`Next::Stop`]), ≥ 2 = immediate stop (this is the last cycle: command zero torque).
    pub stop_requests: u32,
}

impl CycleContext {
    /// [`StopLevel`] of `stop_requests`.
    #[inline]
    pub fn stop_level(&self) -> StopLevel {
        StopLevel::from_count(self.stop_requests)
    }
}

/// Whether the loop goes on after this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Next {
    Continue,
    Stop,
}

/// What one cycle produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutcome<R> {
    /// The telemetry record of this cycle (dropped and counted if the ring is full).
    pub record: Option<R>,
    /// The record must not be lost (a state change, a fault, the last record): it may use
    /// the ring's critical reserve.
    pub critical: bool,
    /// The daemon's state after this cycle (heartbeat, sd_notify STATUS).
    pub state: RunState,
    pub next: Next,
}

impl<R> CycleOutcome<R> {
    /// Continue, in `state`, with `record` (routine).
    #[inline]
    pub fn cont(state: RunState, record: Option<R>) -> Self {
        Self {
            record,
            critical: false,
            state,
            next: Next::Continue,
        }
    }

    /// Last cycle, in `state`, with `record` (always critical).
    #[inline]
    pub fn stop(state: RunState, record: Option<R>) -> Self {
        Self {
            record,
            critical: true,
            state,
            next: Next::Stop,
        }
    }

    /// Marks the record critical when `yes` (a last record stays critical).
    #[inline]
    pub fn critical_if(mut self, yes: bool) -> Self {
        self.critical |= yes;
        self
    }
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopExit {
    /// The work returned [`Next::Stop`].
    Completed,
    /// Two or more stop requests: the loop ended after the cycle that saw them.
    ImmediateStop,
    /// A controlled stop was requested and the work had not finished after
    /// [`RtConfig::stop_timeout`].
    StopTimeout,
    /// [`CycleWork::on_start`] refused to start (e.g. the drives could not be enabled):
    /// no cycle ran.
    StartFailed,
    /// The control thread panicked (the work's `Drop` ran during the unwind).
    Panicked,
}

impl LoopExit {
    /// Kebab-case name (for `rt-stats.json`).
    pub fn as_str(self) -> &'static str {
        match self {
            LoopExit::Completed => "completed",
            LoopExit::ImmediateStop => "immediate-stop",
            LoopExit::StopTimeout => "stop-timeout",
            LoopExit::StartFailed => "start-failed",
            LoopExit::Panicked => "panicked",
        }
    }
}

/// When a controlled stop that has not finished is cut short. Use the time base of the
/// work's own stop ramp, or a host that cannot keep real time cuts every ramp.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopTimeout {
    /// After this much wall time since the first stop request (the work's reference
    /// follows the wall clock).
    Wall(Duration),
    /// After this many executed cycles since the first stop request (the work's reference
    /// advances one period per executed cycle).
    Cycles(u64),
}

/// The work done every control period (the lead's control law + drive + safety supervisor).
///
/// `cycle` runs on the SCHED_FIFO thread: it must not allocate, lock, log, format, block
/// (beyond the drive's own I/O) or panic. `on_start` and `on_exit` run on the same thread,
/// outside the timed loop, and may do all of that.
pub trait CycleWork: Send + 'static {
    /// One fixed-size telemetry record per cycle.
    type Record: Copy + Send + 'static;

    /// Once, on the control thread, after the real-time set-up (memory locked, stack
    /// pre-faulted, ring and logger running) and right before the first deadline is set
    /// (one period later): the place to enable the drives, so that nothing can fail to
    /// allocate once they are. An error ends the run before any cycle
    /// ([`LoopExit::StartFailed`]); the message is kept in [`LoopResult::start_error`].
    fn on_start(&mut self, _thread: &RtThreadInfo) -> Result<(), String> {
        Ok(())
    }

    /// One period.
    fn cycle(&mut self, ctx: &CycleContext) -> CycleOutcome<Self::Record>;

    /// Once, on the control thread, after the last cycle (e.g. write zero torque and
    /// disable the drives, whatever the reason: a stop timeout or an immediate stop end the
    /// loop without the work's say). The record it returns (e.g. the final zero-torque
    /// state when the loop was cut short) is pushed as critical.
    fn on_exit(&mut self, _exit: LoopExit) -> Option<Self::Record> {
        None
    }
}

/// Settings of the periodic loop and its threads.
#[derive(Debug, Clone)]
pub struct RtConfig {
    /// Control rate, Hz (0 < rate ≤ 100 kHz).
    pub rate_hz: f64,
    pub overrun: OverrunPolicy,
    /// Control thread: name, SCHED_FIFO priority, CPU (-1 none), [`RtMode`], stack.
    pub thread: RtThreadConfig,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` before starting (a failure is fatal in
    /// [`RtMode::Required`], a loud warning otherwise).
    pub lock_memory: bool,
    /// Telemetry ring capacity, records.
    pub ring_capacity: usize,
    /// After the first stop request, end the loop anyway after this long.
    pub stop_timeout: StopTimeout,
    /// Where `rt-stats.json` goes (`None`: not written).
    pub out_dir: Option<PathBuf>,
    /// sd_notify; [`SupervisorConfig::from_env`] by default.
    pub supervisor: SupervisorConfig,
}

impl Default for RtConfig {
    fn default() -> Self {
        Self {
            rate_hz: 10_000.0,
            overrun: OverrunPolicy::Skip,
            thread: RtThreadConfig::default(),
            lock_memory: true,
            ring_capacity: 8192,
            stop_timeout: StopTimeout::Wall(Duration::from_secs(5)),
            out_dir: None,
            supervisor: SupervisorConfig::from_env(),
        }
    }
}

/// A formatter for runs without telemetry file.
#[derive(Debug, Clone, Copy, Default)]
pub struct Discard;

impl<R> RecordFormatter<R> for Discard {
    fn record(&mut self, _record: &R, _out: &mut dyn std::io::Write) -> std::io::Result<()> {
        Ok(())
    }
}

/// Where the telemetry goes: [`Telemetry::to_file`] or [`Telemetry::none`].
#[derive(Debug)]
pub struct Telemetry<F> {
    inner: Option<(LoggerConfig, F)>,
}

impl<F> Telemetry<F> {
    /// Records to `logger.path` through `formatter`.
    pub fn to_file(logger: LoggerConfig, formatter: F) -> Self {
        Self {
            inner: Some((logger, formatter)),
        }
    }
}

impl Telemetry<Discard> {
    /// No telemetry: no ring, no logger thread; records are ignored.
    pub fn none() -> Self {
        Self { inner: None }
    }
}

/// What the control thread hands back.
#[derive(Debug)]
pub struct LoopResult<W> {
    pub work: W,
    pub exit: LoopExit,
    pub cycles: u64,
    pub timer: TimerCounters,
    pub wake: LatencyHistogram,
    pub compute: LatencyHistogram,
    pub thread: RtThreadInfo,
    /// First deadline to the end of the last cycle, ns.
    pub duration_ns: i64,
    pub stop_requests: u32,
    pub telemetry_pushed: u64,
    /// Why [`CycleWork::on_start`] refused to start ([`LoopExit::StartFailed`]).
    pub start_error: Option<String>,
}

impl<W> LoopResult<W> {
    /// The work, and the rest of the result without it.
    fn split(self) -> (W, LoopResult<()>) {
        let rest = LoopResult {
            work: (),
            exit: self.exit,
            cycles: self.cycles,
            timer: self.timer,
            wake: self.wake,
            compute: self.compute,
            thread: self.thread,
            duration_ns: self.duration_ns,
            stop_requests: self.stop_requests,
            telemetry_pushed: self.telemetry_pushed,
            start_error: self.start_error,
        };
        (self.work, rest)
    }
}

impl LoopResult<()> {
    /// What is known of a loop whose thread panicked: the cycles its heartbeat counted.
    fn panicked(cycles: u64) -> Self {
        LoopResult {
            work: (),
            exit: LoopExit::Panicked,
            cycles,
            timer: TimerCounters::default(),
            wake: LatencyHistogram::new(),
            compute: LatencyHistogram::new(),
            thread: RtThreadInfo::default(),
            duration_ns: 0,
            stop_requests: 0,
            telemetry_pushed: 0,
            start_error: None,
        }
    }
}

/// Everything a finished run produced.
#[derive(Debug)]
pub struct RunOutput<W> {
    /// The work, given back (its final state); `None` when the control thread panicked.
    pub work: Option<W>,
    pub exit: LoopExit,
    pub stats: RtStats,
    /// Where `rt-stats.json` went (the output folder, or the fallback place when the
    /// folder could not take it), when [`RtConfig::out_dir`] is set.
    pub stats_path: Option<PathBuf>,
    pub logger: Option<LoggerReport>,
    pub supervisor: SupervisorReport,
    /// The full histograms (the stats hold their summaries).
    pub wake: LatencyHistogram,
    pub compute: LatencyHistogram,
    /// Why [`CycleWork::on_start`] refused to start.
    pub start_error: Option<String>,
    /// Everything that went wrong besides the loop itself (telemetry I/O, statistics file,
    /// helper threads), each already logged. Empty for a clean run.
    pub problems: Vec<String>,
}

impl<W> RunOutput<W> {
    /// The telemetry file is complete (every record the loop pushed was written, the file
    /// is under its final name). `true` when there was no telemetry.
    pub fn telemetry_complete(&self) -> bool {
        self.logger.as_ref().is_none_or(|l| l.complete)
    }
}

/// A run in progress (see [`start_periodic`]).
#[derive(Debug)]
pub struct PeriodicRun<W: CycleWork> {
    control: JoinHandle<Result<LoopResult<W>, RtError>>,
    logger: Option<logger::LoggerHandle>,
    supervisor: supervisor::SupervisorHandle,
    heartbeat: Arc<Heartbeat>,
    counters: Option<TelemetryCounters>,
    cfg: RtConfig,
    memory_locked: bool,
    stats_hooks: StatsHooks,
}

/// Adds to the statistics once the helpers have stopped (e.g. the live stream's totals).
pub type StatsHook = Box<dyn FnOnce(&mut RtStats) + Send>;

#[derive(Default)]
struct StatsHooks(Vec<StatsHook>);

impl std::fmt::Debug for StatsHooks {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "StatsHooks({})", self.0.len())
    }
}

/// The ring's shared drop counters.
#[derive(Debug, Clone)]
struct TelemetryCounters {
    dropped: Arc<std::sync::atomic::AtomicU64>,
    critical_dropped: Arc<std::sync::atomic::AtomicU64>,
}

impl TelemetryCounters {
    fn read(c: Option<&Self>) -> (u64, u64) {
        use std::sync::atomic::Ordering::Relaxed;
        c.map_or((0, 0), |c| {
            (c.dropped.load(Relaxed), c.critical_dropped.load(Relaxed))
        })
    }
}

impl<W: CycleWork> PeriodicRun<W> {
    /// The heartbeat the control thread writes.
    pub fn heartbeat(&self) -> &Arc<Heartbeat> {
        &self.heartbeat
    }

    /// Telemetry records dropped so far.
    pub fn telemetry_dropped(&self) -> u64 {
        TelemetryCounters::read(self.counters.as_ref()).0
    }

    /// `hook` completes the statistics before `rt-stats.json` is written (after the logger,
    /// and so its taps, have finished).
    pub fn add_stats_hook(&mut self, hook: StatsHook) {
        self.stats_hooks.0.push(hook);
    }

    /// Whether the control thread has ended.
    pub fn is_finished(&self) -> bool {
        self.control.is_finished()
    }

    /// Waits for the loop to end, then stops the logger and the supervisor, writes
    /// `rt-stats.json` (if `out_dir`) and logs the summary line.
    ///
    /// `Err` only when the control thread's real-time set-up failed (no cycle ran, the
    /// work's `on_start` was never called): the telemetry file is then abandoned. Every
    /// later failure is in [`RunOutput::problems`], and a panic of the control thread is
    /// [`LoopExit::Panicked`] with `work: None`.
    pub fn wait(self) -> Result<RunOutput<W>, RtError> {
        let joined = self.control.join();
        let mut problems = Vec::new();
        let res = match joined {
            Ok(Ok(r)) => Some(r),
            Ok(Err(setup)) => {
                if let Some(l) = self.logger {
                    let _ = l.stop(LogEnd::Abandon);
                }
                let _ = self.supervisor.stop();
                return Err(setup);
            }
            Err(_) => {
                let m = "the control thread panicked: the drives were given zero torque and disabled by the work's drop guard; the telemetry is incomplete".to_string();
                tracing::error!("{m}");
                problems.push(m);
                None
            }
        };
        // Stop the helpers whatever happened to the control thread.
        let end = match &res {
            None => LogEnd::Incomplete,
            Some(r) if r.exit == LoopExit::StartFailed => LogEnd::Abandon,
            Some(_) => LogEnd::Complete,
        };
        let logger = self.logger.map(|l| l.stop(end));
        if let Some(l) = &logger {
            problems.extend(l.problems());
        }
        let supervisor = self.supervisor.stop().unwrap_or_else(|e| {
            problems.push(e.to_string());
            SupervisorReport::default()
        });
        let (dropped, critical_dropped) = TelemetryCounters::read(self.counters.as_ref());
        if critical_dropped > 0 {
            let m = format!(
                "{critical_dropped} critical telemetry records (state changes, faults) were lost: the ring's reserve was full"
            );
            tracing::error!("{m}");
            problems.push(m);
        }
        let (work, r) = match res {
            Some(r) => {
                let (work, r) = r.split();
                (Some(work), r)
            }
            None => (None, LoopResult::panicked(self.heartbeat.cycles())),
        };
        let mut stats = RtStats::new(
            stats::StatsInputs {
                rate_hz: self.cfg.rate_hz,
                cycles: r.cycles,
                timer: r.timer,
                policy: self.cfg.overrun,
                telemetry_dropped: dropped,
                telemetry_written: logger.as_ref().map(|l| l.written),
                thread: r.thread,
                memory_locked: self.memory_locked,
                duration_s: r.duration_ns as f64 * 1e-9,
                exit: r.exit.as_str(),
                stop_requests: r.stop_requests,
            },
            r.wake.summary(),
            r.compute.summary(),
        );
        stats.telemetry_critical_dropped = critical_dropped;
        if let Some(l) = &logger {
            stats.telemetry_complete = l.complete;
            stats.telemetry_discarded_after_error = l.discarded_after_error;
            stats.telemetry_file = l.final_path.as_ref().map(|p| p.display().to_string());
        }
        stats.start_error.clone_from(&r.start_error);
        stats.problems.clone_from(&problems);
        for hook in self.stats_hooks.0 {
            hook(&mut stats);
        }
        let stats_path = match &self.cfg.out_dir {
            Some(dir) => match stats.write_with_fallback(dir) {
                Ok(p) => Some(p),
                Err(e) => {
                    problems.push(e);
                    None
                }
            },
            None => None,
        };
        tracing::info!("{}", stats.summary_line());
        Ok(RunOutput {
            work,
            exit: r.exit,
            stats,
            stats_path,
            logger,
            supervisor,
            wake: r.wake,
            compute: r.compute,
            start_error: r.start_error,
            problems,
        })
    }
}

/// Locks memory, starts the logger, the supervisor and the control thread, and returns at
/// once. `stop` is the counter from [`install_stop_handler`] (or [`StopRequests::new`]).
///
/// Everything the loop needs (ring, histograms, logger buffer, the thread and its stack) is
/// allocated here, before the work's [`CycleWork::on_start`] enables anything.
pub fn start_periodic<W, F>(
    cfg: &RtConfig,
    work: W,
    telemetry: Telemetry<F>,
    stop: Arc<StopRequests>,
) -> Result<PeriodicRun<W>, RtError>
where
    W: CycleWork,
    F: RecordFormatter<W::Record> + 'static,
{
    let timer = PeriodicTimer::from_rate_hz(cfg.rate_hz, cfg.overrun)?;
    if cfg.ring_capacity == 0 {
        return Err(RtError::Config(
            "the telemetry ring needs a capacity ≥ 1".into(),
        ));
    }
    let mut memory_locked = false;
    if cfg.lock_memory {
        match privileges::lock_memory() {
            Ok(m) => {
                memory_locked = true;
                tracing::debug!(
                    "memory locked: {} MiB now, RLIMIT_MEMLOCK {}, CAP_IPC_LOCK {}",
                    m.locked_bytes >> 20,
                    m.limit,
                    m.cap_ipc_lock
                );
            }
            Err(e) if cfg.thread.mode == RtMode::Required => return Err(e),
            Err(e) => tracing::warn!(
                "!!! {e}; continuing with memory NOT locked (page faults possible) !!!"
            ),
        }
    }
    let (producer, logger) = match telemetry.inner {
        Some((mut lcfg, fmt)) => {
            let (tx, rx) = telemetry_ring::<W::Record>(cfg.ring_capacity);
            if lcfg.stop.is_none() {
                lcfg.stop = Some(Arc::clone(&stop));
            }
            let handle = logger::spawn_logger(lcfg, rx, fmt)?;
            (Some(tx), Some(handle))
        }
        None => (None, None),
    };
    let counters = producer.as_ref().map(|p| TelemetryCounters {
        dropped: p.drop_counter(),
        critical_dropped: p.critical_drop_counter(),
    });
    let heartbeat = Heartbeat::new();
    let supervisor =
        match supervisor::spawn_supervisor(Arc::clone(&heartbeat), cfg.supervisor.clone()) {
            Ok(s) => s,
            Err(e) => {
                if let Some(l) = logger {
                    let _ = l.stop(LogEnd::Abandon);
                }
                return Err(e);
            }
        };
    let (stop_timeout_ns, stop_timeout_cycles) = match cfg.stop_timeout {
        StopTimeout::Wall(d) => (i64::try_from(d.as_nanos()).unwrap_or(i64::MAX), u64::MAX),
        StopTimeout::Cycles(n) => (i64::MAX, n),
    };
    // Allocated here, moved into the control thread: nothing to allocate there.
    let state = LoopState {
        timer,
        work,
        producer,
        heartbeat: Arc::clone(&heartbeat),
        stop,
        wake: LatencyHistogram::new(),
        compute: LatencyHistogram::new(),
        stop_timeout_ns,
        stop_timeout_cycles,
    };
    let control = match thread::spawn_rt(&cfg.thread, move |info| state.run(info)) {
        Ok(c) => c,
        Err(e) => {
            if let Some(l) = logger {
                let _ = l.stop(LogEnd::Abandon);
            }
            let _ = supervisor.stop();
            return Err(e);
        }
    };
    Ok(PeriodicRun {
        control,
        logger,
        supervisor,
        heartbeat,
        counters,
        cfg: cfg.clone(),
        memory_locked,
        stats_hooks: StatsHooks::default(),
    })
}

/// Everything the control thread owns.
struct LoopState<W: CycleWork> {
    timer: PeriodicTimer,
    work: W,
    producer: Option<TelemetryProducer<W::Record>>,
    heartbeat: Arc<Heartbeat>,
    stop: Arc<StopRequests>,
    wake: LatencyHistogram,
    compute: LatencyHistogram,
    /// [`StopTimeout`], as the two limits (the unused one at its maximum).
    stop_timeout_ns: i64,
    stop_timeout_cycles: u64,
}

impl<W: CycleWork> LoopState<W> {
    /// The control thread's body, after the real-time set-up.
    fn run(mut self, info: RtThreadInfo) -> LoopResult<W> {
        if let Err(message) = self.work.on_start(&info) {
            self.heartbeat.finish();
            if let Some(r) = self.work.on_exit(LoopExit::StartFailed)
                && let Some(p) = self.producer.as_mut()
            {
                p.push_critical(r);
            }
            return LoopResult {
                exit: LoopExit::StartFailed,
                cycles: 0,
                timer: self.timer.counters(),
                thread: info,
                duration_ns: 0,
                stop_requests: self.stop.count(),
                telemetry_pushed: self.producer.as_ref().map_or(0, TelemetryProducer::pushed),
                start_error: Some(message),
                work: self.work,
                wake: self.wake,
                compute: self.compute,
            };
        }
        let period_ns = self.timer.period_ns();
        let mut cycle = 0u64;
        // Time and cycle of the first stop request.
        let mut first_stop: Option<(i64, u64)> = None;
        let mut stop_requests: u32;
        self.timer.start();
        let first_deadline = self.timer.next_deadline_ns();
        let mut t_end: i64;
        // ---- hot path: no allocation, lock, formatting, logging or panic below ----
        let exit = loop {
            let wake = self.timer.wait();
            let t0 = monotonic_ns();
            stop_requests = self.stop.count();
            let ctx = CycleContext {
                cycle,
                deadline_ns: wake.deadline_ns,
                wake_latency_ns: wake.latency_ns,
                period_ns,
                overrun: wake.overrun,
                skipped_periods: wake.skipped,
                stop_requests,
            };
            let out = self.work.cycle(&ctx);
            let t1 = monotonic_ns();
            t_end = t1;
            self.wake.record(wake.latency_ns);
            self.compute.record(t1 - t0);
            if let (Some(p), Some(r)) = (self.producer.as_mut(), out.record) {
                if out.critical {
                    p.push_critical(r);
                } else {
                    p.push(r);
                }
            }
            cycle += 1;
            self.heartbeat.beat(cycle, out.state);
            if out.next == Next::Stop {
                break LoopExit::Completed;
            }
            if stop_requests >= 2 {
                break LoopExit::ImmediateStop;
            }
            if stop_requests == 1 {
                let (since_ns, since_cycle) = *first_stop.get_or_insert((t1, cycle));
                if t1 - since_ns > self.stop_timeout_ns
                    || cycle - since_cycle > self.stop_timeout_cycles
                {
                    break LoopExit::StopTimeout;
                }
            }
        };
        // ---- end of the hot path ----
        self.heartbeat.finish();
        if let Some(r) = self.work.on_exit(exit)
            && let Some(p) = self.producer.as_mut()
        {
            p.push_critical(r);
        }
        let telemetry_pushed = self.producer.as_ref().map_or(0, TelemetryProducer::pushed);
        // Dropping the producer lets the logger see the ring abandoned.
        drop(self.producer);
        LoopResult {
            work: self.work,
            exit,
            cycles: cycle,
            timer: self.timer.counters(),
            wake: self.wake,
            compute: self.compute,
            thread: info,
            duration_ns: t_end - first_deadline,
            stop_requests,
            telemetry_pushed,
            start_error: None,
        }
    }
}

#[cfg(test)]
mod tests;
