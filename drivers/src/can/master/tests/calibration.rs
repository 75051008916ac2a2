//! Joint calibration, master against the emulator over the in-memory bus: the start-up
//! check refuses shifted encoders before any torque, `compute_offsets` recovers a known
//! shift, a reversed axis is commanded with the sign flipped and moves the right way.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use std::f64::consts::TAU;
use std::time::Duration;

use dualv_controller::{Geometry, Kinematics, Pose};

use super::{DoubleIntegrator, Rig, rig_with_plant, test_config};
use crate::can::calibration::{self, JointMap};
use crate::can::cia402::State;
use crate::can::emulator::EmulatorConfig;
use crate::can::frame::{CanFrame, CobKind};
use crate::{AXES, Drive, DriveStatus};

const TOL_M: f64 = 0.5e-3;

fn kin() -> Kinematics {
    Kinematics::new(&Geometry::dual_v_default()).unwrap()
}

/// The emulated plate at rest at `pose`, the encoders shifted by `shift` increments.
fn rig_at(pose: &Pose, cfg: crate::can::config::CanBusConfig, shift: [i32; AXES]) -> Rig {
    let mut plant = DoubleIntegrator::new(0.002);
    plant.q = kin().inverse(pose).unwrap().into();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.start_offset_increments = shift;
    rig_with_plant(cfg, ecfg, plant)
}

/// No RPDO asked for more than *shutdown* or carried a non-zero torque.
fn assert_torque_never_requested(frames: &[CanFrame]) {
    for f in frames {
        if let CobKind::Rpdo { pdo: 1, node } = f.kind() {
            let cw = u16::from_le_bytes([f.data[0], f.data[1]]);
            let torque = i16::from_le_bytes([f.data[2], f.data[3]]);
            assert!(
                matches!(cw, 0x0000 | 0x0006),
                "node {node}: controlword {cw:#06x}"
            );
            assert_eq!(torque, 0, "node {node}");
        }
    }
}

const TWO_DEG_COUNTS: i32 = ((1u32 << 20) / 180) as i32; // 2° of 2^20 increments/rev

#[test]
fn startup_check_refuses_a_shifted_axis_before_any_torque_and_names_it() {
    let pose = Pose::zeros();
    let k = kin();
    for axis in 0..AXES {
        let mut shift = [0; AXES];
        shift[axis] = TWO_DEG_COUNTS;
        let mut r = rig_at(&pose, test_config(), shift);
        r.master.bring_up().unwrap();
        let s = calibration::sample_encoders(&mut r.master, 5, Duration::from_millis(1)).unwrap();
        let map = JointMap::new(r.master.config());
        let c = calibration::check_consistency(&k, &s.joints_rad(&map), TOL_M);
        assert!(!c.ok(), "{c}");
        assert!(c.suspects().contains(&axis), "axis {}: {c}", axis + 1);
        let corr = c.corrections_rad[axis].unwrap();
        let one = TAU / f64::from(1u32 << 20);
        assert!(
            (corr + f64::from(TWO_DEG_COUNTS) * one).abs() < one,
            "axis {}: {corr}",
            axis + 1
        );
        assert!(
            c.to_string()
                .contains(&format!("axis {} -2.000 deg", axis + 1)),
            "{c}"
        );
        r.master.disable().unwrap();
        assert_ne!(r.master.status(), DriveStatus::Enabled);
        assert_torque_never_requested(&r.sent());
        let (_, states, _) = r.stop();
        assert!(
            states.iter().all(|s| *s != Some(State::OperationEnabled)),
            "{states:?}"
        );
    }
    // The same plate without the shift passes.
    let mut r = rig_at(&pose, test_config(), [0; AXES]);
    r.master.bring_up().unwrap();
    let s = calibration::sample_encoders(&mut r.master, 5, Duration::from_millis(1)).unwrap();
    let c =
        calibration::check_consistency(&k, &s.joints_rad(&JointMap::new(r.master.config())), TOL_M);
    assert!(c.ok(), "{c}");
    assert!(c.residual_m.unwrap().abs() < 1e-5, "{c}");
}

#[test]
fn sample_encoders_refuses_an_enabled_master() {
    let mut r = rig_at(&Pose::zeros(), test_config(), [0; AXES]);
    r.master.enable().unwrap();
    assert!(calibration::sample_encoders(&mut r.master, 3, Duration::from_millis(1)).is_err());
}

#[test]
fn offsets_computed_over_the_emulator_are_minus_the_shift_and_then_pass() {
    let pose = Pose::zeros();
    let k = kin();
    let shift = [1000, -2500, 77_777, -5];
    let mut r = rig_at(&pose, test_config(), shift);
    r.master.bring_up().unwrap();
    let s = calibration::sample_encoders(&mut r.master, 20, Duration::from_millis(1)).unwrap();
    r.master.disable().unwrap();
    assert_torque_never_requested(&r.sent());
    assert!(s.spread_counts() <= 1, "{s:?}");
    let map = JointMap::new(r.master.config());
    let cal = calibration::compute_offsets(&k, &pose, &map, &s, TOL_M).unwrap();
    let one = TAU / f64::from(1u32 << 20);
    for a in 0..AXES {
        let expect = -f64::from(shift[a]) * one;
        assert!(
            (cal.offsets_rad[a] - expect).abs() <= one,
            "axis {}: {} vs {expect}",
            a + 1,
            cal.offsets_rad[a]
        );
    }
    assert!(!cal.before.ok() && cal.after.ok());
    drop(r);
    // The snippet applied: the same shifted emulator now reads IK(pose) and passes.
    let mut cfg = test_config();
    cfg.joint_offset_rad = cal.offsets_rad;
    let mut r = rig_at(&pose, cfg, shift);
    r.master.bring_up().unwrap();
    let s = calibration::sample_encoders(&mut r.master, 5, Duration::from_millis(1)).unwrap();
    let q = s.joints_rad(&JointMap::new(r.master.config()));
    let c = calibration::check_consistency(&k, &q, TOL_M);
    assert!(c.ok(), "{c}");
    let ik = k.inverse(&pose).unwrap();
    for a in 0..AXES {
        assert!((q[a] - ik[a]).abs() <= one, "axis {}", a + 1);
    }
    // And the master's own feedback carries the offsets.
    r.master.enable().unwrap();
    let fb = r.master.read().unwrap();
    for a in 0..AXES {
        assert!(
            (fb.position_rad[a] - ik[a]).abs() <= 2.0 * one,
            "axis {}",
            a + 1
        );
    }
}

#[test]
fn a_reversed_axis_is_commanded_with_the_sign_flipped_and_moves_the_right_way() {
    let pose = Pose::zeros();
    let mut cfg = test_config();
    cfg.joint_direction = [1, -1, 1, -1];
    // The emulated motors are mounted as the configuration says (direction copied).
    let mut r = rig_at(&pose, cfg, [0; AXES]);
    r.master.enable().unwrap();
    let q0 = r.master.read().unwrap().position_rad;
    let ik = kin().inverse(&pose).unwrap();
    for a in 0..AXES {
        assert!(
            (q0[a] - ik[a]).abs() < 1e-4,
            "axis {} reads the joint angle",
            a + 1
        );
    }
    r.master.write(&[1.27; AXES]).unwrap();
    r.clear_sent();
    for _ in 0..30 {
        r.master.read().unwrap();
        r.master.write(&[1.27; AXES]).unwrap();
    }
    // Node 2 and 4 get −10 ‰ (−1.27 N·m of 127), nodes 1 and 3 +10 ‰.
    let frames = r.sent();
    for f in &frames {
        if let CobKind::Rpdo { pdo: 1, node } = f.kind() {
            let torque = i16::from_le_bytes([f.data[2], f.data[3]]);
            let expect = if node % 2 == 0 { -10 } else { 10 };
            assert_eq!(torque, expect, "node {node}");
        }
    }
    // Every joint turned the way a positive joint torque should.
    let fb = r.master.read().unwrap();
    for a in 0..AXES {
        assert!(
            fb.position_rad[a] - q0[a] > 1e-3,
            "axis {}: {:?} from {:?}",
            a + 1,
            fb.position_rad,
            q0
        );
        assert!(fb.velocity_rad_s.is_none());
    }
}
