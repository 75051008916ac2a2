//! The one error of the plan: a `[can]` value out of range. Named `CanConfigError` so
//! that it is not confused with `dualv_config::ConfigError` (a whole file's errors with
//! their locations); this one names the key under `[can]` and what is allowed.

use std::fmt;

/// A configuration value out of range.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CanConfigError {
    /// The field (TOML key under `[can]`).
    pub field: &'static str,
    /// What is wrong and what is allowed.
    pub message: String,
}

impl fmt::Display for CanConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "can.{}: {}", self.field, self.message)
    }
}

impl std::error::Error for CanConfigError {}

/// The error for `field`, with what is wrong and what is allowed.
pub(crate) fn err(field: &'static str, message: impl Into<String>) -> CanConfigError {
    CanConfigError {
        field,
        message: message.into(),
    }
}
