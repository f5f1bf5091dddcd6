//! `[admission]`: the bounds a fleet's trial must keep to be learned from. Defaults when absent;
//! each field checked, naming the file and the field; no part of the fingerprint (the bounds
//! choose which trials are kept, not what a trial does).

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use pliant_experiment::load;
use pliant_node::Admission;
use std::path::{Path, PathBuf};

/// Experiment 1's config with `extra` appended, in `dir`.
fn exp1_with(dir: &Path, extra: &str) -> PathBuf {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/exp1.toml")).unwrap();
    let path = dir.join("exp1.toml");
    std::fs::write(&path, format!("{text}\n{extra}\n")).unwrap();
    path
}

#[test]
fn defaults_apply_and_each_bound_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let plain = load(&exp1_with(dir.path(), "")).unwrap();
    assert_eq!(plain.admission, Admission::default());
    let e = load(&exp1_with(
        dir.path(),
        "[admission]\nmax_late_commands = 0.05\nmax_deadline_misses = 0.02\nmax_tick_lateness_p99 = 1.5\nmax_stale_readings = 4\nmax_refusals = 7",
    ))
    .unwrap();
    assert_eq!(
        e.admission,
        Admission {
            max_late_commands: 0.05,
            max_deadline_misses: 0.02,
            max_tick_lateness_p99: 1.5,
            max_stale_readings: 4,
            max_refusals: 7,
        }
    );
    assert_eq!(e.fingerprint(), plain.fingerprint(), "the bounds are no part of the fingerprint");
}

#[test]
fn bad_bounds_are_refused_naming_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    for (line, field, says) in [
        ("max_late_commands = 1.5", "admission.max_late_commands", "a fraction in [0, 1], got 1.5"),
        ("max_deadline_misses = -0.1", "admission.max_deadline_misses", "a fraction in [0, 1], got -0.1"),
        ("max_late_commands = nan", "admission.max_late_commands", "got NaN"),
        ("max_tick_lateness_p99 = 0.0", "admission.max_tick_lateness_p99", "(0, 100], got 0"),
        ("max_refusals = 0", "admission.max_refusals", "1 to 100, got 0"),
        ("max_refusals = 1000", "admission.max_refusals", "1 to 100, got 1000"),
    ] {
        let err = load(&exp1_with(dir.path(), &format!("[admission]\n{line}"))).unwrap_err().to_string();
        assert!(err.contains("exp1.toml") && err.contains(field) && err.contains(says), "{line}: {err}");
    }
    let err = load(&exp1_with(dir.path(), "[admission]\nmax_lateness = 0.1")).unwrap_err().to_string();
    assert!(err.contains("unknown field `max_lateness`"), "{err}");
}
