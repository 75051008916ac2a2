//! SIGINT / SIGTERM / SIGHUP (ctrlc with the `termination` feature) → a stop-request
//! counter. The handler only increments an [`AtomicU32`]: 1 request is a controlled stop
//! (ramp torque down, disable the drives, flush the files), 2 or more an immediate stop
//! (torque to zero now).
//!
//! Install it from `main` before any real-time thread exists: ctrlc spawns its own thread,
//! which inherits the scheduling policy of the thread that installs it.

use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};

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

/// Installs the SIGINT/SIGTERM/SIGHUP handler (once per process) and returns its counter.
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
    Ok(stop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels() {
        let s = StopRequests::new();
        assert_eq!(s.level(), StopLevel::None);
        assert_eq!(s.request(), 1);
        assert_eq!(s.level(), StopLevel::Controlled);
        s.request();
        assert_eq!(s.level(), StopLevel::Immediate);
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
        assert!(
            install_stop_handler().is_err(),
            "a second handler is refused"
        );
    }
}
