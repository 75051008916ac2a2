//! Markdown tables of the lab's reports: the header row and its separator from one line.

use std::fmt::Write as _;

/// Writes `header` (`| a | b |`, with `\|` for a bar inside a cell) and the separator
/// row with as many columns.
pub fn head(out: &mut String, header: &str) {
    let columns = header
        .replace("\\|", "")
        .matches('|')
        .count()
        .saturating_sub(1);
    let _ = writeln!(out, "{header}");
    let _ = writeln!(out, "|{}", "---|".repeat(columns));
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_separator_counts_the_columns_not_the_escaped_bars() {
        let mut s = String::new();
        super::head(&mut s, "| law | mean \\|τ\\| (N·m) | peak |");
        assert_eq!(s, "| law | mean \\|τ\\| (N·m) | peak |\n|---|---|---|\n");
    }
}
