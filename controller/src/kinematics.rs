//! Closed-form kinematics of the Dual-V (controller-spec §1): IK per working mode, FK by
//! two circle intersections with the redundant-encoder residual, the inverse Jacobian
//! `Jm` (eq. 1) and `J̇m Ẋ`, plus the couplers' angular kinematics used by Γ3 and the plant.

use nalgebra::{Matrix4x3, RowVector3, Vector2, Vector3, Vector4};

use crate::params::Geometry;

/// Operational pose `[x (m), y (m), θ (rad)]`.
pub type Pose = Vector3<f64>;
/// Actuated joint vector (rad, rad/s, N·m).
pub type Joints = Vector4<f64>;

/// Why a kinematic map has no (or no usable) solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KinematicsError {
    /// IK: plate joint out of reach of leg `leg` (0-based); `cos_value` is the acos argument.
    Unreachable { leg: usize, cos_value: f64 },
    /// FK: the two elbows of V `v` (0 = legs 1–2, 1 = legs 3–4) are farther apart than 2 l_d.
    NoAssembly { v: usize },
    /// The geometry itself is unusable (non-positive length, bad working mode...).
    BadGeometry(&'static str),
    /// `Jmᵀ Jm` is not invertible: a parallel singularity.
    Singular,
}

impl std::fmt::Display for KinematicsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            KinematicsError::Unreachable { leg, cos_value } => write!(
                f,
                "leg {} cannot reach its plate joint (acos argument {cos_value:.4}, must be in [-1, 1])",
                leg + 1
            ),
            KinematicsError::NoAssembly { v } => write!(
                f,
                "forward kinematics: the elbows of legs {}-{} are more than two coupler lengths apart",
                2 * v + 1,
                2 * v + 2
            ),
            KinematicsError::BadGeometry(why) => write!(f, "bad geometry: {why}"),
            KinematicsError::Singular => write!(f, "Jm^T Jm is singular (parallel singularity)"),
        }
    }
}

impl std::error::Error for KinematicsError {}

/// The vectors of one leg at a given pose and joint angle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg {
    /// Crank direction `u_i = (cos q_i, sin q_i)`.
    pub u: Vector2<f64>,
    /// Coupler vector `δ_i = C_i − B_i` (|δ_i| = l_d).
    pub delta: Vector2<f64>,
    /// Plate-joint offset in the world frame `r_i = R(θ) c_i`.
    pub r: Vector2<f64>,
    /// Elbow `B_i`.
    pub elbow: Vector2<f64>,
    /// Plate joint `C_i`.
    pub plate_joint: Vector2<f64>,
}

impl Leg {
    /// All vectors zero: the placeholder a leg array starts from before it is filled.
    const ZERO: Leg = Leg {
        u: Vector2::new(0.0, 0.0),
        delta: Vector2::new(0.0, 0.0),
        r: Vector2::new(0.0, 0.0),
        elbow: Vector2::new(0.0, 0.0),
        plate_joint: Vector2::new(0.0, 0.0),
    };
}

/// The four legs at one configuration.
pub type Legs = [Leg; 4];

/// Result of the forward kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForwardSolution {
    pub pose: Pose,
    /// `|P1P2| − d` (m): zero for consistent encoders (redundant sensing check).
    pub consistency_residual_m: f64,
}

/// Planar cross product `a × b = a_x b_y − a_y b_x`.
#[inline]
pub fn cross(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

/// `E a` with `E = [[0, −1], [1, 0]]` (rotation by +90°).
#[inline]
pub fn perp(a: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(-a.y, a.x)
}

/// Closed-form kinematics of one Dual-V geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    geometry: Geometry,
    base: [Vector2<f64>; 4],
    /// `c_i` in the plate frame.
    plate_local: [Vector2<f64>; 4],
    /// FK branch (±1) of each V, fixed from the home pose so FK inverts IK.
    fk_branch: [f64; 2],
}

impl Kinematics {
    /// Build the maps, choosing the FK assembly branch of each V so that FK(IK(X)) = X at
    /// the home pose X = 0 (and by continuity over the whole non-singular workspace).
    pub fn new(geometry: &Geometry) -> Result<Self, KinematicsError> {
        let lengths = [
            geometry.plate_joint_spacing_m,
            geometry.crank_length_m,
            geometry.coupler_length_m,
        ];
        if lengths.iter().any(|l| !(l.is_finite() && *l > 0.0)) {
            return Err(KinematicsError::BadGeometry(
                "lengths must be finite and > 0",
            ));
        }
        if geometry.working_modes.iter().any(|m| *m != 1 && *m != -1) {
            return Err(KinematicsError::BadGeometry(
                "working modes must be -1 or +1",
            ));
        }
        let half = geometry.plate_joint_spacing_m / 2.0;
        let mut kin = Self {
            geometry: *geometry,
            base: geometry.base_joints_m.map(|a| Vector2::new(a[0], a[1])),
            plate_local: [
                Vector2::new(-half, 0.0),
                Vector2::new(-half, 0.0),
                Vector2::new(half, 0.0),
                Vector2::new(half, 0.0),
            ],
            fk_branch: [1.0, 1.0],
        };
        let home = Pose::zeros();
        let q = kin.inverse(&home)?;
        let legs = kin.legs(&home, &q);
        for v in 0..2 {
            let (b1, b2) = (legs[2 * v].elbow, legs[2 * v + 1].elbow);
            let mid = (b1 + b2) / 2.0;
            let normal = perp(&(b2 - b1));
            let side = (legs[2 * v].plate_joint - mid).dot(&normal);
            kin.fk_branch[v] = if side >= 0.0 { 1.0 } else { -1.0 };
        }
        Ok(kin)
    }

    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Plate joint `C_i` and its offset `r_i` at a pose, given `(sin θ, cos θ)` (computed
    /// once per pose, not once per leg).
    #[inline]
    fn plate_joint(
        &self,
        pose: &Pose,
        (s, c): (f64, f64),
        leg: usize,
    ) -> (Vector2<f64>, Vector2<f64>) {
        let v = &self.plate_local[leg];
        let r = Vector2::new(c * v.x - s * v.y, s * v.x + c * v.y);
        (Vector2::new(pose.x, pose.y) + r, r)
    }

    /// Inverse kinematics: `q_i = atan2(C_i − A_i) + σ_i acos((l_p² + h² − l_d²) / (2 l_p h))`.
    pub fn inverse(&self, pose: &Pose) -> Result<Joints, KinematicsError> {
        let lp = self.geometry.crank_length_m;
        let ld = self.geometry.coupler_length_m;
        let mut q = Joints::zeros();
        let sc = pose.z.sin_cos();
        for leg in 0..4 {
            let (c, _) = self.plate_joint(pose, sc, leg);
            let v = c - self.base[leg];
            let h = v.norm();
            let cos_value = (lp * lp + h * h - ld * ld) / (2.0 * lp * h);
            if !(-1.0..=1.0).contains(&cos_value) {
                return Err(KinematicsError::Unreachable { leg, cos_value });
            }
            q[leg] =
                v.y.atan2(v.x) + f64::from(self.geometry.working_modes[leg]) * cos_value.acos();
        }
        Ok(q)
    }

    /// The leg vectors at a consistent (pose, joints) pair.
    pub fn legs(&self, pose: &Pose, q: &Joints) -> Legs {
        let lp = self.geometry.crank_length_m;
        let sc = pose.z.sin_cos();
        std::array::from_fn(|leg| {
            let (c, r) = self.plate_joint(pose, sc, leg);
            let (s, co) = q[leg].sin_cos();
            let u = Vector2::new(co, s);
            let elbow = self.base[leg] + lp * u;
            Leg {
                u,
                delta: c - elbow,
                r,
                elbow,
                plate_joint: c,
            }
        })
    }

    /// The leg vectors at a pose, in the configured working modes, without computing the
    /// joint angles themselves (no atan2/acos/sin/cos per leg): the crank direction is
    /// `v/h` turned by `±acos(c)`. The plant's hot path uses this.
    pub fn legs_at_pose(&self, pose: &Pose) -> Result<Legs, KinematicsError> {
        let sc = pose.z.sin_cos();
        let mut legs = [Leg::ZERO; 4];
        for (i, leg) in legs.iter_mut().enumerate() {
            *leg = self.leg_at_pose(pose, sc, i)?.0;
        }
        Ok(legs)
    }

    /// One leg of [`Self::legs_at_pose`], given `(sin θ, cos θ)` of the pose, with the
    /// base-to-plate-joint vector `v` and the acos argument `c` of its joint angle
    /// `atan2(v) + σ acos(c)`.
    #[inline]
    pub fn leg_at_pose(
        &self,
        pose: &Pose,
        sin_cos_theta: (f64, f64),
        i: usize,
    ) -> Result<(Leg, Vector2<f64>, f64), KinematicsError> {
        let lp = self.geometry.crank_length_m;
        let ld = self.geometry.coupler_length_m;
        let (joint, r) = self.plate_joint(pose, sin_cos_theta, i);
        let v = joint - self.base[i];
        let h = v.norm();
        // One division for the three quotients by h.
        let inv_h = h.recip();
        let cos_value = (lp * lp + h * h - ld * ld) * (0.5 / lp) * inv_h;
        if !(-1.0..=1.0).contains(&cos_value) {
            return Err(KinematicsError::Unreachable { leg: i, cos_value });
        }
        let sin_value =
            f64::from(self.geometry.working_modes[i]) * (1.0 - cos_value * cos_value).sqrt();
        let dir = v * inv_h;
        let u = Vector2::new(
            dir.x * cos_value - dir.y * sin_value,
            dir.y * cos_value + dir.x * sin_value,
        );
        let elbow = self.base[i] + lp * u;
        Ok((
            Leg {
                u,
                delta: joint - elbow,
                r,
                elbow,
                plate_joint: joint,
            },
            v,
            cos_value,
        ))
    }

    /// [`Self::inverse`] and [`Self::legs_at_pose`] at once, sharing the per-leg geometry:
    /// the reference of every control period needs both. The leg vectors come from the
    /// closure's geometry instead of `sin_cos` of the angles, and each angle from its crank
    /// direction with one `atan2` instead of `atan2` and `acos` ([`angle_on_ik_branch`]):
    /// the angles of [`Self::inverse`] to rounding (≤ 1e-14 rad), not bit for bit.
    #[inline]
    pub fn inverse_with_legs(&self, pose: &Pose) -> Result<(Joints, Legs), KinematicsError> {
        let sc = pose.z.sin_cos();
        let mut q = Joints::zeros();
        let mut legs = [Leg::ZERO; 4];
        for (i, leg) in legs.iter_mut().enumerate() {
            let (l, v, cos_value) = self.leg_at_pose(pose, sc, i)?;
            let sigma = f64::from(self.geometry.working_modes[i]);
            q[i] = angle_on_ik_branch(&l.u, &v, sigma, cos_value);
            *leg = l;
        }
        Ok((q, legs))
    }

    /// Forward kinematics from the four joint angles. Each V gives one plate joint; the
    /// pose is their midpoint and direction, and `|P1P2| − d` is returned as a check.
    pub fn forward(&self, q: &Joints) -> Result<ForwardSolution, KinematicsError> {
        let lp = self.geometry.crank_length_m;
        let ld = self.geometry.coupler_length_m;
        let elbow = |leg: usize| {
            let (s, c) = q[leg].sin_cos();
            self.base[leg] + lp * Vector2::new(c, s)
        };
        let mut joints = [Vector2::zeros(); 2];
        for (v, joint) in joints.iter_mut().enumerate() {
            let (b1, b2) = (elbow(2 * v), elbow(2 * v + 1));
            let w = b2 - b1;
            let dist = w.norm();
            let half = dist / 2.0;
            let h2 = ld * ld - half * half;
            if !(h2 >= 0.0 && dist > 0.0) {
                return Err(KinematicsError::NoAssembly { v });
            }
            *joint = (b1 + b2) / 2.0 + self.fk_branch[v] * h2.sqrt() * perp(&w) / dist;
        }
        let span = joints[1] - joints[0];
        let mid = (joints[0] + joints[1]) / 2.0;
        Ok(ForwardSolution {
            pose: Pose::new(mid.x, mid.y, span.y.atan2(span.x)),
            consistency_residual_m: span.norm() - self.geometry.plate_joint_spacing_m,
        })
    }

    /// Inverse Jacobian `Jm` (q̇ = Jm Ẋ): row i = `[δx, δy, r × δ] / (l_p (u × δ))`.
    pub fn inverse_jacobian(&self, legs: &Legs) -> Matrix4x3<f64> {
        let lp = self.geometry.crank_length_m;
        let mut jm = Matrix4x3::zeros();
        for (i, leg) in legs.iter().enumerate() {
            let den = lp * cross(&leg.u, &leg.delta);
            jm.set_row(
                i,
                &(RowVector3::new(leg.delta.x, leg.delta.y, cross(&leg.r, &leg.delta)) / den),
            );
        }
        jm
    }

    /// `J̇m Ẋ`: the joint acceleration at `Ẍ = 0`, from the second derivative of the
    /// closure `|C_i − B_i|² = l_d²`:
    /// `q̈ᵢ = (|δ̇|² − ω² δ·r + l_p q̇² δ·u) / (l_p u × δ)`.
    pub fn jm_dot_xdot(&self, legs: &Legs, jm: &Matrix4x3<f64>, x_dot: &Pose) -> Joints {
        let lp = self.geometry.crank_length_m;
        let q_dot = jm * x_dot;
        let omega = x_dot.z;
        let p_dot = Vector2::new(x_dot.x, x_dot.y);
        Joints::from_fn(|i, _| {
            let leg = &legs[i];
            let delta_dot = p_dot + omega * perp(&leg.r) - lp * q_dot[i] * perp(&leg.u);
            (delta_dot.norm_squared() - omega * omega * leg.delta.dot(&leg.r)
                + lp * q_dot[i] * q_dot[i] * leg.delta.dot(&leg.u))
                / (lp * cross(&leg.u, &leg.delta))
        })
    }

    /// Angular-velocity Jacobian of the couplers (φ̇ = J_φ Ẋ, φ_i = atan2 δ_i):
    /// row i = `([−δy, δx, δ·r] − l_p (δ·u) Jm_i) / l_d²`.
    pub fn coupler_jacobian(&self, legs: &Legs, jm: &Matrix4x3<f64>) -> Matrix4x3<f64> {
        let lp = self.geometry.crank_length_m;
        let ld2 = self.geometry.coupler_length_m.powi(2);
        let mut j = Matrix4x3::zeros();
        for (i, leg) in legs.iter().enumerate() {
            let d = &leg.delta;
            let row = RowVector3::new(-d.y, d.x, d.dot(&leg.r)) - lp * d.dot(&leg.u) * jm.row(i);
            j.set_row(i, &(row / ld2));
        }
        j
    }

    /// Coupler angular acceleration at `Ẍ = 0`:
    /// `φ̈ᵢ = (−ω² δ × r − l_p q̈ᵢ (δ·u) + l_p q̇ᵢ² δ × u) / l_d²`, with q̈ = J̇m Ẋ.
    pub fn coupler_accel_bias(
        &self,
        legs: &Legs,
        q_dot: &Joints,
        jm_dot_xdot: &Joints,
        omega: f64,
    ) -> Vector4<f64> {
        let lp = self.geometry.crank_length_m;
        let ld2 = self.geometry.coupler_length_m.powi(2);
        Vector4::from_fn(|i, _| {
            let leg = &legs[i];
            (-omega * omega * cross(&leg.delta, &leg.r)
                - lp * jm_dot_xdot[i] * leg.delta.dot(&leg.u)
                + lp * q_dot[i] * q_dot[i] * cross(&leg.delta, &leg.u))
                / ld2
        })
    }

    /// Smallest angle (rad) between a crank and its coupler, away from 0 and π: the
    /// distance to a serial singularity (leg stretched or folded).
    pub fn serial_margin_rad(legs: &Legs) -> f64 {
        legs.iter()
            .map(|leg| {
                let psi = cross(&leg.u, &leg.delta).atan2(leg.u.dot(&leg.delta)).abs();
                psi.min(std::f64::consts::PI - psi)
            })
            .fold(f64::INFINITY, f64::min)
    }
}

/// The joint angle `atan2(v) + σ acos(c)` of [`Kinematics::inverse`] from the crank
/// direction `u` it defines: `u` is `v/|v|` turned by `σ acos(c)`, so the angle is
/// `atan2(u)` up to a multiple of 2π. The multiple comes from a rough evaluation of the
/// formula (error below 0.41 rad: [`rough_atan2`] 0.072, `π/2 (1 − c)` for `acos(c)` 0.33),
/// far inside the 2π between candidates.
#[inline]
fn angle_on_ik_branch(u: &Vector2<f64>, v: &Vector2<f64>, sigma: f64, cos_value: f64) -> f64 {
    use std::f64::consts::{FRAC_PI_2, PI, TAU};
    let angle = u.y.atan2(u.x);
    let rough = rough_atan2(v.y, v.x) + sigma * FRAC_PI_2 * (1.0 - cos_value);
    // The formula lies in (−2π, 2π]: one turn either way at most.
    if rough - angle > PI {
        angle + TAU
    } else if rough - angle < -PI {
        angle - TAU
    } else {
        angle
    }
}

/// `atan2(y, x)` to within 0.072 rad: `atan(t) ≈ π/4 t` on each octant (t ≤ 1), with
/// `atan2`'s signs and quadrants (the sign bits, so that ±0 fall as they do for `atan2`).
#[inline]
fn rough_atan2(y: f64, x: f64) -> f64 {
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let first_quadrant = if ax >= ay {
        FRAC_PI_4 * (ay / ax)
    } else {
        FRAC_PI_2 - FRAC_PI_4 * (ax / ay)
    };
    let upper_half = if x.is_sign_negative() {
        PI - first_quadrant
    } else {
        first_quadrant
    };
    if y.is_sign_negative() {
        -upper_half
    } else {
        upper_half
    }
}

/// Condition number `σmax / σmin` of `Jm` (SVD: offline validation only, never on the hot path).
pub fn condition_number(jm: &Matrix4x3<f64>) -> f64 {
    let sv = jm.singular_values();
    let max = sv.max();
    let min = sv.min();
    if min > 0.0 { max / min } else { f64::INFINITY }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_sin_cos_per_pose_gives_the_same_legs_and_angles_bit_for_bit() {
        let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
        let mut checked = 0;
        for k in 0..2000 {
            let t = k as f64 * 0.01;
            let pose = Pose::new(
                0.04 * (1.3 * t).sin(),
                0.04 * (0.7 * t).cos(),
                0.3 * (0.9 * t).sin(),
            );
            let Ok(q) = kin.inverse(&pose) else {
                assert!(kin.legs_at_pose(&pose).is_err());
                continue;
            };
            // The former per-leg form: rotate c_i by θ with its own sin_cos.
            let (s, c) = pose.z.sin_cos();
            let lp = kin.geometry.crank_length_m;
            let ld = kin.geometry.coupler_length_m;
            for i in 0..4 {
                let v0 = kin.plate_local[i];
                let r = Vector2::new(c * v0.x - s * v0.y, s * v0.x + c * v0.y);
                let v = Vector2::new(pose.x, pose.y) + r - kin.base[i];
                let h = v.norm();
                let cos_value = (lp * lp + h * h - ld * ld) / (2.0 * lp * h);
                let qi =
                    v.y.atan2(v.x) + f64::from(kin.geometry.working_modes[i]) * cos_value.acos();
                assert_eq!(q[i].to_bits(), qi.to_bits());
            }
            let legs = kin.legs(&pose, &q);
            for (a, b) in legs
                .iter()
                .zip(kin.legs_at_pose(&pose).expect("reachable").iter())
            {
                assert!((a.u - b.u).amax() <= 1e-14 && (a.delta - b.delta).amax() <= 1e-14);
                assert_eq!(a.r, b.r);
            }
            checked += 1;
        }
        assert!(checked > 1000, "{checked}");
    }

    #[test]
    fn inverse_with_legs_is_inverse_and_legs_at_pose_and_matches_legs_of_the_angles() {
        let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
        let mut checked = 0;
        let (mut above_pi, mut worst): (usize, f64) = (0, 0.0);
        for k in 0..4000 {
            let t = k as f64 * 0.005;
            let pose = Pose::new(
                0.05 * (1.3 * t).sin(),
                0.05 * (0.7 * t).cos(),
                0.4 * (0.9 * t).sin(),
            );
            let Ok((q, legs)) = kin.inverse_with_legs(&pose) else {
                assert!(kin.inverse(&pose).is_err());
                continue;
            };
            // The same angles as the defining formula, on its branch (some beyond ±π).
            let q_ik = kin.inverse(&pose).expect("reachable");
            worst = worst.max((q - q_ik).amax());
            above_pi += q_ik
                .iter()
                .filter(|a| a.abs() > std::f64::consts::PI)
                .count();
            assert_eq!(legs, kin.legs_at_pose(&pose).expect("reachable"));
            for (a, b) in legs.iter().zip(kin.legs(&pose, &q).iter()) {
                assert!((a.u - b.u).amax() <= 1e-14 && (a.delta - b.delta).amax() <= 1e-14);
                assert_eq!(a.r, b.r);
                assert!((a.elbow - b.elbow).amax() <= 1e-14);
            }
            checked += 1;
        }
        assert!(checked > 1000, "{checked}");
        assert!(above_pi > 10, "the sweep crosses the ±π branch: {above_pi}");
        assert!(worst <= 1e-14, "largest difference from IK {worst:e} rad");
    }

    #[test]
    fn the_rough_atan2_is_within_its_bound_in_every_quadrant() {
        let mut worst: f64 = 0.0;
        for k in 0..100_000 {
            let a = -std::f64::consts::PI + std::f64::consts::TAU * (k as f64 + 0.5) / 100_000.0;
            let (y, x) = (3.0 * a.sin(), 3.0 * a.cos());
            worst = worst.max((rough_atan2(y, x) - y.atan2(x)).abs());
        }
        assert!(worst <= 0.072, "{worst}");
        // atan2's own signs at the axes and at ±0.
        for (y, x) in [
            (0.0, 1.0),
            (1.0, 0.0),
            (0.0, -1.0),
            (-0.0, -1.0),
            (-1.0, 0.0),
        ] {
            let (rough, exact): (f64, f64) = (rough_atan2(y, x), y.atan2(x));
            assert!(
                (rough - exact).abs() <= 1e-15,
                "({y}, {x}): {rough} vs {exact}"
            );
        }
    }
}
