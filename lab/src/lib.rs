//! The dualv offline lab: runs on the simulated plant with the same control step as the
//! daemon, stepped as fast as the CPU allows, writing telemetry, metrics, and (for
//! `compare`) a report; the gain tuner, the parameter identification, and the report and
//! export of finished runs. Linked into `dualvd` by its default feature `lab`; the
//! service build for the robot PC leaves it (plotters, the font, CMA-ES) out.

pub mod compare;
pub mod export;
pub mod fit;
pub mod identify;
pub mod plots;
pub mod progress;
pub mod report;
pub mod simulate;
pub mod stats;
pub mod table;
pub mod tune;

pub use simulate::{
    SeedVariant, SeedsResult, SimulationOptions, SimulationResult, run_seeds, run_simulation,
    run_simulation_variant,
};
