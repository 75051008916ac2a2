//! The simulated plant's physics: energy conservation, the work–energy theorem, and the
//! nominal model as its exact inverse when their parameters agree.

use dualv_controller::kinematics::Kinematics;
use dualv_controller::trajectory::QuinticMove;
use dualv_controller::{
    Geometry, JointLosses, Joints, NominalModel, Pose, ReferenceState, dynamics,
};
use dualv_drivers::{Plant, PlantParams};
use nalgebra::Vector2;

fn plant(params: PlantParams, rate_hz: f64) -> Plant {
    let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
    Plant::new(kin, params, rate_hz, Pose::zeros()).expect("home is reachable")
}

#[test]
fn frictionless_free_motion_conserves_kinetic_energy() {
    let mut p = plant(PlantParams::dual_v_default().ideal(), 10_000.0);
    p.set_velocity(Pose::new(0.002, -0.0015, 0.02));
    let initial = p.kinetic_energy().expect("reachable");
    let mut worst: f64 = 0.0;
    for _ in 0..100_000 {
        p.step(&Joints::zeros()).expect("stays reachable");
        let ke = p.kinetic_energy().expect("reachable");
        worst = worst.max(((ke - initial) / initial).abs());
    }
    let moved = p.state().pose;
    assert!(
        moved.x.abs() > 0.01,
        "the plate really moved over 10 s: {moved:?}"
    );
    assert!(worst <= 1e-6, "relative KE drift {worst:e} over 10 s");
}

#[test]
fn kinetic_energy_changes_by_the_work_of_the_joint_torques() {
    let rate = 10_000.0;
    let mut p = plant(PlantParams::dual_v_default().ideal(), rate);
    let dt = 1.0 / rate;
    let torque_at = |t: f64| {
        Joints::new(
            0.05 * (7.0 * t).sin(),
            -0.04 * (5.0 * t).cos(),
            0.03 * (3.0 * t).sin(),
            0.02 * (11.0 * t).sin() - 0.01,
        )
    };
    let mut work = 0.0;
    let ke0 = p.kinetic_energy().expect("reachable");
    let mut checks = 0;
    for k in 0..5_000 {
        let t = k as f64 * dt;
        // Torque held over the period: power Γᵀ q̇ integrated by Simpson on the period.
        let tau = torque_at(t);
        let start = p.clone();
        let power_start = tau.dot(&start.joint_velocities().expect("reachable"));
        let mut half = start.clone();
        half.advance(&tau, dt / 2.0).expect("reachable");
        let power_mid = tau.dot(&half.joint_velocities().expect("reachable"));
        p.advance(&tau, dt).expect("reachable");
        let power_end = tau.dot(&p.joint_velocities().expect("reachable"));
        work += dt / 6.0 * (power_start + 4.0 * power_mid + power_end);
        if k % 500 == 499 {
            let delta_ke = p.kinetic_energy().expect("reachable") - ke0;
            assert!(delta_ke.abs() > 1e-6, "the torque did work");
            assert!(
                (delta_ke - work).abs() <= 1e-6 * delta_ke.abs().max(1e-3),
                "t={t}: ΔKE {delta_ke:e} vs work {work:e}"
            );
            checks += 1;
        }
    }
    assert_eq!(checks, 10);
}

/// The nominal model with the plant's exact lumped parameters: the coupler half-masses
/// go to the crank tip (I_a) and the plate joint (m_tp, I_tp), Γ3 carries the rest.
fn exact_nominal(params: &PlantParams, geometry: &Geometry) -> (NominalModel, Vector2<f64>) {
    let (m_tp, i_tp) = params.lumped_plate(geometry.plate_joint_spacing_m);
    let model = NominalModel {
        crank_inertia_kgm2: params.crank_inertia_kgm2
            + params.coupler_mass_kg / 2.0 * geometry.crank_length_m.powi(2),
        coupler_mass_kg: params.coupler_mass_kg,
        coupler_inertia_kgm2: params.coupler_inertia_kgm2,
        plate_mass_kg: m_tp,
        plate_inertia_kgm2: i_tp,
        joint_losses: JointLosses {
            per_joint: [[
                params.coulomb_friction_nm,
                params.viscous_friction_nms_per_rad,
                params.cogging_amplitude_nm,
                0.0,
            ]; 4],
            coulomb_smoothing_rad_s: params.coulomb_smoothing_rad_s,
            cogging_periods_per_rev: params.cogging_periods_per_rev,
        },
    };
    (model, Vector2::new(m_tp, i_tp))
}

/// Feed the nominal inverse dynamics of `m` to the plant as open-loop torque (the
/// period's midpoint torque held over the period: second-order accurate) and return the
/// largest pose deviation from the move (m/rad).
fn open_loop_deviation(
    kin: &Kinematics,
    model: &NominalModel,
    theta: &Vector2<f64>,
    p: &mut Plant,
    m: &QuinticMove,
    rate: f64,
) -> f64 {
    let dt = 1.0 / rate;
    let mut worst: f64 = 0.0;
    for k in 0..(m.duration_s * rate).round() as usize {
        let sample = m.sample((k as f64 + 0.5) * dt);
        let r = ReferenceState::new(kin, &sample).expect("reachable");
        let mut torque = dynamics::inverse_dynamics(
            kin,
            model,
            &r.legs,
            &r.jm,
            &r.projection.jm_t_pinv,
            &r.jm_dot_xdot,
            &sample.velocity,
            &sample.acceleration,
            theta,
        );
        if model.joint_losses.any() {
            let regressor = dynamics::joint_loss_regressor(&model.joint_losses, &r.q, &r.q_dot);
            let parameters = dynamics::joint_loss_parameters(&model.joint_losses);
            torque += dynamics::joint_loss_torque(&regressor, &parameters);
        }
        p.advance(&torque, dt).expect("reachable");
        worst = worst.max((p.state().pose - m.sample((k + 1) as f64 * dt).pose).amax());
    }
    worst
}

#[test]
fn nominal_inverse_dynamics_drives_the_frictionless_plant_along_the_trajectory_open_loop() {
    let geometry = Geometry::dual_v_default();
    let kin = Kinematics::new(&geometry).expect("valid geometry");
    let params = PlantParams::dual_v_default().ideal();
    let (model, theta) = exact_nominal(&params, &geometry);
    let rate = 20_000.0;
    let mut p = plant(params, rate);
    let moves = [
        QuinticMove {
            from: Pose::zeros(),
            to: Pose::new(0.02, 0.04, 15f64.to_radians()),
            duration_s: 0.8,
        },
        QuinticMove {
            from: Pose::new(0.02, 0.04, 15f64.to_radians()),
            to: Pose::zeros(),
            duration_s: 0.8,
        },
    ];
    let mut worst: f64 = 0.0;
    let mut t0 = 0.0;
    for m in &moves {
        worst = worst.max(open_loop_deviation(&kin, &model, &theta, &mut p, m, rate));
        t0 += m.duration_s;
    }
    assert!(t0 > 1.5);
    assert!(worst < 2e-7, "open-loop deviation {worst:e} (m/rad)");
    // And with the nominal model's own 5 %-low crank inertia, it visibly does not track.
    let low = NominalModel {
        crank_inertia_kgm2: 0.038,
        ..model
    };
    let mut q = plant(params, rate);
    let deviation = open_loop_deviation(&kin, &low, &theta, &mut q, &moves[0], rate);
    assert!(
        deviation > 100.0 * worst,
        "model mismatch shows: {deviation:e}"
    );
}

#[test]
fn the_joint_loss_model_is_the_plants_friction_and_cogging() {
    // The plant with its Coulomb, viscous and cogging torques on: the nominal inverse
    // dynamics plus the nominal joint losses (the form `identify` estimates and the laws
    // can adapt) drive it along the move open loop; without the losses it drifts away.
    let geometry = Geometry::dual_v_default();
    let kin = Kinematics::new(&geometry).expect("valid geometry");
    let params = PlantParams::dual_v_default();
    assert!(params.coulomb_friction_nm > 0.0 && params.cogging_amplitude_nm > 0.0);
    let (model, theta) = exact_nominal(&params, &geometry);
    let rate = 20_000.0;
    let motion = QuinticMove {
        from: Pose::zeros(),
        to: Pose::new(0.02, 0.04, 15f64.to_radians()),
        duration_s: 0.8,
    };
    let mut p = plant(params, rate);
    let with_losses = open_loop_deviation(&kin, &model, &theta, &mut p, &motion, rate);
    assert!(
        with_losses < 2e-6,
        "open-loop deviation {with_losses:e} (m/rad)"
    );
    let frictionless_model = NominalModel {
        joint_losses: JointLosses::none(),
        ..model
    };
    let mut q = plant(params, rate);
    let without = open_loop_deviation(&kin, &frictionless_model, &theta, &mut q, &motion, rate);
    assert!(
        without > 100.0 * with_losses,
        "the losses matter: {without:e} against {with_losses:e}"
    );
}

#[test]
fn encoders_quantize_and_noise_is_reproducible() {
    let params = PlantParams::dual_v_default();
    let mut a = plant(params, 10_000.0);
    let mut b = plant(params, 10_000.0);
    let truth = a.joint_positions().expect("reachable");
    let lsb = std::f64::consts::TAU / f64::from(params.encoder_counts_per_rev);
    for _ in 0..100 {
        let ra = a.encoder_reading().expect("reachable");
        let rb = b.encoder_reading().expect("reachable");
        assert_eq!(ra, rb, "same seed, same readings");
        for i in 0..4 {
            let counts = ra[i] / lsb;
            assert!((counts - counts.round()).abs() < 1e-6, "whole counts");
            assert!(
                (ra[i] - truth[i]).abs() <= 1.5 * lsb + 1e-15,
                "within ±1 count + rounding"
            );
        }
    }
    let mut c = plant(PlantParams { seed: 7, ..params }, 10_000.0);
    let differs = (0..20).any(|_| c.encoder_reading().ok() != a.encoder_reading().ok());
    assert!(differs, "another seed gives other noise");
}

#[test]
fn actuation_is_delayed_by_one_period_and_saturated() {
    let params = PlantParams {
        actuation_delay_periods: 1,
        ..PlantParams::dual_v_default().ideal()
    };
    let mut p = plant(params, 10_000.0);
    p.step(&Joints::new(1.0, 0.0, 0.0, 0.0)).expect("reachable");
    assert_eq!(
        p.state().velocity,
        Pose::zeros(),
        "nothing moves in the first period"
    );
    p.step(&Joints::zeros()).expect("reachable");
    assert!(
        p.state().velocity.amax() > 0.0,
        "the command acts one period later"
    );
    assert_eq!(
        p.saturate(&Joints::new(500.0, -500.0, f64::NAN, 1.0)),
        Joints::new(127.0, -127.0, 0.0, 1.0)
    );
}
