//! `dualvd run`: start-up, the real-time loop on a drive, controlled stop, statistics.
//! The drive comes opened (`crate::drive`).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use dualv_config::Config;
use dualv_controller::{LawKind, Pose};
use dualv_drivers::Drive;

use dualv_runtime::control::sequencer::{SequenceTiming, Sequencer};
use dualv_runtime::control::{ControlStep, TelemetryRecord};
use dualv_runtime::fsutil::OutputLock;
use dualv_runtime::fsutil::claim_output_dir;
use dualv_runtime::rt::{
    self, LoggerConfig, LoopExit, RecordFormatter, RtConfig, StopRequests, Telemetry,
};
use dualv_runtime::setup::{self, Scenario};
use dualv_runtime::telemetry::{McapRecording, RunContext, Tapped, mcap_file};
use work::{ControlWork, LawSabotage};

pub mod work;

pub use crate::exit::{EXIT_FAULT, EXIT_INCOMPLETE, EXIT_USAGE};

/// Seconds a controlled stop may take beyond its ramp before it is cut short.
pub const STOP_TIMEOUT_MARGIN_S: f64 = 2.0;

/// A fault to inject into the mock drive at a given time (tests and demonstrations).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InjectedFault {
    /// Axis 1 reports a drive fault (code 0x2310, over-current).
    DriveFault,
    /// Axis 2's encoder jumps by 0.05 rad: the redundant-encoder check must trip.
    EncoderJump,
    /// The law's torque becomes NaN.
    NanTorque,
    /// Axis 3 stops answering.
    Silent,
    /// The drives silently stop producing torque: the following error must trip.
    TorqueLoss,
    /// The control thread panics (a bug): the drop guard must zero the torque.
    Panic,
}

impl InjectedFault {
    /// Parse `KIND@SECONDS`.
    pub fn parse(text: &str) -> Result<(Self, f64), String> {
        let (kind, at) = text
            .split_once('@')
            .ok_or_else(|| format!("--inject-fault expects KIND@SECONDS, got `{text}`"))?;
        let kind = match kind {
            "drive-fault" => Self::DriveFault,
            "encoder-jump" => Self::EncoderJump,
            "nan-torque" => Self::NanTorque,
            "silent" => Self::Silent,
            "torque-loss" => Self::TorqueLoss,
            "panic" => Self::Panic,
            other => {
                return Err(format!(
                    "unknown fault `{other}`: one of drive-fault, encoder-jump, nan-torque, silent, torque-loss, panic"
                ));
            }
        };
        let at: f64 = at
            .parse()
            .map_err(|_| format!("--inject-fault: `{at}` is not a time in seconds"))?;
        if !(at >= 0.0 && at.is_finite()) {
            return Err(format!("--inject-fault: time must be >= 0 s, got {at}"));
        }
        Ok((kind, at))
    }
}

/// Options of `dualvd run`.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub law: Option<LawKind>,
    pub gains: Option<String>,
    pub scenario: Scenario,
    pub duration_s: Option<f64>,
    pub out_dir: PathBuf,
    pub no_rt: bool,
    pub mock_start_pose: Pose,
    pub inject: Option<(InjectedFault, f64)>,
    /// Advance the reference one period per executed cycle instead of by the wall clock
    /// (emulated drives whose plant moves one period per SYNC, on a host that cannot keep
    /// real time). The mock drive always does.
    pub cycle_time: bool,
}

/// The CSV formatter of the real-time telemetry; it also reports faults to the log,
/// from the logger thread, so the control thread never formats anything.
#[derive(Debug, Clone, Copy)]
pub struct CsvTelemetry;

impl RecordFormatter<TelemetryRecord> for CsvTelemetry {
    fn header(&mut self, out: &mut dyn std::io::Write) -> std::io::Result<()> {
        TelemetryRecord::write_header(out, true)
    }
    fn record(
        &mut self,
        record: &TelemetryRecord,
        out: &mut dyn std::io::Write,
    ) -> std::io::Result<()> {
        if record.fault != 0 {
            tracing::error!(
                cycle = record.cycle,
                t_s = record.t_s,
                code = record.fault,
                "FAULT recorded in telemetry: torque zero, drives disabled"
            );
        }
        record.write_csv(out, true)
    }
}

/// `dualvd run` on the drive [`crate::drive::open`] opened for it (the CAN drives already
/// brought up and their encoders checked): the loop, the report, then the drive's
/// session finished (the CAN counters, the identities in `rt-stats.json`) whatever the
/// outcome. Returns the process exit status.
pub fn run(
    cfg: &Config,
    opts: &RunOptions,
    opened: crate::drive::Opened,
    stop: Arc<StopRequests>,
) -> Result<u8, String> {
    let crate::drive::Opened { drive, session } = opened;
    let status = run_on_drive(cfg, opts, drive, stop, session.injector());
    session.finish(Some(&opts.out_dir));
    status
}

/// On the mock, whose start pose is known: refuse an injection the run would never
/// reach (`--inject-fault` later than the end of hold, approach and trajectory).
pub fn check_injection(cfg: &Config, opts: &RunOptions) -> Result<(), String> {
    let Some((fault, at)) = opts.inject else {
        return Ok(());
    };
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let run_s = opts.duration_s.unwrap_or_else(|| trajectory.duration_s());
    let end_s = Sequencer::new(
        trajectory,
        sequence_timing(cfg, run_s),
        opts.mock_start_pose,
    )
    .run_end_s();
    if at >= end_s {
        return Err(format!(
            "--inject-fault {fault:?}@{at}: the run ends at {end_s:.3} s (hold, approach and trajectory), so it would never happen"
        ));
    }
    Ok(())
}

/// Everything `run` starts the loop with.
#[derive(Debug)]
pub struct PreparedRun<D: Drive> {
    pub work: ControlWork<D>,
    pub rt: RtConfig,
    pub sabotage: Arc<LawSabotage>,
    /// The output folder, claimed for this run (released when dropped).
    pub lock: OutputLock,
    /// The law and the gain set the run uses (after the defaults and the checks).
    pub law: LawKind,
    pub gains: String,
}

/// The phases' timing from the configuration, for a trajectory of `run_s` seconds.
fn sequence_timing(cfg: &Config, run_s: f64) -> SequenceTiming {
    let rt_cfg = &cfg.realtime;
    SequenceTiming {
        hold_s: rt_cfg.hold_s,
        approach_speed_m_s: rt_cfg.approach_speed_m_s,
        approach_speed_rad_s: rt_cfg.approach_speed_deg_s.to_radians(),
        run_s,
        stop_ramp_s: rt_cfg.stop_ramp_s,
    }
}

/// Start-up short of the loop, with nothing enabled yet: claim the output folder,
/// validate the law, the gains (stable at the rate), the duration and the host, build the
/// work and the real-time settings. The drives are enabled by the work's `on_start`, on
/// the control thread, once everything the loop needs is allocated.
pub fn prepare<D: Drive + 'static>(
    cfg: &Config,
    opts: &RunOptions,
    drive: D,
) -> Result<PreparedRun<D>, String> {
    let lock = claim_output_dir(&opts.out_dir)?;
    let rate_hz = cfg.control.rate_hz;
    dualv_runtime::setup::host::host_checks(cfg)?;
    let (law, gains) = setup::stable_law_and_gains(cfg, opts.law, opts.gains.as_deref())?;
    let kin = setup::kinematics(cfg)?;
    let controller = setup::controller(cfg, law, &gains, rate_hz)?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let run_s = match opts.duration_s {
        Some(d) => setup::check_duration_s(d, rate_hz)?,
        None => trajectory.duration_s(),
    };
    let rt_cfg = &cfg.realtime;
    let timing = sequence_timing(cfg, run_s);
    // Planned from the trajectory's start for now; `on_start` re-plans from the pose
    // measured once the drives are enabled.
    let start = trajectory.start();
    let sequencer = Sequencer::new(trajectory, timing, start);
    tracing::info!(
        "law {} gains {gains} at {rate_hz} Hz: hold {:.2} s at the measured pose, approach at a safe speed, run {:.1} s",
        law.name(),
        timing.hold_s,
        run_s
    );
    let sabotage = Arc::new(LawSabotage::default());
    let step = ControlStep::new(controller, kin, setup::safety_limits(cfg));
    let mut work = ControlWork::new(
        drive,
        step,
        sequencer,
        rt_cfg.telemetry_every,
        Arc::clone(&sabotage),
    );
    work.set_gain_set_index(setup::gain_set_index(cfg, &gains));
    let cycle_time = opts.cycle_time || work.drive.steps_simulated_time();
    if opts.cycle_time {
        tracing::warn!(
            "--time-base cycles: the reference advances one period per executed cycle, not with the wall clock (emulated drives only)"
        );
        work.use_cycle_time();
    }
    let rt = setup::rt::rt_config(
        cfg,
        opts.no_rt,
        cycle_time,
        rt_cfg.stop_ramp_s + STOP_TIMEOUT_MARGIN_S,
        &opts.out_dir,
    );
    Ok(PreparedRun {
        work,
        rt,
        sabotage,
        lock,
        law,
        gains,
    })
}

pub use crate::drive::Injector;

/// Start-up, the loop, and the report, on any drive.
pub fn run_on_drive<D: Drive + 'static>(
    cfg: &Config,
    opts: &RunOptions,
    drive: D,
    stop: Arc<StopRequests>,
    #[cfg_attr(not(feature = "fault-injection"), allow(unused_variables))] injector: Injector,
) -> Result<u8, String> {
    let simulated = drive.steps_simulated_time();
    let prepared = prepare(cfg, opts, drive)?;
    let live = dualv_runtime::telemetry::live::start_if_enabled(
        cfg,
        false,
        dualv_runtime::telemetry::live::run_context(cfg, "run", simulated, true),
    )?;
    let live_stats = live
        .as_ref()
        .map(dualv_runtime::telemetry::LiveServer::stats);
    let mut taps = dualv_runtime::telemetry::Taps::new();
    if let Some(l) = live {
        taps.push(Box::new(l.feed()));
    }
    let mut logger = LoggerConfig::new(opts.out_dir.join("telemetry.csv"));
    logger.on_error = match cfg.realtime.on_telemetry_error {
        dualv_config::TelemetryErrorPolicy::Stop => rt::TelemetryErrorPolicy::Stop,
        dualv_config::TelemetryErrorPolicy::Continue => rt::TelemetryErrorPolicy::Continue,
    };
    // Every record of telemetry.csv also goes to telemetry.mcap (and to the live stream).
    let ctx = RunContext {
        source: "run",
        simulated,
        gain_sets: cfg.gains.keys().cloned().collect(),
        start_unix_ns: mcap_file::unix_now_ns(),
    };
    let metadata = mcap_file::run_metadata(
        cfg,
        prepared.law.name(),
        &prepared.gains,
        cfg.realtime.telemetry_every,
        if simulated {
            "the drives and the robot: the loopback (mock) drive on the configured simulated plant, advanced in real time"
        } else {
            "nothing that dualvd knows of: real (or externally emulated) CiA 402 drives"
        },
    );
    McapRecording::create(&opts.out_dir.join("telemetry.mcap"), ctx, metadata)
        .map(|m| taps.push(Box::new(m)))?;
    let telemetry = Telemetry::to_file(logger, Tapped::new(CsvTelemetry, taps));
    let _lock = prepared.lock;
    let mut run = rt::start_periodic(&prepared.rt, prepared.work, telemetry, stop)
        .map_err(|e| e.to_string())?;
    if let Some(src) = live_stats {
        run.add_stats_hook(Box::new(move |s| {
            s.live = serde_json::to_value(src.snapshot()).ok();
        }));
    }
    #[cfg(feature = "fault-injection")]
    if let Some((fault, at)) = opts.inject {
        spawn_injection(
            fault,
            at,
            injector,
            prepared.sabotage,
            run.heartbeat().clone(),
            cfg.control.rate_hz,
        );
    }
    let output = run.wait().map_err(|e| e.to_string())?;
    report(&output, &opts.out_dir)
}

/// Trigger an injected fault `at` seconds after the loop starts (counted in cycles).
#[cfg(feature = "fault-injection")]
fn spawn_injection(
    fault: InjectedFault,
    at: f64,
    injector: Injector,
    sabotage: Arc<LawSabotage>,
    heartbeat: Arc<rt::Heartbeat>,
    rate_hz: f64,
) {
    let at_cycle = (at * rate_hz) as u64;
    let _ = std::thread::Builder::new()
        .name("dualv-inject".into())
        .stack_size(rt::thread::SMALL_STACK)
        .spawn(move || {
            while heartbeat.cycles() < at_cycle {
                std::thread::sleep(std::time::Duration::from_micros(200));
            }
            // Bracket the injection between two heartbeat readings: the log line is
            // written after the fact, so its own delay does not blur the measurement.
            let before = heartbeat.cycles();
            let applied = match (fault, injector) {
                (InjectedFault::NanTorque, _) => {
                    sabotage
                        .nan_torque
                        .store(true, std::sync::atomic::Ordering::Relaxed);
                    true
                }
                (InjectedFault::DriveFault, Some(i)) => {
                    i.drive_fault(0, 0x2310);
                    true
                }
                (InjectedFault::EncoderJump, Some(i)) => {
                    i.encoder_jump(1, 50_000);
                    true
                }
                (InjectedFault::Silent, Some(i)) => {
                    i.go_silent(2);
                    true
                }
                (InjectedFault::TorqueLoss, Some(i)) => {
                    i.cut_torque();
                    true
                }
                (InjectedFault::Panic, _) => {
                    sabotage
                        .panic
                        .store(true, std::sync::atomic::Ordering::Relaxed);
                    true
                }
                (_, None) => false,
            };
            let after = heartbeat.cycles();
            if applied {
                tracing::warn!("injected {fault:?} between cycles {before} and {after}");
            } else {
                tracing::error!("--inject-fault {fault:?} needs the mock drive");
            }
        });
}

/// The exit status of a finished run: a fault is a fault whatever else failed
/// ([`EXIT_FAULT`], a panic of the control thread included); a stop cut short by its
/// timeout or lost evidence is [`EXIT_INCOMPLETE`]; a work that refused to start is an
/// error (`Err`, exit [`EXIT_USAGE`]: nothing moved); otherwise 0.
pub fn exit_status<D: Drive>(output: &rt::RunOutput<ControlWork<D>>) -> Result<u8, String> {
    let Some(work) = &output.work else {
        return Ok(EXIT_FAULT);
    };
    if work.fault.is_some() {
        return Ok(EXIT_FAULT);
    }
    if output.exit == LoopExit::StartFailed {
        return Err(output
            .start_error
            .clone()
            .unwrap_or_else(|| "the run did not start".into()));
    }
    if output.exit == LoopExit::StopTimeout
        || !output.problems.is_empty()
        || !output.telemetry_complete()
    {
        return Ok(EXIT_INCOMPLETE);
    }
    Ok(0)
}

/// The run's outcome on stdout and in the log; returns [`exit_status`].
fn report<D: Drive>(output: &rt::RunOutput<ControlWork<D>>, out_dir: &Path) -> Result<u8, String> {
    println!("{}", output.stats.summary_line());
    let telemetry = output
        .logger
        .as_ref()
        .and_then(|l| l.final_path.as_ref())
        .map_or_else(
            || out_dir.display().to_string(),
            |p| p.display().to_string(),
        );
    let files = match &output.stats_path {
        Some(p) => format!("telemetry in {telemetry}, statistics in {}", p.display()),
        None => format!("telemetry in {telemetry}, no statistics file (see the log)"),
    };
    for p in &output.problems {
        println!("PROBLEM: {p}");
    }
    let status = exit_status(output)?;
    match (&output.work, output.exit) {
        (None, _) => {
            let m = "FAULT: the control thread panicked; zero torque was written and the drives disabled by the drop guard";
            tracing::error!("{m}");
            println!("{m}");
        }
        (Some(work), exit) => {
            if let Some(f) = work.fault {
                let m = format!(
                    "FAULT at cycle {} (t = {:.4} s): {}",
                    f.cycle, f.t_s, f.reason
                );
                tracing::error!("{m}");
                println!("{m}");
            } else if exit == LoopExit::StopTimeout {
                let m = format!(
                    "INCOMPLETE STOP: the controlled stop did not finish within its timeout (stop ramp + {STOP_TIMEOUT_MARGIN_S} s): torque set to zero at once and drives disabled"
                );
                tracing::error!("{m}");
                println!("{m}");
            } else {
                println!(
                    "ended {} after {} running cycles{}",
                    work.state().as_str(),
                    work.running_cycles,
                    if status == 0 {
                        ""
                    } else {
                        ", but the evidence is incomplete"
                    }
                );
            }
        }
    }
    println!("{files}");
    Ok(status)
}
