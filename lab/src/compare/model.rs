//! The comparison's vocabulary: the paper's numbers, the matrix's keys and groups of seeds,
//! the JSON records, and the lookups every table, check and figure makes in the matrix.

use std::collections::BTreeMap;
use std::path::PathBuf;

use dualv_config::Config;
use dualv_controller::LawKind;
use serde::Serialize;

use super::super::simulate::{Metrics, SeedSummary, SimulationResult, summarize};
use dualv_runtime::setup::Scenario;

/// The paper's measured numbers on the real robot (Tables I and II).
#[derive(Debug)]
pub struct PaperRow {
    pub scenario: Scenario,
    pub rise_exy_mm: f64,
    pub adaptive_exy_mm: f64,
    pub rise_etheta_deg: f64,
    pub adaptive_etheta_deg: f64,
}

pub const PAPER: [PaperRow; 2] = [
    PaperRow {
        scenario: Scenario::Nominal,
        rise_exy_mm: 0.2515,
        adaptive_exy_mm: 0.1652,
        rise_etheta_deg: 0.0708,
        adaptive_etheta_deg: 0.0287,
    },
    PaperRow {
        scenario: Scenario::Payload,
        rise_exy_mm: 0.4145,
        adaptive_exy_mm: 0.1965,
        rise_etheta_deg: 0.1247,
        adaptive_etheta_deg: 0.0592,
    },
];

/// Improvement of `new` over `base` in % (positive = smaller).
pub fn improvement_pct(base: f64, new: f64) -> f64 {
    100.0 * (base - new) / base
}

/// `comparison.json`.
#[derive(Debug, Serialize)]
pub struct Comparison {
    pub simulated: &'static str,
    pub duration_s: f64,
    pub rate_hz: f64,
    pub seeds: u32,
    /// One entry per (gain set, scenario, law): the summary over the seeds and every
    /// seed's metrics.
    pub runs: Vec<RunGroup>,
    pub checks: Vec<Check>,
    /// Empty when skipped (`--no-noise-sweep`).
    pub noise_sweep: Vec<SweepPoint>,
}

/// Every seed of one (gain set, scenario, law).
#[derive(Debug, Clone, Serialize)]
pub struct RunGroup {
    pub gains: String,
    pub scenario: Scenario,
    pub law: String,
    pub summary: SeedSummary,
    pub per_seed: Vec<Metrics>,
}

/// One law at one noise amplitude of the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SweepPoint {
    pub gains: String,
    pub scenario: Scenario,
    pub law: String,
    pub encoder_noise_model: &'static str,
    pub encoder_noise_counts: f64,
    pub summary: SeedSummary,
    pub rms_exy_mm_per_seed: Vec<f64>,
    pub rms_etheta_deg_per_seed: Vec<f64>,
}

/// The amplitudes (counts) of the noise sweep; the configured one is added if absent.
pub const NOISE_SWEEP_COUNTS: [f64; 5] = [0.0, 0.5, 1.0, 1.41, 2.0];

/// The laws of the noise sweep: those of Tables I–II.
pub(super) const SWEEP_LAWS: [LawKind; 3] = [
    LawKind::Rise,
    LawKind::RiseAdaptive,
    LawKind::RiseAdaptiveTorque,
];

/// One expectation of the spec, measured.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    pub what: String,
    pub measured: String,
    pub pass: bool,
}

#[derive(Debug, Clone)]
pub struct CompareOptions {
    pub duration_s: f64,
    pub out_dir: PathBuf,
    pub jobs: usize,
    pub telemetry_every: u32,
    pub keep_telemetry: bool,
    /// Runs per (gain set, scenario, law), differing in the noise seed and start offset.
    pub seeds: u32,
    /// Also sweep the encoder-noise amplitude in the payload scenario.
    pub noise_sweep: bool,
}

pub(super) type Key = (String, Scenario, LawKind);

/// Every seed of one key, by seed index, with the summary over them.
#[derive(Debug)]
pub struct Group {
    pub runs: Vec<SimulationResult>,
    pub summary: SeedSummary,
}

impl Group {
    pub(super) fn new(runs: Vec<SimulationResult>) -> Self {
        let summary = summarize(runs.iter().map(|r| &r.metrics).collect::<Vec<_>>());
        Self { runs, summary }
    }

    pub(super) fn metrics(&self) -> impl Iterator<Item = &Metrics> + Clone {
        self.runs.iter().map(|r| &r.metrics)
    }
}

pub(super) fn get<'a>(
    ok: &'a BTreeMap<Key, Group>,
    gains: &str,
    s: Scenario,
    l: LawKind,
) -> Option<&'a Group> {
    ok.get(&(gains.to_owned(), s, l))
}

/// The mean over the seeds of one key's criterion.
pub(super) fn mean_of(
    ok: &BTreeMap<Key, Group>,
    gains: &str,
    s: Scenario,
    l: LawKind,
    f: impl Fn(&SeedSummary) -> f64,
) -> Option<f64> {
    get(ok, gains, s, l).map(|g| f(&g.summary))
}

/// The seed (index, value) at which `f(base_i, new_i)`, paired by seed, is least.
pub(super) fn worst_paired(
    base: &Group,
    new: &Group,
    f: impl Fn(&Metrics, &Metrics) -> f64,
) -> Option<(u32, f64)> {
    base.metrics()
        .zip(new.metrics())
        .map(|(b, n)| (n.seed.index, f(b, n)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

/// The sweep's points: the matrix's group at the configured amplitude, the sweep's at
/// the others, for each law of [`SWEEP_LAWS`].
pub(super) fn sweep_points(
    cfg: &Config,
    ok: &BTreeMap<Key, Group>,
    sweep: &BTreeMap<(LawKind, usize), Group>,
    levels: &[f64],
) -> Vec<SweepPoint> {
    let gains = &cfg.control.gains;
    let mut points = Vec::new();
    for law in SWEEP_LAWS {
        for (i, &a) in levels.iter().enumerate() {
            let group = if a == cfg.plant.encoder_noise_counts {
                get(ok, gains, Scenario::Payload, law)
            } else {
                sweep.get(&(law, i))
            };
            if let Some(g) = group {
                points.push(SweepPoint {
                    gains: gains.clone(),
                    scenario: Scenario::Payload,
                    law: law.name().to_owned(),
                    encoder_noise_model: cfg.plant.encoder_noise_model.name(),
                    encoder_noise_counts: a,
                    summary: g.summary.clone(),
                    rms_exy_mm_per_seed: g.metrics().map(|m| m.rms_exy_mm).collect(),
                    rms_etheta_deg_per_seed: g.metrics().map(|m| m.rms_etheta_deg).collect(),
                });
            }
        }
    }
    points
}

/// What the run cost (the report states it).
#[derive(Debug, Clone, Copy)]
pub(super) struct Timing {
    pub(super) wall_s: f64,
    /// CPU time of the sweep's runs, summed over the threads.
    pub(super) sweep_cpu_s: f64,
    pub(super) runs: usize,
    pub(super) sweep_runs: usize,
}

pub(super) fn pretty_law(l: LawKind) -> &'static str {
    match l {
        LawKind::Pd => "PD",
        LawKind::ComputedTorque => "Computed torque",
        LawKind::Rise => "RISE",
        LawKind::RiseAdaptive => "RISE + adaptive (11)",
        LawKind::RiseAdaptiveTorque => "RISE + adaptive (RISE-torque)",
    }
}
