//! The figures of the fitting tools, drawn with the kit like every other figure:
//! `identify`'s residuals (measured left side of each equation, model, difference) and
//! `tune`'s convergence (every feasible evaluation and the best so far, log scale).

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::kit::{
    DESC_PX, DESIRED_GREY, FONT, LEGEND_PX, Line, MAX_POINTS, SIZE, SIZE_STACKED, TICK_PX, colour,
    decimate, draw_time_panel, on, open, present, titled,
};

/// One sample of the identification's trace: t (s), the measured left side and the
/// model's prediction of the three equations.
pub type ResidualSample = (f64, [f64; 3], [f64; 3]);

/// `file` in `dir`: for each of the three equations (x in N, y in N, θ in N·m) against
/// time, the measured left side, the model's prediction and the residual. `trace` holds
/// (t_s, measured, model) per sample.
pub fn residuals(
    dir: &Path,
    file: &str,
    title: &str,
    trace: &[ResidualSample],
) -> Result<PathBuf, String> {
    let path = open(dir, file)?;
    let root = BitMapBackend::new(&path, SIZE_STACKED).into_drawing_area();
    let body = titled(&root, title, &path)?;
    let labels = ["x equation (N)", "y equation (N)", "θ equation (N·m)"];
    for (c, panel) in body.split_evenly((3, 1)).iter().enumerate() {
        let points = |f: &dyn Fn(&ResidualSample) -> f64| {
            let raw: Vec<(f64, f64)> = trace.iter().map(|p| (p.0, f(p))).collect();
            decimate(&raw, MAX_POINTS)
        };
        let line = |label: &str, colour, points| Line {
            label: label.to_owned(),
            colour,
            points,
            dashed: false,
        };
        let lines = [
            line("measured", DESIRED_GREY, points(&|p| p.1[c])),
            line("model", colour(0), points(&|p| p.2[c])),
            line("residual", colour(1), points(&|p| p.1[c] - p.2[c])),
        ];
        draw_time_panel(panel, &path, labels[c], &lines, true)?;
    }
    present(&root, &path)
}

/// `file` in `dir`: the objective of every feasible evaluation (dots) and the best
/// feasible so far (line), against the evaluation's index, on a log scale from the best
/// value to `hi` (points above are left out). `evaluations` bounds the x axis.
pub fn convergence(
    dir: &Path,
    file: &str,
    title: &str,
    evaluations: usize,
    feasible: &[(f64, f64)],
    best: &[(f64, f64)],
) -> Result<PathBuf, String> {
    let path = open(dir, file)?;
    let ys: Vec<f64> = best.iter().map(|p| p.1).filter(|v| *v > 0.0).collect();
    let lo = ys.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ys.first().map_or(1.0, |v| v * 2.0).max(1.0);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo * 0.8, hi)
    } else {
        (0.01, 2.0)
    };
    let root = BitMapBackend::new(&path, SIZE).into_drawing_area();
    let body = titled(&root, title, &path)?;
    let mut chart = ChartBuilder::on(&body)
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(100)
        .build_cartesian_2d(0.0..(evaluations.max(2) as f64), (lo..hi).log_scale())
        .map_err(on(&path))?;
    chart
        .configure_mesh()
        .x_desc("evaluation")
        .y_desc("objective (reference set = 1, log scale)")
        .label_style((FONT, TICK_PX))
        .axis_desc_style((FONT, DESC_PX))
        .draw()
        .map_err(on(&path))?;
    let grey = DESIRED_GREY;
    chart
        .draw_series(
            feasible
                .iter()
                .filter(|p| p.1 <= hi && p.1 >= lo)
                .map(|p| Circle::new(*p, 3, grey.filled())),
        )
        .map_err(on(&path))?
        .label("feasible evaluation")
        .legend(move |(x, y)| Circle::new((x + 10, y), 3, grey.filled()));
    let blue = colour(0);
    chart
        .draw_series(LineSeries::new(best.iter().copied(), blue.stroke_width(3)))
        .map_err(on(&path))?
        .label("best feasible so far")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 32, y)], blue.stroke_width(3)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font((FONT, LEGEND_PX))
        .draw()
        .map_err(on(&path))?;
    drop(chart);
    present(&root, &path)
}
