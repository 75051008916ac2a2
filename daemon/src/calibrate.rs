//! Joint calibration of the CAN drives (`docs/can.md`, "Joint calibration"):
//! `dualvd calibrate`, and the start-up check of the redundant encoders that `run --drive
//! can` and `serve --drive can` make before any torque. Neither enables a drive: the
//! encoders are read with the master brought up to *ready to switch on* (controlword
//! shutdown, target torque 0 whatever is asked), see `drivers/src/can/calibration.rs`.

use std::path::{Path, PathBuf};

use dualv_config::Config;
use dualv_controller::{Kinematics, Pose};
use dualv_drivers::Drive;
use dualv_drivers::can::calibration::{self, Consistency, JointMap};
use dualv_drivers::can::{CanBus, CanMaster, SocketCanBus};

use dualv_runtime::setup;
use dualv_runtime::setup::can::{bus_config, bus_load_summary, claim_bus};

/// Encoder samples averaged by the start-up check.
pub const STARTUP_SAMPLES: usize = 10;
/// `dualvd calibrate` refuses samples that spread over more increments than this: the
/// plate moved (or was not held) while it sampled.
pub const MAX_SPREAD_COUNTS: i64 = 64;

/// The tolerance of the start-up check: `limits.encoder_consistency_mm` (the same bound
/// the control loop's redundant-encoder check faults on).
pub fn tolerance_m(cfg: &Config) -> f64 {
    cfg.limits.encoder_consistency_mm / 1000.0
}

/// The redundant-encoder check on a master already brought up (Ready, torque off):
/// [`STARTUP_SAMPLES`] cycles averaged, FK, residual against the tolerance. `Err` is the
/// refusal, naming the residual and the offsets that look wrong. The master stays Ready.
pub fn startup_check<B: CanBus + Send>(
    master: &mut CanMaster<B>,
    kin: &Kinematics,
    tolerance_m: f64,
) -> Result<Consistency, String> {
    let period = master.config().bringup_period;
    let samples = calibration::sample_encoders(master, STARTUP_SAMPLES, period)
        .map_err(|e| format!("reading the encoders before enabling failed: {e}"))?;
    let map = JointMap::new(master.config());
    let c = calibration::check_consistency(kin, &samples.joints_rad(&map), tolerance_m);
    if c.ok() {
        tracing::info!("encoder check before enabling passed: {c}");
        Ok(c)
    } else {
        Err(format!(
            "refusing to enable the drives (no torque was applied): {c}"
        ))
    }
}

/// `dualvd run --drive can`, before the loop: bring the drives up (torque off, ready to
/// switch on) and run [`startup_check`]. Passed, the drives stay up and the loop's
/// `enable` only steps them to operation enabled, as `serve` does: a second SDO bring-up
/// would leave the bus without SYNC and master heartbeat for as long as it takes, which
/// a drive with a short heartbeat consumer time (0x1016) reports as EMCY 0x8130 before
/// the run even starts. Refused, the drives are stopped (controlword 0, NMT stop) and
/// `Err` (exit 2) says why; nothing was enabled.
pub fn check_before_enable<B: CanBus + Send>(
    master: &mut CanMaster<B>,
    cfg: &Config,
) -> Result<(), String> {
    let kin = setup::kinematics(cfg)?;
    // A failed bring-up has already stopped the drives (Drive::bring_up).
    master
        .bring_up()
        .map_err(|e| format!("CAN bring-up (before the encoder check) failed: {e}"))?;
    let r = startup_check(master, &kin, tolerance_m(cfg));
    if r.is_err() {
        let _ = master.disable();
    }
    r.map(|_| ())
}

/// What `dualvd calibrate` was asked.
#[derive(Debug, Clone)]
pub struct CalibrateOptions {
    /// The pose the plate is held at (the fixture), default O.
    pub pose: Pose,
    /// Cycles averaged.
    pub samples: usize,
    /// Where to write the `[can]` snippet (it is printed in any case).
    pub out: Option<PathBuf>,
    /// The CAN interface (default: `can.interface`).
    pub interface: Option<String>,
}

/// `dualvd calibrate --drive can`: bring the drives up WITHOUT enabling them, average
/// the encoders, compute `joint_offset_rad = IK(pose) − direction · counts · 2π /
/// increments`, check it, print the snippet (and write it to `--out`), stop the drives.
pub fn calibrate(cfg: &Config, opts: &CalibrateOptions) -> Result<u8, String> {
    let kin = setup::kinematics(cfg)?;
    let tol = tolerance_m(cfg);
    let bus_cfg = bus_config(cfg, opts.interface.as_deref())?;
    bus_load_summary(cfg)?;
    let _claim = claim_bus(&bus_cfg.interface)?;
    let bus = SocketCanBus::open_for_nodes(&bus_cfg.interface, &bus_cfg.node_ids)
        .map_err(|e| format!("cannot open CAN interface {}: {e}", bus_cfg.interface))?;
    let map = JointMap::new(&bus_cfg);
    let period = bus_cfg.bringup_period;
    let mut master = CanMaster::new(bus, bus_cfg).map_err(|e| e.to_string())?;
    eprintln!(
        "dualvd calibrate: bringing the drives up with the torque off (never enabled); hold the plate at x = {} m, y = {} m, theta = {} deg",
        opts.pose.x,
        opts.pose.y,
        opts.pose.z.to_degrees()
    );
    let sampled = master
        .bring_up()
        .map_err(|e| format!("CAN bring-up failed: {e}"))
        .and_then(|()| {
            calibration::sample_encoders(&mut master, opts.samples.max(1), period)
                .map_err(|e| format!("reading the encoders failed: {e}"))
        });
    let _ = master.disable();
    let samples = sampled?;
    if samples.spread_counts() > MAX_SPREAD_COUNTS {
        return Err(format!(
            "the encoders moved by up to {} increments over the {} samples (at most {MAX_SPREAD_COUNTS}): hold the plate still at the fixture and try again (counts min {:?}, max {:?})",
            samples.spread_counts(),
            samples.samples,
            samples.min_counts,
            samples.max_counts
        ));
    }
    let cal = calibration::compute_offsets(&kin, &opts.pose, &map, &samples, tol)
        .map_err(|e| format!("the calibration pose: {e}"))?;
    let back = cal.after.pose.ok_or_else(|| {
        format!(
            "with the new offsets the forward kinematics does not assemble: {}",
            cal.after
        )
    })?;
    if !cal.after.ok() || (back - opts.pose).norm() > 1e-6 {
        return Err(format!(
            "the new offsets do not give the calibration pose back (FK and IK disagree on the working mode?): {}",
            cal.after
        ));
    }
    eprintln!(
        "dualvd calibrate: {} samples, spread {} increments; with the configured offsets: {}",
        samples.samples,
        samples.spread_counts(),
        cal.before
    );
    let old = map.offsets_rad();
    for (a, old) in old.iter().enumerate() {
        eprintln!(
            "  axis {}: mean counts {:.1}, IK {:.6} rad, offset {:.9} rad (was {:.9}, change {:+.4} deg)",
            a + 1,
            samples.mean_counts[a],
            cal.expected_joints_rad[a],
            cal.offsets_rad[a],
            old,
            (cal.offsets_rad[a] - old).to_degrees()
        );
    }
    let snippet = cal.toml_snippet(&samples);
    print!("{snippet}");
    if let Some(out) = &opts.out {
        write_snippet(out, &snippet)?;
        eprintln!("dualvd calibrate: wrote {}", out.display());
    }
    Ok(0)
}

fn write_snippet(path: &Path, text: &str) -> Result<(), String> {
    std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// `a,b,c,d` (increments) for `dualvd emulate --encoder-offset-counts`.
pub fn parse_counts(text: &str) -> Result<[i32; dualv_drivers::AXES], String> {
    let v: Vec<i32> = text
        .split(',')
        .map(|p| p.trim().parse::<i32>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            format!("--encoder-offset-counts expects four integers a,b,c,d, got `{text}`")
        })?;
    v.try_into()
        .map_err(|_| format!("--encoder-offset-counts expects four integers a,b,c,d, got `{text}`"))
}

// Against emulated drives: the emulator feature (on by default) is needed.
#[cfg(all(test, feature = "emulator"))]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use std::sync::atomic::AtomicBool;
    use std::sync::{Arc, Mutex};
    use std::time::Duration;

    use dualv_config::Config;
    use dualv_drivers::can::cia402::State;
    use dualv_drivers::can::{
        BusError, CanBus, CanBusConfig, CanFrame, CanMaster, EmulatedPlant, Emulator,
        EmulatorConfig, MemoryBus,
    };
    use dualv_drivers::{AXES, Drive, DriveStatus};

    use super::check_before_enable;
    use dualv_runtime::setup::can::bus_config;

    /// The plate at rest, recording the largest torque it was ever given.
    struct Still {
        q: [f64; AXES],
        max_torque: Arc<Mutex<f64>>,
    }

    impl EmulatedPlant for Still {
        fn apply_torque_and_step(&mut self, torque_nm: [f64; AXES]) {
            let mut m = self.max_torque.lock().unwrap();
            for t in torque_nm {
                *m = m.max(t.abs());
            }
        }
        fn joint_positions_rad(&self) -> [f64; AXES] {
            self.q
        }
    }

    struct Recording {
        inner: MemoryBus,
        sent: Arc<Mutex<Vec<CanFrame>>>,
    }

    impl CanBus for Recording {
        fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
            self.sent.lock().unwrap().push(*f);
            self.inner.send(f)
        }
        fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
            self.inner.recv(timeout)
        }
    }

    /// What [`run_check`] saw.
    struct Checked {
        result: Result<(), String>,
        /// The RPDO1 controlwords sent.
        controlwords: Vec<u16>,
        /// NMT commands sent (byte 0 of COB-ID 0), in order.
        nmt: Vec<u8>,
        /// The largest torque the plant saw (N·m).
        max_torque_nm: f64,
        /// The drives' final states.
        states: [Option<State>; AXES],
    }

    /// `run --drive can`'s check against the emulator (plate at O, encoder shift) over the
    /// in-memory bus; `then_enable` enables after a passed check, as the loop does.
    /// The shipped CAN file, its bus settings for the in-memory bus (timeouts generous:
    /// the tests share two CPUs, the bring-up paced at 1 ms), and the joints of the plate
    /// at O.
    fn shipped_can_setup() -> (Config, CanBusConfig, [f64; AXES]) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/dual-v-can.toml");
        let cfg = Config::load(std::path::Path::new(path)).expect("shipped CAN file");
        let mut bus_cfg = bus_config(&cfg, Some("mem")).unwrap();
        bus_cfg.sdo_timeout = Duration::from_millis(500);
        bus_cfg.enable_timeout = Duration::from_secs(3);
        bus_cfg.bringup_period = Duration::from_millis(1);
        let q = dualv_runtime::setup::kinematics(&cfg)
            .unwrap()
            .inverse(&dualv_controller::Pose::zeros())
            .unwrap()
            .into();
        (cfg, bus_cfg, q)
    }

    fn run_check(shift: [i32; AXES], then_enable: bool) -> Checked {
        let (cfg, mut bus_cfg, q) = shipped_can_setup();
        bus_cfg.sync_timeout = Duration::from_millis(50);
        let max_torque = Arc::new(Mutex::new(0.0));
        let mut ecfg = EmulatorConfig::from(&bus_cfg);
        ecfg.start_offset_increments = shift;
        let mut emu = Emulator::new(
            ecfg,
            Still {
                q,
                max_torque: max_torque.clone(),
            },
        );
        let (a, mut b) = MemoryBus::pair();
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let emu_thread = std::thread::spawn(move || {
            emu.run(&mut b, &stop2).unwrap();
            std::array::from_fn(|i| emu.drive_state(i))
        });
        let sent = Arc::new(Mutex::new(Vec::new()));
        let mut master = CanMaster::new(
            Recording {
                inner: a,
                sent: sent.clone(),
            },
            bus_cfg,
        )
        .unwrap();
        let result = check_before_enable(&mut master, &cfg);
        assert_ne!(master.status(), DriveStatus::Enabled);
        if then_enable && result.is_ok() {
            master.enable().expect("enable after the check");
            assert_eq!(master.status(), DriveStatus::Enabled);
            master.disable().unwrap();
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let states = emu_thread.join().unwrap();
        let sent = sent.lock().unwrap();
        Checked {
            result,
            controlwords: sent
                .iter()
                .filter(|f| (0x201..=0x204).contains(&f.id))
                .map(|f| u16::from_le_bytes([f.data[0], f.data[1]]))
                .collect(),
            nmt: sent
                .iter()
                .filter(|f| f.id == 0)
                .map(|f| f.data[0])
                .collect(),
            max_torque_nm: *max_torque.lock().unwrap(),
            states,
        }
    }

    #[test]
    fn run_refuses_shifted_encoders_before_enabling_and_passes_calibrated_ones() {
        // Axis 3 off by 2° (2^20 / 180 increments).
        let refused = run_check([0, 0, 5825, 0], false);
        let e = refused.result.expect_err("refused");
        assert!(e.contains("refusing to enable the drives"), "{e}");
        assert!(e.contains("axis 3 -2.000 deg"), "{e}");
        let cws = &refused.controlwords;
        assert!(
            cws.iter().all(|&c| c == 0x0006 || c == 0x0000),
            "only shutdown / disable voltage: {cws:x?}"
        );
        assert_eq!(refused.max_torque_nm, 0.0);
        assert!(
            refused
                .states
                .iter()
                .all(|s| *s != Some(State::OperationEnabled)),
            "{:?}",
            refused.states
        );
        assert_eq!(
            refused.nmt.last(),
            Some(&0x02),
            "a refused check stops the drives: {:x?}",
            refused.nmt
        );
        // Consistent encoders: the check passes and the drives stay up, so `enable` only
        // steps them to operation enabled: one NMT start per node, no NMT stop before the
        // enable (a second bring-up would be a gap without SYNC and heartbeat).
        let passed = run_check([0; AXES], true);
        passed.result.expect("passes");
        assert!(
            passed.controlwords.contains(&0x000F),
            "{:x?}",
            passed.controlwords
        );
        let starts = passed.nmt.iter().filter(|&&c| c == 0x01).count();
        assert_eq!(starts, AXES, "one NMT start per node: {:x?}", passed.nmt);
        assert_eq!(
            passed.nmt.iter().filter(|&&c| c == 0x02).count(),
            1,
            "the only NMT stop is the final disable: {:x?}",
            passed.nmt
        );
    }

    /// A master dropped with its drives up stops them (an early return between the check
    /// and the loop must not leave them operational); one already down sends nothing.
    #[test]
    fn a_master_dropped_with_its_drives_up_stops_them() {
        let (_, bus_cfg, q) = shipped_can_setup();
        // An emulator on a fresh in-memory bus, and a master on the other end that
        // records what it sends.
        let start = || {
            let (a, mut b) = MemoryBus::pair();
            let mut emu = Emulator::new(
                EmulatorConfig::from(&bus_cfg),
                Still {
                    q,
                    max_torque: Arc::new(Mutex::new(0.0)),
                },
            );
            let stop = Arc::new(AtomicBool::new(false));
            let stop2 = stop.clone();
            let emu_thread = std::thread::spawn(move || emu.run(&mut b, &stop2).unwrap());
            let sent = Arc::new(Mutex::new(Vec::new()));
            let bus = Recording {
                inner: a,
                sent: sent.clone(),
            };
            let master = CanMaster::new(bus, bus_cfg.clone()).unwrap();
            (master, sent, stop, emu_thread)
        };
        let nmt_stops = |sent: &Arc<Mutex<Vec<CanFrame>>>| {
            sent.lock()
                .unwrap()
                .iter()
                .filter(|f| f.id == 0 && f.data[0] == 0x02)
                .count()
        };
        // Brought up (Ready), then dropped.
        let (mut master, sent, stop, emu_thread) = start();
        master.bring_up().expect("brought up");
        assert_eq!(nmt_stops(&sent), 0);
        drop(master);
        assert_eq!(nmt_stops(&sent), 1, "dropped while up: NMT stop sent");
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        emu_thread.join().unwrap();
        // Brought up, then latched in a fault (the drives went silent): the latch zeroes
        // the torque but sends no NMT stop, so the drop must.
        let (mut master, sent, stop, emu_thread) = start();
        master.bring_up().expect("brought up");
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        emu_thread.join().unwrap();
        let latched = (0..50).any(|_| {
            let _ = master.read();
            let _ = master.write(&[0.0; AXES]);
            matches!(master.status(), DriveStatus::Fault(_))
        });
        assert!(
            latched,
            "silent drives latch a fault: {:?}",
            master.status()
        );
        assert_eq!(nmt_stops(&sent), 0);
        drop(master);
        assert_eq!(
            nmt_stops(&sent),
            1,
            "dropped after a latched fault: NMT stop sent"
        );
        // Never brought up: nothing on the bus.
        let (c, _d) = MemoryBus::pair();
        let quiet = Arc::new(Mutex::new(Vec::new()));
        let down = CanMaster::new(
            Recording {
                inner: c,
                sent: quiet.clone(),
            },
            bus_cfg.clone(),
        )
        .unwrap();
        drop(down);
        assert!(
            quiet.lock().unwrap().is_empty(),
            "a master never brought up sends nothing"
        );
    }

    #[test]
    fn counts_parse() {
        assert_eq!(super::parse_counts("1,-2, 3,4"), Ok([1, -2, 3, 4]));
        assert!(super::parse_counts("1,2,3").is_err());
        assert!(super::parse_counts("1,2,3,x").is_err());
    }
}
