//! Telemetry beyond the CSV: the channel definitions shared by the MCAP recordings and the
//! live Foxglove WebSocket stream, and the [`RecordTap`] through which the writer threads
//! (the real-time logger, the service recorder, the offline loop) hand them each logged
//! record. Everything here runs on those writer threads, never on the control thread.

pub mod channels;
pub mod csv;
#[cfg(test)]
pub(crate) mod fixtures;
pub mod live;
pub mod mcap_file;

pub use channels::{CHANNELS, Channel, ChannelDef, RunContext};
pub use live::{LiveFeed, LiveServer, LiveStats, LiveStatsSource};
pub use mcap_file::McapRecording;

use crate::control::TelemetryRecord;
use crate::rt::logger::{LogEnd, RecordFormatter};

/// A consumer of the logged records besides the CSV (an MCAP recording, the live stream).
/// Called on the writer thread, in record order, with every record the CSV gets.
pub trait RecordTap: Send {
    /// One record. `telemetry_dropped`: records the ring has dropped so far (slow writer).
    fn record(&mut self, record: &TelemetryRecord, telemetry_dropped: u64);
    /// The writer is finishing (`end` says how: complete, incomplete, abandoned). Returns
    /// the problems to report (e.g. "cannot finish telemetry.mcap: …"); empty when fine.
    fn finish(&mut self, end: LogEnd) -> Vec<String>;
    /// Hand what is buffered to the kernel, as far as the format allows (an MCAP
    /// recording closes its chunk), so that a kill loses little. Default: nothing.
    fn flush(&mut self) {}
}

/// The taps of one writer.
#[derive(Default)]
pub struct Taps(Vec<Box<dyn RecordTap>>);

impl std::fmt::Debug for Taps {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Taps({})", self.0.len())
    }
}

impl Taps {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn push(&mut self, tap: Box<dyn RecordTap>) {
        self.0.push(tap);
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    pub fn record(&mut self, record: &TelemetryRecord, telemetry_dropped: u64) {
        for t in &mut self.0 {
            t.record(record, telemetry_dropped);
        }
    }

    /// Flushes every tap ([`RecordTap::flush`]).
    pub fn flush(&mut self) {
        for t in &mut self.0 {
            t.flush();
        }
    }

    /// Finishes every tap; their problems, in order.
    pub fn finish(&mut self, end: LogEnd) -> Vec<String> {
        self.0.iter_mut().flat_map(|t| t.finish(end)).collect()
    }
}

/// A formatter of the real-time logger with taps: `inner` writes the file, every record it
/// gets goes to `taps` too (with the ring's running drop count), and the taps finish with
/// the file (`LogEnd` the same), their problems reported with the file's.
#[derive(Debug)]
pub struct Tapped<F> {
    pub inner: F,
    pub taps: Taps,
}

impl<F> Tapped<F> {
    pub fn new(inner: F, taps: Taps) -> Self {
        Self { inner, taps }
    }
}

impl<F: RecordFormatter<TelemetryRecord>> RecordFormatter<TelemetryRecord> for Tapped<F> {
    fn header(&mut self, out: &mut dyn std::io::Write) -> std::io::Result<()> {
        self.inner.header(out)
    }
    fn record(
        &mut self,
        record: &TelemetryRecord,
        out: &mut dyn std::io::Write,
    ) -> std::io::Result<()> {
        self.inner.record(record, out)
    }
    fn tap(&mut self, record: &TelemetryRecord, telemetry_dropped: u64) {
        self.inner.tap(record, telemetry_dropped);
        self.taps.record(record, telemetry_dropped);
    }
    fn finish(&mut self, end: LogEnd) -> Vec<String> {
        let mut p = self.inner.finish(end);
        p.extend(self.taps.finish(end));
        p
    }
    fn flush(&mut self) {
        self.inner.flush();
        self.taps.flush();
    }
}
