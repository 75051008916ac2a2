//! The effects of a real robot in the simulated plant (docs/simulation.md, "Effects of a
//! real robot"): each one's behaviour, that none creates energy, and that each one off is
//! the plant without it, bit for bit.

use dualv_controller::kinematics::Kinematics;
use dualv_controller::{Geometry, Joints, Pose};
use dualv_drivers::{DriveParams, FrictionParams, JointParams, Plant, PlantParams, SensingParams};

const RATE_HZ: f64 = 10_000.0;

fn plant(params: PlantParams) -> Plant {
    let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
    Plant::new(kin, params, RATE_HZ, Pose::new(0.01, -0.02, 0.1)).expect("reachable")
}

/// A torque that moves the plate about the workspace (N·m).
fn torque_at(k: u32) -> Joints {
    let t = f64::from(k) / RATE_HZ;
    Joints::new(
        0.8 * (7.0 * t).sin(),
        -0.6 * (5.0 * t).cos(),
        0.5 * (3.0 * t).sin(),
        0.4 * (11.0 * t).sin() - 0.1,
    )
}

fn same_bits(a: &Pose, b: &Pose) -> bool {
    a.iter()
        .zip(b.iter())
        .all(|(x, y)| x.to_bits() == y.to_bits())
}

// --- Drive ---------------------------------------------------------------------------

#[test]
fn the_current_loop_reaches_63_percent_of_a_step_at_one_over_two_pi_fc() {
    // 1/(2π f_c) = 10 periods exactly; the lag's output is sampled at period boundaries.
    let f_c = RATE_HZ / (std::f64::consts::TAU * 10.0);
    let mut p = plant(PlantParams {
        drive: DriveParams {
            current_loop_hz: f_c,
            ..DriveParams::OFF
        },
        ..PlantParams::dual_v_default().ideal()
    });
    let step = Joints::new(0.5, -0.3, 0.2, 0.4);
    for _ in 0..10 {
        p.step(&step).expect("reachable");
    }
    let fraction = p.drive_torque_nm().component_div(&step);
    for i in 0..4 {
        assert!(
            (fraction[i] - (1.0 - (-1.0f64).exp())).abs() < 1e-12,
            "axis {i}: {}",
            fraction[i]
        );
    }
    // And the lag is first order: after 5 time constants 99.3 %, never above the step.
    for _ in 0..40 {
        p.step(&step).expect("reachable");
        assert!(p.drive_torque_nm().component_div(&step).max() < 1.0);
    }
    assert!(p.drive_torque_nm().component_div(&step).min() > 0.993);
}

#[test]
fn the_drive_with_zero_command_injects_nothing() {
    // Lag, torque-constant error and ripple at a pose where the ripple's sine is not 0.
    let mut p = plant(PlantParams {
        drive: DriveParams {
            current_loop_hz: 800.0,
            torque_constant_error: [0.1, -0.1, 0.05, 0.2],
            torque_ripple_fraction: 0.05,
            torque_ripple_periods_per_rev: 7,
        },
        ..PlantParams::dual_v_default().ideal()
    });
    let start = p.state().pose;
    for _ in 0..2000 {
        p.step(&Joints::zeros()).expect("reachable");
    }
    assert_eq!(p.state().velocity, Pose::zeros());
    assert_eq!(p.state().pose, start);
    assert_eq!(p.mechanical_energy().expect("reachable"), 0.0);
}

#[test]
fn the_torque_constant_error_is_a_gain_on_each_axis() {
    let error = [0.08, -0.05, 0.0, 0.12];
    let mut scaled = plant(PlantParams {
        drive: DriveParams {
            torque_constant_error: error,
            ..DriveParams::OFF
        },
        ..PlantParams::dual_v_default()
    });
    let mut exact = plant(PlantParams::dual_v_default());
    for k in 0..2000 {
        let tau = torque_at(k);
        scaled.step(&tau).expect("reachable");
        exact
            .step(&Joints::from_fn(|i, _| tau[i] * (1.0 + error[i])))
            .expect("reachable");
    }
    assert!(same_bits(&scaled.state().pose, &exact.state().pose));
    assert!((scaled.state().pose - Pose::new(0.01, -0.02, 0.1)).amax() > 1e-4);
}

#[test]
fn ripple_changes_the_motion_under_torque() {
    let ripple = DriveParams {
        torque_ripple_fraction: 0.05,
        torque_ripple_periods_per_rev: 30,
        ..DriveParams::OFF
    };
    let mut with = plant(PlantParams {
        drive: ripple,
        ..PlantParams::dual_v_default().ideal()
    });
    let mut without = plant(PlantParams::dual_v_default().ideal());
    for k in 0..3000 {
        with.step(&torque_at(k)).expect("reachable");
        without.step(&torque_at(k)).expect("reachable");
    }
    let d = (with.state().pose - without.state().pose).amax();
    assert!(d > 1e-7, "ripple of 5 % moves the plate differently: {d:e}");
}

// --- Sensing -------------------------------------------------------------------------

#[test]
fn the_reading_is_the_angle_of_k_periods_ago_and_the_motion_is_untouched() {
    let delay = 3;
    let mut late = plant(PlantParams {
        sensing: SensingParams {
            measurement_delay_periods: delay,
            ..SensingParams::OFF
        },
        ..PlantParams::dual_v_default().ideal()
    });
    let mut now = plant(PlantParams::dual_v_default().ideal());
    let mut readings = Vec::new();
    for k in 0..500 {
        readings.push(now.encoder_reading().expect("reachable"));
        let r = late.encoder_reading().expect("reachable");
        let expected = readings[readings.len().saturating_sub(delay + 1)];
        assert_eq!(r, expected, "period {k}");
        late.step(&torque_at(k)).expect("reachable");
        now.step(&torque_at(k)).expect("reachable");
        assert!(same_bits(&late.state().pose, &now.state().pose));
    }
    assert_ne!(readings[0], readings[499], "the joints moved");
}

#[test]
fn the_interpolation_error_enters_the_reading_once_per_line() {
    let (amplitude, lines) = (3.0, 4096);
    let mut p = plant(PlantParams {
        sensing: SensingParams {
            encoder_interpolation_error_counts: amplitude,
            encoder_signal_periods_per_rev: lines,
            ..SensingParams::OFF
        },
        ..PlantParams::dual_v_default().ideal()
    });
    let counts_per_rad = f64::from(p.params().encoder_counts_per_rev) / std::f64::consts::TAU;
    let mut peak: f64 = 0.0;
    for k in 0..3000 {
        let truth = p.motor_angles();
        let reading = p.encoder_reading().expect("reachable");
        for i in 0..4 {
            let error = (reading[i] - truth[i]) * counts_per_rad;
            let expected = amplitude * (f64::from(lines) * truth[i]).sin();
            assert!(
                (error - expected).abs() <= 0.5 + 1e-6,
                "period {k} axis {i}"
            );
            peak = peak.max(error.abs());
        }
        p.step(&torque_at(k)).expect("reachable");
    }
    assert!(
        peak > amplitude - 0.5,
        "the error reached its amplitude: {peak}"
    );
}

// --- Friction beyond Coulomb + viscous -------------------------------------------------

#[test]
fn stribeck_and_position_friction_only_take_energy_out() {
    let mut p = plant(PlantParams {
        cogging_amplitude_nm: 0.0,
        friction: FrictionParams {
            stribeck_excess_friction_nm: 0.3,
            stribeck_velocity_rad_s: 0.05,
            friction_position_fraction: 1.0,
            friction_position_periods_per_rev: 12,
        },
        ..PlantParams::dual_v_default()
    });
    p.set_velocity(Pose::new(0.02, -0.015, 0.2));
    let initial = p.mechanical_energy().expect("reachable");
    let mut last = initial;
    for _ in 0..3000 {
        p.step(&Joints::zeros()).expect("reachable");
        let e = p.mechanical_energy().expect("reachable");
        assert!(e <= last * (1.0 + 1e-9), "energy rose: {last:e} → {e:e}");
        last = e;
    }
    assert!(
        last < 0.5 * initial,
        "friction dissipated: {initial:e} → {last:e}"
    );
}

#[test]
fn the_stribeck_rise_holds_a_torque_the_coulomb_level_alone_lets_slide() {
    // 0.3 N·m on each joint with the signs of an x motion's joint rates, between the
    // Coulomb level 0.2 and the static level 0.6: in any direction v the drive's power
    // is at most 0.3 Σ|q̇ᵢ| and the static friction's 0.6 Σ|q̇ᵢ|, so with Stribeck the
    // joints only creep (the tanh smoothing's creep, ~0.3 ε); without it the x motion
    // gains 0.1 Σ|q̇ᵢ| and accelerates.
    let params = PlantParams {
        cogging_amplitude_nm: 0.0,
        viscous_friction_nms_per_rad: 0.0,
        coulomb_friction_nm: 0.2,
        coulomb_smoothing_rad_s: 0.001,
        ..PlantParams::dual_v_default().ideal()
    };
    let mut coulomb = plant(params);
    let mut probe = coulomb.clone();
    probe.set_velocity(Pose::new(1.0, 0.0, 0.0));
    let push = probe
        .joint_velocities()
        .expect("reachable")
        .map(|r| 0.3f64.copysign(r));
    let mut stribeck = plant(PlantParams {
        friction: FrictionParams {
            stribeck_excess_friction_nm: 0.4,
            stribeck_velocity_rad_s: 0.05,
            ..FrictionParams::OFF
        },
        ..params
    });
    for _ in 0..2000 {
        coulomb.step(&push).expect("reachable");
        stribeck.step(&push).expect("reachable");
    }
    let slide = coulomb.joint_velocities().expect("reachable").amax();
    let creep = stribeck.joint_velocities().expect("reachable").amax();
    assert!(slide > 0.1, "slides: {slide}");
    assert!(creep < 0.01 * slide, "creep {creep:e} vs slide {slide:e}");
}

// --- Structure -----------------------------------------------------------------------

fn compliant(joint: JointParams) -> PlantParams {
    PlantParams {
        joint,
        ..PlantParams::dual_v_default().ideal()
    }
}

const SPRING: JointParams = JointParams {
    rotor_inertia_kgm2: 0.01,
    joint_stiffness_nm_per_rad: 2.0e4,
    joint_damping_nms_per_rad: 0.0,
    joint_clearance_mrad: 0.0,
};

/// The initial mechanical energy, its largest relative change over `periods` of free
/// motion, and the largest twist |θ − q| (rad) met.
fn free_energy_drift(p: &mut Plant, periods: u32) -> (f64, f64, f64) {
    let initial = p.mechanical_energy().expect("reachable");
    let (mut worst, mut twist): (f64, f64) = (0.0, 0.0);
    for _ in 0..periods {
        p.step(&Joints::zeros()).expect("reachable");
        let e = p.mechanical_energy().expect("reachable");
        worst = worst.max(((e - initial) / initial).abs());
        twist = twist.max((p.motor_angles() - p.joint_positions().expect("reachable")).amax());
    }
    (initial, worst, twist)
}

/// Free motion for 1 s (over 200 periods of the first mode) of the compliant plant with
/// `substeps` RK4 steps per period: (initial energy, relative drift, largest twist).
fn free_compliant(clearance_mrad: f64, substeps: u32) -> (f64, f64, f64) {
    let mut p = plant(PlantParams {
        substeps,
        ..compliant(JointParams {
            joint_clearance_mrad: clearance_mrad,
            ..SPRING
        })
    });
    assert_eq!(p.params().substeps, substeps, "the rule asks for fewer");
    p.set_velocity(Pose::new(0.01, -0.008, 0.05));
    p.set_motor_velocity(Joints::new(0.3, -0.2, 0.1, 0.25));
    free_energy_drift(&mut p, 10_000)
}

#[test]
fn a_compliant_robot_in_free_motion_conserves_rotor_chain_and_spring_energy() {
    // RK4 loses (ωh)⁶/72 of an oscillator's energy per step: with the top mode at
    // 252 Hz and 4 substeps at 10 kHz, 2.2e-6 over 1 s; measured 1.8e-6, and 2.1e-9 with
    // 16 substeps: the drift is the integrator's, and it converges.
    let (initial, coarse, twist) = free_compliant(0.0, 4);
    assert!(initial > 1e-4);
    assert!(twist > 1e-4, "the springs worked: {twist:e}");
    assert!(coarse <= 1e-5, "relative energy drift {coarse:e} over 1 s");
    let (_, fine, _) = free_compliant(0.0, 16);
    assert!(
        fine <= 1e-8,
        "relative energy drift {fine:e} over 1 s, 16 substeps"
    );
}

#[test]
fn with_clearance_the_energy_is_conserved_to_integration_accuracy() {
    // The dead band's kinks cost RK4 its order (about first order in h at each contact):
    // measured 6.8e-4 over 1 s with 4 substeps, 9e-6 with 32.
    let (_, coarse, twist) = free_compliant(1.5, 4);
    assert!(
        twist > 0.75e-3,
        "the cranks crossed the dead band: {twist:e}"
    );
    assert!(coarse <= 2e-3, "relative energy drift {coarse:e} over 1 s");
    let (_, fine, _) = free_compliant(1.5, 32);
    assert!(
        fine <= 5e-5,
        "relative energy drift {fine:e} over 1 s, 32 substeps"
    );
}

#[test]
fn with_damping_the_energy_never_grows() {
    let mut p = plant(compliant(JointParams {
        joint_damping_nms_per_rad: 2.0,
        joint_clearance_mrad: 1.0,
        ..SPRING
    }));
    p.set_velocity(Pose::new(0.01, -0.008, 0.05));
    p.set_motor_velocity(Joints::new(0.3, -0.2, 0.1, 0.25));
    let initial = p.mechanical_energy().expect("reachable");
    let mut last = initial;
    for _ in 0..5000 {
        p.step(&Joints::zeros()).expect("reachable");
        let e = p.mechanical_energy().expect("reachable");
        assert!(e <= last * (1.0 + 1e-10), "energy rose: {last:e} → {e:e}");
        last = e;
    }
    assert!(
        last < 0.99 * initial,
        "the damper dissipated: {initial:e} → {last:e}"
    );
}

#[test]
fn in_the_dead_band_the_crank_floats() {
    // The rotors turn at 0.1 rad/s with the chain at rest: for the first (b/2)/0.1 s
    // no torque reaches the chain.
    let mut p = plant(compliant(JointParams {
        joint_clearance_mrad: 2.0,
        ..SPRING
    }));
    p.set_motor_velocity(Joints::repeat(0.1));
    let start = p.state().pose;
    for _ in 0..99 {
        p.step(&Joints::zeros()).expect("reachable");
    }
    assert_eq!(
        p.state().pose,
        start,
        "the chain did not move inside the band"
    );
    for _ in 0..50 {
        p.step(&Joints::zeros()).expect("reachable");
    }
    assert_ne!(p.state().pose, start, "contact after 10 ms");
}

#[test]
fn a_free_oscillation_along_a_mode_has_the_predicted_frequency() {
    let p = plant(compliant(SPRING));
    let modes = p.elastic_modes().expect("reachable").expect("compliant");
    for (k, (hz, shape)) in modes.iter().enumerate() {
        let mut q = p.clone();
        let scale = 1e-3;
        q.set_motor_velocity(Joints::from_fn(|i, _| scale * shape[i]));
        q.set_velocity(Pose::new(
            scale * shape[4],
            scale * shape[5],
            scale * shape[6],
        ));
        // The axis that twists most in this mode.
        let rates = q.motor_velocities().expect("reachable") - q.joint_velocities().expect("ok");
        let axis = rates.iamax();
        let twist =
            |q: &Plant| q.motor_angles()[axis] - q.joint_positions().expect("reachable")[axis];
        // The twist's upward zero crossings over 20 periods, linearly interpolated.
        let mut crossings = Vec::new();
        let mut previous = twist(&q);
        let periods = (20.0 / hz * RATE_HZ).ceil() as u32 + 2;
        for n in 1..=periods {
            q.step(&Joints::zeros()).expect("reachable");
            let now = twist(&q);
            if previous < 0.0 && now >= 0.0 {
                let t = (f64::from(n) - now / (now - previous)) / RATE_HZ;
                crossings.push(t);
            }
            previous = now;
        }
        assert!(
            crossings.len() >= 19,
            "mode {k}: {} crossings",
            crossings.len()
        );
        let measured =
            (crossings.len() - 1) as f64 / (crossings[crossings.len() - 1] - crossings[0]);
        assert!(
            (measured - hz).abs() <= 2e-3 * hz,
            "mode {k}: measured {measured} Hz, predicted {hz} Hz"
        );
    }
}

#[test]
fn zero_stiffness_is_the_rigid_plant_bit_for_bit() {
    let mut off = plant(PlantParams {
        joint: JointParams {
            rotor_inertia_kgm2: 0.01,
            joint_stiffness_nm_per_rad: 0.0,
            joint_damping_nms_per_rad: 5.0,
            joint_clearance_mrad: 2.0,
        },
        ..PlantParams::dual_v_default()
    });
    let mut rigid = plant(PlantParams::dual_v_default());
    for k in 0..2000 {
        off.step(&torque_at(k)).expect("reachable");
        rigid.step(&torque_at(k)).expect("reachable");
        assert_eq!(
            off.encoder_reading().expect("ok"),
            rigid.encoder_reading().expect("ok")
        );
    }
    assert!(same_bits(&off.state().pose, &rigid.state().pose));
    assert!(same_bits(&off.state().velocity, &rigid.state().velocity));
    assert_eq!(off.elastic_modes_hz().expect("reachable"), None);
}

#[test]
fn the_first_modes_docs_simulation_md_reports() {
    // docs/simulation.md, "First modes": J_r = 0.01 kg·m², the workspace centre.
    let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
    for (k, expected_hz) in [
        (1.0e3, 50.3),
        (5.0e3, 112.5),
        (2.0e4, 225.1),
        (1.0e5, 503.3),
    ] {
        let params = compliant(JointParams {
            joint_stiffness_nm_per_rad: k,
            ..SPRING
        });
        let p = Plant::new(kin, params, RATE_HZ, Pose::zeros()).expect("reachable");
        let modes = p.elastic_modes_hz().expect("reachable").expect("compliant");
        assert!((modes[0] - expected_hz).abs() < 0.05, "k {k}: {modes:?}");
    }
}
