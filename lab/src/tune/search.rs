//! The search loop: CMA-ES in the unit cube of a [`SearchSpace`], each generation's
//! candidates evaluated on `jobs` threads through an [`Evaluate`] (simulations in `tune`,
//! a plain function in the tests), every evaluation handed to a sink (the log) as it
//! finishes. A replay (the log of an earlier run with the same settings) is looked up by
//! candidate index instead of evaluated: with the same seed CMA-ES proposes the same
//! candidates in the same order, so a resumed search continues exactly where it stopped.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde::{Deserialize, Serialize};

use super::cmaes::CmaEs;
use super::objective::{Criteria, Infeasible};
use super::space::SearchSpace;

/// What evaluating one candidate gave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// Lower is better; an infeasible candidate's penalised value.
    pub objective: f64,
    pub infeasible: Option<Infeasible>,
    /// Per scenario (nominal, payload), mean over the seeds; `None` when not simulated.
    pub criteria: Option<Criteria>,
    /// The linear screen's least damping at each listed rate.
    pub least_damping: Vec<f64>,
    /// Simulated seconds this evaluation cost (0 when the screen refused it).
    pub simulated_s: f64,
}

impl Evaluation {
    pub fn feasible(&self) -> bool {
        self.infeasible.is_none()
    }
}

/// Evaluates a candidate's values (gain units, in the space's dimension order).
pub trait Evaluate: Sync {
    fn evaluate(&self, values: &[f64]) -> Evaluation;
}

impl<F: Fn(&[f64]) -> Evaluation + Sync> Evaluate for F {
    fn evaluate(&self, values: &[f64]) -> Evaluation {
        self(values)
    }
}

/// One line of `tune-log.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogEntry {
    /// Candidate number, from 0, in the order CMA-ES proposed them.
    pub index: usize,
    pub generation: usize,
    /// The searched keys and their values (gain units).
    pub params: BTreeMap<String, f64>,
    /// The same values in dimension order (what the replay compares).
    pub values: Vec<f64>,
    /// Where CMA-ES sampled it in the unit cube (may lie outside: then `values` are the
    /// clamped point and the objective carries the distance penalty).
    pub unit: Vec<f64>,
    pub evaluation: Evaluation,
    /// The value CMA-ES was told (objective + distance outside the cube).
    pub told: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchSettings {
    /// Candidates to evaluate in all (the last generation may be cut short).
    pub evaluations: usize,
    pub jobs: usize,
    pub seed: u64,
    /// Initial step in the unit cube.
    pub sigma: f64,
}

#[derive(Debug, Clone)]
pub struct SearchOutcome {
    /// Every evaluation, by index.
    pub entries: Vec<LogEntry>,
    /// Index of the best feasible one.
    pub best: Option<usize>,
    pub replayed: usize,
    pub evaluated: usize,
}

/// Map `items` through `f` on up to `jobs` threads, results in item order.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    f: impl Fn(usize, &T) -> R + Sync,
) -> Vec<R> {
    let next = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<R>>> = Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, items.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let r = f(i, item);
                    if let Ok(mut s) = slots.lock() {
                        s[i] = Some(r);
                    }
                }
            });
        }
    });
    slots
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
        .into_iter()
        .flatten()
        .collect()
}

fn same_values(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(y.abs()).max(1e-300))
}

/// Run the search from `start` (gain units). `sink` gets each new evaluation as it
/// finishes (from the worker threads); `progress` is told the number done so far.
pub fn search<E: Evaluate>(
    space: &SearchSpace,
    start: &[f64],
    evaluator: &E,
    settings: &SearchSettings,
    replay: &[LogEntry],
    sink: &(dyn Fn(&LogEntry) -> Result<(), String> + Sync),
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SearchOutcome, String> {
    let start_unit: Vec<f64> = space
        .to_unit(start)
        .iter()
        .map(|u| {
            if u.is_finite() {
                u.clamp(0.0, 1.0)
            } else {
                0.5
            }
        })
        .collect();
    let mut es = CmaEs::new(&start_unit, settings.sigma, settings.seed)?;
    let logged: BTreeMap<usize, &LogEntry> = replay.iter().map(|e| (e.index, e)).collect();
    let mut entries: Vec<LogEntry> = Vec::with_capacity(settings.evaluations);
    let (mut replayed, mut evaluated) = (0, 0);
    let sink_error: Mutex<Option<String>> = Mutex::new(None);
    let done = AtomicUsize::new(0);
    let mut generation = 0;
    while entries.len() < settings.evaluations {
        let units = es.ask();
        let take = units.len().min(settings.evaluations - entries.len());
        let first = entries.len();
        // Candidates of this generation: logged ones are looked up (and must be the
        // same point: otherwise the log belongs to another search).
        let mut found: Vec<Option<LogEntry>> = Vec::with_capacity(take);
        for (k, unit) in units.iter().take(take).enumerate() {
            let values = space.from_unit(unit);
            match logged.get(&(first + k)) {
                Some(e) if same_values(&e.values, &values) => found.push(Some((*e).clone())),
                Some(e) => {
                    return Err(format!(
                        "the log's evaluation {} is at {:?}, but this search proposes {:?} there: the log was written with other settings (configuration, --law, --seed, --seeds, --duration, bounds); resume with the same ones or choose another --out",
                        e.index, e.values, values
                    ));
                }
                None => found.push(None),
            }
        }
        replayed += found.iter().filter(|f| f.is_some()).count();
        done.fetch_add(
            found.iter().filter(|f| f.is_some()).count(),
            Ordering::Relaxed,
        );
        progress(done.load(Ordering::Relaxed));
        let todo: Vec<usize> = (0..take).filter(|k| found[*k].is_none()).collect();
        let fresh = parallel_map(&todo, settings.jobs, |_, &k| {
            let unit = &units[k];
            let values = space.from_unit(unit);
            let evaluation = evaluator.evaluate(&values);
            let told = evaluation.objective + SearchSpace::outside(unit);
            let entry = LogEntry {
                index: first + k,
                generation,
                params: space
                    .dims
                    .iter()
                    .zip(&values)
                    .map(|(d, v)| (d.param.key(), *v))
                    .collect(),
                values,
                unit: unit.clone(),
                evaluation,
                told,
            };
            if let Err(e) = sink(&entry)
                && let Ok(mut slot) = sink_error.lock()
            {
                slot.get_or_insert(e);
            }
            progress(done.fetch_add(1, Ordering::Relaxed) + 1);
            entry
        });
        if let Some(e) = sink_error.lock().ok().and_then(|mut s| s.take()) {
            return Err(e);
        }
        evaluated += fresh.len();
        for (k, e) in todo.iter().zip(fresh) {
            found[*k] = Some(e);
        }
        let generation_entries: Vec<LogEntry> = found.into_iter().flatten().collect();
        if generation_entries.len() == units.len() {
            let told: Vec<f64> = generation_entries.iter().map(|e| e.told).collect();
            es.tell(&told)?;
        }
        entries.extend(generation_entries);
        generation += 1;
    }
    let best = best_index(&entries);
    Ok(SearchOutcome {
        entries,
        best,
        replayed,
        evaluated,
    })
}

/// The feasible evaluation with the lowest objective (the first one on a tie).
pub fn best_index(entries: &[LogEntry]) -> Option<usize> {
    entries
        .iter()
        .filter(|e| e.evaluation.feasible())
        .min_by(|a, b| {
            a.evaluation
                .objective
                .total_cmp(&b.evaluation.objective)
                .then(a.index.cmp(&b.index))
        })
        .map(|e| e.index)
}

/// Best feasible objective so far after each evaluation (NaN before the first feasible).
pub fn convergence(entries: &[LogEntry]) -> Vec<f64> {
    let mut best = f64::NAN;
    entries
        .iter()
        .map(|e| {
            if e.evaluation.feasible() && (best.is_nan() || e.evaluation.objective < best) {
                best = e.evaluation.objective;
            }
            best
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tune::objective::ScenarioCriteria;
    use dualv_config::Config;
    use dualv_controller::LawKind;

    fn space() -> SearchSpace {
        SearchSpace::for_law(LawKind::Rise, &Config::embedded_default().gains["soft"]).expect("ok")
    }

    /// A known function of the gains: minimum at ks = 5, α1 = 40, α2 = 2, β = 4 (in log
    /// space, a quadratic bowl), "infeasible" when ks > 100.
    fn bowl(values: &[f64]) -> Evaluation {
        let target = [5.0, 40.0, 2.0, 4.0];
        let value: f64 = values
            .iter()
            .zip(target)
            .map(|(v, t)| (v / t).ln().powi(2))
            .sum();
        let infeasible = (values[0] > 100.0).then(|| Infeasible::Fault {
            message: "ks too large".into(),
        });
        let c = ScenarioCriteria {
            rms_exy_mm: value,
            rms_etheta_deg: value,
            energy_nm: 1.0,
            peak_abs_torque_nm: 1.0,
            torque_step_p99_nm: 0.0,
            torque_step_rms_nm: 0.0,
        };
        Evaluation {
            objective: infeasible.as_ref().map_or(value, Infeasible::value),
            infeasible,
            criteria: Some([c, c]),
            least_damping: vec![0.5],
            simulated_s: 1.0,
        }
    }

    fn settings(evaluations: usize) -> SearchSettings {
        SearchSettings {
            evaluations,
            jobs: 2,
            seed: 3,
            sigma: 0.2,
        }
    }

    fn soft_start() -> Vec<f64> {
        space().values_of(&Config::embedded_default().gains["soft"])
    }

    #[test]
    fn the_search_finds_the_minimum_of_a_known_function() {
        let out = search(
            &space(),
            &soft_start(),
            &bowl,
            &settings(800),
            &[],
            &|_| Ok(()),
            &|_| {},
        )
        .expect("runs");
        assert_eq!(out.entries.len(), 800);
        assert_eq!(out.evaluated, 800);
        let best = &out.entries[out.best.expect("a feasible one")];
        assert!(best.evaluation.objective < 1e-6, "{best:?}");
        assert!((best.params["ks"] / 5.0 - 1.0).abs() < 1e-2, "{best:?}");
        let c = convergence(&out.entries);
        assert!(
            c.windows(2)
                .all(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater)),
            "never rises"
        );
    }

    #[test]
    fn a_resumed_search_replays_the_log_without_evaluating_and_continues() {
        let count = AtomicUsize::new(0);
        let counting = |v: &[f64]| {
            count.fetch_add(1, Ordering::Relaxed);
            bowl(v)
        };
        let log: Mutex<Vec<LogEntry>> = Mutex::new(Vec::new());
        let sink = |e: &LogEntry| {
            log.lock().expect("lock").push(e.clone());
            Ok(())
        };
        // A search stopped after 20 evaluations (mid-generation: λ = 8 here)...
        let first = search(
            &space(),
            &soft_start(),
            &counting,
            &settings(20),
            &[],
            &sink,
            &|_| {},
        )
        .expect("runs");
        assert_eq!(count.load(Ordering::Relaxed), 20);
        // ...resumed to 40 from its log, in JSON as on disk and out of order.
        let mut lines: Vec<LogEntry> = log
            .lock()
            .expect("lock")
            .iter()
            .map(|e| serde_json::from_str(&serde_json::to_string(e).expect("json")).expect("back"))
            .collect();
        lines.reverse();
        let resumed = search(
            &space(),
            &soft_start(),
            &counting,
            &settings(40),
            &lines,
            &sink,
            &|_| {},
        )
        .expect("runs");
        assert_eq!(resumed.replayed, 20);
        assert_eq!(resumed.evaluated, 20);
        assert_eq!(
            count.load(Ordering::Relaxed),
            40,
            "only the 20 new ones are evaluated"
        );
        assert_eq!(&resumed.entries[..20], &first.entries[..]);
        // The same as a search run to 40 in one go.
        let whole = search(
            &space(),
            &soft_start(),
            &bowl,
            &settings(40),
            &[],
            &|_| Ok(()),
            &|_| {},
        )
        .expect("runs");
        assert_eq!(resumed.entries, whole.entries);
        // A log of another search (other seed) is refused, naming the cause.
        let other = SearchSettings {
            seed: 4,
            ..settings(40)
        };
        let e = search(
            &space(),
            &soft_start(),
            &bowl,
            &other,
            &lines,
            &|_| Ok(()),
            &|_| {},
        )
        .expect_err("refused");
        assert!(e.contains("other settings"), "{e}");
    }

    #[test]
    fn infeasible_candidates_are_never_best_and_a_sink_error_stops_the_search() {
        let always = |_: &[f64]| Evaluation {
            objective: 5000.0,
            infeasible: Some(Infeasible::Fault {
                message: "no".into(),
            }),
            criteria: None,
            least_damping: vec![],
            simulated_s: 0.0,
        };
        let out = search(
            &space(),
            &soft_start(),
            &always,
            &settings(10),
            &[],
            &|_| Ok(()),
            &|_| {},
        )
        .expect("runs");
        assert_eq!(out.best, None);
        assert!(convergence(&out.entries).iter().all(|v| v.is_nan()));
        let e = search(
            &space(),
            &soft_start(),
            &bowl,
            &settings(10),
            &[],
            &|_| Err("disk full".into()),
            &|_| {},
        )
        .expect_err("stops");
        assert_eq!(e, "disk full");
    }

    #[test]
    fn parallel_map_keeps_the_order() {
        let items: Vec<usize> = (0..50).collect();
        let out = parallel_map(&items, 3, |i, v| i * 100 + v);
        assert_eq!(out, (0..50).map(|v| v * 101).collect::<Vec<_>>());
        assert!(parallel_map(&Vec::<u8>::new(), 4, |_, v| *v).is_empty());
    }
}
