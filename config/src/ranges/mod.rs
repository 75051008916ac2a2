//! Range checks of every key, and the rules that link several keys. All problems are
//! collected; each names the key, its value and the allowed range. The ranges are listed
//! in `config/README.md`.
//!
//! One function per section, in the sections' files; [`Config::check_ranges`] calls them
//! in the order of the file, which is the order of the errors before they are sorted by
//! line. This file holds what they share: the [`Checker`] that words the errors and the
//! bounds used by several sections.

mod can;
mod control;
mod limits;
mod mechanics;
mod plant_effects;
mod realtime;

use crate::error::{ConfigError, ErrorKind, available_and_suggestion, closest, echo};
use crate::schema::Config;
use crate::source::SourceMap;

pub use can::{PDO_MAX_BYTES, PDO_MAX_COUNT};
pub use control::MAX_GAIN_SETS;
pub use limits::{MAX_CYCLE_S, MAX_SEQUENCE_ENTRIES, MAX_WAYPOINTS};
pub use realtime::MAX_TELEMETRY_RING_CAPACITY;

/// One end of an allowed range.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Bound {
    Incl(f64),
    Excl(f64),
}

use Bound::{Excl, Incl};

/// Largest length (m) of any geometric key.
const MAX_LENGTH_M: f64 = 10.0;
const MAX_MASS_KG: f64 = 1000.0;
const MAX_INERTIA_KGM2: f64 = 100.0;
/// `control.rate_hz`, Hz. The checks that compare another key with the rate make the
/// comparison only inside this range (the rate's own error says enough otherwise).
const MIN_RATE_HZ: f64 = 100.0;
const MAX_RATE_HZ: f64 = 20_000.0;

/// Whether `control.rate_hz` is in range, so that other keys can be compared with it.
fn rate_is_valid(rate_hz: f64) -> bool {
    (MIN_RATE_HZ..=MAX_RATE_HZ).contains(&rate_hz)
}

impl Config {
    /// Every range and cross-key rule of the schema, for a configuration changed in
    /// memory after parsing (e.g. a fit's candidate plant): empty when it is valid.
    pub fn range_errors(&self) -> Vec<ConfigError> {
        self.check_ranges()
    }

    /// Every range and cross-key rule of the schema (no kinematics).
    pub(crate) fn check_ranges(&self) -> Vec<ConfigError> {
        let mut c = Checker::new(&self.source);
        control::check_robot(&mut c, &self.robot);
        control::check_control(&mut c, &self.control, &self.gains);
        mechanics::check_geometry(&mut c, &self.geometry);
        mechanics::check_model(&mut c, &self.model);
        mechanics::check_plant_dynamics(&mut c, &self.plant);
        mechanics::check_plant_sensing(&mut c, &self.plant);
        plant_effects::check_plant_effects(&mut c, &self.plant);
        limits::check_limits(&mut c, &self.limits);
        limits::check_trajectory(&mut c, &self.trajectory);
        control::check_gain_sets(
            &mut c,
            &self.gains,
            self.control.rate_hz,
            self.limits.torque_nm,
        );
        realtime::check_realtime(&mut c, &self.realtime);
        if let Some(can) = &self.can {
            can::check_can(&mut c, can);
        }
        realtime::check_live(&mut c, &self.telemetry.live, self.control.rate_hz);
        c.errors
    }
}

/// ` (unit)` for an error message, nothing for a unitless key.
fn unit_suffix(unit: &str) -> String {
    if unit.is_empty() {
        String::new()
    } else {
        format!(" ({unit})")
    }
}

/// A value as the messages print it (`crate::error::compact_number`).
pub(crate) fn number(v: f64) -> String {
    crate::error::compact_number(v)
}

/// The errors of one configuration, each located at its key and worded with the value
/// and what is allowed.
pub(crate) struct Checker<'a> {
    pub(crate) source: &'a SourceMap,
    pub(crate) errors: Vec<ConfigError>,
}

impl<'a> Checker<'a> {
    pub(crate) fn new(source: &'a SourceMap) -> Self {
        Self {
            source,
            errors: Vec::new(),
        }
    }

    pub(crate) fn push(&mut self, kind: ErrorKind, key: &str, message: String) {
        let error = ConfigError::new(self.source.origin(), kind, message)
            .with_key(key)
            .at(self.source.location(key));
        self.errors.push(error);
    }

    /// `lo ≤/< v ≤/< hi`, finite.
    pub(crate) fn real(&mut self, key: &str, value: f64, lo: Bound, hi: Bound, unit: &str) {
        let above = match lo {
            Incl(l) => value >= l,
            Excl(l) => value > l,
        };
        let below = match hi {
            Incl(h) => value <= h,
            Excl(h) => value < h,
        };
        if !(value.is_finite() && above && below) {
            let leaf = key.rsplit('.').next().unwrap_or(key);
            let mut allowed = String::new();
            match lo {
                Incl(l) => allowed.push_str(&format!("{} ≤ ", number(l))),
                Excl(l) => allowed.push_str(&format!("{} < ", number(l))),
            }
            allowed.push_str(leaf);
            match hi {
                Incl(h) => allowed.push_str(&format!(" ≤ {}", number(h))),
                Excl(h) => allowed.push_str(&format!(" < {}", number(h))),
            }
            if !value.is_finite() {
                allowed.push_str(", finite");
            }
            let unit = unit_suffix(unit);
            self.push(
                ErrorKind::OutOfRange,
                key,
                format!(
                    "`{key}` = {} is out of range: allowed {allowed}{unit}",
                    number(value)
                ),
            );
        }
    }

    /// Integer `lo ..= hi`.
    pub(crate) fn int(&mut self, key: &str, value: i128, lo: i128, hi: i128, unit: &str) {
        if !(lo..=hi).contains(&value) {
            let leaf = key.rsplit('.').next().unwrap_or(key);
            let unit = unit_suffix(unit);
            self.push(
                ErrorKind::OutOfRange,
                key,
                format!("`{key}` = {value} is out of range: allowed {lo} ≤ {leaf} ≤ {hi}, an integer{unit}"),
            );
        }
    }

    /// `value` must be one of `available`.
    pub(crate) fn name<'n>(
        &mut self,
        key: &str,
        value: &str,
        what: &str,
        available: impl IntoIterator<Item = &'n str> + Clone,
    ) -> bool {
        if available.clone().into_iter().any(|a| a == value) {
            return true;
        }
        let names: Vec<&str> = available.clone().into_iter().collect();
        let suggestion = closest(value, available);
        let message = format!(
            "`{key}` = \"{}\" is not a known {what}; available: {}",
            echo(value),
            available_and_suggestion(&names, suggestion.as_deref())
        );
        let error = ConfigError::new(self.source.origin(), ErrorKind::UnknownName, message)
            .with_key(key)
            .at(self.source.location(key))
            .suggest(suggestion);
        self.errors.push(error);
        false
    }

    pub(crate) fn invalid(&mut self, key: &str, message: String) {
        self.push(ErrorKind::Invalid, key, message);
    }
}
