//! Telemetry ring candidates: `crossbeam_queue::ArrayQueue` (bounded lock-free MPMC, CAS
//! loops) against `rtrb` (wait-free SPSC), plus the daemon's own wrapper around the chosen
//! one (`dualv_runtime::rt::ring`). The record is a 200-byte `Copy` struct,
//! like one cycle of Dual-V telemetry. A consumer thread drains the ring the whole time, as
//! the logger thread does. A full ring drops the record (never blocks), as the daemon does.
//!
//! Scenarios:
//! - `saturated`: back-to-back pushes (retrying while full, in this scenario only) while the
//!   consumer spins draining: time per record moved with the two threads fighting over the
//!   ring's cache lines (throughput).
//! - `paced`: one push every ~2 µs (busy-wait between pushes, not timed), the way the control
//!   thread pushes one record per period: each push finds the cache lines moved to the
//!   consumer's core. Only the push is timed (Instant before/after, ~20 ns of clock overhead
//!   included equally for every candidate).
//!
//! After criterion, a tail report prints p50/p99/p99.9/max of single pushes from a
//! SCHED_FIFO producer thread (the control loop cares about the worst push, not the mean):
//! paced at 10 µs against a spinning consumer (200 000 pushes), and paced at 100 µs (the
//! 10 kHz loop itself) against a consumer that drains and sleeps 2 ms like the logger
//! thread (50 000 pushes).
//!
//! Run: `cargo bench -p dualv-runtime --bench telemetry_ring`.

use std::hint::black_box;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput, criterion_group};
use crossbeam_queue::ArrayQueue;
use dualv_runtime::rt::ring;
use dualv_runtime::rt::thread::{RtMode, RtThreadConfig, spawn_rt};

/// ~200 bytes, `Copy`: cycle counter + 24 doubles (q, q̇, τ, x_op, errors, ...).
#[derive(Clone, Copy)]
#[repr(C)]
struct Record {
    cycle: u64,
    data: [f64; 24],
}
const _: () = assert!(std::mem::size_of::<Record>() == 200);

const CAPACITY: usize = 4096;
const PACE: Duration = Duration::from_micros(2);

fn record(i: u64) -> Record {
    Record {
        cycle: i,
        data: [i as f64; 24],
    }
}

/// One candidate: a producer handle that pushes without blocking, and a consumer thread.
trait Candidate {
    const NAME: &'static str;
    type Tx: Send + 'static;
    /// Builds the ring and starts a consumer thread that drains it until `stop`.
    /// `idle`: `None` spins while empty; `Some(d)` sleeps `d` once empty, like the logger.
    fn start(stop: Arc<AtomicBool>, idle: Option<Duration>) -> (Self::Tx, JoinHandle<u64>);
    /// Push; returns false (record dropped) when full.
    fn push(tx: &mut Self::Tx, r: Record) -> bool;
    /// Push, retrying while full (the `saturated` throughput scenario only: the daemon
    /// never retries).
    fn push_retry(tx: &mut Self::Tx, r: Record) {
        while !Self::push(tx, r) {
            std::hint::spin_loop();
        }
    }
}

fn drain_loop<F: FnMut() -> Option<Record>>(
    stop: &AtomicBool,
    idle: Option<Duration>,
    mut pop: F,
) -> u64 {
    let mut n = 0u64;
    let mut sum = 0u64;
    loop {
        match pop() {
            Some(r) => {
                n += 1;
                sum = sum.wrapping_add(r.cycle);
            }
            None => {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                match idle {
                    Some(d) => std::thread::sleep(d),
                    None => std::hint::spin_loop(),
                }
            }
        }
    }
    black_box(sum);
    n
}

struct Rtrb;
impl Candidate for Rtrb {
    const NAME: &'static str = "rtrb";
    type Tx = rtrb::Producer<Record>;
    fn start(stop: Arc<AtomicBool>, idle: Option<Duration>) -> (Self::Tx, JoinHandle<u64>) {
        let (tx, mut rx) = rtrb::RingBuffer::new(CAPACITY);
        let h = std::thread::spawn(move || drain_loop(&stop, idle, || rx.pop().ok()));
        (tx, h)
    }
    #[inline]
    fn push(tx: &mut Self::Tx, r: Record) -> bool {
        tx.push(r).is_ok()
    }
}

struct Crossbeam;
impl Candidate for Crossbeam {
    const NAME: &'static str = "array_queue";
    type Tx = (Arc<ArrayQueue<Record>>, AtomicU64);
    fn start(stop: Arc<AtomicBool>, idle: Option<Duration>) -> (Self::Tx, JoinHandle<u64>) {
        let q = Arc::new(ArrayQueue::new(CAPACITY));
        let rq = Arc::clone(&q);
        let h = std::thread::spawn(move || drain_loop(&stop, idle, || rq.pop()));
        ((q, AtomicU64::new(0)), h)
    }
    #[inline]
    fn push(tx: &mut Self::Tx, r: Record) -> bool {
        match tx.0.push(r) {
            Ok(()) => true,
            Err(_) => {
                tx.1.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }
}

/// The daemon's wrapper (rtrb + AtomicU64 drop counter + pushed counter).
struct Wrapper;
impl Candidate for Wrapper {
    const NAME: &'static str = "dualvd_ring(rtrb)";
    type Tx = ring::TelemetryProducer<Record>;
    fn start(stop: Arc<AtomicBool>, idle: Option<Duration>) -> (Self::Tx, JoinHandle<u64>) {
        let (tx, mut rx) = ring::telemetry_ring(CAPACITY);
        let h = std::thread::spawn(move || drain_loop(&stop, idle, || rx.pop()));
        (tx, h)
    }
    #[inline]
    fn push(tx: &mut Self::Tx, r: Record) -> bool {
        tx.push(r)
    }
}

fn spin_for(d: Duration) {
    let t = Instant::now();
    while t.elapsed() < d {
        std::hint::spin_loop();
    }
}

fn saturated<C: Candidate>(iters: u64) -> Duration {
    let stop = Arc::new(AtomicBool::new(false));
    let (mut tx, h) = C::start(Arc::clone(&stop), None);
    spin_for(Duration::from_micros(200)); // let the consumer start spinning
    let t0 = Instant::now();
    for i in 0..iters {
        C::push_retry(&mut tx, black_box(record(i)));
    }
    let elapsed = t0.elapsed();
    stop.store(true, Ordering::Relaxed);
    let _ = h.join();
    elapsed
}

fn paced<C: Candidate>(iters: u64) -> Duration {
    let stop = Arc::new(AtomicBool::new(false));
    let (mut tx, h) = C::start(Arc::clone(&stop), None);
    spin_for(Duration::from_micros(200));
    let mut total = Duration::ZERO;
    for i in 0..iters {
        spin_for(PACE);
        let r = record(i);
        let t0 = Instant::now();
        black_box(C::push(&mut tx, black_box(r)));
        total += t0.elapsed();
    }
    stop.store(true, Ordering::Relaxed);
    let _ = h.join();
    total
}

fn bench_rings(c: &mut Criterion) {
    let mut g = c.benchmark_group("telemetry_ring/saturated");
    g.throughput(Throughput::Elements(1));
    g.bench_function(Crossbeam::NAME, |b| b.iter_custom(saturated::<Crossbeam>));
    g.bench_function(Rtrb::NAME, |b| b.iter_custom(saturated::<Rtrb>));
    g.finish();

    let mut g = c.benchmark_group("telemetry_ring/paced_2us");
    g.throughput(Throughput::Elements(1));
    g.measurement_time(Duration::from_secs(4));
    g.bench_function(Crossbeam::NAME, |b| b.iter_custom(paced::<Crossbeam>));
    g.bench_function(Rtrb::NAME, |b| b.iter_custom(paced::<Rtrb>));
    g.bench_function(Wrapper::NAME, |b| b.iter_custom(paced::<Wrapper>));
    g.finish();
}

/// Per-push latency distribution, paced, consumer draining (SCHED_OTHER, spawned from
/// main): p50/p99/p99.9/max in ns, plus the drop count. The producer runs on a thread made
/// by the daemon's own `spawn_rt` (SCHED_FIFO 80 when allowed, like the control thread), so
/// that the tail shows the ring rather than the producer being preempted.
fn tail<C: Candidate>(n: usize, pace: Duration, idle: Option<Duration>) -> ([u64; 5], bool) {
    let stop = Arc::new(AtomicBool::new(false));
    let (mut tx, h) = C::start(Arc::clone(&stop), idle);
    let cfg = RtThreadConfig {
        name: "ring-producer".into(),
        priority: 80,
        mode: RtMode::BestEffort,
        ..RtThreadConfig::default()
    };
    let producer = spawn_rt(&cfg, move |info| {
        spin_for(Duration::from_millis(1));
        let mut samples = vec![0u64; n];
        let mut dropped = 0u64;
        // Clock overhead, subtracted so that the numbers are the push itself.
        let mut overhead = u64::MAX;
        for _ in 0..10_000 {
            let t0 = Instant::now();
            let d = t0.elapsed().as_nanos() as u64;
            overhead = overhead.min(d);
        }
        for (i, s) in samples.iter_mut().enumerate() {
            spin_for(pace);
            let r = record(i as u64);
            let t0 = Instant::now();
            let ok = C::push(&mut tx, black_box(r));
            let d = t0.elapsed().as_nanos() as u64;
            *s = d.saturating_sub(overhead);
            dropped += u64::from(!ok);
        }
        (samples, dropped, info.realtime)
    })
    .expect("spawn producer");
    let (mut samples, dropped, realtime) = match producer.join() {
        Ok(Ok(v)) => v,
        _ => (vec![0], 0, false),
    };
    stop.store(true, Ordering::Relaxed);
    let _ = h.join();
    samples.sort_unstable();
    let n = samples.len();
    let q = |p: f64| samples[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
    (
        [q(0.5), q(0.99), q(0.999), samples[n - 1], dropped],
        realtime,
    )
}

fn tail_report() {
    let scenarios = [
        (
            "consumer spinning",
            Duration::from_micros(10),
            200_000,
            None,
        ),
        (
            "consumer like the logger (drain, then sleep 2 ms)",
            Duration::from_micros(100),
            50_000,
            Some(Duration::from_millis(2)),
        ),
    ];
    for (what, pace, n, idle) in scenarios {
        println!(
            "\ntelemetry_ring tail: one push every {pace:?}, {n} pushes of a 200-byte record, {what}; ns, clock overhead subtracted"
        );
        println!(
            "{:<20} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9}",
            "candidate", "p50", "p99", "p99.9", "max", "dropped", "producer"
        );
        for (name, (t, rt)) in [
            (Crossbeam::NAME, tail::<Crossbeam>(n, pace, idle)),
            (Rtrb::NAME, tail::<Rtrb>(n, pace, idle)),
            (Wrapper::NAME, tail::<Wrapper>(n, pace, idle)),
        ] {
            println!(
                "{name:<20} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9}",
                t[0],
                t[1],
                t[2],
                t[3],
                t[4],
                if rt { "FIFO 80" } else { "OTHER" }
            );
        }
    }
}

criterion_group!(benches, bench_rings);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    // `cargo test --benches` / `--bench x -- --test` runs a quick smoke check only.
    if !std::env::args().any(|a| a == "--test" || a == "--list") {
        tail_report();
    }
}
