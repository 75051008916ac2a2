//! The harness of the in-process `serve` tests: the service `prepare`d on the embedded
//! configuration and a loopback plant (or a drive wrapped around one), best effort, with
//! its recorder on a fresh state folder. (`serve_harness` runs the binary instead.)
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use dualv_config::Config;
use dualv_controller::Pose;
use dualv_drivers::{Drive, Plant};
use dualv_runtime::fsutil::OutputLock;
use dualv_runtime::rt::{RtConfig, RtMode};
use dualv_runtime::setup::{self, Scenario};
use dualvd::serve::commands::CommandSide;
use dualvd::serve::recorder::{RecorderHandle, spawn_recorder};
use dualvd::serve::rolling::RollingLimits;
use dualvd::serve::work::ServiceWork;
use dualvd::serve::{ServeOptions, prepare};

/// A fresh `<tmp>/dualv-<suite>-<case>-<pid>` with the state folder in it.
pub fn fresh_dir(suite: &str, case: &str) -> PathBuf {
    dualv_testkit::fs::fresh_dir(suite, case)
}

/// `serve --no-rt` options on `dir` (state in `dir/state`, an unused socket path), the
/// plate starting at `start`.
pub fn options(dir: &Path, scenario: Scenario, start: Pose) -> ServeOptions {
    ServeOptions {
        law: None,
        gains: None,
        scenario,
        socket: dir.join("unused.sock"),
        state_dir: dir.join("state"),
        no_rt: true,
        mock_start_pose: start,
        rolling: RollingLimits::default(),
        cycle_time: false,
    }
}

/// The loopback plant of `opts` (its scenario and start pose) and its lumped plate (the
/// truth the service reports).
pub fn plant(cfg: &Config, opts: &ServeOptions) -> (Plant, (f64, f64)) {
    let kin = setup::kinematics(cfg).expect("kinematics");
    let params = setup::plant_params(cfg, opts.scenario);
    let truth = params.lumped_plate(cfg.geometry.plate_joint_spacing_m);
    let plant = Plant::new(kin, params, cfg.control.rate_hz, opts.mock_start_pose).expect("plant");
    (plant, truth)
}

/// The prepared service, its recorder already running; the loop is not started.
pub struct Service<D: Drive> {
    pub work: ServiceWork<D>,
    pub rt: RtConfig,
    pub side: Arc<CommandSide>,
    pub recorder: RecorderHandle,
    /// The state folder's claim, held as long as the test keeps it.
    pub lock: OutputLock,
}

/// `prepare` on the embedded configuration and `drive` (`scenario` and `plant` as the
/// status names them), best effort, and the recorder spawned on the state folder.
pub fn prepare_service<D: Drive + 'static>(
    cfg: &Config,
    opts: &ServeOptions,
    drive: D,
    scenario: &str,
    plant: &'static str,
    truth: (f64, f64),
) -> Service<D> {
    let mut prepared = prepare(
        cfg,
        dualv_config::EMBEDDED_TOML,
        opts,
        drive,
        scenario,
        plant,
        truth,
    )
    .expect("prepared");
    prepared.rt.thread.mode = RtMode::BestEffort;
    let recorder = spawn_recorder(
        &opts.state_dir,
        prepared.registry,
        prepared.recorder_rx,
        opts.rolling,
    )
    .expect("recorder");
    Service {
        work: prepared.work,
        rt: prepared.rt,
        side: prepared.side,
        recorder,
        lock: prepared.lock,
    }
}
