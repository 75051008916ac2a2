//! `dualvd identify`: batch least-squares identification of the Dual-V's dynamic
//! parameters from logged runs (docs/identification.md).
//!
//! [`regressor`] writes the dynamics linear in the parameters, [`filter`] smooths and
//! differentiates without phase, [`lsq`] solves with standard errors and conditioning,
//! [`telemetry`] reads the runs and [`output`] writes `identify.json`, `model.toml`,
//! `report.md` and `residual.png`. [`identify`] is the pure pipeline between them.

pub mod filter;
pub mod lsq;
pub mod output;
pub mod regressor;
pub mod telemetry;

use std::path::PathBuf;

use dualv_config::Config;
use dualv_controller::Kinematics;
use dualv_controller::kinematics::Joints;
use nalgebra::{DMatrix, DVector, Vector3};

use filter::Biquad;
use regressor::{JointSample, ModelChoices, PARAMS};
pub use telemetry::{Run, read_run};

/// The method's settings (command-line flags; defaults from the configuration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    /// Cut-off of the zero-phase Butterworth (Hz).
    pub cutoff_hz: f64,
    /// The control period (s): the actuation delay is counted in it.
    pub control_period_s: f64,
    /// Control periods between a command and its effect.
    pub delay_periods: f64,
    /// The drives saturate here (N·m); rows near saturation are left out.
    pub torque_limit_nm: f64,
    pub choices: ModelChoices,
    /// At most this many regression samples per second (decimation after smoothing).
    pub max_row_rate_hz: f64,
    /// A parameter whose standard error exceeds this fraction of its value is reported
    /// as not identifiable.
    pub max_relative_std_error: f64,
    /// A parameter whose share of the fit is below this multiple of the residual (RMS,
    /// weighted rows) is reported as not identifiable: the standard errors assume the
    /// residual is noise, which fails when the unmodelled error is as large as the effect.
    pub min_excitation: f64,
    /// Directions with `σ / σ_max` below this (column-scaled regressor) are not solved.
    pub rank_tolerance: f64,
}

impl Settings {
    /// Defaults from a configuration: delay, smoothing ε and cogging N from `[plant]`,
    /// the saturation from `[limits]`, ΔI from `[model]` and `[geometry]`.
    pub fn from_config(cfg: &Config) -> Self {
        let model = cfg.nominal_model();
        Self {
            cutoff_hz: 25.0,
            control_period_s: 1.0 / cfg.control.rate_hz,
            delay_periods: f64::from(cfg.plant.actuation_delay_periods),
            torque_limit_nm: cfg.limits.torque_nm,
            choices: ModelChoices {
                coulomb_smoothing_rad_s: cfg.plant.coulomb_smoothing_rad_s,
                cogging_periods_per_rev: f64::from(cfg.plant.cogging_periods_per_rev),
                coupler_delta_inertia_kgm2: dualv_controller::dynamics::coupler_inertia_correction(
                    &model,
                    cfg.geometry.coupler_length_m,
                ),
            },
            max_row_rate_hz: 1000.0,
            max_relative_std_error: 0.30,
            min_excitation: 0.5,
            rank_tolerance: 1e-6,
        }
    }

    /// The time by which the torque column is shifted: the delay plus half a period
    /// (a command held over one period acts, on average, half a period after it starts).
    pub fn torque_shift_s(&self) -> f64 {
        (self.delay_periods + 0.5) * self.control_period_s
    }

    /// Seconds trimmed at each end of every stretch (filter edge transients).
    pub fn trim_s(&self) -> f64 {
        3.0 / self.cutoff_hz
    }
}

/// One reported quantity.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    pub name: String,
    pub unit: &'static str,
    /// `None`: not identifiable (see `reason`).
    pub value: Option<f64>,
    pub std_error: Option<f64>,
    pub reason: Option<String>,
    /// The least-squares number even when it is not reported (for the curious; never
    /// written as the value).
    pub raw_value: f64,
    /// RMS of this parameter's share of the fitted (weighted) left side over the RMS of
    /// the weighted residual: how far above the model error its effect stands.
    pub excitation: f64,
}

/// What each run contributed.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub dir: PathBuf,
    pub rows_logged: usize,
    pub sample_period_s: f64,
    pub duration_s: f64,
    pub stretches: usize,
    pub samples_used: usize,
    pub saturated_samples: usize,
    pub faulted_samples: usize,
    pub truth: Option<telemetry::SimulatedTruth>,
    pub simulated: bool,
}

/// The identification's result.
#[derive(Debug, Clone)]
pub struct Identification {
    pub settings: Settings,
    pub runs: Vec<RunSummary>,
    /// The regression parameters (in [`regressor`] order) and the derived cogging
    /// amplitude and phase per joint.
    pub estimates: Vec<Estimate>,
    pub condition_number: f64,
    pub singular_values: Vec<f64>,
    /// RMS of the residual per equation (x: N, y: N, θ: N·m).
    pub residual_rms: [f64; 3],
    /// RMS of the left side per equation (the same units): the size of what was fitted.
    pub measured_rms: [f64; 3],
    /// Factor applied to `s² (AᵀA)⁻¹` for the residuals' correlation (≥ 1).
    pub std_error_inflation: f64,
    pub row_rate_hz: f64,
    pub samples: usize,
    /// For the figure: time (s, of the first run), measured left side, model prediction.
    pub trace: Vec<(f64, [f64; 3], [f64; 3])>,
}

impl Identification {
    pub fn estimate(&self, name: &str) -> Option<&Estimate> {
        self.estimates.iter().find(|e| e.name == name)
    }
}

/// Regression samples of one stretch.
struct Stretch {
    t_s: Vec<f64>,
    a: Vec<regressor::Rows>,
    b: Vec<Vector3<f64>>,
}

/// Smooth, shift, decimate and build the rows of one contiguous stretch `[s, e)`.
fn stretch_rows(
    kin: &Kinematics,
    settings: &Settings,
    run: &Run,
    (s, e): (usize, usize),
    saturated: &[bool],
) -> Result<Stretch, String> {
    let fs = 1.0 / run.period_s;
    let n = e - s;
    let lowpass = Biquad::butterworth_lowpass(settings.cutoff_hz, fs).ok_or_else(|| {
        format!(
            "--cutoff-hz {} must be below half the sample rate of {} ({:.1} Hz)",
            settings.cutoff_hz,
            run.dir.display(),
            fs / 2.0
        )
    })?;
    let pad = (3.0 * fs / settings.cutoff_hz).ceil() as usize;
    let smooth = |f: &dyn Fn(usize) -> f64| -> Vec<f64> {
        let x: Vec<f64> = (s..e).map(f).collect();
        filter::filtfilt(&lowpass, &x, pad)
    };
    let limit = settings.torque_limit_nm;
    let q_f: Vec<Vec<f64>> = (0..4).map(|i| smooth(&|k| run.q_rad[k][i])).collect();
    let tau_f: Vec<Vec<f64>> = (0..4)
        .map(|i| smooth(&|k| run.tau_nm[k][i].clamp(-limit, limit)))
        .collect();
    let shift = settings.torque_shift_s() / run.period_s;
    let step = ((fs / settings.max_row_rate_hz).floor() as usize).max(1);
    let fs_dec = fs / step as f64;
    let idx: Vec<usize> = (0..n).step_by(step).collect();
    let m = idx.len();
    let q_dec: Vec<Vec<f64>> = q_f
        .iter()
        .map(|x| idx.iter().map(|&k| x[k]).collect())
        .collect();
    let derivs: Vec<(Vec<f64>, Vec<f64>)> = q_dec
        .iter()
        .map(|x| filter::derivatives(x, 1.0 / fs_dec))
        .collect();
    let mut a = Vec::with_capacity(m);
    let mut b = Vec::with_capacity(m);
    for (j, &k) in idx.iter().enumerate() {
        let sample = JointSample {
            q: Joints::from_fn(|i, _| q_dec[i][j]),
            q_dot: Joints::from_fn(|i, _| derivs[i].0[j]),
            q_ddot: Joints::from_fn(|i, _| derivs[i].1[j]),
        };
        let (rows, known, jm_t) =
            regressor::rows(kin, &settings.choices, &sample).map_err(|err| {
                format!(
                    "{}: kinematics at t = {:.4} s: {err}",
                    run.dir.display(),
                    run.t_s[s + k]
                )
            })?;
        // The torque acting at this sample was commanded `shift` samples earlier.
        let tau = Joints::from_fn(|i, _| filter::interpolate(&tau_f[i], k as f64 - shift));
        a.push(rows);
        b.push(jm_t * tau - known);
    }
    // Parallel filtering: the same zero-phase low-pass on every regressor entry and on the
    // left side, so that what the first filter smoothed in the torque (the Coulomb steps
    // at velocity reversals) is smoothed the same way in the regressor built from it.
    let lowpass_dec = Biquad::butterworth_lowpass(settings.cutoff_hz, fs_dec).ok_or_else(|| {
        format!(
            "--cutoff-hz {} must be below half the row rate {:.1} Hz",
            settings.cutoff_hz,
            fs_dec / 2.0
        )
    })?;
    let pad_dec = (3.0 * fs_dec / settings.cutoff_hz).ceil() as usize;
    for r in 0..3 {
        for c in 0..PARAMS {
            let x: Vec<f64> = a.iter().map(|rows| rows[(r, c)]).collect();
            for (rows, v) in a
                .iter_mut()
                .zip(filter::filtfilt(&lowpass_dec, &x, pad_dec))
            {
                rows[(r, c)] = v;
            }
        }
        let x: Vec<f64> = b.iter().map(|v| v[r]).collect();
        for (v, f) in b
            .iter_mut()
            .zip(filter::filtfilt(&lowpass_dec, &x, pad_dec))
        {
            v[r] = f;
        }
    }
    // Trim the ends and leave out rows within the trim time of a saturated command.
    let trim = (settings.trim_s() * fs_dec).ceil() as usize;
    let trim_raw = (settings.trim_s() * fs).ceil() as usize;
    let mut near_saturation = vec![false; n];
    for k in (0..n).filter(|&k| saturated[s + k]) {
        for flag in &mut near_saturation[k.saturating_sub(trim_raw)..(k + trim_raw + 1).min(n)] {
            *flag = true;
        }
    }
    let mut out = Stretch {
        t_s: Vec::new(),
        a: Vec::new(),
        b: Vec::new(),
    };
    for (j, &k) in idx.iter().enumerate() {
        if j < trim || j + trim >= m || near_saturation[k] {
            continue;
        }
        out.t_s.push(run.t_s[s + k]);
        out.a.push(a[j]);
        out.b.push(b[j]);
    }
    Ok(out)
}

/// Runs identified together must come from one plant: a fit over two plants is an
/// average of neither. Refused are a simulated run beside one not marked simulated (the
/// model of a robot is not fitted to a simulation of it), and two simulated runs whose
/// `metrics.json` gives different plate truths (the nominal and the payload scenario).
/// Only simulated runs' truths are compared: a real robot's experiment also writes
/// `m_tp_true_lumped`, but there it is a reference taken from the configuration.
fn check_one_plant(runs: &[Run]) -> Result<(), String> {
    let first = &runs[0];
    for run in &runs[1..] {
        if run.simulated != first.simulated {
            let (sim, real) = if first.simulated {
                (first, run)
            } else {
                (run, first)
            };
            return Err(format!(
                "{} is a run on the simulated plant but {} is not marked simulated (its metrics.json does not say so, or it has none): identify runs of one plant together",
                sim.dir.display(),
                real.dir.display()
            ));
        }
    }
    let with_truth: Vec<(&Run, telemetry::SimulatedTruth)> = runs
        .iter()
        .filter(|r| r.simulated)
        .filter_map(|r| r.truth.map(|t| (r, t)))
        .collect();
    let Some(&(reference, a)) = with_truth.first() else {
        return Ok(());
    };
    let differs = |x: f64, y: f64| (x - y).abs() > 1e-9 * x.abs().max(y.abs());
    for &(run, b) in &with_truth[1..] {
        if differs(a.m_tp_kg, b.m_tp_kg) || differs(a.i_tp_kgm2, b.i_tp_kgm2) {
            return Err(format!(
                "{} and {} were simulated on different plants (lumped plate m_tp {} / {} kg, I_tp {} / {} kg·m², from their metrics.json): identify runs of one plant together",
                reference.dir.display(),
                run.dir.display(),
                a.m_tp_kg,
                b.m_tp_kg,
                a.i_tp_kgm2,
                b.i_tp_kgm2
            ));
        }
    }
    Ok(())
}

/// Identify from runs already read. Pure: no files.
pub fn identify(
    kin: &Kinematics,
    settings: &Settings,
    runs: &[Run],
) -> Result<Identification, String> {
    let period = check_runs(settings, runs)?;
    let (summaries, stretches) = collect_stretches(kin, settings, runs, period)?;
    let samples: usize = stretches.iter().map(|s| s.a.len()).sum();
    let row_rate_hz = (1.0 / period) / ((1.0 / period / settings.max_row_rate_hz).floor()).max(1.0);
    check_enough_samples(settings, &summaries, samples, row_rate_hz)?;
    let (a, b) = stack_equations(&stretches, samples);
    let (fit, aw) = weighted_fit(settings, &a, &b, samples)?;
    let max_lag = (20.0 * row_rate_hz / settings.cutoff_hz).ceil() as usize;
    let inflation = (0..3)
        .map(|c| {
            let x: Vec<f64> = (0..samples).map(|k| fit.residual[3 * k + c]).collect();
            lsq::integrated_autocorrelation(&x, max_lag)
        })
        .fold(1.0, f64::max);
    let cov = &fit.covariance * inflation;
    let residual = &b - &a * &fit.theta;
    let residual_rms = std::array::from_fn(|c| equation_rms(&residual, c, samples));
    let measured_rms = std::array::from_fn(|c| equation_rms(&b, c, samples));
    let estimates = judge(settings, &fit, &cov, &aw);
    let prediction = &a * &fit.theta;
    let trace = first_run_trace(&stretches, summaries[0].stretches, &b, &prediction);
    Ok(Identification {
        settings: *settings,
        runs: summaries,
        estimates,
        condition_number: fit.condition_number,
        singular_values: fit.singular_values.clone(),
        residual_rms,
        measured_rms,
        std_error_inflation: inflation,
        row_rate_hz,
        samples,
        trace,
    })
}

/// The runs and settings fit together: at least one run, a usable cut-off, one sample
/// period (returned, s) and one plant.
fn check_runs(settings: &Settings, runs: &[Run]) -> Result<f64, String> {
    if runs.is_empty() {
        return Err("identify needs at least one RUN_DIR".into());
    }
    if !(settings.cutoff_hz > 0.0 && settings.cutoff_hz.is_finite()) {
        return Err(format!(
            "--cutoff-hz must be > 0, got {}",
            settings.cutoff_hz
        ));
    }
    let period = runs[0].period_s;
    for run in &runs[1..] {
        if ((run.period_s - period) / period).abs() > 1e-6 {
            return Err(format!(
                "{} is sampled every {} s but {} every {} s: identify runs of one sample period together",
                run.dir.display(),
                run.period_s,
                runs[0].dir.display(),
                period
            ));
        }
    }
    check_one_plant(runs)?;
    Ok(period)
}

/// Every run's long-enough stretches as regression rows, and each run's summary.
fn collect_stretches(
    kin: &Kinematics,
    settings: &Settings,
    runs: &[Run],
    period: f64,
) -> Result<(Vec<RunSummary>, Vec<Stretch>), String> {
    let mut summaries = Vec::new();
    let mut stretches = Vec::new();
    let min_len = (2.0 * settings.trim_s() / period).ceil() as usize + 10;
    for run in runs {
        let saturated: Vec<bool> = run
            .tau_nm
            .iter()
            .map(|t| t.iter().any(|v| v.abs() >= 0.99 * settings.torque_limit_nm))
            .collect();
        let segs: Vec<(usize, usize)> = telemetry::segments(run)
            .into_iter()
            .filter(|(s, e)| e - s >= min_len)
            .collect();
        let mut used = 0;
        for seg in &segs {
            let st = stretch_rows(kin, settings, run, *seg, &saturated)?;
            used += st.a.len();
            stretches.push(st);
        }
        summaries.push(RunSummary {
            dir: run.dir.clone(),
            rows_logged: run.t_s.len(),
            sample_period_s: run.period_s,
            duration_s: run.t_s[run.t_s.len() - 1] - run.t_s[0],
            stretches: segs.len(),
            samples_used: used,
            saturated_samples: saturated.iter().filter(|s| **s).count(),
            faulted_samples: run.faulted.iter().filter(|f| **f).count(),
            truth: run.truth,
            simulated: run.simulated,
        });
    }
    Ok((summaries, stretches))
}

/// Refuses fewer than 10 independent samples per parameter, counted at the filter's
/// bandwidth.
fn check_enough_samples(
    settings: &Settings,
    summaries: &[RunSummary],
    samples: usize,
    row_rate_hz: f64,
) -> Result<(), String> {
    let needed = ((10 * PARAMS) as f64 * row_rate_hz / (2.0 * settings.cutoff_hz)).ceil() as usize;
    if samples < needed {
        let which: Vec<String> = summaries
            .iter()
            .map(|s| format!("{}: {} usable", s.dir.display(), s.samples_used))
            .collect();
        return Err(format!(
            "too few samples: {samples} usable after trimming {:.3} s at each end of every stretch (need ≥ {needed}, i.e. ≥ {:.1} s of motion); {}",
            settings.trim_s(),
            needed as f64 / row_rate_hz,
            which.join(", ")
        ));
    }
    Ok(())
}

/// The stretches' rows stacked into the regression `a θ = b`, three equations per sample.
fn stack_equations(stretches: &[Stretch], samples: usize) -> (DMatrix<f64>, DVector<f64>) {
    let mut a = DMatrix::zeros(3 * samples, PARAMS);
    let mut b = DVector::zeros(3 * samples);
    let mut k = 0;
    for st in stretches {
        for (rows, rhs) in st.a.iter().zip(&st.b) {
            for r in 0..3 {
                a.row_mut(3 * k + r).copy_from(&rows.row(r));
                b[3 * k + r] = rhs[r];
            }
            k += 1;
        }
    }
    (a, b)
}

/// RMS over the samples of equation `c` (0 x, 1 y, 2 θ) of a stacked vector.
fn equation_rms(r: &DVector<f64>, c: usize, samples: usize) -> f64 {
    ((0..samples).map(|k| r[3 * k + c].powi(2)).sum::<f64>() / samples as f64).sqrt()
}

/// The fit of the equations weighted by 1 / the unweighted fit's residual RMS per
/// equation, and the weighted matrix.
fn weighted_fit(
    settings: &Settings,
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    samples: usize,
) -> Result<(lsq::Fit, DMatrix<f64>), String> {
    let first = lsq::solve(a, b, settings.rank_tolerance)
        .ok_or("the regression has non-finite entries (bad telemetry?)")?;
    // Weight each equation by 1 / its residual RMS: x and y are in N, θ in N·m, and the
    // θ row would otherwise count for little.
    let weights: [f64; 3] = std::array::from_fn(|c| {
        let s = equation_rms(&first.residual, c, samples);
        if s > 0.0 { 1.0 / s } else { 1.0 }
    });
    let mut aw = a.clone();
    let mut bw = b.clone();
    for k in 0..samples {
        for c in 0..3 {
            aw.row_mut(3 * k + c).scale_mut(weights[c]);
            bw[3 * k + c] *= weights[c];
        }
    }
    let fit = lsq::solve(&aw, &bw, settings.rank_tolerance)
        .ok_or("the weighted regression has non-finite entries")?;
    Ok((fit, aw))
}

/// The first run's measured and predicted equations over time (its first
/// `first_stretches` stretches), for the residual figure.
fn first_run_trace(
    stretches: &[Stretch],
    first_stretches: usize,
    b: &DVector<f64>,
    prediction: &DVector<f64>,
) -> Vec<(f64, [f64; 3], [f64; 3])> {
    let first_len = stretches
        .iter()
        .take(first_stretches)
        .map(|s| s.t_s.len())
        .sum::<usize>();
    stretches
        .iter()
        .flat_map(|s| s.t_s.iter())
        .take(first_len)
        .enumerate()
        .map(|(k, &t)| {
            (
                t,
                [b[3 * k], b[3 * k + 1], b[3 * k + 2]],
                [
                    prediction[3 * k],
                    prediction[3 * k + 1],
                    prediction[3 * k + 2],
                ],
            )
        })
        .collect()
}

/// Which estimates the data determine. Rule 1: a parameter with a component > 0.1 in a
/// dropped (unresolvable) direction, or whose column is zero, is not identifiable.
/// For the physical magnitudes (m, I, I_a, Coulomb, viscous, cogging amplitude): rule 2,
/// a standard error above `max_relative_std_error` of the value, and rule 3, a share of
/// the fit below `min_excitation` × the residual (both RMS over the weighted rows), make
/// it not identifiable. The cogging sine/cosine coefficients are reported with their
/// errors (their truth may be 0, so relative rules mean nothing for them); the phase
/// only with its amplitude.
fn judge(
    settings: &Settings,
    fit: &lsq::Fit,
    cov: &DMatrix<f64>,
    aw: &DMatrix<f64>,
) -> Vec<Estimate> {
    let residual_norm = fit.residual.norm().max(f64::MIN_POSITIVE);
    let share = |cols: &[(usize, f64)]| -> f64 {
        let mut v = DVector::zeros(aw.nrows());
        for &(j, coef) in cols {
            v.axpy(coef, &aw.column(j), 1.0);
        }
        v.norm() / residual_norm
    };
    let weak = |excitation: f64| -> Option<String> {
        (excitation.is_nan() || excitation < settings.min_excitation).then(|| {
            format!(
                "hardly excited: its share of the fit is {excitation:.2} × the residual (RMS, limit {}), so the model error, not noise, decides its value",
                settings.min_excitation
            )
        })
    };
    let unresolved = |j: usize| -> Option<String> {
        if fit.zero_columns.contains(&j) {
            return Some("not excited: its regressor column is zero in every sample".into());
        }
        fit.dropped
            .iter()
            .find(|(_, v)| v[j].abs() > 0.1)
            .map(|(ratio, _)| {
                format!(
                    "in a direction the data cannot resolve (singular value {ratio:.1e} of the largest, below the tolerance {:.0e})",
                    settings.rank_tolerance
                )
            })
    };
    let relative = |value: f64, se: f64| -> Option<String> {
        let limit = settings.max_relative_std_error;
        (se.is_nan() || se > limit * value.abs()).then(|| {
            format!(
                "standard error {se:.3e} is {:.0} % of the estimate {value:.3e} (limit {:.0} %): the data do not determine it",
                100.0 * se / value.abs().max(f64::MIN_POSITIVE),
                100.0 * limit
            )
        })
    };
    let mut out = Vec::new();
    for j in 0..PARAMS {
        let (name, unit) = regressor::name_and_unit(j);
        let value = fit.theta[j];
        let se = cov[(j, j)].max(0.0).sqrt();
        let is_cogging_coefficient = j >= regressor::COG_SIN;
        let excitation = share(&[(j, value)]);
        let reason = unresolved(j).or_else(|| {
            if is_cogging_coefficient {
                None
            } else {
                relative(value, se).or_else(|| weak(excitation))
            }
        });
        out.push(estimate(name, unit, value, se, reason, excitation));
    }
    for i in 0..4 {
        let (ja, jb) = (regressor::COG_SIN + i, regressor::COG_COS + i);
        let (a, b) = (fit.theta[ja], fit.theta[jb]);
        let amp = a.hypot(b);
        let (caa, cbb, cab) = (cov[(ja, ja)], cov[(jb, jb)], cov[(ja, jb)]);
        let amp_se = if amp > 0.0 {
            ((a * a * caa + b * b * cbb + 2.0 * a * b * cab) / (amp * amp))
                .max(0.0)
                .sqrt()
        } else {
            f64::INFINITY
        };
        let phase = b.atan2(a);
        let phase_se = if amp > 0.0 {
            ((b * b * caa + a * a * cbb - 2.0 * a * b * cab) / amp.powi(4))
                .max(0.0)
                .sqrt()
        } else {
            f64::INFINITY
        };
        let excitation = share(&[(ja, a), (jb, b)]);
        let amp_reason = unresolved(ja)
            .or_else(|| unresolved(jb))
            .or_else(|| relative(amp, amp_se))
            .or_else(|| weak(excitation));
        let phase_reason = amp_reason
            .as_ref()
            .map(|r| format!("the cogging amplitude is not identifiable ({r})"));
        out.push(estimate(
            format!("cogging_amplitude_nm[{}]", i + 1),
            "N·m",
            amp,
            amp_se,
            amp_reason,
            excitation,
        ));
        out.push(estimate(
            format!("cogging_phase_rad[{}]", i + 1),
            "rad",
            phase,
            phase_se,
            phase_reason,
            excitation,
        ));
    }
    out
}

fn estimate(
    name: String,
    unit: &'static str,
    value: f64,
    se: f64,
    reason: Option<String>,
    excitation: f64,
) -> Estimate {
    let ok = reason.is_none();
    Estimate {
        name,
        unit,
        value: ok.then_some(value),
        std_error: ok.then_some(se),
        reason,
        raw_value: value,
        excitation,
    }
}

/// What `dualvd identify` was asked.
#[derive(Debug, Clone)]
pub struct IdentifyOptions {
    pub runs: Vec<PathBuf>,
    pub out: PathBuf,
    pub settings: Settings,
}

/// The shell: read the runs, identify, then claim `--out` (one writer per folder) and
/// write the four files (atomically). Returns the result and the paths written. The
/// folder is created only once there is something to write in it: a failed
/// identification leaves no empty `--out` behind.
pub fn run_identify(
    cfg: &Config,
    opts: &IdentifyOptions,
) -> Result<(Identification, Vec<PathBuf>), String> {
    let kin = dualv_runtime::setup::kinematics(cfg)?;
    let runs = opts
        .runs
        .iter()
        .map(|d| read_run(d))
        .collect::<Result<Vec<_>, _>>()?;
    let result = identify(&kin, &opts.settings, &runs)?;
    let _lock = dualv_runtime::fsutil::claim_output_dir(&opts.out)?;
    let written = output::write_all(cfg, &result, &opts.out)?;
    Ok((result, written))
}

#[cfg(test)]
mod tests;
