//! The supervisor thread's systemd side: `READY=1` once the control loop runs (first
//! heartbeat advance), `WATCHDOG=1` every WatchdogSec/2 *only while the heartbeat advances*
//! (a stalled control thread stops the pings and systemd restarts the service), `STATUS=`
//! with the state and cycle count, `STOPPING=1` as soon as the loop has ended (see
//! [`Heartbeat::finish`]) or at the latest when the supervisor is stopped. Nothing at all when
//! `NOTIFY_SOCKET` is unset (no thread is started).
//!
//! sd-notify allocates and makes syscalls: it is called from this thread only, never from
//! the control thread, which only writes the [`Heartbeat`] (two relaxed atomic stores).
//! The supervisor installs nothing (signals are `signals.rs`, from main).

use std::io;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;

use super::RtError;
use super::thread::{SMALL_STACK, spawn_helper};

/// The run state shared with the control step (one definition, in `control::sequencer`).
pub use crate::control::sequencer::RunState;

/// Written by the control thread every cycle, read by the supervisor.
#[derive(Debug, Default)]
pub struct Heartbeat {
    cycles: AtomicU64,
    state: AtomicU8,
    finished: AtomicBool,
}

impl Heartbeat {
    /// Cycle 0, state `Init`.
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// One cycle done (`cycles` = cycles executed so far), in `state`. Two atomic stores.
    #[inline]
    pub fn beat(&self, cycles: u64, state: RunState) {
        self.state.store(state as u8, Ordering::Relaxed);
        self.cycles.store(cycles, Ordering::Release);
    }

    /// Sets the state without counting a cycle.
    #[inline]
    pub fn set_state(&self, state: RunState) {
        self.state.store(state as u8, Ordering::Relaxed);
    }

    /// Cycles executed so far.
    #[inline]
    pub fn cycles(&self) -> u64 {
        self.cycles.load(Ordering::Acquire)
    }

    /// The last state written.
    #[inline]
    pub fn state(&self) -> RunState {
        RunState::from_u8(self.state.load(Ordering::Relaxed))
    }

    /// The loop has ended (set by the control thread right after its last cycle): the
    /// supervisor sends `STOPPING=1` at once, which also ends systemd's watchdog, so that a
    /// slow shut-down (drive disable, file flush) is not mistaken for a hang.
    #[inline]
    pub fn finish(&self) {
        self.finished.store(true, Ordering::Release);
    }

    /// Whether [`finish`](Self::finish) was called.
    #[inline]
    pub fn is_finished(&self) -> bool {
        self.finished.load(Ordering::Acquire)
    }
}

/// One message to the service manager.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Notice {
    Ready,
    Watchdog,
    Stopping,
    Status(String),
}

/// Where notices go.
#[derive(Debug, Clone)]
pub enum NotifySink {
    /// `sd_notify::notify` to `$NOTIFY_SOCKET`.
    SdNotify,
    /// Kept in memory (tests).
    Capture(Arc<Mutex<Vec<Notice>>>),
}

impl NotifySink {
    fn send(&self, notices: &[Notice]) -> io::Result<()> {
        match self {
            NotifySink::SdNotify => {
                let states: Vec<sd_notify::NotifyState<'_>> = notices
                    .iter()
                    .map(|n| match n {
                        Notice::Ready => sd_notify::NotifyState::Ready,
                        Notice::Watchdog => sd_notify::NotifyState::Watchdog,
                        Notice::Stopping => sd_notify::NotifyState::Stopping,
                        Notice::Status(s) => sd_notify::NotifyState::Status(s),
                    })
                    .collect();
                sd_notify::notify(&states)
            }
            NotifySink::Capture(v) => {
                if let Ok(mut v) = v.lock() {
                    v.extend_from_slice(notices);
                }
                Ok(())
            }
        }
    }
}

/// Supervisor settings.
#[derive(Debug, Clone)]
pub struct SupervisorConfig {
    /// Talk to the service manager at all (`NOTIFY_SOCKET` set).
    pub enabled: bool,
    /// `WatchdogSec` of the unit (`WATCHDOG_USEC` for this PID), pinged every half of it.
    pub watchdog: Option<Duration>,
    /// How often the heartbeat is looked at.
    pub poll: Duration,
    /// How often `STATUS=` is refreshed.
    pub status_every: Duration,
    pub sink: NotifySink,
}

impl SupervisorConfig {
    /// From the environment systemd sets: `NOTIFY_SOCKET`, `WATCHDOG_USEC`/`WATCHDOG_PID`.
    pub fn from_env() -> Self {
        Self {
            enabled: std::env::var_os("NOTIFY_SOCKET").is_some(),
            watchdog: sd_notify::watchdog_enabled(),
            poll: Duration::from_millis(20),
            status_every: Duration::from_secs(1),
            sink: NotifySink::SdNotify,
        }
    }
}

/// What the supervisor sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct SupervisorReport {
    pub ready_sent: bool,
    pub watchdog_pings: u64,
    /// Ping times skipped because the heartbeat had not advanced.
    pub stalls: u64,
    pub notify_errors: u64,
}

/// A running supervisor (or none, without `NOTIFY_SOCKET`).
#[derive(Debug)]
pub struct SupervisorHandle {
    stop: Arc<AtomicBool>,
    join: Option<JoinHandle<SupervisorReport>>,
}

impl SupervisorHandle {
    /// `false` when nothing was started (no `NOTIFY_SOCKET`).
    pub fn is_active(&self) -> bool {
        self.join.is_some()
    }

    /// Sends `STOPPING=1` and ends the thread.
    pub fn stop(self) -> Result<SupervisorReport, RtError> {
        self.stop.store(true, Ordering::Release);
        match self.join {
            None => Ok(SupervisorReport::default()),
            Some(j) => {
                j.thread().unpark();
                j.join().map_err(|_| RtError::Panicked("supervisor".into()))
            }
        }
    }
}

fn status_text(state: RunState, cycles: u64) -> String {
    format!("{} (cycle {cycles})", state.as_str())
}

/// Starts the supervisor thread (unless `cfg.enabled` is false).
pub fn spawn_supervisor(
    heartbeat: Arc<Heartbeat>,
    cfg: SupervisorConfig,
) -> Result<SupervisorHandle, RtError> {
    let stop = Arc::new(AtomicBool::new(false));
    if !cfg.enabled {
        return Ok(SupervisorHandle { stop, join: None });
    }
    let stop2 = Arc::clone(&stop);
    let join = spawn_helper("dualv-supervisor", SMALL_STACK, move || {
        let mut rep = SupervisorReport::default();
        let send = |rep: &mut SupervisorReport, n: &[Notice]| {
            if cfg.sink.send(n).is_err() {
                rep.notify_errors += 1;
            }
        };
        let ping_every = cfg.watchdog.map(|w| w / 2);
        let mut next_ping = Instant::now();
        let mut next_status = Instant::now();
        let mut last_ping_cycles = 0u64;
        let mut last_status = String::new();
        let mut stalled = false;
        let mut stopping_sent = false;
        while !stop2.load(Ordering::Acquire) {
            let now = Instant::now();
            let cycles = heartbeat.cycles();
            let state = heartbeat.state();
            if heartbeat.is_finished() {
                if !stopping_sent {
                    let s = format!("stopping after {cycles} cycles ({})", state.as_str());
                    send(&mut rep, &[Notice::Stopping, Notice::Status(s)]);
                    stopping_sent = true;
                }
                std::thread::park_timeout(cfg.poll);
                continue;
            }
            if !rep.ready_sent && cycles > 0 {
                last_status = status_text(state, cycles);
                send(
                    &mut rep,
                    &[Notice::Ready, Notice::Status(last_status.clone())],
                );
                rep.ready_sent = true;
                next_status = now + cfg.status_every;
            }
            if let Some(every) = ping_every.filter(|_| rep.ready_sent && now >= next_ping) {
                if cycles != last_ping_cycles {
                    send(&mut rep, &[Notice::Watchdog]);
                    rep.watchdog_pings += 1;
                    last_ping_cycles = cycles;
                    stalled = false;
                } else {
                    rep.stalls += 1;
                    if !stalled {
                        stalled = true;
                        last_status = format!(
                            "{}: control loop stalled, watchdog not fed",
                            status_text(state, cycles)
                        );
                        send(&mut rep, &[Notice::Status(last_status.clone())]);
                    }
                }
                next_ping = now + every;
            }
            if rep.ready_sent && now >= next_status && !stalled {
                let s = status_text(state, cycles);
                if s != last_status {
                    send(&mut rep, &[Notice::Status(s.clone())]);
                    last_status = s;
                }
                next_status = now + cfg.status_every;
            }
            std::thread::park_timeout(cfg.poll);
        }
        if !stopping_sent {
            let s = format!("stopping after {} cycles", heartbeat.cycles());
            send(&mut rep, &[Notice::Stopping, Notice::Status(s)]);
        }
        rep
    })?;
    Ok(SupervisorHandle {
        stop,
        join: Some(join),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn capture_cfg(watchdog: Option<Duration>) -> (SupervisorConfig, Arc<Mutex<Vec<Notice>>>) {
        let v = Arc::new(Mutex::new(Vec::new()));
        (
            SupervisorConfig {
                enabled: true,
                watchdog,
                poll: Duration::from_millis(2),
                status_every: Duration::from_millis(10),
                sink: NotifySink::Capture(Arc::clone(&v)),
            },
            v,
        )
    }

    fn count(v: &Mutex<Vec<Notice>>, n: &Notice) -> usize {
        v.lock().expect("lock").iter().filter(|x| *x == n).count()
    }

    #[test]
    fn disabled_without_notify_socket() {
        let cfg = SupervisorConfig {
            enabled: false,
            ..SupervisorConfig::from_env()
        };
        let h = spawn_supervisor(Heartbeat::new(), cfg).expect("spawn");
        assert!(!h.is_active());
        assert_eq!(h.stop().expect("stop"), SupervisorReport::default());
    }

    #[test]
    fn ready_after_first_beat_and_pings_only_while_advancing() {
        let hb = Heartbeat::new();
        let (cfg, log) = capture_cfg(Some(Duration::from_millis(20)));
        let h = spawn_supervisor(Arc::clone(&hb), cfg).expect("spawn");
        std::thread::sleep(Duration::from_millis(50));
        assert_eq!(
            count(&log, &Notice::Ready),
            0,
            "no READY before the loop runs"
        );
        assert_eq!(count(&log, &Notice::Watchdog), 0);
        // The loop runs: beat for 200 ms.
        let t0 = Instant::now();
        let mut c = 0;
        while t0.elapsed() < Duration::from_millis(200) {
            c += 1;
            hb.beat(c, RunState::Running);
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(count(&log, &Notice::Ready), 1);
        let pings = count(&log, &Notice::Watchdog);
        assert!(pings >= 5, "pings every 10 ms while beating, got {pings}");
        // Stall: no more pings.
        std::thread::sleep(Duration::from_millis(30));
        let before = count(&log, &Notice::Watchdog);
        std::thread::sleep(Duration::from_millis(100));
        assert_eq!(
            count(&log, &Notice::Watchdog),
            before,
            "no ping while stalled"
        );
        let rep = h.stop().expect("stop");
        assert!(rep.ready_sent);
        assert!(rep.stalls > 0);
        let log = log.lock().expect("lock");
        assert!(
            log.iter()
                .any(|n| matches!(n, Notice::Status(s) if s.contains("running")))
        );
        assert!(
            log.iter()
                .any(|n| matches!(n, Notice::Status(s) if s.contains("stalled")))
        );
        assert_eq!(log.iter().filter(|n| **n == Notice::Stopping).count(), 1);
    }

    #[test]
    fn stopping_is_sent_as_soon_as_the_loop_ends() {
        let hb = Heartbeat::new();
        let (cfg, log) = capture_cfg(Some(Duration::from_millis(20)));
        let h = spawn_supervisor(Arc::clone(&hb), cfg).expect("spawn");
        for c in 1..=30 {
            hb.beat(c, RunState::Running);
            std::thread::sleep(Duration::from_millis(1));
        }
        hb.finish();
        let t0 = Instant::now();
        while count(&log, &Notice::Stopping) == 0 && t0.elapsed() < Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(
            count(&log, &Notice::Stopping),
            1,
            "STOPPING=1 before the supervisor is stopped"
        );
        let pings = count(&log, &Notice::Watchdog);
        std::thread::sleep(Duration::from_millis(60));
        assert_eq!(
            count(&log, &Notice::Watchdog),
            pings,
            "no ping after the loop ended"
        );
        let rep = h.stop().expect("stop");
        assert_eq!(rep.stalls, 0, "an ended loop is not a stall");
        assert_eq!(count(&log, &Notice::Stopping), 1, "sent once");
    }

    #[test]
    fn heartbeat_roundtrip() {
        let hb = Heartbeat::new();
        assert_eq!(hb.cycles(), 0);
        assert_eq!(hb.state(), RunState::Init);
        hb.beat(7, RunState::Fault);
        assert_eq!(hb.cycles(), 7);
        assert_eq!(hb.state(), RunState::Fault);
        for v in 0..=9u8 {
            assert_eq!(RunState::from_u8(v) as u8, v);
        }
        assert_eq!(RunState::from_u8(10), RunState::Fault);
    }
}
