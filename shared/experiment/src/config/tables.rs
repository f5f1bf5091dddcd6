//! Table files: a CSV column read against its time column `t_s` into a natural cubic spline,
//! with errors naming the file and the line.

use super::ConfigError;
use pliant_model::{CubicSpline, Grid};
use std::path::Path;

/// Reads column `column` against `t_s` from a CSV file into a spline; the table must cover the
/// trial.
pub(super) fn read_table(path: &Path, column: &str, grid: &Grid) -> Result<CubicSpline, ConfigError> {
    let table_err = |line: usize, message: String| ConfigError::Table { file: path.into(), line, message };
    let text = pliant_model::input::read_text(path, pliant_model::input::MAX_TABLE_BYTES)
        .map_err(|source| ConfigError::Read { file: path.into(), source })?;
    let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(text.as_bytes());
    // Errors name the line and the column asked for, never the file's text (the path may point
    // at a file that is not a table).
    let csv_err = |e: csv::Error| {
        let line = e.position().map_or(0, |p| p.line() as usize);
        let why = match e.kind() {
            csv::ErrorKind::UnequalLengths { expected_len, len, .. } => {
                format!("{len} fields, the header has {expected_len}")
            }
            csv::ErrorKind::Utf8 { .. } => "not UTF-8 text".to_string(),
            _ => "not a readable CSV row".to_string(),
        };
        table_err(line, why)
    };
    let headers = reader.headers().map_err(csv_err)?.clone();
    let find = |name: &str| {
        headers.iter().position(|h| h == name).ok_or_else(|| {
            table_err(
                1,
                format!(
                    "the header has no column `{name}` (it needs `t_s` and `{column}`; {} columns found)",
                    headers.len()
                ),
            )
        })
    };
    let (ti, vi) = (find("t_s")?, find(column)?);
    let (mut t, mut v) = (Vec::new(), Vec::new());
    for (row, record) in reader.records().enumerate() {
        let line = row + 2;
        let record = record.map_err(csv_err)?;
        if record.len() != headers.len() {
            return Err(table_err(line, format!("{} fields, the header has {}", record.len(), headers.len())));
        }
        let num = |i: usize| {
            record[i]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| table_err(line, format!("column `{}` is not a finite number", &headers[i])))
        };
        let (tv, vv) = (num(ti)?, num(vi)?);
        if let Some(&prev) = t.last() {
            if tv <= prev {
                return Err(table_err(
                    line,
                    format!("time t_s = {tv} does not increase (previous row {prev}); t_s must be strictly increasing"),
                ));
            }
        }
        t.push(tv);
        v.push(vv);
    }
    if t.len() < 2 {
        return Err(table_err(t.len() + 1, format!("needs at least 2 rows, found {}", t.len())));
    }
    let (first, last) = (t[0], t[t.len() - 1]);
    let end = grid.time(grid.len - 1);
    if first > 0.0 || last < end {
        return Err(table_err(2, format!("the table spans t_s = {first}..{last} s but the trial needs 0..{end} s")));
    }
    CubicSpline::new(t, v).map_err(|e| table_err(0, e.to_string()))
}
