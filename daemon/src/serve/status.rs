//! What the control thread tells the rest of the process: the status snapshot (published
//! every period through the triple buffer) and the records it sends to the recorder.

use dualv_controller::CriteriaSummary;

use super::plan::{Ack, Mode, ServiceFault};
use dualv_runtime::control::TelemetryRecord;

/// What the control thread did with the latest request of one kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StopTaken {
    /// The request sequence taken (0: none yet).
    pub seq: u64,
    /// The cycle (`CycleContext::cycle`) of the period that took it.
    pub cycle: u64,
    pub ack: Ack,
}

/// The state of the service as of one period. `Copy`, fixed size.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Snapshot {
    /// Periods executed (0 before the first).
    pub cycle: u64,
    pub t_s: f64,
    pub mode: Mode,
    /// Approach (true) or trajectory (false) of a run.
    pub approaching: bool,
    pub fault: Option<ServiceFault>,
    pub fault_cycle: u64,
    /// FK of the measured joints (valid when `pose_valid`).
    pub pose: [f64; 3],
    pub pose_valid: bool,
    pub pose_desired: [f64; 3],
    pub q_rad: [f64; 4],
    pub tau_nm: [f64; 4],
    pub theta_hat: [f64; 2],
    pub law: u8,
    pub gains_index: u8,
    /// The held pose (the `from` of the next `move-to` or `run`), while Holding.
    pub hold_pose: [f64; 3],
    /// Experiment in progress (0: none) and how far it is.
    pub experiment: u32,
    pub experiment_elapsed_s: f64,
    pub experiment_duration_s: f64,
    /// Last command the control thread took, what it said, and when.
    pub last_seq: u64,
    pub last_ack: Ack,
    pub last_ack_cycle: u64,
    /// The latest `estop` and `stop` requests of the stop line the control thread took,
    /// with the cycle that took them (`stopline`).
    pub estop_taken: StopTaken,
    pub stop_taken: StopTaken,
    /// Cycle statistics since start.
    pub overruns: u64,
    pub skipped_periods: u64,
    pub wake_latency_max_us: f32,
    pub compute_max_us: f32,
    pub compute_last_us: f32,
    /// Records the recorder ring refused (full).
    pub telemetry_dropped: u64,
    /// Mode or law switches so far (faults and estop excluded: they cut the torque on
    /// purpose), and the torque step (largest |Δτ| component, N·m) at the last and the
    /// largest of them.
    pub switches: u64,
    pub last_switch_step_nm: f64,
    pub max_switch_step_nm: f64,
    /// For comparison: the largest period-to-period torque step while Holding without a
    /// switch (encoder quantisation and noise through the feedback).
    pub max_hold_step_nm: f64,
    /// A SIGTERM/SIGINT is being handled (controlled stop, then exit).
    pub shutting_down: bool,
    /// A fault reset is stepping in the drives (the mode stays Fault until it is done).
    pub resetting: bool,
    /// A `recover` is in progress: the pose check accepts its corridor.
    pub recovering: bool,
    /// Periods from taking the last `enable` to the drives in operation enabled (the
    /// period Holding began counts; 1 for the mock).
    pub enable_periods: u32,
}

/// How an experiment ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The trajectory ran to its end.
    Completed,
    /// `stop` or `hold` during the run.
    Stopped,
    /// SIGTERM/SIGINT during the run (controlled stop).
    Shutdown,
    EmergencyStop,
    Fault,
}

impl Outcome {
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::Completed => "completed",
            Outcome::Stopped => "stopped",
            Outcome::Shutdown => "shutdown",
            Outcome::EmergencyStop => "estop",
            Outcome::Fault => "fault",
        }
    }
}

/// The end of an experiment, as the control thread measured it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExperimentEnd {
    pub experiment: u32,
    pub outcome: Outcome,
    pub fault: Option<ServiceFault>,
    /// Criteria (18)–(20) on every control period of the trajectory, and on the first and
    /// last "five cycles" windows.
    pub all: CriteriaSummary,
    pub first: CriteriaSummary,
    pub last: CriteriaSummary,
    pub theta_hat: [f64; 2],
    pub rise_integral_max_nm: f64,
    /// Trajectory time executed (s) and the whole run's periods (approach included).
    pub trajectory_s: f64,
    pub periods: u64,
}

/// What the control thread sends to the recorder thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ServiceRecord {
    /// One period. `experiment` 0 is "between experiments" (the rolling log); `csv`
    /// says whether it is one of the rows of the CSV (one every `telemetry_every`, and
    /// every period of a stop), the others only feed the experiment's timing statistics.
    Cycle {
        record: TelemetryRecord,
        experiment: u32,
        csv: bool,
    },
    End(ExperimentEnd),
}
