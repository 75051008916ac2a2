//! The command thread: the Unix socket, the requests, and the hand-over to the control
//! thread.
//!
//! The listener (SCHED_OTHER, small stack) accepts up to [`MAX_CLIENTS`] connections, one
//! thread each. A connection reads lines of at most [`MAX_LINE_BYTES`]: a longer line is
//! answered with `bad-request` and the connection closed; a line cut by a disconnect is
//! dropped; garbage is answered with `bad-request`. None of it reaches the control thread.
//! A valid request is checked against the state (the status snapshot) and validated
//! ([`Validator`]) before anything is queued; the reply is sent once the control thread has
//! taken the command (its sequence number in the snapshot), saying what it did.
//!
//! The socket is created under a temporary name, given mode 0660 and the group `dualv`
//! (when that group exists), then renamed into place: nobody outside the group can connect
//! at any time, and the kernel refuses them (EACCES) before the daemon sees anything.

use std::ffi::CString;
use std::io::{self, BufRead, BufReader, Write};
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use dualv_controller::{LawKind, Pose};
use serde_json::{Value, json};

use super::experiments::{self, ExperimentInfo, Registry};
use super::plan::{
    Ack, Command, CommandKind, Effect, Envelope, FixedTrajectory, Mode, RunPlan, allowed,
    law_from_code,
};
use super::protocol::{ErrorKind, MAX_LINE_BYTES, Request, error_reply, ok_reply, parse_line};
use super::status::Snapshot;
use super::triple::Reader;
use super::validate::Validator;
use crate::offline::files::write_atomic;
use crate::rt::thread::spawn_helper;
use crate::setup;

/// Most simultaneous connections; more are answered `unavailable` and closed.
pub const MAX_CLIENTS: usize = 16;
/// A connection silent for this long is closed.
const IDLE_TIMEOUT: Duration = Duration::from_secs(300);
/// How long a reply waits for the control thread to take a command.
const ACK_TIMEOUT: Duration = Duration::from_secs(5);
/// Stack of the listener and connection threads.
const CLIENT_STACK: usize = 256 * 1024;

/// The group whose members may command the robot.
pub const GROUP: &str = "dualv";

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
    /// The live telemetry stream's statistics, when it runs.
    pub live: std::sync::OnceLock<crate::telemetry::LiveStatsSource>,
}

/// The producer end of the command queue, and its counters (one lock, command side only).
#[derive(Debug)]
pub struct Queue {
    pub producer: rtrb::Producer<Envelope>,
    pub seq: u64,
    pub next_experiment: u32,
}

type Reply = Result<Value, (ErrorKind, String)>;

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

    fn gains_name(&self, index: u8) -> String {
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
            "fault": s.fault.map(|f| json!({"code": f.code(), "reason": f.to_string(), "cycle": s.fault_cycle})),
            "pose": if s.pose_valid { pose_json(&s.pose) } else { Value::Null },
            "desired_pose": if active { pose_json(&s.pose_desired) } else { Value::Null },
            "tracking_error": if active { json!({"exy_mm": e[0].hypot(e[1]) * 1e3, "etheta_deg": e[2].to_degrees()}) } else { Value::Null },
            "q_deg": s.q_rad.map(f64::to_degrees),
            "torque_nm": s.tau_nm,
            "law": law_from_code(s.law).name(),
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
            "plant": self.plant,
            "shutting_down": s.shutting_down,
            "drive": {"enable_periods": s.enable_periods, "resetting": s.resetting},
            "live": self.live.get().and_then(|l| serde_json::to_value(l.snapshot()).ok()),
            "recording": experiments::recording_status(&self.registry),
        })
    }

    /// Answer one request.
    pub fn handle(&self, request: &Request) -> Reply {
        match request {
            Request::Status => Ok(json!({"status": self.status_json(&self.snapshot())})),
            Request::Runs => Ok(json!({
                "runs": experiments::list_runs(&self.state_dir, &self.registry)
            })),
            Request::Enable => self.simple(Command::Enable),
            Request::Disable => self.simple(Command::Disable),
            Request::Hold => self.simple(Command::Hold),
            Request::Stop => self.simple(Command::Stop),
            Request::Estop => self.simple(Command::Estop),
            Request::FaultReset => self.simple(Command::FaultReset),
            Request::MoveTo {
                x_m,
                y_m,
                theta_deg,
                duration_s,
            } => {
                let mut queue = self.lock_queue()?;
                let snap = self.check_state(CommandKind::MoveTo)?;
                let to = Pose::new(*x_m, *y_m, theta_deg.to_radians());
                let quintic = self
                    .validator
                    .plan_move(pose_of(&snap.hold_pose), to, *duration_s)
                    .map_err(refused)?;
                let mut reply = self.submit(&mut queue, Command::MoveTo(quintic))?;
                reply["duration_s"] = json!(quintic.duration_s);
                reply["target"] = pose_json(&quintic.to.into());
                Ok(reply)
            }
            Request::Run {
                law,
                gains,
                cycles,
                trajectory,
            } => self.run(
                request,
                law.as_deref(),
                gains.as_deref(),
                *cycles,
                trajectory.as_deref(),
            ),
        }
    }

    fn lock_queue(&self) -> Result<std::sync::MutexGuard<'_, Queue>, (ErrorKind, String)> {
        self.queue.lock().map_err(|_| {
            (
                ErrorKind::Unavailable,
                "the command queue is broken".to_owned(),
            )
        })
    }

    /// The state check against the current snapshot.
    fn check_state(&self, kind: CommandKind) -> Result<Snapshot, (ErrorKind, String)> {
        let snap = self.snapshot();
        if snap.shutting_down {
            return Err(refused("the daemon is shutting down (controlled stop)"));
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

    fn simple(&self, command: Command) -> Reply {
        let mut queue = self.lock_queue()?;
        let snap = self.check_state(command.kind())?;
        if allowed(command.kind(), snap.mode) == Ok(Effect::NoOp) {
            return Ok(json!({
                "state": snap.mode.as_str(),
                "message": format!("nothing to do in state {}", snap.mode.as_str()),
            }));
        }
        self.submit(&mut queue, command)
    }

    /// Queue a checked command and wait until the control thread has taken it.
    fn submit(&self, queue: &mut Queue, command: Command) -> Reply {
        queue.seq += 1;
        let seq = queue.seq;
        let queued_at = self.snapshot().cycle;
        if queue.producer.push(Envelope { seq, command }).is_err() {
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
                return Err(refused(format!(
                    "`{}`: the drives did not get there; the service is in Fault ({})",
                    command.kind().name(),
                    s.fault
                        .map_or_else(|| "no detail".to_owned(), |f| f.to_string())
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
        }
    }

    fn run(
        &self,
        request: &Request,
        law: Option<&str>,
        gains: Option<&str>,
        cycles: Option<u32>,
        trajectory: Option<&str>,
    ) -> Reply {
        let mut queue = self.lock_queue()?;
        let snap = self.check_state(CommandKind::Run)?;
        let cfg = &self.validator.cfg;
        let law = match law {
            None => law_from_code(snap.law),
            Some(name) => LawKind::from_name(name).ok_or_else(|| {
                refused(format!(
                    "unknown law `{name}`: one of {}",
                    LawKind::ALL.map(LawKind::name).join(", ")
                ))
            })?,
        };
        let gains = match gains {
            Some(g) => g.to_owned(),
            None => self.gains_name(snap.gains_index),
        };
        self.validator.check_gains(&gains, law).map_err(refused)?;
        let gains_index = crate::setup::gain_set_index(cfg, &gains);
        let (trajectory_path, (traj, file_cycles, file_text)) = match trajectory {
            Some(p) => {
                let path = PathBuf::from(p);
                let t = self
                    .validator
                    .run_trajectory(Some(&path))
                    .map_err(refused)?;
                (Some(path), t)
            }
            None => (None, self.validator.run_trajectory(None).map_err(refused)?),
        };
        let cycles = match cycles {
            None => file_cycles,
            Some(n) if (1..=1_000_000).contains(&n) => n,
            Some(n) => return Err(refused(format!("--cycles must be in 1..=1000000, got {n}"))),
        };
        let fixed = FixedTrajectory::new(&traj, cycles).map_err(refused)?;
        let from = pose_of(&snap.hold_pose);
        let approach_s = self.validator.approach_duration(&from, &fixed.start());
        self.validator
            .check_move(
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

        experiments::check_free_space(
            &self.state_dir,
            approach_s + fixed.duration_s(),
            rate_hz,
            cfg.realtime.telemetry_every,
            cfg.realtime.stop_ramp_s,
        )
        .map_err(refused)?;
        queue.next_experiment += 1;
        let id = queue.next_experiment;
        let (name, dir) = experiments::create_experiment_dir(&self.state_dir, law.name(), &gains)
            .map_err(|e| {
            refused(format!(
                "cannot create the experiment folder under {}: {e}",
                self.state_dir.join("runs").display()
            ))
        })?;
        let command_json = json!({
            "request": request_json(request),
            "law": law.name(),
            "gains": gains,
            "cycles": cycles,
            "trajectory_file": trajectory_path.as_ref().map(|p| p.display().to_string()),
            "rate_hz": rate_hz,
            "scenario": self.scenario,
            "plant": self.plant,
            "drives": self.drives.lock().ok().and_then(|d| d.clone()),
            "approach": {
                "from": pose_json(&from.into()),
                "to": pose_json(&fixed.start().into()),
                "duration_s": approach_s,
            },
            "trajectory": {
                "waypoints": traj.waypoints().iter().map(|p| pose_json(&(*p).into())).collect::<Vec<_>>(),
                "move_duration_s": traj.move_duration_s(),
                "cycles": cycles,
                "duration_s": fixed.duration_s(),
            },
            "stability": cfg.check_gain_stability(&gains, law).ok().map(|r| json!({"spectral_radius": r.spectral_radius})),
        });
        let mut files: Vec<(&str, Vec<u8>)> = vec![
            (
                "command.json",
                serde_json::to_vec_pretty(&command_json).unwrap_or_default(),
            ),
            ("config.toml", self.config_text.clone().into_bytes()),
        ];
        if let Some(t) = file_text {
            files.push(("trajectory.toml", t.into_bytes()));
        }
        for (file, bytes) in files {
            if let Err(e) = write_atomic(&dir.join(file), &bytes) {
                let _ = std::fs::remove_dir_all(&dir);
                return Err(refused(format!(
                    "cannot write {}: {e}",
                    dir.join(file).display()
                )));
            }
        }
        if let Ok(mut m) = self.registry.lock() {
            m.insert(
                id,
                ExperimentInfo {
                    name: name.clone(),
                    dir: dir.clone(),
                    law: law.name().to_owned(),
                    gains: gains.clone(),
                    scenario: self.scenario.clone(),
                    rate_hz,
                    telemetry_every: cfg.realtime.telemetry_every,
                    m_tp_true: self.plant_truth.0,
                    i_tp_true: self.plant_truth.1,
                    plant: self.plant,
                    gain_sets: cfg.gains.keys().cloned().collect(),
                    mcap_metadata: {
                        let mut m = crate::telemetry::mcap_file::run_metadata(
                            cfg,
                            law.name(),
                            &gains,
                            cfg.realtime.telemetry_every,
                            self.plant,
                        );
                        m.insert("experiment".into(), name.clone());
                        m.insert("scenario".into(), self.scenario.clone());
                        m
                    },
                },
            );
        }
        let plan = RunPlan {
            experiment: id,
            controller,
            gains_index,
            approach: dualv_controller::QuinticMove {
                from,
                to: fixed.start(),
                duration_s: approach_s,
            },
            trajectory: fixed,
            window_samples: window,
            total_samples: total,
        };
        match self.submit(&mut queue, Command::Run(plan)) {
            Ok(mut reply) => {
                reply["experiment"] = json!(name);
                reply["path"] = json!(dir.display().to_string());
                reply["duration_s"] = json!(approach_s + fixed.duration_s());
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
}

fn request_json(r: &Request) -> Value {
    match r {
        Request::Run {
            law,
            gains,
            cycles,
            trajectory,
        } => {
            json!({"cmd": "run", "law": law, "gains": gains, "cycles": cycles, "trajectory": trajectory})
        }
        other => json!({"cmd": other.name()}),
    }
}

/// Reads one line of at most `max` bytes. `Ok(None)` at a clean end of stream (or a line
/// cut by the disconnect, which is dropped); `Err(InvalidData)` for a line too long.
fn read_line(
    reader: &mut BufReader<UnixStream>,
    max: usize,
    line: &mut Vec<u8>,
) -> io::Result<Option<()>> {
    line.clear();
    loop {
        let (done, used) = {
            let buf = reader.fill_buf()?;
            if buf.is_empty() {
                return Ok(None);
            }
            match buf.iter().position(|b| *b == b'\n') {
                Some(i) => {
                    line.extend_from_slice(&buf[..i]);
                    (true, i + 1)
                }
                None => {
                    line.extend_from_slice(buf);
                    (false, buf.len())
                }
            }
        };
        reader.consume(used);
        if line.len() > max {
            return Err(io::Error::new(io::ErrorKind::InvalidData, "line too long"));
        }
        if done {
            return Ok(Some(()));
        }
    }
}

fn send(stream: &mut UnixStream, reply: &Value) -> io::Result<()> {
    let mut bytes = serde_json::to_vec(reply).unwrap_or_default();
    bytes.push(b'\n');
    stream.write_all(&bytes)
}

fn serve_connection(side: &CommandSide, stream: UnixStream) {
    let _ = stream.set_read_timeout(Some(IDLE_TIMEOUT));
    let _ = stream.set_write_timeout(Some(Duration::from_secs(10)));
    let Ok(mut out) = stream.try_clone() else {
        return;
    };
    let mut reader = BufReader::with_capacity(16 * 1024, stream);
    let mut line = Vec::with_capacity(1024);
    loop {
        match read_line(&mut reader, MAX_LINE_BYTES, &mut line) {
            Ok(Some(())) => {}
            // End of stream (a line cut by the disconnect is dropped), timeout, reset.
            Ok(None) => return,
            Err(e) if e.kind() == io::ErrorKind::InvalidData => {
                let _ = send(
                    &mut out,
                    &error_reply(
                        "?",
                        &Value::Null,
                        ErrorKind::BadRequest,
                        &format!(
                            "request line longer than {MAX_LINE_BYTES} bytes; closing the connection"
                        ),
                    ),
                );
                // The rest is not read: the connection closes, the client's writes fail.
                let _ = out.shutdown(std::net::Shutdown::Both);
                return;
            }
            Err(_) => return,
        }
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        let reply = match parse_line(&line) {
            Err(reply) => reply,
            Ok((request, id)) => match side.handle(&request) {
                Ok(fields) => ok_reply(request.name(), &id, fields),
                Err((kind, message)) => {
                    if kind == ErrorKind::Refused {
                        tracing::warn!("refused `{}`: {message}", request.name());
                    }
                    error_reply(request.name(), &id, kind, &message)
                }
            },
        };
        if send(&mut out, &reply).is_err() {
            return;
        }
    }
}

/// The group id of `name`, if the group exists.
fn group_id(name: &str) -> Option<libc::gid_t> {
    let c = CString::new(name).ok()?;
    let mut grp: libc::group = unsafe { std::mem::zeroed() };
    let mut buf = vec![0 as libc::c_char; 16 * 1024];
    let mut result: *mut libc::group = std::ptr::null_mut();
    // SAFETY: all pointers are valid for the call; the buffer outlives it.
    let rc = unsafe {
        libc::getgrnam_r(
            c.as_ptr(),
            &mut grp,
            buf.as_mut_ptr(),
            buf.len(),
            &mut result,
        )
    };
    (rc == 0 && !result.is_null()).then_some(grp.gr_gid)
}

/// Binds the socket at `path`: mode 0660, group `dualv` if it exists; refuses when another
/// daemon answers there; replaces a stale socket.
pub fn bind(path: &Path) -> Result<UnixListener, String> {
    bind_with_group(path, group_id(GROUP))
}

/// [`bind`] with the group to give the socket (`None`: the group does not exist).
///
/// No `chown` when the socket already has that group. Under the unit (`User=dualv`,
/// `Group=dualv`) the new socket gets the process's group, dualv, already, and the
/// unit's `SystemCallFilter=~@privileged` forbids the chown family: calling it anyway
/// failed the start with EPERM (found by the systemd VM test).
fn bind_with_group(path: &Path, group: Option<libc::gid_t>) -> Result<UnixListener, String> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create the socket's folder {}: {e}", dir.display()))?;
    }
    if UnixStream::connect(path).is_ok() {
        return Err(format!(
            "another dualvd is already listening on {}",
            path.display()
        ));
    }
    let tmp = path.with_file_name(format!(
        ".{}.{}",
        path.file_name().map_or_else(
            || "control.sock".into(),
            |n| n.to_string_lossy().into_owned()
        ),
        std::process::id()
    ));
    let _ = std::fs::remove_file(&tmp);
    let listener = UnixListener::bind(&tmp)
        .map_err(|e| format!("cannot create the command socket {}: {e}", tmp.display()))?;
    let fail = |what: String| {
        let _ = std::fs::remove_file(&tmp);
        what
    };
    std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o660))
        .map_err(|e| fail(format!("cannot set mode 0660 on {}: {e}", tmp.display())))?;
    let has_group = |gid: libc::gid_t| {
        std::fs::symlink_metadata(&tmp)
            .is_ok_and(|m| std::os::unix::fs::MetadataExt::gid(&m) == gid)
    };
    match group {
        Some(gid) if has_group(gid) => {}
        Some(gid) => {
            let c = CString::new(tmp.as_os_str().as_bytes())
                .map_err(|_| fail("socket path contains a NUL byte".into()))?;
            // SAFETY: a valid C string; uid -1 leaves the owner unchanged.
            if unsafe { libc::chown(c.as_ptr(), libc::uid_t::MAX, gid) } != 0 {
                let e = io::Error::last_os_error();
                return Err(fail(format!(
                    "cannot give {} to group {GROUP}: {e}",
                    tmp.display()
                )));
            }
        }
        None => tracing::warn!(
            "group `{GROUP}` does not exist: the command socket keeps this process's group (mode 0660)"
        ),
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        fail(format!(
            "cannot move the command socket to {}: {e}",
            path.display()
        ))
    })?;
    listener
        .set_nonblocking(true)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(listener)
}

/// The running command thread.
#[derive(Debug)]
pub struct CommandThread {
    stop: Arc<AtomicBool>,
    join: JoinHandle<()>,
    path: PathBuf,
}

impl CommandThread {
    /// Stops accepting, waits for the listener, removes the socket file.
    pub fn stop(self) {
        self.stop.store(true, Ordering::Release);
        let _ = self.join.join();
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Starts the listener thread.
pub fn spawn_listener(
    listener: UnixListener,
    path: PathBuf,
    side: Arc<CommandSide>,
) -> Result<CommandThread, String> {
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = Arc::clone(&stop);
    let clients = Arc::new(AtomicUsize::new(0));
    let join = spawn_helper("dualv-command", CLIENT_STACK, move || {
        while !stop2.load(Ordering::Acquire) {
            match listener.accept() {
                Ok((stream, _)) => {
                    let _ = stream.set_nonblocking(false);
                    if clients.load(Ordering::Acquire) >= MAX_CLIENTS {
                        let mut s = stream;
                        let _ = send(
                            &mut s,
                            &error_reply(
                                "?",
                                &Value::Null,
                                ErrorKind::Unavailable,
                                &format!("too many clients (at most {MAX_CLIENTS})"),
                            ),
                        );
                        continue;
                    }
                    clients.fetch_add(1, Ordering::AcqRel);
                    let (side, clients2) = (Arc::clone(&side), Arc::clone(&clients));
                    let spawned = spawn_helper("dualv-client", CLIENT_STACK, move || {
                        serve_connection(&side, stream);
                        clients2.fetch_sub(1, Ordering::AcqRel);
                    });
                    if spawned.is_err() {
                        clients.fetch_sub(1, Ordering::AcqRel);
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(e) => {
                    tracing::warn!("command socket: accept failed: {e}");
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        }
    })
    .map_err(|e| e.to_string())?;
    Ok(CommandThread { stop, join, path })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `f` on a new thread whose chown, fchown, lchown and fchownat fail with EPERM,
    /// as under the unit's `SystemCallFilter=~@privileged` + `SystemCallErrorNumber=EPERM`
    /// (a seccomp filter binds only the thread that installs it and its children).
    #[cfg(all(target_os = "linux", target_arch = "x86_64"))]
    fn without_chown<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
        std::thread::spawn(move || {
            const LD_W_ABS: u16 = 0x20;
            const JEQ_K: u16 = 0x15;
            const RET_K: u16 = 0x06;
            const RET_ALLOW: u32 = 0x7fff_0000;
            const RET_ERRNO: u32 = 0x0005_0000;
            let op = |code, jt, jf, k| libc::sock_filter { code, jt, jf, k };
            // x86_64 numbers: chown 92, fchown 93, lchown 94, fchownat 260.
            let prog = [
                op(LD_W_ABS, 0, 0, 0), // seccomp_data.nr
                op(JEQ_K, 4, 0, 92),
                op(JEQ_K, 3, 0, 93),
                op(JEQ_K, 2, 0, 94),
                op(JEQ_K, 1, 0, 260),
                op(RET_K, 0, 0, RET_ALLOW),
                op(RET_K, 0, 0, RET_ERRNO | libc::EPERM as u32),
            ];
            let fprog = libc::sock_fprog {
                len: prog.len() as u16,
                filter: prog.as_ptr().cast_mut(),
            };
            // SAFETY: prctl with valid arguments; the program outlives the call.
            unsafe {
                assert_eq!(libc::prctl(libc::PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0), 0);
                assert_eq!(
                    libc::prctl(
                        libc::PR_SET_SECCOMP,
                        libc::SECCOMP_MODE_FILTER,
                        &fprog as *const libc::sock_fprog
                    ),
                    0,
                    "seccomp: {}",
                    io::Error::last_os_error()
                );
            }
            let c = CString::new("/").expect("path");
            // SAFETY: a valid C string; the filter answers before the kernel looks.
            let rc = unsafe { libc::chown(c.as_ptr(), libc::uid_t::MAX, libc::gid_t::MAX) };
            assert_eq!(rc, -1, "the filter blocks chown");
            f()
        })
        .join()
        .expect("the filtered thread")
    }

    #[test]
    #[cfg(all(target_os = "linux", target_arch = "x86_64"))]
    fn bind_needs_no_chown_when_the_socket_has_the_group_already() {
        let dir = std::env::temp_dir().join(format!("dualv-bind-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("control.sock");
        // SAFETY: no arguments, cannot fail.
        let own = unsafe { libc::getegid() };
        let p = path.clone();
        let listener = without_chown(move || bind_with_group(&p, Some(own)));
        let listener = listener.expect("bind under a filter that forbids chown");
        let m = std::fs::symlink_metadata(&path).expect("the socket");
        assert_eq!(m.permissions().mode() & 0o777, 0o660);
        assert_eq!(std::os::unix::fs::MetadataExt::gid(&m), own);
        drop(listener);
        // Another group still needs the chown, and its failure is reported.
        let p = path.clone();
        let other = own.wrapping_add(1);
        let e = without_chown(move || bind_with_group(&p, Some(other))).expect_err("EPERM");
        assert!(
            e.contains("cannot give") && e.contains("Operation not permitted"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
