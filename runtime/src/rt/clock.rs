//! The periodic timer: absolute deadlines on `CLOCK_MONOTONIC`, slept to with
//! `clock_nanosleep(TIMER_ABSTIME)` (no drift, unlike a relative sleep), looping on `EINTR`.
//!
//! Every wake-up reports its latency (now − deadline, ns). A deadline that has already
//! passed when [`PeriodicTimer::wait`] is called is an *overrun*; what happens then is the
//! [`OverrunPolicy`], and every overrun is counted. Nothing here allocates, locks or panics.

use serde::{Deserialize, Serialize};

use super::RtError;

const NS_PER_S: i64 = 1_000_000_000;

/// `CLOCK_MONOTONIC` now, in ns (vDSO, no syscall on x86-64).
#[inline]
pub fn monotonic_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec * NS_PER_S + ts.tv_nsec
}

/// Sleeps until the absolute `CLOCK_MONOTONIC` time `deadline_ns`, resuming after signals.
/// Returns `(interruptions, other_error)`: the number of `EINTR` and the last other error
/// code (0 if none; then the sleep is abandoned rather than spun on).
#[inline]
pub fn sleep_until(deadline_ns: i64) -> (u32, i32) {
    let ts = libc::timespec {
        tv_sec: deadline_ns.div_euclid(NS_PER_S),
        tv_nsec: deadline_ns.rem_euclid(NS_PER_S),
    };
    let mut eintr = 0u32;
    loop {
        // SAFETY: `ts` is a valid timespec; with TIMER_ABSTIME the remainder is unused.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        match rc {
            0 => return (eintr, 0),
            libc::EINTR => eintr = eintr.saturating_add(1),
            e => return (eintr, e),
        }
    }
}

/// What to do when a deadline has already passed when the loop gets to sleep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OverrunPolicy {
    /// Jump the deadline to the next period boundary after now; the periods in between are
    /// skipped (counted in `skipped_periods`). Keeps the phase, never bursts.
    #[default]
    Skip,
    /// Keep the schedule: run the late cycle(s) at once, back to back, until caught up.
    RunLate,
}

/// One wake-up of the timer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Wake {
    /// The deadline this cycle was scheduled for (`CLOCK_MONOTONIC`, ns).
    pub deadline_ns: i64,
    /// Wake-up time − deadline, ns (≥ 0 in practice).
    pub latency_ns: i64,
    /// The deadline had already passed before sleeping (the previous cycle ran long).
    pub overrun: bool,
    /// Periods skipped by [`OverrunPolicy::Skip`] at this wake-up.
    pub skipped: u64,
}

/// Counters of a [`PeriodicTimer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct TimerCounters {
    /// Wake-ups whose deadline had passed before the sleep.
    pub overruns: u64,
    /// Periods skipped (policy `Skip`).
    pub skipped_periods: u64,
    /// `EINTR` returns of `clock_nanosleep` (resumed).
    pub interrupted_sleeps: u64,
    /// Other `clock_nanosleep` errors (the sleep was abandoned for that cycle).
    pub sleep_errors: u64,
    /// The last such error code.
    pub last_sleep_error: i32,
}

/// An absolute-deadline periodic timer.
#[derive(Debug, Clone)]
pub struct PeriodicTimer {
    period_ns: i64,
    next_ns: i64,
    policy: OverrunPolicy,
    counters: TimerCounters,
}

impl PeriodicTimer {
    /// A timer of period `period_ns` (> 0). Call [`start`](Self::start) before waiting.
    pub fn new(period_ns: i64, policy: OverrunPolicy) -> Result<Self, RtError> {
        if period_ns <= 0 {
            return Err(RtError::Config(format!(
                "the control period must be positive, got {period_ns} ns"
            )));
        }
        Ok(Self {
            period_ns,
            next_ns: 0,
            policy,
            counters: TimerCounters::default(),
        })
    }

    /// A timer at `rate_hz` (0 < rate ≤ 100 kHz), period rounded to the nanosecond.
    pub fn from_rate_hz(rate_hz: f64, policy: OverrunPolicy) -> Result<Self, RtError> {
        Self::new(period_ns_for_rate(rate_hz)?, policy)
    }

    /// The period, ns.
    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }

    /// The next deadline, ns.
    pub fn next_deadline_ns(&self) -> i64 {
        self.next_ns
    }

    /// The overrun policy.
    pub fn policy(&self) -> OverrunPolicy {
        self.policy
    }

    /// First deadline one period from now.
    pub fn start(&mut self) {
        self.start_at(monotonic_ns() + self.period_ns);
    }

    /// First deadline at `first_deadline_ns`.
    pub fn start_at(&mut self, first_deadline_ns: i64) {
        self.next_ns = first_deadline_ns;
    }

    /// Sleeps to the next deadline (applying the overrun policy if it has passed), then
    /// schedules the one after it. Never allocates, never panics.
    #[inline]
    pub fn wait(&mut self) -> Wake {
        let now = monotonic_ns();
        let mut overrun = false;
        let mut skipped = 0;
        if now > self.next_ns {
            overrun = true;
            self.counters.overruns += 1;
            if self.policy == OverrunPolicy::Skip {
                // Number of whole periods missed, plus the one in progress.
                let k = (now - self.next_ns) / self.period_ns + 1;
                self.next_ns += k * self.period_ns;
                skipped = k as u64;
                self.counters.skipped_periods += skipped;
            }
        }
        let (eintr, err) = sleep_until(self.next_ns);
        self.counters.interrupted_sleeps += u64::from(eintr);
        if err != 0 {
            self.counters.sleep_errors += 1;
            self.counters.last_sleep_error = err;
        }
        let woke = monotonic_ns();
        let deadline = self.next_ns;
        self.next_ns += self.period_ns;
        Wake {
            deadline_ns: deadline,
            latency_ns: woke - deadline,
            overrun,
            skipped,
        }
    }

    /// Overrun and sleep counters.
    pub fn counters(&self) -> TimerCounters {
        self.counters
    }
}

/// Period in ns for `rate_hz`, checked (0 < rate ≤ 100 kHz, finite).
pub fn period_ns_for_rate(rate_hz: f64) -> Result<i64, RtError> {
    if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 100_000.0) {
        return Err(RtError::Config(format!(
            "the control rate must be in (0, 100000] Hz, got {rate_hz}"
        )));
    }
    Ok((1e9 / rate_hz).round() as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_periods() {
        assert!(PeriodicTimer::new(0, OverrunPolicy::Skip).is_err());
        assert!(PeriodicTimer::from_rate_hz(0.0, OverrunPolicy::Skip).is_err());
        assert!(PeriodicTimer::from_rate_hz(f64::NAN, OverrunPolicy::Skip).is_err());
        assert_eq!(period_ns_for_rate(10_000.0).ok(), Some(100_000));
        assert_eq!(period_ns_for_rate(3.0).ok(), Some(333_333_333));
    }

    #[test]
    fn absolute_deadlines_do_not_drift() {
        let mut t = PeriodicTimer::new(1_000_000, OverrunPolicy::Skip).expect("timer");
        t.start();
        let first = t.next_deadline_ns();
        let mut last = Wake::default();
        for _ in 0..50 {
            last = t.wait();
            assert!(last.latency_ns >= 0);
        }
        // Deadlines are exactly first + k·period, whatever the latencies were.
        assert_eq!(
            last.deadline_ns,
            first + 49 * 1_000_000 + t.counters().skipped_periods as i64 * 1_000_000
        );
    }

    /// A 1 ms timer under `policy`, one period waited, then a stall of ~3.5 periods
    /// (deadlines first+1p, +2p, +3p, +4p pass) and the wait after it.
    fn stalled(policy: OverrunPolicy) -> (PeriodicTimer, i64, Wake) {
        let mut t = PeriodicTimer::new(1_000_000, policy).expect("timer");
        t.start();
        let first = t.next_deadline_ns();
        t.wait();
        std::thread::sleep(std::time::Duration::from_micros(3_500));
        let w = t.wait();
        (t, first, w)
    }

    #[test]
    fn skip_jumps_to_the_next_boundary_and_counts() {
        let (t, first, w) = stalled(OverrunPolicy::Skip);
        let period = 1_000_000;
        assert!(w.overrun);
        assert!(w.skipped >= 3, "skipped {}", w.skipped);
        assert_eq!(w.deadline_ns, first + (1 + w.skipped as i64) * period);
        assert_eq!(t.counters().overruns, 1);
        assert_eq!(t.counters().skipped_periods, w.skipped);
    }

    #[test]
    fn run_late_keeps_the_schedule_and_catches_up() {
        let (mut t, first, w) = stalled(OverrunPolicy::RunLate);
        let period = 1_000_000;
        assert!(w.overrun);
        assert_eq!(w.skipped, 0);
        assert_eq!(w.deadline_ns, first + period);
        assert!(w.latency_ns >= 2 * period);
        // Catch-up cycles run immediately, on the original schedule.
        let w2 = t.wait();
        assert_eq!(w2.deadline_ns, first + 2 * period);
        assert!(w2.overrun);
        assert_eq!(t.counters().skipped_periods, 0);
        assert!(t.counters().overruns >= 2);
    }
}
