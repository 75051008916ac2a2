//! The dualv daemon as a library: the commands that drive the robot (`run`, `serve`,
//! `calibrate`), the drive they open (`drive`), and the configuration check. The real-time machinery and the control
//! step are in `dualv-runtime`, the offline lab in `dualv-lab`; `main.rs` is only the
//! command line.

#[cfg(target_os = "linux")]
pub mod calibrate;
pub mod check;
pub mod drive;
#[cfg(all(target_os = "linux", feature = "emulator"))]
pub mod emulate;
pub mod exit;
pub mod run;
pub mod serve;
