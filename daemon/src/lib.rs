//! The dualv daemon as a library: the commands that drive the robot (`run`, `serve`,
//! `calibrate`) and check its configuration. The real-time machinery and the control
//! step are in `dualv-runtime`, the offline lab in `dualv-lab`; `main.rs` is only the
//! command line.

#[cfg(target_os = "linux")]
pub mod calibrate;
#[cfg(target_os = "linux")]
pub mod can_cmd;
pub mod check;
pub mod exit;
pub mod run;
pub mod serve;
