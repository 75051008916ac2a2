//! Figures that put many runs side by side (`dualvd report` over a whole `runs/`
//! folder): every series has its own colour, dash pattern and marker ([`series_style`],
//! distinct for the first 20 series), and the legend goes below the plots, outside them,
//! in as many columns as fit, so a dozen long folder names neither hide the data nor
//! share a look. The figure grows in height with the legend.

use std::path::{Path, PathBuf};

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::kit::{
    Area, Chart, DESIRED_GREY, FONT, LEGEND_PX, Layout, MAX_POINTS, PlotSeries, PlotTruth,
    TIME_LAYOUT, colour, decimate, draw_mesh, fmt_sig, on, open, padded_range, present,
    series_points, stride, time_range, titled,
};

/// Dash patterns, in series order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dash {
    Solid,
    Dashed,
    Dotted,
    LongDash,
}

/// Marker shapes (a few along each line), in series order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    Circle,
    Triangle,
    Square,
    Cross,
    Diamond,
}

const DASHES: [Dash; 4] = [Dash::Solid, Dash::Dashed, Dash::Dotted, Dash::LongDash];
const MARKERS: [Marker; 5] = [
    Marker::Circle,
    Marker::Triangle,
    Marker::Square,
    Marker::Cross,
    Marker::Diamond,
];
/// Markers drawn along one line.
const MARKERS_PER_LINE: usize = 8;

/// The look of one series.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeriesStyle {
    pub colour: RGBColor,
    pub dash: Dash,
    pub marker: Marker,
}

/// Series `i`'s look: colour `i mod 10`, dash `i mod 4`, marker `i mod 5`, so no two of
/// the first 20 series look alike (and neighbours differ in all three).
pub fn series_style(i: usize) -> SeriesStyle {
    SeriesStyle {
        colour: colour(i),
        dash: DASHES[i % DASHES.len()],
        marker: MARKERS[i % MARKERS.len()],
    }
}

/// How a line is drawn: a series' style (with its index, which staggers the markers so
/// that lines lying on each other still show theirs), or a plain reference line.
#[derive(Debug, Clone, Copy)]
enum Look {
    Series(SeriesStyle, usize),
    Plain {
        colour: RGBColor,
        width: u32,
        dashed: bool,
    },
}

#[derive(Debug, Clone)]
struct StyledLine {
    look: Look,
    points: Vec<(f64, f64)>,
}

const FIG_W: u32 = 1400;
const LEGEND_ROW_PX: u32 = 30;
const LEGEND_PAD: u32 = 14;
const SWATCH_PX: i32 = 60;

fn dash_sizes(d: Dash) -> Option<(u32, u32)> {
    match d {
        Dash::Solid => None,
        Dash::Dashed => Some((14, 8)),
        Dash::Dotted => Some((3, 5)),
        Dash::LongDash => Some((28, 7)),
    }
}

fn draw_styled(chart: &mut Chart<'_, '_>, line: &StyledLine, path: &Path) -> Result<(), String> {
    let pts = line.points.iter().copied();
    match line.look {
        Look::Plain {
            colour,
            width,
            dashed,
        } => {
            let style = colour.stroke_width(width);
            if dashed {
                chart
                    .draw_series(DashedLineSeries::new(pts, 12, 8, style))
                    .map_err(on(path))?;
            } else {
                chart
                    .draw_series(LineSeries::new(pts, style))
                    .map_err(on(path))?;
            }
        }
        Look::Series(st, index) => {
            let style = st.colour.stroke_width(2);
            match dash_sizes(st.dash) {
                None => chart.draw_series(LineSeries::new(pts, style)).map(|_| ()),
                Some((a, b)) => chart
                    .draw_series(DashedLineSeries::new(pts, a, b, style))
                    .map(|_| ()),
            }
            .map_err(on(path))?;
            let n = line.points.len();
            if n > 1 {
                // Staggered by series, so markers of overlapping lines do not coincide.
                let phase = (index % 7) as f64 / 7.0;
                let at: Vec<(f64, f64)> = (0..MARKERS_PER_LINE)
                    .map(|k| {
                        let s = (k as f64 + 0.5 * phase + 0.25) / MARKERS_PER_LINE as f64;
                        let i = ((n - 1) as f64 * s).round() as usize;
                        line.points[i.min(n - 1)]
                    })
                    .collect();
                let (fill, thin) = (st.colour.filled(), st.colour.stroke_width(2));
                let at = at.into_iter();
                match st.marker {
                    Marker::Circle => chart
                        .draw_series(at.map(|p| Circle::new(p, 5, fill)))
                        .map(|_| ()),
                    Marker::Triangle => chart
                        .draw_series(at.map(|p| TriangleMarker::new(p, 7, fill)))
                        .map(|_| ()),
                    Marker::Square => chart
                        .draw_series(at.map(|p| {
                            EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], fill)
                        }))
                        .map(|_| ()),
                    Marker::Cross => chart
                        .draw_series(at.map(|p| Cross::new(p, 5, thin)))
                        .map(|_| ()),
                    Marker::Diamond => chart
                        .draw_series(at.map(|p| {
                            EmptyElement::at(p)
                                + Polygon::new(vec![(0, -6), (6, 0), (0, 6), (-6, 0)], fill)
                        }))
                        .map(|_| ()),
                }
                .map_err(on(path))?;
            }
        }
    }
    Ok(())
}

/// Text width in pixels at the legend's font (an estimate when the font cannot say).
fn text_px(text: &str) -> u32 {
    (FONT, LEGEND_PX)
        .into_font()
        .box_size(text)
        .map_or(text.chars().count() as u32 * LEGEND_PX * 6 / 10, |(w, _)| w)
}

/// `text` cut (with "…") to at most `max_px` pixels.
fn fit_text(text: &str, max_px: u32) -> String {
    if text_px(text) <= max_px {
        return text.to_owned();
    }
    let chars: Vec<char> = text.chars().collect();
    let mut n = chars.len();
    while n > 1 {
        n -= 1;
        let s: String = chars[..n].iter().collect::<String>() + "…";
        if text_px(&s) <= max_px {
            return s;
        }
    }
    "…".into()
}

/// The legend's grid for `labels` across `width` pixels: (columns, rows, column width).
fn legend_grid(labels: &[&str], width: u32) -> (u32, u32, u32) {
    let inner = width.saturating_sub(2 * LEGEND_PAD).max(100);
    let widest = labels.iter().map(|l| text_px(l)).max().unwrap_or(0);
    let cell = (widest + SWATCH_PX as u32 + 40).min(inner);
    let cols = (inner / cell.max(1)).max(1);
    let rows = (labels.len() as u32).div_ceil(cols);
    (cols, rows, inner / cols)
}

/// Height of the legend for these labels on a figure `width` wide.
fn legend_height(labels: &[&str], width: u32) -> u32 {
    if labels.is_empty() {
        return 0;
    }
    let (_, rows, _) = legend_grid(labels, width);
    rows * LEGEND_ROW_PX + 2 * LEGEND_PAD
}

fn draw_swatch(area: &Area<'_>, look: Look, x: i32, y: i32, path: &Path) -> Result<(), String> {
    let seg = vec![(x, y), (x + SWATCH_PX - 8, y)];
    match look {
        Look::Plain {
            colour,
            width,
            dashed,
        } => {
            let style = colour.stroke_width(width.min(6));
            if dashed {
                area.draw(&DashedPathElement::new(seg, 12, 8, style))
            } else {
                area.draw(&PathElement::new(seg, style))
            }
            .map_err(on(path))
        }
        Look::Series(st, _) => {
            let style = st.colour.stroke_width(3);
            match dash_sizes(st.dash) {
                None => area.draw(&PathElement::new(seg, style)),
                Some((a, b)) => area.draw(&DashedPathElement::new(seg, a, b, style)),
            }
            .map_err(on(path))?;
            let (mx, fill, line) = (
                x + (SWATCH_PX - 8) / 2,
                st.colour.filled(),
                st.colour.stroke_width(2),
            );
            let at = (mx, y);
            match st.marker {
                Marker::Circle => area.draw(&Circle::new(at, 5, fill)),
                Marker::Triangle => area.draw(&TriangleMarker::new(at, 7, fill)),
                Marker::Square => {
                    area.draw(&Rectangle::new([(mx - 4, y - 4), (mx + 4, y + 4)], fill))
                }
                Marker::Cross => area.draw(&Cross::new(at, 5, line)),
                Marker::Diamond => area.draw(&Polygon::new(
                    vec![(mx, y - 6), (mx + 6, y), (mx, y + 6), (mx - 6, y)],
                    fill,
                )),
            }
            .map_err(on(path))
        }
    }
}

/// The legend below the plots: one entry per (label, look), in a grid of columns.
fn draw_legend_below(
    area: &Area<'_>,
    entries: &[(String, Look)],
    path: &Path,
) -> Result<(), String> {
    if entries.is_empty() {
        return Ok(());
    }
    let (w, _) = area.dim_in_pixel();
    let labels: Vec<&str> = entries.iter().map(|e| e.0.as_str()).collect();
    let (cols, _, cell) = legend_grid(&labels, w);
    area.draw(&Rectangle::new(
        [(4, 2), (w as i32 - 4, area.dim_in_pixel().1 as i32 - 4)],
        RGBColor(150, 150, 150).stroke_width(1),
    ))
    .map_err(on(path))?;
    let style =
        TextStyle::from((FONT, LEGEND_PX).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
    for (k, (label, look)) in entries.iter().enumerate() {
        let (c, r) = (k as u32 % cols, k as u32 / cols);
        let x = (LEGEND_PAD + c * cell) as i32;
        let y = (LEGEND_PAD + r * LEGEND_ROW_PX + LEGEND_ROW_PX / 2) as i32;
        draw_swatch(area, *look, x, y, path)?;
        let text = fit_text(label, cell.saturating_sub(SWATCH_PX as u32 + 16));
        area.draw(&Text::new(text, (x + SWATCH_PX, y), style.clone()))
            .map_err(on(path))?;
    }
    Ok(())
}

/// A root of `FIG_W` × (`plots_h` + the legend), titled; returns (root, plots, legend).
fn canvas<'a>(
    path: &'a Path,
    title: &str,
    plots_h: u32,
    entries: &[(String, Look)],
) -> Result<(Area<'a>, Area<'a>, Area<'a>), String> {
    let labels: Vec<&str> = entries.iter().map(|e| e.0.as_str()).collect();
    let legend_h = legend_height(&labels, FIG_W);
    let root = BitMapBackend::new(path, (FIG_W, plots_h + legend_h + 50)).into_drawing_area();
    let body = titled(&root, title, path)?;
    let split = body.dim_in_pixel().1.saturating_sub(legend_h);
    let (plots, legend) = body.split_vertically(split);
    Ok((root, plots, legend))
}

fn series_entries(series: &[PlotSeries]) -> Vec<(String, Look)> {
    series
        .iter()
        .enumerate()
        .map(|(i, s)| {
            (
                format!("{}. {}", i + 1, s.label),
                Look::Series(series_style(i), i),
            )
        })
        .collect()
}

fn styled_time_panel(
    area: &Area<'_>,
    path: &Path,
    y_desc: &str,
    lines: &[StyledLine],
) -> Result<(), String> {
    let x = time_range(lines.iter().flat_map(|l| l.points.iter().map(|p| p.0)));
    let y = padded_range(
        lines.iter().flat_map(|l| l.points.iter().map(|p| p.1)),
        0.08,
    );
    let mut chart = TIME_LAYOUT.build(area, x, y, path)?;
    draw_mesh(&mut chart, path, Some("time (s)"), y_desc, (12, 7))?;
    for l in lines {
        draw_styled(&mut chart, l, path)?;
    }
    Ok(())
}

/// e_x, e_y (mm) and e_θ (deg) against time in three stacked panels, one styled line
/// per series, the legend below.
pub fn errors_compared(
    dir: &Path,
    file: &str,
    title: &str,
    series: &[PlotSeries],
) -> Result<PathBuf, String> {
    let path = open(dir, file)?;
    let entries = series_entries(series);
    let (root, plots, legend) = canvas(&path, title, 1150, &entries)?;
    let specs: [(&str, f64); 3] = [
        ("e_x = x_d − x (mm)", 1e3),
        ("e_y = y_d − y (mm)", 1e3),
        ("e_θ = θ_d − θ (deg)", 180.0 / std::f64::consts::PI),
    ];
    for (k, (panel, (desc, scale))) in plots.split_evenly((3, 1)).iter().zip(specs).enumerate() {
        let lines: Vec<StyledLine> = series
            .iter()
            .enumerate()
            .map(|(i, s)| StyledLine {
                look: Look::Series(series_style(i), i),
                points: series_points(s.records, |r| (r.pose_desired[k] - r.pose[k]) * scale),
            })
            .collect();
        styled_time_panel(panel, &path, desc, &lines)?;
    }
    draw_legend_below(&legend, &entries, &path)?;
    present(&root, &path)
}

/// m̂ (kg) and Î (kg·m²) against time in two stacked panels, the true lumped values
/// dashed black when given, the legend below.
pub fn estimates_compared(
    dir: &Path,
    file: &str,
    title: &str,
    series: &[PlotSeries],
    truth: Option<PlotTruth>,
) -> Result<PathBuf, String> {
    let path = open(dir, file)?;
    let mut entries = series_entries(series);
    let truth_look = Look::Plain {
        colour: RGBColor(0, 0, 0),
        width: 2,
        dashed: true,
    };
    if let Some(t) = truth {
        entries.push((
            format!(
                "true lumped m_tp = {} kg, I_tp = {} kg·m²",
                fmt_sig(t.m_tp_kg),
                fmt_sig(t.i_tp_kgm2)
            ),
            truth_look,
        ));
    }
    let (root, plots, legend) = canvas(&path, title, 850, &entries)?;
    let (t0, t1) = time_range(series.iter().flat_map(|s| s.records.iter().map(|r| r.t_s)));
    let specs = [
        ("estimated m_tp (kg)", truth.map(|t| t.m_tp_kg)),
        ("estimated I_tp (kg·m²)", truth.map(|t| t.i_tp_kgm2)),
    ];
    for (k, (panel, (desc, true_value))) in plots.split_evenly((2, 1)).iter().zip(specs).enumerate()
    {
        let mut lines: Vec<StyledLine> = series
            .iter()
            .enumerate()
            .map(|(i, s)| StyledLine {
                look: Look::Series(series_style(i), i),
                points: series_points(s.records, |r| r.theta_hat[k]),
            })
            .collect();
        if let Some(v) = true_value {
            lines.push(StyledLine {
                look: truth_look,
                points: vec![(t0, v), (t1, v)],
            });
        }
        styled_time_panel(panel, &path, desc, &lines)?;
    }
    draw_legend_below(&legend, &entries, &path)?;
    present(&root, &path)
}

/// Widens whichever range has fewer units per pixel, about its middle, so that both axes
/// have the same scale.
fn equal_aspect(x: (f64, f64), y: (f64, f64), w_px: f64, h_px: f64) -> ((f64, f64), (f64, f64)) {
    let (sx, sy) = ((x.1 - x.0) / w_px, (y.1 - y.0) / h_px);
    if sx > sy {
        let mid = 0.5 * (y.0 + y.1);
        (x, (mid - 0.5 * sx * h_px, mid + 0.5 * sx * h_px))
    } else {
        let mid = 0.5 * (x.0 + x.1);
        ((mid - 0.5 * sy * w_px, mid + 0.5 * sy * w_px), y)
    }
}

const PLANE_LAYOUT: Layout = Layout {
    x_label: 62,
    y_label: 110,
};

/// One x–y panel with equal scales.
fn plane_panel(
    area: &Area<'_>,
    path: &Path,
    desc: (&str, &str),
    lines: &[StyledLine],
) -> Result<(), String> {
    let all = || lines.iter().flat_map(|l| l.points.iter());
    let x = padded_range(all().map(|p| p.0), 0.08);
    let y = padded_range(all().map(|p| p.1), 0.08);
    let (w, h) = PLANE_LAYOUT.plot_size(area);
    let (x, y) = equal_aspect(x, y, w, h);
    let mut chart = PLANE_LAYOUT.build(area, x, y, path)?;
    draw_mesh(&mut chart, path, Some(desc.0), desc.1, (10, 10))?;
    for l in lines {
        draw_styled(&mut chart, l, path)?;
    }
    Ok(())
}

fn desired_path(series: &[PlotSeries]) -> Vec<(f64, f64)> {
    series
        .first()
        .map(|s| {
            let pts: Vec<(f64, f64)> = s
                .records
                .iter()
                .map(|r| (r.pose_desired[0] * 1e3, r.pose_desired[1] * 1e3))
                .collect();
            stride(&pts, MAX_POINTS)
        })
        .unwrap_or_default()
}

const DESIRED_LOOK: Look = Look::Plain {
    colour: DESIRED_GREY,
    width: 8,
    dashed: false,
};

/// The x–y path (mm, equal scales): desired (wide grey, from the first series) and each
/// series' measured path, the legend below.
pub fn path_compared(
    dir: &Path,
    file: &str,
    title: &str,
    series: &[PlotSeries],
) -> Result<PathBuf, String> {
    let path = open(dir, file)?;
    let mut entries = vec![("desired".to_owned(), DESIRED_LOOK)];
    entries.extend(series_entries(series));
    let (root, plots, legend) = canvas(&path, title, 900, &entries)?;
    let mut lines = vec![StyledLine {
        look: DESIRED_LOOK,
        points: desired_path(series),
    }];
    lines.extend(series.iter().enumerate().map(|(i, s)| {
        let pts: Vec<(f64, f64)> = s
            .records
            .iter()
            .map(|r| (r.pose[0] * 1e3, r.pose[1] * 1e3))
            .collect();
        StyledLine {
            look: Look::Series(series_style(i), i),
            points: stride(&pts, MAX_POINTS),
        }
    }));
    plane_panel(&plots, &path, ("x (mm)", "y (mm)"), &lines)?;
    draw_legend_below(&legend, &entries, &path)?;
    present(&root, &path)
}

/// 1, 2 or 5 × 10ⁿ at or below `x` (≥ 1).
fn round_125(x: f64) -> f64 {
    if !(x.is_finite() && x >= 1.0) {
        return 1.0;
    }
    let p = 10f64.powf(x.log10().floor());
    let m = x / p;
    p * if m >= 5.0 {
        5.0
    } else if m >= 2.0 {
        2.0
    } else {
        1.0
    }
}

/// The magnification that makes the largest error about a tenth of the path's size.
pub fn error_magnification(series: &[PlotSeries]) -> f64 {
    let (mut max_e, mut lo, mut hi) = (0.0f64, [f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for r in series.iter().flat_map(|s| s.records.iter()) {
        let e = (r.pose_desired[0] - r.pose[0]).hypot(r.pose_desired[1] - r.pose[1]);
        if e.is_finite() {
            max_e = max_e.max(e);
        }
        for k in 0..2 {
            if r.pose_desired[k].is_finite() {
                lo[k] = lo[k].min(r.pose_desired[k]);
                hi[k] = hi[k].max(r.pose_desired[k]);
            }
        }
    }
    let size = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    if !(size.is_finite() && size > 0.0 && max_e > 0.0) {
        return 1.0;
    }
    round_125(0.1 * size / max_e)
}

/// The path error made visible: left, the desired path with each series' deviation from
/// it magnified ×k (k chosen so the largest error is about a tenth of the path, and in
/// the title); right, the error itself (e_x, e_y in mm, equal scales) for each series.
pub fn path_error_zoom(
    dir: &Path,
    file: &str,
    title: &str,
    series: &[PlotSeries],
) -> Result<PathBuf, String> {
    let path = open(dir, file)?;
    let k = error_magnification(series);
    let mut entries = vec![("desired".to_owned(), DESIRED_LOOK)];
    entries.extend(series_entries(series));
    let title = format!("{title} (left: errors ×{k}; right: errors in mm)");
    let (root, plots, legend) = canvas(&path, &title, 720, &entries)?;
    let (left, right) = plots.split_horizontally(FIG_W / 2);
    let mut magnified = vec![StyledLine {
        look: DESIRED_LOOK,
        points: desired_path(series),
    }];
    let mut errors = Vec::new();
    for (i, s) in series.iter().enumerate() {
        let look = Look::Series(series_style(i), i);
        let pts: Vec<(f64, f64)> = s
            .records
            .iter()
            .map(|r| {
                let d = [r.pose_desired[0] * 1e3, r.pose_desired[1] * 1e3];
                let e = [
                    (r.pose[0] - r.pose_desired[0]) * 1e3,
                    (r.pose[1] - r.pose_desired[1]) * 1e3,
                ];
                (d[0] + k * e[0], d[1] + k * e[1])
            })
            .collect();
        magnified.push(StyledLine {
            look,
            points: stride(&pts, MAX_POINTS),
        });
        let e: Vec<(f64, f64)> = s
            .records
            .iter()
            .map(|r| {
                (
                    (r.pose_desired[0] - r.pose[0]) * 1e3,
                    (r.pose_desired[1] - r.pose[1]) * 1e3,
                )
            })
            .collect();
        errors.push(StyledLine {
            look,
            points: stride(&e, MAX_POINTS),
        });
    }
    let x_desc = format!("x (mm); deviation from the desired path ×{k}");
    plane_panel(&left, &path, (&x_desc, "y (mm)"), &magnified)?;
    plane_panel(
        &right,
        &path,
        ("e_x = x_d − x (mm)", "e_y = y_d − y (mm)"),
        &errors,
    )?;
    draw_legend_below(&legend, &entries, &path)?;
    present(&root, &path)
}

/// Joint torques side by side: one panel per series (numbered as in the other figures),
/// τ1..τ4 in each, every panel on the same time and torque scales so magnitudes compare
/// at a glance; the joints' legend below.
pub fn torques_side_by_side(
    dir: &Path,
    file: &str,
    title: &str,
    series: &[PlotSeries],
) -> Result<PathBuf, String> {
    let path = open(dir, file)?;
    let joints: Vec<(String, Look)> = (0..4)
        .map(|j| {
            let mut st = series_style(j);
            st.marker = MARKERS[j];
            (format!("τ{} (N·m)", j + 1), Look::Series(st, j))
        })
        .collect();
    let n = series.len().max(1);
    let cols = (n as f64).sqrt().ceil().max(1.0) as usize;
    let rows = n.div_ceil(cols);
    let (root, plots, legend) = canvas(&path, title, 330 * rows as u32, &joints)?;
    let x = time_range(series.iter().flat_map(|s| s.records.iter().map(|r| r.t_s)));
    let y = padded_range(
        series
            .iter()
            .flat_map(|s| s.records.iter().flat_map(|r| r.tau_nm)),
        0.08,
    );
    let layout = Layout {
        x_label: 50,
        y_label: 80,
    };
    let cells = plots.split_evenly((rows, cols));
    for (i, (s, cell)) in series.iter().zip(cells.iter()).enumerate() {
        let (w, _) = cell.dim_in_pixel();
        let caption = fit_text(&format!("{}. {}", i + 1, s.label), w.saturating_sub(20));
        let cell = cell
            .titled(&caption, (FONT, LEGEND_PX))
            .map_err(on(&path))?;
        let mut chart = layout.build(&cell, x, y, &path)?;
        draw_mesh(&mut chart, &path, Some("time (s)"), "τ (N·m)", (6, 6))?;
        for (j, (_, look)) in joints.iter().enumerate() {
            let raw: Vec<(f64, f64)> = s.records.iter().map(|r| (r.t_s, r.tau_nm[j])).collect();
            let line = StyledLine {
                look: *look,
                points: decimate(&raw, MAX_POINTS / 4),
            };
            draw_styled(&mut chart, &line, &path)?;
        }
    }
    draw_legend_below(&legend, &joints, &path)?;
    present(&root, &path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualv_runtime::control::TelemetryRecord;

    #[test]
    fn twenty_series_never_look_alike() {
        let styles: Vec<SeriesStyle> = (0..20).map(series_style).collect();
        for (i, a) in styles.iter().enumerate() {
            for b in &styles[i + 1..] {
                assert_ne!(a, b);
            }
            if let Some(next) = styles.get(i + 1) {
                assert!(a.colour != next.colour && a.dash != next.dash && a.marker != next.marker);
            }
        }
    }

    #[test]
    fn the_legend_grows_with_the_labels_and_long_labels_are_cut() {
        let long =
            "2026-12-16T10-15-02Z-rise-adaptive-torque-soft (recorded, incomplete telemetry)";
        let twelve: Vec<&str> = vec![long; 12];
        let (cols, rows, cell) = legend_grid(&twelve, FIG_W);
        assert!(cols >= 1 && rows * cols >= 12, "{cols} × {rows}");
        assert!(legend_height(&twelve, FIG_W) > legend_height(&twelve[..2], FIG_W));
        let cut = fit_text(long, 200);
        assert!(cut.ends_with('…') && text_px(&cut) <= 200, "{cut}");
        assert_eq!(fit_text("short", 500), "short");
        let _ = cell;
    }

    #[test]
    fn the_magnification_makes_a_tenth_of_the_path() {
        let recs: Vec<TelemetryRecord> = (0..100)
            .map(|i| {
                let t = f64::from(i) * 0.0628;
                TelemetryRecord {
                    pose_desired: [0.08 * t.cos(), 0.08 * t.sin(), 0.0],
                    pose: [0.08 * t.cos() + 1e-4, 0.08 * t.sin(), 0.0],
                    ..TelemetryRecord::default()
                }
            })
            .collect();
        let s = [PlotSeries {
            label: "a".into(),
            records: &recs,
        }];
        // 0.16 m path, 0.1 mm error: 0.016 / 1e-4 = 160 → 100.
        assert_eq!(error_magnification(&s), 100.0);
        assert_eq!(round_125(499.0), 200.0);
        assert_eq!(round_125(0.3), 1.0);
    }

    /// Twelve runs of a 0.16 m square-ish path with errors of 0.02–0.2 mm, as `report`
    /// draws them. `$DUALV_PLOTS_DIR` keeps the PNGs to look at.
    #[test]
    fn twelve_runs_are_drawn_with_legends_outside() {
        let dir = std::env::var_os("DUALV_PLOTS_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| {
                std::env::temp_dir().join(format!("dualv-plots-many-{}", std::process::id()))
            });
        std::fs::create_dir_all(&dir).expect("dir");
        let runs: Vec<Vec<TelemetryRecord>> = (0..12)
            .map(|k| {
                let a = 2e-5 * (1.0 + k as f64);
                (0..4000)
                    .map(|i| {
                        let t = i as f64 * 1e-3;
                        let w = 2.0 * std::f64::consts::PI * t / 4.0;
                        let d = [0.08 * w.cos(), 0.08 * (2.0 * w).sin(), 0.05 * w.sin()];
                        TelemetryRecord {
                            t_s: t,
                            pose_desired: d,
                            pose: [
                                d[0] - a * (3.0 * w + k as f64).sin(),
                                d[1] - a * (5.0 * w).cos(),
                                d[2] - 1e-4 * a * w.sin(),
                            ],
                            tau_nm: [
                                (1.0 + 0.1 * k as f64) * w.sin(),
                                -(0.8 + 0.05 * k as f64) * w.cos(),
                                0.5 * (2.0 * w).sin(),
                                -0.4 * w.sin(),
                            ],
                            theta_hat: [1.8 * (1.0 - (-t * (1.0 + k as f64 * 0.1)).exp()), 0.0165],
                            ..TelemetryRecord::default()
                        }
                    })
                    .collect()
            })
            .collect();
        let labels: Vec<String> = (0..12)
            .map(|k| format!("2026-12-16T10-{k:02}-02Z-rise-adaptive-torque-soft (recorded)"))
            .collect();
        let series: Vec<PlotSeries> = runs
            .iter()
            .zip(&labels)
            .map(|(r, l)| PlotSeries {
                label: l.clone(),
                records: r,
            })
            .collect();
        let truth = Some(PlotTruth {
            m_tp_kg: 1.8,
            i_tp_kgm2: 0.0165,
        });
        let drawn = [
            errors_compared(
                &dir,
                "many-errors.png",
                "Cartesian errors, 12 runs",
                &series,
            ),
            estimates_compared(
                &dir,
                "many-estimates.png",
                "Estimates, 12 runs",
                &series,
                truth,
            ),
            path_compared(&dir, "many-path.png", "Path, 12 runs", &series),
            path_error_zoom(&dir, "many-path-error.png", "Path error, 12 runs", &series),
            torques_side_by_side(&dir, "many-torques.png", "Joint torques, 12 runs", &series),
            path_error_zoom(
                &dir,
                "one-path-error.png",
                "Path error, 1 run",
                &series[..1],
            ),
            torques_side_by_side(&dir, "none-torques.png", "no runs", &[]),
        ];
        for d in drawn {
            let p = d.expect("drawn");
            let bytes = std::fs::read(&p).expect("png");
            assert!(
                bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000,
                "{}",
                p.display()
            );
        }
        if std::env::var_os("DUALV_PLOTS_DIR").is_none() {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
}
