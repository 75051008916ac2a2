//! Pure maths of the Dual-V controller (Bennehar, Chemori, Pierrot, IROS 2014).
//!
//! No I/O, no threads, no clocks and no heap allocation per step: every type on the hot
//! path is a fixed-size nalgebra matrix. Equation numbers refer to the paper.

pub mod dynamics;
pub mod estimator;
pub mod kinematics;
pub mod laws;
pub mod metrics;
pub mod params;
pub mod projector;
pub mod reference;
pub mod safety;
pub mod stability;
pub mod trajectory;

pub use kinematics::{Joints, Kinematics, KinematicsError, Pose};
pub use laws::{Controller, LawOutput};
pub use metrics::{Criteria, CriteriaSummary};
pub use params::{Gains, Geometry, JointLosses, LawKind, LawSettings, NominalModel};
pub use projector::Projection;
pub use reference::ReferenceState;
pub use safety::{Corridor, SafetyLimits};
pub use trajectory::{CartesianSample, FixedPoses, PastEnd, QuinticMove, Trajectory, Waypoints};
