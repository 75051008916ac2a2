//! `dualvd serve --drive mock` against hostile and broken clients (issue 18, items 1, 2
//! and 6): an estop gets through 16 idle and 64 slow connections and a client validating
//! the largest legal trajectory, and is taken within one period (asserted on the cycle
//! numbers and the telemetry, not on wall time); connections without a whole request are
//! closed by the total deadline; a command whose client has gone is not executed; `ctl`
//! reads trajectory files itself and refuses special files before sending anything; the
//! daemon refuses trajectory paths and never quotes the text it was sent; the protocol is
//! strict (duplicate keys, non-finite numbers, one `--duration` range, a second serve
//! named by its `--state-dir`, `status --watch | head` quiet).

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

mod serve_harness;
use serve_harness::{Daemon, col, raw};

/// Hang guard of every wait below (not a timing assertion).
const HANG_GUARD: Duration = Duration::from_secs(60);

/// The largest trajectory `run` accepts: 64 sequence entries (the service's
/// `plan::MAX_WAYPOINTS`), 63 moves making one cycle of just under 600 s (the
/// configuration's `MAX_CYCLE_S`; `check-config` samples the whole cycle every
/// millisecond), on a 20 mm circle with θ swinging ±5°.
fn largest_trajectory() -> String {
    let moves = 63;
    let mut text = format!(
        "[trajectory]\nmove_duration_s = {}\ncycles = 1\nsequence = [",
        599.99 / f64::from(moves)
    );
    let names: Vec<String> = (0..moves).map(|k| format!("\"W{k}\"")).collect();
    text.push_str(&names.join(", "));
    text.push_str(", \"W0\"]\n\n[trajectory.waypoints]\n");
    for k in 0..moves {
        let a = f64::from(k) * std::f64::consts::TAU / f64::from(moves);
        text.push_str(&format!(
            "W{k} = [{:.6}, {:.6}, {:.4}]\n",
            0.02 * a.cos(),
            0.02 * a.sin(),
            5.0 * (2.0 * a).sin()
        ));
    }
    text
}

fn run_request(text: &str, name: &str) -> Vec<u8> {
    let mut line = serde_json::to_vec(&json!({
        "v": 1, "cmd": "run", "trajectory_toml": text, "trajectory_name": name,
    }))
    .expect("json");
    line.push(b'\n');
    line
}

/// One request line on a fresh connection; the reply and how long it took.
fn timed(socket: &Path, line: &[u8]) -> (Value, Duration) {
    let t0 = Instant::now();
    let mut s = UnixStream::connect(socket).expect("connect");
    s.set_read_timeout(Some(HANG_GUARD)).expect("timeout");
    s.write_all(line).expect("write");
    let mut reply = String::new();
    BufReader::new(&s).read_line(&mut reply).expect("reply");
    let v = serde_json::from_str(&reply).unwrap_or_else(|e| panic!("{e}: {reply:?}"));
    (v, t0.elapsed())
}

fn enable(d: &Daemon) {
    let (code, _, text) = d.ctl(&["enable"]);
    assert_eq!(code, 0, "{text}");
    d.wait_state("holding", 60);
}

fn runs_folders(d: &Daemon) -> usize {
    std::fs::read_dir(d.state.join("runs")).map_or(0, |r| r.count())
}

#[test]
fn estop_gets_through_80_hostile_clients_and_the_largest_validation_within_one_period() {
    let mut d = Daemon::start("hostile-estop", &[]);
    enable(&d);

    // 16 connections that send nothing, 64 that send one byte a second, never a newline.
    let idle: Vec<UnixStream> = (0..16)
        .map(|_| UnixStream::connect(&d.socket).expect("idle client"))
        .collect();
    let slow: Vec<UnixStream> = (0..64)
        .map(|_| {
            let s = UnixStream::connect(&d.socket).expect("slow client");
            s.set_nonblocking(true).expect("nonblocking");
            s
        })
        .collect();
    let dripping = Arc::new(AtomicBool::new(true));
    let drip = {
        let dripping = Arc::clone(&dripping);
        std::thread::spawn(move || {
            let mut slow = slow;
            while dripping.load(Ordering::Acquire) {
                for s in &mut slow {
                    let _ = s.write(b" ");
                }
                std::thread::sleep(Duration::from_secs(1));
            }
        })
    };
    // A client validating the largest legal trajectory (seconds of work for the worker).
    let traj = largest_trajectory();
    let runner = {
        let socket = d.socket.clone();
        let line = run_request(&traj, "largest.toml");
        std::thread::spawn(move || {
            let (reply, took) = timed(&socket, &line);
            (reply, took, Instant::now())
        })
    };
    std::thread::sleep(Duration::from_millis(300));

    let (reply, latency) = timed(&d.socket, b"{\"v\":1,\"cmd\":\"estop\"}\n");
    let answered = Instant::now();
    let s = d.status();
    assert_eq!(reply["ok"], true, "estop answered: {reply}");
    assert_eq!(reply["state"], "fault", "{reply}");
    let queued = reply["queued_at_cycle"].as_u64().expect("queued");
    let taken = reply["taken_at_cycle"].as_u64().expect("taken");
    assert!(
        taken >= queued && taken - queued <= 1,
        "estop taken within one period: queued at {queued}, taken at {taken}"
    );
    let open = s["socket"]["connections"].as_u64().expect("connections");
    assert!(open >= 81, "the 80 hostile clients were connected: {s}");
    eprintln!(
        "estop under 80 hostile clients + validation: reply {:.2} ms, taken {} period(s) after the request line",
        latency.as_secs_f64() * 1e3,
        taken - queued
    );
    // The validation was still going: its run, sent before the estop, is dropped.
    let (run_reply, run_took, run_done) = runner.join().expect("runner");
    assert!(
        run_done > answered,
        "the run's validation ({run_took:?}) ended before the estop: not the case under test"
    );
    assert_eq!(run_reply["ok"], false, "{run_reply}");
    let m = run_reply["message"].as_str().expect("message");
    assert!(m.contains("dropped"), "superseded by the estop: {m}");
    eprintln!(
        "validation of the largest legal trajectory: {:.2} s (request to reply)",
        run_took.as_secs_f64()
    );
    let s = d.status();
    assert_eq!(s["state"], "fault");
    assert_eq!(s["fault"]["code"], 9);
    assert_eq!(s["stop_line"]["estop"]["cycle"], taken);
    assert_eq!(runs_folders(&d), 0, "no experiment was created");

    dripping.store(false, Ordering::Release);
    drip.join().expect("drip");
    drop(idle);
    d.terminate_cleanly();
    // The telemetry: the first estop row is the period that took it, torque zero.
    let (rows, header, cycle, fault, state) = d.rolling_log();
    let first = rows
        .iter()
        .find(|r| r[fault] as u8 == 9)
        .expect("an estop row");
    assert_eq!(
        first[cycle] as u64, taken,
        "the estop is in the period that took it"
    );
    assert_eq!(first[state] as u8, 7, "Fault in that period");
    for i in 1..=4 {
        assert_eq!(first[col(&header, &format!("tau{i}_nm"))], 0.0);
    }
}

/// Waits until the daemon closes `s`; how long after `t0` (or `None` at the hang guard),
/// what it said, and how the connection ended (end of stream, or the read error: so that
/// a failure says what happened). `drip`: one byte a second meanwhile.
fn closed_after(mut s: UnixStream, t0: Instant, mut drip: bool) -> (Option<Duration>, String) {
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let mut got = Vec::new();
    let mut last_drip = Instant::now();
    let said = |got: &[u8], how: &str| format!("{}[{how}]", String::from_utf8_lossy(got));
    while t0.elapsed() < HANG_GUARD {
        if drip && last_drip.elapsed() >= Duration::from_secs(1) {
            last_drip = Instant::now();
            // Refused once the daemon has closed: what it said is read below.
            drip = s.write_all(b" ").is_ok();
        }
        let mut buf = [0u8; 512];
        match s.read(&mut buf) {
            Ok(0) => return (Some(t0.elapsed()), said(&got, "end of stream")),
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::TimedOut
                        | std::io::ErrorKind::Interrupted
                ) => {}
            Err(e) => {
                let how = format!("read error after {:.2} s: {e}", t0.elapsed().as_secs_f64());
                return (Some(t0.elapsed()), said(&got, &how));
            }
        }
    }
    (None, said(&got, "hang guard"))
}

#[test]
fn connections_without_a_whole_request_are_closed_by_the_total_deadline() {
    let d = Daemon::start("hostile-deadline", &[]);
    let t0 = Instant::now();
    let dripper = UnixStream::connect(&d.socket).expect("connect");
    let dripper = std::thread::spawn(move || closed_after(dripper, t0, true));
    let idle = UnixStream::connect(&d.socket).expect("connect");
    let (idle_closed, idle_said) = closed_after(idle, t0, false);
    let (drip_closed, drip_said) = dripper.join().expect("dripper");
    let drip_closed = drip_closed.expect("a one-byte-a-second client is closed");
    let idle_closed = idle_closed.expect("an idle client is closed");
    eprintln!(
        "closed by the deadline after {:.2} s (one byte a second) and {:.2} s (idle)",
        drip_closed.as_secs_f64(),
        idle_closed.as_secs_f64()
    );
    let closed_by_the_deadline = |said: &str| said.contains("no complete request line within 5 s");
    if !closed_by_the_deadline(&idle_said) || !closed_by_the_deadline(&drip_said) {
        // Say everything: what each client saw and what the daemon logged.
        let mut d = d;
        let socket = d
            .try_status()
            .map_or_else(|| "no answer".into(), |s| s["socket"].to_string());
        let out = d.terminate();
        panic!(
            "idle client after {idle_closed:?}: {idle_said}\none-byte-a-second client after {drip_closed:?}: {drip_said}\nthe socket's counters then: {socket}\ndaemon's log:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // A client that asks in time is answered, and may ask again after its reply.
    let mut s = UnixStream::connect(&d.socket).expect("connect");
    let mut r = BufReader::new(s.try_clone().expect("clone"));
    for _ in 0..2 {
        s.write_all(b"{\"v\":1,\"cmd\":\"status\"}\n")
            .expect("write");
        let mut line = String::new();
        r.read_line(&mut line).expect("reply");
        assert!(line.contains("\"ok\":true"), "{line}");
    }
    let st = d.status();
    assert!(
        st["socket"]["closed_by_deadline"].as_u64().expect("count") >= 2,
        "{st}"
    );
}

#[test]
fn a_command_whose_client_has_gone_is_not_executed() {
    let mut d = Daemon::start("hostile-gone", &[]);
    enable(&d);
    let before = d.status();
    // A run that takes the worker seconds to validate; its `ctl` is killed meanwhile.
    let file = d.dir.join("largest.toml");
    std::fs::write(&file, largest_trajectory()).expect("file");
    let mut ctl = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .args(["ctl", "--socket"])
        .arg(&d.socket)
        .args(["run", "--trajectory"])
        .arg(&file)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("ctl");
    std::thread::sleep(Duration::from_millis(500));
    ctl.kill().expect("kill ctl");
    let _ = ctl.wait();
    // Commands are validated one at a time: once this `enable` (a no-op while holding)
    // is answered, the run's validation is over.
    let _ = d.ctl(&["enable"]);
    let (code, reply, text) = d.ctl(&["runs"]);
    assert_eq!(code, 0, "{text}");
    assert_eq!(reply["runs"], json!([]), "no experiment: {reply}");
    assert_eq!(runs_folders(&d), 0, "no experiment folder");
    let s = d.status();
    assert_eq!(s["state"], "holding", "{s}");
    assert_eq!(
        s["last_command"]["seq"], before["last_command"]["seq"],
        "nothing reached the control thread"
    );
    assert_eq!(s["desired_pose"], before["desired_pose"], "nothing moved");
    assert!(
        s["socket"]["cancelled_by_hangup"].as_u64().expect("count") >= 1,
        "{s}"
    );
    let out = d.terminate();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("dropped `run`"), "logged once: {log}");
}

/// `ctl run --trajectory FILE` against a socket that only counts connections.
fn ctl_against_a_silent_socket(dir: &Path, file: &Path) -> (i32, String, bool) {
    let socket = dir.join("silent.sock");
    let _ = std::fs::remove_file(&socket);
    let listener = UnixListener::bind(&socket).expect("bind");
    listener.set_nonblocking(true).expect("nonblocking");
    let mut child = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .args(["ctl", "--socket"])
        .arg(&socket)
        .args(["run", "--trajectory"])
        .arg(file)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("ctl");
    let t0 = Instant::now();
    let mut connected = false;
    let status = loop {
        connected |= listener.accept().is_ok();
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        if t0.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            break child.wait().expect("wait");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    connected |= listener.accept().is_ok();
    let mut err = String::new();
    let _ = child
        .stderr
        .take()
        .expect("stderr")
        .read_to_string(&mut err);
    (status.code().unwrap_or(-1), err, connected)
}

#[test]
fn ctl_reads_trajectory_files_itself_and_the_daemon_opens_no_path() {
    let dir = std::env::temp_dir().join(format!("dualv-hostile-files-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let fifo = dir.join("t.fifo");
    let c = std::ffi::CString::new(fifo.as_os_str().as_encoded_bytes()).expect("path");
    // SAFETY: a valid C string.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let big = dir.join("big.toml");
    std::fs::write(&big, vec![b'#'; 40 * 1024]).expect("file");
    for (file, words) in [
        (fifo.as_path(), "a FIFO"),
        (Path::new("/dev/zero"), "a character device"),
        (dir.as_path(), "a directory"),
        (big.as_path(), "32768-byte limit"),
    ] {
        let (code, err, connected) = ctl_against_a_silent_socket(&dir, file);
        assert_eq!(code, 2, "{}: {err}", file.display());
        assert!(
            err.contains(&file.display().to_string()) && err.contains(words),
            "names the file and why: {err}"
        );
        assert!(!connected, "{}: nothing was sent", file.display());
    }

    let d = Daemon::start("hostile-files", &[]);
    enable(&d);
    let r = raw(
        &d.socket,
        b"{\"v\":1,\"cmd\":\"run\",\"trajectory\":\"/etc/passwd\"}\n",
    )
    .expect("reply");
    assert_eq!(r["error"], "bad-request", "{r}");
    assert_eq!(r["cmd"], "run");
    assert!(
        r["message"]
            .as_str()
            .expect("message")
            .contains("trajectory_toml"),
        "says to send the content: {r}"
    );
    // A file whose first line is no TOML (a password hash): refused by position only.
    let secret = dir.join("secret.toml");
    let first_line = "root:$6$saltsalt$Qx9hashhashhash:19000:0:99999:7:::";
    std::fs::write(&secret, format!("{first_line}\n")).expect("file");
    let (code, reply, text) = d.ctl(&["run", "--trajectory", secret.to_str().expect("utf8")]);
    assert_eq!(code, 2, "{text}");
    let m = reply["message"].as_str().expect("message");
    assert!(m.starts_with("secret.toml:1:"), "file:line:col: {m}");
    assert!(m.contains("TOML syntax error"), "{m}");
    for part in ["$6$", "saltsalt", "root:", "hashhash", "19000"] {
        assert!(
            !text.contains(part),
            "the refusal quotes the file ({part}): {text}"
        );
    }
    // The file's text is what the experiment records.
    let short = dir.join("short.toml");
    std::fs::write(
        &short,
        "[trajectory]\nmove_duration_s = 0.5\ncycles = 1\nsequence = [\"O\", \"A\", \"O\"]\n\n[trajectory.waypoints]\nO = [0.0, 0.0, 0.0]\nA = [0.01, 0.02, 5.0]\n",
    )
    .expect("file");
    let (code, reply, text) = d.ctl(&["run", "--trajectory", short.to_str().expect("utf8")]);
    assert_eq!(code, 0, "{text}");
    let folder = Path::new(reply["path"].as_str().expect("path")).to_path_buf();
    assert_eq!(
        std::fs::read(folder.join("trajectory.toml")).expect("recorded"),
        std::fs::read(&short).expect("file")
    );
    let command: Value =
        serde_json::from_slice(&std::fs::read(folder.join("command.json")).expect("command"))
            .expect("json");
    assert_eq!(command["trajectory_file"], "short.toml", "{command}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_protocol_is_strict() {
    let d = Daemon::start("hostile-strict", &[]);
    enable(&d);
    let hold = d.status()["desired_pose"].clone();

    // Duplicate keys: a bad request, not the last one winning.
    let r = raw(
        &d.socket,
        b"{\"v\":1,\"cmd\":\"status\",\"cmd\":\"estop\"}\n",
    )
    .expect("reply");
    assert_eq!(r["error"], "bad-request", "{r}");
    let s = d.status();
    assert_eq!(s["state"], "holding", "no estop: {s}");
    assert_eq!(s["stop_line"]["estop"]["seq"], 0, "{s}");
    // A bad request names its command.
    let r = raw(
        &d.socket,
        b"{\"v\":1,\"cmd\":\"move-to\",\"x_m\":\"a\",\"y_m\":0,\"theta_deg\":0}\n",
    )
    .expect("reply");
    assert_eq!(
        (&r["error"], &r["cmd"]),
        (&json!("bad-request"), &json!("move-to"))
    );

    // Non-finite numbers: refused by ctl, naming the argument.
    for (args, name) in [
        (&["move-to", "nan", "0", "0"][..], "X_M"),
        (&["move-to", "0", "inf", "0"], "Y_M"),
        (
            &["move-to", "0", "0", "0", "--duration", "nan"],
            "--duration",
        ),
    ] {
        let (code, _, text) = d.ctl(args);
        assert_eq!(code, 2, "{text}");
        assert!(
            text.contains(name) && text.contains("not a finite number"),
            "{args:?}: {text}"
        );
        assert!(!text.contains("invalid type"), "{text}");
    }
    // One range for --duration: the check, its message and the help.
    for bad in ["0.01", "100"] {
        let (code, reply, text) = d.ctl(&["move-to", "0", "0", "0", "--duration", bad]);
        assert_eq!(code, 2, "{text}");
        let m = reply["message"].as_str().expect("message");
        assert!(m.contains("--duration must be in [0.05, 60] s"), "{m}");
        assert!(!m.contains("trajectory.move_duration_s"), "{m}");
    }
    let help = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .args(["ctl", "move-to", "--help"])
        .output()
        .expect("help");
    assert!(
        String::from_utf8_lossy(&help.stdout).contains("[0.05, 60]"),
        "{}",
        String::from_utf8_lossy(&help.stdout)
    );
    let to = |k: &str| hold[k].as_f64().expect("pose").to_string();
    let (x, y, t) = (to("x_m"), to("y_m"), to("theta_deg"));
    let (code, _, text) = d.ctl(&["move-to", &x, &y, &t, "--duration", "0.05"]);
    assert_eq!(code, 0, "the lower end is accepted: {text}");
    d.wait_state("holding", 60);

    // A second serve on the same state folder names the option to change.
    let other = d.dir.join("other.sock");
    let second = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .args(["serve", "--no-rt", "--socket"])
        .arg(&other)
        .arg("--state-dir")
        .arg(&d.state)
        .output()
        .expect("second serve");
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(err.contains("choose another --state-dir"), "{err}");

    // `ctl status --watch | head -1`: quiet on the closed pipe.
    let mut watch = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .args(["ctl", "--socket"])
        .arg(&d.socket)
        .args(["status", "--watch"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("watch");
    {
        let mut first = String::new();
        BufReader::new(watch.stdout.take().expect("stdout"))
            .read_line(&mut first)
            .expect("a line");
        assert!(!first.is_empty());
    }
    let t0 = Instant::now();
    let status = loop {
        if let Some(status) = watch.try_wait().expect("wait") {
            break status;
        }
        assert!(t0.elapsed() < HANG_GUARD, "ctl status --watch did not end");
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    let _ = watch
        .stderr
        .take()
        .expect("stderr")
        .read_to_string(&mut err);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(status.code(), Some(0), "{err}");
}
