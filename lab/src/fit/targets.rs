//! What a fit is fitted to: measured cells (a law, a scenario, the gains that produced
//! it, one criterion and its value), read from a targets file (`config/targets/*.toml`)
//! or from experiment folders recorded by `serve` (their `metrics.json`). Every refusal
//! names the file, the key and what is allowed; nothing is guessed.

use std::path::Path;

use dualv_controller::LawKind;
use dualv_runtime::setup::Scenario;
use serde::{Deserialize, Serialize};

use super::space::ParamSpec;
use crate::simulate::Metrics;

/// Largest targets file read (bytes).
const MAX_TARGETS_BYTES: u64 = 1 << 20;

/// One criterion of a run, as `metrics.json` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    RmsExyMm,
    RmsEthetaDeg,
    EnergyNm,
    MeanAbsTorqueNm,
    PeakAbsTorqueNm,
    PeakAbsExMm,
    PeakAbsEyMm,
    PeakAbsEthetaDeg,
}

impl Metric {
    pub const ALL: [Metric; 8] = [
        Metric::RmsExyMm,
        Metric::RmsEthetaDeg,
        Metric::EnergyNm,
        Metric::MeanAbsTorqueNm,
        Metric::PeakAbsTorqueNm,
        Metric::PeakAbsExMm,
        Metric::PeakAbsEyMm,
        Metric::PeakAbsEthetaDeg,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Metric::RmsExyMm => "rms_exy_mm",
            Metric::RmsEthetaDeg => "rms_etheta_deg",
            Metric::EnergyNm => "energy_nm",
            Metric::MeanAbsTorqueNm => "mean_abs_torque_nm",
            Metric::PeakAbsTorqueNm => "peak_abs_torque_nm",
            Metric::PeakAbsExMm => "peak_abs_ex_mm",
            Metric::PeakAbsEyMm => "peak_abs_ey_mm",
            Metric::PeakAbsEthetaDeg => "peak_abs_etheta_deg",
        }
    }

    pub fn from_name(name: &str) -> Option<Metric> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The criterion of a simulated run. E is rescaled to `summed_at_hz` when given: E
    /// is a sum over samples, so the same torques logged at another rate sum to
    /// E × that rate / the control rate (the paper does not state its rate).
    pub fn of(self, m: &Metrics, summed_at_hz: Option<f64>) -> f64 {
        match self {
            Metric::RmsExyMm => m.rms_exy_mm,
            Metric::RmsEthetaDeg => m.rms_etheta_deg,
            Metric::EnergyNm => m.energy_nm * summed_at_hz.map_or(1.0, |r| r / m.rate_hz),
            Metric::MeanAbsTorqueNm => m.mean_abs_torque_nm,
            Metric::PeakAbsTorqueNm => m.peak_abs_torque_nm,
            Metric::PeakAbsExMm => m.peak_abs_ex_mm,
            Metric::PeakAbsEyMm => m.peak_abs_ey_mm,
            Metric::PeakAbsEthetaDeg => m.peak_abs_etheta_deg,
        }
    }
}

/// What a target asks of the twin's prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Goal {
    /// Within `tolerance` (relative) of `value`: the residual is ln(pred / value) /
    /// ln(1 + tolerance), so 1 is the tolerance's edge.
    Equal { value: f64, tolerance: f64 },
    /// At most `value` (a figure's axis): no residual below it.
    AtMost { value: f64 },
    /// Inside [lo, hi] (an envelope read off a figure).
    Within { lo: f64, hi: f64 },
}

/// Relative miss of a bound that counts as one tolerance unit (10 %).
pub const BOUND_TOLERANCE: f64 = 0.10;

impl Goal {
    /// The residual of `pred` in tolerance units (0 = met exactly or inside a bound); a
    /// non-positive or non-finite prediction misses by a large fixed amount.
    pub fn residual(&self, pred: f64) -> f64 {
        if !(pred.is_finite() && pred > 0.0) {
            return 30.0;
        }
        let unit = (1.0 + BOUND_TOLERANCE).ln();
        match *self {
            Goal::Equal { value, tolerance } => (pred / value).ln() / (1.0 + tolerance).ln(),
            Goal::AtMost { value } => ((pred / value).ln() / unit).max(0.0),
            Goal::Within { lo, hi } => {
                if pred < lo {
                    (pred / lo).ln() / unit
                } else if pred > hi {
                    (pred / hi).ln() / unit
                } else {
                    0.0
                }
            }
        }
    }

    /// Whether `pred` meets the goal (within the tolerance, or inside the bound).
    pub fn met(&self, pred: f64) -> bool {
        match self {
            Goal::Equal { .. } => self.residual(pred).abs() <= 1.0,
            _ => self.residual(pred) == 0.0,
        }
    }

    /// The value a prediction is compared with (a bound's edge, or its middle).
    pub fn reference(&self) -> f64 {
        match *self {
            Goal::Equal { value, .. } | Goal::AtMost { value } => value,
            Goal::Within { lo, hi } => (lo * hi).sqrt(),
        }
    }

    pub fn describe(&self) -> String {
        match *self {
            Goal::Equal { value, tolerance } => format!("{value} ± {:.0} %", tolerance * 100.0),
            Goal::AtMost { value } => format!("≤ {value}"),
            Goal::Within { lo, hi } => format!("in [{lo}, {hi}]"),
        }
    }
}

/// What a target is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Role {
    /// In the objective.
    Fit,
    /// Predicted after the fit and compared, never fitted: the validation.
    HeldOut,
    /// Shown only (e.g. a value that rests on an unstated hypothesis).
    Check,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Fit => "fit",
            Role::HeldOut => "held-out",
            Role::Check => "check",
        }
    }
}

/// One measured cell.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    pub name: String,
    pub law: LawKind,
    pub scenario: Scenario,
    /// The gain set of the configuration that produced the measurement.
    pub gains: String,
    pub metric: Metric,
    pub goal: Goal,
    pub role: Role,
    /// For E: the rate the measurement was summed at.
    pub summed_at_hz: Option<f64>,
    /// Where the number comes from.
    pub source: String,
}

/// A law, a scenario and a gain set: the simulations one or more targets share.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct CellKey<'a> {
    pub law: LawKind,
    pub scenario: Scenario,
    pub gains: &'a str,
}

impl Target {
    pub fn cell(&self) -> CellKey<'_> {
        CellKey {
            law: self.law,
            scenario: self.scenario,
            gains: &self.gains,
        }
    }
}

/// Everything a fit reads besides the configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Targets {
    /// The file or folders read.
    pub origin: String,
    pub description: String,
    /// Simulated seconds per run (the measurements' duration), when stated.
    pub duration_s: Option<f64>,
    pub targets: Vec<Target>,
    /// Configuration keys set before the fit (and written into the twin).
    pub fixed: Vec<(String, f64)>,
    /// The searched parameters (empty: the built-in plausible space).
    pub parameters: Vec<ParamSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileSource {
    name: String,
    #[serde(default)]
    duration_s: Option<f64>,
    #[serde(default)]
    gains: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileTarget {
    name: String,
    law: String,
    scenario: String,
    #[serde(default)]
    gains: Option<String>,
    metric: String,
    #[serde(default)]
    value: Option<f64>,
    #[serde(default)]
    tolerance: Option<f64>,
    #[serde(default)]
    at_most: Option<f64>,
    #[serde(default)]
    within: Option<[f64; 2]>,
    role: String,
    #[serde(default)]
    summed_at_hz: Option<f64>,
    #[serde(default)]
    source: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileParam {
    key: String,
    lo: f64,
    hi: f64,
    scale: String,
    #[serde(default)]
    source: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TargetsFile {
    source: FileSource,
    #[serde(default)]
    target: Vec<FileTarget>,
    #[serde(default)]
    fixed: toml::Table,
    #[serde(default)]
    parameter: Vec<FileParam>,
}

/// Read a targets file.
pub fn load_file(path: &Path) -> Result<Targets, String> {
    let origin = path.display().to_string();
    let meta = std::fs::metadata(path).map_err(|e| format!("{origin}: cannot read: {e}"))?;
    if !meta.is_file() {
        return Err(format!("{origin}: not a regular file"));
    }
    if meta.len() > MAX_TARGETS_BYTES {
        return Err(format!(
            "{origin}: {} bytes, more than the {MAX_TARGETS_BYTES} a targets file may have",
            meta.len()
        ));
    }
    let text = std::fs::read_to_string(path).map_err(|e| format!("{origin}: cannot read: {e}"))?;
    parse(&text, &origin)
}

/// Parse a targets file's text; `origin` names it in errors.
pub fn parse(text: &str, origin: &str) -> Result<Targets, String> {
    let file: TargetsFile = toml::from_str(text).map_err(|e| format!("{origin}: {e}"))?;
    if let Some(d) = file.source.duration_s
        && !(d.is_finite() && (0.1..=3600.0).contains(&d))
    {
        return Err(format!(
            "{origin}: source.duration_s = {d} is out of range: allowed 0.1 to 3600 s"
        ));
    }
    let mut targets = Vec::with_capacity(file.target.len());
    for (i, t) in file.target.iter().enumerate() {
        let at = format!("{origin}: target[{i}] (\"{}\")", t.name);
        targets.push(file_target(t, file.source.gains.as_deref(), &at)?);
    }
    if !targets.iter().any(|t| t.role == Role::Fit) {
        return Err(format!(
            "{origin}: no target has role = \"fit\": there is nothing to fit"
        ));
    }
    let mut fixed = Vec::with_capacity(file.fixed.len());
    for (key, value) in &file.fixed {
        let v = value
            .as_float()
            .or_else(|| value.as_integer().map(|i| i as f64))
            .ok_or_else(|| format!("{origin}: fixed.\"{key}\" must be a number"))?;
        fixed.push((key.clone(), v));
    }
    let parameters = file
        .parameter
        .iter()
        .enumerate()
        .map(|(i, p)| {
            ParamSpec::new(
                &p.key,
                p.lo,
                p.hi,
                &p.scale,
                p.source.as_deref().unwrap_or(""),
            )
            .map_err(|e| format!("{origin}: parameter[{i}] (key \"{}\"): {e}", p.key))
        })
        .collect::<Result<Vec<_>, _>>()?;
    for (i, p) in parameters.iter().enumerate() {
        if parameters[..i].iter().any(|q| q.key == p.key) {
            return Err(format!(
                "{origin}: parameter[{i}]: key \"{}\" is searched twice",
                p.key
            ));
        }
        if fixed.iter().any(|(k, _)| k == &p.key) {
            return Err(format!(
                "{origin}: key \"{}\" is both in [fixed] and a [[parameter]]: fix it or search it",
                p.key
            ));
        }
    }
    for (k, _) in &fixed {
        super::space::ParamSpec::new(k, 0.0, 1.0, "linear", "").map_err(|e| {
            format!(
                "{origin}: fixed.\"{k}\": {}",
                e.replacen("not a fittable key", "not a key fit-plant can set", 1)
            )
        })?;
    }
    Ok(Targets {
        origin: origin.to_owned(),
        description: file.source.name,
        duration_s: file.source.duration_s,
        targets,
        fixed,
        parameters,
    })
}

fn file_target(t: &FileTarget, default_gains: Option<&str>, at: &str) -> Result<Target, String> {
    let law = LawKind::from_name(&t.law).ok_or_else(|| {
        format!("{at}: law = \"{}\" is not a law: allowed pd, computed-torque, rise, rise-adaptive, rise-adaptive-torque", t.law)
    })?;
    let scenario = Scenario::ALL
        .into_iter()
        .find(|s| s.name() == t.scenario)
        .ok_or_else(|| {
            format!(
                "{at}: scenario = \"{}\": allowed nominal, payload",
                t.scenario
            )
        })?;
    let metric = Metric::from_name(&t.metric).ok_or_else(|| {
        let all: Vec<&str> = Metric::ALL.iter().map(|m| m.name()).collect();
        format!(
            "{at}: metric = \"{}\": allowed {}",
            t.metric,
            all.join(", ")
        )
    })?;
    let role = match t.role.as_str() {
        "fit" => Role::Fit,
        "held-out" => Role::HeldOut,
        "check" => Role::Check,
        other => {
            return Err(format!(
                "{at}: role = \"{other}\": allowed fit, held-out, check"
            ));
        }
    };
    let positive = |key: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(format!("{at}: {key} = {v} must be a positive number"))
        }
    };
    let goal = match (t.value, t.at_most, t.within) {
        (Some(v), None, None) => {
            let tol = t.tolerance.unwrap_or(0.15);
            if !(tol.is_finite() && (0.001..=10.0).contains(&tol)) {
                return Err(format!(
                    "{at}: tolerance = {tol} is out of range: allowed 0.001 to 10 (relative)"
                ));
            }
            Goal::Equal {
                value: positive("value", v)?,
                tolerance: tol,
            }
        }
        (None, Some(v), None) => Goal::AtMost {
            value: positive("at_most", v)?,
        },
        (None, None, Some([lo, hi])) => {
            let (lo, hi) = (positive("within[0]", lo)?, positive("within[1]", hi)?);
            if lo >= hi {
                return Err(format!("{at}: within = [{lo}, {hi}] must have lo < hi"));
            }
            Goal::Within { lo, hi }
        }
        _ => {
            return Err(format!(
                "{at}: give exactly one of value (with tolerance), at_most, within"
            ));
        }
    };
    if t.tolerance.is_some() && t.value.is_none() {
        return Err(format!("{at}: tolerance only goes with value"));
    }
    let summed_at_hz = match (metric, t.summed_at_hz) {
        (Metric::EnergyNm, None) => {
            return Err(format!(
                "{at}: an energy target must state summed_at_hz, the rate E was summed at (E grows with it)"
            ));
        }
        (Metric::EnergyNm, Some(r)) if !(r.is_finite() && (1.0..=100_000.0).contains(&r)) => {
            return Err(format!(
                "{at}: summed_at_hz = {r} is out of range: allowed 1 to 100000 Hz"
            ));
        }
        (Metric::EnergyNm, r) => r,
        (_, Some(_)) => {
            return Err(format!(
                "{at}: summed_at_hz only goes with metric = \"energy_nm\""
            ));
        }
        (_, None) => None,
    };
    let gains = t
        .gains
        .as_deref()
        .or(default_gains)
        .ok_or_else(|| format!("{at}: no gains (set gains here or source.gains)"))?;
    Ok(Target {
        name: t.name.clone(),
        law,
        scenario,
        gains: gains.to_owned(),
        metric,
        goal,
        role,
        summed_at_hz,
        source: t.source.clone().unwrap_or_default(),
    })
}

/// The metrics of a recorded experiment that become targets.
const EXPERIMENT_METRICS: [Metric; 5] = [
    Metric::RmsExyMm,
    Metric::RmsEthetaDeg,
    Metric::MeanAbsTorqueNm,
    Metric::PeakAbsTorqueNm,
    Metric::EnergyNm,
];

/// Targets from experiment folders recorded by `serve` (each `DIR/metrics.json`): its
/// RMS errors and mean |τ| to fit (± `tolerance`), its peak |τ| and E to check. Only a
/// completed experiment counts (a stopped, faulted or half-recorded one is refused:
/// it is not the run its gains would give). Its rate must be the configuration's.
pub fn from_experiments(
    dirs: &[std::path::PathBuf],
    rate_hz: f64,
    tolerance: f64,
) -> Result<Targets, String> {
    let mut targets = Vec::new();
    let mut duration: Option<(f64, String)> = None;
    for dir in dirs {
        let path = dir.join("metrics.json");
        let origin = path.display().to_string();
        let text =
            std::fs::read_to_string(&path).map_err(|e| format!("{origin}: cannot read: {e}"))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format!("{origin}: not JSON: {e}"))?;
        let field = |k: &str| {
            v.get(k)
                .and_then(serde_json::Value::as_str)
                .map(str::to_owned)
        };
        let outcome = field("outcome").unwrap_or_default();
        if outcome != "completed" {
            return Err(format!(
                "{origin}: outcome = \"{outcome}\": only a completed experiment can be fitted to"
            ));
        }
        let law_name = field("law").ok_or_else(|| format!("{origin}: no \"law\""))?;
        let law = LawKind::from_name(&law_name)
            .ok_or_else(|| format!("{origin}: law = \"{law_name}\" is not a law"))?;
        let scenario_name =
            field("scenario").ok_or_else(|| format!("{origin}: no \"scenario\""))?;
        let scenario = Scenario::ALL
            .into_iter()
            .find(|s| s.name() == scenario_name)
            .ok_or_else(|| {
                format!("{origin}: scenario = \"{scenario_name}\": allowed nominal, payload")
            })?;
        let gains = field("gains").ok_or_else(|| format!("{origin}: no \"gains\""))?;
        let number = |k: &str| v.get(k).and_then(serde_json::Value::as_f64);
        let rate = number("rate_hz").ok_or_else(|| format!("{origin}: no \"rate_hz\""))?;
        if (rate - rate_hz).abs() > 1e-9 * rate_hz {
            return Err(format!(
                "{origin}: recorded at {rate} Hz, but the configuration runs at {rate_hz} Hz: fit with the configuration it was recorded with"
            ));
        }
        if let Some(d) = number("duration_s") {
            if let Some((x, first)) = &duration
                && (d - x).abs() > 1e-6 * x.abs().max(1.0)
            {
                return Err(format!(
                    "{origin}: duration_s = {d} s, but {first} ran {x} s: every experiment is simulated for one duration, so fit experiments of the same length together"
                ));
            }
            duration.get_or_insert((d, origin.clone()));
        }
        for metric in EXPERIMENT_METRICS {
            let Some(value) = number(metric.name()).filter(|x| x.is_finite() && *x > 0.0) else {
                continue;
            };
            let (role, goal) = match metric {
                Metric::PeakAbsTorqueNm | Metric::EnergyNm => {
                    (Role::Check, Goal::Equal { value, tolerance })
                }
                _ => (Role::Fit, Goal::Equal { value, tolerance }),
            };
            targets.push(Target {
                name: format!("{} {}", dir.display(), metric.name()),
                law,
                scenario,
                gains: gains.clone(),
                metric,
                goal,
                role,
                summed_at_hz: (metric == Metric::EnergyNm).then_some(rate),
                source: origin.clone(),
            });
        }
    }
    if !targets.iter().any(|t| t.role == Role::Fit) {
        return Err("the experiment folders hold no positive RMS error or mean |τ| to fit".into());
    }
    Ok(Targets {
        origin: dirs
            .iter()
            .map(|d| d.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
        description: format!("{} experiment(s) recorded by serve", dirs.len()),
        duration_s: duration.map(|(d, _)| d),
        targets,
        fixed: Vec::new(),
        parameters: Vec::new(),
    })
}
