//! The control step shared by the real-time loop and the offline scheduler:
//! feedback → safety checks → law → torque clamp, plus the fixed-size telemetry record.

pub mod record;
pub mod safety;
pub mod sequencer;
pub mod step;

pub use record::TelemetryRecord;
pub use safety::{FaultReason, SafetyChecks, SafetyLimits};
pub use step::{ControlStep, CycleOutput, Period, PeriodError};
