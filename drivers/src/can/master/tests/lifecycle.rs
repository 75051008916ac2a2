//! The one lifecycle of [`crate::Drive`] on the master, state by state, and the blocking
//! helpers of [`crate::drive`] taking the master's own sequences (the wire of `dualvd
//! run` unchanged).

#![allow(clippy::unwrap_used)]

use super::*;
use crate::Transition;
use crate::drive::{self, BLOCKING_PERIOD, BLOCKING_TIMEOUT};

/// No RPDO of `sent` carries controlword *enable operation* or a non-zero torque.
fn torque_off_all_along(sent: &[CanFrame]) -> bool {
    sent.iter()
        .filter(|f| (0x201..=0x204).contains(&f.id))
        .all(|f| {
            let d = f.payload();
            let cw = u16::from_le_bytes([d[0], d[1]]);
            cw & 0x0F != 0x0F && d[2..4] == [0, 0]
        })
}

#[test]
fn request_enable_needs_bring_up_and_bring_up_leaves_the_torque_off() {
    let mut r = rig();
    assert_eq!(r.master.request_enable(), Err(DriveError::NotEnabled));
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    r.master.bring_up().unwrap();
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    r.clear_sent();
    for _ in 0..10 {
        period(&mut r.master, 3.0).unwrap();
        assert_eq!(r.master.poll_transition(), Ok(Transition::Done));
    }
    assert!(torque_off_all_along(&r.sent()), "{:?}", r.sent());
    assert_eq!(r.master.status(), DriveStatus::Disabled);
}

#[test]
fn request_disable_from_every_state_ends_torque_off_and_not_enabled() {
    let mut r = rig();
    // Down (never brought up).
    r.master.request_disable().unwrap();
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    assert_eq!(r.master.read(), Err(DriveError::NotEnabled));
    // Ready.
    r.master.bring_up().unwrap();
    r.master.request_disable().unwrap();
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    // Stepping: cancelled after one period of the enable.
    r.master.request_enable().unwrap();
    period(&mut r.master, 0.0).unwrap();
    r.master.request_disable().unwrap();
    assert_eq!(r.master.poll_transition(), Ok(Transition::Done));
    r.clear_sent();
    for _ in 0..10 {
        period(&mut r.master, 2.0).unwrap();
    }
    assert!(torque_off_all_along(&r.sent()));
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    // Enabled.
    r.master.request_enable().unwrap();
    for _ in 0..20 {
        period(&mut r.master, 0.0).unwrap();
    }
    assert_eq!(r.master.status(), DriveStatus::Enabled);
    r.master.request_disable().unwrap();
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    r.clear_sent();
    for _ in 0..5 {
        period(&mut r.master, 2.0).unwrap();
    }
    assert!(torque_off_all_along(&r.sent()));
    // Fault: the fault stays latched, the torque off.
    r.faults.inject_emcy(1, 0x2310);
    assert!(first_error(&mut r.master, 50).is_some());
    r.master.request_disable().unwrap();
    assert!(matches!(r.master.status(), DriveStatus::Fault(_)));
    // And the fault reset ends not enabled.
    r.master.request_fault_reset().unwrap();
    periods_until_done(&mut r.master, 4.0, 200);
    assert_eq!(r.master.status(), DriveStatus::Disabled);
}

#[test]
fn blocking_helpers_take_the_masters_own_sequences() {
    let mut r = rig();
    drive::enable_blocking(&mut r.master, BLOCKING_PERIOD, BLOCKING_TIMEOUT).unwrap();
    assert_eq!(r.master.status(), DriveStatus::Enabled);
    period(&mut r.master, 1.0).unwrap();
    // The master's disable: disable voltage, then NMT stop (the lifecycle's
    // request_disable would keep the nodes operational with controlword shutdown).
    r.clear_sent();
    drive::disable(&mut r.master).unwrap();
    let sent = r.sent();
    assert_eq!(
        sent.last().map(|f| (f.id, f.payload().to_vec())),
        Some((0x000, vec![0x02, 0x00])),
        "NMT stop to all last: {sent:?}"
    );
    assert_eq!(r.master.read(), Err(DriveError::NotEnabled));
    // The master's fault reset goes by SDO (0x6040), the stepped one never does.
    drive::enable_blocking(&mut r.master, BLOCKING_PERIOD, BLOCKING_TIMEOUT).unwrap();
    r.faults.inject_emcy(2, 0x2310);
    assert!(first_error(&mut r.master, 50).is_some());
    r.clear_sent();
    drive::fault_reset_blocking(&mut r.master, BLOCKING_PERIOD, BLOCKING_TIMEOUT).unwrap();
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    assert!(
        r.sent()
            .iter()
            .any(|f| matches!(f.kind(), CobKind::SdoRequest { .. })),
        "fault reset by SDO"
    );
}
