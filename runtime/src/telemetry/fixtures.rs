//! Test fixtures of the telemetry modules: a record with every field set and a run
//! context (`run`, simulated), so that each test states only what it varies.

use super::channels::RunContext;
use crate::control::TelemetryRecord;
use crate::control::sequencer::RunState;

/// A `run` context on the simulated plant with these gain sets, `t_s = 0` at
/// `start_unix_ns`.
pub fn ctx(gain_sets: &[&str], start_unix_ns: u64) -> RunContext {
    RunContext {
        source: "run",
        simulated: true,
        gain_sets: gain_sets.iter().map(|g| (*g).to_owned()).collect(),
        start_unix_ns,
    }
}

/// Record `i` of a running experiment: cycle 10·i, 1 ms apart, every field set (the
/// law's parts, the estimates, law 3, gain set 1, 2 overruns), a few moving with `i`.
pub fn record(i: u64) -> TelemetryRecord {
    let x = i as f64;
    TelemetryRecord {
        cycle: i * 10,
        t_s: x * 1e-3,
        pose: [0.01 + x * 1e-6, -0.02, 0.003],
        pose_desired: [0.011, -0.018, 0.0],
        q_rad: [0.1, 0.2, 0.3, 0.4 + x * 1e-7],
        tau_nm: [1.5, -2.5, x * 1e-3, 3.0],
        tau_rise_nm: [1.0, -2.0, 0.0, 2.0],
        tau_ff_nm: [0.5, -0.5, 0.0, 1.0],
        theta_hat: [1.8, 0.0195],
        state: RunState::Running as u8,
        law: 3,
        gain_set: 1,
        overruns: 2,
        wake_latency_us: 12.5,
        compute_us: 3.25,
        ..TelemetryRecord::default()
    }
}
