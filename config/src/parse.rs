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

use crate::error::{ConfigError, ConfigErrors, ErrorKind, closest, echo};
use crate::schema::Config;
use crate::schema::defaults::{CAN_EXAMPLE_TOML, EMBEDDED_TOML};
use crate::source::{LineIndex, Segment, SourceMap, join_key, locate, render_path};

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

/// Largest configuration file (bytes): a full file with every limit used is far smaller.
pub const MAX_FILE_BYTES: usize = 1 << 20;

/// At most this many errors are listed; the rest are counted in one last error.
pub const MAX_REPORTED_ERRORS: usize = 100;

/// Parse and range-check; no trajectory or stability checks.
pub(crate) fn parse(text: &str, origin: &str) -> Result<Config, ConfigErrors> {
    if text.len() > MAX_FILE_BYTES {
        let index = LineIndex::new(text);
        return Err(ConfigErrors::from(
            ConfigError::new(
                origin,
                ErrorKind::Invalid,
                format!(
                    "the file has {} bytes: a configuration is at most {MAX_FILE_BYTES} bytes (1 MiB); the limit is passed here",
                    text.len()
                ),
            )
            .at(Some(index.locate(MAX_FILE_BYTES))),
        ));
    }
    let index = LineIndex::new(text);
    let (root, syntax) = DeTable::parse_recoverable(text);
    if !syntax.is_empty() {
        let mut errors: Vec<ConfigError> = syntax
            .iter()
            .map(|e| syntax_error(e, text, &index, root.get_ref(), origin))
            .collect();
        limit_errors(&mut errors);
        return Err(ConfigErrors { errors });
    }
    let source = SourceMap::new(origin, &index, root.get_ref());
    let mut errors: Vec<ConfigError> = Vec::new();
    let (config, inserted) = deserialize_repairing(root, &index, &source, &mut errors);
    let Some(mut config) = config else {
        limit_errors(&mut errors);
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
        limit_errors(&mut errors);
        Err(ConfigErrors { errors })
    }
}

/// Deserialise `tree`, repairing it after each error, at most [`MAX_REPAIRS`] times; the
/// errors met on the way go to `errors`. Returns the configuration if one came out, and
/// the paths whose values were put in from the defaults.
fn deserialize_repairing(
    root: Spanned<DeTable<'_>>,
    index: &LineIndex,
    source: &SourceMap,
    errors: &mut Vec<ConfigError>,
) -> (Option<Config>, Vec<Vec<Segment>>) {
    let mut tree = root;
    // Paths whose values came from the defaults: their spans belong to another text.
    let mut inserted: Vec<Vec<Segment>> = Vec::new();
    let mut reported: BTreeSet<String> = BTreeSet::new();

    let mut config = None;
    let mut repairs_exhausted = true;
    for _ in 0..MAX_REPAIRS {
        match Config::deserialize(toml::de::Deserializer::from(tree.clone())) {
            Ok(cfg) => {
                config = Some(cfg);
                repairs_exhausted = false;
                break;
            }
            Err(e) => {
                let skip = |p: &[Segment]| inserted.iter().any(|i| p.starts_with(i));
                let span = e.span().unwrap_or(0..0);
                let path = locate(tree.get_ref(), &span, &skip);
                let issue = classify(e.message());
                let Some(repair) =
                    record(&issue, &path, &span, index, source, errors, &mut reported)
                else {
                    repairs_exhausted = false;
                    break;
                };
                if !apply(tree.get_mut(), &repair) {
                    repairs_exhausted = false;
                    break;
                }
                if let Repair::Set(p) = &repair {
                    inserted.push(p.clone());
                }
            }
        }
    }
    if config.is_none() && repairs_exhausted {
        let at = errors.last().and_then(|e| e.location);
        errors.push(
            ConfigError::new(
                source.origin(),
                ErrorKind::Invalid,
                format!(
                    "stopped after {MAX_REPAIRS} structural errors: more may follow; fix these first"
                ),
            )
            .at(at),
        );
    }
    (config, inserted)
}

/// Keep the first [`MAX_REPORTED_ERRORS`] errors and count the others in one more.
pub(crate) fn limit_errors(errors: &mut Vec<ConfigError>) {
    if errors.len() <= MAX_REPORTED_ERRORS {
        return;
    }
    let omitted = errors.len() - MAX_REPORTED_ERRORS;
    let first = errors[MAX_REPORTED_ERRORS].clone();
    errors.truncate(MAX_REPORTED_ERRORS);
    let mut more = ConfigError::new(
        &first.origin,
        first.kind,
        format!("… and {omitted} more error(s) not listed (the first {MAX_REPORTED_ERRORS} are)"),
    )
    .at(first.location);
    more.key = first.key;
    errors.push(more);
}

/// A TOML syntax error, with the key it concerns when the text shows it: a duplicate
/// key or table names the dotted key and where it was first defined, and a key with
/// nothing after `=` says that its value is missing.
fn syntax_error(
    e: &toml::de::Error,
    text: &str,
    index: &LineIndex,
    root: &DeTable<'_>,
    origin: &str,
) -> ConfigError {
    let span = e.span();
    let location = span.as_ref().map(|s| index.locate(s.start));
    let raw = e.message().trim_end();
    let error = |message: String, key: Option<String>| {
        let error = ConfigError::new(origin, ErrorKind::Syntax, message).at(location);
        match key {
            Some(k) => error.with_key(k),
            None => error,
        }
    };
    let Some(span) = span else {
        return error(format!("TOML syntax error: {raw}"), None);
    };
    let line = location.map_or(0, |l| l.line);
    let line_text = index.line_text(line);
    if raw.starts_with("duplicate key") {
        let written = text.get(span.clone()).unwrap_or("").trim();
        let name = written.trim_matches(['"', '\'']);
        let header = line_text.trim_start().starts_with('[');
        let (key, first) = if header {
            // The recovered tree keeps the duplicate's span: find the first header in
            // the text.
            let table = header_at(index, line);
            let first = table
                .as_ref()
                .and_then(|t| (1..line).find(|l| header_at(index, *l).as_ref() == Some(t)));
            (table, first)
        } else {
            match first_definition(root, name, span.start, index) {
                Some((key, at)) => (Some(key), Some(at.line)),
                None => (
                    Some(join_key(
                        &enclosing_table(index, line).unwrap_or_default(),
                        name,
                    )),
                    None,
                ),
            }
        };
        let shown = key.clone().unwrap_or_else(|| name.to_owned());
        let what = if header {
            format!("duplicate table `[{shown}]`")
        } else {
            format!("duplicate key `{shown}`")
        };
        let before = first.map_or_else(String::new, |line| {
            format!(": already defined at line {line}")
        });
        return error(
            format!("TOML syntax error: {what}{before} (a key or table may be defined only once)"),
            key,
        );
    }
    // `key =` with nothing (or only a comment) after it.
    let after = text.get(span.start..).unwrap_or("");
    let rest_of_line = after.split('\n').next().unwrap_or("").trim();
    let key = line_key(index, line);
    if let Some(key) = &key
        && (rest_of_line.is_empty() || rest_of_line.starts_with('#'))
        && line_text.contains('=')
        && line_text.find('=').is_some_and(|eq| {
            let col = location.map_or(0, |l| l.column);
            line_text[..eq].chars().count() < col
        })
    {
        return error(
            format!(
                "missing value for key `{key}`: nothing follows `=` (write a number, a quoted string, true/false or an array)"
            ),
            Some(key.clone()),
        );
    }
    match key {
        Some(key) => error(format!("TOML syntax error in `{key}`: {raw}"), Some(key)),
        None => error(format!("TOML syntax error: {raw}"), None),
    }
}

/// The dotted path and location of the key called `name` defined last before `offset`
/// (the first definition of a duplicated key).
fn first_definition(
    root: &DeTable<'_>,
    name: &str,
    offset: usize,
    index: &LineIndex,
) -> Option<(String, crate::source::Location)> {
    fn visit(
        table: &DeTable<'_>,
        prefix: &str,
        name: &str,
        offset: usize,
        best: &mut Option<(usize, String)>,
    ) {
        for (key, value) in table.iter() {
            let path = join_key(prefix, key.get_ref());
            let start = key.span().start;
            if key.get_ref() == name
                && start < offset
                && best.as_ref().is_none_or(|(b, _)| start >= *b)
            {
                *best = Some((start, path.clone()));
            }
            if let DeValue::Table(t) = value.get_ref() {
                visit(t, &path, name, offset, best);
            }
        }
    }
    let mut best = None;
    visit(root, "", name, offset, &mut best);
    best.map(|(start, path)| (path, index.locate(start)))
}

/// The header `[a.b]` (or `[[a.b]]`) in force at 1-based `line`, read from the text.
fn enclosing_table(index: &LineIndex, line: usize) -> Option<String> {
    (1..line.min(index.lines() + 1))
        .rev()
        .find_map(|l| header_at(index, l))
}

/// The dotted path of the table header on 1-based `line`, if that line is one.
fn header_at(index: &LineIndex, line: usize) -> Option<String> {
    let t = index.line_text(line).trim();
    let t = t.split('#').next().unwrap_or("").trim();
    let inner = t.strip_prefix('[')?.strip_suffix(']')?;
    let inner = inner.trim_start_matches('[').trim_end_matches(']').trim();
    let plain = !inner.is_empty()
        && inner
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | ' ' | '"' | '\''));
    plain.then(|| {
        inner
            .split('.')
            .map(|k| k.trim().trim_matches(['"', '\'']))
            .fold(String::new(), |acc, k| join_key(&acc, k))
    })
}

/// The dotted key written at the start of 1-based `line` (`key = …`), with its table.
fn line_key(index: &LineIndex, line: usize) -> Option<String> {
    let text = index.line_text(line);
    let (left, _) = text.split_once('=')?;
    let left = left.trim();
    let plain = !left.is_empty()
        && left
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | ' ' | '"' | '\''));
    if !plain {
        return None;
    }
    let table = enclosing_table(index, line).unwrap_or_default();
    Some(
        left.split('.')
            .map(|k| k.trim().trim_matches(['"', '\'']))
            .fold(table, |acc, k| join_key(&acc, k)),
    )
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
    index: &LineIndex,
    source: &SourceMap,
    errors: &mut Vec<ConfigError>,
    reported: &mut BTreeSet<String>,
) -> Option<Repair> {
    let origin = source.origin();
    let here = (!span.is_empty() || span.start > 0).then(|| index.locate(span.start));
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
        Issue::MissingField { name } => record_missing(name, path, source, errors, reported),
        Issue::UnknownVariant { name, expected } => {
            let key = render_path(path);
            let suggestion = closest(name, expected.iter().map(String::as_str));
            let mut message = format!(
                "`{key}` = \"{}\" is not a valid name; allowed: {}",
                echo(name),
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
                ConfigError::new(
                    origin,
                    ErrorKind::WrongType,
                    wrong_type_message(&key, message),
                )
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

/// A missing key or table: an error (once per key), and the shipped default to put in
/// its place when there is one.
fn record_missing(
    name: &str,
    path: &[Segment],
    source: &SourceMap,
    errors: &mut Vec<ConfigError>,
    reported: &mut BTreeSet<String>,
) -> Option<Repair> {
    let origin = source.origin();
    let mut missing = key_part(path);
    missing.push(Segment::Key(name.to_owned()));
    let key = render_path(&missing);
    let table = render_path(path);
    let default = default_value(&missing);
    let is_table = matches!(
        default.as_ref().map(Spanned::get_ref),
        Some(DeValue::Table(_))
    );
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
    default.map(|_| Repair::Set(missing))
}

/// serde's wrong-type message, with an array's length put in words.
fn wrong_type_message(key: &str, message: &str) -> String {
    // From `schema::exact`: "invalid length 7, expected exactly 4 elements".
    if let Some(rest) = message.strip_prefix("invalid length ")
        && let Some((found, expected)) = rest.split_once(", expected ")
    {
        return format!(
            "`{key}` has {found} element{}: allowed length {expected} (longer arrays are refused, not truncated)",
            if found == "1" { "" } else { "s" }
        );
    }
    format!("`{key}`: {message}")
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
