//! The comparison's figures: Figs. 4–9 and the path in the plane per gain set and scenario,
//! the bar charts, and the encoder-noise sweep.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use dualv_config::Config;
use dualv_controller::LawKind;

use super::super::plots::{self, PlotSeries, PlotTruth, SweepSeries};
use super::super::simulate::SeedSummary;
use super::model::{Group, Key, SWEEP_LAWS, SweepPoint, get, pretty_law};
use dualv_runtime::setup::Scenario;

pub(super) fn sweep_figure(
    dir: &Path,
    cfg: &Config,
    sweep: &[SweepPoint],
) -> Result<(String, PathBuf), String> {
    let series = |f: &dyn Fn(&SeedSummary) -> (f64, f64)| -> Vec<SweepSeries> {
        SWEEP_LAWS
            .iter()
            .map(|l| SweepSeries {
                label: pretty_law(*l).to_owned(),
                points: sweep
                    .iter()
                    .filter(|p| p.law == l.name())
                    .map(|p| {
                        let (m, sd) = f(&p.summary);
                        (p.encoder_noise_counts, m, sd)
                    })
                    .collect(),
            })
            .collect()
    };
    let seeds = sweep.first().map_or(0, |p| p.summary.seeds);
    let title = format!(
        "Encoder-noise sweep, payload, {} gains, mean ± sd of {seeds} seeds (simulated)",
        cfg.control.gains
    );
    let x_desc = format!(
        "{} encoder noise amplitude a (counts)",
        cfg.plant.encoder_noise_model.name()
    );
    let path = plots::noise_sweep(
        dir,
        "noise-sweep.png",
        &title,
        &x_desc,
        &[
            (
                "RMS_exy (mm)".to_owned(),
                series(&|s| (s.rms_exy_mm.mean, s.rms_exy_mm.sd)),
            ),
            (
                "RMS_eθ (deg)".to_owned(),
                series(&|s| (s.rms_etheta_deg.mean, s.rms_etheta_deg.sd)),
            ),
        ],
    )?;
    Ok((title, path))
}

pub(super) fn write_figures(
    dir: &Path,
    ok: &BTreeMap<Key, Group>,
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
                    ok.get(&(gains.clone(), scenario, *l)).map(|g| PlotSeries {
                        label: pretty_law(*l).to_owned(),
                        records: &g.runs[0].records,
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
                "Fig. {}: Cartesian tracking errors, {} scenario, {gains} gains (simulated, seed 0)",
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
                if let Some(g) = ok.get(&(gains.clone(), scenario, law)) {
                    let name = format!("joint-torques-{label}-{tag}.png");
                    let title = format!(
                        "Fig. {}: joint torques, {}, {} scenario, {gains} gains (simulated, seed 0)",
                        fig.1,
                        pretty_law(law),
                        scenario.name()
                    );
                    let s = PlotSeries {
                        label: pretty_law(law).to_owned(),
                        records: &g.runs[0].records,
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
                .map(|g| PlotTruth {
                    m_tp_kg: g.runs[0].metrics.m_tp_true_lumped,
                    i_tp_kgm2: g.runs[0].metrics.i_tp_true_lumped,
                });
            let name = format!("parameter-estimates-{tag}.png");
            let title = format!(
                "Fig. {}: estimated plate parameters, {} scenario, {gains} gains (simulated, seed 0)",
                fig.2,
                scenario.name()
            );
            figures.push((
                title.clone(),
                plots::parameter_estimates(dir, &name, &title, &adaptive, truth)?,
            ));
            let name = format!("path-{tag}.png");
            let title = format!(
                "Desired and measured path, {} scenario, {gains} gains (simulated, seed 0)",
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
                        get(ok, gains, *s, *l)
                            .map(|g| (pretty_law(*l).to_owned(), g.summary.rms_exy_mm.mean))
                    })
                    .collect();
                (s.name().to_owned(), bars)
            })
            .collect();
        let name = format!("rms-exy-all-laws-{gains}.png");
        let title = format!("RMS_exy of every law, {gains} gains, mean over the seeds (simulated)");
        figures.push((
            title.clone(),
            plots::bar_chart(dir, &name, &title, "RMS_exy (mm)", &groups)?,
        ));
    }
    Ok(figures)
}
