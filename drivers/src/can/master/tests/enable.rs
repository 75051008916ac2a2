//! The enable sequences and the stop: the blocking fault reset after an EMCY, disable,
//! and the `serve` split (bring-up to ready, then enable over the PDOs one step per
//! period, bounded).

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use super::*;

#[test]
fn emcy_gives_drive_fault_naming_the_node_and_fault_reset_recovers() {
    let mut r = rig();
    r.master.enable().unwrap();
    for _ in 0..5 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    r.faults.inject_emcy(2, 0x2310);
    let mut err = None;
    for _ in 0..20 {
        match r.master.read() {
            Ok(_) => r.master.write(&[0.0; AXES]).unwrap(),
            Err(e) => {
                err = Some(e);
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(
        err,
        Some(DriveError::DriveFault {
            axis: 1,
            code: 0x2310
        })
    );
    let d = r.master.diagnostics(1).unwrap();
    assert_eq!(d.node_id, 2);
    assert_eq!(d.last_emcy.map(|e| e.code), Some(0x2310));
    // The master zeroed the torques itself; the supervisor disables and resets.
    r.master.disable().unwrap();
    assert!(matches!(r.master.status(), DriveStatus::Fault(_)));
    assert!(r.master.enable().is_err(), "no enable over a latched fault");
    r.master.fault_reset().unwrap();
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    r.master.enable().unwrap();
    for _ in 0..10 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    let (_, states, _) = r.stop();
    assert_eq!(states, [Some(State::OperationEnabled); AXES]);
}

#[test]
fn disable_sends_disable_controlword_and_nmt_stop() {
    let mut r = rig();
    r.master.enable().unwrap();
    for _ in 0..5 {
        r.master.read().unwrap();
        r.master.write(&[2.0; AXES]).unwrap();
    }
    r.clear_sent();
    r.master.disable().unwrap();
    let sent = r.sent();
    for node in 1..=4u16 {
        let rpdo = sent.iter().find(|f| f.id == 0x200 + node).unwrap();
        assert_eq!(rpdo.payload(), &[0x00, 0x00, 0x00, 0x00], "cw 0, torque 0");
    }
    let sync = sent.iter().position(|f| f.id == 0x080).unwrap();
    let stop = sent.iter().position(|f| f.id == 0x000).unwrap();
    assert!(sync < stop);
    assert_eq!(sent[stop].payload(), &[0x02, 0x00], "NMT stop to all");
    assert_eq!(sent.last().unwrap().payload(), &[0x02, 0x00]);
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    assert_eq!(r.master.read(), Err(DriveError::NotEnabled));
    r.master.disable().unwrap();
    r.master.disable().unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let (_, states, nmt) = r.stop();
    assert_eq!(states, [Some(State::SwitchOnDisabled); AXES]);
    assert_eq!(nmt, [Some(NmtState::Stopped); AXES]);
}

#[test]
fn disable_before_enable_is_safe() {
    let mut r = rig();
    r.master.disable().unwrap();
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    assert_eq!(
        r.sent().len(),
        1,
        "only the NMT stop: nothing was configured"
    );
}

fn rpdo1_of(frames: &[CanFrame], node: u16) -> Vec<(u16, i16)> {
    frames
        .iter()
        .filter(|f| f.id == 0x200 + node)
        .map(|f| {
            let d = f.payload();
            (
                u16::from_le_bytes([d[0], d[1]]),
                i16::from_le_bytes([d[2], d[3]]),
            )
        })
        .collect()
}

#[test]
fn serve_split_bring_up_idles_torque_off_then_enables_over_pdos_one_step_per_period() {
    use crate::Transition;
    let mut r = rig();
    r.master.bring_up().unwrap();
    assert_eq!(
        r.master.status(),
        DriveStatus::Disabled,
        "brought up, not enabled"
    );
    // Idle: encoders read every period, torque forced to zero with controlword shutdown.
    r.clear_sent();
    for _ in 0..20 {
        period(&mut r.master, 5.0).unwrap();
        assert_eq!(r.master.poll_transition(), Ok(Transition::Done));
    }
    for node in 1..=4u16 {
        let sent = rpdo1_of(&r.sent(), node);
        assert_eq!(sent.len(), 20);
        assert!(
            sent.iter().all(|&c| c == (0x06, 0)),
            "node {node}: {sent:04X?}"
        );
        let d = r.master.diagnostics(usize::from(node) - 1).unwrap();
        assert_eq!(d.state, Some(State::ReadyToSwitchOn), "node {node}");
    }
    // No SDO traffic from here on: everything is PDO, NMT, SYNC.
    r.clear_sent();
    r.master.request_enable().unwrap();
    let mut periods = 0;
    loop {
        period(&mut r.master, 0.0).unwrap();
        periods += 1;
        match r.master.poll_transition().unwrap() {
            Transition::Done => break,
            Transition::Pending => assert!(periods < 100, "bounded"),
        }
    }
    assert_eq!(r.master.status(), DriveStatus::Enabled);
    eprintln!("request_enable → operation enabled: {periods} periods");
    assert!(
        (2..=10).contains(&periods),
        "switch on, enable operation: {periods} periods"
    );
    period(&mut r.master, 1.27).unwrap();
    let sent = r.sent();
    assert!(
        sent.iter()
            .all(|f| !matches!(f.kind(), CobKind::SdoRequest { .. })),
        "no SDO inside the loop"
    );
    let cws: Vec<u16> = rpdo1_of(&sent, 1).iter().map(|c| c.0).collect();
    let (on, op) = (
        cws.iter().position(|&c| c == 0x07).unwrap(),
        cws.iter().position(|&c| c == 0x0F).unwrap(),
    );
    assert!(on < op, "{cws:04X?}");
    assert_eq!(
        rpdo1_of(&sent, 1).last(),
        Some(&(0x0F, 10)),
        "torque applied once enabled"
    );
    // disable: shutdown with zero torque at once, encoders still read.
    r.clear_sent();
    r.master.request_disable().unwrap();
    for _ in 0..5 {
        period(&mut r.master, 3.0).unwrap();
    }
    assert!(rpdo1_of(&r.sent(), 2).iter().all(|&c| c == (0x06, 0)));
    assert_eq!(
        r.master.diagnostics(1).unwrap().state,
        Some(State::ReadyToSwitchOn)
    );
    // A drive fault while idle is a fault of the master, with zero torque.
    r.faults.inject_emcy(3, 0x2310);
    let err = first_error(&mut r.master, 50);
    assert_eq!(
        err,
        Some(DriveError::DriveFault {
            axis: 2,
            code: 0x2310
        })
    );
    r.master.disable().unwrap();
    // Non-blocking fault reset: ends ready to switch on, never enabled.
    r.clear_sent();
    r.master.request_fault_reset().unwrap();
    periods_until_done(&mut r.master, 4.0, 200);
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    for _ in 0..5 {
        period(&mut r.master, 4.0).unwrap();
    }
    let sent = r.sent();
    assert!(
        sent.iter()
            .all(|f| !matches!(f.kind(), CobKind::SdoRequest { .. }))
    );
    for node in 1..=4u16 {
        let cws = rpdo1_of(&sent, node);
        assert!(
            cws.iter().all(|&(cw, t)| cw & 0x0F != 0x0F && t == 0),
            "node {node}: never enabled, zero torque: {cws:04X?}"
        );
        assert_eq!(
            r.master.diagnostics(usize::from(node) - 1).unwrap().state,
            Some(State::ReadyToSwitchOn)
        );
    }
    let faulted = rpdo1_of(&sent, 3);
    assert!(
        faulted.iter().any(|c| c.0 & 0x80 != 0),
        "fault reset edge to node 3"
    );
    // And it can be enabled again.
    r.master.request_enable().unwrap();
    for _ in 0..20 {
        period(&mut r.master, 0.0).unwrap();
    }
    assert_eq!(r.master.status(), DriveStatus::Enabled);
}

#[test]
fn serve_split_enable_that_never_completes_faults_after_the_bounded_periods() {
    use crate::Transition;
    let mut cfg = test_config();
    cfg.enable_timeout_cycles = 5;
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    r.master.bring_up().unwrap();
    // Node 4 goes silent: its statusword never arrives, so it can never be enabled.
    r.faults.go_silent(4);
    r.master.request_enable().unwrap();
    let mut result = Ok(Transition::Pending);
    for _ in 0..20 {
        let _ = period(&mut r.master, 0.0);
        result = r.master.poll_transition();
        if result != Ok(Transition::Pending) {
            break;
        }
    }
    assert!(
        matches!(result, Err(DriveError::NoResponse { axis: 3, .. })),
        "{result:?}"
    );
    assert!(matches!(r.master.status(), DriveStatus::Fault(_)));
}
