//! `dualvd run --drive mock` leaves telemetry.mcap beside telemetry.csv with the same
//! records: per channel one message per CSV row, readable by the `mcap` crate's reader,
//! and `dualvd export --csv` gives the CSV back byte for byte.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::Command;

fn temp_dir(name: &str) -> PathBuf {
    dualv_testkit::fs::absent_dir("mcap", name)
}

#[test]
fn a_mock_run_records_telemetry_mcap_with_one_message_per_csv_row_and_channel() {
    let dir = temp_dir("run");
    let out = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .args([
            "run",
            "--drive",
            "mock",
            "--no-rt",
            "--duration",
            "0.5",
            "--out",
        ])
        .arg(&dir)
        .output()
        .expect("dualvd runs");
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = std::fs::read_to_string(dir.join("telemetry.csv")).expect("telemetry.csv");
    let rows = csv.lines().count() as u64 - 1;
    assert!(rows > 10, "{rows} rows");
    assert!(!dir.join(".telemetry.mcap.partial").exists());
    let bytes = std::fs::read(dir.join("telemetry.mcap")).expect("telemetry.mcap");
    let summary = mcap::Summary::read(&bytes)
        .expect("readable")
        .expect("has a summary");
    let stats = summary.stats.as_ref().expect("statistics");
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    for (id, n) in &stats.channel_message_counts {
        per_topic.insert(summary.channels[id].topic.clone(), *n);
    }
    assert_eq!(
        per_topic.keys().map(String::as_str).collect::<Vec<_>>(),
        [
            "/dualv/estimates",
            "/dualv/joints",
            "/dualv/pose",
            "/dualv/state",
            "/dualv/timing"
        ]
    );
    assert!(
        per_topic.values().all(|n| *n == rows),
        "{per_topic:?} vs {rows} CSV rows"
    );
    // The counts in the summary are the messages in the file.
    let streamed = mcap::MessageStream::new(&bytes)
        .expect("stream")
        .inspect(|m| assert!(m.is_ok(), "{m:?}"))
        .count() as u64;
    assert_eq!(streamed, 5 * rows);
    let md = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).expect("metadata");
    assert_eq!(md.name, "dualv");
    assert_eq!(md.metadata["source"], "run");
    assert_eq!(md.metadata["simulated"], "true");
    // The metadata's law is the one the state channel reports.
    let state = mcap::MessageStream::new(&bytes)
        .expect("stream")
        .map(|m| m.expect("message"))
        .find(|m| m.channel.topic == "/dualv/state")
        .expect("a state message");
    let state: serde_json::Value = serde_json::from_slice(&state.data).expect("json");
    assert_eq!(state["law"].as_str(), Some(md.metadata["law"].as_str()));
    assert_eq!(state["source"], "run");

    let back = dir.join("back.csv");
    let out = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .arg("export")
        .arg(dir.join("telemetry.mcap"))
        .args(["--csv", "-o"])
        .arg(&back)
        .output()
        .expect("export runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read_to_string(&back).expect("back.csv"), csv);
    let _ = std::fs::remove_dir_all(&dir);
}
