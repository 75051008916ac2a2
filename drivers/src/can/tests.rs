//! Master + emulator in one process over a `MemoryBus` (the emulator on its own thread),
//! and the test plant.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::bus::{BusError, CanBus, MemoryBus};
use super::cia402::State;
use super::config::CanBusConfig;
use super::emulator::{
    EMULATOR_VENDOR_ID, EmulatedPlant, Emulator, EmulatorConfig, EmulatorStats, FaultInjection,
};
use super::frame::{CanFrame, CobKind};
use super::heartbeat::NmtState;
use super::master::CanMaster;
use super::nmt;
use super::sdo::{self, SdoRequest};
use crate::drive::BringUpStep;
use crate::{AXES, Drive, DriveError, DriveStatus};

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

/// One event of the bring-up seen from the master's side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ev {
    Nmt(u8, u8),
    Write(u16, u8, u32),
    Read(u16, u8),
    Cw(u16),
}

/// What the master sent to node 1 (NMT to node 1 or all, SDO requests, RPDO1
/// controlwords with consecutive duplicates removed).
fn node1_events(frames: &[CanFrame]) -> Vec<Ev> {
    let mut ev = Vec::new();
    for f in frames {
        let e = match f.kind() {
            CobKind::Nmt => {
                let r = nmt::decode(f.id, f.payload()).unwrap();
                if !r.addresses(1) {
                    continue;
                }
                Ev::Nmt(r.command.code(), r.node)
            }
            CobKind::SdoRequest { node: 1 } => match sdo::decode_request(f.id, f.payload())
                .unwrap()
                .1
            {
                SdoRequest::Download { index, sub, data } => Ev::Write(index, sub, data.as_u32()),
                SdoRequest::Upload { index, sub } => Ev::Read(index, sub),
                _ => continue,
            },
            CobKind::Rpdo { pdo: 1, node: 1 } => Ev::Cw(u16::from_le_bytes([f.data[0], f.data[1]])),
            _ => continue,
        };
        if matches!(e, Ev::Cw(_)) && ev.last() == Some(&e) {
            continue;
        }
        ev.push(e);
    }
    ev
}

#[test]
fn bring_up_frames_in_order() {
    let mut r = rig();
    let t0 = Instant::now();
    r.master.enable().unwrap();
    let sdo_requests = r
        .sent()
        .iter()
        .filter(|f| matches!(f.kind(), CobKind::SdoRequest { .. }))
        .count();
    eprintln!(
        "bring-up (in memory): {:?}, {sdo_requests} SDO requests for 4 nodes",
        t0.elapsed()
    );
    assert_eq!(r.master.status(), DriveStatus::Enabled);
    let frames = r.sent();
    let ev = node1_events(&frames);
    // Skip the liveness probes (SDO reads of 0x1000) before pre-operational.
    let start = ev.iter().position(|e| *e == Ev::Nmt(0x80, 1)).unwrap();
    let expected = vec![
        Ev::Nmt(0x80, 1),
        // Identity: 0x1018 vendor, product, revision, serial; the strings (segmented).
        Ev::Read(0x1018, 1),
        Ev::Read(0x1018, 2),
        Ev::Read(0x1018, 3),
        Ev::Read(0x1018, 4),
        Ev::Read(0x1008, 0),
        Ev::Read(0x1009, 0),
        Ev::Read(0x100A, 0),
        // RPDO1: disable, count 0, entries, count, transmission type, enable.
        Ev::Write(0x1400, 1, 0x8000_0201),
        Ev::Write(0x1600, 0, 0),
        Ev::Write(0x1600, 1, 0x6040_0010),
        Ev::Write(0x1600, 2, 0x6071_0010),
        Ev::Write(0x1600, 0, 2),
        Ev::Write(0x1400, 2, 1),
        Ev::Write(0x1400, 1, 0x0000_0201),
        // Unused RPDOs off.
        Ev::Write(0x1401, 1, 0x8000_0301),
        Ev::Write(0x1402, 1, 0x8000_0401),
        Ev::Write(0x1403, 1, 0x8000_0501),
        // TPDO1 (bit 30: no RTR).
        Ev::Write(0x1800, 1, 0xC000_0181),
        Ev::Write(0x1A00, 0, 0),
        Ev::Write(0x1A00, 1, 0x6041_0010),
        Ev::Write(0x1A00, 2, 0x6064_0020),
        Ev::Write(0x1A00, 0, 2),
        Ev::Write(0x1800, 2, 1),
        Ev::Write(0x1800, 1, 0x4000_0181),
        // TPDO2 (velocity, off by default) and the unused ones off.
        Ev::Write(0x1801, 1, 0xC000_0281),
        Ev::Write(0x1802, 1, 0xC000_0381),
        Ev::Write(0x1803, 1, 0xC000_0481),
        // CST supported (0x6502 bit 9) before mode 10.
        Ev::Read(0x6502, 0),
        Ev::Write(0x6060, 0, 10),
        Ev::Write(0x1017, 0, 100),
        Ev::Write(0x1016, 1, 0x007F_012C),
        Ev::Write(0x6007, 0, 1),
        Ev::Read(0x6076, 0),
        Ev::Read(0x6061, 0),
        Ev::Nmt(0x01, 1),
        Ev::Cw(0x06),
        Ev::Cw(0x07),
        Ev::Cw(0x0F),
    ];
    assert_eq!(ev[start..], expected[..], "full: {ev:#?}");

    // Across nodes: all pre-op before any configuration, all configured before any
    // start, all started before the first SYNC.
    let pos = |pred: &dyn Fn(&CanFrame) -> bool| frames.iter().position(pred).unwrap();
    let rpos = |pred: &dyn Fn(&CanFrame) -> bool| frames.iter().rposition(pred).unwrap();
    let last_preop = rpos(&|f| f.id == 0 && f.data[0] == 0x80);
    let first_cfg = pos(&|f| f.id == 0x601 && f.data[0] != 0x40);
    let last_cfg = rpos(&|f| (0x601..=0x604).contains(&f.id) && f.data[1..3] == [0x61, 0x60]);
    let first_start = pos(&|f| f.id == 0 && f.data[0] == 0x01);
    let last_start = rpos(&|f| f.id == 0 && f.data[0] == 0x01);
    let first_sync = pos(&|f| f.id == 0x080);
    assert!(last_preop < first_cfg && last_cfg < first_start && last_start < first_sync);
    let (_, states, nmt) = r.stop();
    assert_eq!(states, [Some(State::OperationEnabled); AXES]);
    assert_eq!(nmt, [Some(NmtState::Operational); AXES]);
}

#[test]
fn closed_loop_1000_cycles() {
    let mut r = rig();
    r.master.enable().unwrap();
    let target = [0.10, -0.05, 0.20, -0.15];
    let (kp, kd, dt) = (20.0, 2.0, 0.002);
    let mut last = r.master.read().unwrap().position_rad;
    for _ in 0..1000 {
        let fb = r.master.read().unwrap();
        let mut tau = [0.0; AXES];
        for i in 0..AXES {
            let v = (fb.position_rad[i] - last[i]) / dt;
            tau[i] = kp * (target[i] - fb.position_rad[i]) - kd * v;
        }
        last = fb.position_rad;
        r.master.write(&tau).unwrap();
    }
    let fb = r.master.read().unwrap();
    for i in 0..AXES {
        assert!(
            (fb.position_rad[i] - target[i]).abs() < 5e-3,
            "axis {i}: {} vs {}",
            fb.position_rad[i],
            target[i]
        );
    }
    assert!(
        fb.velocity_rad_s.is_none(),
        "TPDO2 velocity is off by default"
    );
    let c = r.master.counters();
    assert_eq!(c.cycles, 1002);
    assert!(c.tpdo_missed.iter().sum::<u64>() <= 4, "{c:?}");
    assert!(c.tpdo_received >= 4 * 1002 - 4, "{c:?}");
    assert_eq!(c.tpdo_malformed + c.emcy_received + c.foreign, 0, "{c:?}");
    assert_eq!(r.master.shared_counters().snapshot(), c);
    r.master.disable().unwrap();
    let (stats, _, _) = r.stop();
    assert!(stats.syncs >= 1002, "{stats}");
}

#[test]
fn velocity_tpdo_when_enabled() {
    let mut cfg = test_config();
    cfg.tpdos[1].enabled = true;
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    for _ in 0..50 {
        r.master.read().unwrap();
        r.master.write(&[1.0, 0.0, 0.0, -1.0]).unwrap();
    }
    let fb = r.master.read().unwrap();
    let v = fb.velocity_rad_s.unwrap();
    assert!(v[0] > 0.5 && v[3] < -0.5 && v[1] == 0.0, "{v:?}");
}

#[test]
fn silent_node_gives_no_response() {
    let mut r = rig();
    r.master.enable().unwrap();
    for _ in 0..5 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    r.faults.go_silent(3);
    std::thread::sleep(Duration::from_millis(5));
    let n = r.master.config().pdo_timeout_cycles;
    let mut reads = 0;
    let err = loop {
        reads += 1;
        assert!(reads <= n + 2, "no NoResponse after {reads} reads");
        match r.master.read() {
            Ok(_) => r.master.write(&[0.0; AXES]).unwrap(),
            Err(e) => break e,
        }
    };
    assert_eq!(
        err,
        DriveError::NoResponse {
            axis: 2,
            missed_cycles: n,
            also: 0b0100,
        }
    );
    assert_eq!(r.master.status(), DriveStatus::Fault(err));
    assert_eq!(r.master.read(), Err(err), "latched");
    assert_eq!(r.master.write(&[0.0; AXES]), Err(err));
    assert!(r.master.counters().tpdo_missed[2] >= u64::from(n));
    assert_eq!(r.master.counters().tpdo_missed[0], 0);
}

#[test]
fn emcy_gives_drive_fault_naming_the_node_and_fault_reset_recovers() {
    let mut r = rig();
    r.master.enable().unwrap();
    for _ in 0..5 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    r.faults.inject_emcy(2, 0x2310);
    let mut err = None;
    for _ in 0..20 {
        match r.master.read() {
            Ok(_) => r.master.write(&[0.0; AXES]).unwrap(),
            Err(e) => {
                err = Some(e);
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert_eq!(
        err,
        Some(DriveError::DriveFault {
            axis: 1,
            code: 0x2310
        })
    );
    let d = r.master.diagnostics(1).unwrap();
    assert_eq!(d.node_id, 2);
    assert_eq!(d.last_emcy.map(|e| e.code), Some(0x2310));
    // The master zeroed the torques itself; the supervisor disables and resets.
    r.master.disable().unwrap();
    assert!(matches!(r.master.status(), DriveStatus::Fault(_)));
    assert!(r.master.enable().is_err(), "no enable over a latched fault");
    r.master.fault_reset().unwrap();
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    r.master.enable().unwrap();
    for _ in 0..10 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    let (_, states, _) = r.stop();
    assert_eq!(states, [Some(State::OperationEnabled); AXES]);
}

#[test]
fn disable_sends_disable_controlword_and_nmt_stop() {
    let mut r = rig();
    r.master.enable().unwrap();
    for _ in 0..5 {
        r.master.read().unwrap();
        r.master.write(&[2.0; AXES]).unwrap();
    }
    r.clear_sent();
    r.master.disable().unwrap();
    let sent = r.sent();
    for node in 1..=4u16 {
        let rpdo = sent.iter().find(|f| f.id == 0x200 + node).unwrap();
        assert_eq!(rpdo.payload(), &[0x00, 0x00, 0x00, 0x00], "cw 0, torque 0");
    }
    let sync = sent.iter().position(|f| f.id == 0x080).unwrap();
    let stop = sent.iter().position(|f| f.id == 0x000).unwrap();
    assert!(sync < stop);
    assert_eq!(sent[stop].payload(), &[0x02, 0x00], "NMT stop to all");
    assert_eq!(sent.last().unwrap().payload(), &[0x02, 0x00]);
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    assert_eq!(r.master.read(), Err(DriveError::NotEnabled));
    r.master.disable().unwrap();
    r.master.disable().unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let (_, states, nmt) = r.stop();
    assert_eq!(states, [Some(State::SwitchOnDisabled); AXES]);
    assert_eq!(nmt, [Some(NmtState::Stopped); AXES]);
}

#[test]
fn disable_before_enable_is_safe() {
    let mut r = rig();
    r.master.disable().unwrap();
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    assert_eq!(
        r.sent().len(),
        1,
        "only the NMT stop: nothing was configured"
    );
}

#[test]
fn wrong_rated_torque_fails_bring_up() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.rated_torque_mnm = 100_000;
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::RatedTorque,
            code: 100_000
        })
    );
    assert_eq!(r.master.status(), DriveStatus::Disabled);
}

#[test]
fn missing_node_fails_boot_up() {
    let mut cfg = test_config();
    cfg.boot_timeout = Duration::from_millis(300);
    cfg.sdo_timeout = Duration::from_millis(50);
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.node_ids = [1, 2, 3, 9];
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 3,
            step: BringUpStep::BootUp,
            code: 0x0504_0000
        })
    );
}

#[test]
fn bus_off_is_a_bus_error() {
    let mut r = rig();
    r.master.enable().unwrap();
    r.master.read().unwrap();
    r.master.write(&[0.0; AXES]).unwrap();
    r.faults.bus_off();
    let mut err = None;
    for _ in 0..20 {
        std::thread::sleep(Duration::from_millis(2));
        match r.master.read() {
            Ok(_) => {
                let _ = r.master.write(&[0.0; AXES]);
            }
            Err(e) => {
                err = Some(e);
                break;
            }
        }
    }
    assert_eq!(err, Some(DriveError::Bus { code: 0x40 }));
}

#[test]
fn malformed_and_foreign_frames_are_counted_not_trusted() {
    let mut r = rig();
    r.master.enable().unwrap();
    r.faults.send_raw(CanFrame::new(0x082, &[0x10]).unwrap()); // EMCY too short
    r.faults
        .send_raw(CanFrame::new(0x703, &[0x05, 0x00]).unwrap()); // heartbeat too long
    r.faults
        .send_raw(CanFrame::new(0x185, &[1, 2, 3, 4, 5, 6]).unwrap()); // node 5
    r.faults
        .send_raw(CanFrame::new(0x581, &[0x60, 0, 0x20, 0, 0, 0, 0, 0]).unwrap()); // stray SDO
    r.faults.send_raw(CanFrame::new(0x581, &[0x60, 0]).unwrap()); // short SDO
    r.faults
        .send_raw(CanFrame::new(0x181, &[0x37, 0x02]).unwrap()); // short TPDO
    std::thread::sleep(Duration::from_millis(10));
    for _ in 0..5 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    let c = r.master.counters();
    assert_eq!(c.emcy_malformed, 1, "{c:?}");
    assert_eq!(c.heartbeat_malformed, 1, "{c:?}");
    assert!(c.foreign >= 1, "{c:?}");
    assert_eq!(c.sdo_unexpected, 1, "{c:?}");
    assert_eq!(c.sdo_malformed, 1, "{c:?}");
    // The short TPDO is malformed whether it arrived before or after SYNC.
    assert_eq!((c.tpdo_late, c.tpdo_malformed), (0, 1), "{c:?}");
    assert_eq!(r.master.status(), DriveStatus::Enabled);
}

#[test]
fn master_heartbeat_keeps_the_drives_consumer_happy_and_silence_trips_it() {
    let mut cfg = test_config();
    cfg.master_heartbeat_ms = 20;
    cfg.heartbeat_consumer_ms = 60;
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    for _ in 0..40 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(r.master.counters().master_heartbeats >= 2);
    // The master goes silent (no read/write): the drives' consumers trip (0x6007 = 1,
    // fault) and the next read sees it.
    std::thread::sleep(Duration::from_millis(150));
    let e = r.master.read().unwrap_err();
    assert!(
        matches!(e, DriveError::DriveFault { code: 0x8130, .. }),
        "{e:?}"
    );
}

/// One service period on the master: read, then write `torque`.
fn period(m: &mut CanMaster<RecordingBus>, torque: f64) -> Result<(), DriveError> {
    m.read()?;
    m.write(&[torque; AXES])
}

fn rpdo1_of(frames: &[CanFrame], node: u16) -> Vec<(u16, i16)> {
    frames
        .iter()
        .filter(|f| f.id == 0x200 + node)
        .map(|f| {
            let d = f.payload();
            (
                u16::from_le_bytes([d[0], d[1]]),
                i16::from_le_bytes([d[2], d[3]]),
            )
        })
        .collect()
}

#[test]
fn serve_split_bring_up_idles_torque_off_then_enables_over_pdos_one_step_per_period() {
    use crate::Transition;
    let mut r = rig();
    r.master.bring_up().unwrap();
    assert_eq!(
        r.master.status(),
        DriveStatus::Disabled,
        "brought up, not enabled"
    );
    // Idle: encoders read every period, torque forced to zero with controlword shutdown.
    r.clear_sent();
    for _ in 0..20 {
        period(&mut r.master, 5.0).unwrap();
        assert_eq!(r.master.poll_transition(), Ok(Transition::Done));
    }
    for node in 1..=4u16 {
        let sent = rpdo1_of(&r.sent(), node);
        assert_eq!(sent.len(), 20);
        assert!(
            sent.iter().all(|&c| c == (0x06, 0)),
            "node {node}: {sent:04X?}"
        );
        let d = r.master.diagnostics(usize::from(node) - 1).unwrap();
        assert_eq!(d.state, Some(State::ReadyToSwitchOn), "node {node}");
    }
    // No SDO traffic from here on: everything is PDO, NMT, SYNC.
    r.clear_sent();
    r.master.request_enable().unwrap();
    let mut periods = 0;
    loop {
        period(&mut r.master, 0.0).unwrap();
        periods += 1;
        match r.master.poll_transition().unwrap() {
            Transition::Done => break,
            Transition::Pending => assert!(periods < 100, "bounded"),
        }
    }
    assert_eq!(r.master.status(), DriveStatus::Enabled);
    eprintln!("request_enable → operation enabled: {periods} periods");
    assert!(
        (2..=10).contains(&periods),
        "switch on, enable operation: {periods} periods"
    );
    period(&mut r.master, 1.27).unwrap();
    let sent = r.sent();
    assert!(
        sent.iter()
            .all(|f| !matches!(f.kind(), CobKind::SdoRequest { .. })),
        "no SDO inside the loop"
    );
    let cws: Vec<u16> = rpdo1_of(&sent, 1).iter().map(|c| c.0).collect();
    let (on, op) = (
        cws.iter().position(|&c| c == 0x07).unwrap(),
        cws.iter().position(|&c| c == 0x0F).unwrap(),
    );
    assert!(on < op, "{cws:04X?}");
    assert_eq!(
        rpdo1_of(&sent, 1).last(),
        Some(&(0x0F, 10)),
        "torque applied once enabled"
    );
    // disable: shutdown with zero torque at once, encoders still read.
    r.clear_sent();
    r.master.request_disable().unwrap();
    for _ in 0..5 {
        period(&mut r.master, 3.0).unwrap();
    }
    assert!(rpdo1_of(&r.sent(), 2).iter().all(|&c| c == (0x06, 0)));
    assert_eq!(
        r.master.diagnostics(1).unwrap().state,
        Some(State::ReadyToSwitchOn)
    );
    // A drive fault while idle is a fault of the master, with zero torque.
    r.faults.inject_emcy(3, 0x2310);
    let mut err = None;
    for _ in 0..50 {
        if let Err(e) = period(&mut r.master, 0.0) {
            err = Some(e);
            break;
        }
    }
    assert_eq!(
        err,
        Some(DriveError::DriveFault {
            axis: 2,
            code: 0x2310
        })
    );
    r.master.disable().unwrap();
    // Non-blocking fault reset: ends ready to switch on, never enabled.
    r.clear_sent();
    r.master.request_fault_reset().unwrap();
    let mut periods = 0;
    loop {
        let _ = period(&mut r.master, 4.0);
        periods += 1;
        match r.master.poll_transition().unwrap() {
            Transition::Done => break,
            Transition::Pending => assert!(periods < 200, "bounded"),
        }
    }
    assert_eq!(r.master.status(), DriveStatus::Disabled);
    for _ in 0..5 {
        period(&mut r.master, 4.0).unwrap();
    }
    let sent = r.sent();
    assert!(
        sent.iter()
            .all(|f| !matches!(f.kind(), CobKind::SdoRequest { .. }))
    );
    for node in 1..=4u16 {
        let cws = rpdo1_of(&sent, node);
        assert!(
            cws.iter().all(|&(cw, t)| cw & 0x0F != 0x0F && t == 0),
            "node {node}: never enabled, zero torque: {cws:04X?}"
        );
        assert_eq!(
            r.master.diagnostics(usize::from(node) - 1).unwrap().state,
            Some(State::ReadyToSwitchOn)
        );
    }
    let faulted = rpdo1_of(&sent, 3);
    assert!(
        faulted.iter().any(|c| c.0 & 0x80 != 0),
        "fault reset edge to node 3"
    );
    // And it can be enabled again.
    r.master.request_enable().unwrap();
    for _ in 0..20 {
        period(&mut r.master, 0.0).unwrap();
    }
    assert_eq!(r.master.status(), DriveStatus::Enabled);
}

#[test]
fn serve_split_enable_that_never_completes_faults_after_the_bounded_periods() {
    use crate::Transition;
    let mut cfg = test_config();
    cfg.enable_timeout_cycles = 5;
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    r.master.bring_up().unwrap();
    // Node 4 goes silent: its statusword never arrives, so it can never be enabled.
    r.faults.go_silent(4);
    r.master.request_enable().unwrap();
    let mut result = Ok(Transition::Pending);
    for _ in 0..20 {
        let _ = period(&mut r.master, 0.0);
        result = r.master.poll_transition();
        if result != Ok(Transition::Pending) {
            break;
        }
    }
    assert!(
        matches!(result, Err(DriveError::NoResponse { axis: 3, .. })),
        "{result:?}"
    );
    assert!(matches!(r.master.status(), DriveStatus::Fault(_)));
}

// ---------------------------------------------------------------- issue 12: bring-up

fn sdo_objects_sent(frames: &[CanFrame]) -> Vec<(u16, u8)> {
    frames
        .iter()
        .filter_map(|f| match f.kind() {
            CobKind::SdoRequest { .. } => match sdo::decode_request(f.id, f.payload()) {
                Ok((_, SdoRequest::Download { index, sub, .. })) => Some((index, sub)),
                _ => None,
            },
            _ => None,
        })
        .collect()
}

fn failure(r: &Rig) -> String {
    r.master
        .bring_up_failure()
        .map(|f| f.message.clone())
        .unwrap_or_default()
}

#[test]
fn optional_objects_are_written_only_when_asked() {
    let mut cfg = test_config();
    cfg.heartbeat_consumer_ms = 0;
    cfg.write_abort_connection_option = false;
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.missing_objects = vec![0x1016, 0x6007];
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    let written = sdo_objects_sent(&r.sent());
    assert!(
        !written.iter().any(|&(i, _)| i == 0x1016 || i == 0x6007),
        "{written:04X?}"
    );
    assert!(written.contains(&(0x6060, 0)));
    assert!(r.master.bring_up_failure().is_none());
}

#[test]
fn optional_object_asked_for_but_missing_is_refused_naming_it() {
    // heartbeat_consumer_ms = 300 (test_config) asks for 0x1016.
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.missing_objects = vec![0x1016];
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::SdoConfiguration,
            code: 0x0602_0000
        })
    );
    let m = failure(&r);
    for part in [
        "node 1 (axis 1)",
        "0x1016:01",
        "0x06020000",
        "object does not exist in the object dictionary",
        "heartbeat_consumer_ms",
    ] {
        assert!(m.contains(part), "{part:?} not in {m}");
    }
    // Same for 0x6007 when asked.
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.missing_objects = vec![0x6007];
    let mut r = rig_with(cfg, ecfg);
    assert!(r.master.enable().is_err());
    let m = failure(&r);
    assert!(m.contains("0x6007:00") && m.contains("0x06020000"), "{m}");
}

#[test]
fn missing_required_object_names_node_object_code_and_meaning() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.missing_objects = vec![0x6071];
    let mut r = rig_with(cfg, ecfg);
    let e = r.master.enable().unwrap_err();
    assert_eq!(
        e,
        DriveError::BringUp {
            axis: 0,
            step: BringUpStep::PdoMapping,
            code: 0x0602_0000
        }
    );
    let f = r.master.bring_up_failure().unwrap().clone();
    assert_eq!(f.object, Some((0x6071, 0)));
    assert_eq!(f.node_id, 1);
    for part in [
        "node 1",
        "0x6071:00",
        "0x06020000",
        "object does not exist in the object dictionary",
    ] {
        assert!(f.message.contains(part), "{part:?} not in {}", f.message);
    }
    assert_eq!(r.master.shared_info().snapshot().failure, Some(f));
}

#[test]
fn two_silent_drives_are_both_named() {
    let mut cfg = test_config();
    cfg.boot_timeout = Duration::from_millis(300);
    cfg.sdo_timeout = Duration::from_millis(50);
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.node_ids = [1, 2, 8, 9];
    let mut r = rig_with(cfg, ecfg);
    assert!(matches!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 2,
            step: BringUpStep::BootUp,
            ..
        })
    ));
    let f = r.master.bring_up_failure().unwrap();
    assert_eq!(f.axes, vec![2, 3]);
    assert!(
        f.message.contains("node 3 (axis 3)") && f.message.contains("node 4 (axis 4)"),
        "{}",
        f.message
    );
    assert!(f.message.contains("can.boot_timeout_ms"), "{}", f.message);
}

#[test]
fn two_drives_silent_in_the_loop_are_both_named() {
    let mut r = rig();
    r.master.enable().unwrap();
    for _ in 0..3 {
        r.master.read().unwrap();
        r.master.write(&[0.0; AXES]).unwrap();
    }
    r.faults.go_silent(2);
    r.faults.go_silent(4);
    std::thread::sleep(Duration::from_millis(5));
    let err = (0..20)
        .find_map(|_| match r.master.read() {
            Ok(_) => {
                r.master.write(&[0.0; AXES]).unwrap();
                None
            }
            Err(e) => Some(e),
        })
        .unwrap();
    assert!(
        matches!(
            err,
            DriveError::NoResponse {
                axis: 1,
                also: 0b1010,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("silent too: axis 4"), "{err}");
}

#[test]
fn identity_is_read_by_expedited_and_segmented_upload() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    let name = "ETEL-like emulated drive, 30 B";
    assert_eq!(name.len(), 30);
    ecfg.device_name = Some(name.to_owned());
    ecfg.hardware_version = Some(String::new());
    ecfg.software_version = None;
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    let ids = r.master.identities().to_vec();
    assert_eq!(ids.len(), AXES);
    assert_eq!(ids[1].node_id, 2);
    assert_eq!(ids[1].vendor_id, EMULATOR_VENDOR_ID);
    assert_eq!(ids[1].product_code, Some(0x402));
    assert_eq!(ids[1].serial_number, Some(1002));
    assert_eq!(ids[1].device_name, name);
    assert_eq!(ids[1].hardware_version, "", "empty string, segmented");
    assert_eq!(ids[1].software_version, "unknown", "0x100A absent");
    assert_eq!(r.master.shared_info().snapshot().identities, ids);
    // 30 bytes: 5 segments (7, 7, 7, 7, 2) with toggles 0, 1, 0, 1, 0.
    let segs: Vec<u8> = r
        .sent()
        .iter()
        .filter(|f| f.id == 0x602 && f.data[0] & 0xE0 == 0x60)
        .map(|f| f.data[0])
        .collect();
    // 0x1008 (5 segments) then 0x1009 (1 empty segment).
    assert_eq!(segs, [0x60, 0x70, 0x60, 0x70, 0x60, 0x60]);
}

#[test]
fn segmented_upload_without_size_indicated() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.segmented_size_indicated = false;
    ecfg.device_name = Some("fourteen bytes".to_owned());
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
    assert_eq!(r.master.identities()[0].device_name, "fourteen bytes");
}

#[test]
fn segment_toggle_error_aborts_the_transfer() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.segment_toggle_error = true;
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::Identity,
            code: 0x0503_0000
        })
    );
    let m = failure(&r);
    assert!(
        m.contains("0x1008:00") && m.contains("toggle bit not alternated"),
        "{m}"
    );
    // The master aborted the transfer on the bus: 601#80 08 10 00 00 00 03 05.
    assert!(
        r.sent()
            .iter()
            .any(|f| f.id == 0x601 && f.payload() == [0x80, 0x08, 0x10, 0, 0, 0, 0x03, 0x05]),
        "no abort frame"
    );
}

#[test]
fn expected_identity_mismatch_is_refused() {
    let mut cfg = test_config();
    cfg.expected_identity[2].vendor_id = Some(EMULATOR_VENDOR_ID);
    cfg.expected_identity[2].serial_number = Some(5);
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 2,
            step: BringUpStep::Identity,
            code: 0
        })
    );
    let m = failure(&r);
    assert!(
        m.contains("node 3 (axis 3)") && m.contains("0x1018:04 serial number is 0x000003EB"),
        "{m}"
    );
    // Nothing was configured on any drive.
    assert!(sdo_objects_sent(&r.sent()).is_empty());
    // A matching expectation passes.
    let mut cfg = test_config();
    cfg.expected_identity[2].serial_number = Some(1003);
    cfg.expected_identity[0].device_name = Some("dualv emulated CiA 402 drive".into());
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with(cfg, ecfg);
    r.master.enable().unwrap();
}

#[test]
fn drive_without_cst_in_0x6502_is_refused_before_mode_10() {
    let cfg = test_config();
    let mut ecfg = EmulatorConfig::from(&cfg);
    ecfg.supported_modes = 0b0000_0101; // profile position and velocity only
    let mut r = rig_with(cfg, ecfg);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::ModeOfOperation,
            code: 0b101
        })
    );
    assert!(failure(&r).contains("0x6502:00"), "{}", failure(&r));
    assert!(!sdo_objects_sent(&r.sent()).contains(&(0x6060, 0)));
}

#[test]
fn cst_operation_enabled_statusword_is_0x1237() {
    let mut r = rig();
    r.master.enable().unwrap();
    r.master.read().unwrap();
    r.master.write(&[0.0; AXES]).unwrap();
    r.master.read().unwrap();
    let d = r.master.diagnostics(0).unwrap();
    assert_eq!(d.statusword, 0x1237);
    assert_eq!(d.state, Some(State::OperationEnabled));
}

#[test]
fn extended_and_remote_frames_are_counted() {
    let mut r = rig();
    r.master.enable().unwrap();
    r.master.bus_mut().ignored = (3, 2);
    r.master.read().unwrap();
    let c = r.master.counters();
    assert_eq!((c.extended_frames, c.remote_frames), (3, 2));
    assert_eq!(r.master.shared_counters().snapshot().remote_frames, 2);
}

#[test]
fn sdo_timeout_is_honoured_with_a_slow_drive() {
    // Node 1 answers 0x1018:01 after 80 ms.
    fn slow(f: &CanFrame) -> bool {
        f.id == 0x581 && f.data[1..4] == [0x18, 0x10, 0x01]
    }
    let wrap = |b| -> Box<dyn CanBus + Send> {
        Box::new(SlowBus {
            inner: b,
            held: Vec::new(),
            delay: Duration::from_millis(80),
            slow,
        })
    };
    let mut cfg = test_config();
    cfg.sdo_timeout = Duration::from_millis(20);
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with_bus(cfg, ecfg, wrap);
    assert_eq!(
        r.master.enable(),
        Err(DriveError::BringUp {
            axis: 0,
            step: BringUpStep::Identity,
            code: 0x0504_0000
        })
    );
    assert!(
        failure(&r).contains("SDO protocol timed out"),
        "{}",
        failure(&r)
    );
    let mut cfg = test_config();
    cfg.sdo_timeout = Duration::from_millis(400);
    let ecfg = EmulatorConfig::from(&cfg);
    let mut r = rig_with_bus(cfg, ecfg, wrap);
    r.master.enable().unwrap();
}
