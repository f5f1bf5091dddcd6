//! The plan file: joint references, their derivatives, stiffness inputs and the planned platform
//! path at the control rate, with a JSON sidecar of metadata.
//!
//! # Format
//!
//! `NAME.csv` (e.g. `plan.csv`): plain CSV, no comment lines. The header is exactly
//!
//! ```text
//! t_s,q0_rad,q1_rad,q2_rad,qd0_rad_per_s,qd1_rad_per_s,qd2_rad_per_s,qdd0_rad_per_s2,qdd1_rad_per_s2,qdd2_rad_per_s2,d0_rad,d1_rad,d2_rad,x_m,y_m,z_m
//! ```
//!
//! then one line per control tick, times strictly increasing (uniform at the plan's control
//! period, starting at the demonstration's first time):
//! - `t_s`: time, s;
//! - `q0_rad .. q2_rad`: joint references `q̂_i`, rad, in the Delta's kinematic convention
//!   ([`pliant_model::delta`]: the upper arm's angle below the horizontal, 0 when level);
//! - `qd*_rad_per_s`, `qdd*_rad_per_s2`: their first and second time derivatives (analytic, from
//!   the C2 spline);
//! - `d0_rad .. d2_rad`: stiffness inputs `d_i(t)` of the three qbmoves, rad;
//! - `x_m, y_m, z_m`: the planned platform centre (forward kinematics of `q̂`), m, base frame
//!   (`z` up, platform at `z < 0`).
//!
//! Numbers are written in Rust's shortest round-trip form, so reading gives back the exact values.
//!
//! `NAME.json` beside it (the sidecar, [`PlanMeta`]): `format` (`"pliant-plan"`), `version` (1),
//! `csv` (the table's file name), `robot_file` (if known), `geometry` (the
//! [`DeltaGeometry`] used), `settings` (the planner settings), `stiffness_source` (`annotations`,
//! `rule` or `constant`), `samples`, `t0_s`, `dt_s`, and `report` (the trajectory IK's
//! [`TrajectoryReport`]: iterations, solve times, path residuals in m).
//!
//! Both files are written atomically: to a temporary file in the same directory, flushed to disk,
//! then renamed over the final name (and the directory synced), so a crash never leaves a
//! half-written file under the final name.

use std::path::{Path, PathBuf};

use pliant_model::delta::DeltaGeometry;

use crate::trajectory::TrajectoryReport;
use crate::PlanSettings;

/// The CSV header (module docs).
pub const HEADER: &str = "t_s,q0_rad,q1_rad,q2_rad,qd0_rad_per_s,qd1_rad_per_s,qd2_rad_per_s,qdd0_rad_per_s2,qdd1_rad_per_s2,qdd2_rad_per_s2,d0_rad,d1_rad,d2_rad,x_m,y_m,z_m";
const COLUMNS: usize = 16;

/// The plan table (module docs for units and frames).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlanTable {
    pub t_s: Vec<f64>,
    pub q_rad: [Vec<f64>; 3],
    pub qd_rad_per_s: [Vec<f64>; 3],
    pub qdd_rad_per_s2: [Vec<f64>; 3],
    pub d_rad: [Vec<f64>; 3],
    pub p_m: Vec<[f64; 3]>,
}

impl PlanTable {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// True without rows.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// The CSV text.
    pub fn to_csv(&self) -> String {
        use std::fmt::Write as _;
        let mut out = String::with_capacity(64 + self.len() * 16 * 20);
        out.push_str(HEADER);
        out.push('\n');
        for i in 0..self.len() {
            let _ = write!(out, "{}", self.t_s[i]);
            for col in [&self.q_rad, &self.qd_rad_per_s, &self.qdd_rad_per_s2, &self.d_rad] {
                for j in 0..3 {
                    let _ = write!(out, ",{}", col[j][i]);
                }
            }
            let p = self.p_m[i];
            let _ = writeln!(out, ",{},{},{}", p[0], p[1], p[2]);
        }
        out
    }

    /// Parses the CSV text; `file` names it in errors (read with the `csv` crate: fields
    /// trimmed, blank lines skipped).
    pub fn parse_csv(text: &str, file: &str) -> Result<Self, PlanFileError> {
        let err = |line: usize, why: String| PlanFileError::Line { file: file.into(), line, why };
        let line_of = |p: Option<&csv::Position>| p.map_or(0, |p| p.line() as usize);
        let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).flexible(true).from_reader(text.as_bytes());
        let header = reader.headers().map_err(|e| err(line_of(e.position()), e.to_string()))?.clone();
        let joined = header.iter().collect::<Vec<_>>().join(",");
        if joined.is_empty() {
            return Err(err(1, "empty file: the plan header is missing".into()));
        }
        if joined != HEADER {
            return Err(err(
                line_of(header.position()),
                format!("header `{joined}` is not the plan header `{HEADER}`"),
            ));
        }
        let mut t = Self::default();
        for record in reader.records() {
            let fields = record.map_err(|e| err(line_of(e.position()), e.to_string()))?;
            if fields.iter().all(str::is_empty) {
                continue;
            }
            let line = line_of(fields.position());
            if fields.len() != COLUMNS {
                return Err(err(line, format!("{} fields, expected {COLUMNS}", fields.len())));
            }
            let mut v = [0.0; COLUMNS];
            let names: Vec<&str> = HEADER.split(',').collect();
            for c in 0..COLUMNS {
                v[c] = fields[c]
                    .parse::<f64>()
                    .map_err(|_| err(line, format!("`{}`: `{}` is not a number", names[c], &fields[c])))?;
                if !v[c].is_finite() {
                    return Err(err(line, format!("`{}` = {} is not finite", names[c], v[c])));
                }
            }
            if let Some(&last) = t.t_s.last() {
                if !(v[0] > last) {
                    return Err(err(line, format!("t_s = {} s is not later than the previous row's {last} s", v[0])));
                }
            }
            t.t_s.push(v[0]);
            for j in 0..3 {
                t.q_rad[j].push(v[1 + j]);
                t.qd_rad_per_s[j].push(v[4 + j]);
                t.qdd_rad_per_s2[j].push(v[7 + j]);
                t.d_rad[j].push(v[10 + j]);
            }
            t.p_m.push([v[13], v[14], v[15]]);
        }
        if t.is_empty() {
            return Err(err(1, "the plan has no rows".into()));
        }
        Ok(t)
    }
}

/// The sidecar's metadata (module docs).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlanMeta {
    pub format: String,
    pub version: u32,
    /// The table's file name (no directory).
    pub csv: String,
    pub robot_file: Option<String>,
    pub geometry: DeltaGeometry,
    pub settings: PlanSettings,
    pub stiffness_source: crate::StiffnessSource,
    pub samples: usize,
    pub t0_s: f64,
    pub dt_s: f64,
    pub report: TrajectoryReport,
}

/// Errors writing or reading plan files.
#[derive(Debug, thiserror::Error)]
pub enum PlanFileError {
    #[error("{file}: {source}")]
    Io { file: String, source: std::io::Error },
    #[error("{file}:{line}: {why}")]
    Line { file: String, line: usize, why: String },
    #[error("{file}: {why}")]
    Json { file: String, why: String },
}

/// The sidecar's path: the table's path with the extension `json` (`plan.csv` -> `plan.json`).
pub fn sidecar_path(csv_path: &Path) -> PathBuf {
    csv_path.with_extension("json")
}

/// Writes `bytes` to `path` atomically ([`pliant_model::output::write_atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), PlanFileError> {
    pliant_model::output::write_atomic(path, bytes, pliant_model::output::Access::Default)
        .map_err(|source| PlanFileError::Io { file: path.display().to_string(), source })
}

/// Writes the table to `csv_path` and the metadata to its sidecar, both atomically.
pub fn write_plan(csv_path: &Path, table: &PlanTable, meta: &PlanMeta) -> Result<(), PlanFileError> {
    let json = serde_json::to_string_pretty(meta)
        .map_err(|e| PlanFileError::Json { file: sidecar_path(csv_path).display().to_string(), why: e.to_string() })?;
    write_atomic(csv_path, table.to_csv().as_bytes())?;
    write_atomic(&sidecar_path(csv_path), json.as_bytes())
}

/// Reads a plan table.
pub fn read_plan_table(csv_path: &Path) -> Result<PlanTable, PlanFileError> {
    let file = csv_path.display().to_string();
    let text = pliant_model::input::read_text(csv_path, pliant_model::input::MAX_TABLE_BYTES)
        .map_err(|source| PlanFileError::Io { file: file.clone(), source })?;
    PlanTable::parse_csv(&text, &file)
}

/// Reads a plan's sidecar.
pub fn read_plan_meta(json_path: &Path) -> Result<PlanMeta, PlanFileError> {
    let file = json_path.display().to_string();
    let text = pliant_model::input::read_text(json_path, pliant_model::input::MAX_CONFIG_BYTES)
        .map_err(|source| PlanFileError::Io { file: file.clone(), source })?;
    let meta: PlanMeta =
        serde_json::from_str(&text).map_err(|e| PlanFileError::Json { file: file.clone(), why: e.to_string() })?;
    if meta.format != "pliant-plan" || meta.version != 1 {
        return Err(PlanFileError::Json {
            file,
            why: format!("format `{}` version {}: expected `pliant-plan` version 1", meta.format, meta.version),
        });
    }
    Ok(meta)
}
