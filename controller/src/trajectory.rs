//! Quintic point-to-point moves in Cartesian space (paper §V, Fig. 3):
//! `X(s) = X0 + (X1 − X0)(10 s³ − 15 s⁴ + 6 s⁵)`, `s = t / T`, zero velocity and
//! acceleration at both ends, and the cyclic waypoint sequence built from them.

use crate::kinematics::Pose;

/// Desired Cartesian state at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartesianSample {
    pub pose: Pose,
    pub velocity: Pose,
    pub acceleration: Pose,
}

impl CartesianSample {
    /// At rest at `pose`.
    pub fn at_rest(pose: Pose) -> Self {
        Self {
            pose,
            velocity: Pose::zeros(),
            acceleration: Pose::zeros(),
        }
    }
}

/// One quintic move from `from` to `to` in `duration_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuinticMove {
    pub from: Pose,
    pub to: Pose,
    pub duration_s: f64,
}

impl QuinticMove {
    /// Sample at `t_s` from the start of the move (clamped to [0, T]).
    pub fn sample(&self, t_s: f64) -> CartesianSample {
        let duration = self.duration_s;
        if duration.is_nan() || duration <= 0.0 {
            return CartesianSample::at_rest(self.to);
        }
        let s = (t_s / duration).clamp(0.0, 1.0);
        let (s2, s3) = (s * s, s * s * s);
        let shape = s3 * (10.0 - 15.0 * s + 6.0 * s2);
        let shape_d = 30.0 * s2 * (1.0 - 2.0 * s + s2) / duration;
        let shape_dd = 60.0 * s * (1.0 - 3.0 * s + 2.0 * s2) / (duration * duration);
        let span = self.to - self.from;
        CartesianSample {
            pose: self.from + span * shape,
            velocity: span * shape_d,
            acceleration: span * shape_dd,
        }
    }

    /// Shortest duration such that the peak speed (15/8 · |ΔX| / T) of every axis stays
    /// under its limit, never below `min_duration_s`.
    pub fn duration_for_speed(
        from: &Pose,
        to: &Pose,
        max_speed_m_s: f64,
        max_speed_rad_s: f64,
        min_duration_s: f64,
    ) -> f64 {
        let span = to - from;
        let linear = span.x.hypot(span.y) * 1.875 / max_speed_m_s;
        let angular = span.z.abs() * 1.875 / max_speed_rad_s;
        linear.max(angular).max(min_duration_s)
    }
}

/// Where a trajectory keeps one cycle's waypoints: a `Vec` (offline: any length the
/// configuration allows) or [`FixedPoses`] (the service: a fixed-capacity array, so that
/// the control thread samples it without touching the heap).
pub trait Waypoints {
    fn poses(&self) -> &[Pose];
}

impl Waypoints for Vec<Pose> {
    fn poses(&self) -> &[Pose] {
        self
    }
}

/// Up to `N` poses inline (`Copy`, no heap).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedPoses<const N: usize> {
    poses: [Pose; N],
    len: usize,
}

impl<const N: usize> Waypoints for FixedPoses<N> {
    fn poses(&self) -> &[Pose] {
        &self.poses[..self.len]
    }
}

/// What [`Trajectory::sample`] gives past the last cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PastEnd {
    /// It keeps cycling (offline runs may be asked to last longer than `cycles`; the
    /// caller decides when to stop).
    Cycle,
    /// At rest at the last waypoint (a served experiment ends there and holds).
    Rest,
}

/// The cyclic trajectory: `cycles` repetitions of a waypoint sequence, one quintic move
/// between consecutive waypoints. Built once at start-up; sampling allocates nothing.
/// `Trajectory` (a `Vec`) is the configuration's; [`Trajectory::to_fixed`] gives the
/// service's fixed-capacity copy, which rests at its end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trajectory<W = Vec<Pose>> {
    /// The sequence of one cycle, first and last included (O, A, O, ..., O).
    sequence: W,
    move_duration_s: f64,
    cycles: u32,
    past_end: PastEnd,
}

impl Trajectory {
    /// `sequence` must hold at least two poses; `move_duration_s > 0`. Past its end it
    /// keeps cycling ([`PastEnd::Cycle`]).
    pub fn new(sequence: Vec<Pose>, move_duration_s: f64, cycles: u32) -> Option<Self> {
        (sequence.len() >= 2 && move_duration_s > 0.0 && move_duration_s.is_finite()).then_some(
            Self {
                sequence,
                move_duration_s,
                cycles,
                past_end: PastEnd::Cycle,
            },
        )
    }
}

impl<W: Waypoints> Trajectory<W> {
    /// The same waypoints and moves in at most `N` poses, `cycles` repetitions, at rest
    /// at the end ([`PastEnd::Rest`]); `None` when the sequence is longer than `N`.
    pub fn to_fixed<const N: usize>(&self, cycles: u32) -> Option<Trajectory<FixedPoses<N>>> {
        let w = self.sequence.poses();
        if w.len() > N {
            return None;
        }
        let mut poses = [Pose::zeros(); N];
        poses[..w.len()].copy_from_slice(w);
        Some(Trajectory {
            sequence: FixedPoses {
                poses,
                len: w.len(),
            },
            move_duration_s: self.move_duration_s,
            cycles,
            past_end: PastEnd::Rest,
        })
    }

    pub fn moves_per_cycle(&self) -> usize {
        self.sequence.poses().len() - 1
    }

    pub fn cycle_duration_s(&self) -> f64 {
        self.moves_per_cycle() as f64 * self.move_duration_s
    }

    /// Total duration of all cycles.
    pub fn duration_s(&self) -> f64 {
        self.cycle_duration_s() * f64::from(self.cycles)
    }

    pub fn move_duration_s(&self) -> f64 {
        self.move_duration_s
    }

    pub fn start(&self) -> Pose {
        self.sequence.poses()[0]
    }

    /// Where the last cycle ends (the last waypoint).
    pub fn end(&self) -> Pose {
        let w = self.sequence.poses();
        w[w.len() - 1]
    }

    pub fn waypoints(&self) -> &[Pose] {
        self.sequence.poses()
    }

    /// The move in progress at `t_s` and the time into it, cycling.
    fn move_at(&self, t_s: f64) -> (QuinticMove, f64) {
        let w = self.sequence.poses();
        let t = t_s.max(0.0);
        let n = w.len() - 1;
        let index = (t / self.move_duration_s).floor();
        let local = t - index * self.move_duration_s;
        let i = (index as u64 % n as u64) as usize;
        (
            QuinticMove {
                from: w[i],
                to: w[i + 1],
                duration_s: self.move_duration_s,
            },
            local,
        )
    }

    /// Desired pose, velocity and acceleration at `t_s` from the start of the first
    /// cycle; past the last cycle as [`PastEnd`] says.
    pub fn sample(&self, t_s: f64) -> CartesianSample {
        if self.past_end == PastEnd::Rest && t_s >= self.duration_s() {
            return CartesianSample::at_rest(self.end());
        }
        let (quintic, local) = self.move_at(t_s);
        quintic.sample(local)
    }
}
