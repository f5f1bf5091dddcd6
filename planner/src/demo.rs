//! Demonstrations: end-effector samples recorded by hand (kinesthetic teaching), possibly noisy and
//! unevenly sampled, with optional `stiff` / `soft` segment annotations.
//!
//! # File format (CSV)
//!
//! A header line, then one sample per line:
//!
//! ```text
//! t_s,x_m,y_m,z_m,segment
//! 0.000,0.0,-0.070,-0.150,stiff
//! 0.011,0.0,-0.0699,-0.150,stiff
//! 0.019,0.0,-0.0698,-0.1501,soft
//! ```
//!
//! - `t_s`: time, s; strictly increasing (any spacing, any start).
//! - `x_m`, `y_m`, `z_m`: the platform centre, m, in the Delta's base frame
//!   ([`pliant_model::delta`]: origin at the centre of the motor plane, `z` up, so the platform is
//!   at `z < 0`).
//! - `segment` (optional column): `stiff` or `soft` for each sample. A run of equal labels is one
//!   segment; the boundary between two segments lies half-way between the last sample of one and
//!   the first of the next. Without the column the demonstration carries no annotations.
//!
//! The columns are named by the header and may come in any order; no other column is allowed.
//! Fields may carry surrounding spaces; blank lines are skipped. At least 2 samples. Every number
//! must be finite. Errors name the file and the line (1-based, the header being line 1).

use std::fmt::Write as _;
use std::path::Path;

/// A segment annotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SegmentLabel {
    /// Stiff: positioning (e.g. over a target).
    Stiff,
    /// Soft: e.g. passing an obstacle.
    Soft,
}

impl SegmentLabel {
    /// The label as written in the file.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Stiff => "stiff",
            Self::Soft => "soft",
        }
    }
}

/// One segment: a maximal run of samples with the same label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub label: SegmentLabel,
    /// Start, s: the demonstration's first time for the first segment, otherwise half-way between
    /// the previous segment's last sample and this one's first.
    pub start_s: f64,
    /// End, s (likewise; the demonstration's last time for the last segment).
    pub end_s: f64,
    /// Index of the first and last sample of the run.
    pub first_sample: usize,
    pub last_sample: usize,
}

/// Errors reading or building a demonstration.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("{file}: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}:{line}: {why}")]
    Line { file: String, line: usize, why: String },
    #[error("{file}: a demonstration needs at least 2 samples, found {found}")]
    TooFew { file: String, found: usize },
}

/// A validated demonstration: times strictly increasing, all values finite, at least 2 samples.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Demonstration {
    t_s: Vec<f64>,
    p_m: Vec<[f64; 3]>,
    labels: Option<Vec<SegmentLabel>>,
}

impl Demonstration {
    /// Builds a demonstration from samples (`t_s` in s, `p_m` the platform centre in m, base
    /// frame), with optional per-sample labels. Errors name sample indices (as lines of a file
    /// called `<memory>`, line = index + 2 as if written with a header).
    pub fn new(t_s: Vec<f64>, p_m: Vec<[f64; 3]>, labels: Option<Vec<SegmentLabel>>) -> Result<Self, DemoError> {
        let file = "<memory>";
        if t_s.len() != p_m.len() || labels.as_ref().is_some_and(|l| l.len() != t_s.len()) {
            return Err(DemoError::Line {
                file: file.into(),
                line: 0,
                why: format!(
                    "{} times, {} positions and {} labels: the lengths must agree",
                    t_s.len(),
                    p_m.len(),
                    labels.as_ref().map_or(t_s.len(), Vec::len)
                ),
            });
        }
        for i in 0..t_s.len() {
            check_sample(file, i + 2, &t_s, &p_m, i)?;
        }
        if t_s.len() < 2 {
            return Err(DemoError::TooFew { file: file.into(), found: t_s.len() });
        }
        Ok(Self { t_s, p_m, labels })
    }

    /// Reads a demonstration file (module docs).
    pub fn read_csv(path: &Path) -> Result<Self, DemoError> {
        let file = path.display().to_string();
        let text = pliant_model::input::read_text(path, pliant_model::input::MAX_TABLE_BYTES)
            .map_err(|source| DemoError::Io { file: file.clone(), source })?;
        Self::parse_csv(&text, &file)
    }

    /// Parses the text of a demonstration file; `file` names it in errors (read with the `csv`
    /// crate: fields trimmed, blank lines skipped).
    pub fn parse_csv(text: &str, file: &str) -> Result<Self, DemoError> {
        let line_err = |line: usize, why: String| DemoError::Line { file: file.into(), line, why };
        let line_of = |p: Option<&csv::Position>| p.map_or(0, |p| p.line() as usize);
        let csv_err = |e: csv::Error| line_err(line_of(e.position()), e.to_string());
        let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).flexible(true).from_reader(text.as_bytes());
        let header = reader.headers().map_err(csv_err)?.clone();
        if header.iter().all(str::is_empty) {
            return Err(DemoError::TooFew { file: file.into(), found: 0 });
        }
        let header_line = line_of(header.position());
        // Column positions of t, x, y, z, segment.
        let mut cols: [Option<usize>; 5] = [None; 5];
        let names = ["t_s", "x_m", "y_m", "z_m", "segment"];
        for (c, name) in header.iter().enumerate() {
            let Some(k) = names.iter().position(|n| *n == name) else {
                return Err(line_err(
                    header_line,
                    format!("unknown column `{name}` (expected t_s, x_m, y_m, z_m and optionally segment)"),
                ));
            };
            if cols[k].replace(c).is_some() {
                return Err(line_err(header_line, format!("column `{name}` appears twice")));
            }
        }
        for k in 0..4 {
            if cols[k].is_none() {
                return Err(line_err(header_line, format!("missing column `{}`", names[k])));
            }
        }
        let width = header.len();
        let (mut t_s, mut p_m) = (Vec::new(), Vec::new());
        let mut labels = cols[4].map(|_| Vec::new());
        for record in reader.records() {
            let fields = record.map_err(csv_err)?;
            if fields.iter().all(str::is_empty) {
                continue;
            }
            let line = line_of(fields.position());
            if fields.len() != width {
                return Err(line_err(line, format!("{} fields, the header has {width}", fields.len())));
            }
            let mut v = [0.0; 4];
            for k in 0..4 {
                let field = &fields[cols[k].unwrap_or(k)];
                v[k] = field
                    .parse::<f64>()
                    .map_err(|_| line_err(line, format!("`{}`: `{field}` is not a number", names[k])))?;
            }
            if let (Some(c), Some(l)) = (cols[4], labels.as_mut()) {
                l.push(match &fields[c] {
                    "stiff" => SegmentLabel::Stiff,
                    "soft" => SegmentLabel::Soft,
                    other => return Err(line_err(line, format!("unknown segment label `{other}` (stiff or soft)"))),
                });
            }
            t_s.push(v[0]);
            p_m.push([v[1], v[2], v[3]]);
            check_sample(file, line, &t_s, &p_m, t_s.len() - 1)?;
        }
        if t_s.len() < 2 {
            return Err(DemoError::TooFew { file: file.into(), found: t_s.len() });
        }
        Ok(Self { t_s, p_m, labels })
    }

    /// The file text (module docs) of this demonstration; numbers in Rust's shortest round-trip
    /// form, so [`Demonstration::parse_csv`] gives it back exactly.
    pub fn to_csv(&self) -> String {
        let mut out =
            String::from(if self.labels.is_some() { "t_s,x_m,y_m,z_m,segment\n" } else { "t_s,x_m,y_m,z_m\n" });
        for i in 0..self.len() {
            let p = self.p_m[i];
            let _ = write!(out, "{},{},{},{}", self.t_s[i], p[0], p[1], p[2]);
            if let Some(l) = &self.labels {
                let _ = write!(out, ",{}", l[i].as_str());
            }
            out.push('\n');
        }
        out
    }

    /// Number of samples (at least 2).
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Always false (a demonstration has at least 2 samples); for clippy's `len_without_is_empty`.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// Sample times, s.
    pub fn times(&self) -> &[f64] {
        &self.t_s
    }

    /// Platform positions, m (base frame).
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.p_m
    }

    /// Per-sample labels, if the demonstration is annotated.
    pub fn labels(&self) -> Option<&[SegmentLabel]> {
        self.labels.as_deref()
    }

    /// First and last sample times, s.
    pub fn span(&self) -> (f64, f64) {
        (self.t_s[0], self.t_s[self.t_s.len() - 1])
    }

    /// The index of the sample nearest to `t`.
    pub fn nearest_sample(&self, t: f64) -> usize {
        let k = self.t_s.partition_point(|&s| s < t);
        if k == 0 {
            0
        } else if k >= self.len() {
            self.len() - 1
        } else if t - self.t_s[k - 1] <= self.t_s[k] - t {
            k - 1
        } else {
            k
        }
    }

    /// The position linearly interpolated between samples at `t` (held at the ends), m.
    pub fn interpolate(&self, t: f64) -> [f64; 3] {
        let k = self.t_s.partition_point(|&s| s <= t);
        if k == 0 {
            return self.p_m[0];
        }
        if k >= self.len() {
            return self.p_m[self.len() - 1];
        }
        let (t0, t1) = (self.t_s[k - 1], self.t_s[k]);
        let a = (t - t0) / (t1 - t0);
        let (p0, p1) = (self.p_m[k - 1], self.p_m[k]);
        [p0[0] + a * (p1[0] - p0[0]), p0[1] + a * (p1[1] - p0[1]), p0[2] + a * (p1[2] - p0[2])]
    }

    /// The segments (maximal runs of equal labels), empty without annotations.
    pub fn segments(&self) -> Vec<Segment> {
        let Some(labels) = &self.labels else { return Vec::new() };
        let mut out: Vec<Segment> = Vec::new();
        for (i, &label) in labels.iter().enumerate() {
            match out.last_mut() {
                Some(s) if s.label == label => s.last_sample = i,
                _ => {
                    let start_s = if i == 0 { self.t_s[0] } else { 0.5 * (self.t_s[i - 1] + self.t_s[i]) };
                    if let Some(prev) = out.last_mut() {
                        prev.end_s = start_s;
                    }
                    out.push(Segment {
                        label,
                        start_s,
                        end_s: self.t_s[self.len() - 1],
                        first_sample: i,
                        last_sample: i,
                    });
                }
            }
        }
        out
    }
}

/// Checks sample `i` (finite, later than sample `i - 1`), reporting `line`.
fn check_sample(file: &str, line: usize, t_s: &[f64], p_m: &[[f64; 3]], i: usize) -> Result<(), DemoError> {
    let err = |why: String| DemoError::Line { file: file.into(), line, why };
    let names = ["x_m", "y_m", "z_m"];
    if !t_s[i].is_finite() {
        return Err(err(format!("sample {i}: t_s = {} is not finite", t_s[i])));
    }
    for k in 0..3 {
        if !p_m[i][k].is_finite() {
            return Err(err(format!("sample {i}: {} = {} is not finite", names[k], p_m[i][k])));
        }
    }
    if i > 0 && !(t_s[i] > t_s[i - 1]) {
        return Err(err(format!(
            "sample {i}: time {} s is not later than the previous sample's {} s (times must increase strictly)",
            t_s[i],
            t_s[i - 1]
        )));
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn parses_annotated_files_with_columns_in_any_order() {
        let text = "segment, t_s,z_m,x_m,y_m\nstiff,0,-0.15,0,-0.07\n\nstiff,0.01,-0.15,0,-0.06\nsoft,0.03,-0.14,0,0\nstiff,0.05,-0.15,0,0.07\n";
        let d = Demonstration::parse_csv(text, "demo.csv").unwrap();
        assert_eq!(d.len(), 4);
        assert_eq!(d.positions()[2], [0.0, 0.0, -0.14]);
        let s = d.segments();
        assert_eq!(s.len(), 3);
        assert_eq!((s[0].label, s[0].start_s, s[0].end_s), (SegmentLabel::Stiff, 0.0, 0.02));
        assert_eq!((s[1].label, s[1].first_sample, s[1].last_sample), (SegmentLabel::Soft, 2, 2));
        assert_eq!((s[2].start_s, s[2].end_s), (0.04, 0.05));
        let back = Demonstration::parse_csv(&d.to_csv(), "again").unwrap();
        assert_eq!(back, d);
        assert_eq!(d.nearest_sample(0.026), 2);
        let mid = d.interpolate(0.02);
        assert!((mid[1] + 0.03).abs() < 1e-15 && (mid[2] + 0.145).abs() < 1e-15);
    }

    #[test]
    fn errors_name_the_file_and_line() {
        let cases = [
            ("t_s,x_m,y_m,z_m\n0,0,0,-0.1\n0.1,0,nan,-0.1\n", "demo.csv:3:", "not finite"),
            ("t_s,x_m,y_m,z_m\n0,0,0,-0.1\n0.1,0,0,-0.1\n0.1,0,0,-0.1\n", "demo.csv:4:", "not later"),
            ("t_s,x_m,y_m,z_m\n0,0,0,-0.1\n", "demo.csv:", "at least 2 samples"),
            (
                "t_s,x_m,y_m,z_m,segment\n0,0,0,-0.1,stiff\n1,0,0,-0.1,medium\n",
                "demo.csv:3:",
                "unknown segment label `medium`",
            ),
            ("t_s,x_m,y_m,z_m\n0,0,0,-0.1\n1,0,zero,-0.1\n", "demo.csv:3:", "not a number"),
            ("t_s,x_m,y_m,z_m\n0,0,0,-0.1\n1,0,0\n", "demo.csv:3:", "3 fields"),
            ("t_s,x_m,y_m,w_m\n", "demo.csv:1:", "unknown column `w_m`"),
            ("t_s,x_m,y_m\n", "demo.csv:1:", "missing column `z_m`"),
        ];
        for (text, place, why) in cases {
            let e = Demonstration::parse_csv(text, "demo.csv").unwrap_err().to_string();
            assert!(e.starts_with(place) && e.contains(why), "{text:?}: {e}");
        }
        let missing = Demonstration::read_csv(Path::new("/nonexistent/demo.csv")).unwrap_err().to_string();
        assert!(missing.starts_with("/nonexistent/demo.csv"), "{missing}");
    }
}
