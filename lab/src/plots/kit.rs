//! The drawing kit of every figure: the embedded font, sizes and palette, the data's ranges
//! and decimation, tick labels, the layout of panels, legend placement where no line runs,
//! and the time-series panel.

use std::fmt::Display;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use dualv_runtime::control::TelemetryRecord;

/// One line family on a figure: a control law's run.
#[derive(Debug, Clone)]
pub struct PlotSeries<'a> {
    /// Legend text, e.g. "RISE".
    pub label: String,
    pub records: &'a [TelemetryRecord],
}

/// True lumped parameters, drawn as dashed horizontal lines on the estimate figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlotTruth {
    pub m_tp_kg: f64,
    pub i_tp_kgm2: f64,
}

/// Size of single-panel and two-panel figures.
pub(super) const SIZE: (u32, u32) = (1200, 900);
/// Size of figures with three or four stacked panels.
pub(super) const SIZE_STACKED: (u32, u32) = (1200, 1200);
/// At most this many points are drawn per line (min/max decimation keeps the peaks).
pub(super) const MAX_POINTS: usize = 4000;

pub(super) const FONT: &str = "sans-serif";
pub(super) const TITLE_PX: u32 = 34;
pub(super) const DESC_PX: u32 = 24;
pub(super) const TICK_PX: u32 = 20;
pub(super) const LEGEND_PX: u32 = 20;
/// Legend box: inner margin and the width of the line sample before each label.
pub(super) const LEGEND_MARGIN: u32 = 10;
pub(super) const LEGEND_SWATCH: u32 = 42;

pub(super) const GRID_LIGHT: RGBColor = RGBColor(238, 238, 238);
pub(super) const GRID_BOLD: RGBColor = RGBColor(205, 205, 205);
pub(super) const DESIRED_GREY: RGBColor = RGBColor(170, 170, 170);

/// Distinct line colours (the Tableau 10 palette), in series order.
pub(super) const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

pub(super) fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

pub(super) static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
pub(super) static FONT_STATE: OnceLock<Result<(), String>> = OnceLock::new();

/// Registers the embedded font once per process, under every family name plotters or
/// this module asks for (plotters' own defaults use "sans-serif"). Every offline figure
/// (`identify`'s and `tune`'s too) draws through it, so the font is embedded once.
pub(crate) fn ensure_font() -> Result<(), String> {
    FONT_STATE
        .get_or_init(|| {
            for family in ["sans-serif", "serif", "monospace"] {
                register_font(family, FontStyle::Normal, FONT_BYTES)
                    .map_err(|_| "the embedded DejaVuSans.ttf is not a valid font".to_string())?;
            }
            Ok(())
        })
        .clone()
}

pub(super) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
pub(super) type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Turns any drawing error into a message naming the file.
pub(super) fn on<E: Display>(path: &Path) -> impl Fn(E) -> String + '_ {
    move |e| format!("plot {}: {e}", path.display())
}

/// Checks `dir` and `file` and registers the font; returns the file's path.
pub(crate) fn open(dir: &Path, file: &str) -> Result<PathBuf, String> {
    let path = dir.join(file);
    if file.is_empty() || Path::new(file).file_name().is_none() {
        return Err(format!("plot {}: not a file name", path.display()));
    }
    if !dir.is_dir() {
        return Err(format!(
            "plot {}: {} is not a directory",
            path.display(),
            dir.display()
        ));
    }
    ensure_font().map_err(|e| format!("plot {}: {e}", path.display()))?;
    Ok(path)
}

/// Paints the canvas white, draws the title and returns the area below it.
pub(super) fn titled<'a>(root: &Area<'a>, title: &str, path: &Path) -> Result<Area<'a>, String> {
    root.fill(&WHITE).map_err(on(path))?;
    root.titled(title, (FONT, TITLE_PX)).map_err(on(path))
}

/// One figure: `file` in `dir` checked, a canvas of `size` with `title`, `draw` on the
/// area below the title (given the file's path for its errors), then written.
pub(super) fn figure(
    dir: &Path,
    file: &str,
    size: (u32, u32),
    title: &str,
    draw: impl FnOnce(&Area<'_>, &Path) -> Result<(), String>,
) -> Result<PathBuf, String> {
    let path = open(dir, file)?;
    let root = BitMapBackend::new(&path, size).into_drawing_area();
    let body = titled(&root, title, &path)?;
    draw(&body, &path)?;
    present(&root, &path)
}

pub(super) fn present(root: &Area<'_>, path: &Path) -> Result<PathBuf, String> {
    root.present().map_err(on(path))?;
    Ok(path.to_path_buf())
}

// ---------------------------------------------------------------------------------------
// Data helpers

pub(super) fn finite(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect()
}

/// Keeps at most `max` points of a time series: the first and last, and in each of
/// about `max / 2` buckets its minimum and maximum (in time order), so peaks survive.
/// Non-finite points are dropped.
pub(super) fn decimate(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    let pts = finite(points);
    if pts.len() <= max || max < 4 {
        return pts;
    }
    let buckets = (max - 2) / 2;
    let per = pts.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(max);
    out.push(pts[0]);
    for (ci, chunk) in pts.chunks(per).enumerate() {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        if !(ci == 0 && a == 0) {
            out.push(chunk[a]);
        }
        if b != a {
            out.push(chunk[b]);
        }
    }
    if let Some(&last) = pts.last()
        && out.last() != Some(&last)
    {
        out.push(last);
    }
    out
}

/// Keeps at most `max` points of a path by taking every k-th (and the last).
pub(super) fn stride(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    let pts = finite(points);
    if pts.len() <= max || max < 2 {
        return pts;
    }
    let step = pts.len().div_ceil(max - 1);
    let mut out: Vec<(f64, f64)> = pts.iter().copied().step_by(step).collect();
    if let Some(&last) = pts.last()
        && out.last() != Some(&last)
    {
        out.push(last);
    }
    out
}

/// A padded, never-empty range covering the finite `values`.
pub(super) fn padded_range(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    let scale = lo.abs().max(hi.abs());
    if span == 0.0 || span <= scale * 1e-9 {
        let half = if scale > 0.0 { scale * 0.05 } else { 1.0 };
        return (lo - half, hi + half);
    }
    (lo - pad * span, hi + pad * span)
}

/// The time axis: first to last finite time, one second long when there is only one.
pub(super) fn time_range(times: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for t in times.filter(|t| t.is_finite()) {
        lo = lo.min(t);
        hi = hi.max(t);
    }
    if !lo.is_finite() {
        (0.0, 1.0)
    } else if hi > lo {
        (lo, hi)
    } else {
        (lo, lo + 1.0)
    }
}

/// Decimals for ticks when about `n` of them cover `span` (one spare; zeros are trimmed).
pub(super) fn tick_decimals(span: f64, n: usize) -> usize {
    if !(span.is_finite() && span > 0.0) || n == 0 {
        return 1;
    }
    let step = span / n as f64;
    (-(step.log10().floor()) + 1.0).clamp(0.0, 12.0) as usize
}

/// Formats a tick value: plain decimals with trailing zeros trimmed, scientific when
/// more than 7 decimals would be needed.
pub(super) fn fmt_tick(v: f64, decimals: usize) -> String {
    let tiny = 10f64.powi(-(decimals as i32) - 2);
    if v.abs() < tiny {
        return "0".to_string();
    }
    if decimals > 7 {
        return format!("{v:.2e}");
    }
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Four significant digits, no exponent for ordinary magnitudes.
pub(super) fn fmt_sig(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let mag = v.abs().log10().floor() as i32;
    if !(-4..6).contains(&mag) {
        return format!("{v:.3e}");
    }
    let decimals = (3 - mag).max(0) as usize;
    format!("{v:.decimals$}")
}

// ---------------------------------------------------------------------------------------
// Layout and legends

/// Margins and label areas of one chart, shared by the builder and the legend placement
/// (which needs the plotting area's size before anything is drawn).
#[derive(Debug, Clone, Copy)]
pub(super) struct Layout {
    pub(super) x_label: u32,
    pub(super) y_label: u32,
}

pub(super) const M_TOP: u32 = 14;
pub(super) const M_BOTTOM: u32 = 8;
pub(super) const M_LEFT: u32 = 12;
pub(super) const M_RIGHT: u32 = 30;

impl Layout {
    pub(super) fn build<'a, 'b>(
        &self,
        area: &'a Area<'b>,
        x: (f64, f64),
        y: (f64, f64),
        path: &Path,
    ) -> Result<Chart<'a, 'b>, String> {
        ChartBuilder::on(area)
            .margin_top(M_TOP)
            .margin_bottom(M_BOTTOM)
            .margin_left(M_LEFT)
            .margin_right(M_RIGHT)
            .x_label_area_size(self.x_label)
            .y_label_area_size(self.y_label)
            .build_cartesian_2d(x.0..x.1, y.0..y.1)
            .map_err(on(path))
    }

    /// Plotting area (w, h) in pixels.
    pub(super) fn plot_size(&self, area: &Area<'_>) -> (f64, f64) {
        let (w, h) = area.dim_in_pixel();
        let w = w.saturating_sub(M_LEFT + M_RIGHT + self.y_label).max(1);
        let h = h.saturating_sub(M_TOP + M_BOTTOM + self.x_label).max(1);
        (f64::from(w), f64::from(h))
    }
}

/// Data → pixel mapping of a plotting area (origin top left).
#[derive(Debug, Clone, Copy)]
pub(super) struct Frame {
    pub(super) w: f64,
    pub(super) h: f64,
    pub(super) x: (f64, f64),
    pub(super) y: (f64, f64),
}

impl Frame {
    pub(super) fn px(&self, (x, y): (f64, f64)) -> (f64, f64) {
        (
            (x - self.x.0) / (self.x.1 - self.x.0) * self.w,
            (self.y.1 - y) / (self.y.1 - self.y.0) * self.h,
        )
    }
}

/// Pixel rectangle [x0, y0, x1, y1].
pub(super) type Rect = [f64; 4];

/// Legend box (w, h) in pixels for these labels.
pub(super) fn legend_size(
    area: &Area<'_>,
    labels: &[&str],
    path: &Path,
) -> Result<(f64, f64), String> {
    let style = TextStyle::from((FONT, LEGEND_PX).into_font());
    let mut text_w = 0u32;
    for l in labels {
        let (w, _) = area.estimate_text_size(l, &style).map_err(on(path))?;
        text_w = text_w.max(w);
    }
    let w = f64::from(text_w + LEGEND_SWATCH + 2 * LEGEND_MARGIN);
    let h = labels.len() as f64 * f64::from(LEGEND_PX) * 1.25 + f64::from(2 * LEGEND_MARGIN) + 4.0;
    Ok((w, h))
}

/// The corner for a legend box of `size` where no obstacle is, or, when all four are
/// taken, the upper right with `y.1` raised so the data leave a free band for it.
pub(super) fn place_legend(
    plot: (f64, f64),
    x: (f64, f64),
    y: (f64, f64),
    size: (f64, f64),
    obstacles: impl Fn(&Frame) -> Vec<Rect>,
) -> (SeriesLabelPosition, f64) {
    let (w, h) = plot;
    let (lw, lh) = size;
    let frame = Frame { w, h, x, y };
    let obs = obstacles(&frame);
    let pad = 6.0;
    let candidates = [
        (SeriesLabelPosition::UpperRight, w - lw - 5.0, 5.0),
        (SeriesLabelPosition::UpperLeft, 5.0, 5.0),
        (SeriesLabelPosition::LowerRight, w - lw - 5.0, h - lh - 5.0),
        (SeriesLabelPosition::LowerLeft, 5.0, h - lh - 5.0),
    ];
    if lw + 10.0 < w && lh + 10.0 < h {
        for (pos, bx, by) in candidates {
            let (bx0, by0, bx1, by1) = (bx - pad, by - pad, bx + lw + pad, by + lh + pad);
            let hit = obs
                .iter()
                .any(|r| r[0] <= bx1 && r[2] >= bx0 && r[1] <= by1 && r[3] >= by0);
            if !hit {
                return (pos, y.1);
            }
        }
    }
    // Raise the top so that everything up to the old top sits below the band.
    let band = (lh + 15.0).min(0.6 * h);
    let y1 = y.0 + (y.1 - y.0) * h / (h - band);
    (SeriesLabelPosition::UpperRight, y1)
}

/// Pixel points along the lines, at most ~3 px apart, as degenerate rectangles.
pub(super) fn line_obstacles(lines: &[Line], f: &Frame) -> Vec<Rect> {
    let mut out = Vec::new();
    for line in lines {
        let mut prev: Option<(f64, f64)> = None;
        for &p in &line.points {
            let (px, py) = f.px(p);
            if let Some((qx, qy)) = prev {
                let d = ((px - qx).powi(2) + (py - qy).powi(2)).sqrt();
                let steps = (d / 3.0).ceil().min(2000.0) as usize;
                for k in 1..steps {
                    let s = k as f64 / steps as f64;
                    let (sx, sy) = (qx + s * (px - qx), qy + s * (py - qy));
                    out.push([sx, sy, sx, sy]);
                }
            }
            out.push([px, py, px, py]);
            prev = Some((px, py));
        }
    }
    out
}

pub(super) fn draw_legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    pos: SeriesLabelPosition,
    path: &Path,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(pos)
        .margin(LEGEND_MARGIN)
        .legend_area_size(LEGEND_SWATCH)
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(120, 120, 120))
        .label_font((FONT, LEGEND_PX))
        .draw()
        .map_err(on(path))
}

pub(super) fn draw_mesh(
    chart: &mut Chart<'_, '_>,
    path: &Path,
    x_desc: Option<&str>,
    y_desc: &str,
    labels: (usize, usize),
) -> Result<(), String> {
    let (x, y) = (chart.x_range(), chart.y_range());
    let x_dec = tick_decimals(x.end - x.start, labels.0);
    let y_dec = tick_decimals(y.end - y.start, labels.1);
    let mut mesh = chart.configure_mesh();
    if let Some(d) = x_desc {
        mesh.x_desc(d);
    }
    mesh.y_desc(y_desc)
        .x_labels(labels.0)
        .y_labels(labels.1)
        .x_label_formatter(&|v| fmt_tick(*v, x_dec))
        .y_label_formatter(&|v| fmt_tick(*v, y_dec))
        .label_style((FONT, TICK_PX))
        .axis_desc_style((FONT, DESC_PX))
        .light_line_style(GRID_LIGHT)
        .bold_line_style(GRID_BOLD)
        .draw()
        .map_err(on(path))
}

// ---------------------------------------------------------------------------------------
// Time-series panels

#[derive(Debug, Clone)]
pub(super) struct Line {
    pub(super) label: String,
    pub(super) colour: RGBColor,
    pub(super) points: Vec<(f64, f64)>,
    pub(super) dashed: bool,
}

/// One solid line per item, coloured in order; `f` gives each its label and points.
pub(super) fn lines_of<T>(items: &[T], f: impl Fn(&T) -> (String, Vec<(f64, f64)>)) -> Vec<Line> {
    items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            let (label, points) = f(item);
            Line::solid(label, colour(i), points)
        })
        .collect()
}

impl Line {
    /// A solid line.
    pub(super) fn solid(label: String, colour: RGBColor, points: Vec<(f64, f64)>) -> Self {
        Self {
            label,
            colour,
            points,
            dashed: false,
        }
    }
}

pub(super) const TIME_LAYOUT: Layout = Layout {
    x_label: 62,
    y_label: 120,
};

/// Draws one line with its legend entry.
pub(super) fn draw_line<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    line: &Line,
    path: &Path,
) -> Result<(), String> {
    let c = line.colour;
    let style = c.stroke_width(2);
    if line.dashed {
        chart
            .draw_series(DashedLineSeries::new(
                line.points.iter().copied(),
                12,
                8,
                style,
            ))
            .map_err(on(path))?
            .label(line.label.clone())
            .legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (12, 0)], c.stroke_width(3))
                    + PathElement::new(vec![(20, 0), (32, 0)], c.stroke_width(3))
            });
    } else {
        chart
            .draw_series(LineSeries::new(line.points.iter().copied(), style))
            .map_err(on(path))?
            .label(line.label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 32, y)], c.stroke_width(3)));
    }
    Ok(())
}

/// One panel: the lines against time, both axes described, a legend when `legend`.
pub(super) fn draw_time_panel(
    area: &Area<'_>,
    path: &Path,
    y_desc: &str,
    lines: &[Line],
    legend: bool,
) -> Result<(), String> {
    let x = time_range(lines.iter().flat_map(|l| l.points.iter().map(|p| p.0)));
    let mut y = padded_range(
        lines.iter().flat_map(|l| l.points.iter().map(|p| p.1)),
        0.08,
    );
    let mut pos = SeriesLabelPosition::UpperRight;
    let legend = legend && !lines.is_empty();
    if legend {
        let labels: Vec<&str> = lines.iter().map(|l| l.label.as_str()).collect();
        let size = legend_size(area, &labels, path)?;
        (pos, y.1) = place_legend(TIME_LAYOUT.plot_size(area), x, y, size, |f| {
            line_obstacles(lines, f)
        });
    }
    let mut chart = TIME_LAYOUT.build(area, x, y, path)?;
    draw_mesh(&mut chart, path, Some("time (s)"), y_desc, (12, 7))?;
    for line in lines {
        draw_line(&mut chart, line, path)?;
    }
    if legend {
        draw_legend(&mut chart, pos, path)?;
    }
    Ok(())
}

pub(super) fn series_points(
    records: &[TelemetryRecord],
    f: impl Fn(&TelemetryRecord) -> f64,
) -> Vec<(f64, f64)> {
    let raw: Vec<(f64, f64)> = records.iter().map(|r| (r.t_s, f(r))).collect();
    decimate(&raw, MAX_POINTS)
}
