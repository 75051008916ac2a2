//! The CAN side of the daemon: `[can]` → the backend's configuration, `dualvd run
//! --drive can`, and `dualvd emulate` (four EMULATED CiA 402 drives on the simulated
//! plant, for vcan tests and for trying the fieldbus path without hardware).

use std::io::BufRead;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use dualv_config::{CanSection, Config, PdoObject};
use dualv_controller::Pose;
use dualv_drivers::can::{
    CanBusConfig, CanMaster, EmulatedPlant, Emulator, EmulatorConfig, FaultCommand, MappedObject,
    PdoConfig, SocketCanBus,
};
use dualv_drivers::{AXES, Drive, Plant};

use crate::rt::StopRequests;
use crate::run_cmd::{RunOptions, run_on_drive};
use crate::setup::{self, Scenario};

fn mapped(object: PdoObject) -> MappedObject {
    match object {
        PdoObject::Controlword => MappedObject::CONTROLWORD,
        PdoObject::TargetTorque => MappedObject::TARGET_TORQUE,
        PdoObject::Statusword => MappedObject::STATUSWORD,
        PdoObject::PositionActual => MappedObject::POSITION_ACTUAL,
        PdoObject::VelocityActual => MappedObject::VELOCITY_ACTUAL,
    }
}

/// The backend's configuration from the `[can]` section (keys the TOML does not carry
/// keep the backend's Dual-V defaults). Only TPDO1 (`tpdo[0]`) is enabled: TPDOs after
/// the first carry velocity, which the controller does not use; they are written to the
/// drives but left disabled to save bus time (the config crate refuses statusword or
/// position in them, and check-config warns about each).
pub fn bus_config(cfg: &Config, interface: Option<&str>) -> Result<CanBusConfig, String> {
    let section: &CanSection = cfg.can.as_ref().ok_or_else(|| {
        format!(
            "{}: no [can] section: the CAN backend needs one (see config/dual-v-can.toml)",
            cfg.origin()
        )
    })?;
    let mut bus = CanBusConfig::dual_v_default();
    bus.interface = interface.unwrap_or(&section.interface).to_owned();
    bus.bitrate_bps = section.bitrate_bps;
    bus.max_bus_load = section.max_bus_load_percent / 100.0;
    bus.node_ids = section.node_ids;
    bus.master_node_id = section.master_node_id;
    bus.encoder_increments_per_rev = section.encoder_increments_per_rev;
    bus.joint_offset_rad = section.joint_offset_rad;
    bus.joint_direction = section.joint_direction;
    bus.rated_torque_mnm = section.rated_torque_mnm;
    bus.torque_limit_nm = cfg.limits.torque_nm;
    bus.boot_timeout = Duration::from_millis(u64::from(section.boot_timeout_ms));
    bus.sdo_timeout = Duration::from_millis(u64::from(section.sdo_timeout_ms));
    bus.pdo_timeout_cycles = section.pdo_timeout_cycles;
    bus.heartbeat_producer_ms = u16::try_from(section.heartbeat_producer_ms).unwrap_or(u16::MAX);
    bus.heartbeat_consumer_ms = u16::try_from(section.heartbeat_consumer_ms).unwrap_or(u16::MAX);
    // SYNC → TPDO wait: by default most of the period, leaving time to compute and write.
    bus.sync_timeout = match section.sync_timeout_us {
        0 => Duration::from_secs_f64(0.6 / cfg.control.rate_hz),
        us => Duration::from_micros(u64::from(us)),
    };
    bus.rpdos = section
        .rpdo
        .iter()
        .map(|p| PdoConfig::new(&p.iter().copied().map(mapped).collect::<Vec<_>>()))
        .collect();
    bus.tpdos = section
        .tpdo
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let entries: Vec<MappedObject> = p.iter().copied().map(mapped).collect();
            if i == 0 {
                PdoConfig::new(&entries)
            } else {
                PdoConfig::disabled(&entries)
            }
        })
        .collect();
    bus.validate()
        .map_err(|e| format!("{}: [can] {e}", cfg.origin()))?;
    Ok(bus)
}

/// Bus-load line for `check-config`, and the refusal with the highest rate that fits.
pub fn bus_load_summary(cfg: &Config) -> Result<Option<String>, String> {
    if cfg.can.is_none() {
        return Ok(None);
    }
    let bus = bus_config(cfg, None)?;
    let rate = cfg.control.rate_hz;
    let load = bus.bus_load_at(rate).map_err(|e| e.to_string())?;
    let max_rate = bus.max_rate_hz().map_err(|e| e.to_string())?;
    let line = format!(
        "CAN bus: {} frames per cycle at {} bit/s, worst case {:.0} µs per cycle, load {:.1} % at {rate} Hz (limit {:.0} %, highest rate that fits {:.0} Hz)",
        1 + 2 * AXES,
        bus.bitrate_bps,
        load.worst_time.as_secs_f64() * 1e6,
        load.worst_load * 100.0,
        bus.max_bus_load * 100.0,
        max_rate
    );
    if load.worst_load > bus.max_bus_load {
        return Err(format!(
            "{}: control.rate_hz = {rate} needs {:.1} % of the CAN bus (worst-case bit stuffing), above can.max_bus_load_percent = {:.0}; the highest rate that fits is {:.0} Hz",
            cfg.origin(),
            load.worst_load * 100.0,
            bus.max_bus_load * 100.0,
            max_rate
        ));
    }
    Ok(Some(line))
}

/// One daemon per CAN bus: an abstract Unix socket named after the interface, held for
/// the process's life (the kernel frees the name when the process ends, however it ends).
#[derive(Debug)]
pub struct BusClaim {
    _socket: std::os::unix::net::UnixListener,
}

/// Claims `interface` for this process, or says that another dualvd drives it.
pub fn claim_bus(interface: &str) -> Result<BusClaim, String> {
    use std::os::linux::net::SocketAddrExt;
    let name = format!("dualvd-can-bus-{interface}");
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())
        .map_err(|e| format!("cannot name the bus claim for {interface}: {e}"))?;
    match std::os::unix::net::UnixListener::bind_addr(&addr) {
        Ok(socket) => Ok(BusClaim { _socket: socket }),
        Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => Err(format!(
            "another dualvd already drives the CAN bus {interface}: one daemon per bus (stop it first)"
        )),
        Err(e) => Err(format!("cannot claim the CAN bus {interface}: {e}")),
    }
}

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
    tracing::info!("drive = can: CiA 402 master on {interface}");
    // Joint calibration: the redundant encoders must agree before any torque (exit 2).
    crate::calibrate::check_before_enable(&mut master, cfg)?;
    let status = run_on_drive(cfg, opts, master, stop, None);
    // Malformed, unexpected and missing frames are counted by the master, never trusted.
    let c = counters.snapshot();
    println!("CAN counters: tpdo_missed {:?}, {c:?}", c.tpdo_missed);
    status
}

/// `dualvd serve --drive can`: the bring-up runs here, before the loop (boot-up wait,
/// SDO configuration and PDO mapping, NMT start, controlword shutdown until every drive
/// is *ready to switch on*: torque off, never operation enabled); then the service loop,
/// in which `enable` walks switch on → enable operation over the PDOs one step per
/// period, without SDO, waits or allocation (`Drive::request_enable`).
pub fn serve_can(
    cfg: &Config,
    config_text: &str,
    opts: &crate::service::ServeOptions,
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
    tracing::info!("drive = can: CiA 402 master on {interface}");
    // What `simulate` would take as the plate (the emulator's nominal plant); on real
    // drives only a reference for the Θ̂ columns of metrics.json.
    let truth = setup::plant_params(cfg, Scenario::Nominal)
        .lumped_plate(cfg.geometry.plate_joint_spacing_m);
    let mut prepared = crate::service::prepare(
        cfg,
        config_text,
        opts,
        master,
        "can",
        "CiA 402 drives over CAN",
        truth,
    )?;
    // Blocking, before the loop: the control thread never sees SDO traffic.
    prepared
        .work
        .drive
        .bring_up()
        .map_err(|e| format!("CAN bring-up failed: {e}"))?;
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
    let status = crate::service::serve_prepared(prepared, opts, stop);
    let c = counters.snapshot();
    println!("CAN counters: tpdo_missed {:?}, {c:?}", c.tpdo_missed);
    status
}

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

/// `dualvd emulate`: four EMULATED CiA 402 drives until SIGINT/SIGTERM. Faults are
/// injected by writing lines (`emcy NODE CODE`, `silent NODE`, `resume NODE`, `bus-off`,
/// `bus-on`) to the `control` FIFO.
pub fn emulate(
    cfg: &Config,
    interface: &str,
    scenario: Scenario,
    start_pose: Pose,
    control: Option<PathBuf>,
    start_offset_increments: [i32; AXES],
    stop: Arc<StopRequests>,
) -> Result<(), String> {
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

#[cfg(test)]
mod claim_tests {
    #[test]
    fn a_bus_is_claimed_once_and_freed_with_its_claim() {
        let iface = format!("test{}", std::process::id());
        let first = super::claim_bus(&iface).expect("first claim");
        let e = super::claim_bus(&iface).expect_err("second claim");
        assert!(e.contains("one daemon per bus"), "{e}");
        drop(first);
        super::claim_bus(&iface).expect("free again");
    }
}
