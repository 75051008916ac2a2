//! One control period of `dualvd simulate` against the control step alone, in one
//! criterion run (issue 20: the whole offline step ≤ 2.5× the control step).
//!
//! - `control_step/LAW`: the desired sample, its reference (IK, Jm, J̇mẊ, projector) and
//!   the law, as the control thread computes them each period (the controller crate's
//!   own benchmark, here beside the other so that both see the same machine).
//! - `offline_step/LAW`: what `simulate` does per period (`offline::simulate`'s loop):
//!   encoder reading, desired sample and reference, the control step (FK, checks, law,
//!   clamp), the plant's period (delay, saturation, RK4 with friction and cogging), the
//!   criteria and the Θ̂ cycle statistics, and one telemetry.csv row every 10 periods
//!   formatted into memory.
//!
//! Soft gains, payload scenario, the embedded configuration; the trajectory runs on, so
//! the samples cover its moves and rests. Run: `cargo bench -p dualv-lab --bench
//! offline_step`; `scripts/bench-sim.sh --criterion` runs it and records the ratio.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use dualv_config::Config;
use dualv_controller::{Criteria, LawKind, ReferenceState};
use dualv_drivers::{Drive, LoopbackDrive, Plant};
use dualv_lab::stats::CycleAccumulator;
use dualv_runtime::control::ControlStep;
use dualv_runtime::setup::{self, Scenario};

const LAWS: [LawKind; 2] = [LawKind::Rise, LawKind::RiseAdaptiveTorque];

fn bench(c: &mut Criterion) {
    let cfg = Config::embedded_default();
    let rate_hz = cfg.control.rate_hz;
    let period_s = 1.0 / rate_hz;
    let kin = setup::kinematics(&cfg).expect("kinematics");
    let trajectory = cfg.trajectory().expect("trajectory");
    let mut group = c.benchmark_group("offline");
    for law in LAWS {
        let mut controller = setup::controller(&cfg, law, "soft", rate_hz).expect("law");
        let mut k: u64 = 0;
        group.bench_function(format!("control_step/{}", law.name()), |b| {
            b.iter(|| {
                let t_s = k as f64 * period_s;
                k += 1;
                let reference =
                    ReferenceState::new(&kin, &trajectory.sample(t_s)).expect("reachable");
                let q = reference.q + dualv_controller::Joints::repeat(1e-6);
                black_box(controller.step(black_box(&q), &reference).expect("finite"))
            })
        });

        let params = setup::plant_params(&cfg, Scenario::Payload);
        let plant = Plant::new(kin, params, rate_hz, trajectory.start()).expect("start pose");
        let mut drive = LoopbackDrive::new(plant);
        drive.request_enable().expect("enabled");
        let controller = setup::controller(&cfg, law, "soft", rate_hz).expect("law");
        let mut step = ControlStep::new(controller, kin, setup::safety_limits(&cfg));
        let cycle = (trajectory.cycle_duration_s() * rate_hz).round() as u64;
        let (mut m_cycles, mut i_cycles) =
            (CycleAccumulator::new(cycle), CycleAccumulator::new(cycle));
        let mut criteria = Criteria::default();
        let mut csv: Vec<u8> = Vec::with_capacity(1 << 20);
        let mut k: u64 = 0;
        group.bench_function(format!("offline_step/{}", law.name()), |b| {
            b.iter(|| {
                let t_s = k as f64 * period_s;
                let feedback = drive.read().expect("drive");
                let desired = trajectory.sample(t_s);
                let period = step
                    .period(&mut drive, &feedback, &desired, 1.0, None)
                    .expect("law");
                let out = &period.out;
                criteria.add(&desired.pose, &out.pose, &out.torque_nm);
                m_cycles.push(out.law.theta_hat.x);
                i_cycles.push(out.law.theta_hat.y);
                if k.is_multiple_of(10) {
                    let record = period.record(k, t_s, (0, 0));
                    if csv.len() > (1 << 20) - 512 {
                        csv.clear();
                    }
                    record.write_csv(&mut csv, false).expect("in memory");
                }
                k += 1;
            })
        });
        black_box((criteria.summary(), m_cycles.finish(), i_cycles.finish()));
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
