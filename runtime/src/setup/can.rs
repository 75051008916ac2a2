//! `[can]` → the CAN backend's configuration, the bus-load line and refusal of
//! `check-config`, and the claim that makes one daemon per bus.

use std::time::Duration;

use dualv_config::CycleLayoutName;
use dualv_config::{CanSection, Config, PdoObject};
use dualv_drivers::can::{BroadcastTorque, CycleLayout};
use dualv_drivers::can::{CanBusConfig, ExpectedIdentity, MappedObject, PdoConfig};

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
