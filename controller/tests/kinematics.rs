//! The kinematic maps against each other and against finite differences.

mod common;

use common::{kinematics, random_pose, rng};
use dualv_controller::kinematics::condition_number;
use dualv_controller::trajectory::{QuinticMove, Trajectory};
use dualv_controller::{Joints, Pose, Projection};
use nalgebra::{Matrix4, Matrix4x3};

#[test]
fn forward_inverts_inverse_over_random_workspace_poses() {
    let kin = kinematics();
    let mut rng = rng(1);
    for _ in 0..10_000 {
        let pose = random_pose(&mut rng);
        let q = kin.inverse(&pose).expect("reachable");
        let fk = kin.forward(&q).expect("assembles");
        assert!(
            (fk.pose - pose).amax() <= 1e-9,
            "pose {pose:?} -> {:?}",
            fk.pose
        );
        assert!(fk.consistency_residual_m.abs() <= 1e-12);
    }
}

#[test]
fn consistency_residual_sees_an_encoder_error() {
    let kin = kinematics();
    let mut q = kin.inverse(&Pose::new(0.01, 0.02, 0.1)).expect("reachable");
    q[0] += 1e-3; // one encoder off by 1 mrad
    let fk = kin.forward(&q).expect("assembles");
    assert!(
        fk.consistency_residual_m.abs() > 1e-5,
        "{}",
        fk.consistency_residual_m
    );
}

#[test]
fn inverse_jacobian_matches_central_differences() {
    let kin = kinematics();
    let mut rng = rng(2);
    let h = 1e-6;
    for _ in 0..500 {
        let pose = random_pose(&mut rng);
        let q = kin.inverse(&pose).expect("reachable");
        let jm = kin.inverse_jacobian(&kin.legs(&pose, &q));
        let mut numeric = Matrix4x3::zeros();
        for j in 0..3 {
            let mut step = Pose::zeros();
            step[j] = h;
            let dq = kin.inverse(&(pose + step)).expect("reachable")
                - kin.inverse(&(pose - step)).expect("reachable");
            numeric.set_column(j, &(dq / (2.0 * h)));
        }
        let err = (jm - numeric).amax() / jm.amax();
        assert!(err < 1e-7, "relative error {err} at {pose:?}");
    }
}

#[test]
fn jm_dot_xdot_matches_the_derivative_of_jm_along_a_trajectory() {
    let kin = kinematics();
    let moves = [
        QuinticMove {
            from: Pose::zeros(),
            to: Pose::new(0.02, 0.04, 15f64.to_radians()),
            duration_s: 0.8,
        },
        QuinticMove {
            from: Pose::new(0.02, -0.04, 0.26),
            to: Pose::new(-0.02, 0.04, -0.26),
            duration_s: 0.8,
        },
    ];
    let h = 1e-6;
    let jm_at = |m: &QuinticMove, t: f64| {
        let pose = m.sample(t).pose;
        let q = kin.inverse(&pose).expect("reachable");
        kin.inverse_jacobian(&kin.legs(&pose, &q))
    };
    for m in &moves {
        for k in 1..80 {
            let t = k as f64 * 0.01;
            let s = m.sample(t);
            let q = kin.inverse(&s.pose).expect("reachable");
            let legs = kin.legs(&s.pose, &q);
            let jm = kin.inverse_jacobian(&legs);
            let analytic = kin.jm_dot_xdot(&legs, &jm, &s.velocity);
            let numeric = (jm_at(m, t + h) - jm_at(m, t - h)) / (2.0 * h) * s.velocity;
            let scale = numeric.amax().max(1e-3);
            assert!(
                (analytic - numeric).amax() / scale < 1e-5,
                "t={t}: {analytic:?} vs {numeric:?}"
            );
        }
    }
}

#[test]
fn coupler_angular_kinematics_match_finite_differences() {
    let kin = kinematics();
    let m = QuinticMove {
        from: Pose::new(-0.02, -0.04, -0.2),
        to: Pose::new(0.02, 0.04, 0.26),
        duration_s: 0.8,
    };
    let phi = |t: f64| {
        let pose = m.sample(t).pose;
        let q = kin.inverse(&pose).expect("reachable");
        let legs = kin.legs(&pose, &q);
        Joints::from_fn(|i, _| legs[i].delta.y.atan2(legs[i].delta.x))
    };
    let h = 1e-5;
    for k in 1..40 {
        let t = k as f64 * 0.02;
        let s = m.sample(t);
        let q = kin.inverse(&s.pose).expect("reachable");
        let legs = kin.legs(&s.pose, &q);
        let jm = kin.inverse_jacobian(&legs);
        let j_phi = kin.coupler_jacobian(&legs, &jm);
        let phi_dot = j_phi * s.velocity;
        let num_dot = (phi(t + h) - phi(t - h)) / (2.0 * h);
        assert!((phi_dot - num_dot).amax() < 1e-6 * num_dot.amax().max(1.0));
        let jdx = kin.jm_dot_xdot(&legs, &jm, &s.velocity);
        let phi_ddot = j_phi * s.acceleration
            + kin.coupler_accel_bias(&legs, &(jm * s.velocity), &jdx, s.velocity.z);
        let num_ddot = (phi(t + h) - 2.0 * phi(t) + phi(t - h)) / (h * h);
        assert!(
            (phi_ddot - num_ddot).amax() < 1e-3 * num_ddot.amax().max(1.0),
            "{phi_ddot:?} vs {num_ddot:?}"
        );
    }
}

#[test]
fn projector_is_an_orthogonal_rank_3_projector_onto_the_range_of_jm() {
    let kin = kinematics();
    let mut rng = rng(3);
    for _ in 0..1000 {
        let pose = random_pose(&mut rng);
        let q = kin.inverse(&pose).expect("reachable");
        let jm = kin.inverse_jacobian(&kin.legs(&pose, &q));
        let p = Projection::new(&jm).expect("non-singular");
        let r = p.projector;
        assert!((r * r - r).amax() < 1e-12, "idempotent");
        assert!((r.transpose() - r).amax() < 1e-12, "symmetric");
        assert!((r * jm - jm).amax() < 1e-10 * jm.amax(), "R Jm = Jm");
        let internal = Matrix4::identity() - r;
        assert!(
            (jm.transpose() * internal).amax() < 1e-10 * jm.amax(),
            "Jm^T (I-R) = 0"
        );
        assert!((r.trace() - 3.0).abs() < 1e-12, "rank 3");
        assert_eq!(r.rank(1e-9), 3);
        assert!((jm.transpose() * p.jm_t_pinv - nalgebra::Matrix3::identity()).amax() < 1e-10);
        // An antagonistic torque (in the null space of Jm^T) is removed entirely.
        let null = internal * Joints::new(1.0, -2.0, 0.5, 3.0);
        assert!((r * null).amax() < 1e-12);
        assert!((jm.transpose() * null).amax() < 1e-10 * jm.amax());
    }
}

#[test]
fn default_working_modes_keep_jm_well_conditioned_over_the_trajectory_box() {
    // Spec §1: the default modes are the best of 16 over the Fig. 3 box, worst cond ≈ 7.3.
    let kin = kinematics();
    let mut worst: f64 = 0.0;
    let n = 8;
    for i in 0..=n {
        for j in 0..=n {
            for k in 0..=n {
                let f = |a: usize, lo: f64, hi: f64| lo + (hi - lo) * a as f64 / n as f64;
                let pose = Pose::new(
                    f(i, -0.02, 0.02),
                    f(j, -0.04, 0.04),
                    f(k, -15f64, 15.0).to_radians(),
                );
                let q = kin.inverse(&pose).expect("reachable");
                let c = condition_number(&kin.inverse_jacobian(&kin.legs(&pose, &q)));
                worst = worst.max(c);
            }
        }
    }
    eprintln!("worst cond(Jm) over the box = {worst:.3}");
    assert!(
        (6.5..8.5).contains(&worst),
        "worst cond(Jm) over the box = {worst}"
    );
}

#[test]
fn quintic_moves_start_and_end_at_rest_and_chain_continuously() {
    let o = Pose::zeros();
    let a = Pose::new(0.02, 0.04, 15f64.to_radians());
    let b = Pose::new(-0.02, 0.04, -15f64.to_radians());
    let m = QuinticMove {
        from: o,
        to: a,
        duration_s: 0.8,
    };
    for (t, pose) in [(0.0, o), (0.8, a)] {
        let s = m.sample(t);
        assert!((s.pose - pose).amax() < 1e-15);
        assert!(s.velocity.amax() < 1e-15 && s.acceleration.amax() < 1e-12);
    }
    let mid = m.sample(0.4);
    assert!((mid.pose - (o + a) / 2.0).amax() < 1e-15);
    assert!(
        (mid.velocity - (a - o) * 1.875 / 0.8).amax() < 1e-12,
        "peak speed 15/8 dX/T"
    );
    let traj = Trajectory::new(vec![o, a, o, b, o], 0.8, 3).expect("valid");
    assert!((traj.duration_s() - 9.6).abs() < 1e-12);
    let dt = 1e-7;
    for k in 1..12 {
        let t = k as f64 * 0.8;
        let before = traj.sample(t - dt);
        let after = traj.sample(t + dt);
        assert!(
            (before.pose - after.pose).amax() < 1e-9,
            "position continuous at {t}"
        );
        assert!(
            (before.velocity - after.velocity).amax() < 1e-6,
            "velocity continuous at {t}"
        );
        assert!(
            (before.acceleration - after.acceleration).amax() < 1e-3,
            "acceleration continuous at {t}"
        );
    }
    // The velocity is the derivative of the position, the acceleration of the velocity.
    let h = 1e-6;
    for k in 1..30 {
        let t = k as f64 * 0.1 + 0.013;
        let s = traj.sample(t);
        let dv = (traj.sample(t + h).pose - traj.sample(t - h).pose) / (2.0 * h);
        let da = (traj.sample(t + h).velocity - traj.sample(t - h).velocity) / (2.0 * h);
        assert!((s.velocity - dv).amax() < 1e-6);
        assert!((s.acceleration - da).amax() < 1e-4);
    }
}

#[test]
fn serial_margin_and_bad_geometry_are_detected() {
    let kin = kinematics();
    let pose = Pose::zeros();
    let q = kin.inverse(&pose).expect("reachable");
    let margin = dualv_controller::Kinematics::serial_margin_rad(&kin.legs(&pose, &q));
    assert!(
        margin > 10f64.to_radians(),
        "home pose far from serial singularity: {margin}"
    );
    assert!(
        kin.inverse(&Pose::new(0.0, 0.5, 0.0)).is_err(),
        "out of reach"
    );
    let mut g = dualv_controller::Geometry::dual_v_default();
    g.crank_length_m = -1.0;
    assert!(dualv_controller::Kinematics::new(&g).is_err());
}
