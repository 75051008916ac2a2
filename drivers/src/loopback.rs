//! The loopback drive: the [`Drive`] trait on the simulated [`Plant`]. Each `write`
//! advances the plant by one control period, so the offline scheduler runs as fast as
//! the CPU allows and the real-time scheduler runs it at wall-clock pace.
//!
//! This is a simulation. With the cargo feature `fault-injection`, faults can be injected
//! through a shared `FaultInjector` so that the safety supervisor can be tested end to
//! end: a drive fault flag, a drive that stops answering, an encoder jump, a lost power
//! stage. Without the feature the injector and its hooks are not compiled: the cycle of
//! such a build loads no injection atomics.

#[cfg(feature = "fault-injection")]
use std::sync::Arc;
#[cfg(feature = "fault-injection")]
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use dualv_controller::Joints;

use crate::drive::{AXES, Drive, DriveError, DriveStatus, JointFeedback, Transition};
use crate::plant::Plant;

/// Faults a test (or the operator of a simulation) can inject into a running loopback
/// drive from another thread. Lock-free: the control thread only loads atomics.
#[cfg(feature = "fault-injection")]
#[derive(Debug, Default)]
pub struct FaultInjector {
    /// Non-zero: the drive of axis `(value >> 16) - 1` reports fault code `value & 0xFFFF`.
    drive_fault: AtomicU32,
    /// Non-zero: axis `value - 1` stops answering.
    silent_axis: AtomicU32,
    /// Encoder jump: axis in the high 8 bits (1-based), jump in µrad (i32) in the low 32.
    encoder_jump: AtomicU64,
    /// Non-zero: the power stages silently stop producing torque (no fault flag).
    torque_cut: AtomicU32,
}

#[cfg(feature = "fault-injection")]
impl FaultInjector {
    /// Axis `axis` (0-based) reports a drive fault with `code`.
    pub fn drive_fault(&self, axis: usize, code: u16) {
        self.drive_fault.store(
            ((axis as u32 + 1) << 16) | u32::from(code),
            Ordering::Relaxed,
        );
    }

    /// Axis `axis` (0-based) stops answering.
    pub fn go_silent(&self, axis: usize) {
        self.silent_axis.store(axis as u32 + 1, Ordering::Relaxed);
    }

    /// The encoder of `axis` (0-based) jumps by `jump_urad` microradians from now on.
    pub fn encoder_jump(&self, axis: usize, jump_urad: i32) {
        let word = ((axis as u64 + 1) << 56) | u64::from(jump_urad as u32);
        self.encoder_jump.store(word, Ordering::Relaxed);
    }

    /// The drives silently stop producing torque (a lost power stage without a fault
    /// flag): only the following-error check can notice.
    pub fn cut_torque(&self) {
        self.torque_cut.store(1, Ordering::Relaxed);
    }

    pub fn clear(&self) {
        self.torque_cut.store(0, Ordering::Relaxed);
        self.drive_fault.store(0, Ordering::Relaxed);
        self.silent_axis.store(0, Ordering::Relaxed);
        self.encoder_jump.store(0, Ordering::Relaxed);
    }
}

/// The mock drive group on the simulated plant.
#[derive(Debug)]
pub struct LoopbackDrive {
    plant: Plant,
    status: DriveStatus,
    #[cfg(feature = "fault-injection")]
    faults: Arc<FaultInjector>,
    missed_cycles: u32,
    /// Consecutive silent cycles after which `read` reports `NoResponse`.
    timeout_cycles: u32,
}

impl LoopbackDrive {
    pub fn new(plant: Plant) -> Self {
        Self {
            plant,
            status: DriveStatus::Disabled,
            #[cfg(feature = "fault-injection")]
            faults: Arc::new(FaultInjector::default()),
            missed_cycles: 0,
            timeout_cycles: 1,
        }
    }

    /// Cycles without an answer before `NoResponse` (default 1).
    pub fn with_timeout_cycles(mut self, cycles: u32) -> Self {
        self.timeout_cycles = cycles.max(1);
        self
    }

    /// A handle to inject faults from another thread.
    #[cfg(feature = "fault-injection")]
    pub fn fault_injector(&self) -> Arc<FaultInjector> {
        Arc::clone(&self.faults)
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    #[cfg(feature = "fault-injection")]
    fn injected_fault(&self) -> Option<DriveError> {
        let word = self.faults.drive_fault.load(Ordering::Relaxed);
        (word != 0).then(|| DriveError::DriveFault {
            axis: ((word >> 16) as usize).saturating_sub(1).min(AXES - 1),
            code: (word & 0xFFFF) as u16,
        })
    }

    /// The injected silence: `NoResponse` once the axis missed `timeout_cycles` reads.
    #[cfg(feature = "fault-injection")]
    fn injected_silence(&mut self) -> Option<DriveError> {
        let silent = self.faults.silent_axis.load(Ordering::Relaxed);
        if silent == 0 {
            return None;
        }
        self.missed_cycles += 1;
        (self.missed_cycles >= self.timeout_cycles).then(|| {
            let axis = (silent as usize - 1).min(AXES - 1);
            DriveError::NoResponse {
                axis,
                missed_cycles: self.missed_cycles,
                also: 1 << axis,
            }
        })
    }

    /// The measured joints with the injected encoder jump.
    #[cfg(feature = "fault-injection")]
    fn injected_jump(&self, position: &mut Joints) {
        let jump = self.faults.encoder_jump.load(Ordering::Relaxed);
        if jump != 0 {
            let axis = ((jump >> 56) as usize).saturating_sub(1).min(AXES - 1);
            position[axis] += f64::from(jump as u32 as i32) * 1e-6;
        }
    }

    #[cfg(feature = "fault-injection")]
    fn torque_cut(&self) -> bool {
        self.faults.torque_cut.load(Ordering::Relaxed) != 0
    }

    // Without the feature: no injection, and nothing loaded in the cycle.
    #[cfg(not(feature = "fault-injection"))]
    fn injected_fault(&self) -> Option<DriveError> {
        None
    }
    #[cfg(not(feature = "fault-injection"))]
    fn injected_silence(&mut self) -> Option<DriveError> {
        None
    }
    #[cfg(not(feature = "fault-injection"))]
    fn injected_jump(&self, _position: &mut Joints) {}
    #[cfg(not(feature = "fault-injection"))]
    fn torque_cut(&self) -> bool {
        false
    }

    fn fault(&mut self, error: DriveError) -> DriveError {
        self.status = DriveStatus::Fault(error);
        error
    }
}

impl Drive for LoopbackDrive {
    /// Nothing to bring up: the plant is there. Torque stays off; a latched fault stays.
    fn bring_up(&mut self) -> Result<(), DriveError> {
        match self.status {
            DriveStatus::Fault(e) => Err(e),
            _ => Ok(()),
        }
    }

    /// Immediate: enabled on return (an injected drive fault refuses it).
    fn request_enable(&mut self) -> Result<(), DriveError> {
        if let Some(error) = self.injected_fault() {
            return Err(self.fault(error));
        }
        self.status = DriveStatus::Enabled;
        self.missed_cycles = 0;
        Ok(())
    }

    fn poll_transition(&mut self) -> Result<Transition, DriveError> {
        match self.status {
            DriveStatus::Fault(e) => Err(e),
            _ => Ok(Transition::Done),
        }
    }

    fn request_disable(&mut self) -> Result<(), DriveError> {
        if !matches!(self.status, DriveStatus::Fault(_)) {
            self.status = DriveStatus::Disabled;
        }
        Ok(())
    }

    /// Immediate: the injected faults cleared, disabled on return.
    fn request_fault_reset(&mut self) -> Result<(), DriveError> {
        #[cfg(feature = "fault-injection")]
        self.faults.clear();
        self.missed_cycles = 0;
        self.status = DriveStatus::Disabled;
        Ok(())
    }

    fn read(&mut self) -> Result<JointFeedback, DriveError> {
        if let Some(error) = self.injected_fault() {
            return Err(self.fault(error));
        }
        if let Some(error) = self.injected_silence() {
            return Err(self.fault(error));
        }
        let mut position: Joints = self
            .plant
            .encoder_reading()
            .map_err(|_| DriveError::Bus { code: 0xDEAD_0001 })?;
        self.injected_jump(&mut position);
        Ok(JointFeedback {
            position_rad: position.into(),
            velocity_rad_s: None,
        })
    }

    fn write(&mut self, torque_nm: &[f64; AXES]) -> Result<(), DriveError> {
        let applied = match self.status {
            DriveStatus::Enabled if !self.torque_cut() => Joints::from(*torque_nm),
            // A disabled or faulted drive produces no torque, but the plant keeps moving.
            _ => Joints::zeros(),
        };
        self.plant
            .step(&applied)
            .map_err(|_| DriveError::Bus { code: 0xDEAD_0002 })?;
        match self.status {
            DriveStatus::Enabled => Ok(()),
            DriveStatus::Fault(error) => Err(error),
            DriveStatus::Disabled => Err(DriveError::NotEnabled),
        }
    }

    fn status(&self) -> DriveStatus {
        self.status
    }

    fn steps_simulated_time(&self) -> bool {
        true
    }
}
