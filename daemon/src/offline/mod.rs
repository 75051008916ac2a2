//! Offline runs on the simulated plant: the same control step as the daemon, stepped as
//! fast as the CPU allows, writing telemetry, metrics, and (for `compare`) a report.

pub mod compare;
pub mod files;
pub mod identify;
pub mod plots;
pub mod simulate;
pub mod stats;
pub mod table;
pub mod tune;

pub use simulate::{
    SeedVariant, SeedsResult, SimulationOptions, SimulationResult, run_seeds, run_simulation,
    run_simulation_variant,
};
