//! The master's tests. The rig here: master + emulator in one process over a
//! `MemoryBus` (the emulator on its own thread), and the test plant; the tests by phase
//! in the files below.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::can::bus::{BusError, CanBus, MemoryBus};
use crate::can::cia402::State;
use crate::can::config::CanBusConfig;
use crate::can::emulator::{
    EMULATOR_VENDOR_ID, EmulatedPlant, Emulator, EmulatorConfig, EmulatorStats, FaultInjection,
};
use crate::can::frame::{CanFrame, CobKind};
use crate::can::heartbeat::NmtState;
use crate::can::master::CanMaster;
use crate::can::nmt;
use crate::can::sdo::{self, SdoRequest};
use crate::drive::BringUpStep;
use crate::{AXES, Drive, DriveError, DriveStatus};

mod bring_up;
mod broadcast;
mod calibration;
mod cyclic;
mod enable;
mod lifecycle;

/// Four independent double integrators `J q̈ = τ`, explicit Euler at `dt` per SYNC.
#[derive(Debug, Clone)]
pub(crate) struct DoubleIntegrator {
    pub q: [f64; AXES],
    pub qd: [f64; AXES],
    pub dt: f64,
    pub inertia: f64,
    pub steps: u64,
}

impl DoubleIntegrator {
    pub fn new(dt: f64) -> Self {
        Self {
            q: [0.0; AXES],
            qd: [0.0; AXES],
            dt,
            inertia: 0.05,
            steps: 0,
        }
    }
}

impl EmulatedPlant for DoubleIntegrator {
    fn apply_torque_and_step(&mut self, torque_nm: [f64; AXES]) {
        for i in 0..AXES {
            self.qd[i] += torque_nm[i] / self.inertia * self.dt;
            self.q[i] += self.qd[i] * self.dt;
        }
        self.steps += 1;
    }
    fn joint_positions_rad(&self) -> [f64; AXES] {
        self.q
    }
    fn joint_velocities_rad_s(&self) -> Option<[f64; AXES]> {
        Some(self.qd)
    }
}

/// A bus that records what the master sends.
#[derive(Debug)]
pub(crate) struct RecordingBus {
    inner: MemoryBus,
    sent: Arc<Mutex<Vec<CanFrame>>>,
    /// What `ignored_frames` reports (a socket's dropped extended / remote frames).
    pub ignored: (u64, u64),
}

impl CanBus for RecordingBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        self.sent.lock().unwrap().push(*f);
        self.inner.send(f)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        self.inner.recv(timeout)
    }
    fn ignored_frames(&self) -> (u64, u64) {
        self.ignored
    }
}

/// The emulator's side of the bus, holding back the frames `slow` selects for `delay`
/// (a drive that answers slowly).
struct SlowBus {
    inner: MemoryBus,
    held: Vec<(Instant, CanFrame)>,
    delay: Duration,
    slow: fn(&CanFrame) -> bool,
}

impl SlowBus {
    fn flush(&mut self) -> Result<(), BusError> {
        let now = Instant::now();
        while let Some(i) = self.held.iter().position(|(t, _)| *t <= now) {
            let (_, f) = self.held.remove(i);
            self.inner.send(&f)?;
        }
        Ok(())
    }
}

impl CanBus for SlowBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        if (self.slow)(f) {
            self.held.push((Instant::now() + self.delay, *f));
            return Ok(());
        }
        self.flush()?;
        self.inner.send(f)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        self.flush()?;
        self.inner.recv(timeout)
    }
}

/// What the emulator thread returns: its counters, drive states and NMT states.
pub(crate) type EmuResult = (
    EmulatorStats,
    [Option<State>; AXES],
    [Option<NmtState>; AXES],
);

pub(crate) struct Rig {
    pub master: CanMaster<RecordingBus>,
    pub faults: FaultInjection,
    pub sent: Arc<Mutex<Vec<CanFrame>>>,
    stop: Arc<AtomicBool>,
    emu: Option<JoinHandle<EmuResult>>,
}

impl Rig {
    /// Stop the emulator and return its final drive and NMT states.
    pub fn stop(&mut self) -> EmuResult {
        self.stop.store(true, Ordering::Relaxed);
        self.emu.take().unwrap().join().unwrap()
    }
    pub fn clear_sent(&self) {
        self.sent.lock().unwrap().clear();
    }
    pub fn sent(&self) -> Vec<CanFrame> {
        self.sent.lock().unwrap().clone()
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.emu.take() {
            let _ = h.join();
        }
    }
}

/// Generous timeouts: the tests run in parallel on a 2-vCPU machine.
pub(crate) fn test_config() -> CanBusConfig {
    let mut c = CanBusConfig::dual_v_default();
    c.interface = "mem".to_owned();
    c.sync_timeout = Duration::from_millis(50);
    c.sdo_timeout = Duration::from_millis(500);
    c.boot_timeout = Duration::from_secs(3);
    c.enable_timeout = Duration::from_secs(3);
    c.bringup_period = Duration::from_millis(1);
    c
}

pub(crate) fn rig_with(cfg: CanBusConfig, ecfg: EmulatorConfig) -> Rig {
    rig_with_plant(cfg, ecfg, DoubleIntegrator::new(0.002))
}

fn rig_with_bus(
    cfg: CanBusConfig,
    ecfg: EmulatorConfig,
    wrap: impl FnOnce(MemoryBus) -> Box<dyn CanBus + Send>,
) -> Rig {
    rig_full(cfg, ecfg, DoubleIntegrator::new(0.002), wrap)
}

/// A rig whose emulated drives move `plant`.
pub(crate) fn rig_with_plant<P: EmulatedPlant + 'static>(
    cfg: CanBusConfig,
    ecfg: EmulatorConfig,
    plant: P,
) -> Rig {
    rig_full(cfg, ecfg, plant, |b| Box::new(b))
}

/// The rig: the master on one end of an in-memory bus, the emulator (moving `plant`) on
/// the other, behind `wrap` (e.g. a slow bus).
fn rig_full<P: EmulatedPlant + 'static>(
    cfg: CanBusConfig,
    ecfg: EmulatorConfig,
    plant: P,
    wrap: impl FnOnce(MemoryBus) -> Box<dyn CanBus + Send>,
) -> Rig {
    let (a, b) = MemoryBus::pair();
    let mut b = wrap(b);
    let switch = a.bus_off_switch();
    let mut emu = Emulator::new(ecfg, plant);
    emu.attach_bus_off_switch(switch);
    let faults = emu.fault_injection();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let handle = std::thread::spawn(move || {
        let stats = emu.run(&mut b, &stop2).unwrap();
        let states = std::array::from_fn(|i| emu.drive_state(i));
        let nmt = std::array::from_fn(|i| emu.nmt_state(i));
        (stats, states, nmt)
    });
    let sent = Arc::new(Mutex::new(Vec::new()));
    let bus = RecordingBus {
        inner: a,
        sent: sent.clone(),
        ignored: (0, 0),
    };
    Rig {
        master: CanMaster::new(bus, cfg).unwrap(),
        faults,
        sent,
        stop,
        emu: Some(handle),
    }
}

pub(crate) fn rig() -> Rig {
    let cfg = test_config();
    let ecfg = EmulatorConfig::from(&cfg);
    rig_with(cfg, ecfg)
}

/// One service period on the master: read, then write `torque` (N·m) on every axis.
pub(crate) fn period(m: &mut CanMaster<RecordingBus>, torque: f64) -> Result<(), DriveError> {
    m.read()?;
    m.write(&[torque; AXES])
}

/// Zero-torque periods until the master reports an error, at most `max_periods`: the
/// error, `None` when every period went through.
pub(crate) fn first_error(
    m: &mut CanMaster<RecordingBus>,
    max_periods: usize,
) -> Option<DriveError> {
    (0..max_periods).find_map(|_| period(m, 0.0).err())
}

/// Periods of `torque` (their errors ignored: a fault reset steps through them) until the
/// pending transition is done; the number of periods. Panics past `bound` periods.
pub(crate) fn periods_until_done(m: &mut CanMaster<RecordingBus>, torque: f64, bound: u32) -> u32 {
    let mut periods = 0;
    loop {
        let _ = period(m, torque);
        periods += 1;
        match m.poll_transition().unwrap() {
            crate::Transition::Done => return periods,
            crate::Transition::Pending => assert!(periods < bound, "bounded"),
        }
    }
}
