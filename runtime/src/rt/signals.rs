//! SIGINT / SIGTERM / SIGHUP (ctrlc with the `termination` feature) and SIGQUIT (a
//! `sigaction` handler of our own: its default would kill without a ramp and dump core)
//! → a stop-request counter. The handlers only increment an [`AtomicU32`]: 1 request is a
//! controlled stop (ramp torque down, disable the drives, flush the files), 2 or more an
//! immediate stop (torque to zero now). SIGUSR1 and SIGUSR2, whose default is to kill, are
//! ignored, and so is SIGXFSZ (a file-size limit then fails the write, EFBIG, which the
//! telemetry logger reports, instead of killing the daemon). SIGABRT (systemd's watchdog signal) and SIGKILL keep their default: they are
//! how the service manager ends a process that no longer answers.
//!
//! Install it from `main` before any real-time thread exists: ctrlc spawns its own thread,
//! which inherits the scheduling policy of the thread that installs it.

use std::sync::Arc;
use std::sync::atomic::{AtomicPtr, AtomicU32, Ordering};

use super::RtError;

/// How far the stop requests have gone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum StopLevel {
    /// No request.
    None,
    /// One request: controlled stop.
    Controlled,
    /// Two or more: immediate stop.
    Immediate,
}

impl StopLevel {
    /// The level for a request count.
    #[inline]
    pub fn from_count(n: u32) -> Self {
        match n {
            0 => StopLevel::None,
            1 => StopLevel::Controlled,
            _ => StopLevel::Immediate,
        }
    }
}

/// The shared stop-request counter.
#[derive(Debug, Default)]
pub struct StopRequests {
    count: AtomicU32,
}

impl StopRequests {
    /// A counter at 0 (not connected to any signal: see [`install_stop_handler`]).
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Adds one request (what the signal handler does); returns the new count.
    #[inline]
    pub fn request(&self) -> u32 {
        self.count.fetch_add(1, Ordering::SeqCst).saturating_add(1)
    }

    /// A controlled stop, unless a stop was already requested (so that a program-made
    /// request never escalates an operator's controlled stop into an immediate one).
    /// Returns whether this call made the request.
    pub fn request_controlled(&self) -> bool {
        self.count
            .compare_exchange(0, 1, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok()
    }

    /// Requests so far.
    #[inline]
    pub fn count(&self) -> u32 {
        self.count.load(Ordering::Relaxed)
    }

    /// The current level.
    #[inline]
    pub fn level(&self) -> StopLevel {
        StopLevel::from_count(self.count())
    }
}

/// The counter SIGQUIT's handler increments (set once, never freed: it lives as long as
/// the process).
static QUIT_TARGET: AtomicPtr<StopRequests> = AtomicPtr::new(std::ptr::null_mut());

extern "C" fn on_sigquit(_signal: libc::c_int) {
    // Async-signal-safe: one atomic load and one atomic increment.
    let target = QUIT_TARGET.load(Ordering::Acquire);
    if !target.is_null() {
        // SAFETY: set once from a leaked `Arc`, never freed.
        unsafe { (*target).request() };
    }
}

/// Installs the SIGINT/SIGTERM/SIGHUP/SIGQUIT handlers (once per process), ignores
/// SIGUSR1/SIGUSR2, and returns the counter.
pub fn install_stop_handler() -> Result<Arc<StopRequests>, RtError> {
    let stop = StopRequests::new();
    let s = Arc::clone(&stop);
    // `set_handler`, not `try_set_handler`: the latter refuses when a signal is ignored
    // (SIG_IGN), as SIGINT is for a background job of a shell script. A second call still
    // fails (one handler per process).
    ctrlc::set_handler(move || {
        s.request();
    })
    .map_err(|e| RtError::Signals(e.to_string()))?;
    let leaked = Arc::into_raw(Arc::clone(&stop)).cast_mut();
    QUIT_TARGET.store(leaked, Ordering::Release);
    // SAFETY: plain sigaction calls with a handler that only touches atomics.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = on_sigquit as *const () as libc::sighandler_t;
        action.sa_flags = libc::SA_RESTART;
        libc::sigemptyset(&mut action.sa_mask);
        if libc::sigaction(libc::SIGQUIT, &action, std::ptr::null_mut()) != 0 {
            return Err(RtError::Signals(format!(
                "sigaction(SIGQUIT): {}",
                std::io::Error::last_os_error()
            )));
        }
        libc::signal(libc::SIGUSR1, libc::SIG_IGN);
        libc::signal(libc::SIGUSR2, libc::SIG_IGN);
        // A file-size limit makes a write fail (EFBIG) instead of killing the daemon.
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    Ok(stop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels() {
        let s = StopRequests::new();
        assert_eq!(s.level(), StopLevel::None);
        let c = StopRequests::new();
        assert!(c.request_controlled());
        assert_eq!(c.level(), StopLevel::Controlled);
        assert_eq!(s.request(), 1);
        assert_eq!(s.level(), StopLevel::Controlled);
        s.request();
        assert_eq!(s.level(), StopLevel::Immediate);
        assert!(!s.request_controlled(), "never escalates");
        assert_eq!(s.count(), 2);
        s.request();
        assert_eq!(s.level(), StopLevel::Immediate);
        assert_eq!(s.count(), 3);
    }

    #[test]
    fn a_real_sigterm_is_counted() {
        // The only test in this binary that installs the handler (ctrlc allows one per process).
        let stop = install_stop_handler().expect("install");
        // SAFETY: sends SIGTERM to this process; the handler above catches it.
        unsafe {
            libc::kill(libc::getpid(), libc::SIGTERM);
        }
        let t0 = std::time::Instant::now();
        while stop.count() == 0 && t0.elapsed() < std::time::Duration::from_secs(5) {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert_eq!(stop.level(), StopLevel::Controlled);
        // SIGQUIT is a stop request too, SIGUSR1 is ignored (neither kills the process).
        // SAFETY: as above.
        unsafe {
            libc::kill(libc::getpid(), libc::SIGUSR1);
            libc::kill(libc::getpid(), libc::SIGQUIT);
        }
        let t0 = std::time::Instant::now();
        while stop.count() < 2 && t0.elapsed() < std::time::Duration::from_secs(5) {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        assert_eq!(stop.count(), 2);
        assert!(!stop.request_controlled(), "already stopping");
        assert!(
            install_stop_handler().is_err(),
            "a second handler is refused"
        );
    }
}
