//! `--drive mock`: the loopback drive on the rigid-body plant of the configuration, in
//! the scenario asked, from the start pose asked. No hardware is driven.

#[cfg(feature = "fault-injection")]
use std::sync::Arc;

use dualv_config::Config;
#[cfg(feature = "fault-injection")]
use dualv_drivers::FaultInjector;
use dualv_drivers::{LoopbackDrive, Plant};
use dualv_runtime::setup;

use super::{AnyDrive, DriveOptions, Opened, PlantLabel};

/// What the mock keeps until the command ends.
#[derive(Debug)]
pub struct Session {
    /// For `run --inject-fault` (cargo feature `fault-injection`).
    #[cfg(feature = "fault-injection")]
    pub injector: Arc<FaultInjector>,
    pub label: PlantLabel,
}

/// The plant, the command's pre-check, the drive (with the configuration's watchdog),
/// then the warning that the robot is simulated.
pub fn open(cfg: &Config, opts: &DriveOptions<'_>) -> Result<Opened, String> {
    let kin = setup::kinematics(cfg)?;
    let params = setup::plant_params(cfg, opts.scenario);
    let truth = params.lumped_plate(cfg.geometry.plate_joint_spacing_m);
    let plant =
        Plant::new(kin, params, cfg.control.rate_hz, opts.mock_start_pose).map_err(|e| {
            format!(
                "mock start pose {:?} is not reachable: {e}",
                opts.mock_start_pose
            )
        })?;
    if let Some(check) = opts.mock_precheck {
        check()?;
    }
    let drive = LoopbackDrive::new(plant).with_timeout_cycles(cfg.realtime.watchdog_timeout_cycles);
    #[cfg(feature = "fault-injection")]
    let injector = drive.fault_injector();
    tracing::warn!(
        "drive = mock: the robot is SIMULATED (the configured plant advanced in real time); no hardware is driven"
    );
    Ok(Opened {
        drive: AnyDrive::Mock(drive),
        session: super::Session::Mock(Session {
            #[cfg(feature = "fault-injection")]
            injector,
            label: PlantLabel {
                scenario: opts.scenario.name(),
                plant: "simulated (loopback drive)",
                truth,
            },
        }),
    })
}
