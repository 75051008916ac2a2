//! The commands on the robot or its emulation: `run`, `serve`, `emulate`, `calibrate`,
//! and `ctl` to command a running service.

use std::process::ExitCode;
use std::sync::Arc;

use dualv_runtime::rt::StopRequests;
use dualvd::drive;

use super::{
    CalibrateArgs, CtlArgs, DriveKind, EmulateArgs, RunArgs, ServeArgs, TimeBase, load_config,
    parse_pose,
};

pub fn ctl(a: CtlArgs) -> ExitCode {
    ExitCode::from(dualvd::serve::ctl::run(&a.socket, a.json, &a.command))
}

pub fn emulate(a: EmulateArgs, stop: Arc<StopRequests>) -> Result<(), String> {
    let cfg = load_config(a.config.as_ref())?;
    #[cfg(all(target_os = "linux", feature = "emulator"))]
    {
        dualvd::emulate::emulate(
            &cfg,
            &a.iface,
            a.scenario,
            parse_pose(&a.start_pose)?,
            a.control,
            dualvd::emulate::EmulatedDrives {
                start_offset_increments: dualvd::calibrate::parse_counts(&a.encoder_offset_counts)?,
                heartbeat_producer_default_ms: a.heartbeat_default_ms,
            },
            stop,
        )
    }
    #[cfg(not(all(target_os = "linux", feature = "emulator")))]
    {
        let _ = (cfg, a, stop, parse_pose);
        Err(if cfg!(target_os = "linux") {
            "this dualvd was built without the CAN emulator (cargo feature `emulator`)".into()
        } else {
            "the CAN emulator needs Linux (SocketCAN)".into()
        })
    }
}

pub fn run(a: RunArgs, stop: Arc<StopRequests>) -> Result<u8, String> {
    if a.inject_fault.is_some() && !cfg!(feature = "fault-injection") {
        return Err("--inject-fault: this dualvd was built without the fault-injection hooks (cargo feature `fault-injection`)".into());
    }
    let cfg = load_config(a.config.as_ref())?;
    let opts = dualvd::run::RunOptions {
        law: a.law.map(Into::into),
        gains: a.gains,
        scenario: a.scenario,
        duration_s: a.duration,
        out_dir: a.out,
        no_rt: a.no_rt,
        mock_start_pose: parse_pose(&a.mock_start_pose)?,
        inject: a
            .inject_fault
            .as_deref()
            .map(dualvd::run::InjectedFault::parse)
            .transpose()?,
        cycle_time: a.time_base == TimeBase::Cycles,
    };
    let precheck = || dualvd::run::check_injection(&cfg, &opts);
    let kind = drive_kind(a.drive, a.iface.as_deref());
    let opened = open_for(
        &cfg,
        kind,
        drive::Command::Run,
        &opts.mock_start_pose,
        opts.scenario,
        Some(&precheck),
    )?;
    dualvd::run::run(&cfg, &opts, opened, stop)
}

pub fn serve(a: ServeArgs, stop: Arc<StopRequests>) -> Result<u8, String> {
    let cfg = load_config(a.config.as_ref())?;
    let text = match &a.config {
        Some(path) => std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?,
        None => dualv_config::EMBEDDED_TOML.to_owned(),
    };
    let opts = dualvd::serve::ServeOptions {
        law: a.law.map(Into::into),
        gains: a.gains,
        scenario: a.scenario,
        socket: a.socket,
        state_dir: a.state_dir,
        no_rt: a.no_rt,
        mock_start_pose: parse_pose(&a.mock_start_pose)?,
        rolling: dualvd::serve::experiments::RollingLimits {
            segment_bytes: a.rolling_segment_kib.max(1) * 1024,
            segments: a.rolling_segments,
        },
        cycle_time: a.time_base == TimeBase::Cycles,
    };
    let kind = drive_kind(a.drive, a.iface.as_deref());
    let opened = open_for(
        &cfg,
        kind,
        drive::Command::Serve,
        &opts.mock_start_pose,
        opts.scenario,
        None,
    )?;
    dualvd::serve::serve(&cfg, &text, &opts, opened, stop)
}

/// The drive of `kind` opened for `command` (the mock at `start`, in `scenario`, after
/// the command's `precheck`).
fn open_for(
    cfg: &dualv_config::Config,
    kind: drive::Kind<'_>,
    command: drive::Command,
    start: &dualv_controller::Pose,
    scenario: dualv_runtime::setup::Scenario,
    precheck: Option<&dyn Fn() -> Result<(), String>>,
) -> Result<drive::Opened, String> {
    drive::open(
        cfg,
        &drive::DriveOptions {
            kind,
            command,
            scenario,
            mock_start_pose: *start,
            mock_precheck: precheck,
        },
    )
}

fn drive_kind(kind: DriveKind, interface: Option<&str>) -> drive::Kind<'_> {
    match kind {
        DriveKind::Mock => drive::Kind::Mock,
        DriveKind::Can => drive::Kind::Can { interface },
    }
}

pub fn calibrate(a: CalibrateArgs) -> Result<(), String> {
    if a.drive != DriveKind::Can {
        return Err("calibrate needs --drive can (the mock drive has no encoder offsets)".into());
    }
    let cfg = load_config(a.config.as_ref())?;
    let pose = parse_pose(&a.pose)?;
    #[cfg(target_os = "linux")]
    {
        let opts = dualvd::calibrate::CalibrateOptions {
            pose,
            samples: a.samples,
            out: a.out,
            interface: a.iface,
        };
        dualvd::calibrate::calibrate(&cfg, &opts).map(|_| ())
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (cfg, pose, a);
        Err("the CAN backend needs Linux (SocketCAN)".into())
    }
}
