//! `--drive can`: the CiA 402 master on SocketCAN. Opening: `[can]` → the bus
//! configuration, the bus-load summary, the claim of the interface (one master per bus),
//! the socket, the master; then, for `run`, the bring-up with its log, the identities and
//! the redundant-encoder check before any torque (for `serve` these come later, in
//! [`serve_bring_up`]). At the end the counters are printed and, for `run`, the
//! identities added to `rt-stats.json`.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use dualv_config::Config;
use dualv_drivers::Drive;
use dualv_drivers::can::{CanMaster, SharedBusCounters, SharedCanInfo, SocketCanBus};
use dualv_runtime::setup::can::{BusClaim, bus_config, bus_load_summary, claim_bus};
use dualv_runtime::setup::{self, Scenario};

use super::{AnyDrive, Command, Opened, PlantLabel};

/// What the CAN drives keep until the command ends.
#[derive(Debug)]
pub struct Session {
    /// The interface stays claimed until the command has finished with it.
    _claim: BusClaim,
    counters: SharedBusCounters,
    info: SharedCanInfo,
    /// `run` only: the identities and a refusal logged while the bring-up goes on.
    watcher: Option<BringUpLog>,
    pub label: PlantLabel,
}

/// Open the master on the bus for `command`, in the order each command has always
/// taken (see the module documentation of `drive`).
pub fn open(cfg: &Config, interface: Option<&str>, command: Command) -> Result<Opened, String> {
    let mut bus_cfg = bus_config(cfg, interface)?;
    bus_load_summary(cfg)?;
    if command == Command::Serve {
        // The in-loop sequences (enable, fault reset) are bounded in periods: the
        // blocking bring-up's enable_timeout at the control rate.
        bus_cfg.enable_timeout_cycles =
            ((bus_cfg.enable_timeout.as_secs_f64() * cfg.control.rate_hz).ceil() as u32).max(3);
    }
    let claim = claim_bus(&bus_cfg.interface)?;
    let bus = SocketCanBus::open_for_nodes(&bus_cfg.interface, &bus_cfg.node_ids)
        .map_err(|e| format!("cannot open CAN interface {}: {e}", bus_cfg.interface))?;
    let interface = bus_cfg.interface.clone();
    let mut master = CanMaster::new(bus, bus_cfg).map_err(|e| e.to_string())?;
    let counters = master.shared_counters();
    let info = master.shared_info();
    tracing::info!("drive = can: CiA 402 master on {interface}");
    let watcher = match command {
        Command::Run => {
            let watcher = log_bring_up(info.clone());
            // Joint calibration: the redundant encoders must agree before any torque
            // (exit 2). A refusal returns with the log thread still watching, as before.
            crate::calibrate::check_before_enable(&mut master, cfg)?;
            Some(watcher)
        }
        Command::Serve => None,
    };
    // What `simulate` would take as the plate (the emulator's nominal plant); on real
    // drives only a reference for the Θ̂ columns of metrics.json.
    let truth = setup::plant_params(cfg, Scenario::Nominal)
        .lumped_plate(cfg.geometry.plate_joint_spacing_m);
    Ok(Opened {
        drive: AnyDrive::Can(master),
        session: super::Session::Can(Session {
            _claim: claim,
            counters,
            info,
            watcher,
            label: PlantLabel {
                scenario: "can",
                plant: "CiA 402 drives over CAN",
                truth,
            },
        }),
    })
}

/// `serve`, prepared: the blocking bring-up before the loop (boot-up wait, SDO
/// configuration and PDO mapping, NMT start, controlword shutdown until every drive is
/// *ready to switch on*: torque off, never operation enabled), the identities, and the
/// redundant-encoder check; in the loop `enable` then walks switch on → enable operation
/// over the PDOs one step per period, without SDO, waits or allocation
/// (`Drive::request_enable`). Returns the identities as JSON.
pub fn serve_bring_up(
    master: &mut CanMaster<SocketCanBus>,
    cfg: &Config,
) -> Result<Option<serde_json::Value>, String> {
    let info = master.shared_info();
    // Blocking, before the loop: the control thread never sees SDO traffic.
    if let Err(e) = master.bring_up() {
        return Err(match info.snapshot().failure {
            Some(f) => format!("CAN bring-up failed: {e}: {f}"),
            None => format!("CAN bring-up failed: {e}"),
        });
    }
    for (axis, id) in info.snapshot().identities.iter().enumerate() {
        tracing::info!("CAN drive of axis {}: {id}", axis + 1);
    }
    let identities = identities_json(&info);
    // Joint calibration: the redundant encoders must agree before the service may ever
    // enable the drives; otherwise it does not start (exit 2), drives stopped.
    let kin = setup::kinematics(cfg)?;
    if let Err(e) =
        crate::calibrate::startup_check(master, &kin, crate::calibrate::tolerance_m(cfg))
    {
        let _ = master.disable();
        return Err(e);
    }
    tracing::info!(
        "CAN drives up: NMT operational, ready to switch on, torque off (enable walks them to operation enabled)"
    );
    Ok(identities)
}

impl Session {
    /// The bring-up log stopped, the counters on stdout, the identities into
    /// `rt_stats_dir`'s `rt-stats.json` when given; then the claim is released.
    pub fn finish(self, rt_stats_dir: Option<&Path>) {
        if let Some(w) = self.watcher {
            w.finish();
        }
        // Malformed, unexpected and missing frames are counted by the master, never trusted.
        let c = self.counters.snapshot();
        println!("CAN counters: tpdo_missed {:?}, {c:?}", c.tpdo_missed);
        if let Some(dir) = rt_stats_dir {
            add_identities_to_rt_stats(&self.info, dir);
        }
    }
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
fn add_identities_to_rt_stats(info: &SharedCanInfo, out_dir: &Path) {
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
#[derive(Debug)]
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
