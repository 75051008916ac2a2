//! The cyclic exchange: the judgement of statuswords, EMCY and heartbeats, arbitrary
//! frames through dispatch, the closed loop against the emulator, silence, bus-off,
//! malformed, foreign, extended and remote frames, the master's heartbeat.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use super::*;
use crate::can::bus::MemoryBus;
use crate::can::master::fault_codes;
use crate::can::{emcy, heartbeat};
use proptest::prelude::*;

fn master() -> CanMaster<MemoryBus> {
    CanMaster::new(MemoryBus::pair().0, CanBusConfig::dual_v_default()).unwrap()
}

#[test]
fn torque_conversion() {
    let m = master();
    // Rated 127 N·m: 12.7 N·m is 100 ‰.
    assert_eq!(m.torque_to_permille(12.7), (100, false));
    assert_eq!(m.torque_to_permille(-0.127), (-1, false));
    assert_eq!(
        m.torque_to_permille(0.06),
        (0, false),
        "below half a per mille"
    );
    // Limit 60 N·m → 472 ‰.
    assert_eq!(m.torque_to_permille(1000.0), (472, true));
    assert_eq!(m.torque_to_permille(f64::NAN), (0, true));
    assert_eq!(m.torque_to_permille(f64::NEG_INFINITY), (0, true));
    let mut cfg = CanBusConfig::dual_v_default();
    cfg.rated_torque_mnm = 100;
    cfg.torque_limit_nm = 1e9;
    let m = CanMaster::new(MemoryBus::pair().0, cfg).unwrap();
    assert_eq!(m.torque_to_permille(1e6), (i16::MAX, true));
}

#[test]
fn not_enabled() {
    let mut m = master();
    assert_eq!(m.read(), Err(DriveError::NotEnabled));
    assert_eq!(m.write(&[0.0; AXES]), Err(DriveError::NotEnabled));
    assert_eq!(m.status(), DriveStatus::Disabled);
    assert!(m.diagnostics(4).is_none());
    assert_eq!(m.diagnostics(3).map(|d| d.node_id), Some(4));
}

#[test]
fn evaluate_judges_statuswords() {
    let mut m = master();
    let ok = CanFrame::new(0x181, &[0x37, 0x02, 0, 0, 0, 0]).unwrap();
    for node in 1..=4u16 {
        let mut f = ok;
        f.id = 0x180 + node;
        m.dispatch(&f, true);
    }
    assert_eq!(m.evaluate(), None);
    // Node 3 drops to switch on disabled without fault.
    for n in &mut m.nodes {
        n.received = 0;
    }
    for node in 1..=4u16 {
        let sw: u16 = if node == 3 { 0x0250 } else { 0x0237 };
        let b = sw.to_le_bytes();
        m.dispatch(
            &CanFrame::new(0x180 + node, &[b[0], b[1], 0, 0, 0, 0]).unwrap(),
            true,
        );
    }
    assert_eq!(
        m.evaluate(),
        Some(DriveError::DriveFault {
            axis: 2,
            code: fault_codes::LOST_OPERATION_ENABLED
        })
    );
    // A heartbeat saying pre-operational.
    m.dispatch(&heartbeat::encode(4, NmtState::PreOperational), false);
    for n in &mut m.nodes {
        n.received = 0x01;
        n.values.statusword = 0x0237;
    }
    assert_eq!(
        m.evaluate(),
        Some(DriveError::DriveFault {
            axis: 3,
            code: fault_codes::NMT_NOT_OPERATIONAL
        })
    );
    // Fault bit, code from the last EMCY.
    m.dispatch(&emcy::encode(1, 0x4310, 0x09, [0; 5]), false);
    m.nodes[0].emcy_event = None;
    for n in &mut m.nodes {
        n.received = 0x01;
        n.values.statusword = 0x0237;
    }
    m.nodes[0].values.statusword = 0x0218;
    assert_eq!(
        m.evaluate(),
        Some(DriveError::DriveFault {
            axis: 0,
            code: 0x4310
        })
    );
}

proptest! {
    /// Arbitrary frames (any id, any length) through the master's dispatch and the
    /// cycle judgement: never a panic, and only well-formed frames of the configured
    /// nodes change the process image.
    #[test]
    fn dispatch_any_frames(frames in proptest::collection::vec((0u16..0x800, proptest::collection::vec(any::<u8>(), 0..=8), any::<bool>()), 0..128)) {
        let mut m = master();
        for (id, data, accept) in frames {
            let f = CanFrame::new(id, &data).unwrap();
            let before = m.nodes;
            let _ = m.dispatch(&f, accept);
            let _ = m.evaluate();
            for (b, a) in before.iter().zip(&m.nodes) {
                if b.values != a.values {
                    let tpdo1 = matches!(f.kind(), CobKind::Tpdo { pdo: 1, .. });
                    prop_assert!(accept && tpdo1);
                    prop_assert_eq!(f.len, 6);
                }
            }
        }
    }
}

#[test]
fn closed_loop_1000_cycles() {
    let mut r = rig();
    r.master.enable().unwrap();
    let target = [0.10, -0.05, 0.20, -0.15];
    let (kp, kd, dt) = (20.0, 2.0, 0.002);
    let mut last = r.master.read().unwrap().position_rad;
    for _ in 0..1000 {
        let fb = r.master.read().unwrap();
        let mut tau = [0.0; AXES];
        for i in 0..AXES {
            let v = (fb.position_rad[i] - last[i]) / dt;
            tau[i] = kp * (target[i] - fb.position_rad[i]) - kd * v;
        }
        last = fb.position_rad;
        r.master.write(&tau).unwrap();
    }
    let fb = r.master.read().unwrap();
    for i in 0..AXES {
        assert!(
            (fb.position_rad[i] - target[i]).abs() < 5e-3,
            "axis {i}: {} vs {}",
            fb.position_rad[i],
            target[i]
        );
    }
    assert!(
        fb.velocity_rad_s.is_none(),
        "TPDO2 velocity is off by default"
    );
    let c = r.master.counters();
    assert_eq!(c.cycles, 1002);
    assert!(c.tpdo_missed.iter().sum::<u64>() <= 4, "{c:?}");
    assert!(c.tpdo_received >= 4 * 1002 - 4, "{c:?}");
    assert_eq!(c.tpdo_malformed + c.emcy_received + c.foreign, 0, "{c:?}");
    assert_eq!(r.master.shared_counters().snapshot(), c);
    r.master.disable().unwrap();
    let (stats, _, _) = r.stop();
    assert!(stats.syncs >= 1002, "{stats}");
}

#[test]
fn velocity_tpdo_when_enabled() {
    let mut cfg = test_config();
    cfg.tpdos[1].enabled = true;
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    for _ in 0..50 {
        r.master.read().unwrap();
        r.master.write(&[1.0, 0.0, 0.0, -1.0]).unwrap();
    }
    let fb = r.master.read().unwrap();
    let v = fb.velocity_rad_s.unwrap();
    assert!(v[0] > 0.5 && v[3] < -0.5 && v[1] == 0.0, "{v:?}");
}

#[test]
fn silent_node_gives_no_response() {
    let mut r = rig();
    r.master.enable().unwrap();
    for _ in 0..5 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    r.faults.go_silent(3);
    std::thread::sleep(Duration::from_millis(5));
    let n = r.master.config().pdo_timeout_cycles;
    let mut reads = 0;
    let err = loop {
        reads += 1;
        assert!(reads <= n + 2, "no NoResponse after {reads} reads");
        match r.master.read() {
            Ok(_) => r.master.write(&[0.0; AXES]).unwrap(),
            Err(e) => break e,
        }
    };
    assert_eq!(
        err,
        DriveError::NoResponse {
            axis: 2,
            missed_cycles: n,
            also: 0b0100,
        }
    );
    assert_eq!(r.master.status(), DriveStatus::Fault(err));
    assert_eq!(r.master.read(), Err(err), "latched");
    assert_eq!(r.master.write(&[0.0; AXES]), Err(err));
    assert!(r.master.counters().tpdo_missed[2] >= u64::from(n));
    assert_eq!(r.master.counters().tpdo_missed[0], 0);
}

#[test]
fn bus_off_is_a_bus_error() {
    let mut r = rig();
    r.master.enable().unwrap();
    r.master.read().unwrap();
    r.master.write(&[0.0; AXES]).unwrap();
    r.faults.bus_off();
    let mut err = None;
    for _ in 0..20 {
        std::thread::sleep(Duration::from_millis(2));
        match r.master.read() {
            Ok(_) => {
                let _ = r.master.write(&[0.0; AXES]);
            }
            Err(e) => {
                err = Some(e);
                break;
            }
        }
    }
    assert_eq!(err, Some(DriveError::Bus { code: 0x40 }));
}

#[test]
fn malformed_and_foreign_frames_are_counted_not_trusted() {
    let mut r = rig();
    r.master.enable().unwrap();
    r.faults.send_raw(CanFrame::new(0x082, &[0x10]).unwrap()); // EMCY too short
    r.faults
        .send_raw(CanFrame::new(0x703, &[0x05, 0x00]).unwrap()); // heartbeat too long
    r.faults
        .send_raw(CanFrame::new(0x185, &[1, 2, 3, 4, 5, 6]).unwrap()); // node 5
    r.faults
        .send_raw(CanFrame::new(0x581, &[0x60, 0, 0x20, 0, 0, 0, 0, 0]).unwrap()); // stray SDO
    r.faults.send_raw(CanFrame::new(0x581, &[0x60, 0]).unwrap()); // short SDO
    r.faults
        .send_raw(CanFrame::new(0x181, &[0x37, 0x02]).unwrap()); // short TPDO
    std::thread::sleep(Duration::from_millis(10));
    for _ in 0..5 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    let c = r.master.counters();
    assert_eq!(c.emcy_malformed, 1, "{c:?}");
    assert_eq!(c.heartbeat_malformed, 1, "{c:?}");
    assert!(c.foreign >= 1, "{c:?}");
    assert_eq!(c.sdo_unexpected, 1, "{c:?}");
    assert_eq!(c.sdo_malformed, 1, "{c:?}");
    // The short TPDO is malformed whether it arrived before or after SYNC.
    assert_eq!((c.tpdo_late, c.tpdo_malformed), (0, 1), "{c:?}");
    assert_eq!(r.master.status(), DriveStatus::Enabled);
}

#[test]
fn master_heartbeat_keeps_the_drives_consumer_happy_and_silence_trips_it() {
    let mut cfg = test_config();
    cfg.master_heartbeat_ms = 20;
    cfg.heartbeat_consumer_ms = 60;
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    for _ in 0..40 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(r.master.counters().master_heartbeats >= 2);
    // The master goes silent (no read/write): the drives' consumers trip (0x6007 = 1,
    // fault) and the next read sees it.
    std::thread::sleep(Duration::from_millis(150));
    let e = r.master.read().unwrap_err();
    assert!(
        matches!(e, DriveError::DriveFault { code: 0x8130, .. }),
        "{e:?}"
    );
}

#[test]
fn two_drives_silent_in_the_loop_are_both_named() {
    let mut r = rig();
    r.master.enable().unwrap();
    for _ in 0..3 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    r.faults.go_silent(2);
    r.faults.go_silent(4);
    std::thread::sleep(Duration::from_millis(5));
    let err = (0..20)
        .find_map(|_| match r.master.read() {
            Ok(_) => {
                r.master.write(&[0.0; AXES]).unwrap();
                None
            }
            Err(e) => Some(e),
        })
        .unwrap();
    assert!(
        matches!(
            err,
            DriveError::NoResponse {
                axis: 1,
                also: 0b1010,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("silent too: axis 4"), "{err}");
}

#[test]
fn cst_operation_enabled_statusword_is_0x1237() {
    let mut r = rig();
    r.master.enable().unwrap();
    r.master.read().unwrap();
    r.master.write(&[0.0; AXES]).unwrap();
    r.master.read().unwrap();
    let d = r.master.diagnostics(0).unwrap();
    assert_eq!(d.statusword, 0x1237);
    assert_eq!(d.state, Some(State::OperationEnabled));
}

#[test]
fn extended_and_remote_frames_are_counted() {
    let mut r = rig();
    r.master.enable().unwrap();
    r.master.bus_mut().ignored = (3, 2);
    r.master.read().unwrap();
    let c = r.master.counters();
    assert_eq!((c.extended_frames, c.remote_frames), (3, 2));
    assert_eq!(r.master.shared_counters().snapshot().remote_frames, 2);
}
