//! The configuration's `[realtime]` section → the real-time loop's [`RtConfig`], for `run`
//! and `serve`.

use std::path::Path;
use std::time::Duration;

use dualv_config::Config;

use crate::rt::{self, RtConfig, RtMode, RtThreadConfig, StopTimeout};

/// The real-time settings of the configuration's `[realtime]` section, for `run` and
/// `serve`: `no_rt` disables SCHED_FIFO and locked memory (loudly); a controlled stop
/// is cut short after `stop_limit_s`, counted in the reference's own time base (executed
/// cycles when `cycle_time`, else the wall clock: a host that cannot keep real time must
/// not cut a ramp that is counted in cycles).
pub fn rt_config(
    cfg: &Config,
    no_rt: bool,
    cycle_time: bool,
    stop_limit_s: f64,
    out_dir: &Path,
) -> RtConfig {
    let rt_cfg = &cfg.realtime;
    let rate_hz = cfg.control.rate_hz;
    let mode = if no_rt {
        tracing::warn!(
            "!!! --no-rt: running WITHOUT real-time scheduling or locked memory; timing is not guaranteed; development only !!!"
        );
        RtMode::Disabled
    } else {
        RtMode::Required
    };
    RtConfig {
        rate_hz,
        overrun: match rt_cfg.overrun_policy {
            dualv_config::OverrunPolicy::Skip => rt::OverrunPolicy::Skip,
            dualv_config::OverrunPolicy::RunLate => rt::OverrunPolicy::RunLate,
        },
        thread: RtThreadConfig {
            priority: rt_cfg.priority,
            cpu: rt_cfg.cpu,
            mode,
            ..RtThreadConfig::default()
        },
        lock_memory: rt_cfg.lock_memory && !no_rt,
        ring_capacity: rt_cfg.telemetry_ring_capacity as usize,
        stop_timeout: if cycle_time {
            StopTimeout::Cycles((stop_limit_s * rate_hz).ceil() as u64)
        } else {
            StopTimeout::Wall(Duration::from_secs_f64(stop_limit_s))
        },
        out_dir: Some(out_dir.to_path_buf()),
        ..RtConfig::default()
    }
}
