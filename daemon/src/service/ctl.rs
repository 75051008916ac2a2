//! `dualvd ctl`: the client of the control socket. Human-readable output by default,
//! `--json` prints the daemon's reply object on one line. Exit status: 0 done, 2 refused
//! (or a bad request), 1 no daemon (not running, no permission, no answer).

use std::io::{self, BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::{Value, json};

use super::protocol::PROTOCOL_VERSION;

/// Exit status: success.
pub const EXIT_OK: u8 = 0;
/// Exit status: no daemon to talk to.
pub const EXIT_NO_DAEMON: u8 = 1;
/// Exit status: the daemon refused the command.
pub const EXIT_REFUSED: u8 = 2;

/// A request to send.
#[derive(Debug, Clone, PartialEq)]
pub enum CtlCommand {
    Status {
        watch: bool,
    },
    Enable,
    Disable,
    Hold,
    MoveTo {
        x_m: f64,
        y_m: f64,
        theta_deg: f64,
        duration_s: Option<f64>,
    },
    Run {
        law: Option<String>,
        gains: Option<String>,
        cycles: Option<u32>,
        trajectory: Option<PathBuf>,
    },
    Stop,
    Estop,
    FaultReset,
    Runs,
}

impl CtlCommand {
    /// The request object (a relative trajectory path is made absolute: the daemon does
    /// not share the client's working directory).
    pub fn request(&self) -> Value {
        let simple = |cmd: &str| json!({"v": PROTOCOL_VERSION, "cmd": cmd});
        match self {
            CtlCommand::Status { .. } => simple("status"),
            CtlCommand::Enable => simple("enable"),
            CtlCommand::Disable => simple("disable"),
            CtlCommand::Hold => simple("hold"),
            CtlCommand::Stop => simple("stop"),
            CtlCommand::Estop => simple("estop"),
            CtlCommand::FaultReset => simple("fault-reset"),
            CtlCommand::Runs => simple("runs"),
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
                if let Some(t) = trajectory {
                    let abs = std::path::absolute(t).unwrap_or_else(|_| t.clone());
                    r["trajectory"] = json!(abs.display().to_string());
                }
                r
            }
        }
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
        ),
    );
    line(
        "fault",
        match &s["fault"] {
            Value::Null => "none".into(),
            f => format!(
                "{} (code {}, cycle {}); `dualvd ctl fault-reset` to go Idle",
                f["reason"].as_str().unwrap_or("?"),
                f["code"],
                f["cycle"]
            ),
        },
    );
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
    out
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

/// Run one `dualvd ctl` invocation; returns the exit status.
pub fn run(socket: &Path, json_output: bool, command: &CtlCommand) -> u8 {
    let request_value = command.request();
    let watch = matches!(command, CtlCommand::Status { watch: true });
    loop {
        let reply = match request(socket, &request_value) {
            Ok(r) => r,
            Err(NoDaemon(message)) => {
                eprintln!("dualvd ctl: {message}");
                return EXIT_NO_DAEMON;
            }
        };
        let ok = reply["ok"] == true;
        if json_output {
            println!("{reply}");
        } else if ok {
            if watch {
                // Clear the screen and go home, as `watch` does.
                print!("\x1b[2J\x1b[H");
            }
            print!("{}", human(&reply));
        } else {
            eprintln!(
                "dualvd ctl: {} {}: {}",
                reply["cmd"].as_str().unwrap_or("?"),
                reply["error"].as_str().unwrap_or("error"),
                reply["message"].as_str().unwrap_or("?")
            );
        }
        let _ = io::stdout().flush();
        if !ok {
            return if reply["error"] == "unavailable" {
                EXIT_NO_DAEMON
            } else {
                EXIT_REFUSED
            };
        }
        if !watch {
            return EXIT_OK;
        }
        std::thread::sleep(Duration::from_secs(1));
    }
}
