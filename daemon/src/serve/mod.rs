//! `dualvd serve`: the service a lab operates. It starts Idle (drives brought up, torque
//! off), runs the control loop continuously, and moves only on an explicit command from
//! the Unix socket (`docs/service.md`, `docs/control-protocol.md`).
//!
//! Threads: the control thread (SCHED_FIFO, [`work::ServiceWork`]), the command thread
//! (one `poll` loop over every connection, [`connections`]) and the command worker
//! ([`worker`]), both SCHED_OTHER, the recorder ([`experiments`], SCHED_OTHER), and the
//! supervisor of `rt` (sd_notify READY once the loop runs, STATUS = the state, WATCHDOG
//! while the loop's heartbeat advances). `estop` and `stop` reach the control thread
//! through the stop line ([`stopline`], two atomic counters it reads first every
//! period); other commands through a bounded wait-free SPSC queue of `Copy` commands
//! ([`plan::Command`]); the status comes back through a triple buffer ([`dualv_runtime::rt::triple`]); the
//! telemetry through the SPSC record ring to the recorder.

pub mod commands;
pub mod connections;
pub mod ctl;
pub mod experiments;
pub mod plan;
pub mod protocol;
pub mod recorder;
pub mod recover;
pub mod recovery;
pub mod rolling;
pub mod socket;
pub mod status;
pub mod stopline;
pub mod strict_json;
pub mod targets;
pub mod validate;
pub mod work;
pub mod worker;

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use dualv_config::Config;
use dualv_controller::{LawKind, Pose};
use dualv_drivers::Drive;

use commands::{CommandSide, Queue};
use dualv_runtime::control::ControlStep;
use dualv_runtime::fsutil::claim_output_dir_for;
use dualv_runtime::rt::{self, RtConfig, StopRequests, Telemetry, telemetry_ring};
use dualv_runtime::setup::{self, Scenario};
use experiments::{Registry, RollingLimits};
use status::Snapshot;
use validate::Validator;
use work::{ServiceWork, WorkSettings};

/// Where the unit's socket lives (`RuntimeDirectory=dualv`).
pub const DEFAULT_SOCKET: &str = "/run/dualv/control.sock";
/// The unit's state directory (`StateDirectory=dualv`).
pub const DEFAULT_STATE_DIR: &str = "/var/lib/dualv";
/// Commands waiting for the control thread (one is taken per period).
pub const COMMAND_QUEUE_CAPACITY: usize = 8;

/// Options of `dualvd serve`.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The law and gain set the service starts with (default: the configuration's).
    pub law: Option<LawKind>,
    pub gains: Option<String>,
    pub scenario: Scenario,
    pub socket: PathBuf,
    pub state_dir: PathBuf,
    pub no_rt: bool,
    pub mock_start_pose: Pose,
    pub rolling: RollingLimits,
    /// `--time-base cycles`: the references advance one period per executed cycle (for
    /// emulated drives on a host that cannot keep real time; the mock always does).
    pub cycle_time: bool,
}

/// Everything built before the loop starts (also used by the zero-allocation test).
#[derive(Debug)]
pub struct Prepared<D: Drive> {
    pub work: ServiceWork<D>,
    pub rt: RtConfig,
    pub side: Arc<CommandSide>,
    pub recorder_rx: rt::TelemetryConsumer<status::ServiceRecord>,
    pub registry: Registry,
    /// The state folder, claimed for this service (one daemon per robot's state).
    pub lock: dualv_runtime::fsutil::OutputLock,
}

/// Checks, the law, the rings and the control work, on a drive that is up but not enabled.
pub fn prepare<D: Drive + 'static>(
    cfg: &Config,
    config_text: &str,
    opts: &ServeOptions,
    drive: D,
    scenario: &str,
    plant: &'static str,
    plant_truth: (f64, f64),
) -> Result<Prepared<D>, String> {
    let rate_hz = cfg.control.rate_hz;
    dualv_runtime::setup::host::host_checks(cfg)?;
    // The stop's safety-net timeout counts in the work's own time base (see `run`).
    let cycle_time = opts.cycle_time || drive.steps_simulated_time();
    if opts.cycle_time {
        tracing::warn!(
            "--time-base cycles: the references advance one period per executed cycle, not with the wall clock (emulated drives only)"
        );
    }
    let (law, gains) = setup::stable_law_and_gains(cfg, opts.law, opts.gains.as_deref())?;
    let lock = claim_output_dir_for(&opts.state_dir, "--state-dir")?;
    let kin = setup::kinematics(cfg)?;
    let controller = setup::controller(cfg, law, &gains, rate_hz)?;
    let limits = setup::safety_limits(cfg);
    let step = ControlStep::new(controller, kin, limits);
    let gains_index = dualv_runtime::setup::gain_set_index(cfg, &gains);

    let (producer, consumer) = rtrb::RingBuffer::new(COMMAND_QUEUE_CAPACITY);
    let initial = Snapshot {
        law: law.code(),
        gains_index,
        ..Snapshot::default()
    };
    let (writer, reader) = dualv_runtime::rt::triple::triple_buffer(initial);
    let (record_tx, record_rx) =
        telemetry_ring(cfg.realtime.telemetry_ring_capacity.max(1024) as usize);
    let rt_cfg = &cfg.realtime;
    let validator = Validator::new(cfg.clone(), config_text)?;
    // A brake ends in the box targets must lie in (docs/service.md, "Targets").
    let targets_box = &validator.targets.margin;
    let settings = WorkSettings {
        rate_hz,
        stop_ramp_s: rt_cfg.stop_ramp_s,
        telemetry_every: rt_cfg.telemetry_every,
        workspace_min: targets_box.min,
        workspace_max: targets_box.max,
        gains_index,
    };
    let stops = Arc::new(stopline::StopLine::default());
    let mut work = ServiceWork::new(
        drive,
        step,
        settings,
        consumer,
        Arc::clone(&stops),
        writer,
        record_tx,
    );
    if cycle_time {
        work.use_cycle_time();
    }
    let registry: Registry = Arc::new(Mutex::new(Default::default()));
    let side = Arc::new(CommandSide {
        validator,
        config_text: config_text.to_owned(),
        state_dir: opts.state_dir.clone(),
        scenario: scenario.to_owned(),
        plant,
        plant_truth,
        drives: Mutex::new(None),
        registry: Arc::clone(&registry),
        status: Mutex::new(reader),
        queue: Mutex::new(Queue {
            producer,
            seq: 0,
            next_experiment: 0,
        }),
        stops,
        live: std::sync::OnceLock::new(),
    });
    // A brake then a torque ramp, with a wide margin (a safety net: the work ends the
    // loop itself; on a timeout `on_exit` cuts the torque anyway). No telemetry ring: the
    // service records through its own recorder.
    let mut rt = dualv_runtime::setup::rt::rt_config(
        cfg,
        opts.no_rt,
        cycle_time,
        2.0 * rt_cfg.stop_ramp_s + 10.0,
        &opts.state_dir,
    );
    rt.ring_capacity = 1;
    Ok(Prepared {
        work,
        rt,
        side,
        recorder_rx: record_rx,
        registry,
        lock,
    })
}

/// `dualvd serve` on the drive [`crate::drive::open`] opened for it: the service
/// prepared (state folder claimed, rings, work), then the CAN drives brought up and
/// checked ([`crate::drive::serve_bring_up`]; nothing on the mock), the service, and
/// the drive's session finished (the CAN counters) once it has served.
pub fn serve(
    cfg: &Config,
    config_text: &str,
    opts: &ServeOptions,
    opened: crate::drive::Opened,
    stop: Arc<StopRequests>,
) -> Result<u8, String> {
    let crate::drive::Opened { drive, session } = opened;
    let label = session.plant_label();
    let mut prepared = prepare(
        cfg,
        config_text,
        opts,
        drive,
        label.scenario,
        label.plant,
        label.truth,
    )?;
    let identities = crate::drive::serve_bring_up(&mut prepared.work.drive, cfg)?;
    if let Ok(mut d) = prepared.side.drives.lock() {
        *d = identities;
    }
    let status = serve_prepared(prepared, opts, stop);
    session.finish(None);
    status
}

/// Space set aside in the state folder for `rt-stats.json` (written at exit, when the
/// disk may have filled meanwhile), bytes.
const RT_STATS_RESERVE_BYTES: usize = 256 * 1024;

/// Start the recorder, the socket, the loop and the command thread; wait for the end.
///
/// Exit status: 0 after a clean stop; [`crate::run::EXIT_FAULT`] when the control
/// thread panicked; [`crate::run::EXIT_INCOMPLETE`] (4) when evidence was lost — an
/// experiment's or the rolling log's telemetry, a `metrics.json`, `rt-stats.json` — or the
/// stop was cut short by its timeout.
pub fn serve_prepared<D: Drive + 'static>(
    prepared: Prepared<D>,
    opts: &ServeOptions,
    stop: Arc<StopRequests>,
) -> Result<u8, String> {
    let Prepared {
        work,
        rt,
        side,
        recorder_rx,
        registry,
        lock: _lock,
    } = prepared;
    // Folders a killed daemon left: finished as interrupted before anything new starts.
    let recovered = recovery::finish_leftovers(&opts.state_dir);
    if let Ok(mut r) = registry.lock() {
        r.recording.last = recovered.last;
    }
    let rt_stats_reserve = rt_stats_reserve(&opts.state_dir);
    // The live stream, fed by the recorder thread with every logged record, idle included.
    let taps = live_taps(&side);
    let recorder =
        recorder::spawn_recorder_tapped(&opts.state_dir, registry, recorder_rx, opts.rolling, taps)
            .map_err(|e| e.to_string())?;
    let listener = match socket::bind(&opts.socket) {
        Ok(l) => l,
        Err(e) => {
            recorder.stop();
            return Err(e);
        }
    };
    let mut run = match rt::start_periodic(&rt, work, Telemetry::none(), stop) {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_file(&opts.socket);
            recorder.stop();
            return Err(e.to_string());
        }
    };
    // Once the control thread has ended, before rt-stats.json is written: the recorder
    // drains the last records and closes its files, then the reserve makes room for
    // rt-stats.json, which lists the recorder's problems.
    let recorder = Arc::new(Mutex::new(Some(recorder)));
    let report_slot: Arc<Mutex<Option<recorder::RecorderReport>>> = Arc::default();
    {
        let (recorder, slot) = (Arc::clone(&recorder), Arc::clone(&report_slot));
        run.add_stats_hook(Box::new(move |stats| {
            let taken = recorder.lock().ok().and_then(|mut r| r.take());
            if let Some(h) = taken {
                let report = h.stop();
                stats.problems.extend(report.errors.lines());
                if let Ok(mut s) = slot.lock() {
                    *s = Some(report);
                }
            }
            if let Some(r) = rt_stats_reserve {
                r.release();
            }
        }));
    }
    let stop_recorder = move || -> recorder::RecorderReport {
        let from_hook = report_slot.lock().ok().and_then(|mut s| s.take());
        let left = recorder.lock().ok().and_then(|mut r| r.take());
        match (from_hook, left) {
            (Some(r), _) => r,
            (None, Some(h)) => h.stop(),
            (None, None) => recorder::RecorderReport::default(),
        }
    };
    // The first status a client reads is a period's (the encoders read, the checks run),
    // not the initial snapshot: connections wait in the listen backlog until the loop
    // has run once (as READY=1 does), bounded in case the loop never runs.
    let t0 = std::time::Instant::now();
    while side.snapshot().cycle == 0 && !run.is_finished() && t0.elapsed() < FIRST_PERIOD_WAIT {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let commands = match socket::spawn_listener(listener, opts.socket.clone(), Arc::clone(&side)) {
        Ok(c) => Some(c),
        Err(e) => {
            tracing::error!("cannot start the command thread: {e}; stopping");
            None
        }
    };
    tracing::info!(
        "serving on {} (state in {}): Idle, torque off; the robot moves only on a command",
        opts.socket.display(),
        opts.state_dir.display()
    );
    let output = run.wait();
    if let Some(c) = commands {
        c.stop();
    }
    let mut output = match output {
        Ok(o) => o,
        Err(e) => {
            let _ = stop_recorder();
            return Err(e.to_string());
        }
    };
    let Some(work) = output.work.take() else {
        let report = stop_recorder();
        let m = "FAULT: the control thread panicked; zero torque was written and the drives disabled by the drop guard";
        tracing::error!("{m}");
        println!("{m}");
        for e in report.errors.lines() {
            eprintln!("dualvd: recorder error: {e}");
        }
        return Ok(crate::run::EXIT_FAULT);
    };
    let final_state = work.mode();
    drop(work);
    let report = stop_recorder();
    Ok(ended(&output, final_state, &report, opts))
}

/// How long the command thread waits for the loop's first period before it listens.
const FIRST_PERIOD_WAIT: std::time::Duration = std::time::Duration::from_secs(5);

/// Room set aside in the state folder for `rt-stats.json` (released when it is written,
/// so that a full disk still gets the statistics); `None`, logged, when it cannot be.
fn rt_stats_reserve(state_dir: &std::path::Path) -> Option<dualv_runtime::fsutil::Reserve> {
    dualv_runtime::fsutil::Reserve::create(
        &state_dir.join(".rt-stats.reserve"),
        RT_STATS_RESERVE_BYTES,
    )
    .map_err(|e| {
        tracing::warn!(
            "cannot set {} kB aside for rt-stats.json in {}: {e}",
            RT_STATS_RESERVE_BYTES / 1024,
            state_dir.display()
        )
    })
    .ok()
}

/// The recorder's taps: the live stream when the configuration asks for it.
fn live_taps(side: &CommandSide) -> dualv_runtime::telemetry::Taps {
    let cfg = &side.validator.cfg;
    // The stream is not the robot's safety nor its record: a stream that cannot listen
    // (address in use, or the unit's sandbox without live-telemetry.conf) is logged and
    // the service runs without it, rather than a service that does not come up.
    let live = match dualv_runtime::telemetry::live::start_if_enabled(
        cfg,
        false,
        dualv_runtime::telemetry::live::run_context(cfg, "serve", side.scenario != "robot", true),
    ) {
        Ok(l) => l,
        Err(e) => {
            tracing::error!(
                "live telemetry could not listen, serving without the live stream: {e} (under systemd: install systemd/dualvd.service.d/live-telemetry.conf, docs/telemetry.md)"
            );
            None
        }
    };
    let mut taps = dualv_runtime::telemetry::Taps::new();
    if let Some(l) = live {
        let _ = side.live.set(l.stats());
        taps.push(Box::new(l.feed()));
    }
    taps
}

/// The service's end: the summary, the recorder's errors, and the exit status (0, or
/// [`crate::run::EXIT_INCOMPLETE`] when evidence was lost or the stop was cut short).
fn ended(
    output: &rt::RunOutput<work::ServiceWork<impl Drive>>,
    final_state: plan::Mode,
    report: &recorder::RecorderReport,
    opts: &ServeOptions,
) -> u8 {
    println!("{}", output.stats.summary_line());
    println!(
        "dualvd serve ended {} ({} experiment(s) recorded, {} rolling-log rows this session)",
        final_state.as_str(),
        report.experiments_finished,
        report.rolling_rows
    );
    for e in report.errors.lines() {
        eprintln!("dualvd: recorder error: {e}");
    }
    let stats_lost = output.stats_path.is_none()
        || output
            .stats_path
            .as_deref()
            .is_some_and(|p| p.parent() != Some(opts.state_dir.as_path()));
    if stats_lost {
        let m = match &output.stats_path {
            Some(p) => format!(
                "rt-stats.json could not be written into {} (full disk?): it is at {}",
                opts.state_dir.display(),
                p.display()
            ),
            None => {
                "rt-stats.json could not be written anywhere: the statistics went to stderr".into()
            }
        };
        tracing::error!("{m}");
        eprintln!("dualvd: {m}");
    }
    if report.evidence_lost()
        || stats_lost
        || !output.problems.is_empty()
        || output.exit == rt::LoopExit::StopTimeout
    {
        eprintln!(
            "dualvd: serve exits {} (evidence incomplete: {} experiment(s) with telemetry lost, {} rolling-log rows lost, {} recorder error(s); see the log and runs/*/metrics.json)",
            crate::run::EXIT_INCOMPLETE,
            report.recordings_failed,
            report.rolling_rows_lost,
            report.errors.total()
        );
        return crate::run::EXIT_INCOMPLETE;
    }
    0
}
