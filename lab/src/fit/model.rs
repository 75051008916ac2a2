//! One evaluation of a candidate plant: the configuration with the candidate's values,
//! every cell the targets name simulated over the seeds (with the gains that produced
//! the measurement, read in the fit's convention), each target's prediction (the mean
//! over the seeds, with its spread) and residual, and the objective Σ r² over the fitted
//! targets. Pure apart from the simulations: no files, no threads.

use std::collections::BTreeMap;

use dualv_config::Config;
use serde::Serialize;

use super::space::{Convention, ParamSpec, set_key};
use super::targets::{CellKey, Role, Targets};
use crate::simulate::{Metrics, SeedVariant, SimulationOptions, run_simulation_variant};
use crate::stats;

/// The objective of a candidate whose run faulted (any fitted residual is far below).
pub const FAULT_OBJECTIVE: f64 = 1.0e4;

/// Prefix of the gain sets a fit inserts (the measured set in the fit's convention).
pub const FIT_GAINS_PREFIX: &str = "fit-convention-";

/// What is fitted, to what, and how it is simulated.
#[derive(Debug, Clone)]
pub struct Problem<'a> {
    /// The configuration with the fixed keys applied.
    pub base: &'a Config,
    /// The configuration as read (for `masses.scale`).
    pub original: &'a Config,
    pub targets: &'a Targets,
    pub space: &'a [ParamSpec],
    pub convention: Convention,
    pub seeds: u32,
    pub duration_s: f64,
}

/// One target's prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Prediction {
    /// Mean over the seeds.
    pub mean: f64,
    /// Sample standard deviation over the seeds (0 with one seed).
    pub sd: f64,
    /// In tolerance units: 0 met exactly, ±1 at the tolerance's edge.
    pub residual: f64,
}

/// What evaluating one candidate gave.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    pub objective: f64,
    /// Per target, in the targets' order; `None` where its role was not simulated.
    pub predictions: Vec<Option<Prediction>>,
    /// The first fault (cell and message), if a run faulted.
    pub fault: Option<String>,
    pub simulated_s: f64,
}

impl Problem<'_> {
    /// The configuration at `values` (in the space's order), range-checked.
    pub fn config_at(&self, values: &[f64]) -> Result<Config, String> {
        let mut cfg = self.base.clone();
        for (spec, v) in self.space.iter().zip(values) {
            set_key(&mut cfg, self.original, &spec.key, *v)?;
        }
        let errors = cfg.range_errors();
        if let Some(e) = errors.first() {
            return Err(format!(
                "the candidate plant is not a valid configuration: {e}"
            ));
        }
        Ok(cfg)
    }

    /// The cells the targets of `roles` need, in a fixed order.
    fn cells(&self, roles: &[Role]) -> Vec<CellKey<'_>> {
        let mut cells: Vec<CellKey<'_>> = self
            .targets
            .targets
            .iter()
            .filter(|t| roles.contains(&t.role))
            .map(|t| t.cell())
            .collect();
        cells.sort();
        cells.dedup();
        cells
    }

    /// Every seed of one cell on `cfg`.
    fn simulate_cell(&self, cfg: &Config, cell: CellKey<'_>) -> Result<Vec<Metrics>, String> {
        let measured = cfg.gains.get(cell.gains).ok_or_else(|| {
            format!(
                "the targets name gain set \"{}\", which the configuration does not have",
                cell.gains
            )
        })?;
        let name = format!("{FIT_GAINS_PREFIX}{}", cell.gains);
        let mut c = cfg.clone();
        c.gains.insert(
            name.clone(),
            self.convention.apply(measured, cfg.limits.torque_nm),
        );
        let opts = SimulationOptions {
            law: cell.law,
            scenario: cell.scenario,
            gains: name.clone(),
            duration_s: self.duration_s,
            telemetry_every: u32::MAX,
            out_dir: None,
            keep_records: false,
            mcap: false,
            progress: false,
        };
        (0..self.seeds)
            .map(|i| {
                run_simulation_variant(&c, &opts, &SeedVariant::of(&c, i))
                    .map(|r| r.metrics)
                    .map_err(|e| {
                        format!(
                            "{} {} seed {i}: {}",
                            cell.law.name(),
                            cell.scenario.name(),
                            e.replace(&format!("gain set `{name}`"), "the measured gain set")
                        )
                    })
            })
            .collect()
    }

    /// Evaluate `values`, simulating the cells of the targets with `roles`.
    pub fn evaluate(&self, values: &[f64], roles: &[Role]) -> Evaluation {
        let n = self.targets.targets.len();
        let failed = |why: String, simulated_s: f64| Evaluation {
            objective: FAULT_OBJECTIVE,
            predictions: vec![None; n],
            fault: Some(why),
            simulated_s,
        };
        let cfg = match self.config_at(values) {
            Ok(c) => c,
            Err(e) => return failed(e, 0.0),
        };
        let mut runs: BTreeMap<CellKey<'_>, Vec<Metrics>> = BTreeMap::new();
        let mut simulated_s = 0.0;
        for cell in self.cells(roles) {
            match self.simulate_cell(&cfg, cell) {
                Ok(m) => {
                    simulated_s += self.duration_s * m.len() as f64;
                    runs.insert(cell, m);
                }
                Err(e) => return failed(e, simulated_s),
            }
        }
        let predictions: Vec<Option<Prediction>> = self
            .targets
            .targets
            .iter()
            .map(|t| {
                let metrics = runs.get(&t.cell())?;
                let values: Vec<f64> = metrics
                    .iter()
                    .map(|m| t.metric.of(m, t.summed_at_hz))
                    .collect();
                let s = stats::spread(&values)?;
                Some(Prediction {
                    mean: s.mean,
                    sd: if s.sd.is_finite() { s.sd } else { 0.0 },
                    residual: t.goal.residual(s.mean),
                })
            })
            .collect();
        let objective = self
            .targets
            .targets
            .iter()
            .zip(&predictions)
            .filter(|(t, _)| t.role == Role::Fit)
            .map(|(_, p)| p.map_or(FAULT_OBJECTIVE, |p| p.residual * p.residual))
            .sum();
        Evaluation {
            objective,
            predictions,
            fault: None,
            simulated_s,
        }
    }

    /// The fitted targets' residuals of an evaluation, in the targets' order.
    pub fn fit_residuals(&self, e: &Evaluation) -> Vec<f64> {
        self.targets
            .targets
            .iter()
            .zip(&e.predictions)
            .filter(|(t, _)| t.role == Role::Fit)
            .map(|(_, p)| p.map_or(f64::NAN, |p| p.residual))
            .collect()
    }
}
