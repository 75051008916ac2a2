//! Drives for dualv: the [`Drive`] trait the control cycle talks to, the loopback drive on
//! the simulated plant, and (on Linux) the CiA 402 backend over SocketCAN.

pub mod can;
pub mod drive;
pub mod loopback;
pub mod plant;

pub use drive::{
    AXES, BlockingSequences, Drive, DriveError, DriveStatus, JointFeedback, Transition,
};
#[cfg(feature = "fault-injection")]
pub use loopback::FaultInjector;
pub use loopback::LoopbackDrive;
pub use plant::{
    DriveParams, EncoderNoise, FrictionParams, JointParams, Plant, PlantParams, PlantState,
    SensingParams,
};
