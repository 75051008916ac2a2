//! The one lifecycle of `Drive` on the loopback drive: bring-up leaves the torque off,
//! the torque acts only after `request_enable`, `request_disable` works from every state,
//! a fault reset ends not enabled; and the blocking helpers on it.

#![cfg(feature = "fault-injection")]
#![allow(clippy::unwrap_used)]

use dualv_controller::kinematics::Kinematics;
use dualv_controller::{Geometry, Joints, Pose};
use dualv_drivers::drive::{self, BLOCKING_PERIOD, BLOCKING_TIMEOUT};
use dualv_drivers::{AXES, Drive, DriveError, DriveStatus, LoopbackDrive, Plant, PlantParams};

fn drive() -> LoopbackDrive {
    let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
    let plant = Plant::new(
        kin,
        PlantParams::dual_v_default().ideal(),
        1000.0,
        Pose::zeros(),
    )
    .expect("home is reachable");
    LoopbackDrive::new(plant)
}

/// Joint speed (rad/s, largest axis) after `periods` periods of `torque_nm` on every axis.
fn speed_after(d: &mut LoopbackDrive, torque_nm: f64, periods: usize) -> f64 {
    for _ in 0..periods {
        d.read().expect("reads");
        let _ = d.write(&[torque_nm; AXES]);
    }
    let q0: Joints = d.read().expect("reads").position_rad.into();
    let _ = d.write(&[torque_nm; AXES]);
    let q1: Joints = d.read().expect("reads").position_rad.into();
    (q1 - q0).amax() * 1000.0
}

#[test]
fn bring_up_leaves_the_torque_off_until_request_enable() {
    let mut d = drive();
    d.bring_up().unwrap();
    assert_eq!(d.status(), DriveStatus::Disabled);
    assert_eq!(d.write(&[0.5; AXES]), Err(DriveError::NotEnabled));
    assert_eq!(speed_after(&mut d, 0.5, 50), 0.0, "no torque acts");
    d.request_enable().unwrap();
    assert_eq!(d.status(), DriveStatus::Enabled);
    assert!(
        speed_after(&mut d, 0.5, 50) > 0.0,
        "the torque acts once enabled"
    );
}

#[test]
fn request_disable_from_every_state_and_the_fault_reset_ends_not_enabled() {
    let mut d = drive();
    d.request_disable().unwrap();
    assert_eq!(d.status(), DriveStatus::Disabled);
    d.bring_up().unwrap();
    d.request_enable().unwrap();
    d.request_disable().unwrap();
    assert_eq!(d.status(), DriveStatus::Disabled);
    assert_eq!(speed_after(&mut d, 0.5, 20), 0.0);
    d.request_enable().unwrap();
    d.fault_injector().drive_fault(2, 0x2310);
    let fault = DriveError::DriveFault {
        axis: 2,
        code: 0x2310,
    };
    assert_eq!(d.read(), Err(fault));
    d.request_disable().unwrap();
    assert_eq!(
        d.status(),
        DriveStatus::Fault(fault),
        "a fault stays latched"
    );
    assert_eq!(d.bring_up(), Err(fault));
    assert_eq!(d.poll_transition(), Err(fault));
    d.request_fault_reset().unwrap();
    assert_eq!(d.status(), DriveStatus::Disabled, "reset ends not enabled");
    assert_eq!(speed_after(&mut d, 0.5, 20), 0.0);
}

#[test]
fn blocking_helpers_on_the_loopback_enable_disable_and_reset() {
    let mut d = drive();
    drive::enable_blocking(&mut d, BLOCKING_PERIOD, BLOCKING_TIMEOUT).unwrap();
    assert_eq!(d.status(), DriveStatus::Enabled);
    drive::disable(&mut d).unwrap();
    assert_eq!(d.status(), DriveStatus::Disabled);
    d.fault_injector().drive_fault(0, 0x7500);
    let refused = drive::enable_blocking(&mut d, BLOCKING_PERIOD, BLOCKING_TIMEOUT);
    assert_eq!(
        refused,
        Err(DriveError::DriveFault {
            axis: 0,
            code: 0x7500
        })
    );
    assert!(matches!(d.status(), DriveStatus::Fault(_)));
    drive::fault_reset_blocking(&mut d, BLOCKING_PERIOD, BLOCKING_TIMEOUT).unwrap();
    assert_eq!(d.status(), DriveStatus::Disabled);
    drive::enable_blocking(&mut d, BLOCKING_PERIOD, BLOCKING_TIMEOUT).unwrap();
    assert_eq!(d.status(), DriveStatus::Enabled);
}
