//! Drives for dualv: the [`Drive`] trait the control cycle talks to, the loopback drive on
//! the simulated plant, and (on Linux) the CiA 402 backend over SocketCAN.

pub mod drive;
pub mod plant;

pub use drive::{AXES, Drive, DriveError, DriveStatus, JointFeedback};
pub use plant::{Plant, PlantParams, PlantState};
