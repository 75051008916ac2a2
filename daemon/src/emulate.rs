//! `dualvd emulate`: four EMULATED CiA 402 drives on the simulated plant, for vcan tests
//! and for trying the fieldbus path without hardware (cargo feature `emulator`).

use std::io::BufRead;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use dualv_config::Config;
use dualv_controller::Pose;
use dualv_drivers::can::{EmulatedPlant, Emulator, EmulatorConfig, FaultCommand, SocketCanBus};
use dualv_drivers::{AXES, Plant};
use dualv_runtime::rt::StopRequests;
use dualv_runtime::setup::can::bus_config;
use dualv_runtime::setup::{self, Scenario};

/// The simulated plant as the emulator's physics: one control period per SYNC. The
/// emulated bus already delays the torque by one period (an RPDO acts at the next SYNC),
/// so the plant's own actuation delay is set to zero here.
struct PlantForEmulator {
    plant: Plant,
    positions: [f64; AXES],
}

impl EmulatedPlant for PlantForEmulator {
    fn apply_torque_and_step(&mut self, torque_nm: [f64; AXES]) {
        if self.plant.step(&torque_nm.into()).is_ok()
            && let Ok(q) = self.plant.joint_positions()
        {
            self.positions = q.into();
        }
    }
    fn joint_positions_rad(&self) -> [f64; AXES] {
        self.positions
    }
    fn joint_velocities_rad_s(&self) -> Option<[f64; AXES]> {
        self.plant.joint_velocities().ok().map(Into::into)
    }
}

/// How the emulated drives differ from the configuration's nominal ones.
#[derive(Debug, Clone, Copy, Default)]
pub struct EmulatedDrives {
    /// Added to every position actual value (an uncalibrated robot).
    pub start_offset_increments: [i32; AXES],
    /// 0x1017 heartbeat producer time at power on and after an NMT reset (ms; 0 = off, as
    /// CiA 301's default), until the master writes its own.
    pub heartbeat_producer_default_ms: u16,
}

/// `dualvd emulate`: four EMULATED CiA 402 drives until SIGINT/SIGTERM. Faults are
/// injected by writing lines (`emcy NODE CODE`, `silent NODE`, `resume NODE`, `bus-off`,
/// `bus-on`) to the `control` FIFO.
pub fn emulate(
    cfg: &Config,
    interface: &str,
    scenario: Scenario,
    start_pose: Pose,
    control: Option<PathBuf>,
    drives: EmulatedDrives,
    stop: Arc<StopRequests>,
) -> Result<(), String> {
    let start_offset_increments = drives.start_offset_increments;
    let bus_cfg = bus_config(cfg, Some(interface))?;
    let kin = setup::kinematics(cfg)?;
    let mut params = setup::plant_params(cfg, scenario);
    params.actuation_delay_periods = 0;
    let plant = Plant::new(kin, params, cfg.control.rate_hz, start_pose)
        .map_err(|e| format!("start pose: {e}"))?;
    let positions = plant.joint_positions().map_err(|e| e.to_string())?.into();
    let mut ecfg = EmulatorConfig::from(&bus_cfg);
    // An uncalibrated robot: every position actual value shifted by a known amount.
    ecfg.start_offset_increments = start_offset_increments;
    ecfg.heartbeat_producer_default_ms = drives.heartbeat_producer_default_ms;
    let mut emulator = Emulator::new(ecfg, PlantForEmulator { plant, positions });
    let faults = emulator.fault_injection();
    let mut bus = SocketCanBus::open(interface)
        .map_err(|e| format!("cannot open CAN interface {interface}: {e}"))?;
    eprintln!(
        "dualvd emulate: EMULATED CiA 402 drives (not hardware) on {interface}, nodes {:?}, simulated plant ({} scenario), encoder shift {:?} increments",
        bus_cfg.node_ids,
        scenario.name(),
        start_offset_increments
    );
    if let Some(fifo) = control {
        make_fifo(&fifo)?;
        let faults = faults.clone();
        std::thread::Builder::new()
            .name("dualv-emulate-control".into())
            .spawn(move || {
                loop {
                    let Ok(file) = std::fs::File::open(&fifo) else {
                        return;
                    };
                    for line in std::io::BufReader::new(file).lines().map_while(Result::ok) {
                        let line = line.trim();
                        if line.is_empty() {
                            continue;
                        }
                        match FaultCommand::parse(line) {
                            Ok(c) => {
                                eprintln!("dualvd emulate: injecting `{line}`");
                                faults.apply(c);
                            }
                            Err(e) => {
                                eprintln!("dualvd emulate: ignored control line `{line}`: {e}")
                            }
                        }
                    }
                }
            })
            .map_err(|e| e.to_string())?;
    }
    let stopped = Arc::new(AtomicBool::new(false));
    {
        let stopped = Arc::clone(&stopped);
        std::thread::Builder::new()
            .name("dualv-emulate-stop".into())
            .spawn(move || {
                while stop.count() == 0 {
                    std::thread::sleep(Duration::from_millis(20));
                }
                stopped.store(true, Ordering::Relaxed);
            })
            .map_err(|e| e.to_string())?;
    }
    let stats = emulator
        .run(&mut bus, &stopped)
        .map_err(|e| format!("emulator bus error: {e}"))?;
    eprintln!("dualvd emulate: stopped: {stats:?}");
    Ok(())
}

fn make_fifo(path: &std::path::Path) -> Result<(), String> {
    use std::os::unix::ffi::OsStrExt;
    if path.exists() {
        return Ok(());
    }
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).map_err(|e| e.to_string())?;
    // SAFETY: a valid NUL-terminated path; mkfifo has no other preconditions.
    let rc = unsafe { libc::mkfifo(c.as_ptr(), 0o600) };
    if rc != 0 {
        return Err(format!(
            "cannot create control FIFO {}: {}",
            path.display(),
            std::io::Error::last_os_error()
        ));
    }
    Ok(())
}
