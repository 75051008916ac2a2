//! Test helpers shared by the dualv crates' tests (a dev-dependency only; never linked into
//! a shipped binary): the counting global allocator behind the zero-allocation proofs,
//! `dualvd` child processes, fresh temp dirs, and the telemetry CSV reader.
//!
//! One copy of each: the allocator was written four times and the CSV and temp-dir helpers
//! five to eight times across the tests, each copy drifting a little (one allocator forgot
//! `alloc_zeroed`, one forgot frees).

pub mod alloc;
pub mod csv;
pub mod fs;
pub mod process;
