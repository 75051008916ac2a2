//! The MCAP recording of a run: `telemetry.mcap` beside `telemetry.csv`, the same records
//! as one JSON message per channel of [`CHANNELS`] (docs/telemetry.md).
//!
//! Written like the CSV: as `.telemetry.mcap.partial` next to the final path (created
//! exclusively), finished (summary, indexes, footer), flushed, fsync'ed and renamed only at
//! the end; a partial file a crashed run left is moved aside to
//! `telemetry.interrupted-<unix time>.mcap` first. The file is chunked (zstd, ~1 MiB of
//! messages per chunk) and fully indexed (message indexes after each chunk, chunk
//! indexes, statistics and the schema/channel records repeated in the summary), so that a
//! viewer opens a ten-minute 10 kHz recording without reading it through.
//!
//! A write error is remembered, logged once, and nothing more is written to this file;
//! it is reported by [`RecordTap::finish`] and never reaches the CSV.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter};
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use super::channels::{self, CHANNELS, Channel, RunContext};
use super::{RecordTap, Taps};
use crate::control::TelemetryRecord;
use crate::fsutil::{
    create_exclusive, incomplete_path, keep_earlier_partial, partial_path, sync_dir,
};
use crate::rt::LogEnd;

/// Name of the MCAP Metadata record that describes the run.
pub const METADATA_NAME: &str = "dualv";

/// Target uncompressed size of a chunk, bytes.
pub const CHUNK_SIZE: u64 = 1 << 20;

/// The MCAP writer options of every recording: zstd (level 1) chunks of [`CHUNK_SIZE`], compressed
/// on the writer thread itself (no compression thread pool), every index and statistic.
pub fn write_options() -> WriteOptions {
    WriteOptions::new()
        .compression(Some(Compression::Zstd))
        // Level 1, not zstd's default 3: on these messages (full-precision JSON numbers)
        // it is both faster and smaller (measured on a 10 kHz mock run: 270 against
        // 317 bytes and 9.7 against 11.1 µs per record; docs/telemetry.md).
        .compression_level(1)
        .chunk_size(Some(CHUNK_SIZE))
        .compression_threads(0)
        .library(format!("dualvd {}", env!("CARGO_PKG_VERSION")))
        .emit_statistics(true)
        .emit_summary_offsets(true)
        .emit_message_indexes(true)
        .emit_chunk_indexes(true)
        .emit_metadata_indexes(true)
        .repeat_channels(true)
        .repeat_schemas(true)
}

/// An MCAP writer over any seekable sink, with the five channels registered.
pub struct ChannelWriter<W: io::Write + io::Seek> {
    writer: Writer<W>,
    ids: [u16; 5],
    buf: Vec<u8>,
}

impl<W: io::Write + io::Seek> std::fmt::Debug for ChannelWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ChannelWriter({:?})", self.ids)
    }
}

impl<W: io::Write + io::Seek> ChannelWriter<W> {
    /// Header, one schema and one channel per entry of [`CHANNELS`], then the `dualv`
    /// metadata record.
    pub fn new(sink: W, metadata: BTreeMap<String, String>) -> mcap::McapResult<Self> {
        let mut writer = write_options().create(sink)?;
        let mut ids = [0u16; 5];
        let none = BTreeMap::new();
        for (id, def) in ids.iter_mut().zip(CHANNELS.iter()) {
            let schema = writer.add_schema(
                def.schema_name,
                channels::SCHEMA_ENCODING,
                def.schema.as_bytes(),
            )?;
            *id = writer.add_channel(schema, def.topic, channels::MESSAGE_ENCODING, &none)?;
        }
        writer.write_metadata(&Metadata {
            name: METADATA_NAME.into(),
            metadata,
        })?;
        Ok(Self {
            writer,
            ids,
            buf: Vec::with_capacity(1024),
        })
    }

    /// One record: one message per channel, `log_time = publish_time = ctx.log_time_ns`,
    /// `sequence` = the record's cycle (truncated to 32 bits: MCAP's field; the message's
    /// `cycle` has all of it).
    pub fn write(
        &mut self,
        r: &TelemetryRecord,
        ctx: &RunContext,
        telemetry_dropped: u64,
    ) -> mcap::McapResult<()> {
        let t = ctx.log_time_ns(r);
        for ch in Channel::ALL {
            channels::encode(ch, r, ctx, telemetry_dropped, &mut self.buf);
            self.writer.write_to_known_channel(
                &MessageHeader {
                    channel_id: self.ids[ch as usize],
                    sequence: r.cycle as u32,
                    log_time: t,
                    publish_time: t,
                },
                &self.buf,
            )?;
        }
        Ok(())
    }

    /// Closes the chunk being written and flushes the sink: everything so far can be read
    /// (by a linear reader, or after `mcap recover`) even if the process dies next.
    pub fn flush(&mut self) -> mcap::McapResult<()> {
        self.writer.flush()
    }

    /// Writes the summary and the footer; gives the sink back.
    pub fn finish(mut self) -> mcap::McapResult<W> {
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }

    /// The sink, as it is (no summary: for an abandoned file).
    pub fn into_inner(self) -> W {
        self.writer.into_inner()
    }
}

/// The metadata every recording carries besides what its writer adds: the dualvd version,
/// the source and whether the drives are simulated (from `ctx`).
pub fn base_metadata(ctx: &RunContext) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert(
        "dualvd_version".into(),
        env!("CARGO_PKG_VERSION").to_owned(),
    );
    m.insert("source".into(), ctx.source.to_owned());
    m.insert("simulated".into(), ctx.simulated.to_string());
    m.insert("start_unix_ns".into(), ctx.start_unix_ns.to_string());
    m
}

/// The `dualv` metadata of a run on the configuration `cfg`: the law, the gain set, the
/// control rate, the configuration's origin (its path, or the embedded default), the
/// telemetry decimation, and what is simulated (`simulated`: e.g. "the drives and the robot:
/// loopback drive on the rigid-body plant", or "nothing (hardware)").
pub fn run_metadata(
    cfg: &dualv_config::Config,
    law: &str,
    gains: &str,
    telemetry_every: u32,
    simulated: &str,
) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("law".into(), law.to_owned());
    m.insert("gains".into(), gains.to_owned());
    m.insert("rate_hz".into(), cfg.control.rate_hz.to_string());
    m.insert("telemetry_every".into(), telemetry_every.to_string());
    m.insert("config".into(), cfg.origin().to_owned());
    m.insert("robot".into(), cfg.robot.name.clone());
    m.insert("what_is_simulated".into(), simulated.to_owned());
    m.insert(
        "gain_sets".into(),
        cfg.gains.keys().cloned().collect::<Vec<_>>().join(","),
    );
    m
}

/// Unix time now, ns.
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// An MCAP error with the I/O error under it ("I/O error …: No space left on device").
fn with_cause(e: &mcap::McapError) -> String {
    match std::error::Error::source(e) {
        Some(cause) => format!("{e}: {cause}"),
        None => e.to_string(),
    }
}

/// The MCAP recording of one run, as a [`RecordTap`].
pub struct McapRecording {
    final_path: PathBuf,
    partial: PathBuf,
    writer: Option<ChannelWriter<BufWriter<File>>>,
    ctx: RunContext,
    error: Option<String>,
    records: u64,
    lost: u64,
    finished_at: Option<PathBuf>,
    remove_on_drop: bool,
}

impl std::fmt::Debug for McapRecording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapRecording")
            .field("final_path", &self.final_path)
            .field("records", &self.records)
            .field("error", &self.error)
            .finish()
    }
}

impl McapRecording {
    /// Starts `final_path` (e.g. `DIR/telemetry.mcap`) as `DIR/.telemetry.mcap.partial`,
    /// after moving a crashed run's leftover aside. `metadata` (law, gains, rate, config,
    /// what is simulated) is completed with [`base_metadata`] and written as the `dualv`
    /// metadata record. Errors name the file.
    pub fn create(
        final_path: &Path,
        ctx: RunContext,
        metadata: BTreeMap<String, String>,
    ) -> Result<Self, String> {
        let partial = partial_path(final_path);
        keep_earlier_partial(final_path)
            .map_err(|e| format!("cannot move aside {}: {e}", partial.display()))?;
        let file = create_exclusive(&partial)
            .map_err(|e| format!("cannot create {}: {e}", partial.display()))?;
        let mut all = base_metadata(&ctx);
        all.extend(metadata);
        let writer =
            ChannelWriter::new(BufWriter::with_capacity(256 * 1024, file), all).map_err(|e| {
                let _ = std::fs::remove_file(&partial);
                format!("cannot start {}: {e}", partial.display())
            })?;
        Ok(Self {
            final_path: final_path.to_owned(),
            partial,
            writer: Some(writer),
            ctx,
            error: None,
            records: 0,
            lost: 0,
            finished_at: None,
            remove_on_drop: false,
        })
    }

    /// [`create`](Self::create), boxed into `taps`; a failure is logged and returned as a
    /// problem (the run goes on without its MCAP file: the CSV is the primary record).
    pub fn create_into(
        taps: &mut Taps,
        final_path: &Path,
        ctx: RunContext,
        metadata: BTreeMap<String, String>,
    ) -> Option<String> {
        match Self::create(final_path, ctx, metadata) {
            Ok(m) => {
                taps.push(Box::new(m));
                None
            }
            Err(e) => {
                tracing::error!("telemetry: {e}; the run goes on without its MCAP recording");
                Some(e)
            }
        }
    }

    /// For offline writers (as [`AtomicFile`](crate::fsutil::AtomicFile)): a recording
    /// dropped unfinished (the simulation failed) is removed, never left as a partial file.
    pub fn remove_on_drop(mut self) -> Self {
        self.remove_on_drop = true;
        self
    }

    /// Records written so far.
    pub fn records(&self) -> u64 {
        self.records
    }

    /// Records handed over after the first write error (not written).
    pub fn records_lost(&self) -> u64 {
        self.lost
    }

    /// The first write error, naming the file.
    pub fn error(&self) -> Option<&str> {
        self.error.as_deref()
    }

    /// Where [`finish`](RecordTap::finish) put the file (`None` before it, or abandoned).
    pub fn final_path(&self) -> Option<&Path> {
        self.finished_at.as_deref()
    }

    /// The temporary file being written.
    pub fn partial_path(&self) -> &Path {
        &self.partial
    }

    fn fail(&mut self, what: String) {
        if self.error.is_none() {
            tracing::error!("telemetry: {what}; nothing more is written to it (the CSV goes on)");
            self.error = Some(what);
        }
    }

    fn finish_file(&mut self, end: LogEnd) -> Vec<String> {
        let Some(writer) = self.writer.take() else {
            return Vec::new();
        };
        if end == LogEnd::Abandon {
            drop(writer.into_inner());
            let _ = std::fs::remove_file(&self.partial);
            return Vec::new();
        }
        let mut problems = Vec::new();
        // Finish it properly whatever the end, so that an incomplete file is readable too.
        // After a write error the writer refuses: what reached the disk is kept as it is.
        let finished = if self.error.is_some() {
            let _ = io::Write::flush(&mut writer.into_inner());
            Err(None)
        } else {
            writer
                .finish()
                .map_err(|e| Some(e.to_string()))
                .and_then(|w| w.into_inner().map_err(|e| Some(e.into_error().to_string())))
                .and_then(|f| f.sync_all().map_err(|e| Some(e.to_string())))
        };
        if let Err(Some(e)) = &finished {
            self.fail(format!("cannot finish {}: {e}", self.partial.display()));
        }
        let complete = end == LogEnd::Complete && self.error.is_none();
        let target = if complete {
            self.final_path.clone()
        } else {
            incomplete_path(&self.final_path)
        };
        match std::fs::rename(&self.partial, &target) {
            Ok(()) => {
                if let Some(dir) = target.parent() {
                    sync_dir(dir);
                }
                self.finished_at = Some(target.clone());
                if let Some(e) = &self.error {
                    problems.push(format!(
                        "MCAP recording incomplete: {e}; {} records written, kept as {}",
                        self.records,
                        target.display()
                    ));
                }
            }
            Err(e) => {
                self.finished_at = Some(self.partial.clone());
                problems.push(format!(
                    "cannot rename {} to {}: {e}{}",
                    self.partial.display(),
                    target.display(),
                    self.error
                        .as_ref()
                        .map(|e| format!(" (after: {e})"))
                        .unwrap_or_default()
                ));
            }
        }
        problems
    }
}

impl RecordTap for McapRecording {
    fn record(&mut self, record: &TelemetryRecord, telemetry_dropped: u64) {
        if self.error.is_some() {
            self.lost += 1;
            return;
        }
        let Some(w) = self.writer.as_mut() else {
            return;
        };
        match w.write(record, &self.ctx, telemetry_dropped) {
            Ok(()) => self.records += 1,
            Err(e) => {
                self.lost += 1;
                let m = format!(
                    "cannot write {}: {}",
                    self.partial.display(),
                    with_cause(&e)
                );
                self.fail(m);
            }
        }
    }

    fn finish(&mut self, end: LogEnd) -> Vec<String> {
        self.finish_file(end)
    }

    fn flush(&mut self) {
        if self.error.is_some() {
            return;
        }
        if let Some(w) = self.writer.as_mut()
            && let Err(e) = w.flush()
        {
            let m = format!(
                "cannot write {}: {}",
                self.partial.display(),
                with_cause(&e)
            );
            self.fail(m);
        }
    }
}

impl Drop for McapRecording {
    /// Never finished. Without a record (a run that failed to start before its writer
    /// took the recording over) the empty file is removed. With records (the writer
    /// thread panicked) the partial file is left as a crash would leave it, for the next
    /// run to move aside. The mcap writer's own drop would write a summary; this one does
    /// not (it could block or fail on a bad disk).
    fn drop(&mut self) {
        if let Some(w) = self.writer.take() {
            let mut inner = w.into_inner();
            let _ = io::Write::flush(&mut inner);
            drop(inner);
            if self.records == 0 || self.remove_on_drop {
                let _ = std::fs::remove_file(&self.partial);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::fixtures::{self, record};

    fn tmpdir(tag: &str) -> PathBuf {
        dualv_testkit::fs::fresh_dir("mcap", tag)
    }

    fn ctx() -> RunContext {
        fixtures::ctx(&["paper", "soft"], 1_700_000_000_000_000_000)
    }

    fn meta() -> BTreeMap<String, String> {
        BTreeMap::from([("law".to_string(), "rise-adaptive".to_string())])
    }

    #[test]
    fn a_complete_recording_round_trips_through_the_mcap_reader() {
        let dir = tmpdir("roundtrip");
        let path = dir.join("telemetry.mcap");
        let mut m = McapRecording::create(&path, ctx(), meta()).expect("create");
        assert!(dir.join(".telemetry.mcap.partial").exists());
        for i in 0..5000 {
            m.record(&record(i), i / 1000);
        }
        assert!(m.finish(LogEnd::Complete).is_empty());
        assert!(!dir.join(".telemetry.mcap.partial").exists());
        let bytes = std::fs::read(&path).expect("read");
        let summary = mcap::Summary::read(&bytes)
            .expect("summary readable")
            .expect("a summary");
        let stats = summary.stats.as_ref().expect("statistics");
        assert_eq!(stats.message_count, 25_000);
        assert_eq!(stats.channel_count, 5);
        assert_eq!(stats.metadata_count, 1);
        assert!(!summary.chunk_indexes.is_empty(), "chunk indexes");
        assert!(
            summary
                .chunk_indexes
                .iter()
                .all(|c| c.compression == "zstd"),
            "zstd chunks"
        );
        // The first chunk holds only the schema and channel records (the metadata record
        // closes it); every other one has a message index per channel.
        let chunks = &summary.chunk_indexes;
        assert!(chunks.len() >= 5, "{} chunks", chunks.len());
        assert!(chunks[0].message_index_offsets.is_empty());
        assert!(
            chunks[1..]
                .iter()
                .all(|c| c.message_index_offsets.len() == 5 && c.message_index_length > 0),
            "message indexes: {chunks:?}"
        );
        for n in stats.channel_message_counts.values() {
            assert_eq!(*n, 5000);
        }
        let md = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).expect("metadata");
        assert_eq!(md.name, "dualv");
        assert_eq!(md.metadata["law"], "rise-adaptive");
        assert_eq!(md.metadata["source"], "run");
        assert_eq!(md.metadata["simulated"], "true");
        let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
        for msg in mcap::MessageStream::new(&bytes).expect("stream") {
            let msg = msg.expect("message");
            let schema = msg.channel.schema.as_ref().expect("schema");
            assert_eq!(schema.encoding, "jsonschema");
            assert_eq!(msg.channel.message_encoding, "json");
            let v: serde_json::Value = serde_json::from_slice(&msg.data).expect("json");
            let k = v["cycle"].as_u64().expect("cycle");
            assert_eq!(u64::from(msg.sequence), k);
            let i = k / 10;
            assert_eq!(msg.log_time, ctx().log_time_ns(&record(i)));
            assert_eq!(msg.publish_time, msg.log_time);
            match msg.channel.topic.as_str() {
                "/dualv/joints" => {
                    assert_eq!(v["tau3_nm"].as_f64(), Some(i as f64 * 1e-3));
                }
                "/dualv/state" => {
                    assert_eq!(v["gain_set"], "soft");
                    assert_eq!(v["state"], "Running");
                }
                "/dualv/timing" => assert_eq!(v["telemetry_dropped"].as_u64(), Some(i / 1000)),
                _ => {}
            }
            *per_topic.entry(msg.channel.topic.clone()).or_default() += 1;
        }
        assert_eq!(per_topic.len(), 5);
        assert!(per_topic.values().all(|n| *n == 5000), "{per_topic:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_incomplete_recording_is_finished_and_readable_and_an_abandoned_one_is_removed() {
        let dir = tmpdir("ends");
        let path = dir.join("telemetry.mcap");
        let mut m = McapRecording::create(&path, ctx(), meta()).expect("create");
        for i in 0..100 {
            m.record(&record(i), 0);
        }
        assert!(m.finish(LogEnd::Incomplete).is_empty());
        assert!(!path.exists(), "never under the complete name");
        let kept = dir.join("telemetry.incomplete.mcap");
        let bytes = std::fs::read(&kept).expect("kept");
        let summary = mcap::Summary::read(&bytes)
            .expect("readable")
            .expect("summary");
        assert_eq!(summary.stats.expect("stats").message_count, 500);
        std::fs::remove_file(&kept).expect("rm");

        let mut m = McapRecording::create(&path, ctx(), meta()).expect("create");
        m.record(&record(0), 0);
        assert!(m.finish(LogEnd::Abandon).is_empty());
        assert_eq!(
            std::fs::read_dir(&dir).expect("dir").count(),
            0,
            "nothing left"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_crashed_runs_partial_file_is_kept_as_interrupted() {
        let dir = tmpdir("crash");
        let path = dir.join("telemetry.mcap");
        // A crash: the recording is dropped unfinished (as a killed process leaves it).
        let mut m = McapRecording::create(&path, ctx(), meta()).expect("create");
        for i in 0..10 {
            m.record(&record(i), 0);
        }
        drop(m);
        let leftover = dir.join(".telemetry.mcap.partial");
        let before = std::fs::read(&leftover).expect("left behind");
        assert!(before.starts_with(b"\x89MCAP0\r\n"));
        let mut m = McapRecording::create(&path, ctx(), meta()).expect("create again");
        m.record(&record(0), 0);
        assert!(m.finish(LogEnd::Complete).is_empty());
        let kept: Vec<String> = std::fs::read_dir(&dir)
            .expect("dir")
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("telemetry.interrupted-") && n.ends_with(".mcap"))
            .collect();
        assert_eq!(kept.len(), 1, "{kept:?}");
        assert_eq!(std::fs::read(dir.join(&kept[0])).expect("kept"), before);
        assert!(path.exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_write_error_is_reported_at_finish_and_stops_writing() {
        let dir = tmpdir("error");
        let path = dir.join("telemetry.mcap");
        let mut m = McapRecording::create(&path, ctx(), meta()).expect("create");
        m.record(&record(0), 0);
        m.fail("cannot write x: No space left on device (simulated)".into());
        m.record(&record(1), 0);
        assert_eq!(m.records(), 1, "nothing written after the error");
        let problems = m.finish(LogEnd::Complete);
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert!(problems[0].contains("No space left"), "{problems:?}");
        assert!(!path.exists());
        assert!(dir.join("telemetry.incomplete.mcap").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_bad_path_fails_at_create_naming_the_file() {
        let e = McapRecording::create(
            Path::new("/nonexistent-dir/x/telemetry.mcap"),
            ctx(),
            meta(),
        )
        .expect_err("no such directory");
        assert!(
            e.contains("/nonexistent-dir/x/.telemetry.mcap.partial"),
            "{e}"
        );
    }
}
