//! The test side's reader of the numeric CSV files the daemon writes (telemetry.csv and its
//! `.incomplete` form): a header of column names, then rows of numbers.

use std::path::Path;

/// The header and every row of a numeric CSV file.
///
/// # Panics
/// Naming the file, if it cannot be read, has no header, or holds a cell that is not a
/// number. A row shorter than the header is returned as it is: [`assert_complete`] checks.
pub fn read(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .unwrap_or_else(|| panic!("{}: no header", path.display()))
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| {
            l.split(',')
                .map(|v| {
                    v.parse::<f64>()
                        .unwrap_or_else(|e| panic!("{}: cell {v:?}: {e}", path.display()))
                })
                .collect::<Vec<f64>>()
        })
        .collect();
    (header, rows)
}

/// Panics unless every row has as many cells as the header.
pub fn assert_complete(header: &[String], rows: &[Vec<f64>]) {
    assert!(
        rows.iter().all(|r| r.len() == header.len()),
        "every row complete"
    );
}

/// The index of column `name`.
///
/// # Panics
/// Naming the column, if the header has no such column.
pub fn col(header: &[String], name: &str) -> usize {
    header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("column {name}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_header_and_the_numbers() {
        let dir = crate::fs::fresh_dir("testkit", "csv");
        let path = dir.join("t.csv");
        std::fs::write(&path, "t_s,x_m\n0,1.5\n0.001,-2e-3\n").expect("write");
        let (h, rows) = read(&path);
        assert_eq!(col(&h, "x_m"), 1);
        assert_eq!(rows, vec![vec![0.0, 1.5], vec![0.001, -2e-3]]);
        assert_complete(&h, &rows);
    }

    #[test]
    #[should_panic(expected = "every row complete")]
    fn a_short_row_is_not_complete() {
        assert_complete(&["a".into(), "b".into()], &[vec![1.0]]);
    }
}
