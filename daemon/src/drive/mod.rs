//! Opening the drive `run` and `serve` control: the mock (the loopback drive on the
//! simulated plant) or the CiA 402 drives over SocketCAN, claimed, logged and checked
//! the same way whichever command asks. The commands then see one type, [`AnyDrive`],
//! and a [`Session`] that holds what the drive's kind keeps for the end of the command
//! (the bus claim, the bring-up log, the counters, the mock's fault injector).
//!
//! The bring-up of the CAN drives (SDO configuration, identities, the redundant-encoder
//! check) happens at a different point for each command, as it always has: `run` brings
//! them up while opening, before its output folder is claimed; `serve` claims its state
//! folder and builds its rings first and brings them up after ([`serve_bring_up`]), so
//! a service that cannot start sends no frame beyond the claim. [`Command`] chooses.

use std::path::Path;
#[cfg(feature = "fault-injection")]
use std::sync::Arc;

#[cfg(feature = "fault-injection")]
use dualv_drivers::FaultInjector;

use dualv_config::Config;
use dualv_controller::Pose;
#[cfg(target_os = "linux")]
use dualv_drivers::can::{CanMaster, SocketCanBus};
use dualv_drivers::drive::BlockingSequences;
use dualv_drivers::{
    AXES, Drive, DriveError, DriveStatus, JointFeedback, LoopbackDrive, Transition,
};
use dualv_runtime::setup::Scenario;

#[cfg(target_os = "linux")]
pub mod can;
pub mod mock;

/// Which drive to open.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind<'a> {
    /// The loopback drive on the simulated plant.
    Mock,
    /// CiA 402 drives over SocketCAN on `interface` (default: `can.interface`).
    Can { interface: Option<&'a str> },
}

/// The command the drive is opened for: it fixes when the CAN drives are brought up
/// (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// `dualvd run`: brought up, identities logged and the encoders checked while
    /// opening; the loop's `enable` then only steps them to operation enabled.
    Run,
    /// `dualvd serve`: opened and claimed only; [`serve_bring_up`] brings them up once
    /// the service is prepared, and the in-loop sequences are bounded in periods.
    Serve,
}

/// What [`open`] is asked.
#[derive(Clone, Copy)]
pub struct DriveOptions<'a> {
    pub kind: Kind<'a>,
    pub command: Command,
    /// The mock's plant scenario (the CAN drives are what they are).
    pub scenario: Scenario,
    /// The mock's start pose.
    pub mock_start_pose: Pose,
    /// A refusal the command makes once the mock's plant is known to be reachable and
    /// before the mock is announced (`run`: a fault injection the run would never reach).
    pub mock_precheck: Option<&'a dyn Fn() -> Result<(), String>>,
}

impl std::fmt::Debug for DriveOptions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DriveOptions")
            .field("kind", &self.kind)
            .field("command", &self.command)
            .field("scenario", &self.scenario)
            .field("mock_start_pose", &self.mock_start_pose)
            .field("mock_precheck", &self.mock_precheck.is_some())
            .finish()
    }
}

/// The opened drive, as the generic loops take it.
#[derive(Debug)]
pub enum AnyDrive {
    Mock(LoopbackDrive),
    #[cfg(target_os = "linux")]
    Can(CanMaster<SocketCanBus>),
}

/// How the service describes the plant behind the drive (`status`, `metrics.json`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantLabel {
    /// The scenario name the experiments record (`"can"` on CAN drives).
    pub scenario: &'static str,
    pub plant: &'static str,
    /// The lumped plate (mass, inertia) a simulation would take: the Θ̂ columns'
    /// reference in `metrics.json`.
    pub truth: (f64, f64),
}

/// What the drive's kind keeps until the command ends.
#[derive(Debug)]
pub enum Session {
    Mock(mock::Session),
    #[cfg(target_os = "linux")]
    Can(can::Session),
}

/// An opened drive and its session.
#[derive(Debug)]
pub struct Opened {
    pub drive: AnyDrive,
    pub session: Session,
}

/// Open the drive `opts` names for `opts.command`. `Err` (exit 2) says why; nothing
/// was enabled.
pub fn open(cfg: &Config, opts: &DriveOptions<'_>) -> Result<Opened, String> {
    match opts.kind {
        Kind::Mock => mock::open(cfg, opts),
        #[cfg(target_os = "linux")]
        Kind::Can { interface } => can::open(cfg, interface, opts.command),
        #[cfg(not(target_os = "linux"))]
        Kind::Can { .. } => Err("the CAN backend needs Linux (SocketCAN)".into()),
    }
}

/// `serve`, once prepared: bring the CAN drives up (torque off, ready to switch on), log
/// their identities and check the redundant encoders; the identities as JSON for the
/// service's `status`. Nothing to do on the mock (`Ok(None)`). `Err` (exit 2): the
/// drives are stopped and the service does not start.
pub fn serve_bring_up(
    drive: &mut AnyDrive,
    cfg: &Config,
) -> Result<Option<serde_json::Value>, String> {
    match drive {
        AnyDrive::Mock(_) => Ok(None),
        #[cfg(target_os = "linux")]
        AnyDrive::Can(master) => can::serve_bring_up(master, cfg),
    }
}

/// The mock drive's fault injector, for `--inject-fault` (cargo feature `fault-injection`;
/// a build without it has none).
#[cfg(feature = "fault-injection")]
pub type Injector = Option<Arc<FaultInjector>>;
/// The mock drive's fault injector: none in a build without `fault-injection`.
#[cfg(not(feature = "fault-injection"))]
pub type Injector = Option<()>;

impl Session {
    /// The mock's fault injector (`run --inject-fault`); `None` on CAN drives and in a
    /// build without the cargo feature `fault-injection`.
    pub fn injector(&self) -> Injector {
        match self {
            #[cfg(feature = "fault-injection")]
            Session::Mock(m) => Some(Arc::clone(&m.injector)),
            #[allow(unreachable_patterns)]
            _ => None,
        }
    }

    /// How the service describes the plant.
    pub fn plant_label(&self) -> PlantLabel {
        match self {
            Session::Mock(m) => m.label,
            #[cfg(target_os = "linux")]
            Session::Can(c) => c.label,
        }
    }

    /// After the loop: the CAN counters on stdout and, for `run` (`rt_stats_dir`), the
    /// drives' identities added to `rt-stats.json`; the bus claim is released.
    pub fn finish(self, rt_stats_dir: Option<&Path>) {
        match self {
            Session::Mock(_) => {}
            #[cfg(target_os = "linux")]
            Session::Can(c) => c.finish(rt_stats_dir),
        }
        #[cfg(not(target_os = "linux"))]
        let _ = rt_stats_dir;
    }
}

/// Delegation, one arm per kind: the loops stay generic over `D: Drive` and the cycle
/// allocates nothing more than the drive itself does.
macro_rules! delegate {
    ($self:ident, $d:ident => $call:expr) => {
        match $self {
            AnyDrive::Mock($d) => $call,
            #[cfg(target_os = "linux")]
            AnyDrive::Can($d) => $call,
        }
    };
}

impl Drive for AnyDrive {
    fn bring_up(&mut self) -> Result<(), DriveError> {
        delegate!(self, d => d.bring_up())
    }
    fn request_enable(&mut self) -> Result<(), DriveError> {
        delegate!(self, d => d.request_enable())
    }
    fn poll_transition(&mut self) -> Result<Transition, DriveError> {
        delegate!(self, d => d.poll_transition())
    }
    fn request_disable(&mut self) -> Result<(), DriveError> {
        delegate!(self, d => d.request_disable())
    }
    fn request_fault_reset(&mut self) -> Result<(), DriveError> {
        delegate!(self, d => d.request_fault_reset())
    }
    fn read(&mut self) -> Result<JointFeedback, DriveError> {
        delegate!(self, d => d.read())
    }
    fn write(&mut self, torque_nm: &[f64; AXES]) -> Result<(), DriveError> {
        delegate!(self, d => d.write(torque_nm))
    }
    fn status(&self) -> DriveStatus {
        delegate!(self, d => d.status())
    }
    fn steps_simulated_time(&self) -> bool {
        delegate!(self, d => d.steps_simulated_time())
    }
    // The CAN master's own blocking sequences (NMT stop last, the SDO fault reset) must
    // reach the blocking helpers through the enum too.
    fn blocking_sequences(&mut self) -> Option<&mut dyn BlockingSequences> {
        delegate!(self, d => d.blocking_sequences())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mock_options<'a>(
        pose: Pose,
        precheck: Option<&'a dyn Fn() -> Result<(), String>>,
    ) -> DriveOptions<'a> {
        DriveOptions {
            kind: Kind::Mock,
            command: Command::Run,
            scenario: Scenario::Payload,
            mock_start_pose: pose,
            mock_precheck: precheck,
        }
    }

    /// The enum must pass on what the loopback drive overrides: were `steps_simulated_time`
    /// left to the trait's default, the mock would run on the wall clock.
    #[test]
    fn the_mock_opens_as_a_simulated_drive_with_its_injector_and_label() {
        let cfg = Config::embedded_default();
        let opened = open(&cfg, &mock_options(Pose::new(0.0, 0.0, 0.0), None)).expect("open");
        assert!(opened.drive.steps_simulated_time());
        assert_eq!(opened.drive.status(), DriveStatus::Disabled);
        #[cfg(feature = "fault-injection")]
        assert!(opened.session.injector().is_some());
        let label = opened.session.plant_label();
        assert_eq!(label.scenario, "payload");
        assert_eq!(label.plant, "simulated (loopback drive)");
    }

    /// The plant is checked first, then the command's refusal (as `run` always did).
    #[test]
    fn an_unreachable_pose_is_refused_before_the_precheck_runs() {
        let cfg = Config::embedded_default();
        let refuse = || Err("precheck refused".to_owned());
        let far = Pose::new(5.0, 5.0, 0.0);
        let e = open(&cfg, &mock_options(far, Some(&refuse))).expect_err("unreachable");
        assert!(
            e.contains("mock start pose") && e.contains("not reachable"),
            "{e}"
        );
        let e = open(&cfg, &mock_options(Pose::new(0.0, 0.0, 0.0), Some(&refuse)))
            .expect_err("refused");
        assert_eq!(e, "precheck refused");
    }
}
