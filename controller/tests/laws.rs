//! The laws' numerical behaviour without a plant: bounded integrators, finite torques,
//! internal torques removed.

mod common;

use common::{kinematics, random_pose, rng, uniform};
use dualv_controller::{
    CartesianSample, Controller, Gains, Joints, LawKind, LawSettings, NominalModel, Pose,
    ReferenceState, Trajectory,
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
