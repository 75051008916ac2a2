//! `dualvd export`: a recording's MCAP to the CSV of `telemetry.csv`, and a CSV to MCAP.
//!
//! - **MCAP → CSV**: the columns of [`TelemetryRecord::write_header`] with `realtime` (the
//!   `run`/`serve` CSV), each row rebuilt from the five channels' messages of one cycle and
//!   formatted by [`TelemetryRecord::write_csv`], so that the CSV of a `run` comes back
//!   byte for byte. The file is read with the `mcap` crate's [`mcap::MessageStream`].
//! - **CSV → MCAP**: a `run`/`serve` CSV (with `cycle` and the real-time columns) or a
//!   `simulate` CSV (without: `cycle` is then the row's index and the real-time fields 0).
//!   What the CSV does not have is written as 0 or unknown: the RISE and feedforward parts
//!   (`tau_rise*`, `tau_ff*` = 0), the law and the gain set (`unknown`), the overruns and the
//!   dropped-record count (0), whether the drives were simulated (`false`; the metadata
//!   says `unknown`); the message times are `t_s` from 0 (the run's start time is not in
//!   the CSV).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use dualv_runtime::control::TelemetryRecord;
use dualv_runtime::control::record::{BASE_COLUMNS, RT_COLUMNS};
use dualv_runtime::fsutil::AtomicFile;
use dualv_runtime::telemetry::channels::{CHANNELS, Channel, RunContext};
use dualv_runtime::telemetry::csv::{CutLastRow, TelemetryCsv};
use dualv_runtime::telemetry::mcap_file::{ChannelWriter, base_metadata};

/// The magic that starts every MCAP file.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// What to convert to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportTo {
    Csv,
    Mcap,
}

/// Converts `input` as `to` says into `output` (default: `input` with the other
/// extension, refused when that file exists). Returns the path written.
pub fn export(input: &Path, to: ExportTo, output: Option<&Path>) -> Result<PathBuf, String> {
    let out = match output {
        Some(p) => p.to_owned(),
        None => {
            let p = input.with_extension(match to {
                ExportTo::Csv => "csv",
                ExportTo::Mcap => "mcap",
            });
            if p.exists() {
                return Err(format!(
                    "{} exists: choose the output with -o (it is not overwritten by default)",
                    p.display()
                ));
            }
            p
        }
    };
    if out == input {
        return Err(format!(
            "{}: the output would overwrite the input",
            out.display()
        ));
    }
    let mut file =
        AtomicFile::create(&out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    let rows = match to {
        ExportTo::Csv => mcap_to_csv(input, file.writer())?,
        ExportTo::Mcap => csv_to_mcap(input, file.writer())?,
    };
    file.commit()
        .map_err(|e| format!("cannot finish {}: {e}", out.display()))?;
    tracing::debug!("{} rows", rows);
    Ok(out)
}

/// A record being rebuilt from its cycle's messages.
#[derive(Default)]
struct Partial {
    record: TelemetryRecord,
    /// Bit `Channel as usize` set when that channel's message was seen.
    seen: u8,
}

const ALL_SEEN: u8 = 0b1_1111;

fn num(v: &serde_json::Value, key: &str) -> Result<f64, String> {
    match v.get(key) {
        Some(serde_json::Value::Null) => Ok(f64::NAN),
        Some(x) => x
            .as_f64()
            .ok_or_else(|| format!("`{key}` is not a number: {x}")),
        None => Err(format!("no `{key}` field")),
    }
}

fn int(v: &serde_json::Value, key: &str) -> Result<u64, String> {
    v.get(key)
        .and_then(serde_json::Value::as_u64)
        .ok_or_else(|| format!("`{key}` is missing or not an integer"))
}

fn fill(ch: Channel, v: &serde_json::Value, r: &mut TelemetryRecord) -> Result<(), String> {
    r.t_s = num(v, "t_s")?;
    match ch {
        Channel::State => {
            r.state = int(v, "state_code")? as u8;
            r.fault = int(v, "fault_code")? as u8;
        }
        Channel::Pose => {
            for (i, k) in ["x_m", "y_m", "theta_rad"].iter().enumerate() {
                r.pose[i] = num(v, k)?;
            }
            for (i, k) in ["xd_m", "yd_m", "thetad_rad"].iter().enumerate() {
                r.pose_desired[i] = num(v, k)?;
            }
        }
        Channel::Joints => {
            for i in 0..4 {
                let j = i + 1;
                r.q_rad[i] = num(v, &format!("q{j}_rad"))?;
                r.q_desired_rad[i] = num(v, &format!("qd{j}_rad"))?;
                r.tau_nm[i] = num(v, &format!("tau{j}_nm"))?;
                r.tau_rise_nm[i] = num(v, &format!("tau_rise{j}_nm"))?;
                r.tau_ff_nm[i] = num(v, &format!("tau_ff{j}_nm"))?;
            }
        }
        Channel::Estimates => {
            r.theta_hat = [num(v, "m_tp_hat_kg")?, num(v, "i_tp_hat_kgm2")?];
        }
        Channel::Timing => {
            r.wake_latency_us = num(v, "wake_latency_us")? as f32;
            r.compute_us = num(v, "compute_us")? as f32;
            r.overruns = int(v, "overruns")? as u32;
        }
    }
    Ok(())
}

fn topic_channel(topic: &str) -> Option<Channel> {
    Channel::ALL.into_iter().find(|c| c.def().topic == topic)
}

/// MCAP → the real-time CSV; returns the rows written.
pub fn mcap_to_csv(input: &Path, out: &mut dyn Write) -> Result<u64, String> {
    let name = input.display();
    let bytes = std::fs::read(input).map_err(|e| format!("cannot read {name}: {e}"))?;
    if !bytes.starts_with(MCAP_MAGIC) {
        return Err(format!(
            "{name}: not an MCAP file (it does not start with the MCAP magic)"
        ));
    }
    // A file cut short has no footer and summary: say so rather than convert half of it.
    let summary = mcap::Summary::read(&bytes)
        .map_err(|e| format!("{name}: truncated or corrupt MCAP file ({e})"))?;
    if let Some(s) = &summary {
        for def in &CHANNELS {
            if !s.channels.values().any(|c| c.topic == def.topic) {
                return Err(format!(
                    "{name}: no {} channel: not a dualvd recording, or from another version",
                    def.topic
                ));
            }
        }
    } else if !bytes.ends_with(MCAP_MAGIC) {
        return Err(format!(
            "{name}: truncated MCAP file (no footer: the writer did not finish it; `mcap recover` may salvage it)"
        ));
    }
    TelemetryRecord::write_header(out, true).map_err(|e| e.to_string())?;
    let stream = mcap::MessageStream::new(&bytes)
        .map_err(|e| format!("{name}: not a readable MCAP file ({e})"))?;
    let mut pending: BTreeMap<u64, Partial> = BTreeMap::new();
    let mut rows = 0u64;
    let mut seen_topics = 0u8;
    for msg in stream {
        let msg = msg.map_err(|e| format!("{name}: truncated or corrupt MCAP file ({e})"))?;
        let Some(ch) = topic_channel(&msg.channel.topic) else {
            continue; // another tool's channel
        };
        seen_topics |= 1 << (ch as u8);
        let v: serde_json::Value = serde_json::from_slice(&msg.data)
            .map_err(|e| format!("{name}: a {} message is not JSON ({e})", msg.channel.topic))?;
        let cycle =
            int(&v, "cycle").map_err(|e| format!("{name}: {} message: {e}", msg.channel.topic))?;
        let p = pending.entry(cycle).or_default();
        p.record.cycle = cycle;
        fill(ch, &v, &mut p.record).map_err(|e| {
            format!(
                "{name}: {} message of cycle {cycle}: {e}",
                msg.channel.topic
            )
        })?;
        p.seen |= 1 << (ch as u8);
        // Rows in cycle order: write out the complete ones at the front.
        while let Some(e) = pending.first_entry() {
            if e.get().seen != ALL_SEEN {
                break;
            }
            e.remove()
                .record
                .write_csv(out, true)
                .map_err(|e| e.to_string())?;
            rows += 1;
        }
    }
    for ch in Channel::ALL {
        if seen_topics & (1 << (ch as u8)) == 0 && !pending.is_empty() {
            return Err(format!("{name}: no {} messages", ch.def().topic));
        }
    }
    if let Some((cycle, p)) = pending.iter().next() {
        let missing: Vec<&str> = Channel::ALL
            .into_iter()
            .filter(|c| p.seen & (1 << (*c as u8)) == 0)
            .map(|c| c.def().topic)
            .collect();
        return Err(format!(
            "{name}: cycle {cycle} has no {} message ({} cycles incomplete)",
            missing.join(", "),
            pending.len()
        ));
    }
    Ok(rows)
}

/// The CSV → MCAP direction; returns the rows converted.
pub fn csv_to_mcap<W: Write + std::io::Seek>(input: &Path, out: W) -> Result<u64, String> {
    let name = input.display();
    let csv = TelemetryCsv::open(input, CutLastRow::Read)?;
    let header = csv.header();
    let rt_header = format!("cycle,{BASE_COLUMNS},{RT_COLUMNS}");
    let realtime = if header.trim_end() == rt_header {
        true
    } else if header.trim_end() == BASE_COLUMNS {
        false
    } else {
        return Err(format!(
            "{name}: not a dualvd telemetry CSV: the header is not `{rt_header}` (run, serve) nor `{BASE_COLUMNS}` (simulate)"
        ));
    };
    let ctx = RunContext {
        source: "csv-export",
        simulated: false,
        gain_sets: Vec::new(),
        start_unix_ns: 0,
    };
    let mut metadata = base_metadata(&ctx);
    metadata.insert("simulated".into(), "unknown".into());
    metadata.insert("converted_from".into(), input.display().to_string());
    metadata.insert("law".into(), "unknown".into());
    metadata.insert("gains".into(), "unknown".into());
    metadata.insert(
        "missing_in_csv".into(),
        "tau_rise*, tau_ff* (written 0), law, gain set (unknown), overruns, telemetry_dropped (0), start time (log times are t_s from 0)".into(),
    );
    let mut w = ChannelWriter::new(out, metadata)
        .map_err(|e| format!("cannot write the MCAP file: {e}"))?;
    let mut rows = 0u64;
    for row in csv {
        let mut r = row?.record;
        r.law = u8::MAX;
        r.gain_set = u8::MAX;
        if !realtime {
            r.cycle = rows;
        }
        w.write(&r, &ctx, 0)
            .map_err(|e| format!("cannot write the MCAP file: {e}"))?;
        rows += 1;
    }
    w.finish()
        .map_err(|e| format!("cannot finish the MCAP file: {e}"))?;
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use dualv_runtime::rt::LogEnd;
    use dualv_runtime::telemetry::{McapRecording, RecordTap};

    fn tmpdir(tag: &str) -> PathBuf {
        dualv_testkit::fs::fresh_dir("export", tag)
    }

    fn record(i: u64) -> TelemetryRecord {
        let x = i as f64;
        TelemetryRecord {
            cycle: i * 10,
            t_s: x * 1e-3,
            pose: [0.01 + x * 1.234_567_89e-7, -0.02, 0.003_141_592_653],
            pose_desired: [0.011, -0.018, x.sin() * 1e-3],
            q_rad: [0.1, 0.2, 0.3, 0.4 + x * 1e-7],
            q_desired_rad: [0.15, 0.25, 0.35, 0.45],
            tau_nm: [1.5, -2.5, x * 1e-3, 3.0 / (x + 1.0)],
            tau_rise_nm: [1.0, -2.0, 0.0, 2.0],
            theta_hat: [1.8 + x * 1e-9, 0.019_5],
            state: 4,
            fault: u8::from(i == 99) * 4,
            wake_latency_us: 12.5 + x as f32 * 0.1,
            compute_us: 3.25,
            ..TelemetryRecord::default()
        }
    }

    fn csv_of(records: &[TelemetryRecord]) -> String {
        let mut v = Vec::new();
        TelemetryRecord::write_header(&mut v, true).expect("header");
        for r in records {
            r.write_csv(&mut v, true).expect("row");
        }
        String::from_utf8(v).expect("utf8")
    }

    #[test]
    fn mcap_to_csv_gives_the_csv_back_and_csv_to_mcap_back_again() {
        let dir = tmpdir("roundtrip");
        let records: Vec<_> = (0..100).map(record).collect();
        let ctx = RunContext {
            source: "run",
            simulated: true,
            gain_sets: vec!["soft".into()],
            start_unix_ns: 5,
        };
        let mut m = McapRecording::create(&dir.join("telemetry.mcap"), ctx, BTreeMap::new())
            .expect("create");
        for r in &records {
            m.record(r, 0);
        }
        assert!(m.finish(LogEnd::Complete).is_empty());
        let csv = export(&dir.join("telemetry.mcap"), ExportTo::Csv, None).expect("to csv");
        assert_eq!(csv, dir.join("telemetry.csv"));
        let text = std::fs::read_to_string(&csv).expect("csv");
        assert_eq!(text, csv_of(&records));
        // A second export with the default name would overwrite: refused.
        let e = export(&dir.join("telemetry.mcap"), ExportTo::Csv, None).expect_err("exists");
        assert!(e.contains("-o"), "{e}");
        // And back: CSV → MCAP → CSV is the same CSV.
        let back = dir.join("back.mcap");
        export(&csv, ExportTo::Mcap, Some(&back)).expect("to mcap");
        let again = dir.join("again.csv");
        export(&back, ExportTo::Csv, Some(&again)).expect("to csv again");
        assert_eq!(std::fs::read_to_string(&again).expect("again"), text);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_input_is_refused_naming_the_file() {
        let dir = tmpdir("bad");
        let not = dir.join("not.mcap");
        std::fs::write(&not, "cycle,t_s\n").expect("write");
        let e = export(&not, ExportTo::Csv, Some(&dir.join("o.csv"))).expect_err("not mcap");
        assert!(e.contains("not.mcap") && e.contains("not an MCAP"), "{e}");

        // Truncated: a finished recording cut in the middle.
        let full = dir.join("full.mcap");
        let mut m = McapRecording::create(
            &full,
            RunContext {
                source: "run",
                simulated: true,
                gain_sets: vec![],
                start_unix_ns: 0,
            },
            BTreeMap::new(),
        )
        .expect("create");
        for i in 0..3000 {
            m.record(&record(i), 0);
        }
        assert!(m.finish(LogEnd::Complete).is_empty());
        let bytes = std::fs::read(&full).expect("read");
        let cut = dir.join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
        let e = export(&cut, ExportTo::Csv, Some(&dir.join("o.csv"))).expect_err("truncated");
        assert!(e.contains("cut.mcap") && e.contains("truncated"), "{e}");
        assert!(!dir.join("o.csv").exists(), "nothing half-written");

        // An MCAP file without our channels.
        let other = dir.join("other.mcap");
        {
            let f = std::fs::File::create(&other).expect("create");
            let mut w = mcap::Writer::new(std::io::BufWriter::new(f)).expect("writer");
            let s = w.add_schema("x", "jsonschema", b"{}").expect("schema");
            w.add_channel(s, "/other", "json", &BTreeMap::new())
                .expect("channel");
            w.finish().expect("finish");
        }
        let e = export(&other, ExportTo::Csv, Some(&dir.join("o.csv"))).expect_err("channels");
        assert!(
            e.contains("other.mcap") && e.contains("/dualv/state"),
            "{e}"
        );

        let bad_csv = dir.join("bad.csv");
        std::fs::write(&bad_csv, "a,b\n1,2\n").expect("write");
        let e = export(&bad_csv, ExportTo::Mcap, Some(&dir.join("o.mcap"))).expect_err("header");
        assert!(e.contains("bad.csv") && e.contains("header"), "{e}");
        let mut short = csv_of(&[record(1)]);
        short.push_str("5,0.1,0.2\n");
        std::fs::write(&bad_csv, short).expect("write");
        let e = export(&bad_csv, ExportTo::Mcap, Some(&dir.join("o.mcap"))).expect_err("short");
        assert!(e.contains("bad.csv:3"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
