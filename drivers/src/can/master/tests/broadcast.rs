//! The broadcast-torque cycle layout, master + emulator in one process over a
//! `MemoryBus` (the rig of `tests/mod.rs`): dummy mapping, each axis its own torque, frames
//! per cycle, the controlword schedule, fault resets.

#![allow(clippy::unwrap_used)]

use super::{Rig, first_error, period, periods_until_done, rig_with, test_config};
use crate::can::cia402::State;
use crate::can::config::CanBusConfig;
use crate::can::emulator::EmulatorConfig;
use crate::can::frame::{CanFrame, CobKind};
use crate::can::protocol::pdo::fixtures::BROADCAST_RPDO1_NODE3_WRITES;
use crate::can::sdo::{self, SdoRequest};
use crate::{AXES, Drive, DriveError, DriveStatus};

fn broadcast_config(refresh_cycles: u32) -> CanBusConfig {
    use crate::can::cycle::{BroadcastTorque, CycleLayout, DEFAULT_BROADCAST_COB_ID};
    let mut c = test_config();
    c.cycle_layout = CycleLayout::BroadcastTorque(BroadcastTorque {
        cob_id: DEFAULT_BROADCAST_COB_ID,
        controlword_refresh_cycles: refresh_cycles,
    });
    c
}

fn broadcast_rig(refresh_cycles: u32) -> Rig {
    let cfg = broadcast_config(refresh_cycles);
    let ecfg = EmulatorConfig::from(&cfg);
    rig_with(cfg, ecfg)
}

/// The master's frames split at each SYNC: `cycles[k]` is what it sent from the k-th SYNC
/// (included) to the next, heartbeats left out (they are not cycle traffic).
fn per_cycle(frames: &[CanFrame]) -> Vec<Vec<CanFrame>> {
    let mut out: Vec<Vec<CanFrame>> = Vec::new();
    for f in frames {
        if f.id == 0x080 {
            out.push(Vec::new());
        }
        if matches!(f.kind(), CobKind::Heartbeat { .. }) {
            continue;
        }
        if let Some(c) = out.last_mut() {
            c.push(*f);
        }
    }
    out
}

/// Controlwords sent to `node` on its RPDO2 (0x300 + node), with the cycle index.
fn cw_frames(cycles: &[Vec<CanFrame>], node: u16) -> Vec<(usize, u16)> {
    let mut v = Vec::new();
    for (k, c) in cycles.iter().enumerate() {
        for f in c.iter().filter(|f| f.id == 0x300 + node) {
            v.push((k, u16::from_le_bytes([f.data[0], f.data[1]])));
        }
    }
    v
}

#[test]
fn broadcast_bring_up_maps_dummies_and_each_axis_gets_its_own_torque() {
    let mut r = broadcast_rig(100);
    r.master.enable().unwrap();
    let frames = r.sent();
    // Node 3 (axis 2): RPDO1 on the shared id 0x200, torque on its own bytes 4..5.
    let writes: Vec<(u16, u8, u32)> = frames
        .iter()
        .filter(|f| f.id == 0x603)
        .filter_map(
            |f| match sdo::decode_request(f.id, f.payload()).unwrap().1 {
                SdoRequest::Download { index, sub, data } => Some((index, sub, data.as_u32())),
                _ => None,
            },
        )
        .filter(|w| (0x1400..=0x1603).contains(&w.0))
        .collect();
    let mut expected = BROADCAST_RPDO1_NODE3_WRITES.to_vec();
    expected.extend([
        // RPDO2: the controlword on its predefined id.
        (0x1401, 1, 0x8000_0303),
        (0x1601, 0, 0),
        (0x1601, 1, 0x6040_0010),
        (0x1601, 0, 1),
        (0x1401, 2, 1),
        (0x1401, 1, 0x0000_0303),
        (0x1402, 1, 0x8000_0403),
        (0x1403, 1, 0x8000_0503),
    ]);
    assert_eq!(writes, expected);
    assert!(
        frames.iter().all(|f| !(0x201..=0x204).contains(&f.id)),
        "no per-node RPDO1"
    );
    // Four different torques (12.7 N·m = 100 ‰): 10, -20, 30, -40 ‰.
    let tau = [1.27, -2.54, 3.81, -5.08];
    r.clear_sent();
    let q0 = r.master.read().unwrap().position_rad;
    for _ in 0..100 {
        r.master.write(&tau).unwrap();
        r.master.read().unwrap();
    }
    let q = r.master.read().unwrap().position_rad;
    let sent = r.sent();
    let torque_frames: Vec<&CanFrame> = sent.iter().filter(|f| f.id == 0x200).collect();
    assert!(torque_frames.len() >= 100);
    assert!(
        torque_frames
            .iter()
            .all(|f| f.payload() == [10, 0, 0xEC, 0xFF, 30, 0, 0xD8, 0xFF]),
        "{:?}",
        torque_frames[0]
    );
    // The plant moved each axis by its own torque: q ∝ τ (double integrators, same J).
    let dq: Vec<f64> = (0..AXES).map(|i| q[i] - q0[i]).collect();
    assert!(dq[0] > 0.0, "{dq:?}");
    for i in 0..AXES {
        let ratio = dq[i] / dq[0];
        let want = tau[i] / tau[0];
        assert!((ratio - want).abs() < 0.01 * want.abs(), "axis {i}: {dq:?}");
    }
    let c = r.master.counters();
    assert_eq!(c.tpdo_malformed + c.emcy_received, 0, "{c:?}");
    r.master.disable().unwrap();
    let (stats, _, _) = r.stop();
    assert_eq!(stats.sdo_aborts, 0, "{stats}");
}

#[test]
fn broadcast_steady_state_is_six_frames_per_cycle() {
    let refresh = 100;
    let mut r = broadcast_rig(refresh);
    r.master.enable().unwrap();
    // Settle past the enable sequence's controlword changes.
    for _ in 0..5 {
        r.master.read().unwrap();
        r.master.write(&[0.5; AXES]).unwrap();
    }
    r.clear_sent();
    let before = r.master.counters();
    let n = 50;
    for _ in 0..n {
        r.master.read().unwrap();
        r.master.write(&[0.5; AXES]).unwrap();
    }
    let after = r.master.counters();
    let cycles = per_cycle(&r.sent());
    assert_eq!(cycles.len(), n);
    let tpdos = after.tpdo_received - before.tpdo_received;
    assert_eq!(tpdos, 4 * n as u64, "4 TPDOs per cycle");
    let mut steady = 0;
    for c in &cycles {
        let ids: Vec<u16> = c.iter().map(|f| f.id).collect();
        // SYNC + the torque frame, + at most one controlword refresh.
        assert!(ids.len() == 2 || ids.len() == 3, "{ids:03X?}");
        assert_eq!(&ids[..2], &[0x080, 0x200]);
        steady += usize::from(ids.len() == 2);
    }
    // 5 + 50 cycles since the last change: no refresh is due yet with 100.
    assert_eq!(steady, n, "6 frames on the bus in every steady-state cycle");
    eprintln!(
        "broadcast-torque steady state: {} frames per cycle (master {}, TPDO {})",
        2 + tpdos / n as u64,
        2,
        tpdos / n as u64
    );
}

#[test]
fn broadcast_controlword_sent_once_on_change_then_refreshed() {
    use crate::Transition;
    let refresh = 10;
    let mut r = broadcast_rig(refresh);
    r.master.bring_up().unwrap();
    // Idle in Ready: 0x06 is unchanged, so only the refreshes, one node per cycle.
    r.clear_sent();
    for _ in 0..40 {
        period(&mut r.master, 5.0).unwrap();
    }
    let cycles = per_cycle(&r.sent());
    for c in &cycles {
        let cws = c.iter().filter(|f| f.id >> 8 == 3).count();
        assert!(cws <= 1, "at most one refresh per cycle: {c:?}");
        let t = c.iter().find(|f| f.id == 0x200).unwrap();
        assert_eq!(t.payload(), [0; 8], "torque forced to zero while idle");
    }
    for node in 1..=4u16 {
        let cws = cw_frames(&cycles, node);
        assert!(cws.iter().all(|&(_, cw)| cw == 0x06), "{cws:?}");
        let gaps: Vec<usize> = cws.windows(2).map(|w| w[1].0 - w[0].0).collect();
        assert!(
            (3..=5).contains(&cws.len()) && gaps.iter().all(|&g| g == refresh as usize),
            "node {node}: refreshed every {refresh} cycles: {cws:?}"
        );
    }
    // Enable: 0x07 and 0x0F each sent exactly once per node, when they change.
    r.clear_sent();
    r.master.request_enable().unwrap();
    let mut periods = 0;
    while r.master.poll_transition().unwrap() == Transition::Pending {
        period(&mut r.master, 0.0).unwrap();
        periods += 1;
        assert!(periods < 100);
    }
    for _ in 0..3 {
        period(&mut r.master, 0.0).unwrap();
    }
    assert_eq!(r.master.status(), DriveStatus::Enabled);
    let cycles = per_cycle(&r.sent());
    for node in 1..=4u16 {
        let cws: Vec<u16> = cw_frames(&cycles, node).iter().map(|c| c.1).collect();
        assert_eq!(
            cws.iter().filter(|&&c| c == 0x07).count(),
            1,
            "node {node}: {cws:04X?}"
        );
        assert_eq!(
            cws.iter().filter(|&&c| c == 0x0F).count(),
            1,
            "node {node}: {cws:04X?}"
        );
    }
    // Disable: shutdown to every node at once, zero torque.
    r.clear_sent();
    r.master.request_disable().unwrap();
    let sent = r.sent();
    for node in 1..=4u16 {
        assert!(
            sent.iter()
                .any(|f| f.id == 0x300 + node && f.payload() == [0x06, 0x00]),
            "node {node}"
        );
    }
    for _ in 0..3 {
        period(&mut r.master, 3.0).unwrap();
    }
    for axis in 0..AXES {
        assert_eq!(
            r.master.diagnostics(axis).unwrap().state,
            Some(State::ReadyToSwitchOn)
        );
    }
}

#[test]
fn broadcast_fault_reset_works_both_ways() {
    let mut r = broadcast_rig(100);
    r.master.enable().unwrap();
    for _ in 0..5 {
        period(&mut r.master, 0.0).unwrap();
    }
    r.faults.inject_emcy(3, 0x2310);
    let err = first_error(&mut r.master, 50);
    assert_eq!(
        err,
        Some(DriveError::DriveFault {
            axis: 2,
            code: 0x2310
        })
    );
    // `run`'s way: disable, SDO fault reset, enable over the PDOs.
    r.master.disable().unwrap();
    r.master.fault_reset().unwrap();
    r.master.enable().unwrap();
    for _ in 0..10 {
        period(&mut r.master, 0.0).unwrap();
    }
    assert_eq!(r.master.status(), DriveStatus::Enabled);
    // `serve`'s way: a fault, then the non-blocking reset with the bit-7 edge on RPDO2.
    r.faults.inject_emcy(2, 0x3210);
    let err = first_error(&mut r.master, 50);
    assert!(matches!(err, Some(DriveError::DriveFault { axis: 1, .. })));
    r.master.disable().unwrap();
    r.clear_sent();
    r.master.request_fault_reset().unwrap();
    periods_until_done(&mut r.master, 4.0, 200);
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    let cycles = per_cycle(&r.sent());
    let node2 = cw_frames(&cycles, 2);
    assert!(
        node2.iter().any(|c| c.1 & 0x80 != 0),
        "fault reset edge to node 2: {node2:?}"
    );
    assert!(
        r.sent()
            .iter()
            .filter(|f| f.id == 0x200)
            .all(|f| f.payload() == [0; 8]),
        "zero torque while resetting"
    );
    r.master.request_enable().unwrap();
    for _ in 0..20 {
        period(&mut r.master, 0.0).unwrap();
    }
    assert_eq!(r.master.status(), DriveStatus::Enabled);
    let (_, states, _) = r.stop();
    assert_eq!(states, [Some(State::OperationEnabled); AXES]);
}
