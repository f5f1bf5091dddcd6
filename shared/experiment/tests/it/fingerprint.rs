//! The fingerprint that tells a state folder's experiment from another: the hash of the
//! experiment's JSON form, which holds what determines the trials and nothing else.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use pliant_experiment::load;
use std::path::{Path, PathBuf};

fn config(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/exp1.toml")).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, edit(text)).unwrap();
    path
}

#[test]
fn the_fingerprint_follows_what_the_trials_depend_on_and_not_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let a = load(&config(dir.path(), "a.toml", |t| t)).unwrap();
    // Another file with the same content (the path is no part of it).
    std::fs::create_dir(dir.path().join("elsewhere")).unwrap();
    let b = load(&config(&dir.path().join("elsewhere"), "b.toml", |t| t)).unwrap();
    assert_eq!(a.fingerprint(), b.fingerprint());
    assert_eq!(a.fingerprint().len(), 16);
    assert!(a.fingerprint().chars().all(|c| c.is_ascii_hexdigit()));
    // A controller weight, the last digit of a float, a learning setting: each changes it.
    let r =
        load(&config(dir.path(), "r.toml", |t| t.replacen("max_iterations = 100", "max_iterations = 99", 1))).unwrap();
    assert_ne!(a.fingerprint(), r.fingerprint());
    let json = serde_json::to_value(&a).unwrap();
    // The JSON form: what determines the trials, and not the file's path or the bounds of
    // admission (`#[serde(skip)]`).
    for field in ["name", "grid", "robot", "references", "gains", "learning", "cases", "impact"] {
        assert!(json.get(field).is_some(), "{field} is part of the fingerprint");
    }
    for field in ["source", "admission", "robot_state"] {
        assert!(json.get(field).is_none(), "{field} is no part of the fingerprint");
    }
}

#[test]
fn the_json_form_keeps_every_float_to_the_last_bit() {
    // Shortest round-trip floats: what the fingerprint hashes tells apart floats one ulp apart.
    let dir = tempfile::tempdir().unwrap();
    let a = load(&config(dir.path(), "a.toml", |t| t)).unwrap();
    let json = serde_json::to_string(&a).unwrap();
    let back: serde_json::Value = serde_json::from_str(&json).unwrap();
    let first = a.references[0].value[1];
    assert_eq!(back["references"][0]["value"][1].as_f64().unwrap().to_bits(), first.to_bits());
}
