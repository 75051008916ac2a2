//! Helpers shared by the controller's test files.
#![allow(dead_code)]

use dualv_controller::{Geometry, Kinematics, Pose};
use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};

pub fn kinematics() -> Kinematics {
    Kinematics::new(&Geometry::dual_v_default()).expect("default geometry is valid")
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    let unit = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    lo + (hi - lo) * unit
}

/// A random pose in the box of the Fig. 3 trajectory, with margin.
pub fn random_pose(rng: &mut ChaCha8Rng) -> Pose {
    Pose::new(
        uniform(rng, -0.03, 0.03),
        uniform(rng, -0.05, 0.05),
        uniform(rng, -20f64.to_radians(), 20f64.to_radians()),
    )
}
