//! The command side: what a request is checked, planned and answered with, before and
//! after the control thread takes it. `status` reads the snapshot; `estop` and `stop` go
//! through the stop line ([`StopLine`], atomics only, never the queue or its lock);
//! every other command is validated, then queued for the control thread under the queue
//! lock, and its reply says what the control thread did with it.
//!
//! The socket thread ([`super::socket`]) answers `status`, `estop` and `stop` itself and
//! hands every other request to one worker thread ([`super::worker`]) that calls
//! [`CommandSide::handle_job`]. [`CommandSide::handle`] does either, blocking, for
//! callers without a socket (tests, benchmarks).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use dualv_controller::{LawKind, Pose};
use serde_json::{Value, json};

use super::experiments::{self, ExperimentInfo, Registry};
use super::plan::{
    Ack, Command, CommandKind, Effect, Envelope, FixedTrajectory, Mode, RunPlan, allowed,
    fixed_trajectory,
};
use super::protocol::{ErrorKind, MAX_TRAJECTORY_BYTES, Request};
use super::status::Snapshot;
use super::stopline::{StopKind, StopLine, StopStamp};
use super::validate::Validator;
use dualv_runtime::fsutil::write_atomic;
use dualv_runtime::rt::triple::Reader;
use dualv_runtime::setup;

/// How long a reply waits for the control thread to take a command or a stop.
pub const ACK_TIMEOUT: Duration = Duration::from_secs(5);

/// A reply's fields, or its error.
pub type Reply = Result<Value, (ErrorKind, String)>;

/// What a job knows about its request: the stop requests made before it arrived, and
/// whether its client has gone.
#[derive(Debug, Clone, Copy)]
pub struct JobCtx<'a> {
    pub stamp: StopStamp,
    /// Set by the socket thread when the client hangs up; checked after validation.
    pub cancelled: Option<&'a AtomicBool>,
}

impl JobCtx<'_> {
    /// The message of a command dropped because its client disconnected.
    pub const DROPPED: &'static str =
        "dropped: the client disconnected before the command was queued";

    fn check(&self) -> Result<(), (ErrorKind, String)> {
        match self.cancelled {
            Some(c) if c.load(Ordering::Acquire) => {
                Err((ErrorKind::Unavailable, Self::DROPPED.to_owned()))
            }
            _ => Ok(()),
        }
    }
}

/// What a command is checked and planned with.
#[derive(Debug)]
pub struct CommandSide {
    pub validator: Validator,
    pub config_text: String,
    pub state_dir: PathBuf,
    /// Mock scenario name, or `robot`.
    pub scenario: String,
    pub plant: &'static str,
    pub plant_truth: (f64, f64),
    /// What the drives said they are (CAN: the identities read at bring-up), put in
    /// every experiment's `command.json` as `drives`; `None`: nothing known.
    pub drives: Mutex<Option<Value>>,
    pub registry: Registry,
    pub status: Mutex<Reader<Snapshot>>,
    pub queue: Mutex<Queue>,
    /// `estop` and `stop` (shared with the control thread; no lock).
    pub stops: Arc<StopLine>,
    /// The live telemetry stream's statistics, when it runs.
    pub live: std::sync::OnceLock<dualv_runtime::telemetry::LiveStatsSource>,
}

/// The producer end of the command queue, and its counters (one lock, command side only).
#[derive(Debug)]
pub struct Queue {
    pub producer: rtrb::Producer<Envelope>,
    pub seq: u64,
    pub next_experiment: u32,
}

fn refused(message: impl Into<String>) -> (ErrorKind, String) {
    (ErrorKind::Refused, message.into())
}

fn pose_json(p: &[f64; 3]) -> Value {
    json!({"x_m": p[0], "y_m": p[1], "theta_deg": p[2].to_degrees()})
}

fn pose_of(p: &[f64; 3]) -> Pose {
    Pose::new(p[0], p[1], p[2])
}

impl CommandSide {
    pub fn snapshot(&self) -> Snapshot {
        match self.status.lock() {
            Ok(mut r) => r.read(),
            Err(poisoned) => poisoned.into_inner().read(),
        }
    }

    /// The latest snapshot, or `None` while the worker holds the reader (the command
    /// thread never waits for it: it keeps the one it read last).
    pub fn try_snapshot(&self) -> Option<Snapshot> {
        match self.status.try_lock() {
            Ok(mut r) => Some(r.read()),
            Err(std::sync::TryLockError::Poisoned(p)) => Some(p.into_inner().read()),
            Err(std::sync::TryLockError::WouldBlock) => None,
        }
    }

    pub(super) fn gains_name(&self, index: u8) -> String {
        self.validator
            .cfg
            .gains
            .keys()
            .nth(usize::from(index))
            .cloned()
            .unwrap_or_default()
    }

    fn experiment_name(&self, id: u32) -> Option<String> {
        self.registry
            .lock()
            .ok()
            .and_then(|m| m.get(&id).map(|i| i.name.clone()))
    }

    /// The `status` object.
    pub fn status_json(&self, s: &Snapshot) -> Value {
        let e = [
            s.pose_desired[0] - s.pose[0],
            s.pose_desired[1] - s.pose[1],
            s.pose_desired[2] - s.pose[2],
        ];
        let active = !matches!(s.mode, Mode::Idle | Mode::Enabling | Mode::Fault);
        json!({
            "state": s.mode.as_str(),
            "phase": if s.mode == Mode::Running { Value::from(if s.approaching { "approach" } else { "trajectory" }) } else { Value::Null },
            "fault": s.fault.map(|f| json!({"code": f.code(), "reason": f.to_string(), "cycle": s.fault_cycle, "detail": match f {
                super::plan::ServiceFault::Safety(r) => Value::from(self.validator.targets.explain_check(&self.validator.cfg, &r)),
                super::plan::ServiceFault::EmergencyStop => Value::Null,
            }})),
            "pose": if s.pose_valid { pose_json(&s.pose) } else { Value::Null },
            "desired_pose": if active { pose_json(&s.pose_desired) } else { Value::Null },
            "tracking_error": if active { json!({"exy_mm": e[0].hypot(e[1]) * 1e3, "etheta_deg": e[2].to_degrees()}) } else { Value::Null },
            "q_deg": s.q_rad.map(f64::to_degrees),
            "torque_nm": s.tau_nm,
            "law": LawKind::from_code(s.law).name(),
            "gains": self.gains_name(s.gains_index),
            "theta_hat": {"m_tp_kg": s.theta_hat[0], "i_tp_kgm2": s.theta_hat[1]},
            "experiment": if s.experiment != 0 {
                json!({
                    "name": self.experiment_name(s.experiment),
                    "elapsed_s": s.experiment_elapsed_s,
                    "duration_s": s.experiment_duration_s,
                })
            } else { Value::Null },
            "cycle": s.cycle,
            "t_s": s.t_s,
            "cycle_stats": {
                "overruns": s.overruns,
                "skipped_periods": s.skipped_periods,
                "wake_latency_max_us": s.wake_latency_max_us,
                "compute_last_us": s.compute_last_us,
                "compute_max_us": s.compute_max_us,
                "telemetry_dropped": s.telemetry_dropped,
            },
            "switches": {
                "count": s.switches,
                "last_torque_step_nm": s.last_switch_step_nm,
                "max_torque_step_nm": s.max_switch_step_nm,
                "max_holding_step_nm": s.max_hold_step_nm,
            },
            "last_command": {"seq": s.last_seq, "cycle": s.last_ack_cycle},
            "stop_line": {
                "estop": {"seq": s.estop_taken.seq, "cycle": s.estop_taken.cycle},
                "stop": {"seq": s.stop_taken.seq, "cycle": s.stop_taken.cycle},
            },
            "plant": self.plant,
            "shutting_down": s.shutting_down,
            "drive": {"enable_periods": s.enable_periods, "resetting": s.resetting},
            "recovering": s.recovering,
            "targets": self.validator.targets.status_json(&self.gains_name(s.gains_index), LawKind::from_code(s.law)),
            "live": self.live.get().and_then(|l| serde_json::to_value(l.snapshot()).ok()),
            "recording": experiments::recording_status(&self.registry),
        })
    }

    /// Answer one request, blocking until the control thread has taken it (callers
    /// without a socket: tests, benchmarks).
    pub fn handle(&self, request: &Request) -> Reply {
        let ctx = JobCtx {
            stamp: self.stops.stamp(),
            cancelled: None,
        };
        self.handle_job(request, &ctx)
    }

    /// Answer one request on the worker thread (the socket thread puts `estop` and
    /// `stop` on the stop line itself and answers `status`; here they block).
    pub fn handle_job(&self, request: &Request, ctx: &JobCtx) -> Reply {
        match request {
            Request::Status => Ok(json!({"status": self.status_json(&self.snapshot())})),
            Request::Runs => Ok(json!({
                "runs": experiments::list_runs(&self.state_dir, &self.registry)
            })),
            Request::Enable => self.simple(Command::Enable, ctx),
            Request::Disable => self.simple(Command::Disable, ctx),
            Request::Hold => self.simple(Command::Hold, ctx),
            Request::FaultReset => self.simple(Command::FaultReset, ctx),
            Request::Estop => self.stop_blocking(StopKind::Estop),
            Request::Stop => self.stop_blocking(StopKind::Stop),
            Request::MoveTo {
                x_m,
                y_m,
                theta_deg,
                duration_s,
            } => {
                let mut queue = self.lock_queue()?;
                let snap = self.check_state(CommandKind::MoveTo)?;
                let to = Pose::new(*x_m, *y_m, theta_deg.to_radians());
                let running = (
                    LawKind::from_code(snap.law),
                    self.gains_name(snap.gains_index),
                );
                let quintic = self
                    .validator
                    .for_controller(running.0, &running.1)
                    .and_then(|v| v.plan_move(pose_of(&snap.hold_pose), to, *duration_s))
                    .map_err(refused)?;
                let mut reply = self.submit(&mut queue, Command::MoveTo(quintic), ctx)?;
                reply["duration_s"] = json!(quintic.duration_s);
                reply["target"] = pose_json(&quintic.to.into());
                Ok(reply)
            }
            Request::Run {
                law,
                gains,
                cycles,
                trajectory_toml,
                trajectory_name,
            } => {
                let trajectory = match (trajectory_toml, trajectory_name) {
                    (Some(text), name) => Some(trajectory_source(text, name.as_deref())?),
                    (None, Some(_)) => {
                        return Err((
                            ErrorKind::BadRequest,
                            "`trajectory_name` without `trajectory_toml`: send the file's text in `trajectory_toml`".into(),
                        ));
                    }
                    (None, None) => None,
                };
                let args = RunArgs {
                    law: law.as_deref(),
                    gains: gains.as_deref(),
                    cycles: *cycles,
                    trajectory,
                };
                self.run(request, args, ctx)
            }
            Request::Recover { confirm } => self.recover(*confirm, ctx),
        }
    }

    /// The reply to the stop request `seq` of `kind` (line complete at snapshot cycle
    /// `queued_at`), once `snap` shows it taken; `None` before.
    pub fn stop_reply(
        &self,
        kind: StopKind,
        seq: u64,
        queued_at: u64,
        snap: &Snapshot,
    ) -> Option<Reply> {
        let taken = match kind {
            StopKind::Estop => snap.estop_taken,
            StopKind::Stop => snap.stop_taken,
        };
        if taken.seq < seq {
            return None;
        }
        let mut base = json!({
            "state": snap.mode.as_str(),
            "queued_at_cycle": queued_at,
            "taken_at_cycle": taken.cycle,
        });
        Some(match taken.ack {
            Ack::NoOp if snap.shutting_down && kind == StopKind::Stop => {
                base["message"] = json!(
                    "the daemon is shutting down: the motion already brakes to a controlled stop"
                );
                Ok(base)
            }
            Ack::NoOp => {
                base["message"] = json!(format!("nothing to do in state {}", snap.mode.as_str()));
                Ok(base)
            }
            Ack::WrongState(mode) => Err(refused(format!(
                "`{}` refused in state {}: {}",
                kind.name(),
                mode.as_str(),
                allowed(stop_command_kind(kind), mode)
                    .err()
                    .unwrap_or("the state changed")
            ))),
            _ => Ok(base),
        })
    }

    /// The reply when the control thread did not take a stop within [`ACK_TIMEOUT`].
    pub fn stop_timeout(kind: StopKind) -> (ErrorKind, String) {
        (
            ErrorKind::Unavailable,
            format!(
                "the control loop did not take the {} within {} s (it stays requested: the loop takes it as soon as it runs)",
                kind.name(),
                ACK_TIMEOUT.as_secs()
            ),
        )
    }

    /// A stop request, waited for (the socket thread does not wait: it polls).
    fn stop_blocking(&self, kind: StopKind) -> Reply {
        // The cycle first, then the request: `taken_at_cycle >= queued_at_cycle`.
        let queued_at = self.snapshot().cycle;
        let seq = self.stops.request(kind);
        let started = Instant::now();
        loop {
            if let Some(reply) = self.stop_reply(kind, seq, queued_at, &self.snapshot()) {
                return reply;
            }
            if started.elapsed() > ACK_TIMEOUT {
                return Err(Self::stop_timeout(kind));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }

    pub(super) fn lock_queue(
        &self,
    ) -> Result<std::sync::MutexGuard<'_, Queue>, (ErrorKind, String)> {
        self.queue.lock().map_err(|_| {
            (
                ErrorKind::Unavailable,
                "the command queue is broken".to_owned(),
            )
        })
    }

    /// The state check against the current snapshot.
    pub(super) fn check_state(&self, kind: CommandKind) -> Result<Snapshot, (ErrorKind, String)> {
        let snap = self.snapshot();
        if snap.shutting_down {
            return Err(refused("the daemon is shutting down (controlled stop)"));
        }
        if snap.recovering && matches!(kind, CommandKind::MoveTo | CommandKind::Run) {
            return Err(refused(format!(
                "`{}` refused: a `recover` is bringing the plate back into the box (interrupted outside it: `recover --confirm` goes on)",
                kind.name()
            )));
        }
        match allowed(kind, snap.mode) {
            Ok(_) => Ok(snap),
            Err(why) => Err(refused(format!(
                "`{}` refused in state {}: {why}",
                kind.name(),
                snap.mode.as_str()
            ))),
        }
    }

    fn simple(&self, command: Command, ctx: &JobCtx) -> Reply {
        let mut queue = self.lock_queue()?;
        let snap = self.check_state(command.kind())?;
        if allowed(command.kind(), snap.mode) == Ok(Effect::NoOp) {
            return Ok(json!({
                "state": snap.mode.as_str(),
                "message": format!("nothing to do in state {}", snap.mode.as_str()),
            }));
        }
        self.submit(&mut queue, command, ctx)
    }

    /// Queue a checked command and wait until the control thread has taken it. A job
    /// whose client has gone is dropped here, right before the push.
    pub(super) fn submit(&self, queue: &mut Queue, command: Command, ctx: &JobCtx) -> Reply {
        ctx.check()?;
        queue.seq += 1;
        let seq = queue.seq;
        let queued_at = self.snapshot().cycle;
        let envelope = Envelope {
            seq,
            command,
            stamp: ctx.stamp,
        };
        if queue.producer.push(envelope).is_err() {
            return Err((
                ErrorKind::Unavailable,
                "the command queue is full (the control loop is not taking commands)".into(),
            ));
        }
        let started = Instant::now();
        let snap = loop {
            let snap = self.snapshot();
            if snap.last_seq >= seq {
                break snap;
            }
            if started.elapsed() > ACK_TIMEOUT {
                return Err((
                    ErrorKind::Unavailable,
                    format!(
                        "the control loop did not take the command within {} s",
                        ACK_TIMEOUT.as_secs()
                    ),
                ));
            }
            std::thread::sleep(Duration::from_micros(200));
        };
        // `enable` and `fault-reset` step in the drives over several periods (CiA 402
        // over the PDOs): the reply waits for the outcome, bounded, so that `ctl enable`
        // answers Holding or the fault.
        let snap = if matches!(command, Command::Enable | Command::FaultReset)
            && snap.last_ack == Ack::Taken
        {
            let started = Instant::now();
            let mut s = snap;
            while (s.mode == Mode::Enabling || s.resetting) && started.elapsed() < ACK_TIMEOUT {
                std::thread::sleep(Duration::from_millis(1));
                s = self.snapshot();
            }
            if s.mode == Mode::Fault {
                return Err(refused(self.validator.targets.transition_refusal(
                    &self.validator.cfg,
                    command.kind().name(),
                    s.fault,
                    s.resetting,
                )));
            }
            s
        } else {
            snap
        };
        let kind = command.kind().name();
        let base = json!({
            "state": snap.mode.as_str(),
            "queued_at_cycle": queued_at,
            "taken_at_cycle": snap.last_ack_cycle,
        });
        match snap.last_ack {
            Ack::Taken | Ack::None => Ok(base),
            Ack::NoOp => {
                let mut b = base;
                b["message"] = json!(format!("nothing to do in state {}", snap.mode.as_str()));
                Ok(b)
            }
            Ack::WrongState(mode) => Err(refused(format!(
                "`{kind}` refused in state {}: {}",
                mode.as_str(),
                allowed(command.kind(), mode)
                    .err()
                    .unwrap_or("the state changed")
            ))),
            Ack::Stale => Err(refused(format!(
                "`{kind}` refused: the held pose changed while the command was planned; send it again"
            ))),
            Ack::DriveFailed => Err(refused(format!(
                "`{kind}`: the drives refused; the service is in Fault ({})",
                snap.fault
                    .map_or_else(|| "no detail".to_owned(), |f| f.to_string())
            ))),
            Ack::Superseded => Err(refused(format!(
                "`{kind}` dropped: an estop or stop sent after it reached the control loop first (state {}); nothing was done, send it again if still wanted",
                snap.mode.as_str()
            ))),
        }
    }

    fn run(&self, request: &Request, args: RunArgs, ctx: &JobCtx) -> Reply {
        let mut queue = self.lock_queue()?;
        let snap = self.check_state(CommandKind::Run)?;
        let planned = self.plan_run(&snap, &args)?;
        experiments::check_free_space(
            &self.state_dir,
            planned.approach.duration_s + planned.fixed.duration_s(),
            self.validator.cfg.control.rate_hz,
            self.validator.cfg.realtime.telemetry_every,
            self.validator.cfg.realtime.stop_ramp_s,
        )
        .map_err(refused)?;
        // The client has gone: nothing is created, nothing queued.
        ctx.check()?;
        queue.next_experiment += 1;
        let id = queue.next_experiment;
        let (name, dir) = self.write_experiment(request, &planned, args.trajectory.as_ref())?;
        self.register_experiment(id, &name, &dir, &planned);
        let approach_s = planned.approach.duration_s;
        let duration_s = approach_s + planned.fixed.duration_s();
        let plan = RunPlan {
            experiment: id,
            controller: planned.controller,
            gains_index: planned.gains_index,
            approach: planned.approach,
            trajectory: planned.fixed,
            window_samples: planned.window,
            total_samples: planned.total,
        };
        match self.submit(&mut queue, Command::Run(plan), ctx) {
            Ok(mut reply) => {
                reply["experiment"] = json!(name);
                reply["path"] = json!(dir.display().to_string());
                reply["duration_s"] = json!(duration_s);
                Ok(reply)
            }
            Err(e) => {
                if let Ok(mut m) = self.registry.lock() {
                    m.remove(&id);
                }
                let _ = std::fs::remove_dir_all(&dir);
                Err(e)
            }
        }
    }

    /// Everything a run is checked and planned with, before anything is written.
    fn plan_run(&self, snap: &Snapshot, args: &RunArgs) -> Result<PlannedRun, (ErrorKind, String)> {
        let cfg = &self.validator.cfg;
        let law = match args.law {
            None => LawKind::from_code(snap.law),
            Some(name) => LawKind::from_name(name).ok_or_else(|| {
                refused(format!(
                    "unknown law `{name}`: one of {}",
                    LawKind::ALL.map(LawKind::name).join(", ")
                ))
            })?,
        };
        let gains = match args.gains {
            Some(g) => g.to_owned(),
            None => self.gains_name(snap.gains_index),
        };
        self.validator.check_gains(&gains, law).map_err(refused)?;
        // Every check below for the law and gain set that will run the experiment.
        let v = self
            .validator
            .for_controller(law, &gains)
            .map_err(refused)?;
        let gains_index = dualv_runtime::setup::gain_set_index(cfg, &gains);
        let source = args.trajectory.as_ref().map(|t| (t.name.as_str(), t.text));
        let (traj, file_cycles) = v.run_trajectory(source).map_err(refused)?;
        let cycles = match args.cycles {
            None => file_cycles,
            Some(n) if (1..=1_000_000).contains(&n) => n,
            Some(n) => return Err(refused(format!("--cycles must be in 1..=1000000, got {n}"))),
        };
        let fixed = fixed_trajectory(&traj, cycles).map_err(refused)?;
        let from = pose_of(&snap.hold_pose);
        let approach_s = v.approach_duration(&from, &fixed.start());
        let approach = dualv_controller::QuinticMove {
            from,
            to: fixed.start(),
            duration_s: approach_s,
        };
        v.check_run_targets(&approach, &traj).map_err(refused)?;
        v.check_move(
            &from,
            &fixed.start(),
            approach_s,
            "run (approach from the held pose)",
        )
        .map_err(refused)?;
        let rate_hz = cfg.control.rate_hz;
        let controller = setup::controller(cfg, law, &gains, rate_hz).map_err(refused)?;
        let total = (fixed.duration_s() * rate_hz).round() as u64;
        let window = ((5.0 * fixed.cycle_duration_s() * rate_hz).round() as u64)
            .min(total / 2)
            .max(1);
        Ok(PlannedRun {
            law,
            gains,
            gains_index,
            cycles,
            traj,
            fixed,
            approach,
            controller,
            total,
            window,
        })
    }

    /// The experiment's folder with `command.json`, `config.toml` and the trajectory's
    /// text (`trajectory.toml`), before the run is queued.
    fn write_experiment(
        &self,
        request: &Request,
        p: &PlannedRun,
        trajectory: Option<&TrajectorySource>,
    ) -> Result<(String, PathBuf), (ErrorKind, String)> {
        let cfg = &self.validator.cfg;
        let (name, dir) =
            experiments::create_experiment_dir(&self.state_dir, p.law.name(), &p.gains).map_err(
                |e| {
                    refused(format!(
                        "cannot create the experiment folder under {}: {e}",
                        self.state_dir.join("runs").display()
                    ))
                },
            )?;
        let command_json = json!({
            "request": request_json(request),
            "law": p.law.name(),
            "gains": p.gains,
            "cycles": p.cycles,
            "trajectory_file": trajectory.map(|t| t.name.clone()),
            "rate_hz": cfg.control.rate_hz,
            "scenario": self.scenario,
            "plant": self.plant,
            "drives": self.drives.lock().ok().and_then(|d| d.clone()),
            "approach": {
                "from": pose_json(&p.approach.from.into()),
                "to": pose_json(&p.approach.to.into()),
                "duration_s": p.approach.duration_s,
            },
            "trajectory": {
                "waypoints": p.traj.waypoints().iter().map(|w| pose_json(&(*w).into())).collect::<Vec<_>>(),
                "move_duration_s": p.traj.move_duration_s(),
                "cycles": p.cycles,
                "duration_s": p.fixed.duration_s(),
            },
            "stability": cfg.check_gain_stability(&p.gains, p.law).ok().map(|r| json!({"spectral_radius": r.spectral_radius})),
        });
        let mut files: Vec<(&str, &[u8])> = Vec::new();
        let command_bytes = serde_json::to_vec_pretty(&command_json).unwrap_or_default();
        files.push(("command.json", &command_bytes));
        files.push(("config.toml", self.config_text.as_bytes()));
        if let Some(t) = trajectory {
            files.push(("trajectory.toml", t.text.as_bytes()));
        }
        for (file, bytes) in files {
            if let Err(e) = write_atomic(&dir.join(file), bytes) {
                let _ = std::fs::remove_dir_all(&dir);
                return Err(refused(format!(
                    "cannot write {}: {e}",
                    dir.join(file).display()
                )));
            }
        }
        Ok((name, dir))
    }

    /// Tell the recorder where experiment `id` goes and what to put in its metrics.
    fn register_experiment(&self, id: u32, name: &str, dir: &Path, p: &PlannedRun) {
        let cfg = &self.validator.cfg;
        let Ok(mut m) = self.registry.lock() else {
            return;
        };
        let mut mcap_metadata = dualv_runtime::telemetry::mcap_file::run_metadata(
            cfg,
            p.law.name(),
            &p.gains,
            cfg.realtime.telemetry_every,
            self.plant,
        );
        mcap_metadata.insert("experiment".into(), name.to_owned());
        mcap_metadata.insert("scenario".into(), self.scenario.clone());
        m.insert(
            id,
            ExperimentInfo {
                name: name.to_owned(),
                dir: dir.to_path_buf(),
                law: p.law.name().to_owned(),
                gains: p.gains.clone(),
                scenario: self.scenario.clone(),
                rate_hz: cfg.control.rate_hz,
                telemetry_every: cfg.realtime.telemetry_every,
                m_tp_true: self.plant_truth.0,
                i_tp_true: self.plant_truth.1,
                plant: self.plant,
                gain_sets: cfg.gains.keys().cloned().collect(),
                mcap_metadata,
            },
        );
    }
}

/// The arguments of a `run` request.
#[derive(Debug)]
struct RunArgs<'a> {
    law: Option<&'a str>,
    gains: Option<&'a str>,
    cycles: Option<u32>,
    trajectory: Option<TrajectorySource<'a>>,
}

/// A trajectory sent in a request: its text and the name it is reported under.
#[derive(Debug)]
struct TrajectorySource<'a> {
    name: String,
    text: &'a str,
}

/// A run, checked and planned.
#[derive(Debug)]
struct PlannedRun {
    law: LawKind,
    gains: String,
    gains_index: u8,
    cycles: u32,
    traj: dualv_controller::Trajectory,
    fixed: FixedTrajectory,
    approach: dualv_controller::QuinticMove,
    controller: dualv_controller::Controller,
    total: u64,
    window: u64,
}

/// Longest `trajectory_name` (bytes); it names the file in messages and `command.json`.
pub const MAX_TRAJECTORY_NAME_BYTES: usize = 255;

/// The request's trajectory text and name, checked: the text at most
/// [`MAX_TRAJECTORY_BYTES`], the name a plain file name (no `/`, no control characters).
fn trajectory_source<'a>(
    text: &'a str,
    name: Option<&str>,
) -> Result<TrajectorySource<'a>, (ErrorKind, String)> {
    let bad = |m: String| (ErrorKind::BadRequest, m);
    if text.len() > MAX_TRAJECTORY_BYTES {
        return Err(bad(format!(
            "`trajectory_toml` has {} bytes: at most {MAX_TRAJECTORY_BYTES}",
            text.len()
        )));
    }
    let name = name.unwrap_or("trajectory.toml");
    if name.is_empty()
        || name.len() > MAX_TRAJECTORY_NAME_BYTES
        || name.contains('/')
        || name.chars().any(char::is_control)
    {
        return Err(bad(format!(
            "`trajectory_name` must be a file name of 1 to {MAX_TRAJECTORY_NAME_BYTES} bytes without `/` or control characters"
        )));
    }
    Ok(TrajectorySource {
        name: name.to_owned(),
        text,
    })
}

/// The `CommandKind` of a stop, for the state rules.
fn stop_command_kind(kind: StopKind) -> CommandKind {
    match kind {
        StopKind::Estop => CommandKind::Estop,
        StopKind::Stop => CommandKind::Stop,
    }
}

/// The request as `command.json` records it (the trajectory's text is `trajectory.toml`).
fn request_json(r: &Request) -> Value {
    match r {
        Request::Run {
            law,
            gains,
            cycles,
            trajectory_name,
            trajectory_toml,
        } => {
            let name = trajectory_toml
                .as_ref()
                .map(|_| trajectory_name.as_deref().unwrap_or("trajectory.toml"));
            json!({"cmd": "run", "law": law, "gains": gains, "cycles": cycles, "trajectory_name": name})
        }
        other => json!({"cmd": other.name()}),
    }
}
