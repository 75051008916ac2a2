//! Cycle layouts: how the commands of one control period travel to the four drives.
//!
//! - [`CycleLayout::PerNode`] (the default): one RPDO per node with controlword and
//!   target torque, every cycle (SYNC + 4 RPDO + 4 TPDO = 9 frames).
//! - [`CycleLayout::BroadcastTorque`]: one RPDO that every drive receives (RPDO1 of each
//!   drive set to the same COB-ID, [`BroadcastTorque::cob_id`]) carrying the four target
//!   torques as INTEGER16 in axis order; each drive maps 0x6071 on its own two bytes and
//!   INTEGER16 dummy entries (0x0003, CiA 301 §7.4.7.1) on the others'. The controlword
//!   goes on RPDO2 of each node (2 bytes, predefined COB-ID 0x300 + node), sent when it
//!   changes and otherwise refreshed (see [`ControlwordSchedule`]). Steady state: SYNC + 1
//!   RPDO + 4 TPDO = 6 frames.
//!
//! Why refresh an unchanged controlword at all: a CiA 402 drive keeps the last
//! controlword it received, so repeating it is not needed in principle; but CAN frames
//! can still be lost to a receiver (overrun of the drive's receive queue, an error
//! passive node, a drive that restarted its communication), and a lost *enable* or
//! *disable* must not stay lost. The master therefore resends each node's unchanged
//! controlword every `controlword_refresh_cycles` cycles (default 100: 0.1 s at 1 kHz,
//! below the drives' 0.3 s heartbeat-consumer time), at most one refresh per cycle so
//! that the refreshes never bunch up (so up to 3 cycles later right after a common send). Safety-relevant sends (disable, a latched fault)
//! send every node's controlword at once, whether or not it changed.

use super::error::{CanConfigError, err};
use crate::AXES;
use crate::can::protocol::frame::{COB_RPDO_BASE, COB_TPDO_BASE};
use crate::can::protocol::pdo::{self, MappedObject, PdoKind, PdoMapping};

// The defaults of the layout's parameters, under their old paths.
pub use super::defaults::{DEFAULT_BROADCAST_COB_ID, DEFAULT_CONTROLWORD_REFRESH_CYCLES};
/// The RPDO number of the broadcast torque.
pub const BROADCAST_RPDO: u8 = 1;
/// The RPDO number of the per-node controlword in the broadcast-torque layout.
pub const CONTROLWORD_RPDO: u8 = 2;

/// The parameters of the broadcast-torque layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BroadcastTorque {
    /// COB-ID every drive's RPDO1 is set to (0x1400:01).
    pub cob_id: u16,
    /// An unchanged controlword is sent again after at most this many cycles.
    pub controlword_refresh_cycles: u32,
}

impl Default for BroadcastTorque {
    fn default() -> Self {
        Self {
            cob_id: DEFAULT_BROADCAST_COB_ID,
            controlword_refresh_cycles: DEFAULT_CONTROLWORD_REFRESH_CYCLES,
        }
    }
}

/// How the commands of a cycle are laid out on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CycleLayout {
    /// One RPDO per node (the configured `rpdos`), every cycle.
    #[default]
    PerNode,
    /// One broadcast torque RPDO + per-node controlword RPDOs on change.
    BroadcastTorque(BroadcastTorque),
}

impl CycleLayout {
    /// The configuration name (`[can] cycle_layout`).
    pub const fn name(&self) -> &'static str {
        match self {
            CycleLayout::PerNode => "per-node",
            CycleLayout::BroadcastTorque(_) => "broadcast-torque",
        }
    }

    /// The other layout, with default parameters (for "what would the other give").
    pub fn other(&self) -> Self {
        match self {
            CycleLayout::PerNode => CycleLayout::BroadcastTorque(BroadcastTorque::default()),
            CycleLayout::BroadcastTorque(_) => CycleLayout::PerNode,
        }
    }
}

impl BroadcastTorque {
    /// Check the parameters against the node ids: the COB-ID must lie in the PDO range
    /// of the predefined connection set (0x181..=0x57F) and be no PDO COB-ID of a
    /// configured node; the refresh bound must let every node be refreshed in turn.
    pub fn validate(&self, node_ids: &[u8; AXES]) -> Result<(), CanConfigError> {
        let id = self.cob_id;
        if !(0x181..=0x57F).contains(&id) {
            return Err(err(
                "broadcast_cob_id",
                format!(
                    "0x{id:03X} outside 0x181..=0x57F (the PDO range of the predefined connection set; default 0x{DEFAULT_BROADCAST_COB_ID:03X})"
                ),
            ));
        }
        for &n in node_ids {
            let n16 = u16::from(n);
            if COB_RPDO_BASE
                .iter()
                .chain(&COB_TPDO_BASE)
                .any(|&b| b + n16 == id)
            {
                return Err(err(
                    "broadcast_cob_id",
                    format!(
                        "0x{id:03X} is a PDO COB-ID of node {n}: choose an id no drive uses (default 0x{DEFAULT_BROADCAST_COB_ID:03X}, the RPDO1 id of the non-existent node 0)"
                    ),
                ));
            }
        }
        let n = self.controlword_refresh_cycles;
        if !(AXES as u32..=100_000).contains(&n) {
            return Err(err(
                "controlword_refresh_cycles",
                format!(
                    "{n} outside {AXES}..=100000 (at most one controlword is refreshed per cycle, so every one of the {AXES} nodes needs a turn)"
                ),
            ));
        }
        Ok(())
    }
}

/// The compiled broadcast-torque layout of the master: `Copy`, no heap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BroadcastLayout {
    /// The parameters.
    pub params: BroadcastTorque,
    /// RPDO1 mapping of each axis (own torque + dummies).
    pub torque_maps: [PdoMapping; AXES],
    /// RPDO2 mapping (controlword), the same for every node.
    pub controlword_map: PdoMapping,
}

impl BroadcastLayout {
    /// Compile; `None` only if the layout does not fit a frame (it always does for 4).
    pub fn new(params: BroadcastTorque) -> Option<Self> {
        let mut torque_maps = [PdoMapping::default(); AXES];
        for (axis, m) in torque_maps.iter_mut().enumerate() {
            *m = pdo::broadcast_torque_mapping(axis, AXES)?;
        }
        let controlword_map = PdoMapping::new(PdoKind::Rpdo, &[MappedObject::CONTROLWORD]).ok()?;
        Some(Self {
            params,
            torque_maps,
            controlword_map,
        })
    }

    /// The RPDO `pdo` (1..=4) of the drive of `axis` (node `node`): its COB-ID and
    /// mapping (`None`: disabled).
    pub fn rpdo(&self, pdo: u8, axis: usize, node: u8) -> (u16, Option<PdoMapping>) {
        match pdo {
            BROADCAST_RPDO => (self.params.cob_id, self.torque_maps.get(axis).copied()),
            CONTROLWORD_RPDO => (
                PdoKind::Rpdo.default_cob_id(pdo, node),
                Some(self.controlword_map),
            ),
            _ => (PdoKind::Rpdo.default_cob_id(pdo, node), None),
        }
    }
}

/// When to send each node's controlword in the broadcast-torque layout: on a change, on
/// a forced send, and otherwise refreshed once `refresh_cycles` cycles have passed since
/// its last send, at most one refresh per cycle (the most overdue). After controlwords
/// were sent together a refresh can wait up to `AXES - 1` cycles more, until the
/// refreshes have spread out; from then on each node's comes every `refresh_cycles`. `Copy`, no heap; one [`ControlwordSchedule::plan`]
/// per cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlwordSchedule {
    refresh_cycles: u32,
    /// Last controlword sent per node; `None`: unknown to the drive (send it).
    last: [Option<u16>; AXES],
    /// Cycles since it was last sent.
    age: [u32; AXES],
}

impl ControlwordSchedule {
    /// A schedule that sends every controlword at the first plan.
    pub fn new(refresh_cycles: u32) -> Self {
        Self {
            refresh_cycles: refresh_cycles.max(1),
            last: [None; AXES],
            age: [0; AXES],
        }
    }

    /// Forget what the drives were sent (after a bring-up, an NMT start, a phase
    /// change): the next plan sends every controlword.
    pub fn forget(&mut self) {
        self.last = [None; AXES];
    }

    /// Which nodes get their controlword frame this cycle, for controlwords `cws`;
    /// `force` sends all. Records the sends (call once per cycle, then send them).
    pub fn plan(&mut self, cws: &[u16; AXES], force: bool) -> [bool; AXES] {
        let mut send = [false; AXES];
        for axis in 0..AXES {
            send[axis] = force || self.last[axis] != Some(cws[axis]);
        }
        // One refresh per cycle: the most overdue unchanged controlword.
        let due = (0..AXES)
            .filter(|&a| !send[a] && self.age[a].saturating_add(1) >= self.refresh_cycles)
            .max_by_key(|&a| (self.age[a], AXES - a));
        if let Some(a) = due {
            send[a] = true;
        }
        for axis in 0..AXES {
            if send[axis] {
                self.last[axis] = Some(cws[axis]);
                self.age[axis] = 0;
            } else {
                self.age[axis] = self.age[axis].saturating_add(1);
            }
        }
        send
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn validation_names_the_key() {
        let ok = BroadcastTorque::default();
        assert_eq!(ok.validate(&[1, 2, 3, 4]), Ok(()));
        let bad = |cob_id, n| {
            BroadcastTorque {
                cob_id,
                controlword_refresh_cycles: n,
            }
            .validate(&[1, 2, 3, 4])
            .unwrap_err()
            .field
        };
        assert_eq!(bad(0x080, 100), "broadcast_cob_id");
        assert_eq!(bad(0x600, 100), "broadcast_cob_id");
        assert_eq!(bad(0x201, 100), "broadcast_cob_id", "node 1's RPDO1");
        assert_eq!(bad(0x183, 100), "broadcast_cob_id", "node 3's TPDO1");
        assert_eq!(bad(0x304, 100), "broadcast_cob_id", "node 4's RPDO2");
        assert_eq!(bad(0x200, 3), "controlword_refresh_cycles");
        assert_eq!(bad(0x200, 100_001), "controlword_refresh_cycles");
        // Another free id is fine: RPDO1 of node 5, which is not configured.
        assert_eq!(
            BroadcastTorque {
                cob_id: 0x205,
                controlword_refresh_cycles: 4
            }
            .validate(&[1, 2, 3, 4]),
            Ok(())
        );
    }

    #[test]
    fn layout_rpdos() {
        let l = BroadcastLayout::new(BroadcastTorque::default()).unwrap();
        let (id, m) = l.rpdo(1, 2, 3);
        assert_eq!(id, 0x200);
        assert_eq!(m.unwrap().byte_len(), 8);
        let (id, m) = l.rpdo(2, 2, 3);
        assert_eq!(id, 0x303);
        assert_eq!(m.unwrap().byte_len(), 2);
        assert_eq!(l.rpdo(3, 2, 3), (0x403, None));
    }

    #[test]
    fn schedule_sends_changes_once_then_refreshes_one_per_cycle() {
        let mut s = ControlwordSchedule::new(10);
        let on = [0x0F; AXES];
        assert_eq!(s.plan(&on, false), [true; AXES], "unknown → all sent");
        let mut sends = [0u32; AXES];
        let mut per_cycle_max = 0;
        for _ in 0..100 {
            let p = s.plan(&on, false);
            per_cycle_max = per_cycle_max.max(p.iter().filter(|&&b| b).count());
            for a in 0..AXES {
                sends[a] += u32::from(p[a]);
            }
        }
        assert_eq!(per_cycle_max, 1, "at most one refresh per cycle");
        // Every node refreshed about every 10 cycles.
        assert!(sends.iter().all(|&n| (9..=11).contains(&n)), "{sends:?}");
        // A change on one node is sent at once (plus possibly one refresh).
        let mut cws = on;
        cws[2] = 0x06;
        let p = s.plan(&cws, false);
        assert!(p[2]);
        assert!(p.iter().filter(|&&b| b).count() <= 2);
        // Forced: all.
        assert_eq!(s.plan(&cws, true), [true; AXES]);
        s.forget();
        assert_eq!(s.plan(&cws, false), [true; AXES]);
        // The gap between two sends of one node: at most the bound + 3 while the
        // refreshes spread out after a common send, then exactly the bound.
        let n = AXES as u32;
        let mut s = ControlwordSchedule::new(n);
        let mut age = [0u32; AXES];
        let mut gaps = Vec::new();
        s.plan(&on, false);
        for _ in 0..1000 {
            let p = s.plan(&on, false);
            for a in 0..AXES {
                if p[a] {
                    gaps.push(age[a] + 1);
                    age[a] = 0;
                } else {
                    age[a] += 1;
                }
                assert!(age[a] < n + AXES as u32 - 1, "{age:?}");
            }
        }
        assert!(gaps[8..].iter().all(|&g| g == n), "{gaps:?}");
    }
}
