//! The rigid-body dynamics of the Dual-V in the operational coordinates `X` (Kane /
//! virtual work): with every body's planar twist `v_b = J_b Ẋ` and constant inertia `M_b`,
//! `M(X) Ẍ = Jmᵀ Γ − Σ J_bᵀ M_b (J̇_b Ẋ)`, `M = Σ J_bᵀ M_b J_b`, over the plate, the four
//! cranks (rotation about the motor axis) and the four couplers (mass `m_c` with its
//! centre at mid-length, inertia `I_c` about it).
//!
//! The integrator evaluates this four times per control period, so it is assembled leg
//! by leg from scalars, without the Jacobians of the coupler's centre of mass: a rigid
//! coupler whose centre G is the midpoint of its ends B (crank tip) and C (plate joint)
//! has, exactly, `½ m_c |v_G|² + ½ I_c φ̇² = ¼ m_c |v_B|² + ¼ m_c |v_C|² + ½ ΔI φ̇²` with
//! `ΔI = I_c − m_c l_d²/4` (as `|v_B − v_C| = l_d |φ̇|`). Half its mass rides with the
//! crank tip (an inertia `m_c l_p²/2` about the motor axis), half with the plate joint
//! (`[I₂ | e_r]`, no velocity-product term), and the rotation keeps `ΔI`. The same
//! `M(X)` and bias, fewer terms: the unit tests hold it to the textbook body-by-body
//! assembly with the kinematics' own Jacobians (1e-12). The 3×3 system is solved by a
//! hand-written Cholesky.

use dualv_controller::Joints;
use dualv_controller::kinematics::{Kinematics, KinematicsError, Pose};
use nalgebra::{Matrix3, Vector2};

use super::PlantParams;

/// The bodies' masses and inertias and the geometry, as the evaluation uses them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct RigidBody {
    plate_mass_kg: f64,
    plate_inertia_kgm2: f64,
    /// Crank, rotor and counter-mass plus half the coupler at the crank tip (`m_c l_p²/2`).
    crank_tip_inertia_kgm2: f64,
    /// Half a coupler's mass, at the plate joint.
    half_coupler_mass_kg: f64,
    /// `ΔI = I_c − m_c l_d²/4`.
    coupler_rotation_inertia_kgm2: f64,
    lp_m: f64,
    /// `l_p² − l_d²` (m²) and `1 / (2 l_p)` (1/m): the acos argument of a leg.
    lp2_minus_ld2_m2: f64,
    inv_two_lp_per_m: f64,
    inv_ld2_per_m2: f64,
    /// Base joints `A_i` (m).
    base_m: [[f64; 2]; 4],
    /// The plate joint of leg i is `p + plate_offset_m[i] (cos θ, sin θ)` (legs 1–2 at
    /// `−d/2`, 3–4 at `+d/2`, as `Geometry` defines them).
    plate_offset_m: [f64; 4],
    /// Working modes σ_i as ±1.
    sigma: [f64; 4],
}

/// A symmetric 3×3 matrix by its upper triangle `[m00, m01, m02, m11, m12, m22]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Symmetric3([f64; 6]);

impl Symmetric3 {
    pub(super) fn to_matrix(self) -> Matrix3<f64> {
        let m = self.0;
        Matrix3::new(m[0], m[1], m[2], m[1], m[3], m[4], m[2], m[4], m[5])
    }

    /// Solve `self · a = f` by Cholesky; `None` when the matrix is not positive definite
    /// (as nalgebra's `cholesky()`), NaN included.
    #[inline]
    pub(super) fn solve(&self, f: &Pose) -> Option<Pose> {
        let m = &self.0;
        let l00 = pivot_root(m[0])?;
        let l10 = m[1] / l00;
        let l20 = m[2] / l00;
        let l11 = pivot_root(m[3] - l10 * l10)?;
        let l21 = (m[4] - l20 * l10) / l11;
        let l22 = pivot_root(m[5] - l20 * l20 - l21 * l21)?;
        // L y = f, then Lᵀ a = y.
        let y0 = f.x / l00;
        let y1 = (f.y - l10 * y0) / l11;
        let y2 = (f.z - l20 * y0 - l21 * y1) / l22;
        let a2 = y2 / l22;
        let a1 = (y1 - l21 * a2) / l11;
        let a0 = (y0 - l10 * a1 - l20 * a2) / l00;
        Some(Pose::new(a0, a1, a2))
    }
}

/// The square root of a Cholesky pivot, `None` unless it is positive (NaN is not).
#[inline]
fn pivot_root(d: f64) -> Option<f64> {
    (d > 0.0).then(|| d.sqrt())
}

/// The equations of motion at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Evaluation {
    /// `M(X)`.
    pub(super) mass: Symmetric3,
    /// `Jmᵀ Γ − Σ J_bᵀ M_b J̇_b Ẋ`: the right-hand side for the joint torques Γ given.
    pub(super) force: Pose,
    /// Joint rates `q̇ = Jm Ẋ` (rad/s).
    pub(super) q_dot: Joints,
}

impl Evaluation {
    /// `Ẍ = M⁻¹ force`.
    #[inline]
    pub(super) fn acceleration(&self) -> Result<Pose, KinematicsError> {
        self.mass
            .solve(&self.force)
            .ok_or(KinematicsError::Singular)
    }
}

impl RigidBody {
    pub(super) fn of(p: &PlantParams, kin: &Kinematics) -> Self {
        let g = kin.geometry();
        let (lp, ld, half) = (
            g.crank_length_m,
            g.coupler_length_m,
            g.plate_joint_spacing_m / 2.0,
        );
        Self {
            plate_mass_kg: p.plate_mass_kg,
            plate_inertia_kgm2: p.plate_inertia_kgm2,
            crank_tip_inertia_kgm2: p.crank_inertia_kgm2 + p.coupler_mass_kg / 2.0 * lp * lp,
            half_coupler_mass_kg: p.coupler_mass_kg / 2.0,
            coupler_rotation_inertia_kgm2: p.coupler_inertia_kgm2
                - p.coupler_mass_kg * ld * ld / 4.0,
            lp_m: lp,
            lp2_minus_ld2_m2: lp * lp - ld * ld,
            inv_two_lp_per_m: 0.5 / lp,
            inv_ld2_per_m2: 1.0 / (ld * ld),
            base_m: g.base_joints_m,
            plate_offset_m: [-half, -half, half, half],
            sigma: g.working_modes.map(f64::from),
        }
    }

    /// `M(X)`, `q̇` and the force at pose `pose` (with `(sin θ, cos θ)` given) and
    /// velocity `x_dot`, the joint torques from `joint_torque(i, u_i, q̇_i)` (N·m) with the
    /// crank direction `u_i = (cos q_i, sin q_i)`. Fails where a leg cannot reach.
    #[inline]
    pub(super) fn evaluate(
        &self,
        pose: &Pose,
        (sin_t, cos_t): (f64, f64),
        x_dot: &Pose,
        mut joint_torque: impl FnMut(usize, &Vector2<f64>, f64) -> f64,
    ) -> Result<Evaluation, KinematicsError> {
        let lp = self.lp_m;
        let (vx, vy, omega) = (x_dot.x, x_dot.y, x_dot.z);
        let omega2 = omega * omega;
        let (ia, dj) = (
            self.crank_tip_inertia_kgm2,
            self.coupler_rotation_inertia_kgm2,
        );
        // M's upper triangle and the bias Σ J_bᵀ M_b J̇_b Ẋ − Jmᵀ Γ (negated at the end).
        let (mut m00, mut m01, mut m02, mut m11, mut m12, mut m22) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let (mut b0, mut b1, mut b2) = (0.0, 0.0, 0.0);
        // Σ r_i and Σ |r_i|² for the coupler halves at the plate joints.
        let (mut rx_sum, mut ry_sum, mut r2_sum) = (0.0, 0.0, 0.0);
        let mut q_dot = Joints::zeros();
        for i in 0..4 {
            // The leg's closure (Kinematics::leg_at_pose): r = R(θ) c_i, v = C − A,
            // u = v/h turned by σ acos(c), δ = C − B = v − l_p u.
            let (rx, ry) = (
                self.plate_offset_m[i] * cos_t,
                self.plate_offset_m[i] * sin_t,
            );
            let (ax, ay) = (
                pose.x + rx - self.base_m[i][0],
                pose.y + ry - self.base_m[i][1],
            );
            let h2 = ax * ax + ay * ay;
            let inv_h = h2.sqrt().recip();
            let c = (self.lp2_minus_ld2_m2 + h2) * self.inv_two_lp_per_m * inv_h;
            if !(-1.0..=1.0).contains(&c) {
                return Err(KinematicsError::Unreachable {
                    leg: i,
                    cos_value: c,
                });
            }
            let s = self.sigma[i] * (1.0 - c * c).sqrt();
            let (dx, dy) = (ax * inv_h, ay * inv_h);
            let (ux, uy) = (dx * c - dy * s, dy * c + dx * s);
            let (ex, ey) = (ax - lp * ux, ay - lp * uy);
            // Crank: q̇ᵢ = Jmᵢ Ẋ, Jmᵢ = [δx, δy, r × δ] / (l_p u × δ) (eq. 1), and q̈ᵢ at
            // Ẍ = 0: (|δ̇|² − ω² δ·r + l_p q̇² δ·u) / (l_p u × δ) (Kinematics::jm_dot_xdot).
            let inv_den = (lp * (ux * ey - uy * ex)).recip();
            let (j0, j1, j2) = (ex * inv_den, ey * inv_den, (rx * ey - ry * ex) * inv_den);
            let qd = j0 * vx + j1 * vy + j2 * omega;
            let (ddx, ddy) = (
                vx - omega * ry + lp * qd * uy,
                vy + omega * rx - lp * qd * ux,
            );
            let d_u = ex * ux + ey * uy;
            let d_r = ex * rx + ey * ry;
            let lp_qd2 = lp * qd * qd;
            let jdx = (ddx * ddx + ddy * ddy - omega2 * d_r + lp_qd2 * d_u) * inv_den;
            let crank = jdx * ia - joint_torque(i, &Vector2::new(ux, uy), qd);
            // Coupler rotation φ̇ᵢ = J_φᵢ Ẋ, J_φᵢ = ([−δy, δx, δ·r] − l_p (δ·u) Jmᵢ) / l_d²,
            // and φ̈ᵢ at Ẍ = 0 (Kinematics::coupler_jacobian, coupler_accel_bias).
            let k = lp * d_u;
            let (f0, f1, f2) = (
                (-ey - k * j0) * self.inv_ld2_per_m2,
                (ex - k * j1) * self.inv_ld2_per_m2,
                (d_r - k * j2) * self.inv_ld2_per_m2,
            );
            let phi = (-omega2 * (ex * ry - ey * rx) - lp * jdx * d_u
                + lp_qd2 * (ex * uy - ey * ux))
                * self.inv_ld2_per_m2
                * dj;
            let (wj0, wj1, wj2) = (ia * j0, ia * j1, ia * j2);
            let (wf0, wf1, wf2) = (dj * f0, dj * f1, dj * f2);
            m00 += wj0 * j0 + wf0 * f0;
            m01 += wj0 * j1 + wf0 * f1;
            m02 += wj0 * j2 + wf0 * f2;
            m11 += wj1 * j1 + wf1 * f1;
            m12 += wj1 * j2 + wf1 * f2;
            m22 += wj2 * j2 + wf2 * f2;
            b0 += j0 * crank + f0 * phi;
            b1 += j1 * crank + f1 * phi;
            b2 += j2 * crank + f2 * phi;
            rx_sum += rx;
            ry_sum += ry;
            r2_sum += rx * rx + ry * ry;
            q_dot[i] = qd;
        }
        // The plate and the coupler halves at its joints: J_C = [I₂ | e_r], e_r = (−r_y,
        // r_x), acceleration at Ẍ = 0 of −ω² r.
        let hm = self.half_coupler_mass_kg;
        let plate_mass = self.plate_mass_kg + 4.0 * hm;
        let mass = Symmetric3([
            m00 + plate_mass,
            m01,
            m02 - hm * ry_sum,
            m11 + plate_mass,
            m12 + hm * rx_sum,
            m22 + self.plate_inertia_kgm2 + hm * r2_sum,
        ]);
        b0 -= hm * omega2 * rx_sum;
        b1 -= hm * omega2 * ry_sum;
        Ok(Evaluation {
            mass,
            force: Pose::new(-b0, -b1, -b2),
            q_dot,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualv_controller::Geometry;
    use dualv_controller::kinematics::perp;
    use nalgebra::{Matrix2x3, RowVector3};
    use rand_chacha::ChaCha8Rng;
    use rand_core::{Rng, SeedableRng};

    /// The textbook assembly `M = Σ J_bᵀ M_b J_b`, `b = Σ J_bᵀ M_b J̇_b Ẋ` with the
    /// kinematics' own Jacobians (the plant's form before it was fused leg by leg).
    fn body_by_body(
        p: &PlantParams,
        kin: &Kinematics,
        pose: &Pose,
        x_dot: &Pose,
    ) -> (Matrix3<f64>, Pose) {
        let lp = kin.geometry().crank_length_m;
        let legs = kin.legs_at_pose(pose).expect("reachable");
        let jm = kin.inverse_jacobian(&legs);
        let q_dot = jm * x_dot;
        let jdx = kin.jm_dot_xdot(&legs, &jm, x_dot);
        let j_phi = kin.coupler_jacobian(&legs, &jm);
        let phi_bias = kin.coupler_accel_bias(&legs, &q_dot, &jdx, x_dot.z);
        let omega = x_dot.z;
        let mut mass = Matrix3::from_diagonal(&Pose::new(
            p.plate_mass_kg,
            p.plate_mass_kg,
            p.plate_inertia_kgm2,
        ));
        mass += jm.transpose() * jm * p.crank_inertia_kgm2;
        let mut bias = jm.transpose() * jdx * p.crank_inertia_kgm2;
        for (i, leg) in legs.iter().enumerate() {
            let eu = perp(&leg.u);
            let er = perp(&leg.r);
            let jm_row: RowVector3<f64> = jm.row(i).into_owned();
            let j_elbow: Matrix2x3<f64> = eu * jm_row * lp;
            let j_joint = Matrix2x3::new(1.0, 0.0, er.x, 0.0, 1.0, er.y);
            let j_com = (j_elbow + j_joint) * 0.5;
            let a_elbow: Vector2<f64> = eu * (lp * jdx[i]) - leg.u * (lp * q_dot[i] * q_dot[i]);
            let a_joint: Vector2<f64> = -leg.r * (omega * omega);
            let a_com = (a_elbow + a_joint) * 0.5;
            let j_rot = j_phi.row(i);
            mass += j_com.transpose() * j_com * p.coupler_mass_kg
                + j_rot.transpose() * j_rot * p.coupler_inertia_kgm2;
            bias += j_com.transpose() * a_com * p.coupler_mass_kg
                + j_rot.transpose() * (phi_bias[i] * p.coupler_inertia_kgm2);
        }
        (mass, bias)
    }

    /// States over the workspace, deterministic.
    fn states() -> impl Iterator<Item = (Pose, Pose)> {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut unit = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
        (0..2000).map(move |_| {
            (
                Pose::new(0.04 * unit(), 0.04 * unit(), 0.3 * unit()),
                Pose::new(0.5 * unit(), 0.5 * unit(), 3.0 * unit()),
            )
        })
    }

    #[test]
    fn fused_mass_matrix_and_force_equal_the_body_by_body_assembly() {
        let p = PlantParams::dual_v_default();
        let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
        let body = RigidBody::of(&p, &kin);
        let torque = Joints::new(0.3, -1.2, 0.05, 2.0);
        let mut checked = 0;
        for (pose, x_dot) in states() {
            let Ok(e) = body.evaluate(&pose, pose.z.sin_cos(), &x_dot, |i, _, _| torque[i]) else {
                assert!(kin.legs_at_pose(&pose).is_err(), "fails only out of reach");
                continue;
            };
            let (mass, bias) = body_by_body(&p, &kin, &pose, &x_dot);
            let legs = kin.legs_at_pose(&pose).expect("reachable");
            let jm = kin.inverse_jacobian(&legs);
            let force = jm.transpose() * torque - bias;
            let fused = e.mass.to_matrix();
            assert!(
                (fused - mass).amax() <= 1e-12 * mass.amax(),
                "M differs at {pose:?}: {fused} vs {mass}"
            );
            assert!(
                (e.force - force).amax() <= 1e-12 * force.amax().max(1e-9),
                "force differs at {pose:?}: {} vs {force}",
                e.force
            );
            assert!((e.q_dot - jm * x_dot).amax() <= 1e-12 * e.q_dot.amax().max(1e-9));
            // The hand-written Cholesky solves like nalgebra's.
            let a = e.acceleration().expect("positive definite");
            let expected = mass.cholesky().expect("positive definite").solve(&force);
            assert!((a - expected).amax() <= 1e-10 * expected.amax());
            checked += 1;
        }
        assert!(
            checked > 1000,
            "most sampled states are reachable: {checked}"
        );
    }

    #[test]
    fn the_joint_torque_sees_each_legs_crank_direction_and_rate() {
        let p = PlantParams::dual_v_default();
        let kin = Kinematics::new(&Geometry::dual_v_default()).expect("valid geometry");
        let pose = Pose::new(0.01, -0.02, 0.1);
        let x_dot = Pose::new(0.1, 0.05, -0.4);
        let legs = kin.legs_at_pose(&pose).expect("reachable");
        let q_dot = kin.inverse_jacobian(&legs) * x_dot;
        let mut seen = Vec::new();
        RigidBody::of(&p, &kin)
            .evaluate(&pose, pose.z.sin_cos(), &x_dot, |i, u, qd| {
                seen.push((i, *u, qd));
                0.0
            })
            .expect("reachable");
        assert_eq!(seen.len(), 4);
        for (i, u, qd) in seen {
            assert!((u - legs[i].u).amax() <= 1e-15, "leg {i}");
            assert!((qd - q_dot[i]).abs() <= 1e-12 * q_dot.amax(), "leg {i}");
        }
    }

    #[test]
    fn solve_refuses_a_matrix_that_is_not_positive_definite() {
        let f = Pose::new(1.0, 1.0, 1.0);
        for m in [
            [1.0, 0.0, 0.0, 1.0, 0.0, 0.0],
            [1.0, 2.0, 0.0, 1.0, 0.0, 1.0],
            [-1.0, 0.0, 0.0, 1.0, 0.0, 1.0],
            [f64::NAN, 0.0, 0.0, 1.0, 0.0, 1.0],
        ] {
            assert!(Symmetric3(m).solve(&f).is_none(), "{m:?}");
        }
        let a = Symmetric3([4.0, 1.0, 0.5, 3.0, 0.2, 2.0]);
        let x = a.solve(&f).expect("positive definite");
        assert!((a.to_matrix() * x - f).amax() <= 1e-15);
    }
}
