//! Configuration errors: each names the file, the dotted key, the line and column when
//! known, the offending value and what is allowed.

use std::fmt;

use crate::source::Location;

/// What class of problem a [`ConfigError`] reports (for programs; people read the message).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// The file could not be read.
    Io,
    /// Not valid TOML.
    Syntax,
    /// A key the schema does not know.
    UnknownKey,
    /// A required key or table is absent.
    MissingKey,
    /// Wrong TOML type, array length or integer width.
    WrongType,
    /// A number outside its allowed range.
    OutOfRange,
    /// A name (law, gain set, waypoint, overrun policy, PDO object) that does not exist.
    UnknownName,
    /// A value that breaks a rule linking several keys.
    Invalid,
    /// A waypoint or a trajectory sample out of reach, out of the workspace or the joint
    /// ranges, or too close to a singularity.
    Kinematics,
    /// A feedforward torque above the torque limit.
    Torque,
    /// A gain set whose linearised joint loop is unstable at the configured rate.
    Stability,
    /// A short closed-loop simulation of the configured trajectory faulted (the daemon's
    /// check-config screen).
    Simulation,
    /// The configuration does not fit the host it is checked on (e.g. `realtime.cpu`
    /// beyond the host's CPUs): found by the daemon, not by this crate.
    Host,
}

/// One problem found in a configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// The file name (or origin) of the configuration.
    pub origin: String,
    /// Dotted key, e.g. `gains.soft.ks` or `limits.joint_min_deg[2]`.
    pub key: Option<String>,
    pub location: Option<Location>,
    pub kind: ErrorKind,
    /// The closest valid key or name, for unknown keys and names.
    pub suggestion: Option<String>,
    /// What is wrong, in words (without the `file:line:col:` prefix).
    pub message: String,
}

impl ConfigError {
    /// An error without key or location. The message is passed through
    /// [`shorten_segments`]: a value echoed from the file is never repeated in full.
    pub(crate) fn new(origin: &str, kind: ErrorKind, message: impl Into<String>) -> Self {
        Self {
            origin: echo(origin),
            key: None,
            location: None,
            kind,
            suggestion: None,
            message: shorten_segments(&message.into()),
        }
    }

    pub(crate) fn with_key(mut self, key: impl Into<String>) -> Self {
        self.key = Some(echo(&key.into()));
        self
    }

    pub(crate) fn at(mut self, location: Option<Location>) -> Self {
        self.location = location;
        self
    }

    pub(crate) fn suggest(mut self, suggestion: Option<String>) -> Self {
        self.suggestion = suggestion;
        self
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.location {
            Some(location) => write!(f, "{}:{location}: {}", self.origin, self.message),
            None => write!(f, "{}: {}", self.origin, self.message),
        }
    }
}

impl std::error::Error for ConfigError {}

/// Every problem found in one configuration (never empty when returned as an error).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ConfigErrors {
    pub errors: Vec<ConfigError>,
}

impl ConfigErrors {
    pub fn len(&self) -> usize {
        self.errors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.errors.is_empty()
    }

    pub fn iter(&self) -> std::slice::Iter<'_, ConfigError> {
        self.errors.iter()
    }

    /// Whether some error has this kind.
    pub fn has(&self, kind: ErrorKind) -> bool {
        self.errors.iter().any(|e| e.kind == kind)
    }
}

impl From<ConfigError> for ConfigErrors {
    fn from(error: ConfigError) -> Self {
        Self {
            errors: vec![error],
        }
    }
}

impl fmt::Display for ConfigErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, error) in self.errors.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{error}")?;
        }
        Ok(())
    }
}

impl<'a> IntoIterator for &'a ConfigErrors {
    type Item = &'a ConfigError;
    type IntoIter = std::slice::Iter<'a, ConfigError>;
    fn into_iter(self) -> Self::IntoIter {
        self.errors.iter()
    }
}

/// Longest echoed value (characters) an error message repeats in full.
pub const MAX_ECHO_CHARS: usize = 64;

/// `text` if it is short, else its start and how long it was: errors never repeat a
/// huge value (a 50 MB string) back to the terminal.
pub(crate) fn echo(text: &str) -> String {
    let count = text.chars().count();
    if count <= MAX_ECHO_CHARS {
        return text.to_owned();
    }
    let head: String = text.chars().take(MAX_ECHO_CHARS - 16).collect();
    format!("{head}… ({count} characters in all)")
}

/// Longest run of a message between quotes (or outside them) kept as it is; longer runs
/// are values echoed from the file (serde's "invalid type: string \"…\"") and are cut by
/// [`echo`]. Every message this crate writes itself has shorter runs.
const MAX_SEGMENT_CHARS: usize = 400;

/// Cut every over-long segment of `message` (split at `"` and `` ` ``).
pub(crate) fn shorten_segments(message: &str) -> String {
    if message.len() <= MAX_SEGMENT_CHARS {
        return message.to_owned();
    }
    let mut out = String::with_capacity(MAX_SEGMENT_CHARS);
    let mut rest = message;
    loop {
        let cut = rest.find(['"', '`']);
        let (segment, tail) = match cut {
            Some(i) => (&rest[..i], Some(&rest[i..])),
            None => (rest, None),
        };
        if segment.chars().count() > MAX_SEGMENT_CHARS {
            out.push_str(&echo(segment));
        } else {
            out.push_str(segment);
        }
        match tail {
            Some(tail) => {
                let quote = tail.chars().next().map_or(1, char::len_utf8);
                out.push_str(&tail[..quote]);
                rest = &tail[quote..];
            }
            None => break,
        }
    }
    out
}

/// A number for a message: the shortest exact form for ordinary magnitudes, scientific
/// notation for huge and tiny ones (`1e308`, not 309 digits).
pub fn compact_number(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || !v.is_finite() || (1e-4..1e9).contains(&a) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// A measured quantity for a message, to three significant digits (`0.0134`, `2.5e-9`).
pub fn three_digits(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || !v.is_finite() {
        format!("{v}")
    } else if (1e-3..1e6).contains(&a) {
        let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    } else {
        format!("{v:.2e}")
    }
}

/// The candidate closest to `given` (Jaro–Winkler ≥ 0.7), if any.
pub(crate) fn closest<'a>(
    given: &str,
    candidates: impl IntoIterator<Item = &'a str>,
) -> Option<String> {
    candidates
        .into_iter()
        .map(|c| {
            (
                strsim::jaro_winkler(&given.to_lowercase(), &c.to_lowercase()),
                c,
            )
        })
        .filter(|(score, _)| *score >= 0.7)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c.to_owned())
}

/// `names` joined for an error message (`(none)` when empty), and the suggestion as
/// "; did you mean `s`?" when there is one.
pub(crate) fn available_and_suggestion(names: &[&str], suggestion: Option<&str>) -> String {
    let mut text = if names.is_empty() {
        "(none)".to_owned()
    } else {
        names.join(", ")
    };
    if let Some(s) = suggestion {
        text.push_str(&format!("; did you mean `{s}`?"));
    }
    text
}
