//! Pure maths of the Dual-V controller (Bennehar, Chemori, Pierrot, IROS 2014).
//!
//! No I/O, no threads, no clocks and no heap allocation per step: every type on the hot
//! path is a fixed-size nalgebra matrix. Equation numbers refer to the paper.

pub mod params;

pub use params::{Gains, Geometry, LawKind, LawSettings, NominalModel};
