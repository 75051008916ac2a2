//! The dualv daemon as a library: the control step, the offline scheduler and reports,
//! and the real-time machinery. `main.rs` is only the command line.

#[cfg(target_os = "linux")]
pub mod calibrate;
#[cfg(target_os = "linux")]
pub mod can_cmd;
pub mod check_config;
pub mod control;
pub mod fsutil;
pub mod offline;
pub mod progress;
pub mod realtime;
pub mod rt;
pub mod run_cmd;
pub mod service;
pub mod setup;
pub mod telemetry;
