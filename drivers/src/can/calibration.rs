//! Joint calibration of the CAN drives: encoder counts ↔ joint angles per axis, the
//! start-up check of the redundant encoders, and the offsets computed with the plate
//! held at a known pose (`dualvd calibrate`). Nothing here applies torque: the encoders
//! are read with the master in its Ready phase (controlword *shutdown*, target torque 0
//! whatever is asked, see [`CanMaster`]).
//!
//! The map itself, [`JointMap`], lives in `joints` under the master, which applies it
//! every cycle; this module sits above the master (it samples through a [`CanMaster`]).
//!
//! Per axis `i` (`docs/can.md`, "Joint calibration"):
//!
//! - joint angle `q_i = s_i · n_i · 2π / N_i + o_i` with `n_i` the position actual value
//!   0x6064 (increments), `N_i` the increments per revolution, `s_i = ±1` the direction,
//!   `o_i` the offset (rad): `can.encoder_increments_per_rev`, `can.joint_direction`,
//!   `can.joint_offset_rad`;
//! - joint velocity `q̇_i = s_i · v_i · 2π / N_i` (0x606C, increments/s);
//! - drive torque `τ_drive,i = s_i · τ_i`: a reversed axis is commanded with the sign
//!   flipped, so that a positive joint torque still turns the joint the way `q_i` grows.
//!
//! The start-up check ([`check_consistency`]): the forward kinematics of the measured
//! joints returns the redundant-encoder residual `| |P1P2| − d |`; above the tolerance
//! the drives must not be enabled. The residual is one number, so it cannot say for sure
//! which encoder is off; [`single_axis_corrections`] gives, per axis, the smallest change
//! of that axis alone that brings the residual to zero — the axes needing the smallest
//! changes are the likeliest culprits, an axis needing a huge one (or none) is not.
//!
//! The calibration ([`compute_offsets`]): with the plate held at a known pose `X` (a
//! fixture at O), `o_i = IK_i(X) − s_i · n̄_i · 2π / N_i` with `n̄_i` the mean of the
//! samples, IK in the configured working modes.

use std::fmt;
use std::time::Duration;

use dualv_controller::{Joints, Kinematics, KinematicsError, Pose};

// Re-exported: the calibration speaks in this map, and `can::calibration::JointMap`
// was its path before the map moved under the master.
pub use super::joints::JointMap;
use super::master::CanMaster;
use super::transport::bus::CanBus;
use crate::{AXES, Drive, DriveError, DriveStatus};

/// A single-axis correction above this (45°) is not a plausible offset error: that axis
/// is not named as a suspect.
pub const PLAUSIBLE_CORRECTION_RAD: f64 = std::f64::consts::FRAC_PI_4;
/// Half-width of the search for a single-axis correction (rad).
const SEARCH_RANGE_RAD: f64 = std::f64::consts::PI;
/// Step of that search (rad): fine enough not to step over two roots.
const SEARCH_STEP_RAD: f64 = 0.25 * std::f64::consts::PI / 180.0;

/// `|P1P2| − d` (m) of joints `q`, `None` where the two V's do not assemble.
fn residual(kin: &Kinematics, q: &Joints) -> Option<f64> {
    kin.forward(q).ok().map(|f| f.consistency_residual_m)
}

/// Per axis, the smallest change (rad) of that joint alone that brings the residual to
/// zero (within 1e-12 m), or `None` if none does within ±π. A grid search outward from
/// zero (0.25° steps), then bisection on the first sign change.
pub fn single_axis_corrections(kin: &Kinematics, q: &[f64; AXES]) -> [Option<f64>; AXES] {
    let q0 = Joints::from(*q);
    std::array::from_fn(|axis| {
        let f = |delta: f64| {
            let mut qq = q0;
            qq[axis] += delta;
            residual(kin, &qq)
        };
        let r0 = f(0.0)?;
        if r0 == 0.0 {
            return Some(0.0);
        }
        let steps = (SEARCH_RANGE_RAD / SEARCH_STEP_RAD).ceil() as u32;
        let mut prev = [(0.0, Some(r0)); 2];
        for k in 1..=steps {
            for (side, sign) in [1.0f64, -1.0].into_iter().enumerate() {
                let d = sign * f64::from(k) * SEARCH_STEP_RAD;
                let r = f(d);
                if let (Some(a), Some(b)) = (prev[side].1, r)
                    && a.signum() != b.signum()
                {
                    return Some(bisect(&f, prev[side].0, a, d));
                }
                prev[side] = (d, r);
            }
        }
        None
    })
}

fn bisect(f: &dyn Fn(f64) -> Option<f64>, mut lo: f64, f_lo: f64, mut hi: f64) -> f64 {
    let s_lo = f_lo.signum();
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        // Both ends assemble; a point in between that does not is treated like the far
        // side.
        let Some(r) = f(mid) else {
            hi = mid;
            continue;
        };
        if r == 0.0 {
            return mid;
        }
        if r.signum() == s_lo {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The redundant-encoder check of one set of measured joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Consistency {
    /// The measured joints (rad).
    pub joints_rad: [f64; AXES],
    /// `|P1P2| − d` (m); `None`: the two V's do not assemble at all (far-off offsets).
    pub residual_m: Option<f64>,
    /// The tolerance it is judged against (m).
    pub tolerance_m: f64,
    /// The pose the forward kinematics gives, if it assembles.
    pub pose: Option<Pose>,
    /// Per axis, the single-axis change (rad) that brings the residual to zero.
    pub corrections_rad: [Option<f64>; AXES],
}

impl Consistency {
    /// Whether the drives may be enabled.
    pub fn ok(&self) -> bool {
        self.residual_m.is_some_and(|r| r.abs() <= self.tolerance_m)
    }

    /// The axes (0-based) whose offsets look wrong: those whose offset alone, changed by
    /// at most [`PLAUSIBLE_CORRECTION_RAD`], would zero the residual. The residual is one
    /// number: near the symmetric home pose a 2° error on any axis is explained by ~2° on
    /// every axis, so this names candidates, not a culprit. Empty when the check passes
    /// or no single axis explains the residual.
    pub fn suspects(&self) -> Vec<usize> {
        if self.ok() {
            return Vec::new();
        }
        (0..AXES)
            .filter(|&a| {
                self.corrections_rad[a].is_some_and(|c| c.abs() <= PLAUSIBLE_CORRECTION_RAD)
            })
            .collect()
    }
}

fn deg(rad: f64) -> f64 {
    rad.to_degrees()
}

impl fmt::Display for Consistency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.residual_m {
            Some(r) => write!(
                f,
                "redundant-encoder residual | |P1P2| - d | = {:.3} mm (tolerance limits.encoder_consistency_mm = {:.3} mm)",
                r.abs() * 1e3,
                self.tolerance_m * 1e3
            )?,
            None => write!(
                f,
                "the measured joints do not assemble (the elbows of a V are more than two coupler lengths apart)"
            )?,
        }
        write!(
            f,
            "; joints [{}] deg",
            self.joints_rad
                .iter()
                .map(|q| format!("{:.3}", deg(*q)))
                .collect::<Vec<_>>()
                .join(", ")
        )?;
        if let Some(p) = self.pose {
            write!(
                f,
                ", forward kinematics x = {:.2} mm, y = {:.2} mm, theta = {:.2} deg",
                p.x * 1e3,
                p.y * 1e3,
                deg(p.z)
            )?;
        }
        if self.ok() {
            return Ok(());
        }
        let suspects = self.suspects();
        if suspects.is_empty() {
            write!(
                f,
                "; no single-axis offset change within ±45 deg explains it: several offsets (or the directions, increments or geometry) are wrong"
            )?;
        } else {
            write!(
                f,
                "; the offsets that look wrong: {} (the single-axis change of can.joint_offset_rad that zeroes the residual:",
                suspects
                    .iter()
                    .map(|a| format!("axis {}", a + 1))
                    .collect::<Vec<_>>()
                    .join(", ")
            )?;
            for (a, c) in self.corrections_rad.iter().enumerate() {
                match c {
                    Some(c) => write!(f, " axis {} {:+.3} deg", a + 1, deg(*c))?,
                    None => write!(f, " axis {} none", a + 1)?,
                }
                if a + 1 < AXES {
                    write!(f, ",")?;
                }
            }
            write!(f, "; one residual cannot tell the axes apart for certain)")?;
        }
        write!(
            f,
            "; recalibrate with the plate at a known pose: dualvd calibrate --config FILE --drive can"
        )
    }
}

/// The redundant-encoder check of the measured joints `q` (rad).
pub fn check_consistency(kin: &Kinematics, q: &[f64; AXES], tolerance_m: f64) -> Consistency {
    let fk = kin.forward(&Joints::from(*q)).ok();
    let mut c = Consistency {
        joints_rad: *q,
        residual_m: fk.map(|f| f.consistency_residual_m),
        tolerance_m,
        pose: fk.map(|f| f.pose),
        corrections_rad: [None; AXES],
    };
    if !c.ok() {
        c.corrections_rad = single_axis_corrections(kin, q);
    }
    c
}

/// Encoder samples taken with the torque off.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderSamples {
    /// Number of cycles averaged.
    pub samples: usize,
    /// Mean position actual value per axis (increments).
    pub mean_counts: [f64; AXES],
    /// Smallest and largest value seen per axis (the plate must be still).
    pub min_counts: [i32; AXES],
    /// See `min_counts`.
    pub max_counts: [i32; AXES],
}

impl EncoderSamples {
    /// The joint angles (rad) of the mean counts under `map`.
    pub fn joints_rad(&self, map: &JointMap) -> [f64; AXES] {
        std::array::from_fn(|a| map.uncalibrated_rad(a, self.mean_counts[a]) + map.offsets_rad()[a])
    }

    /// Largest spread max − min over the axes (increments).
    pub fn spread_counts(&self) -> i64 {
        (0..AXES)
            .map(|a| i64::from(self.max_counts[a]) - i64::from(self.min_counts[a]))
            .max()
            .unwrap_or(0)
    }
}

/// Read the encoders for `samples` cycles, one every `period`, with the torque off: the
/// master must be brought up ([`Drive::bring_up`]) and not enabled; each cycle is a
/// `read` and a `write` of zero torque, which in the Ready phase sends controlword
/// *shutdown* with target torque 0 (it keeps the master's heartbeat going). Refuses
/// (`NotEnabled`) a master that is enabled, so that no path here can hold torque.
pub fn sample_encoders<B: CanBus + Send>(
    master: &mut CanMaster<B>,
    samples: usize,
    period: Duration,
) -> Result<EncoderSamples, DriveError> {
    let mut sum = [0.0f64; AXES];
    let mut min = [i32::MAX; AXES];
    let mut max = [i32::MIN; AXES];
    let n = samples.max(1);
    for k in 0..n {
        if master.status() != DriveStatus::Disabled {
            return Err(DriveError::NotEnabled);
        }
        master.read()?;
        master.write(&[0.0; AXES])?;
        for axis in 0..AXES {
            let c = master
                .diagnostics(axis)
                .map_or(0, |d| d.position_increments);
            sum[axis] += f64::from(c);
            min[axis] = min[axis].min(c);
            max[axis] = max[axis].max(c);
        }
        if k + 1 < n {
            std::thread::sleep(period);
        }
    }
    Ok(EncoderSamples {
        samples: n,
        mean_counts: sum.map(|s| s / n as f64),
        min_counts: min,
        max_counts: max,
    })
}

/// The result of a calibration at a known pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// The pose the plate was held at.
    pub pose: Pose,
    /// IK of that pose in the configured working modes (rad).
    pub expected_joints_rad: [f64; AXES],
    /// The new `joint_offset_rad`.
    pub offsets_rad: [f64; AXES],
    /// The check of the samples under the configuration's old offsets.
    pub before: Consistency,
    /// The check of the samples under the new offsets (residual ~0 by construction; the
    /// pose must come back as `pose`, else FK and IK disagree on the branch).
    pub after: Consistency,
}

/// `o_i = IK_i(pose) − s_i · n̄_i · 2π / N_i` (see the module documentation), checked by
/// running the start-up check on the samples with the new offsets.
pub fn compute_offsets(
    kin: &Kinematics,
    pose: &Pose,
    map: &JointMap,
    samples: &EncoderSamples,
    tolerance_m: f64,
) -> Result<Calibration, KinematicsError> {
    let q = kin.inverse(pose)?;
    let offsets: [f64; AXES] =
        std::array::from_fn(|a| q[a] - map.uncalibrated_rad(a, samples.mean_counts[a]));
    let before = check_consistency(kin, &samples.joints_rad(map), tolerance_m);
    let after_q: [f64; AXES] =
        std::array::from_fn(|a| map.uncalibrated_rad(a, samples.mean_counts[a]) + offsets[a]);
    let after = check_consistency(kin, &after_q, tolerance_m);
    Ok(Calibration {
        pose: *pose,
        expected_joints_rad: q.into(),
        offsets_rad: offsets,
        before,
        after,
    })
}

impl Calibration {
    /// The `[can]` snippet to paste into the configuration (replacing the section's
    /// `joint_offset_rad`).
    pub fn toml_snippet(&self, samples: &EncoderSamples) -> String {
        let list = |v: &[f64; AXES]| {
            v.iter()
                .map(|x| format!("{x:.12}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        format!(
            "# dualvd calibrate: plate held at x = {} m, y = {} m, theta = {} deg; {} samples, \
             spread {} increments; residual with the new offsets {:.4} mm\n\
             # Put this key in the [can] section of the configuration (replace the old one).\n\
             [can]\n\
             joint_offset_rad = [{}]\n",
            self.pose.x,
            self.pose.y,
            self.pose.z.to_degrees(),
            samples.samples,
            samples.spread_counts(),
            self.after.residual_m.map_or(f64::NAN, |r| r.abs() * 1e3),
            list(&self.offsets_rad),
        )
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::can::config::CanBusConfig;
    use dualv_controller::Geometry;

    fn kin() -> Kinematics {
        Kinematics::new(&Geometry::dual_v_default()).unwrap()
    }

    #[test]
    fn consistent_joints_pass_and_a_shifted_axis_is_diagnosed() {
        let k = kin();
        let tol = 0.5e-3;
        for pose in [
            Pose::zeros(),
            Pose::new(0.02, 0.04, 15f64.to_radians()),
            Pose::new(-0.02, -0.04, -15f64.to_radians()),
        ] {
            let q: [f64; AXES] = k.inverse(&pose).unwrap().into();
            let c = check_consistency(&k, &q, tol);
            assert!(c.ok(), "{c}");
            assert!(c.residual_m.unwrap().abs() < 1e-12);
            assert!(c.suspects().is_empty());
            for axis in 0..AXES {
                let mut bad = q;
                bad[axis] += 2f64.to_radians();
                let c = check_consistency(&k, &bad, tol);
                assert!(!c.ok(), "2 deg on axis {} at {pose:?}: {c}", axis + 1);
                // The correction of the shifted axis alone is exactly −2°.
                let corr = c.corrections_rad[axis].unwrap();
                assert!(
                    (corr.to_degrees() + 2.0).abs() < 1e-6,
                    "axis {}: {}",
                    axis + 1,
                    corr.to_degrees()
                );
                // ... and every correction zeroes the residual.
                for (a, corr) in c.corrections_rad.iter().enumerate() {
                    if let Some(corr) = corr {
                        let mut fixed = bad;
                        fixed[a] += corr;
                        assert!(residual(&k, &Joints::from(fixed)).unwrap().abs() < 1e-9);
                    }
                }
                let text = c.to_string();
                assert!(text.contains("residual"), "{text}");
                assert!(
                    text.contains(&format!("axis {} -2.000 deg", axis + 1)),
                    "{text}"
                );
                assert!(c.suspects().contains(&axis), "{text}");
            }
        }
    }

    #[test]
    fn offsets_from_samples_at_a_known_pose() {
        let k = kin();
        let mut cfg = CanBusConfig::dual_v_default();
        cfg.joint_direction = [1, -1, 1, 1];
        let map = JointMap::new(&cfg);
        let pose = Pose::zeros();
        let q: [f64; AXES] = k.inverse(&pose).unwrap().into();
        // Encoders that read shift + s·q/scale.
        let shift = [1000.0, -2500.0, 0.0, 123_456.0];
        let counts: [f64; AXES] =
            std::array::from_fn(|a| q[a] / map.uncalibrated_rad(a, 1.0) + shift[a]);
        let s = EncoderSamples {
            samples: 1,
            mean_counts: counts,
            min_counts: counts.map(|c| c as i32),
            max_counts: counts.map(|c| c as i32),
        };
        let cal = compute_offsets(&k, &pose, &map, &s, 0.5e-3).unwrap();
        for a in 0..AXES {
            let expect = -map.uncalibrated_rad(a, shift[a]);
            assert!((cal.offsets_rad[a] - expect).abs() < 1e-9, "axis {a}");
        }
        assert!(!cal.before.ok());
        assert!(cal.after.ok());
        let p = cal.after.pose.unwrap();
        assert!(p.norm() < 1e-9, "{p:?}");
        let snippet = cal.toml_snippet(&s);
        let table: toml_probe::Table = toml_probe::parse(&snippet);
        assert_eq!(table.len(), 4);
        for a in 0..AXES {
            assert!((table[a] - cal.offsets_rad[a]).abs() < 1e-11);
        }
    }

    /// A minimal reader of the snippet's one array (the drivers crate has no TOML parser).
    mod toml_probe {
        pub type Table = Vec<f64>;
        pub fn parse(s: &str) -> Table {
            let line = s
                .lines()
                .find(|l| l.starts_with("joint_offset_rad = ["))
                .unwrap();
            line.trim_start_matches("joint_offset_rad = [")
                .trim_end_matches(']')
                .split(", ")
                .map(|x| x.parse().unwrap())
                .collect()
        }
    }
}
