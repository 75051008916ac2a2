//! Where a target may lie, from the configuration alone: the workspace box shrunk by the
//! pose error the following-error check lets through (the margin), and the part of the
//! box where a gain set's linearised joint loop is stable at the configured rate (the
//! stable region). Both are computed once (start-up, `check-config`), never in the loop.
//!
//! **Margin.** The cycle faults when `|qd − q|` exceeds `limits.following_error_deg` on
//! any joint, and when the measured pose leaves the workspace box. For a rigid robot the
//! joint error is `qd − q ≈ Jm (Xd − X)`, so `Xd − X = Jm⁺ (qd − q)` and the pose error
//! the following-error check allows on axis k is at most `f · ‖row_k(Jm⁺)‖₁`. The margin
//! is that bound, the largest over a grid of the box: a target that far inside the box is
//! left only after a following error large enough to fault first.
//!
//! **Stable region.** The stability check of a trajectory (`Config::stability_inertias`)
//! looks at two joint inertias per pose: the smallest modal inertia of the nominal model
//! and the largest of the nominal model and of the plant's lumped plate with the payload.
//! A pose is in the region of a gain set and law when the loop is stable (with the decay
//! margin of `stability::MIN_DECAY_RATE_PER_S`) at both. The stable inertias form
//! intervals in J, found once per gain set and loop by a scan and bisection; a pose is
//! then classified by comparing its two inertias with them, so a path can be checked
//! pose by pose without an eigen-solver per pose.

use dualv_controller::kinematics::Kinematics;
use dualv_controller::stability::{self, LinearFeedback, StabilityReport};
use dualv_controller::{Gains, LawKind, Pose};
use nalgebra::{Matrix3, Matrix4x3, Vector2, Vector3};

use crate::error::{ConfigError, ErrorKind};
use crate::schema::Config;

/// Points per axis (x, y, θ) of the grid the margin is surveyed on (ends included).
const MARGIN_GRID: [usize; 3] = [25, 33, 25];
/// Points per axis (x, y, θ) of the published region (ends included): 10 mm, 2 mm and
/// 5° steps on the shipped box.
pub const REGION_GRID: [usize; 3] = [13, 81, 13];
/// Log-spaced inertias scanned for the stable intervals, per decade.
const SCAN_PER_DECADE: usize = 40;
/// Relative width at which the bisection of an interval's end stops.
const BISECTION_REL_TOL: f64 = 1e-9;

/// The workspace box shrunk by the pose error the following-error check allows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceMargin {
    /// Per axis x (m), y (m), θ (rad).
    pub margin: [f64; 3],
    /// The shrunk box per axis, `[min, max]` (m, m, rad).
    pub min: [f64; 3],
    pub max: [f64; 3],
    /// The workspace box itself (m, m, rad).
    pub box_min: [f64; 3],
    pub box_max: [f64; 3],
    /// `limits.following_error_deg`, in radians.
    pub following_error_rad: f64,
}

impl WorkspaceMargin {
    /// Whether `pose` lies in the shrunk box.
    pub fn contains(&self, pose: &Pose) -> bool {
        (0..3).all(|i| self.min[i] <= pose[i] && pose[i] <= self.max[i])
    }

    /// Whether `pose` lies in the workspace box itself.
    pub fn in_box(&self, pose: &Pose) -> bool {
        (0..3).all(|i| self.box_min[i] <= pose[i] && pose[i] <= self.box_max[i])
    }

    /// The nearest pose of the shrunk box (per axis clamp: the box is a product).
    pub fn nearest_inside(&self, pose: &Pose) -> Pose {
        Pose::from_fn(|i, _| pose[i].clamp(self.min[i], self.max[i]))
    }

    /// How far `pose` lies outside the workspace box, per axis (0 inside).
    pub fn outside_box(&self, pose: &Pose) -> [f64; 3] {
        std::array::from_fn(|i| {
            (self.box_min[i] - pose[i])
                .max(pose[i] - self.box_max[i])
                .max(0.0)
        })
    }
}

/// The two joint inertias the stability check looks at for one pose (kg·m²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseInertias {
    /// Smallest modal inertia of the nominal model (CAD plate).
    pub low_kgm2: f64,
    /// Largest modal inertia of the nominal model and of the plant's plate with payload.
    pub high_kgm2: f64,
}

/// A pose against the stable region of one gain set and law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseStability {
    pub inertias: PoseInertias,
    /// The worse of the two loops (at `low_kgm2` and at `high_kgm2`).
    pub report: StabilityReport,
}

/// The stable region of one gain set under one law, at the configured rate.
#[derive(Debug, Clone, PartialEq)]
pub struct StableRegion {
    pub gains: String,
    pub law: LawKind,
    pub rate_hz: f64,
    pub delay_periods: u32,
    /// The joint inertias (kg·m²) at which the loop is stable, as disjoint ascending
    /// intervals within the scanned range `scanned_kgm2`.
    pub stable_inertias_kgm2: Vec<[f64; 2]>,
    pub scanned_kgm2: [f64; 2],
    /// The grid: values per axis (m, m, rad) and one flag per pose, x fastest, then y,
    /// then θ (`index = ix + nx (iy + ny it)`).
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub theta_rad: Vec<f64>,
    pub stable: Vec<bool>,
}

/// Per θ of the grid, the y interval over which every x of the grid is stable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionRow {
    pub theta_rad: f64,
    /// `None` when no y is stable for every x at this θ.
    pub y_m: Option<[f64; 2]>,
}

impl StableRegion {
    fn index(&self, ix: usize, iy: usize, it: usize) -> usize {
        ix + self.x_m.len() * (iy + self.y_m.len() * it)
    }

    /// The flag of grid pose `(ix, iy, it)`.
    pub fn at(&self, ix: usize, iy: usize, it: usize) -> bool {
        self.stable[self.index(ix, iy, it)]
    }

    /// Whether inertia `j` lies in a stable interval.
    pub fn inertia_stable(&self, j: f64) -> bool {
        self.stable_inertias_kgm2
            .iter()
            .any(|[lo, hi]| *lo <= j && j <= *hi)
    }

    /// Whether a pose with these inertias is in the region.
    pub fn inertias_stable(&self, j: &PoseInertias) -> bool {
        self.inertia_stable(j.low_kgm2) && self.inertia_stable(j.high_kgm2)
    }

    /// Grid poses in the region, and all of them.
    pub fn count(&self) -> (usize, usize) {
        (
            self.stable.iter().filter(|s| **s).count(),
            self.stable.len(),
        )
    }

    /// Per θ of the grid, the widest run of y (containing the most grid values) over
    /// which every x is stable: the part of the region an operator can use as a band.
    pub fn rows(&self) -> Vec<RegionRow> {
        (0..self.theta_rad.len())
            .map(|it| {
                let ok: Vec<bool> = (0..self.y_m.len())
                    .map(|iy| (0..self.x_m.len()).all(|ix| self.at(ix, iy, it)))
                    .collect();
                let mut best: Option<(usize, usize)> = None;
                let mut start = None;
                for (iy, o) in ok.iter().chain(std::iter::once(&false)).enumerate() {
                    match (o, start) {
                        (true, None) => start = Some(iy),
                        (false, Some(s)) => {
                            if best.is_none_or(|(a, b)| iy - s > b - a + 1) {
                                best = Some((s, iy - 1));
                            }
                            start = None;
                        }
                        _ => {}
                    }
                }
                RegionRow {
                    theta_rad: self.theta_rad[it],
                    y_m: best.map(|(a, b)| [self.y_m[a], self.y_m[b]]),
                }
            })
            .collect()
    }

    /// The y interval over which the whole grid (every x and θ) is stable, if any.
    pub fn all_theta_y_m(&self) -> Option<[f64; 2]> {
        self.rows()
            .iter()
            .try_fold([f64::NEG_INFINITY, f64::INFINITY], |acc, r| {
                r.y_m.map(|[a, b]| [acc[0].max(a), acc[1].min(b)])
            })
            .filter(|[a, b]| a <= b)
    }
}

/// `n` evenly spaced values over `[lo, hi]`, ends included.
fn grid(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if n < 2 {
        return vec![(lo + hi) / 2.0];
    }
    (0..n)
        .map(|k| lo + (hi - lo) * k as f64 / (n - 1) as f64)
        .collect()
}

/// Per axis, the largest `|ΔX_k|` with `|Jm ΔX|∞ ≤ 1`: the pose error per unit of
/// following error. The constraints `−1 ≤ (Jm ΔX)_i ≤ 1` bound a symmetric polytope, so
/// the maximum lies at a vertex, where three independent constraints are active: all
/// 4 × 2³ of them are solved and the feasible ones kept (exact, unlike the ℓ1 bound
/// `‖row_k(Jm⁺)‖₁`, which lets all four joints err independently although a rigid plate
/// moves only three degrees of freedom).
fn largest_pose_error(jm: &Matrix4x3<f64>) -> [f64; 3] {
    let mut best = [0.0_f64; 3];
    for skip in 0..4 {
        let rows: Vec<usize> = (0..4).filter(|r| *r != skip).collect();
        let a = Matrix3::from_fn(|i, j| jm[(rows[i], j)]);
        let Some(inv) = a.try_inverse() else {
            continue;
        };
        for signs in 0..8u32 {
            let b = Vector3::from_fn(|i, _| if signs >> i & 1 == 1 { 1.0 } else { -1.0 });
            let dx = inv * b;
            if (jm.row(skip) * dx)[0].abs() <= 1.0 + 1e-9 {
                for k in 0..3 {
                    best[k] = best[k].max(dx[k].abs());
                }
            }
        }
    }
    best
}

/// The linear loop of `law` with `gains`, as a function of the joint inertia.
pub(crate) fn loop_for(law: LawKind, gains: &Gains) -> impl Fn(f64) -> LinearFeedback + '_ {
    move |j| match law {
        LawKind::Pd => LinearFeedback::pd(gains),
        LawKind::ComputedTorque => LinearFeedback::computed_torque(gains, j),
        LawKind::Rise | LawKind::RiseAdaptive | LawKind::RiseAdaptiveTorque => {
            LinearFeedback::rise(gains)
        }
    }
}

impl Config {
    fn kinematics_or_error(&self) -> Result<Kinematics, ConfigError> {
        Kinematics::new(&self.geometry()).map_err(|e| {
            self.key_error(
                ErrorKind::Kinematics,
                "geometry",
                format!("unusable geometry: {e}"),
            )
        })
    }

    fn box_si(&self) -> ([f64; 3], [f64; 3]) {
        let l = self.limits_si();
        (l.workspace_min, l.workspace_max)
    }

    /// The workspace box shrunk by the pose error `limits.following_error_deg` allows
    /// (module docs). An error when the margin leaves no box.
    pub fn workspace_margin(&self) -> Result<WorkspaceMargin, ConfigError> {
        let kin = self.kinematics_or_error()?;
        let (lo, hi) = self.box_si();
        let f = self.limits.following_error_deg.to_radians();
        let axes: Vec<Vec<f64>> = (0..3).map(|i| grid(lo[i], hi[i], MARGIN_GRID[i])).collect();
        let mut gain = [0.0_f64; 3];
        for &t in &axes[2] {
            for &y in &axes[1] {
                for &x in &axes[0] {
                    let pose = Pose::new(x, y, t);
                    let Ok(legs) = kin.legs_at_pose(&pose) else {
                        continue;
                    };
                    let jm = kin.inverse_jacobian(&legs);
                    let g = largest_pose_error(&jm);
                    for k in 0..3 {
                        gain[k] = gain[k].max(g[k]);
                    }
                }
            }
        }
        let margin = gain.map(|g| g * f);
        let min: [f64; 3] = std::array::from_fn(|i| lo[i] + margin[i]);
        let max: [f64; 3] = std::array::from_fn(|i| hi[i] - margin[i]);
        if let Some(i) = (0..3).find(|&i| min[i] >= max[i] || gain[i] == 0.0) {
            let key = ["workspace_x_m", "workspace_y_m", "workspace_theta_deg"][i];
            return Err(self.key_error(
                ErrorKind::Invalid,
                &format!("limits.{key}"),
                format!(
                    "the workspace box leaves no room for targets on axis {}: limits.following_error_deg = {} allows a pose error of {:.3} {} from each face, more than half the box",
                    ["x", "y", "θ"][i],
                    self.limits.following_error_deg,
                    if i == 2 { margin[i].to_degrees() } else { margin[i] * 1e3 },
                    if i == 2 { "°" } else { "mm" }
                ),
            ));
        }
        Ok(WorkspaceMargin {
            margin,
            min,
            max,
            box_min: lo,
            box_max: hi,
            following_error_rad: f,
        })
    }

    /// The two inertias the stability check uses at `pose` (module docs); `None` if the
    /// pose is unreachable or singular in either model.
    pub fn pose_inertias(&self, kin: &Kinematics, pose: &Pose) -> Option<PoseInertias> {
        let nominal = self.nominal_model();
        let plant = self.plant_lumped_model(true);
        let theta = |m: &dualv_controller::NominalModel| {
            Vector2::new(m.plate_mass_kg, m.plate_inertia_kgm2)
        };
        let a = stability::modal_inertias(kin, &nominal, pose, &theta(&nominal)).ok()?;
        let b = stability::modal_inertias(kin, &plant, pose, &theta(&plant)).ok()?;
        Some(PoseInertias {
            low_kgm2: a[0],
            high_kgm2: a[2].max(b[2]),
        })
    }

    /// The loop of gain set `gains` under `law` at joint inertia `j`, at the configured
    /// rate and delay (the analysis of the stability check).
    pub fn loop_stability(
        &self,
        gains: &Gains,
        law: LawKind,
        j: &[f64],
    ) -> Option<StabilityReport> {
        stability::analyse_worst(
            loop_for(law, gains),
            j,
            self.control.rate_hz,
            self.control.velocity_filter_hz,
            self.analysis_delay_periods(),
        )
    }

    /// Gain set `gains` under `law` at `pose`, analysed directly (eigenvalues at both
    /// inertias). `Ok(None)`: the pose is unreachable or singular.
    pub fn pose_stability(
        &self,
        kin: &Kinematics,
        gains: &str,
        law: LawKind,
        pose: &Pose,
    ) -> Result<Option<PoseStability>, ConfigError> {
        let set = self.gain_set(gains)?;
        let Some(j) = self.pose_inertias(kin, pose) else {
            return Ok(None);
        };
        Ok(self
            .loop_stability(&set, law, &[j.low_kgm2, j.high_kgm2])
            .map(|report| PoseStability {
                inertias: j,
                report,
            }))
    }

    /// The inertias over `range` (kg·m²) at which the loop is stable, as intervals: a
    /// log-spaced scan, each change of verdict bisected to [`BISECTION_REL_TOL`].
    fn stable_inertias(&self, gains: &Gains, law: LawKind, range: [f64; 2]) -> Vec<[f64; 2]> {
        let stable = |j: f64| {
            self.loop_stability(gains, law, &[j])
                .is_some_and(|r| r.stable)
        };
        let decades = (range[1] / range[0]).log10().max(0.0);
        let n = ((decades * SCAN_PER_DECADE as f64).ceil() as usize).max(2);
        let js: Vec<f64> = (0..=n)
            .map(|k| range[0] * (range[1] / range[0]).powf(k as f64 / n as f64))
            .collect();
        let verdicts: Vec<bool> = js.iter().map(|&j| stable(j)).collect();
        // The boundary between js[k] (verdict v) and js[k + 1] (!v), bisected.
        let edge = |k: usize| {
            let (mut a, mut b) = (js[k], js[k + 1]);
            let va = verdicts[k];
            while (b - a) > BISECTION_REL_TOL * b {
                let m = (a * b).sqrt();
                if stable(m) == va { a = m } else { b = m }
            }
            if va { a } else { b }
        };
        let mut out = Vec::new();
        let mut start = verdicts[0].then_some(js[0]);
        for k in 0..n {
            match (verdicts[k], verdicts[k + 1]) {
                (false, true) => start = Some(edge(k)),
                (true, false) => {
                    if let Some(s) = start.take() {
                        out.push([s, edge(k)]);
                    }
                }
                _ => {}
            }
        }
        if let Some(s) = start {
            out.push([s, js[n]]);
        }
        out
    }

    /// The stable region of gain set `gains` under `law` over the workspace box, on the
    /// [`REGION_GRID`] (module docs).
    pub fn stable_region(&self, gains: &str, law: LawKind) -> Result<StableRegion, ConfigError> {
        let survey = self.region_survey()?;
        self.stable_region_from(&survey, gains, law)
    }

    /// The inertias of every pose of the region grid (shared by all gain sets and laws).
    pub fn region_survey(&self) -> Result<RegionSurvey, ConfigError> {
        let kin = self.kinematics_or_error()?;
        let (lo, hi) = self.box_si();
        let axes: Vec<Vec<f64>> = (0..3).map(|i| grid(lo[i], hi[i], REGION_GRID[i])).collect();
        let mut inertias = Vec::with_capacity(axes.iter().map(Vec::len).product());
        for &t in &axes[2] {
            for &y in &axes[1] {
                for &x in &axes[0] {
                    inertias.push(self.pose_inertias(&kin, &Pose::new(x, y, t)));
                }
            }
        }
        let known = inertias.iter().flatten();
        let j_min = known
            .clone()
            .map(|j| j.low_kgm2)
            .fold(f64::INFINITY, f64::min);
        let j_max = known.map(|j| j.high_kgm2).fold(0.0, f64::max);
        if !(j_min.is_finite() && j_max > 0.0) {
            return Err(self.key_error(
                ErrorKind::Kinematics,
                "geometry",
                "no joint inertia could be computed over the workspace box",
            ));
        }
        Ok(RegionSurvey {
            x_m: axes[0].clone(),
            y_m: axes[1].clone(),
            theta_rad: axes[2].clone(),
            inertias,
            // Wide enough that a path slightly outside the box is classified too.
            scanned_kgm2: [j_min / 4.0, j_max * 4.0],
        })
    }

    /// [`Config::stable_region`] on a survey already made.
    pub fn stable_region_from(
        &self,
        survey: &RegionSurvey,
        gains: &str,
        law: LawKind,
    ) -> Result<StableRegion, ConfigError> {
        let set = self.gain_set(gains)?;
        let intervals = self.stable_inertias(&set, law, survey.scanned_kgm2);
        let mut region = StableRegion {
            gains: gains.to_owned(),
            law,
            rate_hz: self.control.rate_hz,
            delay_periods: self.analysis_delay_periods(),
            stable_inertias_kgm2: intervals,
            scanned_kgm2: survey.scanned_kgm2,
            x_m: survey.x_m.clone(),
            y_m: survey.y_m.clone(),
            theta_rad: survey.theta_rad.clone(),
            stable: Vec::new(),
        };
        region.stable = survey
            .inertias
            .iter()
            .map(|j| j.is_some_and(|j| region.inertias_stable(&j)))
            .collect();
        Ok(region)
    }
}

/// The inertias over the region grid (see [`Config::region_survey`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RegionSurvey {
    pub x_m: Vec<f64>,
    pub y_m: Vec<f64>,
    pub theta_rad: Vec<f64>,
    /// One per grid pose, in [`StableRegion`]'s order; `None`: unreachable or singular.
    pub inertias: Vec<Option<PoseInertias>>,
    pub scanned_kgm2: [f64; 2],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_margin_bounds_the_pose_error_the_following_error_check_lets_through() {
        let cfg = Config::embedded_default();
        let m = cfg.workspace_margin().expect("margin");
        let kin = Kinematics::new(&cfg.geometry()).expect("kinematics");
        let f = m.following_error_rad;
        // Pose errors in many directions at poses over the box, scaled until the largest
        // joint error is the following-error limit: none exceeds the margin, and the
        // largest comes close to it (the bound is tight, not just safe).
        let mut largest = [0.0_f64; 3];
        let mut seed = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for _ in 0..20_000 {
            let pose = Pose::from_fn(|i, _| {
                let (lo, hi) = (m.box_min[i], m.box_max[i]);
                lo + (hi - lo) * (next() + 1.0) / 2.0
            });
            let jm = kin.inverse_jacobian(&kin.legs_at_pose(&pose).expect("reachable"));
            let dx = Pose::new(next(), next() * 0.3, next() * 3.0);
            let e = jm * dx;
            let dx = dx * (f / e.amax());
            for k in 0..3 {
                assert!(
                    dx[k].abs() <= m.margin[k] * (1.0 + 1e-9),
                    "axis {k} at {pose:?}: {dx:?} vs {:?}",
                    m.margin
                );
                largest[k] = largest[k].max(dx[k].abs());
            }
        }
        for k in 0..3 {
            assert!(
                largest[k] > 0.8 * m.margin[k],
                "axis {k}: {largest:?} vs {:?}",
                m.margin
            );
        }
        // The shipped numbers (docs/service.md quotes them).
        assert!((m.margin[0] * 1e3 - 22.24).abs() < 0.01, "{:?}", m.margin);
        assert!((m.margin[1] * 1e3 - 7.48).abs() < 0.01, "{:?}", m.margin);
        assert!(
            (m.margin[2].to_degrees() - 3.23).abs() < 0.01,
            "{:?}",
            m.margin
        );
        assert!(m.contains(&Pose::zeros()) && !m.contains(&Pose::new(0.0, -0.08, 0.0)));
        assert!(m.in_box(&Pose::new(0.0, -0.08, 0.0)));
        assert_eq!(m.nearest_inside(&Pose::new(0.0, -0.0801, 0.0)).y, m.min[1]);
    }

    #[test]
    fn a_following_error_limit_wider_than_the_box_is_refused_naming_the_keys() {
        let text =
            dualv_config_text().replace("following_error_deg = 2.0", "following_error_deg = 20.0");
        let cfg = Config::from_str(&text, "wide.toml").expect("valid otherwise");
        let e = cfg.workspace_margin().expect_err("no room");
        assert!(e.message.contains("limits.following_error_deg = 20"), "{e}");
        assert!(
            e.key
                .as_deref()
                .is_some_and(|k| k.starts_with("limits.workspace_")),
            "{e:?}"
        );
    }

    fn dualv_config_text() -> String {
        crate::schema::defaults::EMBEDDED_TOML.to_owned()
    }

    #[test]
    fn the_published_region_agrees_with_the_direct_analysis_at_every_grid_pose() {
        let cfg = Config::embedded_default();
        let kin = Kinematics::new(&cfg.geometry()).expect("kinematics");
        let survey = cfg.region_survey().expect("survey");
        for (gains, law, step) in [
            ("soft", LawKind::RiseAdaptiveTorque, 1),
            ("soft", LawKind::Pd, 7),
            ("tuned", LawKind::Rise, 7),
            ("paper", LawKind::ComputedTorque, 7),
        ] {
            let region = cfg.stable_region_from(&survey, gains, law).expect("region");
            let (mut agree, mut stable) = (0, 0);
            for it in 0..region.theta_rad.len() {
                for iy in 0..region.y_m.len() {
                    for ix in (0..region.x_m.len()).step_by(step) {
                        let pose = Pose::new(region.x_m[ix], region.y_m[iy], region.theta_rad[it]);
                        let direct = cfg
                            .pose_stability(&kin, gains, law, &pose)
                            .expect("known set")
                            .is_some_and(|p| p.report.stable);
                        assert_eq!(
                            region.at(ix, iy, it),
                            direct,
                            "{gains} {} at {pose:?}",
                            law.name()
                        );
                        agree += 1;
                        stable += usize::from(direct);
                    }
                }
            }
            assert!(agree > 1000, "{agree}");
            if gains == "soft" && law == LawKind::RiseAdaptiveTorque {
                // The shipped soft set is not stable over the whole box: the region has
                // an edge to agree on.
                assert!(
                    stable < agree && stable > agree * 9 / 10,
                    "{stable} of {agree}"
                );
            }
        }
    }

    #[test]
    fn soft_is_stable_below_an_inertia_met_near_the_far_face_and_the_rows_say_where() {
        let cfg = Config::embedded_default();
        let region = cfg
            .stable_region("soft", LawKind::RiseAdaptiveTorque)
            .expect("region");
        assert_eq!(
            region.stable_inertias_kgm2.len(),
            1,
            "{:?}",
            region.stable_inertias_kgm2
        );
        let [lo, hi] = region.stable_inertias_kgm2[0];
        assert_eq!(
            lo, region.scanned_kgm2[0],
            "stable down to the smallest inertia scanned"
        );
        assert!((hi - 0.2905).abs() < 5e-4, "{hi}");
        let gains = cfg.gain_set("soft").expect("soft");
        let at = |j: f64| {
            cfg.loop_stability(&gains, LawKind::Rise, &[j])
                .expect("report")
                .stable
        };
        assert!(at(hi * (1.0 - 1e-6)) && !at(hi * (1.0 + 1e-6)));
        let rows = region.rows();
        let centre = rows
            .iter()
            .find(|r| r.theta_rad.abs() < 1e-9)
            .expect("θ = 0");
        let [y0, y1] = centre.y_m.expect("a band");
        assert!((y0 + 0.08).abs() < 1e-12, "down to the near face: {y0}");
        assert!((0.064..0.075).contains(&y1), "{y1}");
        let all = region.all_theta_y_m().expect("a band for every θ");
        assert!(all[1] <= y1);
        // The stiffer sets are stable over the whole box.
        for gains in ["tuned", "paper"] {
            let r = cfg
                .stable_region(gains, LawKind::RiseAdaptiveTorque)
                .expect("region");
            assert_eq!(r.count().0, r.count().1, "{gains}");
        }
    }
}
