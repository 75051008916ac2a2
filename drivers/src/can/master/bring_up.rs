//! Bring-up, the blocking phase before the loop (CiA 301 §7.3.2 NMT state machine,
//! CiA 402-2 §7.3): every node heard (boot-up, heartbeat or an SDO answer), NMT
//! pre-operational, identities read (0x1018, 0x1008–0x100A), each node configured by SDO
//! in the order of the CiA 301 notes (PDO communication and mapping objects, §7.2.2;
//! 0x6060 mode 10 CST after 0x6502; 0x1017, 0x1016, 0x6007; 0x6076 and 0x6061 read back
//! and checked), NMT start. Every refusal names the node, the step and the object.
//!
//! The controlword sequences that follow (to *ready to switch on* for `serve`, to
//! *operation enabled* for `run`) are in `enable`.

use std::time::{Duration, Instant};

use super::cyclic::bus_error;
use super::info::axis_list;
use super::sdo_client::SdoFailure;
use super::{CanMaster, NodeRt};
use crate::can::protocol::cia402;
use crate::can::protocol::heartbeat;
use crate::can::protocol::identity::DriveIdentity;
use crate::can::protocol::nmt::{self, NmtCommand};
use crate::can::protocol::pdo::{self, PdoKind, SdoWrite};
use crate::can::protocol::sdo::{self, AbortCode, SdoData, SdoRequest};
use crate::can::transport::bus::CanBus;
use crate::drive::BringUpStep;
use crate::{AXES, DriveError};

/// Bring-up listens this long for boot-up messages and heartbeats before it probes the
/// silent nodes by SDO.
const PROBE_AFTER: Duration = Duration::from_millis(100);

impl<B: CanBus> CanMaster<B> {
    /// Bring-up without the enable sequence: the nodes configured and NMT operational.
    pub(super) fn bring_up_inner(&mut self) -> Result<(), DriveError> {
        self.reset_runtime();
        self.drain(usize::MAX).map_err(bus_error)?;
        self.reset_runtime();
        self.failure = None;
        self.identities.clear();
        self.wait_for_nodes()?;
        for axis in 0..AXES {
            self.send_nmt(NmtCommand::EnterPreOperational, self.nodes[axis].node_id)?;
        }
        // Know which drive is which before writing anything to it.
        for axis in 0..AXES {
            let id = self.read_identity(axis)?;
            self.identities.push(id);
        }
        self.publish_info();
        for axis in 0..AXES {
            self.configure_node(axis)?;
        }
        self.configured = true;
        self.nodes_started = true;
        for axis in 0..AXES {
            self.send_nmt(NmtCommand::Start, self.nodes[axis].node_id)?;
        }
        Ok(())
    }

    fn reset_runtime(&mut self) {
        for n in &mut self.nodes {
            let id = n.node_id;
            *n = NodeRt {
                node_id: id,
                ..NodeRt::default()
            };
        }
        self.last_master_heartbeat = None;
        self.cw_schedule.forget();
    }

    /// Wait until every node has been heard (boot-up, heartbeat or an answer to an SDO
    /// read of 0x1000 device type), at most `boot_timeout`. Nodes not heard within the
    /// first [`PROBE_AFTER`] are probed by that read, re-sent every `sdo_timeout` (a drive
    /// that booted long ago with its heartbeat off sends nothing by itself). Outstanding
    /// probes are waited for, so that their answers do not reach the configuration.
    fn wait_for_nodes(&mut self) -> Result<(), DriveError> {
        let start = Instant::now();
        let deadline = start + self.cfg.boot_timeout;
        let probe_from = start + PROBE_AFTER.min(self.cfg.boot_timeout / 2);
        let mut probed: [Option<Instant>; AXES] = [None; AXES];
        loop {
            let now = Instant::now();
            if self.nodes.iter().all(|n| n.heard) {
                // Let the answers to probes still in flight arrive (bounded).
                let last = probed.iter().flatten().max().copied();
                if let Some(t) = last {
                    let until = t + self.cfg.sdo_timeout;
                    while let Some(wait) = until.checked_duration_since(Instant::now()) {
                        if probed.iter().all(Option::is_none) || wait.is_zero() {
                            break;
                        }
                        self.take_probe_answer(wait, &mut probed)?;
                    }
                }
                return Ok(());
            }
            if now >= deadline {
                let silent: Vec<usize> = (0..AXES).filter(|&a| !self.nodes[a].heard).collect();
                let message = format!(
                    "bring-up refused at BootUp: no boot-up, heartbeat or SDO answer (probe of 0x1000:00) within {} ms (can.boot_timeout_ms) from {}",
                    self.cfg.boot_timeout.as_millis(),
                    axis_list(&self.nodes, &silent)
                );
                return Err(self.refuse(
                    &silent,
                    BringUpStep::BootUp,
                    None,
                    Some(AbortCode::TIMEOUT),
                    AbortCode::TIMEOUT.0,
                    message,
                ));
            }
            for (n, probe) in self.nodes.iter().zip(probed.iter_mut()) {
                if now < probe_from {
                    break;
                }
                let stale =
                    probe.is_none_or(|t| now.saturating_duration_since(t) >= self.cfg.sdo_timeout);
                if !n.heard && stale {
                    let f = sdo::encode_request(
                        n.node_id,
                        &SdoRequest::Upload {
                            index: 0x1000,
                            sub: 0,
                        },
                    );
                    self.bus.send(&f).map_err(bus_error)?;
                    *probe = Some(now);
                }
            }
            let wait = (deadline - now).min(Duration::from_millis(10));
            self.take_probe_answer(wait, &mut probed)?;
        }
    }

    /// Wait at most `wait` for one frame and handle it; an answer to an outstanding probe
    /// (0x1000:00) clears it, any other SDO answer is counted unexpected.
    fn take_probe_answer(
        &mut self,
        wait: Duration,
        probed: &mut [Option<Instant>; AXES],
    ) -> Result<(), DriveError> {
        if let Some(f) = self.recv_one(wait).map_err(bus_error)?
            && let Some((axis, r)) = self.dispatch(&f, false)
        {
            if r.object() == Some((0x1000, 0)) && probed[axis].is_some() {
                probed[axis] = None;
            } else {
                self.counters.sdo_unexpected += 1;
            }
        }
        Ok(())
    }

    /// 0x1018 (vendor id required; product, revision, serial optional) and 0x1008..0x100A
    /// (optional strings), then the expected identity of the configuration.
    fn read_identity(&mut self, axis: usize) -> Result<DriveIdentity, DriveError> {
        use BringUpStep as S;
        let vendor_id = self.sdo_read(axis, 0x1018, 1, S::Identity)?.as_u32();
        let mut opt = [None; 3];
        for (sub, v) in (2u8..=4).zip(opt.iter_mut()) {
            *v = self
                .sdo_read_optional(axis, 0x1018, sub, S::Identity)?
                .map(|d| d.as_u32());
        }
        let id = DriveIdentity {
            node_id: self.nodes[axis].node_id,
            vendor_id,
            product_code: opt[0],
            revision: opt[1],
            serial_number: opt[2],
            device_name: self.read_string(axis, 0x1008, "reading device name")?,
            hardware_version: self.read_string(axis, 0x1009, "reading hardware version")?,
            software_version: self.read_string(axis, 0x100A, "reading software version")?,
        };
        if let Some(m) = self.cfg.expected_identity[axis].mismatch(&id) {
            let who = axis_list(&self.nodes, &[axis]);
            let message = format!(
                "bring-up refused at Identity: {who} is not the configured drive: {m} (can.expected_identity of axis {}; the drive says {id})",
                axis + 1
            );
            return Err(self.refuse(&[axis], S::Identity, Some(m.object), None, 0, message));
        }
        Ok(id)
    }

    /// The SDO configuration of one node, in the order of the CiA 301 notes. Required:
    /// the PDO communication and mapping objects of the enabled PDOs and the objects
    /// they map, 0x6060 (with 0x6502 bit 9 when the drive has 0x6502), 0x1017, 0x6076,
    /// 0x6061. Written only when the configuration asks: 0x1016:01 (heartbeat consumer,
    /// `heartbeat_consumer_ms` > 0), 0x6007 (`write_abort_connection_option`).
    fn configure_node(&mut self, axis: usize) -> Result<(), DriveError> {
        self.configure_pdos(axis)?;
        self.configure_drive_objects(axis)?;
        self.check_drive_numbers(axis)
    }

    /// The communication and mapping objects of every RPDO and TPDO (CiA 301 §7.2.2:
    /// disable, clear, map, count, transmission type, enable), in the layout's COB-IDs.
    /// A refused mapping entry names the object that could not be mapped.
    fn configure_pdos(&mut self, axis: usize) -> Result<(), DriveError> {
        use BringUpStep as S;
        let node = self.nodes[axis].node_id;
        let mut writes = Vec::with_capacity(16);
        for kind in [PdoKind::Rpdo, PdoKind::Tpdo] {
            for pdo in 1..=4u8 {
                let (cob_id, m) = self.pdo_setup(kind, pdo, axis, node);
                writes.clear();
                pdo::configuration_writes_with_cob_id(kind, pdo, cob_id, m.as_ref(), &mut writes);
                for &w in &writes {
                    let mapping = matches!(w.index, 0x1600..=0x17FF | 0x1A00..=0x1BFF);
                    let what = if mapping && (1..=8).contains(&w.sub) {
                        let e = w.data.as_u32();
                        format!(
                            "required object 0x{:04X}:{:02X} (a PDO mapping entry) could not be mapped into",
                            e >> 16,
                            (e >> 8) & 0xFF
                        )
                    } else {
                        "writing required PDO object".to_owned()
                    };
                    match self.sdo(
                        axis,
                        SdoRequest::Download {
                            index: w.index,
                            sub: w.sub,
                            data: w.data,
                        },
                    ) {
                        Ok(_) => {}
                        // A drive with fewer PDOs has nothing to switch off.
                        Err(SdoFailure::Abort(c)) if m.is_none() && c == AbortCode::NO_OBJECT => {}
                        Err(e) => {
                            let err =
                                self.sdo_refusal(axis, S::PdoMapping, (w.index, w.sub), &what, e);
                            // Name the missing object itself, not only where it was mapped.
                            if mapping
                                && (1..=8).contains(&w.sub)
                                && let Some(f) = &mut self.failure
                            {
                                let e = w.data.as_u32();
                                f.object = Some(((e >> 16) as u16, ((e >> 8) & 0xFF) as u8));
                            }
                            return Err(err);
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Mode 10 (CST, after 0x6502 bit 9 says the drive has it), the heartbeat producer
    /// 0x1017, and what the configuration asks of the drive when the master goes silent:
    /// the heartbeat consumer 0x1016:01 and the abort connection option 0x6007.
    fn configure_drive_objects(&mut self, axis: usize) -> Result<(), DriveError> {
        use BringUpStep as S;
        let w = |index, sub, data| SdoWrite { index, sub, data };
        // 0x6502 bit 9 before mode 10; a drive without 0x6502 is judged by 0x6061.
        if let Some(modes) = self.sdo_read_optional(axis, 0x6502, 0, S::ModeOfOperation)? {
            let modes = modes.as_u32();
            if modes & cia402::SUPPORTED_MODE_CST == 0 {
                let who = axis_list(&self.nodes, &[axis]);
                let message = format!(
                    "bring-up refused at ModeOfOperation: {who} does not support cyclic synchronous torque: 0x6502:00 supported drive modes = 0x{modes:08X}, bit 9 (CST) clear; mode 10 not written"
                );
                return Err(self.refuse(
                    &[axis],
                    S::ModeOfOperation,
                    Some((0x6502, 0)),
                    None,
                    modes,
                    message,
                ));
            }
        }
        self.sdo_write(
            axis,
            w(0x6060, 0, SdoData::i8(cia402::MODE_CST)),
            S::ModeOfOperation,
        )?;
        self.sdo_write(
            axis,
            w(0x1017, 0, SdoData::u16(self.cfg.heartbeat_producer_ms)),
            S::SdoConfiguration,
        )?;
        if self.cfg.heartbeat_consumer_ms != 0 {
            let hb_consumer =
                heartbeat::consumer_entry(self.cfg.master_node_id, self.cfg.heartbeat_consumer_ms);
            self.sdo_write_as(
                axis,
                w(0x1016, 1, SdoData::u32(hb_consumer)),
                S::SdoConfiguration,
                "heartbeat consumer (asked by can.heartbeat_consumer_ms > 0): writing",
            )?;
        }
        if self.cfg.write_abort_connection_option {
            self.sdo_write_as(
                axis,
                w(0x6007, 0, SdoData::i16(self.cfg.abort_connection_option)),
                S::SdoConfiguration,
                "abort connection option (asked by can.write_abort_connection_option): writing",
            )?;
        }
        Ok(())
    }

    /// The drive's own numbers read back: rated torque 0x6076 (the unit of every torque
    /// command) and mode display 0x6061 (CST really taken).
    fn check_drive_numbers(&mut self, axis: usize) -> Result<(), DriveError> {
        use BringUpStep as S;
        let rated = self.sdo_read(axis, 0x6076, 0, S::RatedTorque)?.as_u32();
        if rated != self.cfg.rated_torque_mnm {
            let who = axis_list(&self.nodes, &[axis]);
            let message = format!(
                "bring-up refused at RatedTorque: {who} reports 0x6076:00 rated torque = {rated} mN·m, can.rated_torque_mnm = {}",
                self.cfg.rated_torque_mnm
            );
            return Err(self.refuse(
                &[axis],
                S::RatedTorque,
                Some((0x6076, 0)),
                None,
                rated,
                message,
            ));
        }
        let mode = self.sdo_read(axis, 0x6061, 0, S::ModeOfOperation)?.as_i32();
        if mode != i32::from(cia402::MODE_CST) {
            let who = axis_list(&self.nodes, &[axis]);
            let message = format!(
                "bring-up refused at ModeOfOperation: {who} shows 0x6061:00 mode {mode} after mode 10 (CST) was written"
            );
            return Err(self.refuse(
                &[axis],
                S::ModeOfOperation,
                Some((0x6061, 0)),
                None,
                mode as u32,
                message,
            ));
        }
        Ok(())
    }

    /// The COB-ID and mapping of PDO `pdo` of the drive of `axis` in the layout.
    fn pdo_setup(
        &self,
        kind: PdoKind,
        pdo: u8,
        axis: usize,
        node: u8,
    ) -> (u16, Option<pdo::PdoMapping>) {
        let i = usize::from(pdo.clamp(1, 4)) - 1;
        match (kind, self.broadcast) {
            (PdoKind::Rpdo, Some(b)) => b.rpdo(pdo, axis, node),
            (PdoKind::Rpdo, None) => (kind.default_cob_id(pdo, node), self.layout.rpdos[i]),
            (PdoKind::Tpdo, _) => (kind.default_cob_id(pdo, node), self.layout.tpdos[i]),
        }
    }

    pub(super) fn send_nmt(&mut self, cmd: NmtCommand, node: u8) -> Result<(), DriveError> {
        self.bus.send(&nmt::encode(cmd, node)).map_err(bus_error)
    }
}
