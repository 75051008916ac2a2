//! Drives for dualv: the [`Drive`] trait the control cycle talks to, the loopback drive on
//! the simulated plant, and (on Linux) the CiA 402 backend over SocketCAN.

pub mod can;
pub mod drive;
pub mod loopback;
pub mod plant;

pub use drive::{AXES, Drive, DriveError, DriveStatus, JointFeedback, Transition};
pub use loopback::{FaultInjector, LoopbackDrive};
pub use plant::{
    DriveParams, EncoderNoise, FrictionParams, JointParams, Plant, PlantParams, PlantState,
    SensingParams,
};
