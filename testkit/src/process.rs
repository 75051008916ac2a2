//! `dualvd` child processes of the end-to-end tests: where the binary is, starting it with
//! its output captured, a SIGTERM, a bounded stop, and its output as one text for messages.

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The path of the `dualvd` binary that Cargo built for this test (`CARGO_BIN_EXE_dualvd`).
///
/// A macro because Cargo sets that variable only when compiling the `dualvd` package's own
/// integration tests: it must be read there, at the call site, not in this crate. Tests of
/// other packages use [`dualvd_on_path`].
#[macro_export]
macro_rules! dualvd {
    () => {
        env!("CARGO_BIN_EXE_dualvd")
    };
}

/// `DUALVD_BIN` if set, else the first `dualvd` on `PATH` (the installed binary the vcan
/// and VM tests run).
///
/// # Panics
/// If there is neither.
pub fn dualvd_on_path() -> PathBuf {
    if let Ok(p) = std::env::var("DUALVD_BIN") {
        return PathBuf::from(p);
    }
    std::env::var_os("PATH")
        .and_then(|paths| {
            std::env::split_paths(&paths)
                .map(|d| d.join("dualvd"))
                .find(|p| p.is_file())
        })
        .expect("dualvd on PATH or DUALVD_BIN")
}

/// `bin args…` with stdout and stderr piped (not yet started).
pub fn command(bin: impl AsRef<std::ffi::OsStr>, args: &[&str]) -> Command {
    let mut c = Command::new(bin);
    c.args(args).stdout(Stdio::piped()).stderr(Stdio::piped());
    c
}

/// Starts `bin args…` with stdout and stderr piped.
///
/// # Panics
/// If the binary cannot be started.
pub fn spawn(bin: impl AsRef<std::ffi::OsStr>, args: &[&str]) -> Child {
    command(bin, args).spawn().expect("dualvd starts")
}

/// Runs `bin args…` to its end and returns its output.
///
/// # Panics
/// If the binary cannot be started.
pub fn output(bin: impl AsRef<std::ffi::OsStr>, args: &[&str]) -> Output {
    command(bin, args).output().expect("dualvd runs")
}

/// stdout, a newline, stderr: the whole output for an assertion's message or a search.
pub fn text(o: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Sends SIGTERM to `child` (through kill(1): the tests need no libc for it).
///
/// # Panics
/// If kill(1) cannot run or fails (the child is already gone).
pub fn sigterm(child: &Child) {
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(killed.success());
}

/// SIGTERM, up to 10 s for the child to stop by itself, then SIGKILL; its output. For
/// children whose own stop is not under test (emulators): never hangs the test.
pub fn stop_child(mut c: Child) -> Output {
    let _ = Command::new("kill")
        .args(["-TERM", &c.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if let Ok(Some(_)) = c.try_wait() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = c.kill();
    c.wait_with_output().expect("output")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_joins_stdout_and_stderr_and_stop_child_ends_a_sleeper() {
        let o = output("sh", &["-c", "echo out; echo err >&2"]);
        assert_eq!(text(&o), "out\n\nerr\n");
        let t0 = Instant::now();
        let o = stop_child(spawn("sleep", &["60"]));
        assert!(!o.status.success(), "stopped by a signal");
        assert!(t0.elapsed() < Duration::from_secs(30), "hang guard");
    }
}
