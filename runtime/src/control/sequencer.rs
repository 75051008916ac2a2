//! The run's sequence of states and the reference each one gives:
//! `Init → Enabled → Holding → Approach → Running → Stopping → Disabled`, `Fault` from
//! anywhere. Pure: time in, desired sample and torque scale out.

use dualv_controller::{CartesianSample, Pose, QuinticMove, Trajectory};

/// State of a run, as logged in the telemetry column `state`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum RunState {
    #[default]
    Init = 0,
    Enabled = 1,
    /// Holding the pose measured at start-up.
    Holding = 2,
    /// Quintic move from the held pose to the trajectory start, at a safe speed.
    Approach = 3,
    /// The configured trajectory cycles.
    Running = 4,
    /// Controlled stop: torque ramps to zero at the current desired pose.
    Stopping = 5,
    Disabled = 6,
    Fault = 7,
    /// `dualvd serve`: torque off, drives not in operation enabled, encoders read.
    Idle = 8,
    /// `dualvd serve`: an operator's `move-to` (quintic from the held pose).
    Moving = 9,
}

impl RunState {
    pub fn name(self) -> &'static str {
        match self {
            RunState::Init => "Init",
            RunState::Enabled => "Enabled",
            RunState::Holding => "Holding",
            RunState::Approach => "Approach",
            RunState::Running => "Running",
            RunState::Stopping => "Stopping",
            RunState::Disabled => "Disabled",
            RunState::Fault => "Fault",
            RunState::Idle => "Idle",
            RunState::Moving => "Moving",
        }
    }

    /// Lower-case name (sd_notify STATUS, rt-stats.json).
    pub fn as_str(self) -> &'static str {
        match self {
            RunState::Init => "init",
            RunState::Enabled => "enabled",
            RunState::Holding => "holding",
            RunState::Approach => "approach",
            RunState::Running => "running",
            RunState::Stopping => "stopping",
            RunState::Disabled => "disabled",
            RunState::Fault => "fault",
            RunState::Idle => "idle",
            RunState::Moving => "moving",
        }
    }

    /// Decodes a heartbeat byte (unknown values read as `Fault`).
    pub fn from_u8(v: u8) -> Self {
        match v {
            0 => RunState::Init,
            1 => RunState::Enabled,
            2 => RunState::Holding,
            3 => RunState::Approach,
            4 => RunState::Running,
            5 => RunState::Stopping,
            6 => RunState::Disabled,
            8 => RunState::Idle,
            9 => RunState::Moving,
            _ => RunState::Fault,
        }
    }
}

/// Timing of the phases.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SequenceTiming {
    pub hold_s: f64,
    pub approach_speed_m_s: f64,
    pub approach_speed_rad_s: f64,
    /// How long the trajectory runs (its configured cycles, or a `--duration`).
    pub run_s: f64,
    pub stop_ramp_s: f64,
}

/// One period's output of the sequencer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SequenceSample {
    pub state: RunState,
    pub desired: CartesianSample,
    /// Multiplies the law's torque: 1 while running, ramping to 0 while stopping.
    pub torque_scale: f64,
}

/// The phase plan of one run.
#[derive(Debug, Clone)]
pub struct Sequencer {
    trajectory: Trajectory,
    timing: SequenceTiming,
    hold_pose: Pose,
    approach: QuinticMove,
    /// Absolute time at which the approach starts and the trajectory starts.
    approach_start_s: f64,
    run_start_s: f64,
    run_end_s: f64,
    /// Set when a stop is requested or the trajectory ends: (time, desired pose then).
    stop: Option<(f64, CartesianSample)>,
}

impl Sequencer {
    /// Plan from the pose measured when the drives were enabled.
    pub fn new(trajectory: Trajectory, timing: SequenceTiming, measured_start: Pose) -> Self {
        let (hold_pose, approach, approach_start_s, run_start_s) =
            Self::new_from_parts(trajectory.start(), timing, measured_start);
        Self {
            trajectory,
            timing,
            hold_pose,
            approach,
            approach_start_s,
            run_start_s,
            run_end_s: run_start_s + timing.run_s,
            stop: None,
        }
    }

    /// Seconds from enable to the end of the trajectory (hold + approach + run).
    pub fn run_end_s(&self) -> f64 {
        self.run_end_s
    }

    /// Plan again from `measured_start` (the pose read once the drives are enabled); the
    /// trajectory and timing stay. Allocation-free.
    pub fn replan_from(&mut self, measured_start: Pose) {
        let (hold_pose, approach, approach_start_s, run_start_s) =
            Self::new_from_parts(self.trajectory.start(), self.timing, measured_start);
        self.hold_pose = hold_pose;
        self.approach = approach;
        self.approach_start_s = approach_start_s;
        self.run_start_s = run_start_s;
        self.run_end_s = run_start_s + self.timing.run_s;
        self.stop = None;
    }

    /// (hold pose, approach, approach start, run start) for a plan from `measured_start`.
    fn new_from_parts(
        start: Pose,
        timing: SequenceTiming,
        measured_start: Pose,
    ) -> (Pose, QuinticMove, f64, f64) {
        let duration = QuinticMove::duration_for_speed(
            &measured_start,
            &start,
            timing.approach_speed_m_s,
            timing.approach_speed_rad_s,
            0.2,
        );
        let approach_start_s = timing.hold_s;
        (
            measured_start,
            QuinticMove {
                from: measured_start,
                to: start,
                duration_s: duration,
            },
            approach_start_s,
            approach_start_s + duration,
        )
    }

    pub fn approach_duration_s(&self) -> f64 {
        self.approach.duration_s
    }

    /// Time from the start of the run at which the trajectory starts.
    pub fn run_start_s(&self) -> f64 {
        self.run_start_s
    }

    /// Ask for a controlled stop at `t_s` (idempotent).
    pub fn request_stop(&mut self, t_s: f64) {
        if self.stop.is_none() {
            let now = self.reference_before_stop(t_s);
            self.stop = Some((t_s, CartesianSample::at_rest(now.pose)));
        }
    }

    pub fn stopping(&self) -> bool {
        self.stop.is_some()
    }

    fn reference_before_stop(&self, t_s: f64) -> CartesianSample {
        if t_s < self.approach_start_s {
            CartesianSample::at_rest(self.hold_pose)
        } else if t_s < self.run_start_s {
            self.approach.sample(t_s - self.approach_start_s)
        } else {
            self.trajectory
                .sample((t_s - self.run_start_s).min(self.timing.run_s))
        }
    }

    /// The state, desired sample and torque scale at `t_s` since the drives were enabled.
    pub fn sample(&mut self, t_s: f64) -> SequenceSample {
        if self.stop.is_none() && t_s >= self.run_end_s {
            self.request_stop(self.run_end_s);
        }
        if let Some((since, desired)) = self.stop {
            let elapsed = t_s - since;
            let ramp = self.timing.stop_ramp_s;
            let scale = if ramp > 0.0 {
                (1.0 - elapsed / ramp).max(0.0)
            } else {
                0.0
            };
            return SequenceSample {
                state: if scale > 0.0 {
                    RunState::Stopping
                } else {
                    RunState::Disabled
                },
                desired,
                torque_scale: scale,
            };
        }
        let state = if t_s < self.approach_start_s {
            RunState::Holding
        } else if t_s < self.run_start_s {
            RunState::Approach
        } else {
            RunState::Running
        };
        SequenceSample {
            state,
            desired: self.reference_before_stop(t_s),
            torque_scale: 1.0,
        }
    }
}
