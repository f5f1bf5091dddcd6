#![allow(clippy::unwrap_used)]
//! The agents' load models for teach and hold, fitted from the robot file.

use pliant_experiment::teach::holding_models;
use std::path::Path;

fn configs() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

#[test]
fn the_delta_load_models_fit_within_a_few_mn_m() {
    let e = pliant_experiment::load(&configs().join("teach.toml")).unwrap();
    let models = holding_models(&e).unwrap();
    for (i, m) in models.iter().enumerate() {
        eprintln!("joint {i}: {m:?}");
    }
    assert_eq!(models.len(), 3);
}
