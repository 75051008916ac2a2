//! The service on a drive whose enable and fault reset take periods (as CiA 402 drives
//! over CAN do): `enable` goes through Enabling with torque off to Holding, an enable
//! the drive gives up on is a Fault (and the reply says so), a fault reset keeps the
//! service in Fault until the drive is done and then ends Idle, never enabled; a
//! `recover` waits for both with the torque off before it moves. The loopback plant
//! underneath; the stepping is the wrapper's.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::{Duration, Instant};

use dualv_config::Config;
use dualv_drivers::drive::BringUpStep;
use dualv_drivers::{
    AXES, Drive, DriveError, DriveStatus, JointFeedback, LoopbackDrive, Transition,
};
use dualv_runtime::fsutil::OutputLock;
use dualv_runtime::rt::{self, PeriodicRun, StopRequests, Telemetry};
use dualv_runtime::setup::Scenario;
use dualvd::serve::ServeOptions;
use dualvd::serve::commands::CommandSide;
use dualvd::serve::plan::Mode;
use dualvd::serve::protocol::Request;
use dualvd::serve::recorder::RecorderHandle;
use dualvd::serve::work::ServiceWork;

mod service_harness;
use service_harness::{fresh_dir, options, plant, prepare_service};

/// Periods an enable or a reset takes; `fail_enable`: the drive gives up instead.
#[derive(Debug, Default)]
struct Knobs {
    steps: AtomicU32,
    fail_enable: AtomicBool,
    /// Periods `write` was asked for a non-zero torque while not enabled.
    torque_while_off: AtomicU32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pending {
    None,
    Enable(u32),
    Reset(u32),
}

struct Stepped {
    inner: LoopbackDrive,
    knobs: Arc<Knobs>,
    pending: Pending,
    failed: Option<DriveError>,
}

impl Drive for Stepped {
    fn bring_up(&mut self) -> Result<(), DriveError> {
        self.inner.bring_up()
    }
    fn request_disable(&mut self) -> Result<(), DriveError> {
        self.pending = Pending::None;
        self.inner.request_disable()
    }
    fn read(&mut self) -> Result<JointFeedback, DriveError> {
        if let Some(e) = self.failed {
            return Err(e);
        }
        let fb = self.inner.read()?;
        self.pending = match self.pending {
            Pending::Enable(0) if self.knobs.fail_enable.load(Ordering::Relaxed) => {
                let e = DriveError::BringUp {
                    axis: 2,
                    step: BringUpStep::StateMachine,
                    code: 0x0233,
                };
                self.failed = Some(e);
                return Err(e);
            }
            Pending::Enable(0) => {
                self.inner.request_enable()?;
                Pending::None
            }
            Pending::Reset(0) => {
                self.inner.request_fault_reset()?;
                Pending::None
            }
            Pending::Enable(n) => Pending::Enable(n - 1),
            Pending::Reset(n) => Pending::Reset(n - 1),
            Pending::None => Pending::None,
        };
        Ok(fb)
    }
    fn write(&mut self, torque_nm: &[f64; AXES]) -> Result<(), DriveError> {
        if self.inner.status() != DriveStatus::Enabled && torque_nm.iter().any(|t| *t != 0.0) {
            self.knobs.torque_while_off.fetch_add(1, Ordering::Relaxed);
        }
        if self.failed.is_some() || self.pending != Pending::None {
            // Torque off while stepping, as the CAN master does.
            let _ = self.inner.write(&[0.0; AXES]);
            return Ok(());
        }
        self.inner.write(torque_nm)
    }
    fn status(&self) -> DriveStatus {
        match self.failed {
            Some(e) => DriveStatus::Fault(e),
            None => self.inner.status(),
        }
    }
    fn request_enable(&mut self) -> Result<(), DriveError> {
        self.pending = Pending::Enable(self.knobs.steps.load(Ordering::Relaxed));
        Ok(())
    }
    fn poll_transition(&mut self) -> Result<Transition, DriveError> {
        if let Some(e) = self.failed {
            return Err(e);
        }
        Ok(if self.pending == Pending::None {
            Transition::Done
        } else {
            Transition::Pending
        })
    }
    fn request_fault_reset(&mut self) -> Result<(), DriveError> {
        self.failed = None;
        self.pending = Pending::Reset(self.knobs.steps.load(Ordering::Relaxed));
        Ok(())
    }
    fn steps_simulated_time(&self) -> bool {
        true
    }
}

/// A running service on the stepped drive (0.3 s per enable or reset at the configured
/// rate: long enough to be seen from the test's thread): the drive's knobs, the steps,
/// the recorder, the command side, the stop counter, the loop and the folder's claim.
type Started = (
    Arc<Knobs>,
    u32,
    RecorderHandle,
    Arc<CommandSide>,
    Arc<StopRequests>,
    PeriodicRun<ServiceWork<Stepped>>,
    OutputLock,
);

fn start_service(cfg: &Config, opts: &ServeOptions) -> Started {
    let (plant, truth) = plant(cfg, opts);
    let knobs = Arc::new(Knobs::default());
    let steps = (cfg.control.rate_hz * 0.3) as u32;
    knobs.steps.store(steps, Ordering::Relaxed);
    let drive = Stepped {
        inner: LoopbackDrive::new(plant),
        knobs: Arc::clone(&knobs),
        pending: Pending::None,
        failed: None,
    };
    let prepared = prepare_service(
        cfg,
        opts,
        drive,
        "nominal",
        "simulated (stepped loopback drive)",
        truth,
    );
    let stop = StopRequests::new();
    let run = rt::start_periodic(&prepared.rt, prepared.work, Telemetry::none(), stop.clone())
        .expect("loop");
    (
        knobs,
        steps,
        prepared.recorder,
        prepared.side,
        stop,
        run,
        prepared.lock,
    )
}

#[test]
fn enable_and_fault_reset_that_take_periods_go_through_enabling_and_fault_never_to_motion() {
    let cfg = Config::embedded_default();
    let dir = fresh_dir("stepped", "enable");
    let opts = options(
        &dir,
        Scenario::Nominal,
        dualv_controller::Pose::new(0.005, -0.01, 0.05),
    );
    let (knobs, steps, recorder, side, stop, run, _lock) = start_service(&cfg, &opts);
    let wait = |mode: Mode| {
        let t0 = Instant::now();
        while side.snapshot().mode != mode {
            assert!(t0.elapsed() < Duration::from_secs(60), "never {mode:?}");
            std::thread::sleep(Duration::from_millis(2));
        }
    };
    wait(Mode::Idle);

    // enable: the reply waits for the drive and answers Holding; Enabling was torque off.
    let watcher = {
        let side = Arc::clone(&side);
        std::thread::spawn(move || {
            let t0 = Instant::now();
            let mut seen = None;
            while t0.elapsed() < Duration::from_secs(30) {
                let s = side.snapshot();
                if s.mode == Mode::Enabling {
                    seen = Some(s.tau_nm);
                    break;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
            seen
        })
    };
    let reply = side.handle(&Request::Enable).expect("enable");
    assert_eq!(reply["state"], "holding", "{reply}");
    let torque_enabling = watcher.join().expect("watcher").expect("Enabling was seen");
    assert_eq!(torque_enabling, [0.0; AXES], "torque off while enabling");
    let s = side.snapshot();
    assert_eq!(s.mode, Mode::Holding);
    assert!(
        s.enable_periods > steps,
        "Holding only once the drive is enabled: {} periods for {steps} steps",
        s.enable_periods
    );
    // Refusals while holding still work; a move while enabling was never possible.
    side.handle(&Request::Disable).expect("disable");
    wait(Mode::Idle);

    // An enable the drive gives up on: Fault, the reply refuses with the reason.
    knobs.fail_enable.store(true, Ordering::Relaxed);
    let refused = side.handle(&Request::Enable).expect_err("the drive failed");
    assert!(
        refused.1.contains("Fault") && refused.1.contains("axis 3"),
        "{refused:?}"
    );
    assert_eq!(side.snapshot().mode, Mode::Fault);
    let moved = side.handle(&Request::MoveTo {
        x_m: 0.0,
        y_m: 0.0,
        theta_deg: 0.0,
        duration_s: Some(0.3),
    });
    assert!(moved.is_err(), "no move in Fault");

    // fault-reset: Fault until the drive is done, then Idle (never Holding).
    knobs.fail_enable.store(false, Ordering::Relaxed);
    let reply = side.handle(&Request::FaultReset).expect("fault-reset");
    assert_eq!(reply["state"], "idle", "{reply}");
    let s = side.snapshot();
    assert_eq!(s.mode, Mode::Idle);
    assert!(s.fault.is_none() && !s.resetting);
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(
        side.snapshot().mode,
        Mode::Idle,
        "stays Idle: never to motion"
    );
    // And it enables again.
    let reply = side
        .handle(&Request::Enable)
        .expect("enable after the reset");
    assert_eq!(reply["state"], "holding");

    stop.request();
    let output = run.wait().expect("loop ends");
    let _ = recorder.stop();
    let work = output.work.expect("no panic");
    assert_eq!(work.mode(), Mode::Idle, "a controlled stop to Idle");
    assert_eq!(
        knobs.torque_while_off.load(Ordering::Relaxed),
        0,
        "the service never asked for torque from a drive that was not enabled"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn recover_waits_for_a_reset_and_an_enable_that_take_periods_with_the_torque_off() {
    let cfg = Config::embedded_default();
    let dir = fresh_dir("stepped", "recover");
    // 0.5 mm below the face near the base: Fault from the first period.
    let start = dualv_controller::Pose::new(0.0, -0.0805, 0.0);
    let opts = options(&dir, Scenario::Nominal, start);
    let (knobs, _, recorder, side, stop, run, _lock) = start_service(&cfg, &opts);
    let t0 = Instant::now();
    while side.snapshot().mode != Mode::Fault {
        assert!(t0.elapsed() < Duration::from_secs(60), "never Fault");
        std::thread::sleep(Duration::from_millis(2));
    }
    // Everything the control thread goes through while the drives step, seen from here.
    let watcher = {
        let side = Arc::clone(&side);
        std::thread::spawn(move || {
            let (mut resetting, mut enabling, mut torque_off) = (false, false, true);
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(30) {
                let s = side.snapshot();
                if s.recovering && s.mode == Mode::Fault && s.resetting {
                    resetting = true;
                }
                if s.recovering && s.mode == Mode::Enabling {
                    enabling = true;
                    torque_off &= s.tau_nm == [0.0; AXES];
                }
                if s.mode == Mode::Moving {
                    break;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
            (resetting, enabling, torque_off)
        })
    };
    let reply = side
        .handle(&Request::Recover { confirm: true })
        .unwrap_or_else(|e| panic!("recover refused: {e:?}"));
    assert_eq!(
        reply["state"], "moving",
        "the reply waits for the move: {reply}"
    );
    let (resetting, enabling, torque_off) = watcher.join().expect("watcher");
    assert!(resetting, "Fault, resetting, with the corridor accepted");
    assert!(enabling && torque_off, "Enabling with the torque off");
    let t0 = Instant::now();
    loop {
        let s = side.snapshot();
        if s.mode == Mode::Holding && !s.recovering {
            assert!(s.fault.is_none());
            assert!(s.pose[1] >= -0.08, "back inside the box: {:?}", s.pose);
            break;
        }
        assert!(s.mode != Mode::Fault, "faulted: {:?}", s.fault);
        assert!(t0.elapsed() < Duration::from_secs(60), "never Holding");
        std::thread::sleep(Duration::from_millis(2));
    }
    stop.request();
    let _ = run.wait().expect("loop ends");
    let _ = recorder.stop();
    assert_eq!(
        knobs.torque_while_off.load(Ordering::Relaxed),
        0,
        "no torque asked of a drive that was not enabled"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
