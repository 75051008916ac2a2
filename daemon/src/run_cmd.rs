//! `dualvd run`: start-up, the real-time loop on a drive, controlled stop, statistics.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use dualv_config::Config;
use dualv_controller::{Joints, LawKind, Pose};
use dualv_drivers::{Drive, FaultInjector, LoopbackDrive, Plant};

use crate::control::sequencer::{SequenceTiming, Sequencer};
use crate::control::{ControlStep, TelemetryRecord};
use crate::offline::files::prepare_output_dir;
use crate::realtime::{ControlWork, LawSabotage};
use crate::rt::{
    self, LoggerConfig, RecordFormatter, RtConfig, RtMode, RtThreadConfig, StopRequests, Telemetry,
};
use crate::setup::{self, Scenario};

/// Exit status of a run that ended in `Fault` (the unit does not auto-restart on it:
/// after a motion fault a person decides, not systemd).
pub const EXIT_FAULT: u8 = 3;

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
            other => {
                return Err(format!(
                    "unknown fault `{other}`: one of drive-fault, encoder-jump, nan-torque, silent, torque-loss"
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

/// Run on the mock (loopback) drive. Returns the process exit status.
pub fn run_mock(cfg: &Config, opts: &RunOptions, stop: Arc<StopRequests>) -> Result<u8, String> {
    let rate_hz = cfg.control.rate_hz;
    let kin = setup::kinematics(cfg)?;
    let params = setup::plant_params(cfg, opts.scenario);
    let plant = Plant::new(kin, params, rate_hz, opts.mock_start_pose).map_err(|e| {
        format!(
            "mock start pose {:?} is not reachable: {e}",
            opts.mock_start_pose
        )
    })?;
    let drive = LoopbackDrive::new(plant).with_timeout_cycles(cfg.realtime.watchdog_timeout_cycles);
    let injector = drive.fault_injector();
    tracing::warn!(
        "drive = mock: the robot is SIMULATED (rigid-body plant advanced in real time); no hardware is driven"
    );
    run_on_drive(cfg, opts, drive, stop, Some(injector))
}

/// Everything `run` starts the loop with.
#[derive(Debug)]
pub struct PreparedRun<D: Drive> {
    pub work: ControlWork<D>,
    pub rt: RtConfig,
    pub sabotage: Arc<LawSabotage>,
}

/// Start-up short of the loop: validate the law and gains, enable the drives, read the
/// measured pose, plan hold → approach → trajectory, and build the real-time settings.
pub fn prepare<D: Drive + 'static>(
    cfg: &Config,
    opts: &RunOptions,
    mut drive: D,
) -> Result<PreparedRun<D>, String> {
    prepare_output_dir(&opts.out_dir)?;
    let rate_hz = cfg.control.rate_hz;
    let law = match opts.law {
        Some(l) => l,
        None => cfg.law().map_err(|e| e.to_string())?,
    };
    let gains = opts
        .gains
        .clone()
        .unwrap_or_else(|| cfg.control.gains.clone());
    // The robot never runs a gain set the linearised joint loop says is unstable at this rate.
    let stability = cfg
        .check_gain_stability(&gains, law)
        .map_err(|e| e.to_string())?;
    tracing::info!(
        "gain set {gains} at {rate_hz} Hz: spectral radius {:.5} (stable)",
        stability.spectral_radius
    );
    let kin = setup::kinematics(cfg)?;
    let controller = setup::controller(cfg, law, &gains, rate_hz)?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let run_s = opts.duration_s.unwrap_or_else(|| trajectory.duration_s());
    if !(run_s > 0.0 && run_s.is_finite()) {
        return Err(format!(
            "--duration must be a positive number of seconds, got {run_s}"
        ));
    }

    drive
        .enable()
        .map_err(|e| format!("cannot enable the drives: {e}"))?;
    let first = drive
        .read()
        .map_err(|e| format!("first drive reading failed: {e}"))?;
    let measured = kin
        .forward(&Joints::from(first.position_rad))
        .map_err(|e| format!("the measured joints have no forward kinematics: {e}"))?;
    let rt_cfg = &cfg.realtime;
    let timing = SequenceTiming {
        hold_s: rt_cfg.hold_s,
        approach_speed_m_s: rt_cfg.approach_speed_m_s,
        approach_speed_rad_s: rt_cfg.approach_speed_deg_s.to_radians(),
        run_s,
        stop_ramp_s: rt_cfg.stop_ramp_s,
    };
    let sequencer = Sequencer::new(trajectory, timing, measured.pose);
    tracing::info!(
        "law {} gains {gains} at {rate_hz} Hz: hold {:.2} s at the measured pose, approach {:.2} s, run {:.1} s",
        law.name(),
        timing.hold_s,
        sequencer.approach_duration_s(),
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
    if opts.cycle_time {
        tracing::warn!(
            "--time-base cycles: the reference advances one period per executed cycle, not with the wall clock (emulated drives only)"
        );
        work.use_cycle_time();
    }

    let mode = if opts.no_rt {
        tracing::warn!(
            "!!! --no-rt: running WITHOUT real-time scheduling or locked memory; timing is not guaranteed; development only !!!"
        );
        RtMode::BestEffort
    } else {
        RtMode::Required
    };
    let rt = RtConfig {
        rate_hz,
        overrun: match rt_cfg.overrun_policy {
            dualv_config::OverrunPolicy::Skip => rt::OverrunPolicy::Skip,
            dualv_config::OverrunPolicy::RunLate => rt::OverrunPolicy::RunLate,
        },
        thread: RtThreadConfig {
            priority: rt_cfg.priority,
            cpu: rt_cfg.cpu,
            mode,
            ..RtThreadConfig::default()
        },
        lock_memory: rt_cfg.lock_memory && !opts.no_rt,
        ring_capacity: rt_cfg.telemetry_ring_capacity as usize,
        stop_timeout: Duration::from_secs_f64(rt_cfg.stop_ramp_s + 2.0),
        out_dir: Some(opts.out_dir.clone()),
        ..RtConfig::default()
    };
    Ok(PreparedRun { work, rt, sabotage })
}

/// Start-up, the loop, and the report, on any drive.
pub fn run_on_drive<D: Drive + 'static>(
    cfg: &Config,
    opts: &RunOptions,
    drive: D,
    stop: Arc<StopRequests>,
    injector: Option<Arc<FaultInjector>>,
) -> Result<u8, String> {
    let prepared = prepare(cfg, opts, drive)?;
    let telemetry = Telemetry::to_file(
        LoggerConfig::new(opts.out_dir.join("telemetry.csv")),
        CsvTelemetry,
    );
    let run = rt::start_periodic(&prepared.rt, prepared.work, telemetry, stop)
        .map_err(|e| e.to_string())?;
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
    report(&output.work, &opts.out_dir, output.stats.summary_line())
}

/// Trigger an injected fault `at` seconds after the loop starts (counted in cycles).
fn spawn_injection(
    fault: InjectedFault,
    at: f64,
    injector: Option<Arc<FaultInjector>>,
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
                std::thread::sleep(Duration::from_micros(200));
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

fn report<D: Drive>(work: &ControlWork<D>, out_dir: &Path, summary: String) -> Result<u8, String> {
    println!("{summary}");
    match work.fault {
        Some(f) => {
            tracing::error!(
                "FAULT at cycle {} (t = {:.4} s): {}",
                f.cycle,
                f.t_s,
                f.reason
            );
            println!(
                "FAULT at cycle {} (t = {:.4} s): {}",
                f.cycle, f.t_s, f.reason
            );
            println!("telemetry and rt-stats.json in {}", out_dir.display());
            Ok(EXIT_FAULT)
        }
        None => {
            println!(
                "ended {} after {} running cycles; telemetry and rt-stats.json in {}",
                work.state().as_str(),
                work.running_cycles,
                out_dir.display()
            );
            Ok(0)
        }
    }
}
