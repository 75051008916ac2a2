//! PNG figures of offline runs (the paper's Figs. 4–9, the comparison bar charts and the
//! encoder-noise sweep),
//! drawn with plotters' bitmap backend.
//!
//! Text uses DejaVu Sans, embedded (`daemon/assets/DejaVuSans.ttf`, license beside it) and
//! rasterised by plotters' `ab_glyph` feature, so drawing needs no system fonts and no
//! fontconfig. Every function writes one PNG into `dir` and returns its path; failures
//! come back as messages naming the file, never as panics.
//!
//! Legends go in whichever corner of the plot no data crosses; when every corner is
//! crossed, the y range is raised to leave an empty band for the legend at the top.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

mod fits;
mod kit;
mod many;
pub use fits::{convergence, residuals};
pub use many::{
    Dash, Marker, SeriesStyle, error_magnification, errors_compared, estimates_compared,
    path_compared, path_error_zoom, series_style, torques_side_by_side,
};

pub(crate) use kit::open;
use kit::{
    DESC_PX, DESIRED_GREY, FONT, LEGEND_PX, Layout, Line, MAX_POINTS, SIZE, SIZE_STACKED, colour,
    draw_legend, draw_line, draw_mesh, draw_time_panel, figure, finite, fmt_sig, legend_size,
    line_obstacles, lines_of, on, padded_range, place_legend, present, series_points, stride,
    time_range, titled,
};
pub use kit::{PlotSeries, PlotTruth};

/// Figs. 4/7: e_x (mm), e_y (mm), e_θ (deg) against time in three stacked panels, one
/// line per series, legend in the top panel. Errors are desired − measured.
pub fn cartesian_errors(
    dir: &Path,
    file: &str,
    title: &str,
    series: &[PlotSeries],
) -> Result<PathBuf, String> {
    figure(dir, file, SIZE_STACKED, title, |body, path| {
        let panels = body.split_evenly((3, 1));
        let specs: [(&str, f64); 3] = [
            ("e_x = x_d − x (mm)", 1e3),
            ("e_y = y_d − y (mm)", 1e3),
            ("e_θ = θ_d − θ (deg)", 180.0 / std::f64::consts::PI),
        ];
        for (k, (panel, (desc, scale))) in panels.iter().zip(specs).enumerate() {
            let lines = lines_of(series, |s| {
                (
                    s.label.clone(),
                    series_points(s.records, |r| (r.pose_desired[k] - r.pose[k]) * scale),
                )
            });
            draw_time_panel(panel, path, desc, &lines, k == 0)?;
        }
        Ok(())
    })
}

/// Figs. 5/8: τ1..τ4 (N·m) against time for one law, one stacked panel per actuator.
pub fn joint_torques(
    dir: &Path,
    file: &str,
    title: &str,
    series: &PlotSeries,
) -> Result<PathBuf, String> {
    figure(dir, file, SIZE_STACKED, title, |body, path| {
        let panels = body.split_evenly((4, 1));
        for (j, panel) in panels.iter().enumerate() {
            let line = Line::solid(
                format!("τ{} — {}", j + 1, series.label),
                colour(j),
                series_points(series.records, |r| r.tau_nm[j]),
            );
            draw_time_panel(panel, path, &format!("τ{} (N·m)", j + 1), &[line], true)?;
        }
        Ok(())
    })
}

/// Figs. 6/9: the estimates of m_tp (kg) and I_tp (kg·m²) against time in two stacked
/// panels, one line per series, and the true lumped values as dashed horizontal lines
/// when given.
pub fn parameter_estimates(
    dir: &Path,
    file: &str,
    title: &str,
    series: &[PlotSeries],
    truth: Option<PlotTruth>,
) -> Result<PathBuf, String> {
    figure(dir, file, SIZE, title, |body, path| {
        let panels = body.split_evenly((2, 1));
        let (t0, t1) = time_range(series.iter().flat_map(|s| s.records.iter().map(|r| r.t_s)));
        // "m̂" has no precomposed form and the rasteriser does not place combining marks.
        let specs: [(&str, Option<f64>, &str, &str); 2] = [
            (
                "estimated m_tp (kg)",
                truth.map(|t| t.m_tp_kg),
                "m_tp",
                "kg",
            ),
            (
                "estimated I_tp (kg·m²)",
                truth.map(|t| t.i_tp_kgm2),
                "I_tp",
                "kg·m²",
            ),
        ];
        for (k, (panel, (desc, true_value, name, unit))) in panels.iter().zip(specs).enumerate() {
            let mut lines = lines_of(series, |s| {
                (
                    s.label.clone(),
                    series_points(s.records, |r| r.theta_hat[k]),
                )
            });
            if let Some(v) = true_value {
                lines.push(Line {
                    label: format!("true lumped {name} = {} {unit}", fmt_sig(v)),
                    colour: RGBColor(0, 0, 0),
                    points: vec![(t0, v), (t1, v)],
                    dashed: true,
                });
            }
            draw_time_panel(panel, path, desc, &lines, true)?;
        }
        Ok(())
    })
}

/// The x–y path (mm) with equal scales on both axes: desired (from the first series'
/// `pose_desired`, a wide grey line underneath) and each series' measured path.
pub fn path_in_plane(
    dir: &Path,
    file: &str,
    title: &str,
    series: &[PlotSeries],
) -> Result<PathBuf, String> {
    const LAYOUT: Layout = Layout {
        x_label: 62,
        y_label: 100,
    };
    figure(dir, file, SIZE, title, |body, path| {
        let to_mm = |p: &[f64; 3]| (p[0] * 1e3, p[1] * 1e3);
        let desired: Vec<(f64, f64)> = series
            .first()
            .map(|s| {
                let pts: Vec<(f64, f64)> =
                    s.records.iter().map(|r| to_mm(&r.pose_desired)).collect();
                stride(&pts, MAX_POINTS)
            })
            .unwrap_or_default();
        let mut lines: Vec<Line> = series
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let pts: Vec<(f64, f64)> = s.records.iter().map(|r| to_mm(&r.pose)).collect();
                Line::solid(
                    format!("{} (measured)", s.label),
                    colour(i),
                    stride(&pts, MAX_POINTS),
                )
            })
            .collect();
        let has_desired = !desired.is_empty();
        if has_desired {
            lines.insert(0, Line::solid("desired".into(), DESIRED_GREY, desired));
        }

        let all = || lines.iter().flat_map(|l| l.points.iter());
        let (mut x0, mut x1) = padded_range(all().map(|p| p.0), 0.08);
        let (mut y0, mut y1) = padded_range(all().map(|p| p.1), 0.08);
        let (w_px, h_px) = LAYOUT.plot_size(body);
        let mut pos = SeriesLabelPosition::UpperRight;
        if !lines.is_empty() {
            let labels: Vec<&str> = lines.iter().map(|l| l.label.as_str()).collect();
            let size = legend_size(body, &labels, path)?;
            (pos, y1) = place_legend((w_px, h_px), (x0, x1), (y0, y1), size, |f| {
                line_obstacles(&lines, f)
            });
        }
        // Equal aspect: widen whichever range has fewer mm per pixel, about its middle.
        let (sx, sy) = ((x1 - x0) / w_px, (y1 - y0) / h_px);
        if sx > sy {
            let mid = 0.5 * (y0 + y1);
            (y0, y1) = (mid - 0.5 * sx * h_px, mid + 0.5 * sx * h_px);
        } else {
            let mid = 0.5 * (x0 + x1);
            (x0, x1) = (mid - 0.5 * sy * w_px, mid + 0.5 * sy * w_px);
        }

        let mut chart = LAYOUT.build(body, (x0, x1), (y0, y1), path)?;
        draw_mesh(&mut chart, path, Some("x (mm)"), "y (mm)", (12, 10))?;
        for (i, line) in lines.iter().enumerate() {
            let c = line.colour;
            let width = if has_desired && i == 0 { 8 } else { 2 };
            chart
                .draw_series(LineSeries::new(
                    line.points.iter().copied(),
                    c.stroke_width(width),
                ))
                .map_err(on(path))?
                .label(line.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 32, y)], c.stroke_width(width.min(6)))
                });
        }
        if !lines.is_empty() {
            draw_legend(&mut chart, pos, path)?;
        }
        Ok(())
    })
}

/// Grouped bars: one group per entry of `groups` (e.g. a scenario), one bar per
/// (name, value) inside it (e.g. a law), bars of the same name in the same colour, each
/// labelled with its value; group names under the axis, bar names in the legend.
pub fn bar_chart(
    dir: &Path,
    file: &str,
    title: &str,
    y_label: &str,
    groups: &[(String, Vec<(String, f64)>)],
) -> Result<PathBuf, String> {
    const LAYOUT: Layout = Layout {
        x_label: 70,
        y_label: 120,
    };
    let path = open(dir, file)?;
    let root = BitMapBackend::new(&path, SIZE).into_drawing_area();
    let body = titled(&root, title, &path)?;

    let names = bar_names(groups);
    let bars = bar_rects(groups, &names);
    let (y0, mut y1) = bar_value_range(&bars);
    let x = (-0.5, groups.len().max(1) as f64 - 0.5);

    let mut pos = SeriesLabelPosition::UpperRight;
    if !names.is_empty() {
        let size = legend_size(&body, &names, &path)?;
        let label_px = f64::from(LEGEND_PX) + 8.0;
        (pos, y1) = place_legend(LAYOUT.plot_size(&body), x, (y0, y1), size, |f| {
            bars.iter()
                .map(|&(bx0, bx1, v, _)| {
                    let (px0, py_v) = f.px((bx0, v));
                    let (px1, py_0) = f.px((bx1, 0.0));
                    let (top, bottom) = if v >= 0.0 {
                        (py_v - label_px, py_0)
                    } else {
                        (py_0, py_v + label_px)
                    };
                    [px0, top, px1, bottom]
                })
                .collect()
        });
    }

    let mut chart = LAYOUT.build(&body, x, (y0, y1), &path)?;
    // No x labels (the bars carry their names), hence no x grid either.
    draw_mesh(&mut chart, &path, None, y_label, (0, 8))?;

    draw_bars(&mut chart, &bars, 0.008 * (y1 - y0), &path)?;
    // Legend entries: an empty series per bar name carries the label.
    for (i, name) in names.iter().enumerate() {
        let c = colour(i);
        chart
            .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())
            .map_err(on(&path))?
            .label(name.to_string())
            .legend(move |(x, y)| Rectangle::new([(x, y - 8), (x + 32, y + 8)], c.filled()));
    }
    if !names.is_empty() {
        draw_legend(&mut chart, pos, &path)?;
    }
    // Group names under the axis, in pixel coordinates of the whole canvas.
    let style = TextStyle::from((FONT, DESC_PX).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    for (g, (group, _)) in groups.iter().enumerate() {
        let (px, py) = chart.backend_coord(&(g as f64, y0));
        root.draw(&Text::new(group.clone(), (px, py + 14), style.clone()))
            .map_err(on(&path))?;
    }
    present(&root, &path)
}

/// Bar names in order of first appearance: they fix the colours and the legend.
fn bar_names(groups: &[(String, Vec<(String, f64)>)]) -> Vec<&str> {
    let mut names: Vec<&str> = Vec::new();
    for (_, bars) in groups {
        for (name, _) in bars {
            if !names.contains(&name.as_str()) {
                names.push(name);
            }
        }
    }
    names
}

/// The finite bars as data rectangles (x0, x1, value, colour index), group `g` centred on x = g.
fn bar_rects(
    groups: &[(String, Vec<(String, f64)>)],
    names: &[&str],
) -> Vec<(f64, f64, f64, usize)> {
    const GROUP_WIDTH: f64 = 0.8;
    let mut bars: Vec<(f64, f64, f64, usize)> = Vec::new();
    for (g, (_, members)) in groups.iter().enumerate() {
        let w = GROUP_WIDTH / members.len().max(1) as f64;
        for (b, (name, value)) in members.iter().enumerate() {
            if value.is_finite() {
                let left = g as f64 - GROUP_WIDTH / 2.0 + b as f64 * w;
                let idx = names.iter().position(|s| s == name).unwrap_or(0);
                bars.push((left + 0.06 * w, left + 0.94 * w, *value, idx));
            }
        }
    }
    bars
}

/// The value axis: from 0 (or 10 % below the lowest bar) to 10 % above the highest.
fn bar_value_range(bars: &[(f64, f64, f64, usize)]) -> (f64, f64) {
    let (lo, hi) = bars
        .iter()
        .fold((0.0f64, 0.0f64), |(lo, hi), b| (lo.min(b.2), hi.max(b.2)));
    let span = if hi - lo > 0.0 { hi - lo } else { 1.0 };
    let y0 = if lo < 0.0 { lo - 0.1 * span } else { 0.0 };
    let y1 = if hi > 0.0 {
        hi + 0.1 * span
    } else {
        0.1 * span
    };
    (y0, y1)
}

/// Every bar, filled in its colour, with its value written `nudge` beyond its end.
fn draw_bars(
    chart: &mut kit::Chart<'_, '_>,
    bars: &[(f64, f64, f64, usize)],
    nudge: f64,
    path: &Path,
) -> Result<(), String> {
    for &(bx0, bx1, v, idx) in bars {
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(bx0, 0.0), (bx1, v)],
                colour(idx).filled(),
            )))
            .map_err(on(path))?;
        let (v_pos, at) = if v >= 0.0 {
            (VPos::Bottom, v + nudge)
        } else {
            (VPos::Top, v - nudge)
        };
        let style =
            TextStyle::from((FONT, LEGEND_PX).into_font()).pos(Pos::new(HPos::Center, v_pos));
        chart
            .draw_series(std::iter::once(Text::new(
                fmt_sig(v),
                (0.5 * (bx0 + bx1), at),
                style,
            )))
            .map_err(on(path))?;
    }
    Ok(())
}

/// One law's criterion against the encoder-noise amplitude: (noise counts, mean over
/// seeds, standard deviation over seeds) per level.
#[derive(Debug, Clone)]
pub struct SweepSeries {
    pub label: String,
    pub points: Vec<(f64, f64, f64)>,
}

/// A criterion against the noise amplitude in stacked panels (one per `(y label,
/// series)`): a line through each law's means, a marker and a ±1 sd bar at each level.
pub fn noise_sweep(
    dir: &Path,
    file: &str,
    title: &str,
    x_desc: &str,
    panels: &[(String, Vec<SweepSeries>)],
) -> Result<PathBuf, String> {
    const LAYOUT: Layout = Layout {
        x_label: 62,
        y_label: 120,
    };
    figure(dir, file, SIZE, title, |body, path| {
        let areas = body.split_evenly((panels.len().max(1), 1));
        for (area, (y_desc, series)) in areas.iter().zip(panels) {
            let xs = series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
            let x = padded_range(xs, 0.05);
            let mut y = padded_range(
                series
                    .iter()
                    .flat_map(|s| s.points.iter().flat_map(|p| [p.1 - p.2, p.1 + p.2])),
                0.08,
            );
            let lines = lines_of(series, |s| {
                (
                    s.label.clone(),
                    finite(&s.points.iter().map(|p| (p.0, p.1)).collect::<Vec<_>>()),
                )
            });
            let mut pos = SeriesLabelPosition::UpperRight;
            if !lines.is_empty() {
                let labels: Vec<&str> = lines.iter().map(|l| l.label.as_str()).collect();
                let size = legend_size(area, &labels, path)?;
                (pos, y.1) = place_legend(LAYOUT.plot_size(area), x, y, size, |f| {
                    let mut obs = line_obstacles(&lines, f);
                    for s in series {
                        for &(px, m, sd) in &s.points {
                            let (ax, ay) = f.px((px, m + sd));
                            let (_, by) = f.px((px, m - sd));
                            obs.push([ax - 6.0, ay, ax + 6.0, by]);
                        }
                    }
                    obs
                });
            }
            let mut chart = LAYOUT.build(area, x, y, path)?;
            draw_mesh(&mut chart, path, Some(x_desc), y_desc, (10, 7))?;
            for (i, (line, s)) in lines.iter().zip(series).enumerate() {
                draw_line(&mut chart, line, path)?;
                let c = colour(i);
                for &(px, m, sd) in s.points.iter().filter(|p| p.1.is_finite()) {
                    chart
                        .draw_series(std::iter::once(Circle::new((px, m), 5, c.filled())))
                        .map_err(on(path))?;
                    if sd.is_finite() && sd > 0.0 {
                        chart
                            .draw_series(std::iter::once(PathElement::new(
                                vec![(px, m - sd), (px, m + sd)],
                                c.stroke_width(2),
                            )))
                            .map_err(on(path))?;
                    }
                }
            }
            if !lines.is_empty() {
                draw_legend(&mut chart, pos, path)?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::kit::{decimate, fmt_tick, tick_decimals};
    use super::*;
    use dualv_runtime::control::TelemetryRecord;

    fn synthetic(seconds: f64, rate_hz: f64, amp: f64, phase: f64) -> Vec<TelemetryRecord> {
        let n = (seconds * rate_hz) as usize;
        (0..n)
            .map(|k| {
                let t = k as f64 / rate_hz;
                let w = 2.0 * std::f64::consts::PI * t / 1.6;
                let xd = [
                    0.02 * (w / 4.0).sin(),
                    0.04 * (w / 4.0).cos() - 0.04,
                    0.26 * (w / 4.0).sin(),
                ];
                let e = [
                    amp * 1e-4 * (3.0 * w + phase).sin(),
                    amp * 0.8e-4 * (2.0 * w + phase).cos(),
                    amp * 3e-4 * (5.0 * w + phase).sin(),
                ];
                TelemetryRecord {
                    cycle: k as u64,
                    t_s: t,
                    pose: [xd[0] - e[0], xd[1] - e[1], xd[2] - e[2]],
                    pose_desired: xd,
                    tau_nm: [
                        (w + phase).sin(),
                        0.5 * (2.0 * w).cos(),
                        -0.8 * (w + 1.0).sin(),
                        0.3 * (3.0 * w).sin() + amp * 0.1,
                    ],
                    theta_hat: [
                        1.8 * (1.0 - (-t / (1.0 + phase)).exp()),
                        0.015 * (1.0 - (-t / 2.0).exp()),
                    ],
                    ..TelemetryRecord::default()
                }
            })
            .collect()
    }

    fn assert_png(path: &Path) {
        let bytes = std::fs::read(path).expect("PNG written");
        assert!(
            bytes.len() > 10_000,
            "{} is only {} bytes",
            path.display(),
            bytes.len()
        );
        assert_eq!(
            &bytes[..8],
            b"\x89PNG\r\n\x1a\n",
            "{} is not a PNG",
            path.display()
        );
    }

    /// `$DUALV_PLOTS_DIR` (kept, to look at the figures) or a fresh temp dir per test.
    fn out_dir(test: &str) -> PathBuf {
        let dir = std::env::var_os("DUALV_PLOTS_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| {
                std::env::temp_dir().join(format!("dualv-plots-{}-{test}", std::process::id()))
            });
        std::fs::create_dir_all(&dir).expect("temp dir");
        dir
    }

    /// Two labelled series.
    fn pair<'a>(
        a: (&str, &'a [TelemetryRecord]),
        b: (&str, &'a [TelemetryRecord]),
    ) -> [PlotSeries<'a>; 2] {
        [a, b].map(|(label, records)| PlotSeries {
            label: label.into(),
            records,
        })
    }

    #[test]
    fn every_figure_is_written() {
        let dir = out_dir("all");
        // 5 s at 10 kHz: 50 000 records per series, so decimation is exercised.
        let rise = synthetic(5.0, 10_000.0, 1.0, 0.0);
        let adaptive = synthetic(5.0, 10_000.0, 0.6, 0.7);
        let series = pair(("RISE", &rise), ("RISE + adaptive FF", &adaptive));
        let tiny_rise = synthetic(5.0, 10_000.0, 0.06, 0.0);
        let tiny_adaptive = synthetic(5.0, 10_000.0, 0.04, 0.7);
        let small = pair(("RISE", &tiny_rise), ("RISE + adaptive FF", &tiny_adaptive));
        let truth = PlotTruth {
            m_tp_kg: 1.8,
            i_tp_kgm2: 0.0165,
        };

        let written = [
            cartesian_errors(
                &dir,
                "fig4_errors.png",
                "Fig. 4 — Cartesian tracking errors, scenario 1",
                &series,
            ),
            joint_torques(
                &dir,
                "fig5_torques.png",
                "Fig. 5 — joint torques, RISE + adaptive FF",
                &series[1],
            ),
            parameter_estimates(
                &dir,
                "fig6_params.png",
                "Fig. 6 — estimated parameters",
                &series[1..],
                Some(truth),
            ),
            path_in_plane(&dir, "path.png", "Path in the plane, scenario 1", &series),
            bar_chart(
                &dir,
                "rms_exy.png",
                "RMS Cartesian error per law",
                "RMS_exy (mm)",
                &[
                    (
                        "scenario 1".into(),
                        vec![
                            ("RISE".into(), 0.2515),
                            ("RISE + adaptive FF".into(), 0.1652),
                        ],
                    ),
                    (
                        "scenario 2".into(),
                        vec![
                            ("RISE".into(), 0.4145),
                            ("RISE + adaptive FF".into(), 0.1965),
                        ],
                    ),
                ],
            ),
            // Micrometre-sized errors, as with the paper's stiff gains.
            cartesian_errors(&dir, "fig4_small.png", "Cartesian errors, µm-sized", &small),
            noise_sweep(
                &dir,
                "sweep.png",
                "Sensitivity to encoder noise",
                "encoder noise amplitude (counts)",
                &[
                    (
                        "RMS_exy (mm)".into(),
                        vec![
                            SweepSeries {
                                label: "RISE".into(),
                                points: vec![
                                    (0.0, 0.198, 0.01),
                                    (1.0, 0.179, 0.012),
                                    (2.0, 0.22, 0.0),
                                ],
                            },
                            SweepSeries {
                                label: "RISE-torque".into(),
                                points: vec![
                                    (0.0, 0.168, 0.004),
                                    (1.0, 0.17, f64::NAN),
                                    (2.0, 0.176, 0.005),
                                ],
                            },
                        ],
                    ),
                    ("RMS_eθ (deg)".into(), vec![]),
                ],
            ),
        ];
        let names = [
            "fig4_errors.png",
            "fig5_torques.png",
            "fig6_params.png",
            "path.png",
            "rms_exy.png",
            "fig4_small.png",
            "sweep.png",
        ];
        for (p, name) in written.iter().zip(names) {
            let p = p.as_ref().expect("figure drawn");
            assert_eq!(p, &dir.join(name));
            assert_png(p);
        }
        if std::env::var_os("DUALV_PLOTS_DIR").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    #[test]
    fn empty_and_degenerate_inputs_do_not_panic() {
        let dir = out_dir("degenerate");
        let constant = vec![TelemetryRecord::default(); 10];
        let empty: Vec<TelemetryRecord> = Vec::new();
        let series = pair(("constant", &constant), ("empty", &empty));
        assert_png(&cartesian_errors(&dir, "e0.png", "empty", &series).expect("drawn"));
        assert_png(&joint_torques(&dir, "t0.png", "empty", &series[1]).expect("drawn"));
        assert_png(&parameter_estimates(&dir, "p0.png", "empty", &[], None).expect("drawn"));
        assert_png(&path_in_plane(&dir, "x0.png", "empty", &series).expect("drawn"));
        assert!(bar_chart(&dir, "b0.png", "empty", "v", &[]).is_ok());
        if std::env::var_os("DUALV_PLOTS_DIR").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    #[test]
    fn errors_name_the_file() {
        let missing = Path::new("/nonexistent/dualv-plots");
        let err = cartesian_errors(missing, "f.png", "t", &[]).expect_err("no such dir");
        assert!(err.contains("f.png"), "{err}");
    }

    #[test]
    fn decimation_keeps_peaks_and_bounds_size() {
        let pts: Vec<(f64, f64)> = (0..100_000)
            .map(|i| (i as f64, if i == 54_321 { 9.0 } else { 0.0 }))
            .collect();
        let d = decimate(&pts, MAX_POINTS);
        assert!(d.len() <= MAX_POINTS);
        assert!(d.iter().any(|p| p.1 == 9.0));
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0));
        let s = stride(&pts, MAX_POINTS);
        assert!(s.len() <= MAX_POINTS);
        assert_eq!(s.last(), pts.last());
    }

    #[test]
    fn tick_format() {
        assert_eq!(fmt_tick(0.0025, tick_decimals(0.01, 6)), "0.0025");
        assert_eq!(fmt_tick(-1e-19, 3), "0");
        assert_eq!(fmt_tick(2.0, 1), "2");
        assert_eq!(fmt_sig(1.8), "1.800");
        assert_eq!(fmt_sig(0.0165), "0.01650");
    }
}
