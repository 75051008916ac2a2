//! `dualvd run` against hostile conditions, end to end (the reproductions of the
//! reliability issue): a full or size-limited disk, a panic in the control thread, two
//! runs into one folder, planted symlinks, an earlier run's crash evidence, signals other
//! than SIGTERM, a SIGTERM before the loop starts, impossible options. Each must end with
//! zero torque, the right exit status, and the evidence kept. Behaviour only.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

use dualv_testkit::csv::col;
use dualv_testkit::dualvd;
use dualv_testkit::fs::fresh_dir;
use dualv_testkit::process::{self, text};

const EXIT_USAGE: i32 = 2;
const EXIT_FAULT: i32 = 3;
const EXIT_INCOMPLETE: i32 = 4;

fn temp_dir(name: &str) -> PathBuf {
    fresh_dir("runfail", name)
}

fn command(args: &[&str]) -> Command {
    process::command(dualvd!(), args)
}

fn spawn(args: &[&str]) -> Child {
    command(args).spawn().expect("dualvd starts")
}

/// `run --no-rt --duration DURATION_S [EXTRA..] --out DIR`: a run on the mock drive.
fn run_args<'a>(duration_s: &'a str, dir: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["run", "--no-rt", "--duration", duration_s];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", dir.to_str().expect("utf8")]);
    args
}

/// `dualvd` with [`run_args`], started.
fn spawn_run(duration_s: &str, dir: &Path, extra: &[&str]) -> Child {
    spawn(&run_args(duration_s, dir, extra))
}

fn stats(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("rt-stats")).expect("json")
}

/// The embedded configuration with `extra` lines added to its `[realtime]` table.
fn config_with_realtime(dir: &Path, extra: &str) -> PathBuf {
    let text =
        dualv_config::EMBEDDED_TOML.replacen("[realtime]\n", &format!("[realtime]\n{extra}\n"), 1);
    let path = dir.join("config.toml");
    std::fs::write(&path, text).expect("config");
    path
}

fn last_row(path: &Path) -> (Vec<String>, Vec<f64>) {
    let text = std::fs::read_to_string(path).expect("telemetry");
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    let last = lines
        .last()
        .expect("a row")
        .split(',')
        .map(|v| v.parse().expect("a complete numeric row"))
        .collect::<Vec<f64>>();
    assert_eq!(last.len(), header.len(), "the last row is whole");
    (header, last)
}

/// Runs `dualvd run` on the mock under a file-size limit (`prlimit --fsize`): the
/// telemetry write fails mid-run with EFBIG, as on a full disk.
fn run_with_file_size_limit(limit_bytes: u64, args: &[&str]) -> Output {
    let mut all = vec![format!("--fsize={limit_bytes}"), dualvd!().to_string()];
    all.extend(args.iter().map(|s| s.to_string()));
    Command::new("prlimit")
        .args(&all)
        .output()
        .expect("prlimit (util-linux) runs")
}

#[test]
fn a_fault_is_exit_3_even_when_the_telemetry_write_failed() {
    let dir = temp_dir("fsize-fault");
    let cfg = config_with_realtime(&dir, "on_telemetry_error = \"continue\"");
    let out_dir = dir.join("out");
    let extra = [
        "--config",
        cfg.to_str().expect("utf8"),
        "--inject-fault",
        "nan-torque@1.5",
    ];
    let o = run_with_file_size_limit(40_000, &run_args("2", &out_dir, &extra));
    let t = text(&o);
    assert_eq!(o.status.code(), Some(EXIT_FAULT), "{t}");
    assert!(t.contains("FAULT at cycle"), "{t}");
    assert!(
        t.contains("telemetry incomplete"),
        "the loss is reported: {t}"
    );
    let s = stats(&out_dir.join("rt-stats.json"));
    assert_eq!(s["telemetry_complete"], false);
    assert!(
        s["telemetry_discarded_after_error"]
            .as_u64()
            .expect("count")
            > 0
    );
    assert!(
        !out_dir.join("telemetry.csv").exists(),
        "never under the complete name"
    );
    assert!(
        out_dir.join("telemetry.incomplete.csv").exists(),
        "what was written is kept"
    );
    assert!(!out_dir.join(".telemetry.csv.partial").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_telemetry_write_failure_stops_the_run_by_default_and_is_not_a_clean_exit() {
    let dir = temp_dir("fsize-stop");
    let out_dir = dir.join("out");
    let o = run_with_file_size_limit(40_000, &run_args("20", &out_dir, &[]));
    let t = text(&o);
    assert_eq!(o.status.code(), Some(EXIT_INCOMPLETE), "{t}");
    assert!(t.contains("requesting a controlled stop"), "{t}");
    let s = stats(&out_dir.join("rt-stats.json"));
    assert_eq!(
        s["exit"], "completed",
        "a controlled stop, ramp and all: {s}"
    );
    // 20 s of trajectory at 10 kHz are 200 000 cycles; the stop came long before.
    assert!(s["cycles"].as_u64().expect("cycles") < 100_000, "{s}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_panic_in_the_control_thread_is_a_fault_with_the_evidence_marked_incomplete() {
    let dir = temp_dir("panic");
    let o = spawn_run("3", &dir, &["--inject-fault", "panic@1.2"])
        .wait_with_output()
        .expect("dualvd");
    let t = text(&o);
    assert_eq!(o.status.code(), Some(EXIT_FAULT), "{t}");
    assert!(t.contains("the control thread panicked"), "{t}");
    assert_eq!(stats(&dir.join("rt-stats.json"))["exit"], "panicked");
    assert!(!dir.join("telemetry.csv").exists());
    let (h, last) = last_row(&dir.join("telemetry.incomplete.csv"));
    assert!(last[col(&h, "t_s")] > 1.0, "rows up to the panic are kept");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_second_run_into_the_same_folder_is_refused_and_the_first_is_untouched() {
    let dir = temp_dir("two");
    let first = spawn_run("3", &dir, &[]);
    let lock = dir.join(".dualvd.lock");
    let t0 = Instant::now();
    while !lock.exists() && t0.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(200));
    let second = spawn_run("3", &dir, &[])
        .wait_with_output()
        .expect("second");
    let first = first.wait_with_output().expect("first");
    assert_eq!(second.status.code(), Some(EXIT_USAGE), "{}", text(&second));
    assert!(
        text(&second).contains("another dualvd is writing to"),
        "{}",
        text(&second)
    );
    assert_eq!(first.status.code(), Some(0), "{}", text(&first));
    let s = stats(&dir.join("rt-stats.json"));
    let rows = std::fs::read_to_string(dir.join("telemetry.csv"))
        .expect("csv")
        .lines()
        .count() as u64
        - 1;
    assert_eq!(
        Some(rows),
        s["telemetry_written"].as_u64(),
        "one writer's rows only"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn planted_symlinks_are_never_followed_and_a_crashed_runs_partial_file_is_kept() {
    let dir = temp_dir("symlinks");
    let victim = dir.join("victim.txt");
    std::fs::write(&victim, "precious").expect("victim");
    let out_dir = dir.join("out");
    std::fs::create_dir_all(&out_dir).expect("out");
    for name in [
        "rt-stats.json.partial",
        "rt-stats.json",
        "telemetry.csv",
        ".dualvd-write-test",
    ] {
        std::os::unix::fs::symlink(&victim, out_dir.join(name)).expect("plant");
    }
    // An earlier run's crash evidence (a real file, not a link).
    std::fs::write(out_dir.join(".telemetry.csv.partial"), "earlier run\n").expect("partial");
    let o = spawn_run("1", &out_dir, &[])
        .wait_with_output()
        .expect("dualvd");
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert_eq!(
        std::fs::read_to_string(&victim).expect("victim"),
        "precious"
    );
    for name in ["rt-stats.json", "telemetry.csv"] {
        let m = std::fs::symlink_metadata(out_dir.join(name)).expect("file");
        assert!(m.is_file(), "{name} is a real file now");
    }
    let kept: Vec<String> = std::fs::read_dir(&out_dir)
        .expect("dir")
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("telemetry.interrupted-"))
        .collect();
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert_eq!(
        std::fs::read_to_string(out_dir.join(&kept[0])).expect("kept"),
        "earlier run\n"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Waits until the process catches `signal` (its handler is installed).
fn wait_for_handler(pid: u32, signal: i32) {
    let t0 = Instant::now();
    loop {
        let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
        let caught = status
            .lines()
            .find_map(|l| l.strip_prefix("SigCgt:"))
            .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
            .unwrap_or(0);
        if caught & (1 << (signal - 1)) != 0 {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no handler for signal {signal}"
        );
        std::thread::sleep(Duration::from_micros(200));
    }
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(child.id() as i32, sig);
    }
}

#[test]
fn a_sigterm_as_soon_as_the_handler_exists_is_a_controlled_stop_with_files() {
    let dir = temp_dir("early");
    let child = spawn_run("5", &dir, &[]);
    wait_for_handler(child.id(), libc::SIGTERM);
    signal(&child, libc::SIGTERM);
    let o = child.wait_with_output().expect("dualvd");
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let s = stats(&dir.join("rt-stats.json"));
    assert_eq!(s["stop_requests"], 1);
    let (h, last) = last_row(&dir.join("telemetry.csv"));
    assert_eq!(last[col(&h, "state")], 6.0, "ends Disabled");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sigquit_is_a_controlled_stop_and_sigusr1_is_ignored() {
    let dir = temp_dir("quit");
    let child = spawn_run("20", &dir, &[]);
    wait_for_handler(child.id(), libc::SIGQUIT);
    std::thread::sleep(Duration::from_millis(1500));
    signal(&child, libc::SIGUSR1);
    signal(&child, libc::SIGUSR2);
    std::thread::sleep(Duration::from_millis(300));
    signal(&child, libc::SIGQUIT);
    let o = child.wait_with_output().expect("dualvd");
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let s = stats(&dir.join("rt-stats.json"));
    assert_eq!(s["stop_requests"], 1, "SIGUSR1/2 were not stop requests");
    let csv = std::fs::read_to_string(dir.join("telemetry.csv")).expect("csv");
    assert!(
        csv.lines().any(|l| l.split(',').nth(22) == Some("5")),
        "the ramp ran"
    );
    let (h, last) = last_row(&dir.join("telemetry.csv"));
    assert_eq!(last[col(&h, "state")], 6.0);
    for i in 1..=4 {
        assert_eq!(last[col(&h, &format!("tau{i}_nm"))], 0.0);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_rt_really_runs_without_real_time_scheduling() {
    let dir = temp_dir("nort");
    let o = spawn_run("0.5", &dir, &[])
        .wait_with_output()
        .expect("dualvd");
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let s = stats(&dir.join("rt-stats.json"));
    assert_eq!(s["realtime"], false, "{s}");
    assert_eq!(s["priority"], 0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn impossible_options_are_refused_before_anything_moves() {
    let dir = temp_dir("refused");
    let out_dir = dir.join("out");
    let o = out_dir.to_str().expect("utf8");
    // The embedded configuration with a CPU no host has.
    let cpu_cfg = dualv_config::EMBEDDED_TOML.replacen("cpu = 1 ", "cpu = 1023 ", 1);
    assert_ne!(
        cpu_cfg,
        dualv_config::EMBEDDED_TOML,
        "the shipped file pins a CPU"
    );
    let cpu_path = dir.join("cpu.toml");
    std::fs::write(&cpu_path, cpu_cfg).expect("cpu.toml");
    let cpu = cpu_path.to_str().expect("utf8");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "run",
                "--no-rt",
                "--inject-fault",
                "nan-torque@100",
                "--out",
                o,
            ],
            "would never happen",
        ),
        (
            vec!["run", "--no-rt", "--duration", "1e12", "--out", o],
            "allowed 0.001 s",
        ),
        (
            vec!["run", "--no-rt", "--duration", "1e-9", "--out", o],
            "allowed 0.001 s",
        ),
        (
            vec!["compare", "--jobs", "0", "--duration", "1", "--out", o],
            "--jobs = 0 is out of range",
        ),
        (
            vec!["run", "--no-rt", "--config", cpu, "--out", o],
            "is not a CPU this process may run on",
        ),
    ];
    for (args, expect) in cases {
        let out = command(&args).output().expect("dualvd");
        let t = text(&out);
        assert_eq!(out.status.code(), Some(EXIT_USAGE), "{args:?}: {t}");
        assert!(t.contains(expect), "{args:?} should say `{expect}`: {t}");
        assert!(
            !out_dir.join("telemetry.csv").exists(),
            "{args:?}: no telemetry"
        );
        assert!(
            !out_dir.join(".telemetry.csv.partial").exists(),
            "{args:?}: no partial"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_second_service_on_the_same_state_folder_is_refused() {
    let dir = temp_dir("two-serve");
    let state = dir.join("state");
    let s = |name: &str| dir.join(name).to_str().expect("utf8").to_string();
    let state_arg = state.to_str().expect("utf8");
    let first_socket = s("a.sock");
    let first = spawn(&[
        "serve",
        "--no-rt",
        "--socket",
        &first_socket,
        "--state-dir",
        state_arg,
    ]);
    let t0 = Instant::now();
    while !Path::new(&first_socket).exists() && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(Path::new(&first_socket).exists(), "the first service is up");
    let second_socket = s("b.sock");
    let second = spawn(&[
        "serve",
        "--no-rt",
        "--socket",
        &second_socket,
        "--state-dir",
        state_arg,
    ])
    .wait_with_output()
    .expect("second");
    signal(&first, libc::SIGTERM);
    let first = first.wait_with_output().expect("first");
    assert_eq!(second.status.code(), Some(EXIT_USAGE), "{}", text(&second));
    assert!(
        text(&second).contains("another dualvd is writing to"),
        "{}",
        text(&second)
    );
    assert!(
        !Path::new(&second_socket).exists(),
        "the second never listened"
    );
    assert_eq!(first.status.code(), Some(0), "{}", text(&first));
    let _ = std::fs::remove_dir_all(&dir);
}
