//! Spawning threads: the control thread (SCHED_FIFO at a configured priority via
//! `thread-priority`, optionally pinned to one CPU, stack pre-faulted) and the non-RT
//! helpers (small stacks: `mlockall(MCL_FUTURE)` locks every thread's whole stack).

use std::thread::JoinHandle;

use serde::{Deserialize, Serialize};
use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadBuilder, ThreadPriority, ThreadPriorityValue,
    ThreadSchedulePolicy,
};

use super::RtError;
use super::privileges::{prefault_stack, realtime_error};

/// Stack size for the non-RT helper threads (logger, supervisor).
pub const SMALL_STACK: usize = 256 * 1024;

/// How strictly real-time scheduling is required.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RtMode {
    /// SCHED_FIFO or fail (the default for the service).
    #[default]
    Required,
    /// Try SCHED_FIFO; if refused, warn loudly and run as SCHED_OTHER (`--no-rt`).
    BestEffort,
    /// Do not even try (offline runs, CI without privileges).
    Disabled,
}

/// The control thread's settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtThreadConfig {
    pub name: String,
    /// SCHED_FIFO priority, 1..=99 (must be ≤ the unit's LimitRTPRIO without CAP_SYS_NICE).
    pub priority: u8,
    /// CPU to pin to, -1 for none.
    pub cpu: i32,
    pub mode: RtMode,
    /// Thread stack size, bytes.
    pub stack_size: usize,
    /// Bytes of stack written before the loop starts (≤ stack_size − 64 KiB).
    pub prefault_bytes: usize,
}

impl Default for RtThreadConfig {
    fn default() -> Self {
        Self {
            name: "dualv-control".into(),
            priority: 80,
            cpu: -1,
            mode: RtMode::Required,
            stack_size: 2 << 20,
            prefault_bytes: 1 << 20,
        }
    }
}

/// What the control thread got, passed to its body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct RtThreadInfo {
    /// The thread runs SCHED_FIFO (read back from the kernel).
    pub realtime: bool,
    /// Its SCHED_FIFO priority (0 when not real-time).
    pub priority: u8,
    /// The CPU it is pinned to, -1 for none.
    pub cpu: i32,
    /// Bytes of stack pre-faulted.
    pub prefaulted_bytes: usize,
    /// Kernel thread id (for `chrt -p`, `taskset -p`, `/proc/PID/task/TID`).
    pub tid: i32,
}

fn map_priority_error(priority: u8, e: &thread_priority::Error) -> RtError {
    match e {
        thread_priority::Error::OS(errno) => realtime_error(priority, *errno),
        other => RtError::Realtime {
            priority,
            errno: None,
            detail: other.to_string(),
        },
    }
}

/// Pins the calling thread to `cpu` (`-1`: no-op).
pub fn pin_current_thread(cpu: i32) -> Result<(), RtError> {
    if cpu < 0 {
        return Ok(());
    }
    let max = 8 * std::mem::size_of::<libc::cpu_set_t>();
    if cpu as usize >= max {
        return Err(RtError::Affinity {
            cpu,
            detail: format!("CPU numbers go up to {}", max - 1),
        });
    }
    // SAFETY: cpu_set_t is plain data; zeroed is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `cpu` < CPU_SETSIZE, checked above.
    unsafe { libc::CPU_SET(cpu as usize, &mut set) };
    // SAFETY: `set` is a valid cpu_set_t of the size passed.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        let e = std::io::Error::last_os_error();
        // SAFETY: plain sysconf.
        let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
        Err(RtError::Affinity {
            cpu,
            detail: format!(
                "{e}: the CPU must exist and be in the allowed set (online CPUs: {online}; \
                 check CPUAffinity= in the unit and `taskset -p $$`)"
            ),
        })
    }
}

/// The calling thread's scheduling policy and priority, as the kernel sees it.
pub fn current_policy() -> (i32, i32) {
    let mut policy = 0;
    // SAFETY: sched_param is plain old data; musl has more fields than glibc.
    let mut param: libc::sched_param = unsafe { std::mem::zeroed() };
    // SAFETY: valid out-pointers for the calling thread.
    let rc = unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
    if rc == 0 {
        (policy, param.sched_priority)
    } else {
        (-1, 0)
    }
}

fn current_tid() -> i32 {
    // SAFETY: gettid has no failure mode.
    unsafe { libc::gettid() }
}

/// Sets the calling thread's timer slack to 1 ns (SCHED_OTHER threads default to 50 µs,
/// which would add up to 50 µs to every absolute sleep).
pub fn minimise_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes one unsigned long.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong);
    }
}

/// Spawns the control thread. In the new thread, before `body` runs: the SCHED_FIFO result
/// is checked ([`RtMode::Required`]: the thread ends with the error and `body` never runs;
/// [`RtMode::BestEffort`]: a loud warning, then SCHED_OTHER with 1 ns timer slack), the
/// thread is pinned (`cpu` ≥ 0; a failure always ends it: the CPU was asked for explicitly),
/// and `prefault_bytes` of its stack are written. The join handle yields `body`'s value or
/// the set-up error.
pub fn spawn_rt<F, T>(
    cfg: &RtThreadConfig,
    body: F,
) -> Result<JoinHandle<Result<T, RtError>>, RtError>
where
    F: FnOnce(RtThreadInfo) -> T + Send + 'static,
    T: Send + 'static,
{
    let priority = cfg.priority;
    let mode = cfg.mode;
    let cpu = cfg.cpu;
    let prefault = cfg
        .prefault_bytes
        .min(cfg.stack_size.saturating_sub(64 * 1024));
    let mut builder = ThreadBuilder::default()
        .name(cfg.name.clone())
        .stack_size(cfg.stack_size);
    if mode != RtMode::Disabled {
        if !(1..=99).contains(&priority) {
            return Err(RtError::Realtime {
                priority,
                errno: None,
                detail: "SCHED_FIFO priorities go from 1 to 99".into(),
            });
        }
        let value =
            ThreadPriorityValue::try_from(priority).map_err(|detail| RtError::Realtime {
                priority,
                errno: None,
                detail,
            })?;
        // `.policy()` needs `.priority()` too (thread-priority panics otherwise).
        builder = builder
            .policy(ThreadSchedulePolicy::Realtime(
                RealtimeThreadSchedulePolicy::Fifo,
            ))
            .priority(ThreadPriority::Crossplatform(value));
    }
    let name = cfg.name.clone();
    builder
        .spawn(move |set_result: Result<(), thread_priority::Error>| {
            match (mode, set_result) {
                (RtMode::Disabled, _) => minimise_timer_slack(),
                (_, Ok(())) => {}
                (RtMode::Required, Err(e)) => return Err(map_priority_error(priority, &e)),
                (RtMode::BestEffort, Err(e)) => {
                    let err = map_priority_error(priority, &e);
                    tracing::warn!(
                        "!!! NOT REAL-TIME: {err}. Continuing as SCHED_OTHER because real-time was \
                         made optional (--no-rt); expect wake-up latencies of milliseconds under load !!!"
                    );
                    minimise_timer_slack();
                }
            }
            pin_current_thread(cpu)?;
            let prefaulted_bytes = prefault_stack(prefault);
            let (policy, prio) = current_policy();
            let realtime = policy == libc::SCHED_FIFO;
            let info = RtThreadInfo {
                realtime,
                priority: if realtime { prio.clamp(0, 99) as u8 } else { 0 },
                cpu,
                prefaulted_bytes,
                tid: current_tid(),
            };
            Ok(body(info))
        })
        .map_err(|source| RtError::Spawn { name, source })
}

/// Spawns a non-RT helper thread with a small stack (SCHED_OTHER, inherited from the caller:
/// spawn helpers from main, never from the control thread).
pub fn spawn_helper<F, T>(name: &str, stack_size: usize, body: F) -> Result<JoinHandle<T>, RtError>
where
    F: FnOnce() -> T + Send + 'static,
    T: Send + 'static,
{
    std::thread::Builder::new()
        .name(name.into())
        .stack_size(stack_size)
        .spawn(body)
        .map_err(|source| RtError::Spawn {
            name: name.into(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disabled_mode_runs_as_other_with_the_stack_prefaulted() {
        let cfg = RtThreadConfig {
            mode: RtMode::Disabled,
            stack_size: 512 * 1024,
            prefault_bytes: 1 << 20, // clamped to stack − 64 KiB
            ..RtThreadConfig::default()
        };
        let h = spawn_rt(&cfg, |info| info).expect("spawn");
        let info = h.join().expect("join").expect("setup");
        assert!(!info.realtime);
        assert_eq!(info.priority, 0);
        assert_eq!(info.prefaulted_bytes, 448 * 1024);
        assert!(info.tid > 0);
    }

    #[test]
    fn best_effort_always_runs_the_body() {
        let cfg = RtThreadConfig {
            mode: RtMode::BestEffort,
            priority: 10,
            ..RtThreadConfig::default()
        };
        let h = spawn_rt(&cfg, |info| info.realtime).expect("spawn");
        let realtime = h.join().expect("join").expect("setup");
        // Real-time exactly when this process may use SCHED_FIFO 10.
        assert_eq!(
            realtime,
            super::super::privileges::check_realtime(10).is_ok()
        );
    }

    #[test]
    fn required_mode_fails_clearly_or_runs_fifo() {
        let cfg = RtThreadConfig {
            mode: RtMode::Required,
            priority: 10,
            ..RtThreadConfig::default()
        };
        let h = spawn_rt(&cfg, |info| info).expect("spawn");
        match h.join().expect("join") {
            Ok(info) => {
                assert!(info.realtime);
                assert_eq!(info.priority, 10);
            }
            Err(e) => assert!(e.to_string().contains("SCHED_FIFO"), "{e}"),
        }
    }

    #[test]
    fn bad_priority_and_cpu_are_refused() {
        let cfg = RtThreadConfig {
            priority: 0,
            ..RtThreadConfig::default()
        };
        assert!(spawn_rt(&cfg, |_| ()).is_err());
        assert!(pin_current_thread(100_000).is_err());
        let cfg = RtThreadConfig {
            mode: RtMode::Disabled,
            cpu: 1000,
            ..RtThreadConfig::default()
        };
        let h = spawn_rt(&cfg, |_| ()).expect("spawn");
        let e = h
            .join()
            .expect("join")
            .expect_err("cpu 1000 does not exist");
        assert!(e.to_string().contains("CPU 1000"), "{e}");
    }

    #[test]
    fn pinning_to_cpu0_works() {
        let h = spawn_helper("pin-test", SMALL_STACK, || pin_current_thread(0)).expect("spawn");
        assert!(h.join().expect("join").is_ok());
    }
}
