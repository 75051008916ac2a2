//! From TOML text to a [`Config`], collecting every structural error.
//!
//! serde stops at the first problem, so the document is deserialised from its parsed
//! tree (`toml::de::DeTable`) repeatedly: after each error the tree is repaired (an
//! unknown key removed, a missing or mistyped value replaced by the shipped default) and
//! deserialisation runs again, until it succeeds or cannot be repaired. Then every range
//! is checked on the (repaired) result, so one run reports all problems of a file.

use std::collections::BTreeSet;
use std::ops::Range;
use std::sync::LazyLock;

use serde::Deserialize;
use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::error::{ConfigError, ConfigErrors, ErrorKind, closest};
use crate::schema::Config;
use crate::source::{Location, Segment, SourceMap, locate, render_path};
use crate::{CAN_EXAMPLE_TOML, EMBEDDED_TOML};

/// The trees of the shipped defaults, the source of repairs.
static DEFAULT_TREE: LazyLock<Option<DeTable<'static>>> =
    LazyLock::new(|| DeTable::parse(EMBEDDED_TOML).ok().map(Spanned::into_inner));
static CAN_TREE: LazyLock<Option<DeTable<'static>>> = LazyLock::new(|| {
    DeTable::parse(CAN_EXAMPLE_TOML)
        .ok()
        .map(Spanned::into_inner)
});

/// How many repairs one file may need before we give up.
const MAX_REPAIRS: usize = 200;

/// Parse and range-check; no trajectory or stability checks.
pub(crate) fn parse(text: &str, origin: &str) -> Result<Config, ConfigErrors> {
    let (root, syntax) = DeTable::parse_recoverable(text);
    if !syntax.is_empty() {
        return Err(ConfigErrors {
            errors: syntax
                .iter()
                .map(|e| {
                    ConfigError::new(
                        origin,
                        ErrorKind::Syntax,
                        format!("TOML syntax error: {}", e.message()),
                    )
                    .at(e.span().map(|s| Location::of_offset(text, s.start)))
                })
                .collect(),
        });
    }
    let source = SourceMap::new(origin, text, root.get_ref());
    let mut tree = root;
    let mut errors: Vec<ConfigError> = Vec::new();
    // Paths whose values came from the defaults: their spans belong to another text.
    let mut inserted: Vec<Vec<Segment>> = Vec::new();
    let mut reported: BTreeSet<String> = BTreeSet::new();

    let mut config = None;
    for _ in 0..MAX_REPAIRS {
        match Config::deserialize(toml::de::Deserializer::from(tree.clone())) {
            Ok(cfg) => {
                config = Some(cfg);
                break;
            }
            Err(e) => {
                let skip = |p: &[Segment]| inserted.iter().any(|i| p.starts_with(i));
                let span = e.span().unwrap_or(0..0);
                let path = locate(tree.get_ref(), &span, &skip);
                let issue = classify(e.message());
                let Some(repair) = record(
                    &issue,
                    &path,
                    &span,
                    text,
                    &source,
                    &mut errors,
                    &mut reported,
                ) else {
                    break;
                };
                if !apply(tree.get_mut(), &repair) {
                    break;
                }
                if let Repair::Set(p) = &repair {
                    inserted.push(p.clone());
                }
            }
        }
    }
    let Some(mut config) = config else {
        if errors.is_empty() {
            errors.push(ConfigError::new(
                origin,
                ErrorKind::Invalid,
                "the file could not be read as a configuration",
            ));
        }
        return Err(ConfigErrors { errors });
    };
    config.source = source;
    let repaired: Vec<String> = inserted.iter().map(|p| render_path(p)).collect();
    errors.extend(config.check_ranges().into_iter().filter(|e| {
        // A repaired value holds a default: whatever it breaks is the other key's fault.
        e.key.as_ref().is_none_or(|k| {
            !repaired.iter().any(|r| {
                k == r || k.starts_with(&format!("{r}[")) || k.starts_with(&format!("{r}."))
            })
        })
    }));
    if errors.is_empty() {
        Ok(config)
    } else {
        sort_errors(&mut errors);
        Err(ConfigErrors { errors })
    }
}

/// Order errors as they appear in the file; unlocated ones keep their order, last.
pub(crate) fn sort_errors(errors: &mut [ConfigError]) {
    errors.sort_by_key(|e| {
        e.location
            .map_or((usize::MAX, usize::MAX), |l| (l.line, l.column))
    });
}

/// What serde complained about.
#[derive(Debug)]
enum Issue {
    UnknownField { name: String, expected: Vec<String> },
    MissingField { name: String },
    UnknownVariant { name: String, expected: Vec<String> },
    WrongType { message: String },
    Other { message: String },
}

/// The backtick-quoted words of a serde message.
fn quoted(message: &str) -> Vec<String> {
    message
        .split('`')
        .skip(1)
        .step_by(2)
        .map(str::to_owned)
        .collect()
}

fn classify(message: &str) -> Issue {
    let words = quoted(message);
    let first = words.first().cloned().unwrap_or_default();
    let rest = words.get(1..).map(<[String]>::to_vec).unwrap_or_default();
    if message.starts_with("unknown field") {
        Issue::UnknownField {
            name: first,
            expected: rest,
        }
    } else if message.starts_with("missing field") {
        Issue::MissingField { name: first }
    } else if message.starts_with("unknown variant") {
        Issue::UnknownVariant {
            name: first,
            expected: rest,
        }
    } else if message.starts_with("invalid type")
        || message.starts_with("invalid value")
        || message.starts_with("invalid length")
    {
        Issue::WrongType {
            message: message.to_owned(),
        }
    } else {
        Issue::Other {
            message: message.to_owned(),
        }
    }
}

/// How to fix the tree so that deserialisation can go on.
#[derive(Debug)]
enum Repair {
    Remove(Vec<Segment>),
    Set(Vec<Segment>),
}

/// The path up to (not including) the first array index: the key whose whole value a
/// repair replaces.
fn key_part(path: &[Segment]) -> Vec<Segment> {
    path.iter()
        .take_while(|s| matches!(s, Segment::Key(_)))
        .cloned()
        .collect()
}

fn record(
    issue: &Issue,
    path: &[Segment],
    span: &Range<usize>,
    text: &str,
    source: &SourceMap,
    errors: &mut Vec<ConfigError>,
    reported: &mut BTreeSet<String>,
) -> Option<Repair> {
    let origin = source.origin();
    let here = (!span.is_empty() || span.start > 0).then(|| Location::of_offset(text, span.start));
    match issue {
        Issue::UnknownField { name, expected } => {
            let key = render_path(path);
            let suggestion = closest(name, expected.iter().map(String::as_str));
            let message = match &suggestion {
                Some(s) => format!("unknown key `{key}`, did you mean `{s}`?"),
                None if expected.is_empty() => {
                    format!("unknown key `{key}` (this table takes no keys)")
                }
                None => format!(
                    "unknown key `{key}`; valid keys here: {}",
                    expected.join(", ")
                ),
            };
            errors.push(
                ConfigError::new(origin, ErrorKind::UnknownKey, message)
                    .with_key(key)
                    .at(here)
                    .suggest(suggestion),
            );
            Some(Repair::Remove(path.to_vec()))
        }
        Issue::MissingField { name } => {
            let mut missing = key_part(path);
            missing.push(Segment::Key(name.clone()));
            let key = render_path(&missing);
            let table = render_path(path);
            let default = default_value(&missing);
            let is_table = matches!(
                default.as_ref().map(Spanned::get_ref),
                Some(DeValue::Table(_))
            );
            let what = if is_table { "table" } else { "key" };
            let message = if is_table {
                format!("missing table `[{key}]` in {origin}")
            } else if table.is_empty() {
                format!("missing key `{key}` in {origin}")
            } else {
                format!("missing key `{key}` in {origin} (table `[{table}]`)")
            };
            if reported.insert(key.clone()) {
                errors.push(
                    ConfigError::new(origin, ErrorKind::MissingKey, message)
                        .with_key(key)
                        .at(if table.is_empty() {
                            None
                        } else {
                            source.location(&table)
                        }),
                );
            }
            let _ = what;
            default.map(|_| Repair::Set(missing))
        }
        Issue::UnknownVariant { name, expected } => {
            let key = render_path(path);
            let suggestion = closest(name, expected.iter().map(String::as_str));
            let mut message = format!(
                "`{key}` = \"{name}\" is not a valid name; allowed: {}",
                expected.join(", ")
            );
            if let Some(s) = &suggestion {
                message.push_str(&format!("; did you mean `{s}`?"));
            }
            reported.insert(render_path(&key_part(path)));
            errors.push(
                ConfigError::new(origin, ErrorKind::UnknownName, message)
                    .with_key(key)
                    .at(here)
                    .suggest(suggestion),
            );
            let whole = key_part(path);
            default_value(&whole).map(|_| Repair::Set(whole))
        }
        Issue::WrongType { message } => {
            let key = render_path(path);
            let whole = key_part(path);
            reported.insert(render_path(&whole));
            errors.push(
                ConfigError::new(origin, ErrorKind::WrongType, format!("`{key}`: {message}"))
                    .with_key(key)
                    .at(here),
            );
            default_value(&whole).map(|_| Repair::Set(whole))
        }
        Issue::Other { message } => {
            let key = render_path(path);
            let error = ConfigError::new(
                origin,
                ErrorKind::Invalid,
                if key.is_empty() {
                    message.clone()
                } else {
                    format!("`{key}`: {message}")
                },
            )
            .at(here);
            errors.push(if key.is_empty() {
                error
            } else {
                error.with_key(key)
            });
            None
        }
    }
}

/// The shipped default for a key path: gain sets of any name take `gains.soft`, waypoints
/// of any name take `O`, and `[can]` keys come from the CAN example.
fn default_value(path: &[Segment]) -> Option<Spanned<DeValue<'static>>> {
    let mut mapped: Vec<String> = path
        .iter()
        .map(|s| match s {
            Segment::Key(k) => k.clone(),
            Segment::Index(i) => i.to_string(),
        })
        .collect();
    let tree = match mapped.first().map(String::as_str) {
        Some("can") => CAN_TREE.as_ref()?,
        _ => DEFAULT_TREE.as_ref()?,
    };
    match mapped.as_slice() {
        [first, _, ..] if first == "gains" => mapped[1] = "soft".to_owned(),
        [first, second, _, ..] if first == "trajectory" && second == "waypoints" => {
            mapped[2] = "O".to_owned();
        }
        _ => {}
    }
    let (last, parents) = mapped.split_last()?;
    let mut table = tree;
    for key in parents {
        match table.get(key.as_str())?.get_ref() {
            DeValue::Table(t) => table = t,
            _ => return None,
        }
    }
    table.get(last.as_str()).cloned()
}

/// Apply a repair; false if the path does not lead anywhere (nothing would change).
fn apply(root: &mut DeTable<'_>, repair: &Repair) -> bool {
    let (path, value) = match repair {
        Repair::Remove(path) => (path, None),
        Repair::Set(path) => match default_value(path) {
            Some(v) => (path, Some(v)),
            None => return false,
        },
    };
    let Some((Segment::Key(last), parents)) = path.split_last() else {
        return false;
    };
    let mut table = root;
    for segment in parents {
        let Segment::Key(key) = segment else {
            return false;
        };
        match table.get_mut(key.as_str()).map(Spanned::get_mut) {
            Some(DeValue::Table(t)) => table = t,
            _ => return false,
        }
    }
    match value {
        None => table.remove(last.as_str()).is_some(),
        Some(value) => {
            let key = Spanned::new(0..0, std::borrow::Cow::Owned(last.clone()));
            table.insert(key, value);
            true
        }
    }
}
