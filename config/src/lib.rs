//! The typed, validated configuration of one dualv robot.
//!
//! A configuration is one TOML file whose shape is `config/dual-v.toml` (embedded here as
//! the default). Loading checks, and reports all at once:
//! 1. the TOML syntax;
//! 2. the schema: unknown keys (with the closest valid key), missing keys, wrong types;
//! 3. the range of every value and the rules linking keys (`config/README.md`);
//! 4. the semantics ([`Config::validate_semantics`]): the trajectory sampled every
//!    millisecond stays reachable, inside the workspace and the joint ranges, away from
//!    singularities and under the torque limit, and the selected gain set's linearised
//!    joint loop is stable at the configured rate.
//!
//! Every error names the file, the dotted key, the line and column when known, the value
//! and what is allowed.
//!
//! ```
//! let cfg = dualv_config::Config::from_str(dualv_config::EMBEDDED_TOML, "dual-v.toml")
//!     .expect("the shipped file is valid");
//! assert_eq!(cfg.control.rate_hz, 10_000.0);
//! let gains = cfg.gain_set("soft").expect("shipped");
//! assert_eq!(gains.ks, 2.0);
//! ```

// Errors are built at start-up only, never in the control loop: their size does not matter.
#![allow(clippy::result_large_err)]

mod convert;
mod error;
mod parse;
mod ranges;
mod region;
mod schema;
mod semantics;
mod source;

use std::path::Path;

pub use convert::{SafetyLimits, waypoint_pose};
pub use error::{ConfigError, ConfigErrors, ErrorKind, MAX_ECHO_CHARS, compact_number};
pub use parse::{MAX_FILE_BYTES, MAX_REPORTED_ERRORS};
pub use ranges::{
    MAX_CYCLE_S, MAX_GAIN_SETS, MAX_SEQUENCE_ENTRIES, MAX_TELEMETRY_RING_CAPACITY, MAX_WAYPOINTS,
    PDO_MAX_BYTES, PDO_MAX_COUNT,
};
pub use region::{
    PoseInertias, PoseStability, REGION_GRID, RegionRow, RegionSurvey, StableRegion,
    WorkspaceMargin,
};
// Every default of the configuration (`dualv_config::defaults::DEFAULT_SDO_TIMEOUT_MS`);
// the ones also at the crate root were exported there before the module existed.
pub use schema::defaults;
pub use schema::defaults::{
    CAN_EXAMPLE_TOML, DEFAULT_BROADCAST_COB_ID, DEFAULT_CONTROLWORD_REFRESH_CYCLES,
    DEFAULT_LIVE_ADDRESS, DEFAULT_MASTER_NODE_ID, DEFAULT_START_OFFSET_DEG,
    DEFAULT_START_OFFSET_MM,
};
pub use schema::{
    CanSection, Config, ControlSection, ExpectedIdentitySection, GainSet, GeometrySection,
    LimitsSection, LiveSection, ModelSection, OverrunPolicy, PdoObject, PlantSection,
    RealtimeSection, RobotSection, TelemetryErrorPolicy, TelemetrySection, TrajectorySection,
};
pub use schema::{CycleLayoutName, EncoderNoiseModel};
pub use semantics::{
    GainStability, RINGING_DAMPING_RATIO, SAMPLE_PERIOD_S, SemanticReport, TrajectoryPoint,
};
pub use source::{LineIndex, Location};

pub use schema::defaults::{EMBEDDED_ORIGIN, EMBEDDED_TOML};

impl Config {
    /// Read, parse, range-check and semantically validate a file.
    pub fn load(path: &Path) -> Result<Config, ConfigErrors> {
        Self::load_with_report(path).map(|(cfg, _)| cfg)
    }

    /// [`Config::load`], also returning what the semantic validation measured.
    pub fn load_with_report(path: &Path) -> Result<(Config, SemanticReport), ConfigErrors> {
        let origin = path.display().to_string();
        let io_error =
            |message: String| ConfigErrors::from(ConfigError::new(&origin, ErrorKind::Io, message));
        // Never read more than the size limit (plus one byte, to know it was passed).
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|f| {
                std::io::Read::read_to_end(
                    &mut std::io::Read::take(f, MAX_FILE_BYTES as u64 + 1),
                    &mut bytes,
                )
            })
            .map_err(|e| io_error(format!("cannot read the configuration file: {e}")))?;
        if bytes.len() > MAX_FILE_BYTES {
            return Err(io_error(format!(
                "the file has more than {MAX_FILE_BYTES} bytes (1 MiB), the largest configuration allowed"
            )));
        }
        let text = String::from_utf8(bytes).map_err(|e| {
            let valid = e.utf8_error().valid_up_to();
            let prefix = std::str::from_utf8(&e.as_bytes()[..valid]).unwrap_or("");
            let mut errors = io_error(format!(
                "cannot read the configuration file: not UTF-8 text (invalid byte at offset {valid})"
            ));
            errors.errors[0].location = Some(LineIndex::new(prefix).locate(valid));
            errors
        })?;
        Self::from_str_with_report(&text, &origin)
    }

    /// The file if one is given, the embedded default otherwise; fully validated.
    pub fn load_or_default(path: Option<&Path>) -> Result<(Config, SemanticReport), ConfigErrors> {
        match path {
            Some(path) => Self::load_with_report(path),
            None => Self::from_str_with_report(EMBEDDED_TOML, EMBEDDED_ORIGIN),
        }
    }

    /// Parse, range-check and semantically validate TOML text; `origin` names it in errors.
    #[allow(clippy::should_implement_trait)]
    pub fn from_str(text: &str, origin: &str) -> Result<Config, ConfigErrors> {
        Self::from_str_with_report(text, origin).map(|(cfg, _)| cfg)
    }

    /// [`Config::from_str`], also returning the semantic report.
    pub fn from_str_with_report(
        text: &str,
        origin: &str,
    ) -> Result<(Config, SemanticReport), ConfigErrors> {
        let cfg = Self::parse(text, origin)?;
        let report = cfg.validate_semantics()?;
        Ok((cfg, report))
    }

    /// Parse and range-check only (no trajectory or stability checks), e.g. to override
    /// values before [`Config::validate_semantics`].
    pub fn parse(text: &str, origin: &str) -> Result<Config, ConfigErrors> {
        parse::parse(text, origin)
    }

    /// The embedded default (parsed and range-checked; its semantics are checked by this
    /// crate's tests).
    ///
    /// # Panics
    /// Never for the shipped file: a broken `config/dual-v.toml` fails this crate's tests.
    pub fn embedded_default() -> Config {
        match Self::parse(EMBEDDED_TOML, EMBEDDED_ORIGIN) {
            Ok(cfg) => cfg,
            Err(errors) => panic!("the embedded config/dual-v.toml is invalid:\n{errors}"),
        }
    }
}
