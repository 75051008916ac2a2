//! Where a configuration came from, and where each of its keys sits in the file.
//!
//! The TOML text is parsed once more into `toml::de::DeTable`, whose every key and value
//! carries its byte span; the spans are turned into `line:column` and kept per dotted key
//! (array elements as `key[i]`), so that errors found after deserialisation (ranges,
//! trajectory, stability) can point at the offending value.

use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;

use toml::de::{DeTable, DeValue};

/// A 1-based line and column (columns count characters).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Location {
    pub line: usize,
    pub column: usize,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.line, self.column)
    }
}

impl Location {
    /// The location of byte `offset` in `text` (clamped to the text). Builds a line
    /// index each time: to locate many offsets of one text, use a [`LineIndex`].
    pub fn of_offset(text: &str, offset: usize) -> Self {
        LineIndex::new(text).locate(offset)
    }
}

/// The byte offset of every line start of a text, so that an offset becomes a
/// `line:column` by binary search instead of a rescan of the text before it. Columns
/// count characters; the last located position is remembered so that walking the values
/// of one long line in order stays linear.
#[derive(Debug)]
pub struct LineIndex<'t> {
    text: &'t str,
    /// Byte offset of the start of each line; `starts[0] == 0`.
    starts: Vec<usize>,
    /// The last lookup: (line index, byte offset, column at that offset).
    last: std::cell::Cell<Option<(usize, usize, usize)>>,
}

impl<'t> LineIndex<'t> {
    pub fn new(text: &'t str) -> Self {
        let mut starts = vec![0];
        starts.extend(
            text.bytes()
                .enumerate()
                .filter(|(_, b)| *b == b'\n')
                .map(|(i, _)| i + 1),
        );
        Self {
            text,
            starts,
            last: std::cell::Cell::new(None),
        }
    }

    /// The location of byte `offset` (clamped to the text, moved back to a character
    /// boundary).
    pub fn locate(&self, offset: usize) -> Location {
        let mut offset = offset.min(self.text.len());
        while !self.text.is_char_boundary(offset) {
            offset -= 1;
        }
        // The last line whose start is at or before `offset`.
        let line = self.starts.partition_point(|&s| s <= offset) - 1;
        let (from, column_from) = match self.last.get() {
            Some((l, o, c)) if l == line && o <= offset => (o, c),
            _ => (self.starts[line], 1),
        };
        let column = column_from + self.text[from..offset].chars().count();
        self.last.set(Some((line, offset, column)));
        Location {
            line: line + 1,
            column,
        }
    }

    /// The text of the 1-based `line`, without its line break.
    pub(crate) fn line_text(&self, line: usize) -> &'t str {
        let Some(&start) = self.starts.get(line.wrapping_sub(1)) else {
            return "";
        };
        let end = self.starts.get(line).map_or(self.text.len(), |&e| e - 1);
        self.text[start..end.max(start)].trim_end_matches('\r')
    }

    /// Number of lines (a text without a final line break still has its last line).
    pub(crate) fn lines(&self) -> usize {
        self.starts.len()
    }
}

/// The origin name of a configuration and the location of every key in it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SourceMap {
    origin: String,
    locations: BTreeMap<String, Location>,
}

impl SourceMap {
    pub(crate) fn new(origin: &str, index: &LineIndex<'_>, root: &DeTable<'_>) -> Self {
        let mut map = Self {
            origin: origin.to_owned(),
            locations: BTreeMap::new(),
        };
        let mut visit = |path: &str, span: Range<usize>| {
            map.locations
                .insert(path.to_owned(), index.locate(span.start));
        };
        walk_table(root, "", &mut visit);
        map
    }

    /// File name (or other origin) of the configuration.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// Where the value of a dotted key (`gains.soft.ks`, `limits.joint_min_deg[2]`) starts,
    /// or the header of a table. Falls back to the enclosing key for array elements.
    pub fn location(&self, key: &str) -> Option<Location> {
        let mut key = key;
        loop {
            if let Some(location) = self.locations.get(key) {
                return Some(*location);
            }
            let cut = key.rfind(['[', '.'])?;
            key = &key[..cut];
        }
    }
}

/// Join a dotted key; keys that are not bare TOML keys are quoted.
pub(crate) fn join_key(prefix: &str, key: &str) -> String {
    let bare = !key.is_empty()
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    let key = if bare {
        key.to_owned()
    } else {
        format!("\"{}\"", key.escape_default())
    };
    if prefix.is_empty() {
        key
    } else {
        format!("{prefix}.{key}")
    }
}

fn walk_table(table: &DeTable<'_>, prefix: &str, visit: &mut impl FnMut(&str, Range<usize>)) {
    for (key, value) in table.iter() {
        let path = join_key(prefix, key.get_ref());
        visit(&path, value.span());
        walk_value(value.get_ref(), &path, visit);
    }
}

fn walk_value(value: &DeValue<'_>, path: &str, visit: &mut impl FnMut(&str, Range<usize>)) {
    match value {
        DeValue::Table(table) => walk_table(table, path, visit),
        DeValue::Array(array) => {
            for (i, item) in array.iter().enumerate() {
                let item_path = format!("{path}[{i}]");
                visit(&item_path, item.span());
                walk_value(item.get_ref(), &item_path, visit);
            }
        }
        _ => {}
    }
}

/// One step of a key path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Segment {
    Key(String),
    Index(usize),
}

pub(crate) fn render_path(path: &[Segment]) -> String {
    let mut out = String::new();
    for segment in path {
        match segment {
            Segment::Key(key) => out = join_key(&out, key),
            Segment::Index(i) => out.push_str(&format!("[{i}]")),
        }
    }
    out
}

/// The key or array element that an error span points at: among the nodes whose key or
/// value span contains `span`, the one with the smallest such span (the deepest on a tie).
/// Subtrees for which `skip` says yes are ignored (values inserted by error recovery carry
/// spans of another text). An empty span means the document root.
pub(crate) fn locate(
    root: &DeTable<'_>,
    span: &Range<usize>,
    skip: &dyn Fn(&[Segment]) -> bool,
) -> Vec<Segment> {
    let mut best: Option<(usize, Vec<Segment>)> = None;
    if !span.is_empty() {
        search_table(root, &mut Vec::new(), span, skip, &mut best);
    }
    best.map(|(_, path)| path).unwrap_or_default()
}

type Best = Option<(usize, Vec<Segment>)>;

fn consider(path: &[Segment], spans: [Range<usize>; 2], span: &Range<usize>, best: &mut Best) {
    for outer in spans {
        if outer.start <= span.start && span.end <= outer.end {
            let len = outer.end - outer.start;
            let better = match best {
                None => true,
                Some((best_len, best_path)) => {
                    len < *best_len || (len == *best_len && path.len() > best_path.len())
                }
            };
            if better {
                *best = Some((len, path.to_vec()));
            }
        }
    }
}

fn search_table(
    table: &DeTable<'_>,
    path: &mut Vec<Segment>,
    span: &Range<usize>,
    skip: &dyn Fn(&[Segment]) -> bool,
    best: &mut Best,
) {
    for (key, value) in table.iter() {
        path.push(Segment::Key(key.get_ref().to_string()));
        if !skip(path) {
            consider(path, [key.span(), value.span()], span, best);
            search_value(value.get_ref(), path, span, skip, best);
        }
        path.pop();
    }
}

fn search_value(
    value: &DeValue<'_>,
    path: &mut Vec<Segment>,
    span: &Range<usize>,
    skip: &dyn Fn(&[Segment]) -> bool,
    best: &mut Best,
) {
    match value {
        DeValue::Table(table) => search_table(table, path, span, skip, best),
        DeValue::Array(array) => {
            for (i, item) in array.iter().enumerate() {
                path.push(Segment::Index(i));
                consider(path, [item.span(), item.span()], span, best);
                search_value(item.get_ref(), path, span, skip, best);
                path.pop();
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_become_lines_and_columns() {
        let text = "a = 1\nbé = 2\n";
        assert_eq!(
            Location::of_offset(text, 0),
            Location { line: 1, column: 1 }
        );
        assert_eq!(
            Location::of_offset(text, 6),
            Location { line: 2, column: 1 }
        );
        let pos = text
            .find('=')
            .map(|_| text.rfind('=').unwrap_or(0))
            .unwrap_or(0);
        assert_eq!(
            Location::of_offset(text, pos),
            Location { line: 2, column: 4 }
        );
    }

    #[test]
    fn keys_are_quoted_when_not_bare() {
        assert_eq!(
            join_key("trajectory.waypoints", "A"),
            "trajectory.waypoints.A"
        );
        assert_eq!(join_key("gains", "my set"), "gains.\"my set\"");
    }
}
