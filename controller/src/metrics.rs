//! Streaming accumulators of the paper's criteria, eqs. (18)–(20): `RMS_exy`, `RMS_eθ`
//! and the energy `E = Σᵢ Σⱼ |γᵢ(j)|`, summed on every sample they are fed (the control
//! rate, which reports state next to E).

use crate::kinematics::{Joints, Pose};

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Criteria {
    samples: u64,
    sum_ex2: f64,
    sum_ey2: f64,
    sum_etheta2: f64,
    energy_nm: f64,
    peak_abs_torque_nm: f64,
    /// Largest |ex|, |ey| (m) and |eθ| (rad): the error envelopes of the paper's Figs. 4, 7.
    peak_abs_error: [f64; 3],
}

/// The criteria's values at one point of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CriteriaSummary {
    pub samples: u64,
    /// `sqrt(RMS(ex)² + RMS(ey)²)` (m).
    pub rms_exy_m: f64,
    /// `RMS(eθ)` (rad).
    pub rms_etheta_rad: f64,
    /// `Σ |γ|` over the four actuators and every sample (N·m).
    pub energy_nm: f64,
    /// `E / (4 k)` (N·m).
    pub mean_abs_torque_nm: f64,
    pub peak_abs_torque_nm: f64,
    /// Largest |ex| (m), |ey| (m) and |eθ| (rad) over the samples.
    pub peak_abs_ex_m: f64,
    pub peak_abs_ey_m: f64,
    pub peak_abs_etheta_rad: f64,
}

impl Criteria {
    /// Add one sample: desired and measured pose, applied joint torques.
    pub fn add(&mut self, desired: &Pose, measured: &Pose, torque_nm: &Joints) {
        let e = desired - measured;
        self.samples += 1;
        self.sum_ex2 += e.x * e.x;
        self.sum_ey2 += e.y * e.y;
        self.sum_etheta2 += e.z * e.z;
        self.energy_nm += torque_nm.abs().sum();
        self.peak_abs_torque_nm = self.peak_abs_torque_nm.max(torque_nm.amax());
        for (peak, v) in self.peak_abs_error.iter_mut().zip([e.x, e.y, e.z]) {
            *peak = peak.max(v.abs());
        }
    }

    pub fn summary(&self) -> CriteriaSummary {
        let k = self.samples.max(1) as f64;
        CriteriaSummary {
            samples: self.samples,
            rms_exy_m: (self.sum_ex2 / k + self.sum_ey2 / k).sqrt(),
            rms_etheta_rad: (self.sum_etheta2 / k).sqrt(),
            energy_nm: self.energy_nm,
            mean_abs_torque_nm: self.energy_nm / (4.0 * k),
            peak_abs_torque_nm: self.peak_abs_torque_nm,
            peak_abs_ex_m: self.peak_abs_error[0],
            peak_abs_ey_m: self.peak_abs_error[1],
            peak_abs_etheta_rad: self.peak_abs_error[2],
        }
    }
}
