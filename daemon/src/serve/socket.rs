//! The command socket: the file (its mode and group), and the threads behind it — the
//! command thread, one `poll(2)` loop over every connection ([`super::connections`]),
//! and the worker that validates commands ([`super::worker`]).
//!
//! The socket is created under a temporary name, given mode 0660 and the group `dualv`
//! (when that group exists), then renamed into place: nobody outside the group can connect
//! at any time, and the kernel refuses them (EACCES) before the daemon sees anything.

use std::ffi::CString;
use std::io::{self, Write};
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use super::commands::CommandSide;
use super::connections::EventLoop;
use super::worker::{self, WORKER_QUEUE};
use dualv_runtime::rt::thread::spawn_helper;

/// Stack of the command thread.
const COMMAND_STACK: usize = 256 * 1024;
/// Stack of the worker (validation parses TOML and plans a run).
const WORKER_STACK: usize = 512 * 1024;

/// The group whose members may command the robot.
pub const GROUP: &str = "dualv";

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
    wake: UnixStream,
    join: JoinHandle<()>,
    path: PathBuf,
}

impl CommandThread {
    /// Stops the loop (open connections are closed, a command in the worker is marked
    /// cancelled), waits for it, removes the socket file. The worker is not waited for:
    /// it ends with its current job (the control loop is gone, so nothing it queues runs).
    pub fn stop(self) {
        self.stop.store(true, Ordering::Release);
        let _ = (&self.wake).write(&[1]);
        let _ = self.join.join();
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Starts the command thread and its worker.
pub fn spawn_listener(
    listener: UnixListener,
    path: PathBuf,
    side: Arc<CommandSide>,
) -> Result<CommandThread, String> {
    let (wake_rx, wake_tx) =
        UnixStream::pair().map_err(|e| format!("command thread: wake-up socket: {e}"))?;
    for s in [&wake_rx, &wake_tx] {
        s.set_nonblocking(true)
            .map_err(|e| format!("command thread: wake-up socket: {e}"))?;
    }
    let worker_wake = wake_tx
        .try_clone()
        .map_err(|e| format!("command thread: wake-up socket: {e}"))?;
    let (jobs_tx, jobs_rx) = std::sync::mpsc::sync_channel(WORKER_QUEUE);
    let (done_tx, done_rx) = std::sync::mpsc::channel();
    let worker_side = Arc::clone(&side);
    spawn_helper("dualv-worker", WORKER_STACK, move || {
        worker::run(worker_side, jobs_rx, done_tx, worker_wake);
    })
    .map_err(|e| e.to_string())?;
    let stop = Arc::new(AtomicBool::new(false));
    let event_loop = EventLoop::new(side, listener, wake_rx, jobs_tx, done_rx, Arc::clone(&stop));
    let join = spawn_helper("dualv-command", COMMAND_STACK, move || event_loop.run())
        .map_err(|e| e.to_string())?;
    Ok(CommandThread {
        stop,
        wake: wake_tx,
        join,
        path,
    })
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
