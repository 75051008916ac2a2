//! Where the service lets the plate go (`docs/service.md`, "Targets"): every target and
//! waypoint inside the workspace box shrunk by the margin (the pose error the
//! following-error check lets through), every path inside the stable region of the
//! running gain set and law, and the words of a refusal that says which. The margin and
//! the region of every gain set and loop are computed once, at start; the checks run on
//! the command thread.

use dualv_config::{Config, PoseInertias, StableRegion, WorkspaceMargin};
use dualv_controller::{Kinematics, LawKind, Pose, QuinticMove, Trajectory};
use serde_json::{Value, json};

use super::plan::ServiceFault;
use dualv_runtime::control::FaultReason;

/// How far outside the workspace box `recover` starts from: x and y (m).
pub const RECOVER_MAX_OUTSIDE_M: f64 = 0.005;
/// ... and θ (degrees).
pub const RECOVER_MAX_OUTSIDE_DEG: f64 = 2.0;
/// Peak speeds of the recovery move: a quarter of the shipped approach speeds.
pub const RECOVER_SPEED_M_S: f64 = 0.005;
pub const RECOVER_SPEED_DEG_S: f64 = 5.0;
/// Shortest recovery move (s).
pub const RECOVER_MIN_DURATION_S: f64 = 0.5;
/// Step of the region check along a path (s): that of the stability check's own survey.
const PATH_SAMPLE_S: f64 = 0.01;

const AXIS: [&str; 3] = ["x", "y", "θ"];
const KEY: [&str; 3] = [
    "limits.workspace_x_m",
    "limits.workspace_y_m",
    "limits.workspace_theta_deg",
];

/// The loop the stability analysis uses for `law` (the three RISE laws share one).
fn loop_of(law: LawKind) -> LawKind {
    match law {
        LawKind::Rise | LawKind::RiseAdaptive | LawKind::RiseAdaptiveTorque => LawKind::Rise,
        other => other,
    }
}

fn loop_name(law: LawKind) -> &'static str {
    match loop_of(law) {
        LawKind::Rise => "rise",
        other => other.name(),
    }
}

/// Axis `i`'s value in the unit the messages use (mm, or degrees for θ).
fn shown(i: usize, v: f64) -> f64 {
    if i == 2 { v.to_degrees() } else { v * 1e3 }
}

fn unit(i: usize) -> &'static str {
    if i == 2 { "°" } else { " mm" }
}

/// "(12.30 mm, -80.00 mm, 0.000°)".
pub fn pose_text(p: &Pose) -> String {
    format!(
        "({:.2} mm, {:.2} mm, {:.3}°)",
        p.x * 1e3,
        p.y * 1e3,
        p.z.to_degrees()
    )
}

/// "[-80.0, 64.0]" of a range in the unit of axis `i`.
fn range_text(i: usize, r: [f64; 2], digits: usize) -> String {
    format!("[{:.digits$}, {:.digits$}]", shown(i, r[0]), shown(i, r[1]))
}

/// The service's view of the margin and the regions.
#[derive(Debug)]
pub struct Targets {
    pub margin: WorkspaceMargin,
    kin: Kinematics,
    regions: Vec<StableRegion>,
    /// The `status` object of each region, in the order of `regions` (built once).
    summaries: Vec<Value>,
}

impl Targets {
    /// The margin, and the region of every gain set under each of the three loops.
    pub fn new(cfg: &Config) -> Result<Self, String> {
        let margin = cfg.workspace_margin().map_err(|e| e.to_string())?;
        let kin = dualv_runtime::setup::kinematics(cfg)?;
        let survey = cfg.region_survey().map_err(|e| e.to_string())?;
        let mut regions = Vec::new();
        for name in cfg.gains.keys() {
            for law in [LawKind::Rise, LawKind::Pd, LawKind::ComputedTorque] {
                regions.push(
                    cfg.stable_region_from(&survey, name, law)
                        .map_err(|e| e.to_string())?,
                );
            }
        }
        let summaries = regions.iter().map(region_json).collect();
        Ok(Self {
            margin,
            kin,
            regions,
            summaries,
        })
    }

    fn region_index(&self, gains: &str, law: LawKind) -> Option<usize> {
        let l = loop_of(law);
        self.regions
            .iter()
            .position(|r| r.gains == gains && r.law == l)
    }

    /// The region of `gains` under `law` (computed at start).
    pub fn region(&self, gains: &str, law: LawKind) -> Option<&StableRegion> {
        self.region_index(gains, law).map(|i| &self.regions[i])
    }

    /// The `targets` object of `status`: the box targets must lie in, the margin, the
    /// stable region of the running gain set and law, what `recover` does.
    pub fn status_json(&self, gains: &str, law: LawKind) -> Value {
        let m = &self.margin;
        let range = |i: usize| [shown(i, m.min[i]), shown(i, m.max[i])];
        json!({
            "box": {"x_mm": range(0), "y_mm": range(1), "theta_deg": range(2)},
            "margin": {
                "x_mm": shown(0, m.margin[0]),
                "y_mm": shown(1, m.margin[1]),
                "theta_deg": shown(2, m.margin[2]),
                "following_error_deg": m.following_error_rad.to_degrees(),
            },
            "stable_region": self.region_index(gains, law).map(|i| self.summaries[i].clone()),
            "recover": {
                "max_outside_mm": RECOVER_MAX_OUTSIDE_M * 1e3,
                "max_outside_deg": RECOVER_MAX_OUTSIDE_DEG,
                "speed_mm_s": RECOVER_SPEED_M_S * 1e3,
                "speed_deg_s": RECOVER_SPEED_DEG_S,
            },
        })
    }

    /// The box targets must lie in, and why, as one line.
    pub fn margin_text(&self) -> String {
        let m = &self.margin;
        format!(
            "x {} mm, y {} mm, θ {}°: the workspace box (limits.workspace_x_m, workspace_y_m, workspace_theta_deg) shrunk by the largest pose error the following-error check lets through (limits.following_error_deg = {}°: {:.2} mm, {:.2} mm, {:.2}°)",
            range_text(0, [m.min[0], m.max[0]], 2),
            range_text(1, [m.min[1], m.max[1]], 2),
            range_text(2, [m.min[2], m.max[2]], 2),
            m.following_error_rad.to_degrees(),
            shown(0, m.margin[0]),
            shown(1, m.margin[1]),
            shown(2, m.margin[2]),
        )
    }

    /// `Err` with the words of the refusal when `pose` is not in the box targets must lie
    /// in; `subject` names it ("move-to: the target", "run: waypoint 3 of the sequence").
    pub fn check_target(&self, subject: &str, pose: &Pose) -> Result<(), String> {
        let m = &self.margin;
        if m.contains(pose) {
            return Ok(());
        }
        let why: Vec<String> = (0..3)
            .filter_map(|i| {
                let (lo, hi) = (m.min[i], m.max[i]);
                // Distance to the nearer face of the box, against the margin.
                let (face, key_end) = if pose[i] < lo {
                    (m.box_min[i], 0)
                } else if pose[i] > hi {
                    (m.box_max[i], 1)
                } else {
                    return None;
                };
                Some(format!(
                    "{} is {:.3}{} from the face at {}[{key_end}] = {:.2}{} (the margin is {:.2}{})",
                    AXIS[i],
                    shown(i, (pose[i] - face).abs()),
                    unit(i),
                    KEY[i],
                    shown(i, face),
                    unit(i),
                    shown(i, m.margin[i]),
                    unit(i)
                ))
            })
            .collect();
        Err(format!(
            "{subject} {} lies outside the box targets must lie in, {}, so that tracking it cannot leave the box before a following error faults: {}",
            pose_text(pose),
            self.margin_text(),
            why.join("; ")
        ))
    }

    /// `None` when `pose` is in the region of `gains` under `law` (or unreachable: the
    /// configuration's checks name that); otherwise why not, with the analysis' numbers.
    pub fn region_problem(
        &self,
        cfg: &Config,
        pose: &Pose,
        gains: &str,
        law: LawKind,
    ) -> Option<String> {
        let region = self.region(gains, law)?;
        let j = cfg.pose_inertias(&self.kin, pose)?;
        if region.inertias_stable(&j) {
            return None;
        }
        Some(self.region_refusal(cfg, pose, region, &j, law))
    }

    fn region_refusal(
        &self,
        cfg: &Config,
        pose: &Pose,
        region: &StableRegion,
        j: &PoseInertias,
        law: LawKind,
    ) -> String {
        let analysis = cfg
            .pose_stability(&self.kin, &region.gains, law, pose)
            .ok()
            .flatten()
            .map(|p| p.report);
        let numbers = match analysis {
            Some(r) => format!(
                "there the joint inertia reaches J = {:.4} kg·m², where the linearised joint loop has spectral radius {:.5} (required < {:.5}: its slowest mode decays at {:.2}/s)",
                r.inertia_kgm2, r.spectral_radius, r.required_radius, r.decay_rate_per_s
            ),
            None => format!(
                "there the joint inertias are {:.4} and {:.4} kg·m²",
                j.low_kgm2, j.high_kgm2
            ),
        };
        let it = nearest(&region.theta_rad, pose.z);
        let row = region.rows().get(it).copied();
        let band = match row.and_then(|r| r.y_m) {
            Some(y) => format!(
                "at θ = {:.0}° the region holds every x for y in {} mm",
                row.map_or(0.0, |r| r.theta_rad.to_degrees()),
                range_text(1, y, 1)
            ),
            None => "no y holds every x at this θ".to_owned(),
        };
        format!(
            "lies outside the region where gain set `{}` is stable under law {} at control.rate_hz = {} Hz ({} period of actuation delay): {numbers}; the set is stable for {}, and {band} (`dualvd check-config` and `ctl status` show the region); choose a pose inside it, a gain set stable there (`run --gains`), or raise the rate",
            region.gains,
            law.name(),
            region.rate_hz,
            region.delay_periods,
            inertia_text(region)
        )
    }

    /// The region along a quintic, every [`PATH_SAMPLE_S`] and at its end.
    pub fn check_path(
        &self,
        cfg: &Config,
        what: &str,
        path: &QuinticMove,
        gains: &str,
        law: LawKind,
    ) -> Result<(), String> {
        let n = (path.duration_s / PATH_SAMPLE_S).ceil().max(1.0) as usize;
        for k in (0..=n).rev() {
            // The end first: a target outside is said as such.
            let t = (k as f64 * PATH_SAMPLE_S).min(path.duration_s);
            let pose = path.sample(t).pose;
            if let Some(why) = self.region_problem(cfg, &pose, gains, law) {
                return Err(if k == n {
                    format!("{what}: the target {} {why}", pose_text(&pose))
                } else {
                    format!(
                        "{what}: the path from {} passes {} at t = {t:.2} s, which {why}",
                        pose_text(&path.from),
                        pose_text(&pose)
                    )
                });
            }
        }
        Ok(())
    }

    /// A run's waypoints in the box targets must lie in, and its approach and one cycle
    /// of its moves in the region.
    pub fn check_run(
        &self,
        cfg: &Config,
        approach: &QuinticMove,
        trajectory: &Trajectory,
        gains: &str,
        law: LawKind,
    ) -> Result<(), String> {
        let w = trajectory.waypoints();
        for (i, p) in w.iter().enumerate() {
            self.check_target(&format!("run: waypoint {} of the sequence", i + 1), p)?;
        }
        self.check_path(
            cfg,
            "run (approach from the held pose)",
            approach,
            gains,
            law,
        )?;
        for (i, pair) in w.windows(2).enumerate() {
            let m = QuinticMove {
                from: pair[0],
                to: pair[1],
                duration_s: trajectory.move_duration_s(),
            };
            self.check_path(
                cfg,
                &format!("run: move {} of the sequence", i + 1),
                &m,
                gains,
                law,
            )?;
        }
        Ok(())
    }

    /// How far `pose` lies outside the workspace box, in words; `None` inside.
    pub fn explain_outside(&self, pose: &Pose) -> Option<String> {
        let m = &self.margin;
        let out = m.outside_box(pose);
        let parts: Vec<String> = (0..3)
            .filter(|&i| out[i] > 0.0)
            .map(|i| {
                let (side, end, face) = if pose[i] < m.box_min[i] {
                    ("below", 0, m.box_min[i])
                } else {
                    ("above", 1, m.box_max[i])
                };
                format!(
                    "{} {:.3}{} {side} {}[{end}] = {:.2}{}",
                    AXIS[i],
                    shown(i, out[i]),
                    unit(i),
                    KEY[i],
                    shown(i, face),
                    unit(i)
                )
            })
            .collect();
        if parts.is_empty() {
            return None;
        }
        Some(format!(
            "plate outside the workspace box at {}: {}",
            pose_text(pose),
            parts.join(", ")
        ))
    }

    /// Whether `pose` is outside the box by no more than `recover` moves it from.
    pub fn within_recover_reach(&self, pose: &Pose) -> bool {
        let out = self.margin.outside_box(pose);
        out[0] <= RECOVER_MAX_OUTSIDE_M
            && out[1] <= RECOVER_MAX_OUTSIDE_M
            && out[2] <= RECOVER_MAX_OUTSIDE_DEG.to_radians()
    }

    /// What to do about a plate outside the box, for a refusal.
    pub fn recover_hint(&self, pose: &Pose) -> String {
        if self.within_recover_reach(pose) {
            "`dualvd ctl recover` brings it back into the box (it says what it would do; `--confirm` does it)".to_owned()
        } else {
            format!(
                "that is further out than `recover` moves it from ({} mm in x and y, {}° in θ): with the drives off, bring the plate back into the box by hand, then `fault-reset`",
                RECOVER_MAX_OUTSIDE_M * 1e3,
                RECOVER_MAX_OUTSIDE_DEG
            )
        }
    }

    /// A check's fault in words that name the limit it broke.
    pub fn explain_check(&self, cfg: &Config, reason: &FaultReason) -> String {
        let l = &cfg.limits;
        match *reason {
            FaultReason::Workspace { pose } => {
                let p = Pose::new(pose[0], pose[1], pose[2]);
                match self.explain_outside(&p) {
                    Some(text) => format!("{text}; {}", self.recover_hint(&p)),
                    None => reason.to_string(),
                }
            }
            FaultReason::JointRange { axis, position_rad } => format!(
                "joint {} at {:.3}° is outside [{}, {}]° (limits.joint_min_deg[{axis}], limits.joint_max_deg[{axis}])",
                axis + 1,
                position_rad.to_degrees(),
                l.joint_min_deg[axis],
                l.joint_max_deg[axis]
            ),
            FaultReason::EncoderConsistency { residual_m } => format!(
                "the redundant encoders disagree: | |P1P2| - d | = {:.4} mm (limits.encoder_consistency_mm = {}; `dualvd calibrate`)",
                residual_m.abs() * 1e3,
                l.encoder_consistency_mm
            ),
            other => other.to_string(),
        }
    }

    /// The refusal of a `fault-reset`, `enable` or `recover` whose drives did their part
    /// and the service is in Fault after all: the drives' own failure, or a check that
    /// faulted again at once (named, with what to do).
    pub fn transition_refusal(
        &self,
        cfg: &Config,
        kind: &str,
        fault: Option<ServiceFault>,
        still_stepping: bool,
    ) -> String {
        match fault {
            Some(ServiceFault::Safety(FaultReason::Drive(_)))
            | Some(ServiceFault::EmergencyStop)
            | None => format!(
                "`{kind}`: the drives did not get there{}; the service is in Fault ({})",
                if still_stepping { " in time" } else { "" },
                fault.map_or_else(|| "no detail".to_owned(), |f| f.to_string())
            ),
            Some(_) if still_stepping => {
                format!("`{kind}`: the drives did not get there in time; the service is in Fault")
            }
            Some(ServiceFault::Safety(reason)) => format!(
                "`{kind}`: the drives did their part, but a check faulted again at once (the service is in Fault, torque off): {}",
                self.explain_check(cfg, &reason)
            ),
        }
    }
}

/// What `check-config` prints about the targets: the box they must lie in, a warning
/// for each waypoint of the configuration's trajectory outside it (`serve` refuses to
/// `run` it), and the stable region of every gain set under each loop.
pub fn check_config_lines(cfg: &Config) -> Vec<String> {
    let t = match Targets::new(cfg) {
        Ok(t) => t,
        Err(e) => return vec![format!("targets: {e}")],
    };
    let mut out = vec![format!(
        "targets of `serve` (move-to, run): {}",
        t.margin_text()
    )];
    if let Ok(poses) = cfg.sequence_poses() {
        for (name, pose) in cfg.trajectory.sequence.iter().zip(&poses) {
            if !t.margin.contains(pose) && !out.iter().any(|l| l.contains(&format!("`{name}`"))) {
                out.push(format!(
                    "warning: waypoint `{name}` {} lies outside the box targets must lie in: `serve` refuses to `run` this trajectory",
                    pose_text(pose)
                ));
            }
        }
    }
    if let Some(r) = t.regions.first() {
        out.push(format!(
            "stable region at {} Hz, {} period(s) of actuation delay, on a {} × {} × {} grid of the workspace box ({}) (the per-pose check of `serve`):",
            r.rate_hz,
            r.delay_periods,
            r.x_m.len(),
            r.y_m.len(),
            r.theta_rad.len(),
            grid_steps(r)
        ));
    }
    for r in &t.regions {
        let lead = if r.law == LawKind::Rise {
            format!("  gains \"{}\": rise", r.gains)
        } else {
            format!("      {}", loop_name(r.law))
        };
        out.push(format!("{lead} {}", region_text(r)));
    }
    out
}

/// Index of the value of `values` nearest `v`.
fn nearest(values: &[f64], v: f64) -> usize {
    values
        .iter()
        .enumerate()
        .min_by(|a, b| (a.1 - v).abs().total_cmp(&(b.1 - v).abs()))
        .map_or(0, |(i, _)| i)
}

/// "J ≤ 0.2905 kg·m²" or the intervals.
fn inertia_text(r: &StableRegion) -> String {
    let [s0, s1] = r.scanned_kgm2;
    let parts: Vec<String> = r
        .stable_inertias_kgm2
        .iter()
        .map(|&[lo, hi]| match (lo <= s0, hi >= s1) {
            (true, true) => format!("every J from {s0:.4} to {s1:.4} kg·m²"),
            (true, false) => format!("J ≤ {hi:.4} kg·m²"),
            (false, true) => format!("J ≥ {lo:.4} kg·m²"),
            (false, false) => format!("J in [{lo:.4}, {hi:.4}] kg·m²"),
        })
        .collect();
    if parts.is_empty() {
        format!("no J from {s0:.4} to {s1:.4} kg·m²")
    } else {
        parts.join(" or ")
    }
}

/// "10 mm × 2 mm × 5°".
fn grid_steps(r: &StableRegion) -> String {
    let step = |v: &[f64]| if v.len() > 1 { v[1] - v[0] } else { 0.0 };
    format!(
        "{:.3} mm × {:.3} mm × {:.3}°",
        step(&r.x_m) * 1e3,
        step(&r.y_m) * 1e3,
        step(&r.theta_rad).to_degrees()
    )
    .replace(".000", "")
}

/// The region in one line: the inertias, the share of the grid, the y band per θ.
pub fn region_text(r: &StableRegion) -> String {
    let (n, all) = r.count();
    if n == all {
        return format!(
            "stable for {}: the whole box ({n} of {all} grid poses)",
            inertia_text(r)
        );
    }
    // Consecutive θ rows with the same band, merged.
    let rows = r.rows();
    let mut groups: Vec<(f64, f64, Option<[f64; 2]>)> = Vec::new();
    for row in &rows {
        match groups.last_mut() {
            Some(g) if g.2 == row.y_m => g.1 = row.theta_rad,
            _ => groups.push((row.theta_rad, row.theta_rad, row.y_m)),
        }
    }
    let bands: Vec<String> = groups
        .iter()
        .map(|(t0, t1, y)| {
            let theta = if t0 == t1 {
                format!("θ {:.0}°", t0.to_degrees())
            } else {
                format!("θ {:.0}..{:.0}°", t0.to_degrees(), t1.to_degrees())
            };
            match y {
                Some(y) => format!("{theta}: y {} mm", range_text(1, *y, 1)),
                None => format!("{theta}: none"),
            }
        })
        .collect();
    format!(
        "stable for {}: {n} of {all} grid poses; every x stable for {}",
        inertia_text(r),
        bands.join(", ")
    )
}

/// The `status` object of one region.
fn region_json(r: &StableRegion) -> Value {
    let (n, all) = r.count();
    let [s0, s1] = r.scanned_kgm2;
    let step = |v: &[f64], i: usize| {
        if v.len() > 1 {
            shown(i, v[1] - v[0])
        } else {
            0.0
        }
    };
    json!({
        "gains": r.gains,
        "loop": loop_name(r.law),
        "rate_hz": r.rate_hz,
        "delay_periods": r.delay_periods,
        // An open end (null): stable as far as the scan went.
        "stable_inertia_kgm2": r.stable_inertias_kgm2.iter().map(|&[lo, hi]| {
            json!([if lo <= s0 { Value::Null } else { json!(lo) }, if hi >= s1 { Value::Null } else { json!(hi) }])
        }).collect::<Vec<_>>(),
        "scanned_inertia_kgm2": [s0, s1],
        "grid_step": {"x_mm": step(&r.x_m, 0), "y_mm": step(&r.y_m, 1), "theta_deg": step(&r.theta_rad, 2)},
        "grid_poses": all,
        "stable_poses": n,
        "rows": r.rows().iter().map(|row| json!({
            "theta_deg": row.theta_rad.to_degrees(),
            "y_mm": row.y_m.map(|y| [y[0] * 1e3, y[1] * 1e3]),
        })).collect::<Vec<_>>(),
        "text": region_text(r),
    })
}
