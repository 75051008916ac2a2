//! The CAN side of the daemon: `[can]` → the backend's configuration, `dualvd run
//! --drive can`, and `dualvd emulate` (four EMULATED CiA 402 drives on the simulated
//! plant, for vcan tests and for trying the fieldbus path without hardware).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use dualv_config::CycleLayoutName;
use dualv_config::{CanSection, Config, PdoObject};
use dualv_drivers::Drive;
use dualv_drivers::can::{BroadcastTorque, CycleLayout};
use dualv_drivers::can::{
    CanBusConfig, CanMaster, ExpectedIdentity, MappedObject, PdoConfig, SharedCanInfo, SocketCanBus,
};
// What `dualvd emulate` alone needs.
#[cfg(feature = "emulator")]
use {
    dualv_controller::Pose,
    dualv_drivers::can::{EmulatedPlant, Emulator, EmulatorConfig, FaultCommand},
    dualv_drivers::{AXES, Plant},
    std::io::BufRead,
    std::path::PathBuf,
};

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
    bus.enable_timeout = Duration::from_millis(u64::from(section.enable_timeout_ms));
    bus.first_sync_timeout = Duration::from_millis(u64::from(section.first_sync_timeout_ms));
    bus.write_abort_connection_option = section.write_abort_connection_option;
    bus.abort_connection_option = section.abort_connection_option;
    for e in &section.expected_identity {
        if let Some(slot) = bus
            .expected_identity
            .get_mut(usize::from(e.axis).wrapping_sub(1))
        {
            *slot = ExpectedIdentity {
                vendor_id: e.vendor_id,
                product_code: e.product_code,
                revision: e.revision,
                serial_number: e.serial_number,
                device_name: e.device_name.clone(),
            };
        }
    }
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
    bus.cycle_layout = match section.cycle_layout {
        CycleLayoutName::PerNode => CycleLayout::PerNode,
        CycleLayoutName::BroadcastTorque => CycleLayout::BroadcastTorque(BroadcastTorque {
            cob_id: u16::try_from(section.broadcast_cob_id).unwrap_or(u16::MAX),
            controlword_refresh_cycles: section.controlword_refresh_cycles,
        }),
    };
    bus.validate()
        .map_err(|e| format!("{}: [can] {e}", cfg.origin()))?;
    Ok(bus)
}

/// One layout's numbers for `check-config`.
fn layout_summary(bus: &CanBusConfig, layout: &CycleLayout, rate: f64) -> Result<String, String> {
    let p = bus.cycle_profile_of(layout).map_err(|e| e.to_string())?;
    let load = p.bus_load(rate, bus.bitrate_bps);
    let max_rate = p.max_rate_hz(bus.bitrate_bps, bus.max_bus_load).floor();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    Ok(match layout {
        CycleLayout::PerNode => format!(
            "{} frames per cycle at {} bit/s, worst case {:.0} µs per cycle, load {:.1} % at {rate} Hz (limit {:.0} %, highest rate that fits {max_rate:.0} Hz)",
            p.steady.frames,
            bus.bitrate_bps,
            us(load.worst_time),
            load.worst_load * 100.0,
            bus.max_bus_load * 100.0,
        ),
        CycleLayout::BroadcastTorque(b) => format!(
            "{} frames per cycle in steady state ({} with a controlword refresh, {} when every controlword changes; torques on 0x{:03X}, each unchanged controlword resent every {} cycles) at {} bit/s, worst case {:.0} µs per cycle ({:.0} µs busiest), load {:.1} % at {rate} Hz averaged over cycles (limit {:.0} %, highest rate that fits {max_rate:.0} Hz)",
            p.steady.frames,
            p.refresh.frames,
            p.busiest.frames,
            b.cob_id,
            b.controlword_refresh_cycles,
            bus.bitrate_bps,
            us(load.worst_time),
            us(p.busiest_time(bus.bitrate_bps)),
            load.worst_load * 100.0,
            bus.max_bus_load * 100.0,
        ),
    })
}

/// Bus-load line for `check-config`, and the refusal with the highest rate that fits.
pub fn bus_load_summary(cfg: &Config) -> Result<Option<String>, String> {
    if cfg.can.is_none() {
        return Ok(None);
    }
    let bus = bus_config(cfg, None)?;
    let rate = cfg.control.rate_hz;
    let load = bus.bus_load_at(rate).map_err(|e| e.to_string())?;
    let max_rate_exact = bus.max_rate_hz().map_err(|e| e.to_string())?;
    let max_rate = max_rate_exact.floor();
    let other = bus.cycle_layout.other();
    let line = format!(
        "CAN bus: cycle layout {}: {}\n  (cycle layout {} would give: {})",
        bus.cycle_layout.name(),
        layout_summary(&bus, &bus.cycle_layout, rate)?,
        other.name(),
        layout_summary(&bus, &other, rate)?,
    );
    if load.worst_load > bus.max_bus_load {
        return Err(format!(
            "{}: control.rate_hz = {rate} needs {:.1} % of the CAN bus (worst-case bit stuffing, cycle layout {}), above can.max_bus_load_percent = {:.0}; the highest rate that fits is {max_rate:.0} Hz",
            cfg.origin(),
            load.worst_load * 100.0,
            bus.cycle_layout.name(),
            bus.max_bus_load * 100.0,
        ));
    }
    if rate > max_rate_exact {
        return Err(format!(
            "{}: control.rate_hz = {rate}: the busiest CAN cycle (every controlword changing, cycle layout {}) takes {:.0} µs, more than the period; the highest rate that fits is {max_rate:.0} Hz",
            cfg.origin(),
            bus.cycle_layout.name(),
            bus.cycle_profile()
                .map_err(|e| e.to_string())?
                .busiest_time(bus.bitrate_bps)
                .as_secs_f64()
                * 1e6,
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
    let path = out_dir.join(crate::rt::stats::RT_STATS_FILE);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return;
    };
    let Ok(serde_json::Value::Object(mut stats)) = serde_json::from_str(&text) else {
        return;
    };
    stats.insert("can_drives".to_owned(), ids);
    let bytes = serde_json::to_vec_pretty(&serde_json::Value::Object(stats)).unwrap_or_default();
    if let Err(e) = crate::rt::stats::write_file_atomic(&path, &bytes) {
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
    let info = master.shared_info();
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
    let status = crate::service::serve_prepared(prepared, opts, stop);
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

/// The CAN defaults are written on both sides of `bus_config`: the config crate's schema
/// defaults and its `CAN_EXAMPLE_TOML` on one, `dualv_drivers::can::defaults` (behind
/// `CanBusConfig::dual_v_default`) on the other. Through the mapping the example must give
/// the backend's defaults, key for key, so that neither side drifts alone.
#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod default_tests {
    use std::time::Duration;

    use dualv_config::{CAN_EXAMPLE_TOML, Config, EMBEDDED_TOML};
    use dualv_drivers::can::{BroadcastTorque, CanBusConfig, CycleLayout};

    fn mapped(extra: &str) -> (Config, CanBusConfig) {
        let text = format!(
            "{}\n{CAN_EXAMPLE_TOML}{extra}",
            EMBEDDED_TOML.replacen("rate_hz = 10000.0", "rate_hz = 500.0", 1)
        );
        let cfg = Config::from_str(&text, "CAN example").expect("the CAN example is valid");
        let bus = super::bus_config(&cfg, None).expect("the CAN example maps");
        (cfg, bus)
    }

    /// What `dual_v_default` says, with the two values the daemon does not take from
    /// `[can]`: the torque limit (`limits.torque_nm`) and the SYNC → TPDO wait (60 % of
    /// the period when `sync_timeout_us` is left at 0).
    fn expected(cfg: &Config) -> CanBusConfig {
        let mut e = CanBusConfig::dual_v_default();
        e.torque_limit_nm = cfg.limits.torque_nm;
        e.sync_timeout = Duration::from_secs_f64(0.6 / cfg.control.rate_hz);
        e
    }

    #[test]
    fn the_can_example_maps_to_the_backends_defaults() {
        let (cfg, bus) = mapped("");
        assert_eq!(bus, expected(&cfg));
    }

    #[test]
    fn the_broadcast_layout_defaults_agree_too() {
        let (cfg, bus) = mapped("cycle_layout = \"broadcast-torque\"\n");
        let mut e = expected(&cfg);
        e.cycle_layout = CycleLayout::BroadcastTorque(BroadcastTorque::default());
        assert_eq!(bus, e);
    }
}
