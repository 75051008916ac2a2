//! The harness of the `serve` tests: a `dualvd serve --drive mock --no-rt` child on its
//! own socket and state folder, its `ctl`, raw socket lines, and the CSV reader.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

pub struct Daemon {
    pub child: Option<Child>,
    pub dir: PathBuf,
    pub socket: PathBuf,
    pub state: PathBuf,
}

impl Daemon {
    pub fn start(name: &str, extra: &[&str]) -> Self {
        let dir = std::env::temp_dir().join(format!("dualv-serve-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let socket = dir.join("control.sock");
        let state = dir.join("state");
        let mut args = vec![
            "serve".to_owned(),
            "--no-rt".into(),
            "--socket".into(),
            socket.display().to_string(),
            "--state-dir".into(),
            state.display().to_string(),
        ];
        args.extend(extra.iter().map(|s| (*s).to_owned()));
        let child = Command::new(env!("CARGO_BIN_EXE_dualvd"))
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("dualvd serve starts");
        let d = Self {
            child: Some(child),
            dir,
            socket,
            state,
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
        let out = Command::new(env!("CARGO_BIN_EXE_dualvd"))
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

    pub fn terminate(&mut self) -> Output {
        let child = self.child.take().expect("running");
        let killed = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .expect("kill");
        assert!(killed.success());
        child.wait_with_output().expect("waits")
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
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

pub fn csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|v| v.parse::<f64>().expect("number"))
                .collect::<Vec<f64>>()
        })
        .collect();
    (header, rows)
}

pub fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("column {name}"))
}
