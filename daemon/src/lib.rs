//! The dualv daemon as a library: the control step, the offline scheduler and reports,
//! and the real-time machinery. `main.rs` is only the command line.

pub mod control;
pub mod offline;
pub mod progress;
#[allow(dead_code)]
pub mod rt;
pub mod setup;
