//! What the dualv control loop and the offline lab share: the real-time machinery
//! ([`rt`]), the control step ([`control`]), the telemetry sinks ([`telemetry`]), every
//! Config → X mapping of start-up ([`setup`]) and the files that are never half-written
//! ([`fsutil`]). No plotters and no optimiser here: the robot PC's service build links
//! this crate, not the lab.

pub mod control;
pub mod fsutil;
pub mod rt;
pub mod setup;
pub mod telemetry;
