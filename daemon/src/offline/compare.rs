//! `dualvd compare`: every law, both scenarios, every gain set, on the simulated plant;
//! the paper's Tables I–II beside the simulation, all laws, the estimates against the
//! plant's truth, and the figures (4–9 and the path in the plane).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use dualv_config::Config;
use dualv_controller::LawKind;
use serde::Serialize;

use super::files::{prepare_output_dir, write_atomic};
use super::plots::{self, PlotSeries, PlotTruth};
use super::simulate::{Metrics, SimulationOptions, SimulationResult, run_simulation};
use crate::setup::Scenario;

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
    pub runs: Vec<Metrics>,
    pub checks: Vec<Check>,
}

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
}

type Key = (String, Scenario, LawKind);

/// Run the whole matrix and write the report. Returns the report path.
pub fn run_compare(cfg: &Config, opts: &CompareOptions) -> Result<PathBuf, String> {
    prepare_output_dir(&opts.out_dir)?;
    let gain_sets: Vec<String> = cfg
        .gain_set_names()
        .into_iter()
        .map(str::to_owned)
        .collect();
    let mut jobs: Vec<Key> = Vec::new();
    for gains in &gain_sets {
        for scenario in Scenario::ALL {
            for law in LawKind::ALL {
                jobs.push((gains.clone(), scenario, law));
            }
        }
    }
    let total = jobs.len();
    eprintln!(
        "dualvd compare: {total} SIMULATED runs of {:.1} s at {} Hz on {} thread(s) (simulated plant, no hardware)",
        opts.duration_s, cfg.control.rate_hz, opts.jobs
    );
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<BTreeMap<Key, Result<SimulationResult, String>>> =
        Mutex::new(BTreeMap::new());
    let bar = crate::progress::bar(total as u64, "compare: runs done");
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some((gains, scenario, law)) = jobs.get(i).cloned() else {
                        break;
                    };
                    let run_dir = opts.keep_telemetry.then(|| {
                        opts.out_dir
                            .join("runs")
                            .join(&gains)
                            .join(scenario.name())
                            .join(law.name())
                    });
                    let sim = SimulationOptions {
                        law,
                        scenario,
                        gains: gains.clone(),
                        duration_s: opts.duration_s,
                        telemetry_every: opts.telemetry_every,
                        out_dir: run_dir,
                        keep_records: true,
                        mcap: false,
                        progress: false,
                    };
                    let result = run_simulation(cfg, &sim);
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    bar.set_position(n as u64);
                    if let Ok(mut map) = results.lock() {
                        map.insert((gains, scenario, law), result);
                    }
                }
            });
        }
    });
    bar.finish_and_clear();
    let results = results
        .into_inner()
        .map_err(|_| "a simulation thread panicked".to_owned())?;
    let mut ok: BTreeMap<Key, SimulationResult> = BTreeMap::new();
    let mut failures = Vec::new();
    for (key, r) in results {
        match r {
            Ok(r) => {
                ok.insert(key, r);
            }
            Err(e) => failures.push(format!(
                "{} / {} / {}: {e}",
                key.0,
                key.1.name(),
                key.2.name()
            )),
        }
    }
    let checks = expectations(&ok);
    let figures = write_figures(&opts.out_dir, &ok, &gain_sets)?;
    let report = report_markdown(cfg, opts, &ok, &gain_sets, &checks, &failures, &figures);
    write_atomic(&opts.out_dir.join("report.md"), report.as_bytes()).map_err(|e| {
        format!(
            "cannot write {}: {e}",
            opts.out_dir.join("report.md").display()
        )
    })?;
    let comparison = Comparison {
        simulated: "every number comes from the simulated rigid-body plant (loopback drive), not from hardware",
        duration_s: opts.duration_s,
        rate_hz: cfg.control.rate_hz,
        runs: ok.values().map(|r| r.metrics.clone()).collect(),
        checks,
    };
    let json = serde_json::to_vec_pretty(&comparison).map_err(|e| e.to_string())?;
    write_atomic(&opts.out_dir.join("comparison.json"), &json).map_err(|e| {
        format!(
            "cannot write {}: {e}",
            opts.out_dir.join("comparison.json").display()
        )
    })?;
    if !failures.is_empty() {
        return Err(format!(
            "{} run(s) failed (report written anyway):\n  {}",
            failures.len(),
            failures.join("\n  ")
        ));
    }
    Ok(opts.out_dir.join("report.md"))
}

fn get<'a>(
    ok: &'a BTreeMap<Key, SimulationResult>,
    gains: &str,
    s: Scenario,
    l: LawKind,
) -> Option<&'a Metrics> {
    ok.get(&(gains.to_owned(), s, l)).map(|r| &r.metrics)
}

/// The spec's expectations (§3, issue): measured and stated pass/fail, never forced.
fn expectations(ok: &BTreeMap<Key, SimulationResult>) -> Vec<Check> {
    let mut checks = Vec::new();
    let gains = "soft";
    for scenario in Scenario::ALL {
        let Some(rise) = get(ok, gains, scenario, LawKind::Rise) else {
            continue;
        };
        for law in [LawKind::RiseAdaptive, LawKind::RiseAdaptiveTorque] {
            let Some(m) = get(ok, gains, scenario, law) else {
                continue;
            };
            let exy = improvement_pct(rise.rms_exy_mm, m.rms_exy_mm);
            let eth = improvement_pct(rise.rms_etheta_deg, m.rms_etheta_deg);
            let energy = -improvement_pct(rise.energy_nm, m.energy_nm);
            checks.push(Check {
                what: format!(
                    "soft, {}: {} beats RISE by >= 15 % on RMS_exy and RMS_eθ",
                    scenario.name(),
                    law.name()
                ),
                measured: format!("{exy:.1} % and {eth:.1} %"),
                pass: exy >= 15.0 && eth >= 15.0,
            });
            checks.push(Check {
                what: format!(
                    "soft, {}: {} energy E at most 2 % above RISE",
                    scenario.name(),
                    law.name()
                ),
                measured: format!("{energy:+.2} %"),
                pass: energy <= 2.0,
            });
        }
    }
    if let (Some(s1), Some(s2)) = (
        get(ok, gains, Scenario::Nominal, LawKind::RiseAdaptiveTorque),
        get(ok, gains, Scenario::Payload, LawKind::RiseAdaptiveTorque),
    ) {
        let err = 100.0 * (s1.m_tp_hat_final - s1.m_tp_true_lumped) / s1.m_tp_true_lumped;
        checks.push(Check {
            what: "soft, rise-adaptive-torque: m̂_tp ends within 15 % of the lumped truth in scenario 1".into(),
            measured: format!("{:.3} kg vs {:.3} kg ({err:+.1} %)", s1.m_tp_hat_final, s1.m_tp_true_lumped),
            pass: err.abs() <= 15.0,
        });
        checks.push(Check {
            what: "soft, rise-adaptive-torque: m̂_tp higher with the payload than without".into(),
            measured: format!("{:.3} kg vs {:.3} kg", s2.m_tp_hat_final, s1.m_tp_hat_final),
            pass: s2.m_tp_hat_final > s1.m_tp_hat_final,
        });
    }
    for ((g, s, l), r) in ok {
        let m = &r.metrics;
        let bounded = m.rise_integral_final_nm.is_finite()
            && m.m_tp_hat_final.is_finite()
            && m.rms_exy_last_cycles_mm <= 1.5 * m.rms_exy_first_cycles_mm.max(1e-6);
        if !bounded {
            checks.push(Check {
                what: format!(
                    "{g}, {}, {}: tracking error does not grow (last 5 cycles vs first 5)",
                    s.name(),
                    l.name()
                ),
                measured: format!(
                    "{:.4} mm vs {:.4} mm",
                    m.rms_exy_last_cycles_mm, m.rms_exy_first_cycles_mm
                ),
                pass: false,
            });
        }
    }
    checks
}

fn pretty_law(l: LawKind) -> &'static str {
    match l {
        LawKind::Pd => "PD",
        LawKind::ComputedTorque => "Computed torque",
        LawKind::Rise => "RISE",
        LawKind::RiseAdaptive => "RISE + adaptive (11)",
        LawKind::RiseAdaptiveTorque => "RISE + adaptive (RISE-torque)",
    }
}

fn write_figures(
    dir: &Path,
    ok: &BTreeMap<Key, SimulationResult>,
    gain_sets: &[String],
) -> Result<Vec<(String, PathBuf)>, String> {
    let mut figures = Vec::new();
    let compared = [
        LawKind::Rise,
        LawKind::RiseAdaptive,
        LawKind::RiseAdaptiveTorque,
    ];
    for gains in gain_sets {
        for scenario in Scenario::ALL {
            let series: Vec<PlotSeries> = compared
                .iter()
                .filter_map(|l| {
                    ok.get(&(gains.clone(), scenario, *l)).map(|r| PlotSeries {
                        label: pretty_law(*l).to_owned(),
                        records: &r.records,
                    })
                })
                .collect();
            if series.is_empty() {
                continue;
            }
            let tag = format!("{gains}-{}", scenario.name());
            let fig = if scenario == Scenario::Nominal {
                (4, 5, 6)
            } else {
                (7, 8, 9)
            };
            let name = format!("cartesian-errors-{tag}.png");
            let title = format!(
                "Fig. {}: Cartesian tracking errors, {} scenario, {gains} gains (simulated)",
                fig.0,
                scenario.name()
            );
            figures.push((
                title.clone(),
                plots::cartesian_errors(dir, &name, &title, &series)?,
            ));
            for (law, label) in [
                (LawKind::Rise, "rise"),
                (LawKind::RiseAdaptiveTorque, "rise-adaptive-torque"),
                (LawKind::RiseAdaptive, "rise-adaptive"),
            ] {
                if let Some(r) = ok.get(&(gains.clone(), scenario, law)) {
                    let name = format!("joint-torques-{label}-{tag}.png");
                    let title = format!(
                        "Fig. {}: joint torques, {}, {} scenario, {gains} gains (simulated)",
                        fig.1,
                        pretty_law(law),
                        scenario.name()
                    );
                    let s = PlotSeries {
                        label: pretty_law(law).to_owned(),
                        records: &r.records,
                    };
                    figures.push((title.clone(), plots::joint_torques(dir, &name, &title, &s)?));
                }
            }
            let adaptive: Vec<PlotSeries> = series
                .iter()
                .filter(|s| s.label.contains("adaptive"))
                .map(|s| PlotSeries {
                    label: s.label.clone(),
                    records: s.records,
                })
                .collect();
            let truth = ok
                .get(&(gains.clone(), scenario, LawKind::RiseAdaptive))
                .map(|r| PlotTruth {
                    m_tp_kg: r.metrics.m_tp_true_lumped,
                    i_tp_kgm2: r.metrics.i_tp_true_lumped,
                });
            let name = format!("parameter-estimates-{tag}.png");
            let title = format!(
                "Fig. {}: estimated plate parameters, {} scenario, {gains} gains (simulated)",
                fig.2,
                scenario.name()
            );
            figures.push((
                title.clone(),
                plots::parameter_estimates(dir, &name, &title, &adaptive, truth)?,
            ));
            let name = format!("path-{tag}.png");
            let title = format!(
                "Desired and measured path, {} scenario, {gains} gains (simulated)",
                scenario.name()
            );
            figures.push((
                title.clone(),
                plots::path_in_plane(dir, &name, &title, &series)?,
            ));
        }
        let groups: Vec<(String, Vec<(String, f64)>)> = Scenario::ALL
            .iter()
            .map(|s| {
                let bars = LawKind::ALL
                    .iter()
                    .filter_map(|l| {
                        get(ok, gains, *s, *l).map(|m| (pretty_law(*l).to_owned(), m.rms_exy_mm))
                    })
                    .collect();
                (s.name().to_owned(), bars)
            })
            .collect();
        let name = format!("rms-exy-all-laws-{gains}.png");
        let title = format!("RMS_exy of every law, {gains} gains (simulated)");
        figures.push((
            title.clone(),
            plots::bar_chart(dir, &name, &title, "RMS_exy (mm)", &groups)?,
        ));
    }
    Ok(figures)
}

fn report_markdown(
    cfg: &Config,
    opts: &CompareOptions,
    ok: &BTreeMap<Key, SimulationResult>,
    gain_sets: &[String],
    checks: &[Check],
    failures: &[String],
    figures: &[(String, PathBuf)],
) -> String {
    let mut r = String::new();
    let _ = writeln!(r, "# dualv comparison report (SIMULATION)\n");
    let _ = writeln!(
        r,
        "Every number below comes from the simulated rigid-body Dual-V plant (loopback drive), not from the robot. \
         Runs of {:.1} s at {} Hz; criteria (18)–(20) on every control sample, so E is summed at {} Hz. \
         Configuration: `{}`.\n",
        opts.duration_s,
        cfg.control.rate_hz,
        cfg.control.rate_hz,
        cfg.origin()
    );
    for gains in gain_sets {
        let _ = writeln!(
            r,
            "## Tables I–II: RISE vs RISE + adaptive, `{gains}` gains\n"
        );
        let _ = writeln!(
            r,
            "| scenario | criterion | paper RISE | paper RISE+adaptive | paper impr. | sim RISE | sim law (11) | impr. | sim RISE-torque variant | impr. |"
        );
        let _ = writeln!(r, "|---|---|---|---|---|---|---|---|---|---|");
        for paper in &PAPER {
            let s = paper.scenario;
            let (Some(rise), Some(a11), Some(at)) = (
                get(ok, gains, s, LawKind::Rise),
                get(ok, gains, s, LawKind::RiseAdaptive),
                get(ok, gains, s, LawKind::RiseAdaptiveTorque),
            ) else {
                continue;
            };
            let rows: [(&str, f64, f64, f64, f64, f64); 3] = [
                (
                    "RMS_exy (mm)",
                    paper.rise_exy_mm,
                    paper.adaptive_exy_mm,
                    rise.rms_exy_mm,
                    a11.rms_exy_mm,
                    at.rms_exy_mm,
                ),
                (
                    "RMS_eθ (deg)",
                    paper.rise_etheta_deg,
                    paper.adaptive_etheta_deg,
                    rise.rms_etheta_deg,
                    a11.rms_etheta_deg,
                    at.rms_etheta_deg,
                ),
                (
                    "E (N·m)",
                    if s == Scenario::Nominal {
                        8.76e4
                    } else {
                        f64::NAN
                    },
                    if s == Scenario::Nominal {
                        8.50e4
                    } else {
                        f64::NAN
                    },
                    rise.energy_nm,
                    a11.energy_nm,
                    at.energy_nm,
                ),
            ];
            for (name, pr, pa, sr, s11, st) in rows {
                let paper_cells = if pr.is_nan() {
                    "| – | – | – ".to_owned()
                } else {
                    format!(
                        "| {} | {} | {:.2} % ",
                        fmt_num(pr),
                        fmt_num(pa),
                        improvement_pct(pr, pa)
                    )
                };
                let _ = writeln!(
                    r,
                    "| {} | {name} {paper_cells}| {} | {} | {:.2} % | {} | {:.2} % |",
                    s.name(),
                    fmt_num(sr),
                    fmt_num(s11),
                    improvement_pct(sr, s11),
                    fmt_num(st),
                    improvement_pct(sr, st)
                );
            }
        }
        let _ = writeln!(r);
    }
    let _ = writeln!(
        r,
        "The paper's E (8.76e4 N·m over 40 s) only fits its ±5 N·m plots if summed at about 1 kHz; the simulation sums at the control rate, so compare E in %, not in absolute value.\n"
    );
    for gains in gain_sets {
        let _ = writeln!(r, "## All laws, `{gains}` gains\n");
        let _ = writeln!(
            r,
            "| scenario | law | RMS_exy (mm) | RMS_eθ (deg) | E (N·m) | mean \\|τ\\| (N·m) | peak \\|τ\\| (N·m) | RMS_exy first / last 5 cycles (mm) | real-time factor |"
        );
        let _ = writeln!(r, "|---|---|---|---|---|---|---|---|---|");
        for s in Scenario::ALL {
            for l in LawKind::ALL {
                if let Some(m) = get(ok, gains, s, l) {
                    let _ = writeln!(
                        r,
                        "| {} | {} | {:.4} | {:.4} | {} | {:.3} | {:.3} | {:.4} / {:.4} | {:.0}× |",
                        s.name(),
                        pretty_law(l),
                        m.rms_exy_mm,
                        m.rms_etheta_deg,
                        fmt_num(m.energy_nm),
                        m.mean_abs_torque_nm,
                        m.peak_abs_torque_nm,
                        m.rms_exy_first_cycles_mm,
                        m.rms_exy_last_cycles_mm,
                        m.realtime_factor
                    );
                }
            }
        }
        let _ = writeln!(r);
    }
    let _ = writeln!(
        r,
        "## Final parameter estimates against the plant's truth\n"
    );
    let _ = writeln!(
        r,
        "The truth is the plate's lumped equivalent (plate + half of each coupler at the plate joints, spec §2).\n"
    );
    let _ = writeln!(
        r,
        "| gains | scenario | law | m̂_tp (kg) | true m_tp (kg) | Î_tp (kg·m²) | true I_tp (kg·m²) |"
    );
    let _ = writeln!(r, "|---|---|---|---|---|---|---|");
    for gains in gain_sets {
        for s in Scenario::ALL {
            for l in [LawKind::RiseAdaptive, LawKind::RiseAdaptiveTorque] {
                if let Some(m) = get(ok, gains, s, l) {
                    let _ = writeln!(
                        r,
                        "| {gains} | {} | {} | {:.4} | {:.4} | {:.5} | {:.5} |",
                        s.name(),
                        pretty_law(l),
                        m.m_tp_hat_final,
                        m.m_tp_true_lumped,
                        m.i_tp_hat_final,
                        m.i_tp_true_lumped
                    );
                }
            }
        }
    }
    let _ = writeln!(r, "\n## The spec's expectations, measured\n");
    let _ = writeln!(r, "| expectation | measured | result |");
    let _ = writeln!(r, "|---|---|---|");
    for c in checks {
        let _ = writeln!(
            r,
            "| {} | {} | {} |",
            c.what,
            c.measured,
            if c.pass { "holds" } else { "**does not hold**" }
        );
    }
    let _ = writeln!(r, "\n## Reading the results\n");
    let _ = writeln!(r, "{}", interpretation(ok));
    if !failures.is_empty() {
        let _ = writeln!(r, "\n## Failed runs\n");
        for f in failures {
            let _ = writeln!(r, "- {f}");
        }
    }
    let _ = writeln!(r, "\n## Figures\n");
    for (title, path) in figures {
        let file = path
            .file_name()
            .map(|f| f.to_string_lossy().into_owned())
            .unwrap_or_default();
        let _ = writeln!(r, "### {title}\n\n![{title}]({file})\n");
    }
    r
}

fn fmt_num(v: f64) -> String {
    if v.abs() >= 1e4 {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// A paragraph that states what the numbers show, computed from them.
fn interpretation(ok: &BTreeMap<Key, SimulationResult>) -> String {
    let mut t = String::new();
    if let (Some(rise), Some(a)) = (
        get(ok, "paper", Scenario::Nominal, LawKind::Rise),
        get(ok, "paper", Scenario::Nominal, LawKind::RiseAdaptiveTorque),
    ) {
        let _ = write!(
            t,
            "With the `paper` gains, RISE alone tracks to {:.4} mm on the simulated plant (the real robot: 0.2515 mm), and the best \
             feedforward changes RMS_exy by only {:.1} %: these gains are very stiff for a plant with no unmodelled flexibility, \
             backlash or sensor dynamics, so the feedback leaves almost nothing for a feedforward to remove. This is the \
             simulation being easier than the robot, not the feedforward failing. ",
            rise.rms_exy_mm,
            improvement_pct(rise.rms_exy_mm, a.rms_exy_mm)
        );
    }
    if let (Some(rise), Some(a11), Some(at)) = (
        get(ok, "soft", Scenario::Nominal, LawKind::Rise),
        get(ok, "soft", Scenario::Nominal, LawKind::RiseAdaptive),
        get(ok, "soft", Scenario::Nominal, LawKind::RiseAdaptiveTorque),
    ) {
        let _ = write!(
            t,
            "With the `soft` gains RISE tracks to {:.4} mm / {:.4}° (paper-sized errors) and the feedforward's effect becomes \
             visible: law (11) {:.1} % / {:.1} %, the RISE-torque variant {:.1} % / {:.1} %. Law (11) identifies the plate only slowly \
             (m̂_tp = {:.3} kg after the run, truth {:.3} kg): next to RISE, e2 carries mostly the derivative of the torque shortfall, \
             which is nearly orthogonal to Y2d over a cycle (spec §3). The variant driven by the RISE torque reaches m̂_tp = {:.3} kg. ",
            rise.rms_exy_mm,
            rise.rms_etheta_deg,
            improvement_pct(rise.rms_exy_mm, a11.rms_exy_mm),
            improvement_pct(rise.rms_etheta_deg, a11.rms_etheta_deg),
            improvement_pct(rise.rms_exy_mm, at.rms_exy_mm),
            improvement_pct(rise.rms_etheta_deg, at.rms_etheta_deg),
            a11.m_tp_hat_final,
            a11.m_tp_true_lumped,
            at.m_tp_hat_final
        );
    }
    if let (Some(rise), Some(a11), Some(at)) = (
        get(ok, "soft", Scenario::Payload, LawKind::Rise),
        get(ok, "soft", Scenario::Payload, LawKind::RiseAdaptive),
        get(ok, "soft", Scenario::Payload, LawKind::RiseAdaptiveTorque),
    ) {
        let _ = write!(
            t,
            "In scenario 2 (soft gains) the adaptive laws improve RMS_eθ by {:.1} % / {:.1} % but RMS_exy by only {:.1} % / {:.1} %, \
             although the RISE-torque variant's m̂_tp ({:.3} kg) is close to the truth ({:.3} kg): with the heavier plate the soft gains \
             leave a lightly damped closed-loop mode of a few hertz (see `dualvd check-config`), and the x error of RISE is mostly \
             that mode ringing, which a plate-inertia feedforward cannot remove. docs/simulation.md gives the measurements behind this. ",
            improvement_pct(rise.rms_etheta_deg, a11.rms_etheta_deg),
            improvement_pct(rise.rms_etheta_deg, at.rms_etheta_deg),
            improvement_pct(rise.rms_exy_mm, a11.rms_exy_mm),
            improvement_pct(rise.rms_exy_mm, at.rms_exy_mm),
            at.m_tp_hat_final,
            at.m_tp_true_lumped
        );
    }
    if let (Some(pd), Some(ct)) = (
        get(ok, "soft", Scenario::Nominal, LawKind::Pd),
        get(ok, "soft", Scenario::Nominal, LawKind::ComputedTorque),
    ) {
        let _ = write!(
            t,
            "Baselines (soft gains, scenario 1): joint PD {:.4} mm, computed torque on the nominal model {:.4} mm.",
            pd.rms_exy_mm, ct.rms_exy_mm
        );
    }
    t
}
