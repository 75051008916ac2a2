//! The laws' numerical behaviour without a plant: bounded integrators, finite torques,
//! internal torques removed.

mod common;

use common::{kinematics, random_pose, rng, uniform};
use dualv_controller::{
    CartesianSample, Controller, Gains, JointLosses, Joints, LawKind, LawSettings, NominalModel,
    Pose, ReferenceState, Trajectory, dynamics,
};

fn controller(kind: LawKind, gains: Gains, rate_hz: f64) -> Controller {
    let settings = LawSettings {
        rate_hz,
        velocity_filter_hz: 200.0,
        project_torque: true,
    };
    Controller::new(
        kind,
        gains,
        settings,
        NominalModel::dual_v_default(),
        kinematics(),
    )
}

fn fig3_trajectory(cycles: u32) -> Trajectory {
    let o = Pose::zeros();
    let deg = 15f64.to_radians();
    let (a, b, c, d) = (
        Pose::new(0.02, 0.04, deg),
        Pose::new(-0.02, 0.04, -deg),
        Pose::new(0.02, -0.04, deg),
        Pose::new(-0.02, -0.04, -deg),
    );
    Trajectory::new(vec![o, a, o, b, o, c, o, d, o], 0.8, cycles).expect("valid")
}

#[test]
fn rise_sign_integral_stays_bounded_over_ten_minutes_of_noisy_errors() {
    // 10 minutes at 1 kHz along the Fig. 3 cycles, the measured joints = desired + noise
    // of ±5 encoder-scale µrad plus a slow bias: sgn(e2) chatters the whole time.
    let rate = 1_000.0;
    let kin = kinematics();
    let traj = fig3_trajectory(100);
    for gains in [Gains::paper(), Gains::soft()] {
        let mut law = controller(LawKind::Rise, gains, rate);
        let mut r = rng(11);
        let mut peak_early: f64 = 0.0;
        let mut peak_late: f64 = 0.0;
        let steps = (600.0 * rate) as usize;
        for k in 0..steps {
            let t = k as f64 / rate;
            let reference = ReferenceState::new(&kin, &traj.sample(t)).expect("reachable");
            let noise = Joints::from_fn(|_, _| uniform(&mut r, -5e-6, 5e-6));
            let bias = Joints::new(1e-6, -2e-6, 0.5e-6, 1.5e-6) * (0.1 * t).sin();
            let out = law
                .step(&(reference.q + noise + bias), &reference)
                .expect("finite");
            assert!(out.torque_nm.iter().all(|v| v.is_finite()));
            let integral = law.rise_integral();
            // The re-projected integral has no component in the null space of Jm^T.
            let internal =
                (nalgebra::Matrix4::identity() - reference.projection.projector) * integral;
            assert!(
                internal.amax() <= 1e-9 * integral.amax().max(1.0),
                "null-space windup {internal:?}"
            );
            if k < steps / 10 {
                peak_early = peak_early.max(integral.amax());
            } else {
                peak_late = peak_late.max(integral.amax());
            }
        }
        // β sgn(e2) integrates ±β per second: unbounded growth would reach β·600 s.
        assert!(
            peak_late < 2.0 * peak_early + 1.0,
            "integral grew: early {peak_early}, late {peak_late}"
        );
        assert!(peak_late < 0.05 * gains.beta * 600.0, "peak {peak_late}");
    }
}

#[test]
fn every_law_gives_finite_torques_at_every_reachable_pose() {
    let kin = kinematics();
    let mut r = rng(5);
    for kind in LawKind::ALL {
        for gains in [Gains::paper(), Gains::soft()] {
            let mut law = controller(kind, gains, 10_000.0);
            for _ in 0..2_000 {
                let pose = random_pose(&mut r);
                let sample = CartesianSample {
                    pose,
                    velocity: Pose::new(
                        uniform(&mut r, -0.1, 0.1),
                        uniform(&mut r, -0.1, 0.1),
                        uniform(&mut r, -1.0, 1.0),
                    ),
                    acceleration: Pose::new(
                        uniform(&mut r, -1.0, 1.0),
                        uniform(&mut r, -1.0, 1.0),
                        uniform(&mut r, -10.0, 10.0),
                    ),
                };
                let reference = ReferenceState::new(&kin, &sample).expect("reachable");
                let q = reference.q + Joints::from_fn(|_, _| uniform(&mut r, -1e-3, 1e-3));
                let out = law.step(&q, &reference).expect("solvable");
                assert!(
                    out.torque_nm.iter().all(|v| v.is_finite()),
                    "{kind:?} at {pose:?}"
                );
                assert!(out.theta_hat.iter().all(|v| v.is_finite()));
                // Projected output: no internal (antagonistic) component.
                let internal = (nalgebra::Matrix4::identity() - reference.projection.projector)
                    * out.torque_nm;
                assert!(
                    internal.amax() <= 1e-9 * out.torque_nm.amax().max(1e-9),
                    "{kind:?} internal torque {internal:?}"
                );
            }
        }
    }
}

#[test]
fn the_adaptive_law_moves_the_estimate_toward_a_missing_plate_and_projection_bounds_it() {
    // A plate-acceleration-shaped error: when the measured joints lag the desired ones in
    // the direction of Y2d Θ, law (11) must increase Θ̂ (K Y2dᵀ e2 > 0).
    let kin = kinematics();
    let traj = fig3_trajectory(1);
    let rate = 1_000.0;
    let mut gains = Gains::soft();
    gains.project_theta_hat = true;
    gains.theta_hat_max = [0.5, 0.1];
    let mut law = controller(LawKind::RiseAdaptive, gains, rate);
    for k in 0..(traj.duration_s() * rate) as usize {
        let reference =
            ReferenceState::new(&kin, &traj.sample(k as f64 / rate)).expect("reachable");
        let y2 = dualv_controller::dynamics::plate_regressor(
            &reference.projection.jm_t_pinv,
            &reference.cartesian.acceleration,
        );
        let lag = y2 * nalgebra::Vector2::new(1.8, 0.02) * 1e-4;
        law.step(&(reference.q - lag), &reference).expect("finite");
    }
    let theta = law.theta_hat();
    assert!(theta.x > 0.0, "m̂ increased: {theta:?}");
    assert!(
        theta.x <= 0.5 + 1e-12,
        "projected onto the bound: {theta:?}"
    );
}

/// The nominal model with the simulated plant's kind of joint losses on every joint.
fn model_with_losses() -> NominalModel {
    NominalModel {
        joint_losses: JointLosses {
            per_joint: [[0.2, 0.3, 0.05, -0.01]; 4],
            coulomb_smoothing_rad_s: 0.01,
            cogging_periods_per_rev: 32.0,
        },
        ..NominalModel::dual_v_default()
    }
}

#[test]
fn the_models_joint_losses_add_exactly_their_torque_to_the_feedforward() {
    let kin = kinematics();
    let settings = LawSettings {
        rate_hz: 1_000.0,
        velocity_filter_hz: 200.0,
        project_torque: true,
    };
    let traj = fig3_trajectory(1);
    let reference = ReferenceState::new(&kin, &traj.sample(0.33)).expect("reachable");
    assert!(reference.q_dot.amax() > 0.05, "a moving sample");
    for kind in [LawKind::RiseAdaptive, LawKind::RiseAdaptiveTorque] {
        let without = Controller::new(
            kind,
            Gains::soft(),
            settings,
            NominalModel::dual_v_default(),
            kin,
        )
        .step(&reference.q, &reference)
        .expect("finite");
        // Adapting with zero gains: the estimates stay the model's.
        let gains = Gains {
            adapt_joint_losses: true,
            ..Gains::soft()
        };
        let mut law = Controller::new(kind, gains, settings, model_with_losses(), kin);
        let with = law.step(&reference.q, &reference).expect("finite");
        let losses = model_with_losses().joint_losses;
        let expected = dynamics::joint_loss_torque(
            &dynamics::joint_loss_regressor(&losses, &reference.q, &reference.q_dot),
            &dynamics::joint_loss_parameters(&losses),
        );
        let added = with.feedforward_nm - without.feedforward_nm;
        assert!(
            (added - expected).amax() < 1e-12,
            "{kind:?}: added {added:?}, expected {expected:?}"
        );
        assert!(expected.amax() > 0.1, "the losses are not negligible here");
        assert_eq!(law.joint_losses(), dynamics::joint_loss_parameters(&losses));
    }
}

#[test]
fn the_joint_loss_estimates_follow_the_adaptation_law_joint_by_joint() {
    // Law (11): dθ̂_i/dt = K ⊙ φ_i e2_i. An error on joint 1 only moves joint 1's
    // estimates, by exactly one trapezoid step of that rate on the first step.
    let kin = kinematics();
    let rate_hz = 1_000.0;
    let settings = LawSettings {
        rate_hz,
        velocity_filter_hz: 200.0,
        project_torque: true,
    };
    let gains = Gains {
        adapt_joint_losses: true,
        adapt_gain_losses: [5.0, 7.0, 3.0, 2.0],
        ..Gains::soft()
    };
    let traj = fig3_trajectory(1);
    let reference = ReferenceState::new(&kin, &traj.sample(0.33)).expect("reachable");
    let model = model_with_losses();
    let mut law = Controller::new(LawKind::RiseAdaptive, gains, settings, model, kin);
    let offset_rad = 1e-4;
    let measured = reference.q - Joints::new(offset_rad, 0.0, 0.0, 0.0);
    let out = law.step(&measured, &reference).expect("finite");
    let e2 = out.e2[0];
    assert!((e2 - gains.alpha1 * offset_rad).abs() < 1e-15, "e2 {e2}");
    let phi = dynamics::joint_loss_regressor(&model.joint_losses, &reference.q, &reference.q_dot);
    let before = dynamics::joint_loss_parameters(&model.joint_losses);
    let after = law.joint_losses();
    for term in 0..4 {
        let expected = gains.adapt_gain_losses[term] * phi[(0, term)] * e2 / rate_hz;
        let moved = after[(0, term)] - before[(0, term)];
        assert!(
            // Exact up to the rounding of before + Δ (a few ulps of the parameter).
            (moved - expected).abs() <= 4.0 * f64::EPSILON * before[(0, term)].abs(),
            "term {term}: moved {moved:e}, expected {expected:e}"
        );
        assert!(expected.abs() > 0.0 || phi[(0, term)] == 0.0);
        for joint in 1..4 {
            assert_eq!(after[(joint, term)], before[(joint, term)], "joint {joint}");
        }
    }
}
