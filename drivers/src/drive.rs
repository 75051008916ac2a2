//! The `Drive` trait: the one interface between the control cycle and the actuators.
//!
//! The cycle is read → update → write (as in ros2_control): [`Drive::read`] returns the
//! joint positions measured at the start of the period, the law computes, and
//! [`Drive::write`] commands the torques that act until the next period. Bring-up
//! ([`Drive::enable`]) and shut-down ([`Drive::disable`]) may block and allocate; `read`
//! and `write` are called from the real-time thread and must do neither beyond the
//! drive's own I/O. Errors are small `Copy` values so that reporting a fault in the cycle
//! allocates nothing.

use std::fmt;

/// Number of actuated joints of the Dual-V.
pub const AXES: usize = 4;

/// What the drives measured at the start of one control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointFeedback {
    /// Joint positions (rad), encoder counts converted with the configured resolution.
    pub position_rad: [f64; AXES],
    /// Joint velocities (rad/s) when the drive reports them (CiA 402 0x606C); the
    /// controller does not need them (it estimates the velocity itself).
    pub velocity_rad_s: Option<[f64; AXES]>,
}

/// Coarse state of the drive group, for the supervisor and the telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveStatus {
    /// Powered, torque off.
    Disabled,
    /// Operation enabled: torque commands are applied.
    Enabled,
    /// A drive reported a fault or stopped answering; torque is off.
    Fault(DriveError),
}

/// Why a drive operation failed. `axis` is 0-based (axis 0 is joint q1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveError {
    /// The drive reported a fault (CiA 402 fault state, EMCY, or the mock's injected flag).
    DriveFault { axis: usize, code: u16 },
    /// No feedback from an axis for `missed_cycles` consecutive periods. `also`: bit `a`
    /// set when axis `a` (0-based) went silent in the same period too, so that every
    /// silent axis is named, not only the first.
    NoResponse {
        axis: usize,
        missed_cycles: u32,
        also: u8,
    },
    /// The bus itself failed (error frame, bus-off, socket error).
    Bus { code: u32 },
    /// A bring-up step failed (timeout, SDO abort, wrong mode, wrong rated torque).
    BringUp {
        axis: usize,
        step: BringUpStep,
        code: u32,
    },
    /// `read`/`write` called while the drives are not enabled.
    NotEnabled,
}

/// The bring-up step that failed, for [`DriveError::BringUp`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BringUpStep {
    BootUp,
    /// Reading 0x1018 / 0x1008..0x100A, or the identity differs from the configured one.
    Identity,
    SdoConfiguration,
    PdoMapping,
    ModeOfOperation,
    RatedTorque,
    NmtStart,
    StateMachine,
}

impl fmt::Display for DriveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            DriveError::DriveFault { axis, code } => {
                write!(
                    f,
                    "drive fault on axis {} (error code 0x{code:04X})",
                    axis + 1
                )
            }
            DriveError::NoResponse {
                axis,
                missed_cycles,
                also,
            } => {
                write!(
                    f,
                    "axis {} did not answer for {missed_cycles} cycles",
                    axis + 1
                )?;
                let mut first = true;
                for a in (0..8).filter(|&a| a != axis && also & (1 << a) != 0) {
                    f.write_str(if first { " (silent too: axis " } else { ", " })?;
                    write!(f, "{}", a + 1)?;
                    first = false;
                }
                if !first {
                    f.write_str(")")?;
                }
                Ok(())
            }
            DriveError::Bus { code } => write!(f, "bus error (code 0x{code:08X})"),
            DriveError::BringUp { axis, step, code } => write!(
                f,
                "bring-up of axis {} failed at {step:?} (code 0x{code:08X})",
                axis + 1
            ),
            DriveError::NotEnabled => write!(f, "drives are not enabled"),
        }
    }
}

impl std::error::Error for DriveError {}

/// Progress of a non-blocking drive state change ([`Drive::request_enable`],
/// [`Drive::request_fault_reset`]), as seen by [`Drive::poll_transition`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// Still stepping (one step per period, driven by `read`/`write`).
    Pending,
    /// The requested state is reached.
    Done,
}

/// The actuator group of one robot.
///
/// Two ways to use it. `dualvd run`: [`Drive::enable`] (blocking: bring-up and the whole
/// enable sequence), the loop, [`Drive::disable`]. `dualvd serve`: [`Drive::bring_up`]
/// before the loop (blocking; the drives end communicating, torque off, *not* in
/// operation enabled), then on the control thread only the non-blocking calls:
/// [`Drive::request_enable`] / [`Drive::poll_transition`] (one step per period),
/// [`Drive::request_disable`], [`Drive::request_fault_reset`]. A drive whose enable is
/// immediate and real-time safe (the loopback drive) keeps the defaults.
pub trait Drive: Send {
    /// Bring the drives to operation enabled, torque zero. May block and allocate.
    fn enable(&mut self) -> Result<(), DriveError>;
    /// Bring the drives up to *torque off, ready to enable* (CiA 402: NMT operational,
    /// "ready to switch on"), never operation enabled. Before the control loop: may
    /// block and allocate. After it `read` works and `write` sends zero torque.
    fn bring_up(&mut self) -> Result<(), DriveError> {
        Ok(())
    }
    /// Start the way to operation enabled. Real-time safe (no block, no allocation); the
    /// steps happen in the following `read`/`write` periods, bounded; watch them with
    /// [`Drive::poll_transition`]. Default: [`Drive::enable`], for drives whose enable
    /// is immediate.
    fn request_enable(&mut self) -> Result<(), DriveError> {
        self.enable()
    }
    /// Where the requested change stands. Real-time safe. `Err` when it failed (a fault,
    /// or the bounded number of periods ran out): the drives are then torque off.
    fn poll_transition(&mut self) -> Result<Transition, DriveError> {
        match self.status() {
            DriveStatus::Fault(e) => Err(e),
            _ => Ok(Transition::Done),
        }
    }
    /// Torque off now, drives back to the brought-up state (communication kept, encoders
    /// still read). Real-time safe. Default: [`Drive::disable`].
    fn request_disable(&mut self) -> Result<(), DriveError> {
        self.disable()
    }
    /// Start a fault reset that ends torque off, ready to enable (never enabled).
    /// Real-time safe. Default: [`Drive::fault_reset`].
    fn request_fault_reset(&mut self) -> Result<(), DriveError> {
        self.fault_reset()
    }
    /// Torque off and drives disabled. Must be safe to call in any state, repeatedly.
    fn disable(&mut self) -> Result<(), DriveError>;
    /// Feedback for the current period. Real-time safe: no allocation, no lock.
    fn read(&mut self) -> Result<JointFeedback, DriveError>;
    /// Command joint torques (N·m) for the current period. Real-time safe.
    fn write(&mut self, torque_nm: &[f64; AXES]) -> Result<(), DriveError>;
    /// Current coarse state.
    fn status(&self) -> DriveStatus;
    /// Try to clear a drive fault (CiA 402 fault reset). The drives end disabled.
    fn fault_reset(&mut self) -> Result<(), DriveError>;
    /// True when the drive is a simulation whose world advances exactly one control period
    /// per `write` (the loopback drive): the cycle's clock is then the count of executed
    /// cycles, not the wall clock, so a stall of the host does not make the reference run
    /// ahead of a plant that could not move. Real drives keep the default (wall clock).
    fn steps_simulated_time(&self) -> bool {
        false
    }
}
