//! The one reader of `telemetry.csv`, the inverse of [`TelemetryRecord::write_csv`]:
//! either form (`simulate`'s columns, or the real-time loop's with `cycle` first and
//! `state,fault,wake_latency_us,compute_us` last), columns found by name, rows streamed so
//! that a long recording is never held in memory by the reader. `report`, `identify` and
//! `export` read through it; each keeps only its own policy (which columns it needs,
//! whether a non-finite value is an error, which rows it keeps).
//!
//! Every error names the file and, for a row, its line (1-based, the header is line 1).

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use crate::control::TelemetryRecord;

/// What to do with a last row that has no line end: what a killed recording leaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CutLastRow {
    /// Leave it out (figures and tables of an interrupted experiment).
    Drop,
    /// Read it like any row: a short row is then an error.
    Read,
}

/// Where each field's column is (`None`: the file has no such column; the field reads 0).
#[derive(Debug, Clone, Default)]
struct ColumnMap {
    cycle: Option<usize>,
    t_s: Option<usize>,
    pose: [Option<usize>; 3],
    pose_desired: [Option<usize>; 3],
    q_rad: [Option<usize>; 4],
    q_desired_rad: [Option<usize>; 4],
    tau_nm: [Option<usize>; 4],
    theta_hat: [Option<usize>; 2],
    state: Option<usize>,
    fault: Option<usize>,
    wake_latency_us: Option<usize>,
    compute_us: Option<usize>,
}

impl ColumnMap {
    fn new(columns: &[String]) -> Self {
        let at = |name: &str| columns.iter().position(|c| c == name);
        let many = |names: [&str; 4]| names.map(at);
        Self {
            cycle: at("cycle"),
            t_s: at("t_s"),
            pose: ["x_m", "y_m", "theta_rad"].map(at),
            pose_desired: ["xd_m", "yd_m", "thetad_rad"].map(at),
            q_rad: many(["q1_rad", "q2_rad", "q3_rad", "q4_rad"]),
            q_desired_rad: many(["qd1_rad", "qd2_rad", "qd3_rad", "qd4_rad"]),
            tau_nm: many(["tau1_nm", "tau2_nm", "tau3_nm", "tau4_nm"]),
            theta_hat: ["m_tp_hat", "i_tp_hat"].map(at),
            state: at("state"),
            fault: at("fault"),
            wake_latency_us: at("wake_latency_us"),
            compute_us: at("compute_us"),
        }
    }

    fn record(&self, v: &[f64]) -> TelemetryRecord {
        let get = |i: Option<usize>| i.map_or(0.0, |i| v[i]);
        TelemetryRecord {
            cycle: get(self.cycle) as u64,
            t_s: get(self.t_s),
            pose: self.pose.map(get),
            pose_desired: self.pose_desired.map(get),
            q_rad: self.q_rad.map(get),
            q_desired_rad: self.q_desired_rad.map(get),
            tau_nm: self.tau_nm.map(get),
            theta_hat: self.theta_hat.map(get),
            state: get(self.state) as u8,
            fault: get(self.fault) as u8,
            wake_latency_us: get(self.wake_latency_us) as f32,
            compute_us: get(self.compute_us) as f32,
            ..TelemetryRecord::default()
        }
    }
}

/// One row as read: its line in the file, the record, and the row's numbers in the
/// header's order (for a caller's own checks, e.g. finiteness by column name).
#[derive(Debug, Clone)]
pub struct Row {
    pub line: usize,
    pub record: TelemetryRecord,
    pub values: Vec<f64>,
}

/// An open telemetry CSV: its header read, its rows to come ([`Iterator`]).
pub struct TelemetryCsv<R = BufReader<File>> {
    name: String,
    input: R,
    columns: Vec<String>,
    map: ColumnMap,
    line: usize,
    cut: CutLastRow,
    failed: bool,
}

impl<R> std::fmt::Debug for TelemetryCsv<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "TelemetryCsv({}, line {})", self.name, self.line)
    }
}

impl TelemetryCsv {
    /// Open `path` and read its header. Errors: the file cannot be read, or is empty.
    pub fn open(path: &Path, cut: CutLastRow) -> Result<Self, String> {
        let name = path.display().to_string();
        let f = File::open(path).map_err(|e| format!("cannot read {name}: {e}"))?;
        Self::from_reader(name, BufReader::new(f), cut)
    }
}

impl<R: BufRead> TelemetryCsv<R> {
    /// As [`TelemetryCsv::open`], from any reader; `name` names it in errors.
    pub fn from_reader(name: String, mut input: R, cut: CutLastRow) -> Result<Self, String> {
        let mut header = String::new();
        input
            .read_line(&mut header)
            .map_err(|e| format!("cannot read {name}: {e}"))?;
        if header.trim().is_empty() {
            return Err(format!("{name}: empty file (no CSV header)"));
        }
        let columns: Vec<String> = header
            .trim_end()
            .split(',')
            .map(|c| c.trim().to_owned())
            .collect();
        Ok(Self {
            map: ColumnMap::new(&columns),
            name,
            input,
            columns,
            line: 1,
            cut,
            failed: false,
        })
    }

    /// The header's column names, in order.
    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// The header as written (the names joined by commas).
    pub fn header(&self) -> String {
        self.columns.join(",")
    }

    /// The file's name, as errors show it.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Whether the file has column `name`.
    pub fn has(&self, name: &str) -> bool {
        self.columns.iter().any(|c| c == name)
    }

    /// An error naming the first of `names` the file lacks.
    pub fn require(&self, names: &[&str]) -> Result<(), String> {
        match names.iter().find(|n| !self.has(n)) {
            Some(n) => Err(format!("{} has no column `{n}`", self.name)),
            None => Ok(()),
        }
    }

    fn parse(&self, text: &str) -> Result<Vec<f64>, String> {
        let cells: Vec<&str> = text.split(',').collect();
        if cells.len() != self.columns.len() {
            return Err(format!(
                "{}:{}: {} cells, the header has {} (truncated file?)",
                self.name,
                self.line,
                cells.len(),
                self.columns.len()
            ));
        }
        cells
            .iter()
            .zip(&self.columns)
            .map(|(c, name)| {
                c.trim().parse::<f64>().map_err(|_| {
                    format!(
                        "{}:{}: column `{name}` is not a number: `{c}`",
                        self.name, self.line
                    )
                })
            })
            .collect()
    }
}

impl<R: BufRead> Iterator for TelemetryCsv<R> {
    type Item = Result<Row, String>;

    /// The next row; blank lines are passed over. After an error, nothing more.
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let mut text = String::new();
        loop {
            text.clear();
            self.line += 1;
            match self.input.read_line(&mut text) {
                Ok(0) => return None,
                Ok(_) => {}
                Err(e) => {
                    self.failed = true;
                    return Some(Err(format!("cannot read {}: {e}", self.name)));
                }
            }
            if !text.ends_with('\n') && self.cut == CutLastRow::Drop {
                return None;
            }
            if !text.trim().is_empty() {
                break;
            }
        }
        let row = self
            .parse(text.trim_end_matches(['\n', '\r']))
            .map(|values| Row {
                line: self.line,
                record: self.map.record(&values),
                values,
            });
        self.failed = row.is_err();
        Some(row)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(text: &str, cut: CutLastRow) -> Result<Vec<Row>, String> {
        TelemetryCsv::from_reader("t.csv".into(), text.as_bytes(), cut)?.collect()
    }

    fn written(realtime: bool) -> (TelemetryRecord, String) {
        let record = TelemetryRecord {
            cycle: if realtime { 42 } else { 0 },
            t_s: 0.0042,
            pose: [0.1, -0.2, 0.03],
            pose_desired: [0.11, -0.21, 0.031],
            q_rad: [1.0, 2.0, -1.0, -2.0],
            q_desired_rad: [1.1, 2.1, -1.1, -2.1],
            tau_nm: [0.5, -0.25, 0.125, -4.0],
            theta_hat: [2.5, 0.0125],
            state: if realtime { 3 } else { 0 },
            fault: if realtime { 4 } else { 0 },
            wake_latency_us: if realtime { 12.5 } else { 0.0 },
            compute_us: if realtime { 3.25 } else { 0.0 },
            ..TelemetryRecord::default()
        };
        let mut text = Vec::new();
        TelemetryRecord::write_header(&mut text, realtime).expect("in memory");
        record.write_csv(&mut text, realtime).expect("in memory");
        (record, String::from_utf8(text).expect("ascii"))
    }

    #[test]
    fn reads_back_what_the_writer_wrote_in_both_forms() {
        for realtime in [false, true] {
            let (record, text) = written(realtime);
            let got = rows(&text, CutLastRow::Read).expect("rows");
            assert_eq!(got.len(), 1);
            assert_eq!(got[0].line, 2);
            assert_eq!(got[0].record, record, "realtime {realtime}");
        }
    }

    #[test]
    fn a_cut_last_row_is_dropped_or_named_with_its_line() {
        let (_, text) = written(true);
        let cut = format!("{text}{}", &text.lines().nth(1).expect("row")[..20]);
        assert_eq!(rows(&cut, CutLastRow::Drop).expect("rows").len(), 1);
        let e = rows(&cut, CutLastRow::Read).expect_err("short row");
        assert!(
            e.starts_with("t.csv:3: ") && e.contains("truncated file?"),
            "{e}"
        );
    }

    #[test]
    fn a_bad_cell_names_the_file_the_line_and_the_column_and_ends_the_rows() {
        let e = rows("t_s,x_m\n0,1\n0.1,oops\n0.2,3\n", CutLastRow::Read).expect_err("bad");
        assert_eq!(e, "t.csv:3: column `x_m` is not a number: `oops`");
        let mut it =
            TelemetryCsv::from_reader("t.csv".into(), "t_s\nx\n1\n".as_bytes(), CutLastRow::Read)
                .expect("header");
        assert!(it.next().expect("a row").is_err());
        assert!(it.next().is_none(), "nothing after an error");
    }

    #[test]
    fn blank_lines_are_passed_over_and_missing_columns_read_zero() {
        let got = rows("t_s,x_m\n\n0.5,2\n\n", CutLastRow::Read).expect("rows");
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].line, got[0].record.t_s), (3, 0.5));
        assert_eq!(got[0].record.pose, [2.0, 0.0, 0.0]);
        assert_eq!(got[0].record.tau_nm, [0.0; 4]);
    }

    #[test]
    fn require_names_the_first_missing_column_and_an_empty_file_is_an_error() {
        let csv =
            TelemetryCsv::from_reader("t.csv".into(), "t_s,q1_rad\n".as_bytes(), CutLastRow::Read)
                .expect("header");
        assert!(csv.require(&["t_s", "q1_rad"]).is_ok());
        assert_eq!(
            csv.require(&["t_s", "q2_rad", "q3_rad"])
                .expect_err("missing"),
            "t.csv has no column `q2_rad`"
        );
        let e = TelemetryCsv::from_reader("t.csv".into(), "".as_bytes(), CutLastRow::Read)
            .expect_err("empty");
        assert_eq!(e, "t.csv: empty file (no CSV header)");
    }
}
