//! The configuration against this host (the config crate's checks are host-independent):
//! what `check-config` lists and what `run` and `serve` check before they touch a drive.

use dualv_config::{Config, ConfigError, ConfigErrors, ErrorKind};

/// What this host cannot give the configuration, as configuration errors.
pub fn host_errors(cfg: &Config) -> Vec<ConfigError> {
    let mut errors = Vec::new();
    let cpu = cfg.realtime.cpu;
    if cpu >= 0 {
        let allowed = allowed_cpus();
        if !allowed.is_empty() && !allowed.contains(&(cpu as usize)) {
            errors.push(cfg.key_error(
                ErrorKind::Host,
                "realtime.cpu",
                format!(
                    "`realtime.cpu` = {cpu} is not a CPU this process may run on: this host allows {} ({} CPU{}); pin to one of them or set -1 (no pinning)",
                    cpu_list(&allowed),
                    allowed.len(),
                    if allowed.len() == 1 { "" } else { "s" }
                ),
            ));
        }
    }
    errors
}

/// The checks of the configuration against this host (the config crate's checks are
/// host-independent): an error naming the file, the key and what the host allows. `run`
/// calls this before it touches a drive.
pub fn host_checks(cfg: &Config) -> Result<(), String> {
    let errors = host_errors(cfg);
    if errors.is_empty() {
        Ok(())
    } else {
        Err(ConfigErrors { errors }.to_string())
    }
}

/// The CPUs this process may run on (its affinity mask), empty if unknown.
#[cfg(target_os = "linux")]
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: `set` is a plain bit set the kernel fills; its size is passed.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Vec::new();
    }
    (0..libc::CPU_SETSIZE as usize)
        // SAFETY: `i` is below CPU_SETSIZE, the size of `set`.
        .filter(|&i| unsafe { libc::CPU_ISSET(i, &set) })
        .collect()
}

/// The CPUs this process may run on: 0 .. available parallelism.
#[cfg(not(target_os = "linux"))]
pub fn allowed_cpus() -> Vec<usize> {
    std::thread::available_parallelism().map_or_else(|_| Vec::new(), |n| (0..n.get()).collect())
}

/// `0-1`, `0,2-3`.
pub fn cpu_list(cpus: &[usize]) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cpus.len() {
        let start = cpus[i];
        let mut end = start;
        while i + 1 < cpus.len() && cpus[i + 1] == end + 1 {
            i += 1;
            end = cpus[i];
        }
        parts.push(if start == end {
            format!("CPU {start}")
        } else {
            format!("CPUs {start}-{end}")
        });
        i += 1;
    }
    parts.join(", ")
}
