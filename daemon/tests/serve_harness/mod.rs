//! The harness of the `serve` tests: a `dualvd serve --drive mock --no-rt` child on its
//! own socket and state folder, its `ctl`, raw socket lines, and the CSV reader (from the
//! testkit).
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use dualv_testkit::dualvd;
use dualv_testkit::fs::fresh_dir;
use dualv_testkit::process;
use serde_json::Value;

/// The telemetry CSV reader, under the names these tests use.
#[allow(unused_imports)]
pub use dualv_testkit::csv::{col, read as csv};

pub struct Daemon {
    pub child: Option<Child>,
    pub dir: PathBuf,
    pub socket: PathBuf,
    pub state: PathBuf,
    /// Whether dropping the daemon removes `dir` (not for a folder the test restarts on).
    owns_dir: bool,
}

impl Daemon {
    /// A daemon in a fresh folder of its own, removed with it: `extra` are more `serve`
    /// options.
    pub fn start(name: &str, extra: &[&str]) -> Self {
        let dir = fresh_dir("serve", name);
        let state = dir.join("state");
        let mut d = Self::start_in(&dir, &state, extra);
        d.owns_dir = true;
        d
    }

    /// A daemon with its socket in `dir` and its state in `state`, both left on disk when
    /// it is dropped (a test that kills and restarts it on the same evidence).
    pub fn start_in(dir: &Path, state: &Path, extra: &[&str]) -> Self {
        let socket = dir.join("control.sock");
        let child = Command::new(dualvd!())
            .args(["serve", "--no-rt", "--socket"])
            .arg(&socket)
            .arg("--state-dir")
            .arg(state)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("dualvd serve starts");
        let d = Self {
            child: Some(child),
            dir: dir.to_path_buf(),
            socket,
            state: state.to_path_buf(),
            owns_dir: false,
        };
        let t0 = Instant::now();
        while d.try_status().is_none() {
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "the socket never answered"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        d
    }

    pub fn ctl(&self, args: &[&str]) -> (i32, Value, String) {
        let out = Command::new(dualvd!())
            .arg("ctl")
            .arg("--socket")
            .arg(&self.socket)
            .arg("--json")
            .args(args)
            .output()
            .expect("ctl runs");
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        let value = serde_json::from_str(stdout.trim()).unwrap_or(Value::Null);
        (
            out.status.code().unwrap_or(-1),
            value,
            format!("{stdout}{}", String::from_utf8_lossy(&out.stderr)),
        )
    }

    pub fn try_status(&self) -> Option<Value> {
        let mut s = UnixStream::connect(&self.socket).ok()?;
        s.write_all(b"{\"v\":1,\"cmd\":\"status\"}\n").ok()?;
        let mut line = String::new();
        BufReader::new(&s).read_line(&mut line).ok()?;
        let v: Value = serde_json::from_str(&line).ok()?;
        Some(v["status"].clone())
    }

    pub fn status(&self) -> Value {
        self.try_status().expect("status answers")
    }

    pub fn wait_state(&self, state: &str, timeout_s: u64) -> Value {
        let t0 = Instant::now();
        loop {
            let s = self.status();
            if s["state"] == state {
                return s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(timeout_s),
                "never reached {state}: {s}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits (hang guard only) until `pred` holds for the status.
    pub fn wait_for(&self, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            let s = self.status();
            if pred(&s) {
                return s;
            }
            assert!(t0.elapsed() < Duration::from_secs(120), "never {what}: {s}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL: no chance to finish anything.
    pub fn kill(&mut self) {
        let mut c = self.child.take().expect("running");
        c.kill().expect("SIGKILL");
        let _ = c.wait();
    }

    /// SIGTERM; everything the daemon wrote, once it has exited.
    pub fn terminate(&mut self) -> Output {
        let child = self.child.take().expect("running");
        process::sigterm(&child);
        child.wait_with_output().expect("waits")
    }

    /// SIGTERM, and the daemon must exit 0 (its log in the failure otherwise).
    pub fn terminate_cleanly(&mut self) -> Output {
        let out = self.terminate();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }

    /// The rolling log (`STATE/telemetry/rolling.csv`): its rows, its header and the
    /// indices of its `cycle`, `fault` and `state` columns.
    pub fn rolling_log(&self) -> (Vec<Vec<f64>>, Vec<String>, usize, usize, usize) {
        let (header, rows) = csv(&self.state.join("telemetry/rolling.csv"));
        let at = |name: &str| col(&header, name);
        let (cycle, fault, state) = (at("cycle"), at("fault"), at("state"));
        (rows, header, cycle, fault, state)
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        if self.owns_dir {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

pub fn torque(s: &Value) -> Vec<f64> {
    s["torque_nm"]
        .as_array()
        .expect("torque_nm")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect()
}

/// One raw line, its reply (or `None` if the daemon closed the connection).
pub fn raw(socket: &Path, bytes: &[u8]) -> Option<Value> {
    let mut s = UnixStream::connect(socket).expect("connect");
    let _ = s.write_all(bytes);
    let mut line = String::new();
    BufReader::new(&s).read_line(&mut line).ok()?;
    serde_json::from_str(&line).ok()
}
