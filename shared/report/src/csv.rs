//! Column-oriented CSV tables of `f64` values.

use std::fmt::Write as _;

use crate::ReportError;

/// Formats equal-length `columns` as CSV text: one header line, then one row
/// per index, `\n`-terminated.
///
/// Numbers are printed with `{}` (Rust's shortest round-trip form), so parsing
/// a cell with `str::parse::<f64>` gives back the exact same value, including
/// `NaN`, `inf`, `-inf` and `-0`. Header names containing `,`, `"` or line
/// breaks are quoted RFC 4180 style.
///
/// Errors with [`ReportError::CsvHeader`] if `header` and `columns` differ in
/// length and [`ReportError::CsvColumnLength`] (naming the column) if a column
/// is not as long as the first.
pub fn columns_to_csv(header: &[&str], columns: &[&[f64]]) -> Result<String, ReportError> {
    if header.len() != columns.len() {
        return Err(ReportError::CsvHeader { header_len: header.len(), column_count: columns.len() });
    }
    let rows = columns.first().map_or(0, |c| c.len());
    for (index, (name, column)) in header.iter().zip(columns).enumerate() {
        if column.len() != rows {
            return Err(ReportError::CsvColumnLength {
                column: (*name).to_owned(),
                index,
                len: column.len(),
                first: header[0].to_owned(),
                expected: rows,
            });
        }
    }

    let mut out = String::with_capacity((rows + 1) * columns.len() * 12);
    for (i, name) in header.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        push_field(&mut out, name);
    }
    out.push('\n');
    for row in 0..rows {
        for (i, column) in columns.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            // Writing to a String cannot fail.
            let _ = write!(out, "{}", column[row]);
        }
        out.push('\n');
    }
    Ok(out)
}

/// Appends one header field, quoting it if needed.
fn push_field(out: &mut String, field: &str) {
    if field.contains([',', '"', '\n', '\r']) {
        out.push('"');
        out.push_str(&field.replace('"', "\"\""));
        out.push('"');
    } else {
        out.push_str(field);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_exactly() {
        let a = [0.1, -0.0, 1.0 / 3.0, f64::MAX, f64::MIN_POSITIVE, 5e-324];
        let b = [1e300, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 2.0, 123456.789];
        let csv = columns_to_csv(&["a", "b"], &[&a, &b]).unwrap();
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some("a,b"));
        let mut back_a = Vec::new();
        let mut back_b = Vec::new();
        for line in lines {
            let (x, y) = line.split_once(',').unwrap();
            back_a.push(x.parse::<f64>().unwrap());
            back_b.push(y.parse::<f64>().unwrap());
        }
        assert_eq!(back_a.len(), a.len());
        for (orig, back) in a.iter().chain(&b).zip(back_a.iter().chain(&back_b)) {
            if orig.is_nan() {
                assert!(back.is_nan());
            } else {
                assert_eq!(orig.to_bits(), back.to_bits(), "{orig} vs {back}");
            }
        }
        assert!(csv.ends_with('\n'));
    }

    #[test]
    fn length_mismatch_names_column() {
        let err = columns_to_csv(&["t", "loss"], &[&[1.0, 2.0], &[1.0]]).unwrap_err();
        assert!(matches!(
            &err,
            ReportError::CsvColumnLength { column, index: 1, len: 1, expected: 2, .. } if column == "loss"
        ));
        assert!(err.to_string().contains("\"loss\""), "{err}");

        let err = columns_to_csv(&["t"], &[&[1.0], &[2.0]]).unwrap_err();
        assert!(matches!(err, ReportError::CsvHeader { header_len: 1, column_count: 2 }));
    }

    #[test]
    fn quotes_awkward_header_names() {
        let csv = columns_to_csv(&["a,b", "say \"hi\""], &[&[1.0], &[2.5]]).unwrap();
        assert_eq!(csv, "\"a,b\",\"say \"\"hi\"\"\"\n1,2.5\n");
    }

    #[test]
    fn empty_columns_give_header_only() {
        let csv = columns_to_csv(&["x", "y"], &[&[], &[]]).unwrap();
        assert_eq!(csv, "x,y\n");
    }
}
