//! `dualvd ctl`: the client of the control socket. Human-readable output by default,
//! `--json` prints the daemon's reply object on one line. Exit status: 0 done, 2 refused
//! (or a bad request), 1 no daemon (not running, no permission, no answer).
//!
//! `run --trajectory FILE` reads the file here, as the user running `ctl`, and sends its
//! text: the daemon opens no path for a client. A closed stdout (`status --watch | head`)
//! ends `ctl` quietly; nothing here panics on output.

use std::io::{self, BufRead, BufReader, Read, Write};
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::{Value, json};

use super::protocol::{MAX_LINE_BYTES, MAX_TRAJECTORY_BYTES, PROTOCOL_VERSION};

pub use crate::exit::{EXIT_NO_DAEMON, EXIT_OK, EXIT_REFUSED};

/// A request to send: the `dualvd ctl` subcommands, parsed by clap as they are.
#[derive(Debug, Clone, PartialEq, clap::Subcommand)]
pub enum CtlCommand {
    /// State, fault, pose, torques, law, Θ̂, cycle statistics, the current experiment.
    Status {
        /// Refresh once a second.
        #[arg(long)]
        watch: bool,
    },
    /// Drives to operation enabled; hold the measured pose.
    Enable,
    /// Ramp the torque to zero and disable the drives (from Holding).
    Disable,
    /// Brake any motion to rest and hold there.
    Hold,
    /// A quintic move from the held pose to X_M Y_M THETA_DEG.
    #[command(allow_negative_numbers = true)]
    MoveTo {
        #[arg(value_parser = finite_f64)]
        x_m: f64,
        #[arg(value_parser = finite_f64)]
        y_m: f64,
        #[arg(value_parser = finite_f64)]
        theta_deg: f64,
        /// Seconds, in [0.05, 60] (the range of trajectory.move_duration_s; default: the
        /// approach speeds of [realtime]).
        #[arg(long = "duration", value_name = "DURATION", value_parser = finite_f64)]
        duration_s: Option<f64>,
    },
    /// One experiment: approach, trajectory, back to Holding; recorded in its own folder.
    Run {
        #[arg(long, value_parser = law_values())]
        law: Option<String>,
        #[arg(long)]
        gains: Option<String>,
        #[arg(long)]
        cycles: Option<u32>,
        /// A TOML file with a [trajectory] section (default: the configuration's). `ctl`
        /// reads it and sends its text (at most 32 KiB); the daemon opens no path.
        #[arg(long)]
        trajectory: Option<PathBuf>,
    },
    /// Brake the motion to rest and hold (ends an experiment as `stopped`).
    Stop,
    /// Zero torque and drives disabled in the next period; Fault until fault-reset.
    Estop,
    /// Leave Fault, to Idle (never to motion).
    FaultReset,
    /// Bring a plate just outside the workspace box back in: reset, enable, hold, a slow
    /// move into the box, Holding. Without --confirm it only says what it would do.
    Recover {
        #[arg(long)]
        confirm: bool,
    },
    /// The recorded experiments.
    Runs,
}

/// The laws `ctl run --law` accepts: the names of the command line and the configuration.
const LAW_NAMES: [&str; 5] = [
    "pd",
    "computed-torque",
    "rise",
    "rise-adaptive",
    "rise-adaptive-torque",
];

/// [`LAW_NAMES`] with the help `--help` shows for each (as `run --law` shows them).
fn law_values() -> clap::builder::PossibleValuesParser {
    use clap::builder::PossibleValue;
    let help = [
        "Joint PD baseline",
        "Computed torque on the nominal model",
        "RISE feedback, eq. (8)",
        "RISE + adaptive feedforward, law (11) as the paper states it",
        "RISE + adaptive feedforward driven by the RISE torque (the spec's variant)",
    ];
    clap::builder::PossibleValuesParser::new(
        LAW_NAMES
            .iter()
            .zip(help)
            .map(|(name, help)| PossibleValue::new(*name).help(help)),
    )
}

/// A number that must be finite (`nan`, `inf` are refused by `ctl` itself, naming the
/// argument, rather than sent as JSON `null`).
fn finite_f64(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err("not a finite number".into()),
        Err(e) => Err(format!("not a number ({e})")),
    }
}

/// What kind of file `t` is, for a refusal.
fn file_kind(t: &std::fs::FileType) -> &'static str {
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// A trajectory file for `run --trajectory`, read as this user: `(name, text)`. Only a
/// regular file of at most [`MAX_TRAJECTORY_BYTES`] of UTF-8 text: a FIFO, a device or
/// a directory is refused before anything is read (opened with `O_NONBLOCK`, so a FIFO
/// without a writer does not block, and checked again with `fstat` once open).
pub fn read_trajectory(path: &Path) -> Result<(String, String), String> {
    let shown = path.display();
    let refuse_kind = |t: &std::fs::FileType| {
        format!(
            "{shown}: is {}, not a regular file: --trajectory takes a TOML file with a [trajectory] section",
            file_kind(t)
        )
    };
    let too_big = |n: u64| {
        format!(
            "{shown}: {n} bytes, above the {MAX_TRAJECTORY_BYTES}-byte limit of a trajectory file (a 64-waypoint trajectory is about 3 kB)"
        )
    };
    // Before opening: a device is not even opened.
    let meta = std::fs::metadata(path)
        .map_err(|e| format!("{shown}: cannot read the trajectory file: {e}"))?;
    if !meta.file_type().is_file() {
        return Err(refuse_kind(&meta.file_type()));
    }
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY | libc::O_CLOEXEC)
        .open(path)
        .map_err(|e| format!("{shown}: cannot open the trajectory file: {e}"))?;
    // Again on what was opened (the path may have been replaced in between).
    let meta = file
        .metadata()
        .map_err(|e| format!("{shown}: cannot read the trajectory file: {e}"))?;
    if !meta.file_type().is_file() {
        return Err(refuse_kind(&meta.file_type()));
    }
    if meta.len() > MAX_TRAJECTORY_BYTES as u64 {
        return Err(too_big(meta.len()));
    }
    let mut bytes = Vec::new();
    file.take(MAX_TRAJECTORY_BYTES as u64 + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("{shown}: cannot read the trajectory file: {e}"))?;
    if bytes.len() > MAX_TRAJECTORY_BYTES {
        return Err(too_big(bytes.len() as u64));
    }
    let text = String::from_utf8(bytes).map_err(|e| {
        format!(
            "{shown}: not UTF-8 text (byte {}): a trajectory file is TOML",
            e.utf8_error().valid_up_to()
        )
    })?;
    let name = path
        .file_name()
        .map(|n| {
            n.to_string_lossy()
                .chars()
                .map(|c| if c.is_control() { '?' } else { c })
                .collect()
        })
        .unwrap_or_else(|| "trajectory.toml".to_owned());
    Ok((name, text))
}

impl CtlCommand {
    /// The request object; `run --trajectory FILE` reads the file (its text goes in the
    /// request). `Err` names the file or the argument, and nothing is sent.
    pub fn request(&self) -> Result<Value, String> {
        let simple = |cmd: &str| json!({"v": PROTOCOL_VERSION, "cmd": cmd});
        Ok(match self {
            CtlCommand::Status { .. } => simple("status"),
            CtlCommand::Enable => simple("enable"),
            CtlCommand::Disable => simple("disable"),
            CtlCommand::Hold => simple("hold"),
            CtlCommand::Stop => simple("stop"),
            CtlCommand::Estop => simple("estop"),
            CtlCommand::FaultReset => simple("fault-reset"),
            CtlCommand::Runs => simple("runs"),
            CtlCommand::Recover { confirm } => {
                let mut r = simple("recover");
                if *confirm {
                    r["confirm"] = json!(true);
                }
                r
            }
            CtlCommand::MoveTo {
                x_m,
                y_m,
                theta_deg,
                duration_s,
            } => {
                let mut r = json!({"v": PROTOCOL_VERSION, "cmd": "move-to", "x_m": x_m, "y_m": y_m, "theta_deg": theta_deg});
                if let Some(d) = duration_s {
                    r["duration_s"] = json!(d);
                }
                r
            }
            CtlCommand::Run {
                law,
                gains,
                cycles,
                trajectory,
            } => {
                let mut r = simple("run");
                if let Some(l) = law {
                    r["law"] = json!(l);
                }
                if let Some(g) = gains {
                    r["gains"] = json!(g);
                }
                if let Some(c) = cycles {
                    r["cycles"] = json!(c);
                }
                if let Some(path) = trajectory {
                    let (name, text) = read_trajectory(path)?;
                    r["trajectory_toml"] = json!(text);
                    r["trajectory_name"] = json!(name);
                    let encoded = serde_json::to_vec(&r).map_or(0, |v| v.len());
                    if encoded > MAX_LINE_BYTES {
                        return Err(format!(
                            "{}: {encoded} bytes once encoded in the request, above the protocol's {MAX_LINE_BYTES}-byte line",
                            path.display()
                        ));
                    }
                }
                r
            }
        })
    }
}

/// Why a request got no answer.
#[derive(Debug)]
pub struct NoDaemon(pub String);

/// One request, one reply.
pub fn request(socket: &Path, request: &Value) -> Result<Value, NoDaemon> {
    let mut stream = UnixStream::connect(socket).map_err(|e| {
        NoDaemon(match e.kind() {
            io::ErrorKind::PermissionDenied => format!(
                "permission denied on {}: only root and members of group `dualv` may command the robot ({e})",
                socket.display()
            ),
            io::ErrorKind::NotFound | io::ErrorKind::ConnectionRefused => format!(
                "no dualvd is listening on {} ({e}); is the service running? (systemctl status dualvd)",
                socket.display()
            ),
            _ => format!("cannot connect to {}: {e}", socket.display()),
        })
    })?;
    let _ = stream.set_read_timeout(Some(Duration::from_secs(60)));
    let mut line = serde_json::to_vec(request).unwrap_or_default();
    line.push(b'\n');
    stream
        .write_all(&line)
        .map_err(|e| NoDaemon(format!("cannot send to {}: {e}", socket.display())))?;
    let mut reply = String::new();
    BufReader::new(&stream)
        .read_line(&mut reply)
        .map_err(|e| NoDaemon(format!("no answer from {}: {e}", socket.display())))?;
    if reply.is_empty() {
        return Err(NoDaemon(format!(
            "{} closed the connection without an answer",
            socket.display()
        )));
    }
    serde_json::from_str(&reply)
        .map_err(|e| NoDaemon(format!("unreadable answer from {}: {e}", socket.display())))
}

fn num(v: &Value, digits: usize) -> String {
    v.as_f64()
        .map_or_else(|| "-".to_owned(), |x| format!("{x:.digits$}"))
}

fn pose_text(p: &Value) -> String {
    if p.is_null() {
        return "-".into();
    }
    format!(
        "x {} mm  y {} mm  θ {}°",
        num(&(p["x_m"].as_f64().unwrap_or(f64::NAN) * 1e3).into(), 3),
        num(&(p["y_m"].as_f64().unwrap_or(f64::NAN) * 1e3).into(), 3),
        num(&p["theta_deg"], 3)
    )
}

/// The `status` object as text.
pub fn status_text(s: &Value) -> String {
    let mut out = String::new();
    let mut line = |k: &str, v: String| out.push_str(&format!("{k:<11}{v}\n"));
    state_lines(s, &mut line);
    motion_lines(s, &mut line);
    loop_lines(s, &mut line);
    recording_lines(s, &mut line);
    out
}

/// The mode (with its phase, shutting down, recovering) and the fault.
fn state_lines(s: &Value, line: &mut impl FnMut(&str, String)) {
    let state = s["state"].as_str().unwrap_or("?");
    let phase = s["phase"]
        .as_str()
        .map(|p| format!(" ({p})"))
        .unwrap_or_default();
    line(
        "state",
        format!(
            "{state}{phase}{}",
            if s["shutting_down"] == true {
                "  [shutting down]"
            } else {
                ""
            }
        ) + if s["recovering"] == true {
            "  [recovering: the workspace check accepts the corridor into the box]"
        } else {
            ""
        },
    );
    line(
        "fault",
        match &s["fault"] {
            Value::Null => "none".into(),
            f => {
                format!(
                    "{} (code {}, cycle {}); `dualvd ctl fault-reset` to go Idle",
                    f["reason"].as_str().unwrap_or("?"),
                    f["code"],
                    f["cycle"]
                ) + &f["detail"]
                    .as_str()
                    .filter(|d| *d != f["reason"].as_str().unwrap_or(""))
                    .map(|d| format!("\n{:<11}{d}", ""))
                    .unwrap_or_default()
            }
        },
    );
}

/// Pose, desired pose, tracking error, torque, the law and the experiment in progress.
fn motion_lines(s: &Value, line: &mut impl FnMut(&str, String)) {
    line("pose", pose_text(&s["pose"]));
    line("desired", pose_text(&s["desired_pose"]));
    if !s["tracking_error"].is_null() {
        line(
            "error",
            format!(
                "exy {} mm  eθ {}°",
                num(&s["tracking_error"]["exy_mm"], 4),
                num(&s["tracking_error"]["etheta_deg"], 4)
            ),
        );
    }
    let tau: Vec<String> = s["torque_nm"]
        .as_array()
        .map(|a| a.iter().map(|v| num(v, 4)).collect())
        .unwrap_or_default();
    line("torque", format!("[{}] N·m", tau.join(", ")));
    line(
        "law",
        format!(
            "{}, gains {}, Θ̂ m {} kg, I {} kg·m²",
            s["law"].as_str().unwrap_or("?"),
            s["gains"].as_str().unwrap_or("?"),
            num(&s["theta_hat"]["m_tp_kg"], 4),
            num(&s["theta_hat"]["i_tp_kgm2"], 6)
        ),
    );
    line(
        "experiment",
        match &s["experiment"] {
            Value::Null => "none".into(),
            e => format!(
                "{} ({} / {} s)",
                e["name"].as_str().unwrap_or("?"),
                num(&e["elapsed_s"], 1),
                num(&e["duration_s"], 1)
            ),
        },
    );
}

/// The control loop's counters and the target box with its stable region.
fn loop_lines(s: &Value, line: &mut impl FnMut(&str, String)) {
    let c = &s["cycle_stats"];
    line(
        "cycles",
        format!(
            "{} ({} s), overruns {}, wake-up max {} µs, compute max {} µs, telemetry dropped {}",
            s["cycle"],
            num(&s["t_s"], 1),
            c["overruns"],
            num(&c["wake_latency_max_us"], 0),
            num(&c["compute_max_us"], 0),
            c["telemetry_dropped"]
        ),
    );
    let t = &s["targets"];
    if t.is_object() {
        let r = |k: &str, digits: usize| {
            format!(
                "[{}, {}]",
                num(&t["box"][k][0], digits),
                num(&t["box"][k][1], digits)
            )
        };
        line(
            "targets",
            format!(
                "x {} mm, y {} mm, θ {}° (the box shrunk by {} mm, {} mm, {}°)",
                r("x_mm", 2),
                r("y_mm", 2),
                r("theta_deg", 2),
                num(&t["margin"]["x_mm"], 2),
                num(&t["margin"]["y_mm"], 2),
                num(&t["margin"]["theta_deg"], 2)
            ),
        );
        let g = &t["stable_region"];
        line(
            "stable",
            format!(
                "gains {} ({} loop) at {} Hz: {}",
                g["gains"].as_str().unwrap_or("?"),
                g["loop"].as_str().unwrap_or("?"),
                num(&g["rate_hz"], 0),
                g["text"].as_str().unwrap_or("?")
            ),
        );
    }
}

/// The plant, the recording's problems and the last experiment's outcome.
fn recording_lines(s: &Value, line: &mut impl FnMut(&str, String)) {
    line("plant", s["plant"].as_str().unwrap_or("?").to_owned());
    let rec = &s["recording"];
    if let Some(problems) = rec["problems"].as_array().filter(|p| !p.is_empty()) {
        for p in problems {
            line("RECORDING", p.as_str().unwrap_or("?").to_owned());
        }
    }
    if let Some(name) = rec["last_experiment"]["name"].as_str() {
        line(
            "last run",
            format!(
                "{name}: {}",
                rec["last_experiment"]["outcome"].as_str().unwrap_or("?")
            ),
        );
    }
}

fn runs_text(runs: &Value) -> String {
    let Some(list) = runs.as_array().filter(|l| !l.is_empty()) else {
        return "no experiments recorded yet\n".into();
    };
    let mut out = format!(
        "{:<52} {:<16} {:>9} {:>12} {:>14} {:>12}\n",
        "experiment", "outcome", "run s", "RMS_exy mm", "RMS_eθ deg", "E N·m"
    );
    for r in list {
        // docs/service.md: the motion's end, recording-failed, interrupted, in-progress
        // (metrics.json not committed yet) or no-metrics.
        let outcome = r["outcome"].as_str().unwrap_or("?").to_owned();
        out.push_str(&format!(
            "{:<52} {:<16} {:>9} {:>12} {:>14} {:>12}\n",
            r["name"].as_str().unwrap_or("?"),
            outcome,
            num(&r["duration_s"], 1),
            num(&r["rms_exy_mm"], 4),
            num(&r["rms_etheta_deg"], 4),
            num(&r["energy_nm"], 1)
        ));
    }
    out
}

fn human(reply: &Value) -> String {
    let cmd = reply["cmd"].as_str().unwrap_or("?");
    match cmd {
        "status" => status_text(&reply["status"]),
        "runs" => runs_text(&reply["runs"]),
        _ => {
            let mut s = format!(
                "{cmd}: ok, state {}",
                reply["state"].as_str().unwrap_or("?")
            );
            if let Some(m) = reply["message"].as_str() {
                s.push_str(&format!(" ({m})"));
            }
            if let (Some(q), Some(t)) = (
                reply["queued_at_cycle"].as_u64(),
                reply["taken_at_cycle"].as_u64(),
            ) {
                s.push_str(&format!(
                    "; taken by the control loop at cycle {t} (queued at {q})"
                ));
            }
            if let Some(e) = reply["experiment"].as_str() {
                s.push_str(&format!(
                    "\nexperiment {e} ({} s) in {}",
                    num(&reply["duration_s"], 1),
                    reply["path"].as_str().unwrap_or("?")
                ));
            }
            s.push('\n');
            s
        }
    }
}

/// Exit status of a refusal: `unavailable` is "no daemon" (1), the rest 2.
fn refusal_status(reply: &Value) -> u8 {
    if reply["error"] == "unavailable" {
        EXIT_NO_DAEMON
    } else {
        EXIT_REFUSED
    }
}

/// A diagnostic line on stderr (never a panic, even with stderr closed).
fn say(message: std::fmt::Arguments) {
    let _ = writeln!(io::stderr(), "dualvd ctl: {message}");
}

/// What one reply prints on stdout (`Err`: stdout is closed or broken).
fn show(reply: &Value, json_output: bool, watch: bool) -> io::Result<()> {
    let mut out = io::stdout().lock();
    if json_output {
        writeln!(out, "{reply}")?;
    } else if reply["ok"] == true {
        if watch {
            // Clear the screen and go home, as `watch` does.
            write!(out, "\x1b[2J\x1b[H")?;
        }
        write!(out, "{}", human(reply))?;
    }
    out.flush()
}

/// Run one `dualvd ctl` invocation; returns the exit status.
pub fn run(socket: &Path, json_output: bool, command: &CtlCommand) -> u8 {
    let request_value = match command.request() {
        Ok(v) => v,
        Err(message) => {
            say(format_args!("{message}"));
            return EXIT_REFUSED;
        }
    };
    let watch = matches!(command, CtlCommand::Status { watch: true });
    loop {
        let reply = match request(socket, &request_value) {
            Ok(r) => r,
            Err(NoDaemon(message)) => {
                say(format_args!("{message}"));
                return EXIT_NO_DAEMON;
            }
        };
        let ok = reply["ok"] == true;
        if !ok && !json_output {
            say(format_args!(
                "{} {}: {}",
                reply["cmd"].as_str().unwrap_or("?"),
                reply["error"].as_str().unwrap_or("error"),
                reply["message"].as_str().unwrap_or("?")
            ));
        }
        let status = if ok { EXIT_OK } else { refusal_status(&reply) };
        if let Err(e) = show(&reply, json_output, watch) {
            // `| head` closed the pipe: nobody reads on; the command itself was answered.
            if e.kind() != io::ErrorKind::BrokenPipe {
                say(format_args!("cannot write the reply: {e}"));
            }
            return status;
        }
        if !ok || !watch {
            return status;
        }
        std::thread::sleep(Duration::from_secs(1));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(tag: &str) -> PathBuf {
        dualv_testkit::fs::fresh_dir("ctl", tag)
    }

    #[test]
    fn ctl_run_accepts_exactly_the_laws_of_the_controller() {
        let names: Vec<&str> = dualv_controller::LawKind::ALL
            .iter()
            .map(|l| l.name())
            .collect();
        assert_eq!(names, LAW_NAMES);
    }

    #[test]
    fn only_a_small_regular_file_is_read_as_a_trajectory() {
        let d = tmpdir("traj");
        let ok = d.join("short.toml");
        std::fs::write(&ok, "[trajectory]\n").expect("file");
        let (name, text) = read_trajectory(&ok).expect("regular file");
        assert_eq!(
            (name.as_str(), text.as_str()),
            ("short.toml", "[trajectory]\n")
        );
        let fifo = d.join("t.fifo");
        let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).expect("path");
        // SAFETY: a valid C string.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let big = d.join("big.toml");
        std::fs::write(&big, vec![b'#'; MAX_TRAJECTORY_BYTES + 1]).expect("file");
        for (path, words) in [
            (fifo.as_path(), "a FIFO"),
            (Path::new("/dev/zero"), "a character device"),
            (d.as_path(), "a directory"),
            (big.as_path(), "limit"),
        ] {
            let e = read_trajectory(path).expect_err("refused");
            assert!(
                e.starts_with(&path.display().to_string()) && e.contains(words),
                "{e}"
            );
        }
        let request = CtlCommand::Run {
            law: None,
            gains: None,
            cycles: None,
            trajectory: Some(ok.clone()),
        }
        .request()
        .expect("request");
        assert_eq!(request["trajectory_toml"], "[trajectory]\n");
        assert_eq!(request["trajectory_name"], "short.toml");
        assert!(request.get("trajectory").is_none(), "no path is sent");
        let _ = std::fs::remove_dir_all(&d);
    }
}
