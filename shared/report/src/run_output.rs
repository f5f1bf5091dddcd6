//! A run's output folder, written atomically (a temporary folder renamed at the end, so a crashed
//! run never looks complete):
//!
//! ```text
//! summary.json                     every case's numbers (schema in docs/outputs.md)
//! impact.csv                       t_s, then the contact force (N) under each controller
//! cases/<case>/iterations.csv      iteration, E, E_true, rms_feedback, E_j<i>, rms_feedback_j<i>
//! cases/<case>/trial_first.csv     t_s, then per joint qhat, q (measured), q_true, r, r_ff, d
//! cases/<case>/trial_last.csv      the same for the last trial
//! plots/E.*                        E(k) of every case, log scale
//! plots/rms_feedback.*             RMS of r - r_ff per iteration, every case
//! plots/tracking_<case>_j<i>.*     joint i: q(t) at the first and last trial with q̂(t); q̂ − q in mrad
//! plots/stiffness_<case>.*         d_i(t) of every joint (none when every d is constant)
//! plots/impact_force.*             contact force under each controller (with an impact phase)
//! ```
//!
//! A Delta robot's run (one with a [`DeltaScene`]: Experiment 4) adds per case:
//!
//! ```text
//! cases/<case>/paths.csv           t_s, then the platform centre's x, y, z (m, base frame) of the
//!                                  planned path (planned_*), the first and the last trial
//!                                  (first_*, last_*: forward kinematics of q_true; NaN where a
//!                                  trial has no sample), one row per sample
//! plots/E_per_joint_<case>.*       E(k) of each joint and of all joints, log scale
//! plots/platform_path_<case>.*     top view (x-y) and side view (y-z or x-z, along the path's
//!                                  longer horizontal spread: y-z for Experiment 4): the tool
//!                                  centre's demonstrated (points), planned, first and last
//!                                  iteration's paths, the obstacles (grey) and the obstacles
//!                                  grown by the tool radius (dashed), mm, equal scales
//! plots/contact_force_<case>.*     peak contact force per iteration with each obstacle and with
//!                                  any, the iteration each is cleared from in the legend (with
//!                                  obstacles)
//! ```

use crate::paths::render_paths;
use crate::{columns_to_csv, figures, render, OutputDir, ReportError};
pub use pliant_experiment::config::slug;
use pliant_experiment::runner::DeltaScene;
use pliant_experiment::{CaseResult, RunResult, TrialTrace};
use std::path::{Path, PathBuf};

/// Version of the `summary.json` layout.
pub const SUMMARY_SCHEMA_VERSION: u32 = 1;

/// The `summary.json` document.
pub fn summary_json(result: &RunResult) -> serde_json::Value {
    let mut v = serde_json::to_value(result).unwrap_or(serde_json::Value::Null);
    if let Some(obj) = v.as_object_mut() {
        obj.insert("schema_version".into(), SUMMARY_SCHEMA_VERSION.into());
    }
    v
}

fn trial_csv(case: &CaseResult, trace: &TrialTrace, t: &[f64]) -> Result<String, ReportError> {
    let n = trace.logs.len();
    let len = trace.logs.first().map_or(0, |l| l.len());
    let mut header: Vec<String> = vec!["t_s".into()];
    let mut cols: Vec<&[f64]> = vec![&t[..len]];
    for i in 0..n {
        for name in ["qhat", "q", "q_true", "r", "r_ff", "d"] {
            header.push(format!("{name}_{i}"));
        }
        cols.push(&case.references[i].value[..len]);
        cols.push(&trace.logs[i].q);
        cols.push(&trace.q_true[i]);
        cols.push(&trace.logs[i].r);
        cols.push(&trace.feedforward[i]);
        cols.push(&case.stiffness[i][..len]);
    }
    let h: Vec<&str> = header.iter().map(String::as_str).collect();
    columns_to_csv(&h, &cols)
}

fn iterations_csv(case: &CaseResult) -> Result<String, ReportError> {
    let k: Vec<f64> = (1..=case.e.len()).map(|k| k as f64).collect();
    let mut header: Vec<String> = ["iteration", "E", "E_true", "rms_feedback"].iter().map(|s| s.to_string()).collect();
    let mut cols: Vec<&[f64]> = vec![&k, &case.e, &case.e_true, &case.rms_feedback];
    for (i, (e, r)) in case.e_per_joint.iter().zip(&case.rms_feedback_per_joint).enumerate() {
        header.push(format!("E_j{i}"));
        header.push(format!("rms_feedback_j{i}"));
        cols.push(e);
        cols.push(r);
    }
    let h: Vec<&str> = header.iter().map(String::as_str).collect();
    columns_to_csv(&h, &cols)
}

/// `cases/<case>/paths.csv` of a Delta robot's run (module docs), as many rows as `t`.
fn paths_csv(scene: &DeltaScene, case: &CaseResult, t: &[f64]) -> Result<String, ReportError> {
    let n = t.len();
    let planned: Vec<[f64; 3]> = (0..n).map(|j| scene.planned_p_m.get(j).copied().unwrap_or([f64::NAN; 3])).collect();
    let first = figures::true_platform_path(scene, &case.first_trial, n);
    let last = figures::true_platform_path(scene, &case.last_trial, n);
    let mut header = vec!["t_s".to_string()];
    let mut cols: Vec<Vec<f64>> = Vec::new();
    for (name, path) in [("planned", &planned), ("first", &first), ("last", &last)] {
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            header.push(format!("{name}_{axis}_m"));
            cols.push(path.iter().map(|p| p[k]).collect());
        }
    }
    let h: Vec<&str> = header.iter().map(String::as_str).collect();
    let c: Vec<&[f64]> = std::iter::once(t).chain(cols.iter().map(Vec::as_slice)).collect();
    columns_to_csv(&h, &c)
}

/// A Delta robot's files of `case` (module docs).
fn delta_case_outputs(
    out: &OutputDir,
    result: &RunResult,
    scene: &DeltaScene,
    case: &CaseResult,
    plots: &Path,
) -> Result<(), ReportError> {
    let name = slug(&case.name);
    out.write_file(&format!("cases/{name}/paths.csv"), paths_csv(scene, case, &result.t_s)?.as_bytes())?;
    if let Some(fig) = figures::e_per_joint_figure(result, case) {
        render(&fig, plots, &format!("E_per_joint_{name}"))?;
    }
    let paths = figures::platform_path_scene(result, scene, case);
    if !paths.traces.is_empty() {
        render_paths(&paths, plots, &format!("platform_path_{name}"))?;
    }
    if let Some(fig) = figures::contact_force_figure(result, case) {
        render(&fig, plots, &format!("contact_force_{name}"))?;
    }
    Ok(())
}

/// The file that marks a folder as Pliant's own output: JSON `{"format": "pliant-output",
/// "version": 1, "kind": "run" | "plan", "name": ..., "fingerprint": ...}` (the experiment's
/// fingerprint for a run, the demonstration's file for a plan). Only a folder holding it is ever
/// replaced or written into.
pub const OUTPUT_MARKER: &str = ".pliant-output";

/// The marker's JSON for an output of `kind` (`run`, `plan`).
pub fn output_marker(kind: &str, name: &str, fingerprint: &str) -> String {
    serde_json::json!({
        "format": "pliant-output",
        "version": 1,
        "kind": kind,
        "name": name,
        "fingerprint": fingerprint,
    })
    .to_string()
}

/// Whether `path` may become (or be replaced by) a Pliant output folder of `kind`: it does not
/// exist, is an empty folder, or is a folder Pliant wrote (its [`OUTPUT_MARKER`] says so, for the
/// same `kind`). Anything else (a file, a link, a folder of the user's, even one holding a
/// `summary.json`) is refused, saying why: replacing it would delete its files.
pub fn check_output_folder(path: &Path, kind: &str) -> Result<(), ReportError> {
    let refuse = |why: String| Err(ReportError::NotAnOutput { path: path.to_path_buf(), why });
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(ReportError::io(path, e)),
        Ok(meta) if meta.file_type().is_symlink() => return refuse("a symbolic link".into()),
        Ok(meta) if !meta.is_dir() => return refuse("a file".into()),
        Ok(_) => {}
    }
    let marker = path.join(OUTPUT_MARKER);
    match std::fs::symlink_metadata(&marker) {
        Ok(meta) if meta.is_file() && meta.len() <= 4096 => {
            let text = std::fs::read_to_string(&marker).unwrap_or_default();
            let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
            if v["format"] != "pliant-output" {
                return refuse(format!("its {OUTPUT_MARKER} is not a Pliant marker"));
            }
            if v["kind"] != kind {
                return refuse(format!("it holds a Pliant {} output, not a {kind}", v["kind"].as_str().unwrap_or("?")));
            }
            Ok(())
        }
        Ok(_) => refuse(format!("its {OUTPUT_MARKER} is not a small regular file")),
        Err(_) => match std::fs::read_dir(path).map_err(|e| ReportError::io(path, e))?.next() {
            None => Ok(()),
            Some(_) if path.join("summary.json").exists() => refuse(format!(
                "it holds a summary.json but no {OUTPUT_MARKER} marker: written by an older Pliant, or not by Pliant"
            )),
            Some(_) => refuse(format!("a folder of other files, without Pliant's {OUTPUT_MARKER} marker")),
        },
    }
}

/// Whether `path` may receive a run's output folder ([`check_output_folder`] for `run`):
/// `run --out` and `fleet up --out` call it before anything runs.
pub fn check_output_target(path: &Path) -> Result<(), ReportError> {
    check_output_folder(path, "run")
}

/// Makes `path` a Pliant output folder of `kind` to write files into (a plan's folder): checked
/// as [`check_output_folder`] says, created if missing, and marked.
pub fn claim_output_folder(path: &Path, kind: &str, name: &str, fingerprint: &str) -> Result<(), ReportError> {
    check_output_folder(path, kind)?;
    std::fs::create_dir_all(path).map_err(|e| ReportError::io(path, e))?;
    crate::write_file_atomic(&path.join(OUTPUT_MARKER), output_marker(kind, name, fingerprint).as_bytes())
}

/// Writes the whole folder to `final_path` (replacing an older one only once complete).
pub fn write_outputs(result: &RunResult, final_path: &Path) -> Result<PathBuf, ReportError> {
    check_output_target(final_path)?;
    let out = OutputDir::create(final_path)?;
    out.write_file(OUTPUT_MARKER, output_marker("run", &result.name, &result.fingerprint).as_bytes())?;
    let json = serde_json::to_string_pretty(&summary_json(result)).unwrap_or_default();
    out.write_file("summary.json", json.as_bytes())?;
    let plots = out.path().join("plots");
    for case in &result.cases {
        let dir = format!("cases/{}", slug(&case.name));
        out.write_file(&format!("{dir}/iterations.csv"), iterations_csv(case)?.as_bytes())?;
        out.write_file(&format!("{dir}/trial_first.csv"), trial_csv(case, &case.first_trial, &result.t_s)?.as_bytes())?;
        out.write_file(&format!("{dir}/trial_last.csv"), trial_csv(case, &case.last_trial, &result.t_s)?.as_bytes())?;
        // A case whose every trial failed has no trace to plot.
        for i in 0..case.references.len() {
            if let Some(panels) = figures::tracking_figure(result, case, i) {
                let stem = format!("tracking_{}_j{i}", slug(&case.name));
                crate::render_panels(&panels, &plots, &stem, &[crate::Format::Png, crate::Format::Svg])?;
            }
        }
        if case.last_trial.logs.first().is_some_and(|l| !l.is_empty()) {
            if let Some(fig) = figures::stiffness_figure(result, case) {
                render(&fig, &plots, &format!("stiffness_{}", slug(&case.name)))?;
            }
        }
        if let Some(scene) = &result.delta_scene {
            delta_case_outputs(&out, result, scene, case, &plots)?;
        }
    }
    render(&figures::error_figure(result, true), &plots, "E")?;
    render(&figures::rms_figure(result, true), &plots, "rms_feedback")?;
    if !result.impact.is_empty() {
        let len = result.impact.iter().map(|i| i.force_n.len()).max().unwrap_or(0);
        let dt = if result.t_s.len() > 1 { result.t_s[1] - result.t_s[0] } else { 1e-3 };
        let t: Vec<f64> = (0..len).map(|j| j as f64 * dt).collect();
        let mut header = vec!["t_s".to_string()];
        let padded: Vec<Vec<f64>> = result
            .impact
            .iter()
            .map(|i| {
                let mut f = i.force_n.clone();
                f.resize(len, f64::NAN);
                f
            })
            .collect();
        let mut cols: Vec<&[f64]> = vec![&t];
        for (i, f) in result.impact.iter().zip(&padded) {
            header.push(format!("force_n_{}", slug(&i.controller)));
            cols.push(f);
        }
        let h: Vec<&str> = header.iter().map(String::as_str).collect();
        out.write_file("impact.csv", columns_to_csv(&h, &cols)?.as_bytes())?;
        if let Some(fig) = figures::impact_figure(result, None) {
            render(&fig, &plots, "impact_force")?;
        }
    }
    out.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Outputs never delete a user's files (issue 31): only a missing or empty folder, or one
    /// Pliant marked as its own of the same kind, may be replaced or written into.
    #[test]
    fn only_a_folder_pliant_marked_is_replaced() {
        let tmp = tempfile::tempdir().unwrap();
        let at = |name: &str| tmp.path().join(name);
        assert!(check_output_target(&at("new")).is_ok());
        std::fs::create_dir(at("empty")).unwrap();
        assert!(check_output_target(&at("empty")).is_ok());
        // A user's folder holding a file named summary.json (not even JSON) and other files.
        std::fs::create_dir(at("mine")).unwrap();
        std::fs::write(at("mine/summary.json"), "not json at all").unwrap();
        std::fs::write(at("mine/thesis.tex"), "years of work").unwrap();
        let why = check_output_target(&at("mine")).unwrap_err().to_string();
        assert!(why.contains("mine") && why.contains("no .pliant-output marker"), "{why}");
        std::fs::create_dir(at("other")).unwrap();
        std::fs::write(at("other/plan.csv"), "t_s\n").unwrap();
        let why = check_output_folder(&at("other"), "plan").unwrap_err().to_string();
        assert!(why.contains("without Pliant's .pliant-output marker"), "{why}");
        std::fs::write(at("file"), "x").unwrap();
        assert!(check_output_target(&at("file")).unwrap_err().to_string().contains("a file"));
        std::os::unix::fs::symlink(at("mine"), at("link")).unwrap();
        assert!(check_output_target(&at("link")).unwrap_err().to_string().contains("symbolic link"));
        // Marked: a plan folder may be written again, but not replaced by a run, and a fake
        // marker is not a marker.
        claim_output_folder(&at("plan"), "plan", "demo.csv", "robot.toml").unwrap();
        assert!(check_output_folder(&at("plan"), "plan").is_ok());
        let why = check_output_target(&at("plan")).unwrap_err().to_string();
        assert!(why.contains("a Pliant plan output, not a run"), "{why}");
        std::fs::write(at("mine/.pliant-output"), "{}").unwrap();
        assert!(check_output_target(&at("mine")).unwrap_err().to_string().contains("not a Pliant marker"));
        assert!(claim_output_folder(&at("other"), "plan", "d", "r").is_err());
        assert_eq!(std::fs::read_to_string(at("other/plan.csv")).unwrap(), "t_s\n");
    }
}
