//! Offline runs on the simulated plant: the same control step as the daemon, stepped as
//! fast as the CPU allows, writing telemetry, metrics, and (for `compare`) a report.

pub mod files;
pub mod simulate;

pub use simulate::{SimulationOptions, SimulationResult, run_simulation};
