//! One full control step of each law: desired-pose IK, Jm, J̇m Ẋ, projector, regressor,
//! Γ3 and the law itself, as the control thread runs it each period.

use criterion::{Criterion, criterion_group, criterion_main};
use dualv_controller::{
    Controller, Gains, Geometry, Joints, Kinematics, LawKind, LawSettings, NominalModel, Pose,
    ReferenceState, Trajectory,
};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
    let deg = 15f64.to_radians();
    let traj = Trajectory::new(
        vec![
            Pose::zeros(),
            Pose::new(0.02, 0.04, deg),
            Pose::zeros(),
            Pose::new(-0.02, -0.04, -deg),
            Pose::zeros(),
        ],
        0.8,
        1000,
    )
    .expect("valid");
    let settings = LawSettings {
        rate_hz: 10_000.0,
        velocity_filter_hz: 200.0,
        project_torque: true,
    };
    let mut group = c.benchmark_group("control_step");
    for kind in LawKind::ALL {
        let mut law = Controller::new(
            kind,
            Gains::soft(),
            settings,
            NominalModel::dual_v_default(),
            kin,
        );
        let mut k: u64 = 0;
        group.bench_function(kind.name(), |b| {
            b.iter(|| {
                let t = (k % 32_000) as f64 * 1e-4;
                k += 1;
                let reference = ReferenceState::new(&kin, &traj.sample(t)).expect("reachable");
                let q = reference.q + Joints::repeat(1e-6);
                black_box(law.step(black_box(&q), &reference).expect("finite"))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
