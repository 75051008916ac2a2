//! What crosses from the command thread to the control thread: small `Copy` commands,
//! fully planned and validated before they are queued (no heap, nothing for the control
//! thread to free), and the rules of which state allows which command (one function,
//! used by both threads so their answers agree).

use dualv_controller::{CartesianSample, Controller, FixedPoses, Pose, QuinticMove, Trajectory};

use dualv_runtime::control::FaultReason;
use dualv_runtime::control::safety::Corridor;
use dualv_runtime::control::sequencer::RunState;

/// Most waypoints a trajectory of `run` may have (one cycle, first and last included).
pub const MAX_WAYPOINTS: usize = 64;

/// The service's modes (`docs/service.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// Torque off, drives not in operation enabled; encoders read every period.
    #[default]
    Idle,
    /// Torque off, the drives stepping to operation enabled (`enable` on a drive whose
    /// enable takes periods: CiA 402 switch on → enable operation over the PDOs, one step
    /// per period, bounded); Holding once they are there, Fault if they do not get there.
    Enabling,
    /// Holding a pose (the measured one after `enable`, the end of a move or run after).
    Holding,
    /// A `move-to` in progress.
    Moving,
    /// An experiment (`run`): approach, then the trajectory.
    Running,
    /// Braking the reference to rest (then Holding), or ramping the torque to zero (then
    /// Idle, or the end of the process on SIGTERM).
    Stopping,
    /// Zero torque, drives disabled; only `fault-reset` leaves it, to Idle.
    Fault,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Idle => "idle",
            Mode::Enabling => "enabling",
            Mode::Holding => "holding",
            Mode::Moving => "moving",
            Mode::Running => "running",
            Mode::Stopping => "stopping",
            Mode::Fault => "fault",
        }
    }

    /// The state number of the heartbeat, the sd_notify STATUS and the telemetry column.
    pub fn run_state(self) -> RunState {
        match self {
            // Torque off: the telemetry calls it Idle.
            Mode::Idle | Mode::Enabling => RunState::Idle,
            Mode::Holding => RunState::Holding,
            Mode::Moving => RunState::Moving,
            Mode::Running => RunState::Running,
            Mode::Stopping => RunState::Stopping,
            Mode::Fault => RunState::Fault,
        }
    }
}

/// Why the service is in `Fault`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ServiceFault {
    /// A safety check of the control step, or a drive error.
    Safety(FaultReason),
    /// An operator's `estop`.
    EmergencyStop,
}

impl ServiceFault {
    /// Telemetry `fault` column: the control step's codes 1..8, 9 = emergency stop.
    pub fn code(&self) -> u8 {
        match self {
            ServiceFault::Safety(r) => r.code(),
            ServiceFault::EmergencyStop => 9,
        }
    }
}

impl std::fmt::Display for ServiceFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ServiceFault::Safety(r) => write!(f, "{r}"),
            ServiceFault::EmergencyStop => write!(f, "emergency stop (estop command)"),
        }
    }
}

/// One cycle of waypoints repeated `cycles` times, in a fixed-capacity array: the
/// control thread samples it without touching the heap; at rest at its end.
pub type FixedTrajectory = Trajectory<FixedPoses<MAX_WAYPOINTS>>;

/// The service's copy of a validated trajectory, with `cycles` repetitions.
pub fn fixed_trajectory(trajectory: &Trajectory, cycles: u32) -> Result<FixedTrajectory, String> {
    trajectory.to_fixed(cycles).ok_or_else(|| {
        format!(
            "the trajectory has {} waypoints in its sequence; at most {MAX_WAYPOINTS} are supported",
            trajectory.waypoints().len()
        )
    })
}

/// A fully planned experiment.
#[derive(Debug, Clone, Copy)]
pub struct RunPlan {
    /// Experiment number (its folder is registered with the recorder under it).
    pub experiment: u32,
    /// The law, gain set and initial Θ̂; used only if the law or the gains differ from the
    /// running controller's (otherwise the running one goes on, Θ̂ kept).
    pub controller: Controller,
    /// Index of the gain set in the configuration's `[gains]` (for the status).
    pub gains_index: u8,
    /// From the held pose to the trajectory's start (quintic, approach speed).
    pub approach: QuinticMove,
    pub trajectory: FixedTrajectory,
    /// Samples in the first and last "five cycles" windows of the criteria (as `simulate`).
    pub window_samples: u64,
    pub total_samples: u64,
}

/// A command as the control thread receives it. The plan of a `run` is inline on
/// purpose (about 2.3 kB): a box would have to be freed by somebody, and the control
/// thread frees nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy)]
pub enum Command {
    Enable,
    Disable,
    Hold,
    Stop,
    Estop,
    FaultReset,
    /// A quintic from the held pose (`from` must equal it) to `to`.
    MoveTo(QuinticMove),
    Run(RunPlan),
    /// `recover`: from Idle or Fault (or Holding after a recovery a `stop` interrupted),
    /// reset, enable, hold, and move at low speed into the box through the corridor.
    Recover(RecoverPlan),
}

/// A confirmed `recover` (`docs/service.md`, "The way back into the box").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecoverPlan {
    /// From the measured pose (outside the shrunk box) to the target (inside it); the
    /// pose check accepts the corridor until the plate holds at the target.
    pub corridor: Corridor,
    /// Peak speeds of the move (quintic, `QuinticMove::duration_for_speed`).
    pub speed_m_s: f64,
    pub speed_rad_s: f64,
    pub min_duration_s: f64,
}

impl Command {
    pub fn kind(&self) -> CommandKind {
        match self {
            Command::Enable => CommandKind::Enable,
            Command::Disable => CommandKind::Disable,
            Command::Hold => CommandKind::Hold,
            Command::Stop => CommandKind::Stop,
            Command::Estop => CommandKind::Estop,
            Command::FaultReset => CommandKind::FaultReset,
            Command::MoveTo(_) => CommandKind::MoveTo,
            Command::Run(_) => CommandKind::Run,
            Command::Recover(_) => CommandKind::Recover,
        }
    }

    /// The pose the command was planned from, if it moves.
    pub fn planned_from(&self) -> Option<Pose> {
        match self {
            Command::MoveTo(m) => Some(m.from),
            Command::Run(p) => Some(p.approach.from),
            _ => None,
        }
    }
}

/// A queued command with its sequence number, and the stop requests made before its
/// request arrived (a later stop the control thread has taken supersedes it).
#[derive(Debug, Clone, Copy)]
pub struct Envelope {
    pub seq: u64,
    pub command: Command,
    pub stamp: super::stopline::StopStamp,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandKind {
    Enable,
    Disable,
    Hold,
    Stop,
    Estop,
    FaultReset,
    MoveTo,
    Run,
    Recover,
}

impl CommandKind {
    pub fn name(self) -> &'static str {
        match self {
            CommandKind::Enable => "enable",
            CommandKind::Disable => "disable",
            CommandKind::Hold => "hold",
            CommandKind::Stop => "stop",
            CommandKind::Estop => "estop",
            CommandKind::FaultReset => "fault-reset",
            CommandKind::MoveTo => "move-to",
            CommandKind::Run => "run",
            CommandKind::Recover => "recover",
        }
    }
}

/// What a command does in a given mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    /// It acts.
    Act,
    /// Nothing to do (e.g. `stop` while holding); answered as success.
    NoOp,
}

/// The control thread's answer when it takes a command (in the status snapshot).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Ack {
    #[default]
    None,
    /// Taken and acted on at the start of the period.
    Taken,
    /// Taken; nothing to do.
    NoOp,
    /// Refused: the mode does not allow it (the mode changed since it was checked).
    WrongState(Mode),
    /// Refused: the held pose moved since the command was planned; plan again.
    Stale,
    /// The drives refused (`enable`, `fault-reset`): the service is in Fault.
    DriveFailed,
    /// Dropped: an `estop` (any command) or a `stop` (a motion command) that arrived
    /// after this command's request was taken first (`stopline`).
    Superseded,
}

/// Which modes allow which command. `Err` carries the words of the refusal.
pub fn allowed(kind: CommandKind, mode: Mode) -> Result<Effect, &'static str> {
    use CommandKind as K;
    use Mode as M;
    match (kind, mode) {
        (K::Estop, M::Fault) => Ok(Effect::NoOp),
        (K::Estop, _) => Ok(Effect::Act),
        (K::FaultReset, M::Fault) => Ok(Effect::Act),
        (K::FaultReset, _) => Err("there is no fault to reset"),
        // From Holding only after an interrupted recovery (the control thread checks).
        (K::Recover, M::Idle | M::Fault | M::Holding) => Ok(Effect::Act),
        (K::Recover, _) => Err(
            "it brings the plate back into the box from Idle or Fault; the robot is moving or enabling: `stop` first",
        ),
        (_, M::Fault) => Err("the service is in Fault: `fault-reset` first (it goes to Idle)"),
        (K::Enable, M::Idle) => Ok(Effect::Act),
        (K::Enable, M::Holding | M::Enabling) => Ok(Effect::NoOp),
        (K::Disable, M::Enabling) => Ok(Effect::Act),
        (K::Stop, M::Enabling) => Ok(Effect::NoOp),
        (_, M::Enabling) => {
            Err("the drives are being enabled: wait for Holding (or `disable` to cancel)")
        }
        (K::Enable, _) => Err("the drives are already enabled and the robot is moving or stopping"),
        (K::Disable, M::Idle) => Ok(Effect::NoOp),
        (K::Disable, M::Holding) => Ok(Effect::Act),
        (K::Disable, _) => Err("the robot is moving or stopping: `stop` first, then `disable`"),
        (K::Hold | K::Stop, M::Moving | M::Running) => Ok(Effect::Act),
        (K::Hold | K::Stop, M::Holding | M::Stopping) => Ok(Effect::NoOp),
        (K::Stop, M::Idle) => Ok(Effect::NoOp),
        (K::Hold, M::Idle) => Err("the drives are not enabled: `enable` first"),
        (K::MoveTo | K::Run, M::Holding) => Ok(Effect::Act),
        (K::MoveTo | K::Run, M::Idle) => Err("the drives are not enabled: `enable` first"),
        (K::MoveTo | K::Run, _) => {
            Err("the robot is already moving: wait for Holding or `stop` first")
        }
    }
}

/// The braking reference of a `stop`: a quintic from the current desired position,
/// velocity and acceleration to rest, C² at both ends (bumpless), over `duration_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Brake {
    /// Polynomial coefficients in τ = t / T, per axis: p(τ) = Σ cᵢ τⁱ.
    c: [Pose; 6],
    pub duration_s: f64,
    pub to: Pose,
}

impl Brake {
    /// From `now` to rest at `now.pose + v T / 2 + a T² / 12`, clamped into `[lo, hi]`
    /// (the service passes the box targets must lie in), or no further out than where
    /// it starts when it starts outside: a stop never ends beyond a target's box, and
    /// never pulls the plate across the margin either.
    pub fn new(now: &CartesianSample, duration_s: f64, lo: &[f64; 3], hi: &[f64; 3]) -> Self {
        let t = duration_s.max(1e-6);
        let (p0, v0, a0) = (now.pose, now.velocity * t, now.acceleration * (t * t));
        let mut to = p0 + v0 * 0.5 + a0 * (1.0 / 12.0);
        for i in 0..3 {
            to[i] = to[i].clamp(lo[i].min(p0[i]), hi[i].max(p0[i]));
        }
        let d = to - p0;
        Self {
            c: [
                p0,
                v0,
                a0 * 0.5,
                d * 10.0 - v0 * 6.0 - a0 * 1.5,
                d * -15.0 + v0 * 8.0 + a0 * 1.5,
                d * 6.0 - v0 * 3.0 - a0 * 0.5,
            ],
            duration_s: t,
            to,
        }
    }

    pub fn sample(&self, t_s: f64) -> CartesianSample {
        if t_s >= self.duration_s {
            return CartesianSample::at_rest(self.to);
        }
        let s = (t_s / self.duration_s).max(0.0);
        let c = &self.c;
        let (t1, t2) = (
            1.0 / self.duration_s,
            1.0 / (self.duration_s * self.duration_s),
        );
        let pose = c[0] + (c[1] + (c[2] + (c[3] + (c[4] + c[5] * s) * s) * s) * s) * s;
        let vel =
            (c[1] + (c[2] * 2.0 + (c[3] * 3.0 + (c[4] * 4.0 + c[5] * (5.0 * s)) * s) * s) * s) * t1;
        let acc = (c[2] * 2.0 + (c[3] * 6.0 + (c[4] * 12.0 + c[5] * (20.0 * s)) * s) * s) * t2;
        CartesianSample {
            pose,
            velocity: vel,
            acceleration: acc,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_brake_is_continuous_at_both_ends() {
        let now = CartesianSample {
            pose: Pose::new(0.01, 0.02, 0.1),
            velocity: Pose::new(0.05, -0.03, 0.4),
            acceleration: Pose::new(0.2, 0.1, -1.0),
        };
        let b = Brake::new(&now, 0.5, &[-1.0; 3], &[1.0; 3]);
        let s0 = b.sample(0.0);
        assert!((s0.pose - now.pose).norm() < 1e-12);
        assert!((s0.velocity - now.velocity).norm() < 1e-12);
        assert!((s0.acceleration - now.acceleration).norm() < 1e-9);
        let end = b.sample(0.5 - 1e-9);
        assert!((end.pose - b.to).norm() < 1e-9);
        assert!(end.velocity.norm() < 1e-6 && end.acceleration.norm() < 1e-5);
        assert_eq!(b.sample(0.6), CartesianSample::at_rest(b.to));
    }

    #[test]
    fn a_brake_ends_inside_the_box_or_no_further_out_than_it_starts() {
        let (lo, hi) = ([-0.03, -0.07, -0.4], [0.03, 0.07, 0.4]);
        // Toward the face at speed: the rest pose is clamped onto it.
        let now = CartesianSample {
            pose: Pose::new(0.0, 0.068, 0.0),
            velocity: Pose::new(0.0, 0.02, 0.0),
            acceleration: Pose::zeros(),
        };
        assert_eq!(Brake::new(&now, 0.5, &lo, &hi).to.y, 0.07);
        // Starting beyond the face (a recovery, a pose held in the margin), moving
        // inward: it brakes where it would, not onto the face.
        let now = CartesianSample {
            pose: Pose::new(0.0, 0.075, 0.0),
            velocity: Pose::new(0.0, -0.002, 0.0),
            acceleration: Pose::zeros(),
        };
        let b = Brake::new(&now, 0.5, &lo, &hi);
        assert!((b.to.y - 0.0745).abs() < 1e-12, "{}", b.to.y);
        // Beyond the face and moving outward: it stops there, no further out.
        let now = CartesianSample {
            velocity: Pose::new(0.0, 0.002, 0.0),
            ..now
        };
        assert_eq!(Brake::new(&now, 0.5, &lo, &hi).to.y, 0.075);
    }

    #[test]
    fn a_fixed_trajectory_samples_like_the_trajectory() {
        let poses = vec![
            Pose::zeros(),
            Pose::new(0.02, 0.04, 0.2),
            Pose::zeros(),
            Pose::new(-0.02, 0.01, -0.1),
        ];
        let t = Trajectory::new(poses, 0.8, 2).expect("trajectory");
        let f = fixed_trajectory(&t, 2).expect("fits");
        assert_eq!(f.duration_s(), t.duration_s());
        for k in 0..480 {
            let ts = k as f64 * 0.01;
            assert_eq!(f.sample(ts), t.sample(ts), "t = {ts}");
        }
        assert_eq!(
            f.sample(10.0),
            CartesianSample::at_rest(Pose::new(-0.02, 0.01, -0.1))
        );
    }

    #[test]
    fn the_state_rules() {
        use CommandKind as K;
        assert_eq!(allowed(K::Enable, Mode::Idle), Ok(Effect::Act));
        assert!(allowed(K::Enable, Mode::Running).is_err());
        assert!(allowed(K::Run, Mode::Fault).is_err());
        assert!(allowed(K::MoveTo, Mode::Idle).is_err());
        assert_eq!(allowed(K::Estop, Mode::Idle), Ok(Effect::Act));
        assert_eq!(allowed(K::FaultReset, Mode::Fault), Ok(Effect::Act));
        assert!(allowed(K::FaultReset, Mode::Holding).is_err());
        assert_eq!(allowed(K::Stop, Mode::Running), Ok(Effect::Act));
        assert_eq!(allowed(K::Recover, Mode::Fault), Ok(Effect::Act));
        assert_eq!(allowed(K::Recover, Mode::Idle), Ok(Effect::Act));
        assert!(allowed(K::Recover, Mode::Moving).is_err());
    }
}
