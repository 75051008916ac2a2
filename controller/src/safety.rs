//! The safety limits in SI units, one type for the configuration (which derives them
//! from the file and checks the trajectory against them) and the runtime (which checks
//! every period against them), and the corridor a `recover` may use outside the box.

use crate::kinematics::Pose;

/// The safety limits in SI units (rad, m, N·m): checked every cycle by the runtime,
/// against the trajectory by the configuration's checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits {
    pub torque_nm: f64,
    pub joint_min_rad: [f64; 4],
    pub joint_max_rad: [f64; 4],
    /// Workspace box [min, max] for x (m), y (m), θ (rad).
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    /// |qd − q| per axis (rad).
    pub following_error_rad: f64,
    /// | |P1P2| − d | (m): the redundant-encoder consistency check.
    pub encoder_consistency_m: f64,
    /// 1 / cond(Jm) below this is "near a singularity" (the configuration's checks).
    pub min_conditioning: f64,
    /// Crank–coupler angle margin from 0 and π (rad; the configuration's checks).
    pub serial_margin_rad: f64,
    /// Poses outside the box the pose check accepts too: only while `recover` brings the
    /// plate back in (`None` otherwise).
    pub corridor: Option<Corridor>,
}

/// The straight corridor of a `recover`: the poses within `half_width` (per axis) of the
/// segment from `from` (outside the box) to `to` (inside it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corridor {
    pub from: Pose,
    pub to: Pose,
    /// Per axis x (m), y (m), θ (rad); all > 0.
    pub half_width: [f64; 3],
}

impl SafetyLimits {
    /// Whether a pose lies in the workspace box (a NaN coordinate does not).
    pub fn in_workspace(&self, pose: &Pose) -> bool {
        (0..3).all(|i| pose[i] >= self.workspace_min[i] && pose[i] <= self.workspace_max[i])
    }
}

impl Corridor {
    /// Whether `pose` lies in the corridor: the closest point of the segment in
    /// coordinates scaled by the half widths, then every axis within one half width of it
    /// (a subset of the exact per-axis tube, never more).
    pub fn contains(&self, pose: &Pose) -> bool {
        let w = &self.half_width;
        // Not `*v <= 0.0`: a NaN width must refuse too.
        if !w.iter().all(|v| *v > 0.0) {
            return false;
        }
        let scaled = |v: Pose| Pose::new(v.x / w[0], v.y / w[1], v.z / w[2]);
        let d = scaled(self.to - self.from);
        let r = scaled(pose - self.from);
        let len2 = d.norm_squared();
        let s = if len2 > 0.0 {
            (r.dot(&d) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        // A NaN pose compares false: never inside.
        (r - d * s).amax() <= 1.0
    }
}
