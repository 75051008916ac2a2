//! Telemetry beyond the CSV: the channel definitions shared by the MCAP recordings and the
//! live Foxglove WebSocket stream. Everything here runs on writer threads (the logger, the
//! service recorder, the offline loop), never on the control thread.

pub mod channels;

pub use channels::{CHANNELS, Channel, ChannelDef, RunContext};
