//! The CAN side of the daemon: `[can]` → the backend's configuration, `dualvd run
//! --drive can`, and `dualvd emulate` (four EMULATED CiA 402 drives on the simulated
//! plant, for vcan tests and for trying the fieldbus path without hardware).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use dualv_config::Config;
use dualv_drivers::Drive;
use dualv_drivers::can::{CanMaster, SharedCanInfo, SocketCanBus};
// What `dualvd emulate` alone needs.
#[cfg(feature = "emulator")]
use {
    dualv_controller::Pose,
    dualv_drivers::can::{EmulatedPlant, Emulator, EmulatorConfig, FaultCommand},
    dualv_drivers::{AXES, Plant},
    std::io::BufRead,
    std::path::PathBuf,
};

use crate::run::{RunOptions, run_on_drive};
use dualv_runtime::rt::StopRequests;
use dualv_runtime::setup::can::{bus_config, bus_load_summary, claim_bus};
use dualv_runtime::setup::{self, Scenario};

/// `dualvd run --drive can`.
pub fn run_can(
    cfg: &Config,
    opts: &RunOptions,
    interface: Option<&str>,
    stop: Arc<StopRequests>,
) -> Result<u8, String> {
    let bus_cfg = bus_config(cfg, interface)?;
    bus_load_summary(cfg)?;
    let _claim = claim_bus(&bus_cfg.interface)?;
    let bus = SocketCanBus::open_for_nodes(&bus_cfg.interface, &bus_cfg.node_ids)
        .map_err(|e| format!("cannot open CAN interface {}: {e}", bus_cfg.interface))?;
    let interface = bus_cfg.interface.clone();
    let mut master = CanMaster::new(bus, bus_cfg).map_err(|e| e.to_string())?;
    let counters = master.shared_counters();
    let info = master.shared_info();
    tracing::info!("drive = can: CiA 402 master on {interface}");
    let watcher = log_bring_up(info.clone());
    // Joint calibration: the redundant encoders must agree before any torque (exit 2).
    crate::calibrate::check_before_enable(&mut master, cfg)?;
    let status = run_on_drive(cfg, opts, master, stop, None);
    watcher.finish();
    // Malformed, unexpected and missing frames are counted by the master, never trusted.
    let c = counters.snapshot();
    println!("CAN counters: tpdo_missed {:?}, {c:?}", c.tpdo_missed);
    add_identities_to_rt_stats(&info, &opts.out_dir);
    status
}

/// The identities as JSON (for `rt-stats.json` and the experiments' `command.json`).
fn identities_json(info: &SharedCanInfo) -> Option<serde_json::Value> {
    let ids = info.snapshot().identities;
    if ids.is_empty() {
        return None;
    }
    let items: Vec<serde_json::Value> = ids
        .iter()
        .filter_map(|i| serde_json::from_str(&i.to_json()).ok())
        .collect();
    Some(serde_json::Value::Array(items))
}

/// `rt-stats.json` gets `can_drives`: the identity of each axis's drive.
fn add_identities_to_rt_stats(info: &SharedCanInfo, out_dir: &std::path::Path) {
    let Some(ids) = identities_json(info) else {
        return;
    };
    let path = out_dir.join(dualv_runtime::rt::stats::RT_STATS_FILE);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return;
    };
    let Ok(serde_json::Value::Object(mut stats)) = serde_json::from_str(&text) else {
        return;
    };
    stats.insert("can_drives".to_owned(), ids);
    let bytes = serde_json::to_vec_pretty(&serde_json::Value::Object(stats)).unwrap_or_default();
    if let Err(e) = dualv_runtime::rt::stats::write_file_atomic(&path, &bytes) {
        tracing::warn!("cannot add the drive identities to {}: {e}", path.display());
    }
}

/// Logs the drives' identities as soon as bring-up has read them, and the reason in
/// words when bring-up is refused (the `DriveError` alone says only the step and code).
struct BringUpLog {
    done: Arc<AtomicBool>,
    join: Option<std::thread::JoinHandle<()>>,
}

impl BringUpLog {
    fn finish(mut self) {
        self.done.store(true, Ordering::Relaxed);
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
    }
}

fn log_bring_up(info: SharedCanInfo) -> BringUpLog {
    let done = Arc::new(AtomicBool::new(false));
    let done2 = Arc::clone(&done);
    let join = std::thread::Builder::new()
        .name("dualv-can-bring-up-log".into())
        .spawn(move || {
            let (mut ids_logged, mut failure_logged) = (false, false);
            loop {
                let last = done2.load(Ordering::Relaxed);
                let now = info.snapshot();
                if !ids_logged && !now.identities.is_empty() {
                    for (axis, id) in now.identities.iter().enumerate() {
                        tracing::info!("CAN drive of axis {}: {id}", axis + 1);
                    }
                    ids_logged = true;
                }
                if !failure_logged && let Some(f) = &now.failure {
                    tracing::error!("CAN {f}");
                    println!("CAN {f}");
                    failure_logged = true;
                }
                if last || failure_logged {
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        })
        .ok();
    BringUpLog { done, join }
}

/// `dualvd serve --drive can`: the bring-up runs here, before the loop (boot-up wait,
/// SDO configuration and PDO mapping, NMT start, controlword shutdown until every drive
/// is *ready to switch on*: torque off, never operation enabled); then the service loop,
/// in which `enable` walks switch on → enable operation over the PDOs one step per
/// period, without SDO, waits or allocation (`Drive::request_enable`).
pub fn serve_can(
    cfg: &Config,
    config_text: &str,
    opts: &crate::serve::ServeOptions,
    interface: Option<&str>,
    stop: Arc<StopRequests>,
) -> Result<u8, String> {
    let mut bus_cfg = bus_config(cfg, interface)?;
    bus_load_summary(cfg)?;
    // The in-loop sequences (enable, fault reset) are bounded in periods: the blocking
    // bring-up's enable_timeout at the control rate.
    bus_cfg.enable_timeout_cycles =
        ((bus_cfg.enable_timeout.as_secs_f64() * cfg.control.rate_hz).ceil() as u32).max(3);
    let _claim = claim_bus(&bus_cfg.interface)?;
    let bus = SocketCanBus::open_for_nodes(&bus_cfg.interface, &bus_cfg.node_ids)
        .map_err(|e| format!("cannot open CAN interface {}: {e}", bus_cfg.interface))?;
    let interface = bus_cfg.interface.clone();
    let master = CanMaster::new(bus, bus_cfg).map_err(|e| e.to_string())?;
    let counters = master.shared_counters();
    let info = master.shared_info();
    tracing::info!("drive = can: CiA 402 master on {interface}");
    // What `simulate` would take as the plate (the emulator's nominal plant); on real
    // drives only a reference for the Θ̂ columns of metrics.json.
    let truth = setup::plant_params(cfg, Scenario::Nominal)
        .lumped_plate(cfg.geometry.plate_joint_spacing_m);
    let mut prepared = crate::serve::prepare(
        cfg,
        config_text,
        opts,
        master,
        "can",
        "CiA 402 drives over CAN",
        truth,
    )?;
    // Blocking, before the loop: the control thread never sees SDO traffic.
    if let Err(e) = prepared.work.drive.bring_up() {
        return Err(match info.snapshot().failure {
            Some(f) => format!("CAN bring-up failed: {e}: {f}"),
            None => format!("CAN bring-up failed: {e}"),
        });
    }
    for (axis, id) in info.snapshot().identities.iter().enumerate() {
        tracing::info!("CAN drive of axis {}: {id}", axis + 1);
    }
    if let Ok(mut d) = prepared.side.drives.lock() {
        *d = identities_json(&info);
    }
    // Joint calibration: the redundant encoders must agree before the service may ever
    // enable the drives; otherwise it does not start (exit 2), drives stopped.
    let kin = setup::kinematics(cfg)?;
    if let Err(e) = crate::calibrate::startup_check(
        &mut prepared.work.drive,
        &kin,
        crate::calibrate::tolerance_m(cfg),
    ) {
        let _ = prepared.work.drive.disable();
        return Err(e);
    }
    tracing::info!(
        "CAN drives up: NMT operational, ready to switch on, torque off (enable walks them to operation enabled)"
    );
    let status = crate::serve::serve_prepared(prepared, opts, stop);
    let c = counters.snapshot();
    println!("CAN counters: tpdo_missed {:?}, {c:?}", c.tpdo_missed);
    status
}

/// The simulated plant as the emulator's physics: one control period per SYNC. The
/// emulated bus already delays the torque by one period (an RPDO acts at the next SYNC),
/// so the plant's own actuation delay is set to zero here.
#[cfg(feature = "emulator")]
struct PlantForEmulator {
    plant: Plant,
    positions: [f64; AXES],
}

#[cfg(feature = "emulator")]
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
#[cfg(feature = "emulator")]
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
#[cfg(feature = "emulator")]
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

#[cfg(feature = "emulator")]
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
