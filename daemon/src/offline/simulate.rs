//! `dualvd simulate`: one law, one scenario, one gain set on the simulated plant.
//!
//! The loop is the daemon's: `Drive::read` → reference → `ControlStep::run` →
//! `Drive::write`, on the loopback drive, without the real-time scheduler. The plant
//! starts at rest at the trajectory's first pose; the criteria (eqs. 18–20) are
//! accumulated on every control sample.

use std::path::PathBuf;
use std::time::Instant;

use dualv_config::Config;
use dualv_controller::{Criteria, CriteriaSummary, LawKind, ReferenceState};
use dualv_drivers::{Drive, LoopbackDrive, Plant};
use serde::Serialize;

use super::files::{AtomicFile, prepare_output_dir, write_atomic};
use crate::control::{ControlStep, TelemetryRecord};
use crate::rt::LogEnd;
use crate::setup::{self, Scenario};
use crate::telemetry::{McapRecording, RunContext, Taps, mcap_file};

/// What to simulate.
#[derive(Debug, Clone)]
pub struct SimulationOptions {
    pub law: LawKind,
    pub scenario: Scenario,
    pub gains: String,
    pub duration_s: f64,
    /// One telemetry row every N control samples.
    pub telemetry_every: u32,
    /// Where to write `telemetry.csv` and `metrics.json`; `None` keeps results in memory.
    pub out_dir: Option<PathBuf>,
    /// Keep every logged record in memory (for plots).
    pub keep_records: bool,
    /// Also write `telemetry.mcap` (the same rows; `out_dir` only). Off by default:
    /// `compare` runs many simulations.
    pub mcap: bool,
    pub progress: bool,
}

/// `metrics.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    pub law: String,
    pub scenario: String,
    pub gains: String,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub samples: u64,
    pub telemetry_every: u32,
    pub rms_exy_mm: f64,
    pub rms_etheta_deg: f64,
    pub energy_nm: f64,
    /// E is summed over every control sample, i.e. at this rate.
    pub energy_summed_at_hz: f64,
    pub mean_abs_torque_nm: f64,
    pub peak_abs_torque_nm: f64,
    pub m_tp_hat_final: f64,
    pub i_tp_hat_final: f64,
    pub m_tp_true_lumped: f64,
    pub i_tp_true_lumped: f64,
    /// Largest |RISE integral| component at the end (N·m): boundedness.
    pub rise_integral_final_nm: f64,
    /// RMS_exy over the first and the last five trajectory cycles (at most half the run
    /// each), in mm: does the error grow?
    pub rms_exy_first_cycles_mm: f64,
    pub rms_exy_last_cycles_mm: f64,
    pub wall_s: f64,
    pub realtime_factor: f64,
    pub plant: &'static str,
}

#[derive(Debug, Clone)]
pub struct SimulationResult {
    pub metrics: Metrics,
    pub records: Vec<TelemetryRecord>,
    pub summary: CriteriaSummary,
}

/// Run one simulation. Errors are messages for the user; nothing half-written is left.
pub fn run_simulation(cfg: &Config, opts: &SimulationOptions) -> Result<SimulationResult, String> {
    run_simulation_with(cfg, opts, &mut Taps::new(), false)
}

/// [`run_simulation`], handing every logged record to `taps` too (the live stream of
/// `simulate --live`), and, when `paced`, sleeping so that the simulated time keeps to
/// the wall clock (someone is watching). The taps are finished before returning.
pub fn run_simulation_with(
    cfg: &Config,
    opts: &SimulationOptions,
    taps: &mut Taps,
    paced: bool,
) -> Result<SimulationResult, String> {
    let result = simulate_into(cfg, opts, taps, paced);
    let end = if result.is_ok() {
        LogEnd::Complete
    } else {
        LogEnd::Incomplete
    };
    for p in taps.finish(end) {
        tracing::warn!("{p}");
    }
    result
}

fn simulate_into(
    cfg: &Config,
    opts: &SimulationOptions,
    taps: &mut Taps,
    paced: bool,
) -> Result<SimulationResult, String> {
    if !(opts.duration_s > 0.0 && opts.duration_s.is_finite()) {
        return Err(format!(
            "--duration must be a positive number of seconds, got {}",
            opts.duration_s
        ));
    }
    if opts.telemetry_every == 0 {
        return Err("--telemetry-every must be at least 1".into());
    }
    // As `run` does (run_cmd::prepare): a law and gain set whose linearised joint loop
    // is unstable at this rate are refused, also when chosen on the command line; before
    // any file is created. `compare` goes through here too.
    cfg.check_gain_stability(&opts.gains, opts.law)
        .map_err(|e| e.to_string())?;
    if let Some(dir) = &opts.out_dir {
        prepare_output_dir(dir)?;
    }
    let rate_hz = cfg.control.rate_hz;
    let period_s = 1.0 / rate_hz;
    let kin = setup::kinematics(cfg)?;
    let trajectory = cfg.trajectory().map_err(|e| e.to_string())?;
    let params = setup::plant_params(cfg, opts.scenario);
    let (m_true, i_true) = params.lumped_plate(cfg.geometry.plate_joint_spacing_m);
    let plant = Plant::new(kin, params, rate_hz, trajectory.start()).map_err(|e| e.to_string())?;
    let mut drive = LoopbackDrive::new(plant);
    let controller = setup::controller(cfg, opts.law, &opts.gains, rate_hz)?;
    let mut step = ControlStep::new(controller, kin, setup::safety_limits(cfg));
    drive.enable().map_err(|e| e.to_string())?;

    let codes = (
        crate::service::plan::law_code(opts.law),
        setup::gain_set_index(cfg, &opts.gains),
    );
    let total = (opts.duration_s * rate_hz).round() as u64;
    // Windows for "does the error grow": the first and the last five trajectory cycles
    // (one cycle alone fluctuates by ~10 % with the soft gains), at most half the run each.
    let cycle_samples = ((5.0 * trajectory.cycle_duration_s() * rate_hz).round() as u64)
        .min(total / 2)
        .max(1);
    let mut telemetry = match &opts.out_dir {
        Some(dir) => {
            let mut f = AtomicFile::create(&dir.join("telemetry.csv")).map_err(|e| {
                format!("cannot write {}: {e}", dir.join("telemetry.csv").display())
            })?;
            TelemetryRecord::write_header(f.writer(), false).map_err(|e| e.to_string())?;
            Some(f)
        }
        None => None,
    };
    // The files' taps (telemetry.mcap), finished with the CSV; `taps` (the live stream)
    // belong to the caller.
    let mut recording = Taps::new();
    if let (Some(dir), true) = (&opts.out_dir, opts.mcap) {
        let ctx = RunContext {
            source: "simulate",
            simulated: true,
            gain_sets: cfg.gains.keys().cloned().collect(),
            // Offline: the message times are the simulated time from 0.
            start_unix_ns: 0,
        };
        let mut metadata = mcap_file::run_metadata(
            cfg,
            opts.law.name(),
            &opts.gains,
            opts.telemetry_every,
            "everything: an offline simulation (loopback drive on the rigid-body plant, simulated time)",
        );
        metadata.insert("scenario".into(), opts.scenario.name().to_owned());
        metadata.insert("duration_s".into(), opts.duration_s.to_string());
        let m = McapRecording::create(&dir.join("telemetry.mcap"), ctx, metadata)?.remove_on_drop();
        recording.push(Box::new(m));
    }
    let progress = opts.progress.then(|| {
        crate::progress::bar(
            total,
            &format!(
                "{} / {} / {}",
                opts.law.name(),
                opts.scenario.name(),
                opts.gains
            ),
        )
    });
    let mut records = Vec::new();
    let mut criteria = Criteria::default();
    let mut first_cycle = Criteria::default();
    let mut last_cycle = Criteria::default();
    let started = Instant::now();
    for k in 0..total {
        let t_s = k as f64 * period_s;
        let feedback = drive
            .read()
            .map_err(|e| format!("drive: {e} at t = {t_s:.4} s"))?;
        let desired = trajectory.sample(t_s);
        let reference = ReferenceState::new(&kin, &desired)
            .map_err(|e| format!("reference at t = {t_s:.4} s: {e}"))?;
        let out = step.run(&feedback, &reference).map_err(|fault| {
            format!("{} law faulted at t = {t_s:.4} s: {fault}", opts.law.name())
        })?;
        drive
            .write(&out.torque_nm.into())
            .map_err(|e| format!("drive: {e} at t = {t_s:.4} s"))?;
        criteria.add(&desired.pose, &out.pose, &out.torque_nm);
        if k < cycle_samples {
            first_cycle.add(&desired.pose, &out.pose, &out.torque_nm);
        }
        if total >= cycle_samples && k >= total - cycle_samples {
            last_cycle.add(&desired.pose, &out.pose, &out.torque_nm);
        }
        if k % u64::from(opts.telemetry_every) == 0 {
            let record = make_record(k, t_s, &out, &reference, codes);
            if !taps.is_empty() {
                if paced {
                    let ahead = t_s - started.elapsed().as_secs_f64();
                    if ahead > 0.0 {
                        std::thread::sleep(std::time::Duration::from_secs_f64(ahead));
                    }
                }
                taps.record(&record, 0);
            }
            if let Some(f) = telemetry.as_mut() {
                record
                    .write_csv(f.writer(), false)
                    .map_err(|e| e.to_string())?;
            }
            recording.record(&record, 0);
            if opts.keep_records {
                records.push(record);
            }
        }
        if let Some(bar) = &progress
            && k % 10_000 == 0
        {
            bar.set_position(k);
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    if let Some(bar) = progress {
        bar.finish_and_clear();
    }
    let summary = criteria.summary();
    let theta = step.controller.theta_hat();
    let metrics = Metrics {
        law: opts.law.name().into(),
        scenario: opts.scenario.name().into(),
        gains: opts.gains.clone(),
        duration_s: total as f64 * period_s,
        rate_hz,
        samples: summary.samples,
        telemetry_every: opts.telemetry_every,
        rms_exy_mm: summary.rms_exy_m * 1e3,
        rms_etheta_deg: summary.rms_etheta_rad.to_degrees(),
        energy_nm: summary.energy_nm,
        energy_summed_at_hz: rate_hz,
        mean_abs_torque_nm: summary.mean_abs_torque_nm,
        peak_abs_torque_nm: summary.peak_abs_torque_nm,
        m_tp_hat_final: theta.x,
        i_tp_hat_final: theta.y,
        m_tp_true_lumped: m_true,
        i_tp_true_lumped: i_true,
        rise_integral_final_nm: step.controller.rise_integral().amax(),
        rms_exy_first_cycles_mm: first_cycle.summary().rms_exy_m * 1e3,
        rms_exy_last_cycles_mm: last_cycle.summary().rms_exy_m * 1e3,
        wall_s,
        realtime_factor: total as f64 * period_s / wall_s.max(1e-9),
        plant: "simulated rigid-body Dual-V (loopback drive), not hardware",
    };
    if let (Some(dir), Some(f)) = (&opts.out_dir, telemetry) {
        f.commit()
            .map_err(|e| format!("cannot finish {}: {e}", dir.join("telemetry.csv").display()))?;
        let problems = recording.finish(LogEnd::Complete);
        if !problems.is_empty() {
            return Err(problems.join("; "));
        }
        let json = serde_json::to_vec_pretty(&metrics).map_err(|e| e.to_string())?;
        write_atomic(&dir.join("metrics.json"), &json)
            .map_err(|e| format!("cannot write {}: {e}", dir.join("metrics.json").display()))?;
    }
    Ok(SimulationResult {
        metrics,
        records,
        summary,
    })
}

fn make_record(
    cycle: u64,
    t_s: f64,
    out: &crate::control::CycleOutput,
    reference: &ReferenceState,
    (law, gain_set): (u8, u8),
) -> TelemetryRecord {
    let desired = reference.cartesian.pose;
    TelemetryRecord {
        law,
        gain_set,
        cycle,
        t_s,
        pose: out.pose.into(),
        pose_desired: desired.into(),
        q_rad: out.q_rad.into(),
        q_desired_rad: reference.q.into(),
        tau_nm: out.torque_nm.into(),
        tau_rise_nm: out.law.rise_torque_nm.into(),
        tau_ff_nm: out.law.feedforward_nm.into(),
        theta_hat: out.law.theta_hat.into(),
        ..TelemetryRecord::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unstable_law_and_gain_set_are_refused_before_any_file() {
        // The `paper` gains are unstable at 1 kHz (config crate test); `run` refuses them.
        let text = dualv_config::EMBEDDED_TOML.replacen("rate_hz = 10000.0", "rate_hz = 1000.0", 1);
        let cfg = Config::parse(&text, "slow.toml").expect("parses");
        let out = std::env::temp_dir().join(format!("dualv-sim-unstable-{}", std::process::id()));
        let opts = SimulationOptions {
            law: LawKind::RiseAdaptive,
            scenario: Scenario::Nominal,
            gains: "paper".into(),
            duration_s: 0.1,
            telemetry_every: 10,
            out_dir: Some(out.clone()),
            keep_records: false,
            progress: false,
            mcap: false,
        };
        let e = run_simulation(&cfg, &opts).expect_err("refused");
        assert!(
            e.contains(
                "gain set `paper` is unstable under law rise-adaptive at control.rate_hz = 1000 Hz"
            ),
            "{e}"
        );
        assert!(!out.exists(), "nothing is created for a refused run");
        // The same rate with the stable `soft` set runs.
        let soft = SimulationOptions {
            gains: "soft".into(),
            out_dir: None,
            ..opts
        };
        run_simulation(&cfg, &soft).expect("soft is stable at 1 kHz");
    }
}
