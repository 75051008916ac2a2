//! The `Drive` trait: the one interface between the control cycle and the actuators.
//!
//! The cycle is read → update → write (as in ros2_control): [`Drive::read`] returns the
//! joint positions measured at the start of the period, the law computes, and
//! [`Drive::write`] commands the torques that act until the next period. Bring-up
//! ([`Drive::bring_up`], the blocking helpers [`enable_blocking`] and
//! [`fault_reset_blocking`]) may block and allocate; `read`
//! and `write` are called from the real-time thread and must do neither beyond the
//! drive's own I/O. Errors are small `Copy` values so that reporting a fault in the cycle
//! allocates nothing.

use std::fmt;
use std::time::Duration;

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

/// The actuator group of one robot: one lifecycle for every drive.
///
/// [`Drive::bring_up`] before the control loop (blocking; the drives end communicating,
/// torque off, *not* in operation enabled), then on the control thread only non-blocking
/// calls: [`Drive::request_enable`] / [`Drive::poll_transition`] (the steps happen in the
/// following `read`/`write` periods), [`Drive::request_disable`] (from any state),
/// [`Drive::request_fault_reset`] (ends torque off, never enabled). `dualvd serve` drives
/// the lifecycle period by period; `dualvd run`, `simulate`, `check` and `calibrate` use
/// the blocking helpers of this module ([`enable_blocking`], [`disable`],
/// [`fault_reset_blocking`]), built on it. A drive whose blocking sequences are not the
/// lifecycle stepped (the CAN master: an SDO fault reset, an NMT stop at the end) hands
/// them to the helpers through [`Drive::blocking_sequences`].
pub trait Drive: Send {
    /// Bring the drives up to *torque off, ready to enable* (CiA 402: NMT operational,
    /// "ready to switch on"), never operation enabled. Before the control loop: may
    /// block and allocate. After it `read` works and `write` sends zero torque.
    fn bring_up(&mut self) -> Result<(), DriveError>;
    /// Start the way to operation enabled. Real-time safe (no block, no allocation); the
    /// steps happen in the following `read`/`write` periods, bounded; watch them with
    /// [`Drive::poll_transition`]. A drive whose enable is immediate is enabled on return.
    fn request_enable(&mut self) -> Result<(), DriveError>;
    /// Where the requested change stands. Real-time safe. `Err` when it failed (a fault,
    /// or the bounded number of periods ran out): the drives are then torque off.
    fn poll_transition(&mut self) -> Result<Transition, DriveError>;
    /// Torque off now, drives back to the brought-up state (communication kept, encoders
    /// still read). Real-time safe; safe in any state, repeatedly.
    fn request_disable(&mut self) -> Result<(), DriveError>;
    /// Start a fault reset that ends torque off, ready to enable (never enabled).
    /// Real-time safe.
    fn request_fault_reset(&mut self) -> Result<(), DriveError>;
    /// Feedback for the current period. Real-time safe: no allocation, no lock.
    fn read(&mut self) -> Result<JointFeedback, DriveError>;
    /// Command joint torques (N·m) for the current period. Real-time safe.
    fn write(&mut self, torque_nm: &[f64; AXES]) -> Result<(), DriveError>;
    /// Current coarse state.
    fn status(&self) -> DriveStatus;
    /// True when the drive is a simulation whose world advances exactly one control period
    /// per `write` (the loopback drive): the cycle's clock is then the count of executed
    /// cycles, not the wall clock, so a stall of the host does not make the reference run
    /// ahead of a plant that could not move. Real drives keep the default (wall clock).
    fn steps_simulated_time(&self) -> bool {
        false
    }
    /// The drive's own blocking sequences, when they differ on the wire from the
    /// lifecycle stepped period by period (the CAN master's); `None` (the default): the
    /// helpers step the lifecycle. Real-time safe (returns a reference, nothing else).
    fn blocking_sequences(&mut self) -> Option<&mut dyn BlockingSequences> {
        None
    }
}

/// Blocking sequences a drive carries itself, used by the helpers of this module instead
/// of the stepped lifecycle. The CAN master's: enable = bring-up and the controlwords in
/// one blocking sequence with its named refusals, disable = disable voltage and NMT stop,
/// fault reset by SDO.
pub trait BlockingSequences {
    /// Bring the drives to operation enabled, torque zero. May block and allocate.
    fn enable_blocking(&mut self) -> Result<(), DriveError>;
    /// Torque off and drives stopped. Safe in any state, repeatedly; real-time safe (it
    /// sends, it does not wait).
    fn disable_now(&mut self) -> Result<(), DriveError>;
    /// Clear a drive fault; the drives end disabled. May block and allocate.
    fn fault_reset_blocking(&mut self) -> Result<(), DriveError>;
}

/// The period the blocking helpers step a drive at while a transition is pending
/// (drives with their own [`BlockingSequences`] use their configured one).
pub const BLOCKING_PERIOD: Duration = Duration::from_millis(1);
/// How long the blocking helpers wait for a pending transition before they give up
/// (a hang guard: drives bound their transitions themselves).
pub const BLOCKING_TIMEOUT: Duration = Duration::from_secs(5);

/// Bring up and enable, blocking: [`Drive::bring_up`], [`Drive::request_enable`], then
/// one `read` and a zero-torque `write` per `period` until [`Drive::poll_transition`] says
/// done, at most `timeout` (counted in periods, so a simulated drive is not slept on).
/// On any failure the drives are disabled ([`disable`]). For `dualvd run`, `simulate`,
/// `check`. A drive with [`Drive::blocking_sequences`] runs its own sequence instead.
pub fn enable_blocking<D: Drive + ?Sized>(
    drive: &mut D,
    period: Duration,
    timeout: Duration,
) -> Result<(), DriveError> {
    if let Some(own) = drive.blocking_sequences() {
        return own.enable_blocking();
    }
    let r = drive
        .bring_up()
        .and_then(|()| drive.request_enable())
        .and_then(|()| wait_for_transition(drive, period, timeout));
    if r.is_err() {
        let _ = disable(drive);
    }
    r
}

/// Torque off and drives disabled, in any state, repeatedly: the drive's own stop when it
/// has one ([`BlockingSequences::disable_now`]), else [`Drive::request_disable`].
/// Real-time safe (the fault path of the control cycle calls it).
pub fn disable<D: Drive + ?Sized>(drive: &mut D) -> Result<(), DriveError> {
    match drive.blocking_sequences() {
        Some(own) => own.disable_now(),
        None => drive.request_disable(),
    }
}

/// Fault reset, blocking: [`Drive::request_fault_reset`] stepped as in
/// [`enable_blocking`]. The drives end disabled (ready to enable, never enabled).
pub fn fault_reset_blocking<D: Drive + ?Sized>(
    drive: &mut D,
    period: Duration,
    timeout: Duration,
) -> Result<(), DriveError> {
    if let Some(own) = drive.blocking_sequences() {
        return own.fault_reset_blocking();
    }
    drive.request_fault_reset()?;
    wait_for_transition(drive, period, timeout)
}

/// Step a pending transition with zero torque, one period each, until it is done, failed,
/// or `timeout / period` periods ran out (then `BringUp` at `StateMachine`, code 0).
fn wait_for_transition<D: Drive + ?Sized>(
    drive: &mut D,
    period: Duration,
    timeout: Duration,
) -> Result<(), DriveError> {
    let max_periods = timeout.as_nanos() / period.as_nanos().max(1);
    let mut periods = 0u128;
    while drive.poll_transition()? == Transition::Pending {
        if periods >= max_periods {
            return Err(DriveError::BringUp {
                axis: 0,
                step: BringUpStep::StateMachine,
                code: 0,
            });
        }
        drive.read()?;
        // A drive stepping its transition sends zero torque whatever it is given; the
        // zero here keeps a drive that enabled in this period still.
        let _ = drive.write(&[0.0; AXES]);
        if !drive.steps_simulated_time() {
            std::thread::sleep(period);
        }
        periods += 1;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    //! The helpers on a drive whose transitions take periods (the generic path: no
    //! [`Drive::blocking_sequences`]).

    #![allow(clippy::unwrap_used)]

    use super::*;

    /// A drive whose enable takes `steps` periods; `stuck`: it never finishes.
    #[derive(Debug, Default)]
    struct Stepping {
        status: Option<DriveStatus>,
        brought_up: bool,
        pending: Option<u32>,
        steps: u32,
        stuck: bool,
        periods: u32,
        torque_seen_while_off: bool,
    }

    impl Drive for Stepping {
        fn bring_up(&mut self) -> Result<(), DriveError> {
            self.brought_up = true;
            Ok(())
        }
        fn request_enable(&mut self) -> Result<(), DriveError> {
            if !self.brought_up {
                return Err(DriveError::NotEnabled);
            }
            self.pending = Some(self.steps);
            Ok(())
        }
        fn poll_transition(&mut self) -> Result<Transition, DriveError> {
            Ok(match self.pending {
                Some(_) => Transition::Pending,
                None => Transition::Done,
            })
        }
        fn request_disable(&mut self) -> Result<(), DriveError> {
            self.pending = None;
            self.status = Some(DriveStatus::Disabled);
            Ok(())
        }
        fn request_fault_reset(&mut self) -> Result<(), DriveError> {
            self.pending = None;
            self.status = Some(DriveStatus::Disabled);
            Ok(())
        }
        fn read(&mut self) -> Result<JointFeedback, DriveError> {
            self.periods += 1;
            self.pending = match self.pending {
                Some(0) if !self.stuck => {
                    self.status = Some(DriveStatus::Enabled);
                    None
                }
                Some(n) => Some(n.saturating_sub(1)),
                None => None,
            };
            Ok(JointFeedback {
                position_rad: [0.0; AXES],
                velocity_rad_s: None,
            })
        }
        fn write(&mut self, torque_nm: &[f64; AXES]) -> Result<(), DriveError> {
            if self.status() != DriveStatus::Enabled && torque_nm.iter().any(|t| *t != 0.0) {
                self.torque_seen_while_off = true;
            }
            Ok(())
        }
        fn status(&self) -> DriveStatus {
            self.status.unwrap_or(DriveStatus::Disabled)
        }
        fn steps_simulated_time(&self) -> bool {
            true
        }
    }

    #[test]
    fn enable_blocking_brings_up_then_steps_the_enable_with_zero_torque() {
        let mut d = Stepping {
            steps: 7,
            ..Stepping::default()
        };
        enable_blocking(&mut d, BLOCKING_PERIOD, BLOCKING_TIMEOUT).unwrap();
        assert!(d.brought_up);
        assert_eq!(d.status(), DriveStatus::Enabled);
        assert_eq!(d.periods, 8, "the 7 steps and the one that enabled");
        assert!(!d.torque_seen_while_off);
    }

    #[test]
    fn an_enable_that_never_finishes_gives_up_after_the_timeout_and_disables() {
        let mut d = Stepping {
            stuck: true,
            ..Stepping::default()
        };
        let r = enable_blocking(&mut d, Duration::from_millis(1), Duration::from_millis(30));
        assert_eq!(
            r,
            Err(DriveError::BringUp {
                axis: 0,
                step: BringUpStep::StateMachine,
                code: 0
            })
        );
        assert_eq!(d.periods, 30, "timeout / period periods");
        assert_eq!(d.pending, None, "request_disable cancelled it");
        assert_ne!(d.status(), DriveStatus::Enabled);
    }

    #[test]
    fn fault_reset_blocking_ends_disabled_and_disable_is_request_disable() {
        let mut d = Stepping::default();
        enable_blocking(&mut d, BLOCKING_PERIOD, BLOCKING_TIMEOUT).unwrap();
        disable(&mut d).unwrap();
        assert_eq!(d.status(), DriveStatus::Disabled);
        d.status = Some(DriveStatus::Fault(DriveError::Bus { code: 1 }));
        fault_reset_blocking(&mut d, BLOCKING_PERIOD, BLOCKING_TIMEOUT).unwrap();
        assert_eq!(d.status(), DriveStatus::Disabled);
    }
}
