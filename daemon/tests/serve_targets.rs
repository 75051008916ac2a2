//! Where the service lets the plate go (docs/service.md, "Targets"), on the loopback
//! plant under the real periodic loop, through the command side:
//! - a target on a face of the workspace box is refused, naming the margin and the keys,
//!   and targets just inside the shrunk box are reached and held without a fault;
//! - a plate outside the box: `fault-reset` says so (not "the drives did not get there"),
//!   `recover` without `--confirm` is refused with what it would do and changes nothing,
//!   with it the plate is brought back and held inside with the normal limits; beyond
//!   the bounded excursion `recover` is refused;
//! - a pose of the published stable region is accepted, one outside is refused with the
//!   region's wording, and the published region agrees with the per-pose check.

use std::sync::Arc;
use std::time::{Duration, Instant};

use dualv_config::Config;
use dualv_controller::Pose;
use dualv_drivers::LoopbackDrive;
use dualv_runtime::rt::{self, StopRequests, Telemetry};
use dualv_runtime::setup::Scenario;
use dualvd::serve::commands::CommandSide;
use dualvd::serve::plan::Mode;
use dualvd::serve::protocol::Request;
use dualvd::serve::recorder::RecorderHandle;
use serde_json::Value;

mod service_harness;
use service_harness::{fresh_dir, options, plant, prepare_service};

struct Service {
    side: Arc<CommandSide>,
    stop: Arc<StopRequests>,
    run: Option<rt::PeriodicRun<dualvd::serve::work::ServiceWork<LoopbackDrive>>>,
    recorder: Option<RecorderHandle>,
    dir: std::path::PathBuf,
}

impl Service {
    /// The service on the default configuration, the plate starting at `start`.
    fn start(name: &str, start: Pose) -> Self {
        let cfg = Config::embedded_default();
        let dir = fresh_dir("targets", name);
        let opts = options(&dir, Scenario::Nominal, start);
        let (plant, truth) = plant(&cfg, &opts);
        let prepared = prepare_service(
            &cfg,
            &opts,
            LoopbackDrive::new(plant),
            "nominal",
            "simulated (loopback drive)",
            truth,
        );
        let recorder = prepared.recorder;
        let stop = StopRequests::new();
        let run = rt::start_periodic(&prepared.rt, prepared.work, Telemetry::none(), stop.clone())
            .expect("loop");
        let s = Self {
            side: prepared.side,
            stop,
            run: Some(run),
            recorder: Some(recorder),
            dir,
        };
        let t0 = Instant::now();
        while s.side.snapshot().cycle < 10 {
            assert!(t0.elapsed() < Duration::from_secs(60), "the loop never ran");
            std::thread::sleep(Duration::from_millis(2));
        }
        s
    }

    fn status(&self) -> Value {
        let reply = self.side.handle(&Request::Status).expect("status");
        reply["status"].clone()
    }

    /// Waits until the state is `mode` and no command is in flight; panics on a Fault
    /// unless `mode` is Fault.
    fn wait(&self, mode: Mode, timeout_s: u64) -> Value {
        let t0 = Instant::now();
        loop {
            let s = self.side.snapshot();
            if s.mode == mode && !s.recovering {
                return self.status();
            }
            assert!(
                mode == Mode::Fault || s.mode != Mode::Fault,
                "faulted waiting for {mode:?}: {}",
                self.status()
            );
            assert!(
                t0.elapsed() < Duration::from_secs(timeout_s),
                "never {mode:?}: {}",
                self.status()
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn move_to(&self, p: &Pose, duration_s: f64) -> Result<Value, (String, String)> {
        self.side
            .handle(&Request::MoveTo {
                x_m: p.x,
                y_m: p.y,
                theta_deg: p.z.to_degrees(),
                duration_s: Some(duration_s),
            })
            .map_err(|(k, m)| (k.as_str().to_owned(), m))
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        self.stop.request();
        if let Some(run) = self.run.take() {
            let _ = run.wait();
        }
        if let Some(r) = self.recorder.take() {
            let _ = r.stop();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn pose_of(v: &Value) -> Pose {
    Pose::new(
        v["x_m"].as_f64().expect("x"),
        v["y_m"].as_f64().expect("y"),
        v["theta_deg"].as_f64().expect("θ").to_radians(),
    )
}

fn torque_is_zero(s: &Value) -> bool {
    s["torque_nm"]
        .as_array()
        .expect("torque")
        .iter()
        .all(|t| t.as_f64() == Some(0.0))
}

#[test]
fn face_targets_are_refused_naming_the_margin_and_targets_just_inside_are_reached() {
    let svc = Service::start("faces", Pose::new(0.01, -0.02, 5f64.to_radians()));
    svc.side.handle(&Request::Enable).expect("enable");
    svc.wait(Mode::Holding, 60);
    let m = svc.side.validator.targets.margin;
    let deg = f64::to_radians;
    // The faces of the issue (the y face near the base, the x faces, the θ faces).
    let faces = [
        (Pose::new(0.0, -0.08, 0.0), "limits.workspace_y_m[0]"),
        (Pose::new(0.06, 0.0, 0.0), "limits.workspace_x_m[1]"),
        (Pose::new(-0.06, 0.0, 0.0), "limits.workspace_x_m[0]"),
        (
            Pose::new(0.0, 0.0, deg(30.0)),
            "limits.workspace_theta_deg[1]",
        ),
        (
            Pose::new(0.0, 0.0, deg(-30.0)),
            "limits.workspace_theta_deg[0]",
        ),
    ];
    let seq = svc.side.snapshot().last_seq;
    for (face, key) in faces {
        let (kind, message) = svc.move_to(&face, 1.0).expect_err("a face target");
        assert_eq!(kind, "refused");
        for needle in [
            "outside the box targets must lie in",
            "limits.following_error_deg = 2°",
            key,
            "the margin is",
        ] {
            assert!(message.contains(needle), "{needle:?} in {message}");
        }
    }
    let s = svc.status();
    assert_eq!(s["state"], "holding", "{s}");
    assert_eq!(svc.side.snapshot().last_seq, seq, "nothing was queued");

    // Just inside the shrunk box: reached, held, no fault (0.1 mm / 0.01° inside).
    let (e, r) = (1e-4, deg(0.01));
    let inside = [
        Pose::new(0.0, m.min[1] + e, 0.0),
        Pose::new(m.max[0] - e, 0.0, 0.0),
        Pose::new(m.min[0] + e, 0.0, 0.0),
        Pose::new(0.0, 0.0, m.max[2] - r),
        Pose::new(0.0, 0.0, m.min[2] + r),
        Pose::new(m.max[0] - e, m.min[1] + e, m.max[2] - r),
    ];
    for target in inside {
        svc.move_to(&target, 1.0)
            .unwrap_or_else(|e| panic!("{target:?} refused: {e:?}"));
        let s = svc.wait(Mode::Holding, 120);
        let p = pose_of(&s["pose"]);
        assert!(
            (p.x - target.x).abs() < 5e-4
                && (p.y - target.y).abs() < 5e-4
                && (p.z - target.z).abs() < deg(0.05),
            "arrived at {p:?} for {target:?}"
        );
        assert!(s["fault"].is_null(), "{s}");
    }
    // Held there: still no fault a while later.
    let c0 = svc.side.snapshot().cycle;
    while svc.side.snapshot().cycle < c0 + 3000 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let s = svc.status();
    assert_eq!(s["state"], "holding", "{s}");
}

#[test]
fn a_plate_outside_the_box_fault_reset_says_so_and_recover_brings_it_back() {
    // 0.5 mm below the face near the base: Fault from the first period, torque off.
    let svc = Service::start("recover", Pose::new(0.0, -0.0805, 0.0));
    let s = svc.wait(Mode::Fault, 60);
    assert_eq!(s["fault"]["code"], 3, "a workspace fault: {s}");
    assert!(
        s["fault"]["detail"]
            .as_str()
            .is_some_and(|d| d.contains("below limits.workspace_y_m[0] = -80.00 mm")),
        "{s}"
    );

    // fault-reset: the drives reset, the check faults again at once; the refusal says why.
    let (_, message) = svc
        .side
        .handle(&Request::FaultReset)
        .expect_err("outside the box");
    assert!(!message.contains("did not get there"), "{message}");
    for needle in [
        "a check faulted again at once",
        "plate outside the workspace box at",
        "y ",
        "below limits.workspace_y_m[0] = -80.00 mm",
        "`dualvd ctl recover`",
    ] {
        assert!(message.contains(needle), "{needle:?} in {message}");
    }
    let outside_mm = -80.0 - svc.status()["pose"]["y_m"].as_f64().expect("y") * 1e3;
    eprintln!("the torque-off plate sits {outside_mm:.3} mm outside the box");

    // Without --confirm: refused with what it would do; nothing reaches the loop.
    let before = svc.side.snapshot();
    let (_, message) = svc
        .side
        .handle(&Request::Recover { confirm: false })
        .expect_err("not confirmed");
    for needle in [
        "was not confirmed and did nothing",
        "reset the fault",
        "enable the drives",
        "5 mm/s",
        "corridor",
        "--confirm",
    ] {
        assert!(message.contains(needle), "{needle:?} in {message}");
    }
    let after = svc.side.snapshot();
    assert_eq!(after.last_seq, before.last_seq, "nothing was queued");
    assert_eq!(after.mode, Mode::Fault);
    assert!(torque_is_zero(&svc.status()));

    // Confirmed: reset, enable, hold, a slow move into the box, Holding there.
    let reply = svc
        .side
        .handle(&Request::Recover { confirm: true })
        .unwrap_or_else(|e| panic!("recover refused: {e:?}"));
    assert_eq!(reply["state"], "moving", "{reply}");
    let taken = reply["taken_at_cycle"].as_u64().expect("taken");
    let target = pose_of(&reply["target"]);
    let m = svc.side.validator.targets.margin;
    assert!(m.contains(&target), "{target:?}");
    assert!(
        (target.y - m.min[1]).abs() < 1e-12,
        "the nearest pose inside: {target:?}"
    );
    let s = svc.wait(Mode::Holding, 120);
    let held = svc.side.snapshot();
    eprintln!(
        "recovered in {} periods ({:.2} s at {} Hz) from {outside_mm:.3} mm outside",
        held.cycle - taken,
        (held.cycle - taken) as f64 / 10_000.0,
        10_000
    );
    assert!(s["fault"].is_null() && s["recovering"] == false, "{s}");
    let p = pose_of(&s["pose"]);
    assert!((p.y - target.y).abs() < 5e-4, "{p:?} vs {target:?}");
    assert!(m.in_box(&p));
    // Held with the normal limits a while later.
    let c0 = held.cycle;
    while svc.side.snapshot().cycle < c0 + 3000 {
        std::thread::sleep(Duration::from_millis(5));
    }
    let s = svc.status();
    assert_eq!(s["state"], "holding", "{s}");
    assert_eq!(s["recovering"], false);
    // Nothing to recover now.
    let (_, message) = svc
        .side
        .handle(&Request::Recover { confirm: true })
        .expect_err("held inside");
    assert!(message.contains("holding"), "{message}");
}

#[test]
fn recover_refuses_a_plate_beyond_its_bounded_excursion() {
    // 6 mm below the face: further out than recover's 5 mm.
    let svc = Service::start("far", Pose::new(0.0, -0.086, 0.0));
    svc.wait(Mode::Fault, 60);
    let before = svc.side.snapshot();
    let (_, message) = svc
        .side
        .handle(&Request::Recover { confirm: true })
        .expect_err("too far out");
    for needle in [
        "plate outside the workspace box at",
        "below limits.workspace_y_m[0]",
        "further out than `recover` moves it from (5 mm",
    ] {
        assert!(message.contains(needle), "{needle:?} in {message}");
    }
    let after = svc.side.snapshot();
    assert_eq!(after.last_seq, before.last_seq, "nothing was queued");
    assert_eq!(after.mode, Mode::Fault);
    assert!(torque_is_zero(&svc.status()));
    // fault-reset says the same about the way back.
    let (_, message) = svc
        .side
        .handle(&Request::FaultReset)
        .expect_err("still outside");
    assert!(message.contains("further out than `recover`"), "{message}");
}

#[test]
fn the_published_stable_region_is_what_the_targets_are_checked_against() {
    let svc = Service::start("region", Pose::new(0.0, 0.0, 0.0));
    let status = svc.status();
    let region = &status["targets"]["stable_region"];
    assert_eq!(region["gains"], "soft", "{region}");
    assert_eq!(region["loop"], "rise");
    assert_eq!(region["rate_hz"], 10_000.0);
    let v = &svc.side.validator;
    let t = &v.targets;
    let cfg = &v.cfg;
    let law = dualv_controller::LawKind::RiseAdaptiveTorque;
    let grid = t.region("soft", law).expect("region");
    // Every published row agrees with the per-pose check: every x of the grid stable
    // inside the band, some x unstable just beyond it.
    let rows = region["rows"].as_array().expect("rows");
    assert_eq!(rows.len(), grid.theta_rad.len());
    let mut edges = 0;
    for (it, row) in rows.iter().enumerate() {
        let theta = grid.theta_rad[it];
        assert!((row["theta_deg"].as_f64().expect("θ") - theta.to_degrees()).abs() < 1e-9);
        let band = row["y_mm"].as_array().expect("a band at every θ for soft");
        let (y0, y1) = (
            band[0].as_f64().expect("y0") * 1e-3,
            band[1].as_f64().expect("y1") * 1e-3,
        );
        for (iy, &y) in grid.y_m.iter().enumerate() {
            let all_stable = grid.x_m.iter().all(|&x| {
                t.region_problem(cfg, &Pose::new(x, y, theta), "soft", law)
                    .is_none()
            });
            let in_band = y >= y0 - 1e-12 && y <= y1 + 1e-12;
            if in_band {
                assert!(all_stable, "θ {theta} y {y}: published stable, checked not");
            } else if iy > 0 && (grid.y_m[iy - 1] - y1).abs() < 1e-12 {
                assert!(!all_stable, "θ {theta} y {y}: beyond the band but stable");
                edges += 1;
            }
        }
    }
    assert!(edges > 0, "soft has an edge inside the box");

    // Through move-to: a pose of the region is accepted; one outside it, inside the box
    // targets must lie in, is refused with the region's words and numbers.
    let m = t.margin;
    let inside = Pose::new(0.0, 0.060, 0.0);
    let outside = grid
        .theta_rad
        .iter()
        .flat_map(|&th| {
            grid.y_m
                .iter()
                .flat_map(move |&y| grid.x_m.iter().map(move |&x| Pose::new(x, y, th)))
        })
        .find(|p| m.contains(p) && t.region_problem(cfg, p, "soft", law).is_some())
        .expect("an unstable pose inside the shrunk box");
    eprintln!("outside the region: {outside:?}");
    let from = Pose::zeros();
    v.plan_move(from, inside, Some(2.0))
        .unwrap_or_else(|e| panic!("{inside:?}: {e}"));
    let e = v
        .plan_move(from, outside, Some(2.0))
        .expect_err("outside the region");
    for needle in [
        "move-to: the target",
        "lies outside the region where gain set `soft` is stable under law rise-adaptive-torque at control.rate_hz = 10000 Hz",
        "spectral radius",
        "J = ",
        "the set is stable for J ≤",
    ] {
        assert!(e.contains(needle), "{needle:?} in {e}");
    }
    assert!(!e.contains("retune the gains"), "{e}");
    // The running controller's region: another gain set stable there accepts it.
    v.for_controller(law, "tuned")
        .expect("tuned")
        .plan_move(from, outside, Some(2.0))
        .unwrap_or_else(|e| panic!("tuned is stable over the whole box: {e}"));
}
