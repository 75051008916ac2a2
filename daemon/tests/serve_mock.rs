//! `dualvd serve --drive mock` end to end, through `dualvd ctl` and the raw socket:
//! starts Idle with no torque, enable → Holding, refusals change nothing, move-to, a run
//! from a trajectory file recorded in its own folder, garbage on the socket, estop gives
//! zero torque in the period that takes it, fault-reset goes to Idle, SIGTERM during an
//! experiment is a controlled stop with a complete folder, and the kernel refuses a user
//! outside the socket's group. Behaviour only: no wall-clock threshold is asserted.

use std::io::Write;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;

mod serve_harness;
use serve_harness::{Daemon, col, csv, raw, torque};

/// Largest torque step (N·m, any axis) at a bumpless mode or law switch (docs/service.md).
const SWITCH_STEP_BOUND_NM: f64 = 0.1;

/// The experiment's telemetry.mcap: finished, one message per CSV row on each channel,
/// from `serve`.
fn assert_mcap_matches(folder: &Path, rows: usize) {
    assert!(!folder.join(".telemetry.mcap.partial").exists());
    let bytes = std::fs::read(folder.join("telemetry.mcap")).expect("telemetry.mcap");
    let summary = mcap::Summary::read(&bytes)
        .expect("readable")
        .expect("a summary");
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.channel_count, 5);
    assert!(
        stats
            .channel_message_counts
            .values()
            .all(|n| *n == rows as u64),
        "{:?} vs {rows} CSV rows",
        stats.channel_message_counts
    );
    let md = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).expect("metadata");
    assert_eq!(md.metadata["source"], "serve");
    assert_eq!(md.metadata["simulated"], "true");
}

/// The shipped configuration plus a gain set that is unstable at 10 kHz.
fn config_with_unstable_set(dir: &Path) -> PathBuf {
    let src = include_str!("../../config/dual-v.toml");
    let (i, j) = (
        src.find("[gains.soft]").expect("soft"),
        src.find("[realtime]").expect("realtime"),
    );
    let hot = src[i..j]
        .replace("[gains.soft]", "[gains.hot]")
        .replace("ks = 2.0", "ks = 400.0")
        .replace("alpha1 = 40.0", "alpha1 = 400.0");
    let path = dir.join("with-hot.toml");
    std::fs::write(&path, format!("{src}\n{hot}")).expect("config");
    path
}

const SHORT_TRAJECTORY: &str = "[trajectory]\nmove_duration_s = 0.5\ncycles = 1\nsequence = [\"O\", \"A\", \"O\"]\n\n[trajectory.waypoints]\nO = [0.0, 0.0, 0.0]\nA = [0.01, 0.02, 5.0]\n";

#[test]
fn a_session_from_idle_to_experiments_and_back() {
    let dir = std::env::temp_dir().join(format!("dualv-serve-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let config = config_with_unstable_set(&dir);
    let mut d = Daemon::start("session", &["--config", config.to_str().expect("utf8")]);

    // Start: Idle, no torque, nothing moving.
    let s = d.status();
    assert_eq!(s["state"], "idle", "{s}");
    assert!(
        torque(&s).iter().all(|t| *t == 0.0),
        "no torque at start: {s}"
    );
    assert!(s["experiment"].is_null() && s["fault"].is_null());
    let pose0 = s["pose"].clone();
    assert!(
        pose0["x_m"].is_number(),
        "the encoders are read while idle: {s}"
    );

    // Motion without enable is refused.
    let (code, reply, text) = d.ctl(&["move-to", "0", "0", "0"]);
    assert_eq!(code, 2, "{text}");
    assert_eq!(reply["error"], "refused");
    assert_eq!(d.status()["state"], "idle");

    // enable → Holding the measured pose.
    let (code, reply, text) = d.ctl(&["enable"]);
    assert_eq!(code, 0, "{text}");
    assert_eq!(reply["state"], "holding");
    let taken = reply["taken_at_cycle"].as_u64().expect("taken");
    let queued = reply["queued_at_cycle"].as_u64().expect("queued");
    assert!(taken >= queued, "taken {taken} after queued {queued}");
    let held = d.status();
    assert_eq!(held["state"], "holding");
    let hold_pose = held["desired_pose"].clone();

    // Refusals change nothing.
    let seq = held["last_command"]["seq"].clone();
    let (code, reply, text) = d.ctl(&["move-to", "0.5", "0", "0"]);
    assert_eq!(code, 2, "{text}");
    assert!(
        reply["message"]
            .as_str()
            .expect("message")
            .contains("workspace"),
        "{reply}"
    );
    let (code, reply, text) = d.ctl(&["run", "--gains", "hot"]);
    assert_eq!(code, 2, "{text}");
    let m = reply["message"].as_str().expect("message");
    assert!(
        m.contains("gain set `hot` is unstable") && m.contains("10000 Hz"),
        "{m}"
    );
    let outside = dir.join("outside.toml");
    std::fs::write(
        &outside,
        SHORT_TRAJECTORY.replace("A = [0.01, 0.02, 5.0]", "A = [0.09, 0.02, 5.0]"),
    )
    .expect("file");
    let (code, reply, text) = d.ctl(&["run", "--trajectory", outside.to_str().expect("utf8")]);
    assert_eq!(code, 2, "{text}");
    let m = reply["message"].as_str().expect("message");
    assert!(
        m.contains("outside.toml:") && m.contains("workspace"),
        "{m}"
    );
    let s = d.status();
    assert_eq!(s["state"], "holding");
    assert_eq!(s["desired_pose"], hold_pose, "the held pose did not move");
    assert_eq!(
        s["last_command"]["seq"], seq,
        "nothing reached the control thread"
    );
    assert!(
        !d.state.join("runs").exists()
            || std::fs::read_dir(d.state.join("runs"))
                .expect("runs")
                .count()
                == 0
    );

    // Garbage on the socket: answered or dropped, nothing changes, the loop goes on.
    let r = raw(&d.socket, b"{\"v\":1,\"cmd\":\n").expect("reply");
    assert_eq!(r["error"], "bad-request", "{r}");
    let r = raw(&d.socket, b"not json at all\n").expect("reply");
    assert_eq!(r["error"], "bad-request");
    let r = raw(&d.socket, b"{\"v\":1,\"cmd\":\"estop\",\"please\":1}\n").expect("reply");
    assert_eq!(r["error"], "bad-request");
    let huge = vec![b'x'; 10 * 1024 * 1024];
    if let Some(r) = raw(&d.socket, &huge) {
        assert_eq!(r["error"], "bad-request", "{r}");
    }
    {
        // Half a command, then gone.
        let mut s = UnixStream::connect(&d.socket).expect("connect");
        s.write_all(b"{\"v\":1,\"cmd\":\"est").expect("write");
    }
    let before = d.status()["cycle"].as_u64().expect("cycle");
    std::thread::sleep(Duration::from_millis(200));
    let s = d.status();
    assert!(
        s["cycle"].as_u64().expect("cycle") > before,
        "the loop still runs"
    );
    assert_eq!(s["state"], "holding");
    assert_eq!(s["last_command"]["seq"], seq, "garbage queued nothing");

    // move-to, then a run from a trajectory file, recorded.
    let (code, reply, text) = d.ctl(&["move-to", "0", "0", "0", "--duration", "0.5"]);
    assert_eq!(code, 0, "{text}");
    assert_eq!(reply["state"], "moving");
    let s = d.wait_state("holding", 120);
    assert!(
        s["pose"]["x_m"].as_f64().expect("x").abs() < 1e-3,
        "arrived: {s}"
    );
    let traj = dir.join("short.toml");
    std::fs::write(&traj, SHORT_TRAJECTORY).expect("file");
    let (code, reply, text) = d.ctl(&[
        "run",
        "--law",
        "rise",
        "--trajectory",
        traj.to_str().expect("utf8"),
    ]);
    assert_eq!(code, 0, "{text}");
    assert_eq!(reply["state"], "running");
    let folder = PathBuf::from(reply["path"].as_str().expect("path"));
    let (code, reply, text) = d.ctl(&["enable"]);
    assert_eq!(code, 2, "enable while running is refused: {text}");
    assert!(
        reply["message"].as_str().expect("m").contains("running"),
        "{reply}"
    );
    let s = d.wait_state("holding", 120);
    assert_eq!(s["law"], "rise");
    let t0 = Instant::now();
    while !folder.join("metrics.json").exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "metrics.json never came"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let metrics: Value =
        serde_json::from_slice(&std::fs::read(folder.join("metrics.json")).expect("m"))
            .expect("json");
    assert_eq!(metrics["outcome"], "completed");
    assert_eq!(metrics["law"], "rise");
    for key in [
        "rms_exy_mm",
        "rms_etheta_deg",
        "energy_nm",
        "energy_summed_at_hz",
        "mean_abs_torque_nm",
        "m_tp_hat_final",
        "samples",
    ] {
        assert!(metrics[key].is_number(), "{key}: {metrics}");
    }
    let samples = metrics["samples"].as_u64().expect("samples");
    assert!(
        samples.abs_diff(10_000) <= 1,
        "1 s of trajectory at 10 kHz: {samples}"
    );
    assert!(metrics["rms_exy_mm"].as_f64().expect("rms") < 1.0);
    for f in [
        "telemetry.csv",
        "timing.json",
        "command.json",
        "config.toml",
        "trajectory.toml",
    ] {
        assert!(folder.join(f).exists(), "{f} in {}", folder.display());
    }
    let (header, rows) = csv(&folder.join("telemetry.csv"));
    let run_header = "cycle,t_s,x_m,y_m,theta_rad,xd_m,yd_m,thetad_rad,q1_rad,q2_rad,q3_rad,q4_rad,qd1_rad,qd2_rad,qd3_rad,qd4_rad,tau1_nm,tau2_nm,tau3_nm,tau4_nm,m_tp_hat,i_tp_hat,state,fault,wake_latency_us,compute_us";
    assert_eq!(header.join(","), run_header, "the columns of `dualvd run`");
    let state = col(&header, "state");
    assert!(rows.iter().any(|r| r[state] as u8 == 4), "trajectory rows");
    assert_mcap_matches(&folder, rows.len());
    let (code, reply, _) = d.ctl(&["runs"]);
    assert_eq!(code, 0);
    let runs = reply["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 1, "{reply}");
    assert_eq!(runs[0]["complete"], true);

    // The Python example drives an experiment with the standard library only.
    if Command::new("python3").arg("--version").output().is_ok() {
        let out = Command::new("python3")
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../docs/examples/dualv_experiment.py"
            ))
            .arg("--socket")
            .arg(&d.socket)
            .arg("--trajectory")
            .arg(&traj)
            .output()
            .expect("python3 runs");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(out.status.success(), "{text}");
        assert!(text.contains("completed"), "{text}");
    }

    // Switches so far were bumpless.
    let s = d.status();
    let step = s["switches"]["max_torque_step_nm"].as_f64().expect("step");
    assert!(s["switches"]["count"].as_u64().expect("count") >= 6, "{s}");
    assert!(
        step < SWITCH_STEP_BOUND_NM,
        "torque step {step} N·m at a switch"
    );

    // estop: zero torque and disabled in the period that takes it.
    let (code, reply, text) = d.ctl(&["estop"]);
    assert_eq!(code, 0, "{text}");
    assert_eq!(reply["state"], "fault");
    let estop_cycle = reply["taken_at_cycle"].as_u64().expect("cycle");
    let s = d.status();
    assert_eq!(s["state"], "fault");
    assert_eq!(s["fault"]["code"], 9);
    assert!(torque(&s).iter().all(|t| *t == 0.0));
    let (code, _, text) = d.ctl(&["run"]);
    assert_eq!(code, 2, "run while in Fault: {text}");
    let (code, _, text) = d.ctl(&["enable"]);
    assert_eq!(code, 2, "enable while in Fault: {text}");
    // fault-reset goes to Idle, never to motion.
    let (code, reply, text) = d.ctl(&["fault-reset"]);
    assert_eq!(code, 0, "{text}");
    assert_eq!(reply["state"], "idle");
    std::thread::sleep(Duration::from_millis(100));
    let s = d.status();
    assert_eq!(s["state"], "idle");
    assert!(torque(&s).iter().all(|t| *t == 0.0));

    // Permissions: the kernel refuses a user outside the socket's group.
    if unsafe { libc::geteuid() } == 0 && Command::new("setpriv").arg("--version").output().is_ok()
    {
        let meta = std::fs::metadata(&d.socket).expect("socket");
        use std::os::unix::fs::{MetadataExt, PermissionsExt};
        assert_eq!(meta.permissions().mode() & 0o777, 0o660);
        let as_user = |gid: u32| {
            Command::new("setpriv")
                .args([
                    "--reuid=65534",
                    &format!("--regid={gid}"),
                    "--clear-groups",
                    "--",
                ])
                .arg(env!("CARGO_BIN_EXE_dualvd"))
                .args(["ctl", "--socket"])
                .arg(&d.socket)
                .arg("status")
                .output()
                .expect("setpriv")
        };
        let outsider = as_user(65534);
        let text = String::from_utf8_lossy(&outsider.stderr);
        assert_eq!(outsider.status.code(), Some(1), "{text}");
        assert!(text.contains("permission denied"), "{text}");
        let member = as_user(meta.gid());
        assert_eq!(
            member.status.code(),
            Some(0),
            "a member of the socket's group may: {}",
            String::from_utf8_lossy(&member.stderr)
        );
    } else {
        eprintln!("not root: the permission check needs root (setpriv) and is skipped");
    }

    // SIGTERM while idle: exits 0; the estop period is in the rolling log with zero torque.
    d.terminate_cleanly();
    let (rows, header, cycle, fault, state) = d.rolling_log();
    let row = rows
        .iter()
        .find(|r| r[cycle] as u64 == estop_cycle)
        .expect("the estop period is logged");
    assert_eq!(row[state] as u8, 7, "Fault in that period");
    assert_eq!(row[fault] as u8, 9);
    for i in 1..=4 {
        assert_eq!(
            row[col(&header, &format!("tau{i}_nm"))],
            0.0,
            "zero torque in that period"
        );
    }
    assert!(!d.socket.exists(), "the socket is removed at exit");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigterm_during_an_experiment_is_a_controlled_stop_with_a_complete_folder() {
    let mut d = Daemon::start("sigterm", &[]);
    let (code, _, text) = d.ctl(&["enable"]);
    assert_eq!(code, 0, "{text}");
    let (code, reply, text) = d.ctl(&["run", "--cycles", "5"]);
    assert_eq!(code, 0, "{text}");
    let folder = PathBuf::from(reply["path"].as_str().expect("path"));
    let t0 = Instant::now();
    while d.status()["experiment"]["elapsed_s"]
        .as_f64()
        .unwrap_or(0.0)
        < 1.0
    {
        assert!(t0.elapsed() < Duration::from_secs(60));
        std::thread::sleep(Duration::from_millis(50));
    }
    d.terminate_cleanly();
    let metrics: Value =
        serde_json::from_slice(&std::fs::read(folder.join("metrics.json")).expect("metrics.json"))
            .expect("json");
    assert_eq!(metrics["outcome"], "shutdown", "{metrics}");
    assert!(!folder.join("telemetry.csv.partial").exists());
    let (header, rows) = csv(&folder.join("telemetry.csv"));
    assert_mcap_matches(&folder, rows.len());
    let state = col(&header, "state");
    let stopping = rows.iter().filter(|r| r[state] as u8 == 5).count();
    assert!(
        stopping > 10,
        "the controlled stop is in the experiment's telemetry"
    );
    let last = rows.last().expect("rows");
    assert_eq!(last[state] as u8, 8, "ends Idle");
    for i in 1..=4 {
        assert_eq!(
            last[col(&header, &format!("tau{i}_nm"))],
            0.0,
            "ends with zero torque"
        );
    }
    // The torque ramps down over the stop.
    let taus: Vec<usize> = (1..=4)
        .map(|i| col(&header, &format!("tau{i}_nm")))
        .collect();
    let ramp: Vec<f64> = rows
        .iter()
        .filter(|r| r[state] as u8 == 5)
        .map(|r| taus.iter().map(|&i| r[i].abs()).fold(0.0, f64::max))
        .collect();
    assert!(
        ramp.last().copied().unwrap_or(0.0) < 0.05,
        "ramped down: {:?}",
        ramp.last()
    );
}
