//! Memory locking, stack pre-faulting and the SCHED_FIFO privilege check, with every errno
//! turned into a message that names the missing privilege and how to grant it.
//!
//! All of this runs at start-up (it allocates, reads `/proc`, and may spawn a probe thread),
//! never in the control cycle.

use std::io;

use serde::Serialize;

use super::RtError;

/// Linux capability numbers (`linux/capability.h`).
pub const CAP_IPC_LOCK: u32 = 14;
/// Linux capability numbers (`linux/capability.h`).
pub const CAP_SYS_NICE: u32 = 23;

/// A resource limit: a number or `RLIM_INFINITY`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Limit {
    Infinity,
    Value(u64),
}

impl Limit {
    fn from_raw(v: libc::rlim_t) -> Self {
        if v == libc::RLIM_INFINITY {
            Limit::Infinity
        } else {
            Limit::Value(v)
        }
    }

    /// `true` when the limit is at least `n`.
    pub fn allows(self, n: u64) -> bool {
        match self {
            Limit::Infinity => true,
            Limit::Value(v) => v >= n,
        }
    }
}

impl std::fmt::Display for Limit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Limit::Infinity => f.write_str("infinity"),
            Limit::Value(v) => write!(f, "{v}"),
        }
    }
}

/// The type of `getrlimit`'s resource argument: glibc and musl spell it differently.
#[cfg(target_env = "gnu")]
type RlimitResource = libc::__rlimit_resource_t;
#[cfg(not(target_env = "gnu"))]
type RlimitResource = libc::c_int;

/// The soft limit of `resource` (the one that applies).
fn soft_rlimit(resource: RlimitResource) -> io::Result<Limit> {
    let mut rl = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: `rl` is a valid, writable rlimit.
    let rc = unsafe { libc::getrlimit(resource, &mut rl) };
    if rc == 0 {
        Ok(Limit::from_raw(rl.rlim_cur))
    } else {
        Err(io::Error::last_os_error())
    }
}

/// `RLIMIT_MEMLOCK` soft limit, in bytes.
pub fn memlock_limit() -> io::Result<Limit> {
    soft_rlimit(libc::RLIMIT_MEMLOCK)
}

/// `RLIMIT_RTPRIO` soft limit (highest SCHED_FIFO priority allowed without CAP_SYS_NICE).
pub fn rtprio_limit() -> io::Result<Limit> {
    soft_rlimit(libc::RLIMIT_RTPRIO)
}

/// A `kB` field of `/proc/self/status` (`VmSize`, `VmLck`, `VmHWM`, ...), in bytes.
pub fn proc_status_kib_field(name: &str) -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    parse_status_kib(&s, name).map(|kib| kib * 1024)
}

fn parse_status_kib(status: &str, name: &str) -> Option<u64> {
    status.lines().find_map(|l| {
        let rest = l.strip_prefix(name)?.strip_prefix(':')?;
        rest.split_whitespace().next()?.parse().ok()
    })
}

/// Whether the calling thread has capability `cap` in its effective set.
pub fn has_capability(cap: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find_map(|l| {
                let hex = l.strip_prefix("CapEff:")?.trim();
                u64::from_str_radix(hex, 16).ok()
            })
        })
        .is_some_and(|bits| cap < 64 && bits & (1u64 << cap) != 0)
}

fn errno_name(e: i32) -> &'static str {
    match e {
        libc::EPERM => "EPERM",
        libc::ENOMEM => "ENOMEM",
        libc::EAGAIN => "EAGAIN",
        libc::EINVAL => "EINVAL",
        libc::ESRCH => "ESRCH",
        _ => "errno",
    }
}

fn mib_ceil(bytes: u64) -> u64 {
    bytes.div_ceil(1 << 20)
}

/// What [`lock_memory`] achieved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct MemoryLock {
    /// `VmLck` right after the call, bytes.
    pub locked_bytes: u64,
    /// `RLIMIT_MEMLOCK` soft limit.
    pub limit: Limit,
    /// The process has CAP_IPC_LOCK (the limit does not apply).
    pub cap_ipc_lock: bool,
}

/// The message for a failed `mlockall`, naming the privilege and the fix.
pub fn memlock_error(errno: i32) -> RtError {
    let limit = memlock_limit().unwrap_or(Limit::Value(0));
    let vm = proc_status_kib_field("VmSize").unwrap_or(0);
    let need_mib = mib_ceil(vm).max(1);
    let detail = match errno {
        libc::EPERM | libc::ENOMEM | libc::EAGAIN => format!(
            "{} ({errno}): needs CAP_IPC_LOCK or RLIMIT_MEMLOCK ≥ {need_mib} MiB (the process maps \
             {need_mib} MiB now, and MCL_FUTURE locks what it maps later; current RLIMIT_MEMLOCK \
             is {limit} bytes); run as root, grant with `setcap cap_ipc_lock=ep <binary>`, \
             or LimitMEMLOCK=infinity in the unit",
            errno_name(errno)
        ),
        _ => format!(
            "mlockall(MCL_CURRENT | MCL_FUTURE) failed: {}",
            io::Error::from_raw_os_error(errno)
        ),
    };
    RtError::MemoryLock { errno, detail }
}

/// The refusal of [`lock_memory`] under a finite `RLIMIT_MEMLOCK` without CAP_IPC_LOCK.
fn memlock_refused(limit_bytes: u64) -> RtError {
    let vm = proc_status_kib_field("VmSize").unwrap_or(0);
    let now_mib = mib_ceil(vm).max(1);
    RtError::MemoryLock {
        errno: libc::ENOMEM,
        detail: format!(
            "refused: RLIMIT_MEMLOCK is {limit_bytes} bytes and the process lacks CAP_IPC_LOCK; \
             with MCL_FUTURE every allocation past that limit would fail and abort the daemon \
             (it maps {now_mib} MiB now, more later). Needs CAP_IPC_LOCK or \
             RLIMIT_MEMLOCK=infinity; run as root, grant with `setcap cap_ipc_lock=ep <binary>`, \
             or LimitMEMLOCK=infinity in the unit"
        ),
    }
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page fault for memory that exists now or is
/// mapped later (heap growth, thread stacks). Call once, before the real-time thread starts.
///
/// Refused (with the same kind of message as an `EPERM`) when `RLIMIT_MEMLOCK` is finite
/// and the process lacks CAP_IPC_LOCK: `mlockall` would succeed while the process is small,
/// and a later allocation past the limit would then fail (an abort in Rust).
pub fn lock_memory() -> Result<MemoryLock, RtError> {
    let limit = memlock_limit().unwrap_or(Limit::Value(0));
    if let (false, Limit::Value(v)) = (has_capability(CAP_IPC_LOCK), limit) {
        return Err(memlock_refused(v));
    }
    // SAFETY: plain syscall without pointers.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc != 0 {
        let errno = io::Error::last_os_error().raw_os_error().unwrap_or(0);
        return Err(memlock_error(errno));
    }
    Ok(MemoryLock {
        locked_bytes: proc_status_kib_field("VmLck").unwrap_or(0),
        limit: memlock_limit().unwrap_or(Limit::Value(0)),
        cap_ipc_lock: has_capability(CAP_IPC_LOCK),
    })
}

/// `munlockall()`, for tests and the offline mode.
pub fn unlock_memory() {
    // SAFETY: plain syscall without pointers.
    unsafe {
        libc::munlockall();
    }
}

const PAGE: usize = 4096;

#[inline(never)]
fn touch_frames(remaining: usize) -> u8 {
    // One page-sized frame per call; `black_box` forces the zeroing writes to happen, so
    // each page of the stack is written (faulted in) once.
    let mut page = [0u8; PAGE];
    std::hint::black_box(&mut page);
    if remaining > PAGE {
        let below = touch_frames(remaining - PAGE);
        std::hint::black_box(page[0] ^ below)
    } else {
        page[0]
    }
}

/// Writes `bytes` of the calling thread's stack below the current frame, so that those
/// pages are resident before the control loop starts (a page fault in the loop costs
/// microseconds). Keep `bytes` well below the thread's stack size (leave ≥ 64 KiB).
/// Returns the number of bytes touched.
pub fn prefault_stack(bytes: usize) -> usize {
    if bytes == 0 {
        return 0;
    }
    std::hint::black_box(touch_frames(bytes));
    bytes.div_ceil(PAGE) * PAGE
}

/// What [`check_realtime`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct RealtimeCheck {
    pub priority: u8,
    pub rlimit_rtprio: Limit,
    pub cap_sys_nice: bool,
    /// `sched_get_priority_max(SCHED_FIFO)`, 99 on Linux.
    pub max_priority: i32,
}

/// The message for a failed `pthread_setschedparam(SCHED_FIFO, priority)`.
pub fn realtime_error(priority: u8, errno: i32) -> RtError {
    let limit = rtprio_limit().unwrap_or(Limit::Value(0));
    let cap = has_capability(CAP_SYS_NICE);
    let detail = if errno == libc::EPERM && !cap && !limit.allows(u64::from(priority)) {
        format!(
            "EPERM: needs CAP_SYS_NICE or RLIMIT_RTPRIO ≥ {priority} (current RLIMIT_RTPRIO is \
             {limit}); run as root, grant with `setcap cap_sys_nice=ep <binary>`, or \
             LimitRTPRIO={priority} in the unit (or pass --no-rt to run without real-time \
             scheduling)"
        )
    } else if errno == libc::EPERM {
        format!(
            "EPERM although CAP_SYS_NICE={cap} and RLIMIT_RTPRIO={limit}: real-time scheduling is \
             refused by the environment: RestrictRealtime=yes in the unit, a seccomp filter, or \
             RT group scheduling with no runtime for this cgroup (cgroup v1 cpu.rt_runtime_us = 0; \
             give it runtime or move the service to the root cpu cgroup)"
        )
    } else if errno == libc::EINVAL {
        format!("EINVAL: priority {priority} is outside SCHED_FIFO's range 1..=99")
    } else {
        format!(
            "pthread_setschedparam failed: {}",
            io::Error::from_raw_os_error(errno)
        )
    };
    RtError::Realtime {
        priority,
        errno: Some(errno),
        detail,
    }
}

/// Checks that this process may run a thread as SCHED_FIFO at `priority`: the range, then
/// CAP_SYS_NICE / RLIMIT_RTPRIO, then a probe (a short-lived thread that switches itself to
/// SCHED_FIFO `priority` and exits), which also catches cgroup and seccomp refusals.
pub fn check_realtime(priority: u8) -> Result<RealtimeCheck, RtError> {
    // SAFETY: plain syscall.
    let max = unsafe { libc::sched_get_priority_max(libc::SCHED_FIFO) };
    // SAFETY: plain syscall.
    let min = unsafe { libc::sched_get_priority_min(libc::SCHED_FIFO) };
    if i32::from(priority) < min || i32::from(priority) > max {
        return Err(RtError::Realtime {
            priority,
            errno: None,
            detail: format!("priority {priority} is outside SCHED_FIFO's range {min}..={max}"),
        });
    }
    let check = RealtimeCheck {
        priority,
        rlimit_rtprio: rtprio_limit().unwrap_or(Limit::Value(0)),
        cap_sys_nice: has_capability(CAP_SYS_NICE),
        max_priority: max,
    };
    if !check.cap_sys_nice && !check.rlimit_rtprio.allows(u64::from(priority)) {
        return Err(realtime_error(priority, libc::EPERM));
    }
    let probe = std::thread::Builder::new()
        .name("rt-probe".into())
        .stack_size(64 * 1024)
        .spawn(move || {
            // SAFETY: sched_param is plain old data; musl has more fields than glibc.
            let mut param: libc::sched_param = unsafe { std::mem::zeroed() };
            param.sched_priority = i32::from(priority);
            // SAFETY: `param` is valid; the thread changes only its own policy and exits.
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) }
        })
        .map_err(|source| RtError::Spawn {
            name: "rt-probe".into(),
            source,
        })?;
    match probe.join() {
        Ok(0) => Ok(check),
        Ok(errno) => Err(realtime_error(priority, errno)),
        Err(_) => Err(RtError::Panicked("rt-probe".into())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_status_fields() {
        let s = "Name:\tx\nVmSize:\t  123456 kB\nVmLck:\t       0 kB\nVmHWM:\t 42 kB\n";
        assert_eq!(parse_status_kib(s, "VmSize"), Some(123456));
        assert_eq!(parse_status_kib(s, "VmLck"), Some(0));
        assert_eq!(parse_status_kib(s, "VmHWM"), Some(42));
        assert_eq!(parse_status_kib(s, "VmRSS"), None);
    }

    #[test]
    fn messages_name_the_privilege_and_the_fix() {
        let m = memlock_error(libc::EPERM).to_string();
        assert!(m.contains("CAP_IPC_LOCK"), "{m}");
        assert!(m.contains("RLIMIT_MEMLOCK"), "{m}");
        assert!(m.contains("LimitMEMLOCK=infinity"), "{m}");
        assert!(m.contains("setcap cap_ipc_lock"), "{m}");
        let m = realtime_error(80, libc::EPERM).to_string();
        assert!(m.contains("80"), "{m}");
        assert!(m.contains("SCHED_FIFO"), "{m}");
        let m = realtime_error(120, libc::EINVAL).to_string();
        assert!(m.contains("range"), "{m}");
    }

    #[test]
    fn finite_memlock_refusal_names_the_fix() {
        let m = memlock_refused(8 << 20).to_string();
        assert!(m.contains("8388608"), "{m}");
        assert!(m.contains("CAP_IPC_LOCK"), "{m}");
        assert!(m.contains("LimitMEMLOCK=infinity"), "{m}");
    }

    #[test]
    fn out_of_range_priority_is_refused() {
        assert!(check_realtime(0).is_err());
        assert!(check_realtime(100).is_err());
    }

    #[test]
    fn prefault_touches_whole_pages() {
        assert_eq!(prefault_stack(0), 0);
        assert_eq!(prefault_stack(1), 4096);
        assert_eq!(prefault_stack(256 * 1024), 256 * 1024);
    }

    #[test]
    fn limits_compare() {
        assert!(Limit::Infinity.allows(u64::MAX));
        assert!(Limit::Value(80).allows(80));
        assert!(!Limit::Value(0).allows(1));
    }
}
