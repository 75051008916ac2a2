//! What the writer threads spend per logged record: the MCAP recording (five JSON
//! messages, zstd chunks, indexes; `dualv_runtime::telemetry::mcap_file`) against the CSV row
//! (`TelemetryRecord::write_csv`), each into a buffered file in a temporary folder. The
//! records are real ones: a short offline simulation at full rate (every cycle logged), so
//! the numbers' digits compress as a run's do.
//!
//! After criterion, a size report: bytes per record of each format over the same records,
//! and what that is per minute at 10 kHz with every cycle logged.
//!
//! Run: `cargo bench -p dualv-lab --bench telemetry_write` (a few seconds).

use std::collections::BTreeMap;
use std::fs::File;
use std::hint::black_box;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group};
use dualv_config::Config;
use dualv_controller::LawKind;
use dualv_lab::{SimulationOptions, run_simulation};
use dualv_runtime::control::TelemetryRecord;
use dualv_runtime::rt::LogEnd;
use dualv_runtime::setup::Scenario;
use dualv_runtime::telemetry::mcap_file::ChannelWriter;
use dualv_runtime::telemetry::{McapRecording, RecordTap, RunContext};

fn records() -> Vec<TelemetryRecord> {
    let cfg = Config::embedded_default();
    let opts = SimulationOptions {
        law: LawKind::RiseAdaptive,
        scenario: Scenario::Nominal,
        gains: cfg.control.gains.clone(),
        duration_s: 0.5,
        telemetry_every: 1,
        out_dir: None,
        keep_records: true,
        progress: false,
        mcap: false,
    };
    run_simulation(&cfg, &opts)
        .expect("simulation runs")
        .records
}

fn ctx() -> RunContext {
    RunContext {
        source: "run",
        simulated: true,
        gain_sets: vec!["paper".into(), "soft".into()],
        start_unix_ns: 1_700_000_000_000_000_000,
    }
}

fn tmp() -> PathBuf {
    let d = std::env::temp_dir().join(format!("dualv-bench-write-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("dir");
    d
}

fn bench_writes(c: &mut Criterion) {
    let recs = records();
    let dir = tmp();
    let mut g = c.benchmark_group("telemetry_write");
    g.throughput(Throughput::Elements(1));
    g.measurement_time(Duration::from_secs(2));
    g.warm_up_time(Duration::from_millis(500));
    g.sample_size(20);

    let file = File::create(dir.join("bench.mcap")).expect("mcap file");
    let mut mcap = ChannelWriter::new(BufWriter::with_capacity(256 * 1024, file), BTreeMap::new())
        .expect("mcap writer");
    let ctx = ctx();
    let mut i = 0usize;
    g.bench_function("mcap_record_5_channels", |b| {
        b.iter(|| {
            let r = &recs[i % recs.len()];
            i += 1;
            mcap.write(black_box(r), &ctx, 0).expect("write");
        });
    });
    drop(mcap.finish().expect("finish"));

    let file = File::create(dir.join("bench.csv")).expect("csv file");
    let mut csv = BufWriter::with_capacity(256 * 1024, file);
    let mut line = Vec::with_capacity(512);
    let mut j = 0usize;
    g.bench_function("csv_row", |b| {
        b.iter(|| {
            let r = &recs[j % recs.len()];
            j += 1;
            line.clear();
            black_box(r).write_csv(&mut line, true).expect("format");
            csv.write_all(&line).expect("write");
        });
    });
    csv.flush().expect("flush");
    g.finish();

    // Sizes over the same records, once each.
    let path = dir.join("telemetry.mcap");
    let mut rec = McapRecording::create(&path, ctx.clone(), BTreeMap::new()).expect("create");
    let mut csv_bytes = Vec::new();
    TelemetryRecord::write_header(&mut csv_bytes, true).expect("header");
    for r in &recs {
        rec.record(r, 0);
        r.write_csv(&mut csv_bytes, true).expect("row");
    }
    assert!(rec.finish(LogEnd::Complete).is_empty());
    let mcap_len = std::fs::metadata(&path).expect("mcap").len() as f64;
    let n = recs.len() as f64;
    let per_min = |bytes_per_record: f64| bytes_per_record * 10_000.0 * 60.0 / 1e6;
    let (m, c) = (mcap_len / n, csv_bytes.len() as f64 / n);
    println!(
        "size over {} records logged every cycle: MCAP {m:.0} B/record ({:.0} MB/min at 10 kHz), CSV {c:.0} B/record ({:.0} MB/min at 10 kHz)",
        recs.len(),
        per_min(m),
        per_min(c)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, bench_writes);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
}
