//! Bad configs: every one is refused by `load` with an error naming the file and the field (or
//! the line of a table), before anything runs. (`tests/cli/bad_input.rs` checks through the
//! binary that a refused config exits non-zero and writes nothing.)

use pliant_experiment::load;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("repo root")
}

/// An error with its sources, as the binary prints it (`error: a: b: c`).
fn chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}

/// Loads `text` written as `name` in a fresh folder; returns the error, which must name the file.
fn refused(name: &str, text: &str) -> String {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join(name);
    std::fs::write(&path, text).expect("write config");
    let err = match load(&path) {
        Ok(_) => panic!("{name} loaded"),
        Err(e) => chain(&e),
    };
    assert!(err.contains(name), "the error does not name the file: {err}");
    err
}

/// configs/exp1.toml with `from` replaced by `to`, loaded as `broken.toml`; returns the error.
fn broken(from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).expect("exp1.toml");
    assert!(text.contains(from), "fixture text `{from}` not in exp1.toml");
    refused("broken.toml", &text.replacen(from, to, 1))
}

#[test]
fn an_unknown_key_is_named() {
    let err = broken("damping_nms_per_rad = 0.01", "damping_nms_per_rad = 0.01\ndampnig = 3");
    assert!(err.contains("unknown field `dampnig`"), "{err}");
}

#[test]
fn a_missing_field_is_named() {
    let err = broken("duration_s = 2.0\n", "");
    assert!(err.contains("missing field `duration_s`"), "{err}");
}

#[test]
fn non_positive_r_is_rejected() {
    let err = broken("r = 3.0", "r = 0.0");
    assert!(err.contains("cases[1].r") && err.contains("must lie in [1e-6, 1e6], got 0"), "{err}");
    let err = broken("r = 5.0", "r = -5.0");
    assert!(err.contains("cases[2].r"), "{err}");
}

#[test]
fn a_delta_definition_without_a_budget_is_rejected() {
    let err = broken("r = 3.0", "r = 3.0\ndelta_definition = \"unloaded\"");
    assert!(err.contains("cases[1].delta_definition") && err.contains("no effect"), "{err}");
    let err = broken("eps = 0.9", "eps = 0.9\ndelta_definition = \"loaded_max\"");
    assert!(err.contains("controller.delta_definition"), "{err}");
    let err = broken("r = 3.0", "delta_budget_nm_per_rad = 0.1\ndelta_definition = \"paper\"");
    assert!(err.contains("unknown variant `paper`"), "{err}");
}

#[test]
fn non_positive_q_is_rejected() {
    let err = broken("q = [1.0, 0.01]", "q = [1.0, 0.0]");
    assert!(err.contains("controller.q[1]"), "{err}");
    let err = broken("q = [1.0, 0.01]", "q = [-1.0, 0.01]");
    assert!(err.contains("controller.q[0]"), "{err}");
}

#[test]
fn eps_out_of_range_is_rejected() {
    let err = broken("eps = 0.9", "eps = 1.5");
    assert!(err.contains("controller.eps"), "{err}");
}

#[test]
fn an_unrealisable_reference_is_rejected_before_running() {
    // A 10^4 times heavier link: the motion needs more torque than the softest qbmove gives
    // within its deflection range (1.56 N m at 0.6 rad, d = 0).
    let err = broken("link_mass_kg = 0.3", "link_mass_kg = 3000.0");
    assert!(err.contains("task.references[0]") && err.contains("cannot realise"), "{err}");
}

#[test]
fn a_bad_stiffness_profile_is_rejected() {
    let err = broken(
        "stiffness = [{ kind = \"constant\", value = 0.0 }]",
        "stiffness = [{ kind = \"constant\", value = -0.2 }]",
    );
    assert!(err.contains("task.stiffness[0]"), "{err}");
    let err = broken(
        "stiffness = [{ kind = \"constant\", value = 0.0 }]",
        "stiffness = [{ kind = \"constant\", value = 0.0 }, { kind = \"constant\", value = 0.0 }]",
    );
    assert!(err.contains("task.stiffness") && err.contains("one profile per joint"), "{err}");
}

#[test]
fn overlapping_stiffness_transitions_are_rejected() {
    let err = broken(
        "stiffness = [{ kind = \"constant\", value = 0.0 }]",
        "stiffness = [{ kind = \"schedule\", blend_s = 0.2, levels = [{ until_s = 0.5, value = 0.3 }, { until_s = 0.6, value = 0.0 }, { value = 0.3 }] }]",
    );
    assert!(err.contains("task.stiffness[0].levels") && err.contains("blend"), "{err}");
}

#[test]
fn the_impact_bar_must_be_ahead_of_the_start_and_on_link_0() {
    let err = broken("contact_angle_rad = 0.504", "contact_angle_rad = -0.1");
    assert!(err.contains("impact.contact_angle_rad") && err.contains("ahead of the start"), "{err}");
    let err = broken("probe_m = 0.15", "probe_m = 0.5");
    assert!(err.contains("impact.probe_m") && err.contains("beyond the end of link 0"), "{err}");
    let err = broken("link = 0\n", "link = 1\n");
    assert!(err.contains("impact.link"), "{err}");
}

#[test]
fn case_names_that_share_an_output_folder_are_rejected() {
    let err = broken("[[cases]]\nr = 3.0", "[[cases]]\nname = \"R1\"\nr = 3.0");
    assert!(err.contains("duplicate case name") || err.contains("cases[1].name"), "{err}");
}

#[test]
fn identification_windows_are_validated() {
    let err = broken("[learning]", "[identification]\nrecord_s = 0.01\n\n[learning]");
    assert!(err.contains("identification.record_s"), "{err}");
}

/// exp1.toml with its reference read from `csv` (column `q_rad`) beside it, without the impact.
fn load_with_table(csv: &str) -> Result<(), String> {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("ref.csv"), csv).expect("write table");
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).expect("exp1.toml");
    let from = "references = [{ kind = \"polynomial\", coefficients = [0.0, 0.0, 0.0, 0.589, -0.393, 0.074] }]";
    assert!(text.contains(from));
    let text = text.replacen(from, "references = [{ kind = \"table\", path = \"ref.csv\", column = \"q_rad\" }]", 1);
    let text = text.split("[impact]").next().expect("text").to_string();
    let path = dir.path().join("table.toml");
    std::fs::write(&path, text).expect("write config");
    load(&path).map(|_| ()).map_err(|e| chain(&e))
}

#[test]
fn a_table_reference_loads_when_well_formed() {
    let mut csv = String::from("t_s,q_rad\n");
    for j in 0..=40 {
        let t = j as f64 * 0.05;
        csv.push_str(&format!("{t},{}\n", 0.589 * t.powi(3) - 0.393 * t.powi(4) + 0.074 * t.powi(5)));
    }
    load_with_table(&csv).expect("a well-formed table");
}

#[test]
fn a_bad_table_names_the_file_and_the_line() {
    let err = load_with_table("t_s,q_rad\n0.0,0.0\n1.0,0.2\n0.5,0.3\n2.0,0.8\n").unwrap_err();
    assert!(err.contains("ref.csv, line 4") && err.contains("strictly increasing"), "{err}");
    let err = load_with_table("t_s,q_rad\n0.0,0.0\n1.0\n2.0,0.8\n").unwrap_err();
    assert!(err.contains("ref.csv, line 3"), "{err}");
    let err = load_with_table("t_s,q_rad\n0.0,0.0\n1.0,abc\n2.0,0.8\n").unwrap_err();
    assert!(err.contains("ref.csv, line 3") && err.contains("not a finite number"), "{err}");
    let err = load_with_table("t_s,q_rad\n0.0,0.0\n1.0,0.2\n").unwrap_err();
    assert!(err.contains("ref.csv") && err.contains("trial needs"), "{err}");
}

#[test]
fn a_missing_config_file_is_named() {
    let err = match load(&root().join("configs/does-not-exist.toml")) {
        Ok(_) => panic!("a missing file loaded"),
        Err(e) => chain(&e),
    };
    assert!(err.contains("does-not-exist.toml"), "{err}");
}

#[test]
fn forgetting_and_kept_repeats_need_a_robot_state_and_forgetting_a_weight() {
    let err = broken("max_iterations = ", "keep_repeats = true\nmax_iterations = ");
    assert!(err.contains("learning.keep_repeats") && err.contains("learning.robot_state"), "{err}");
    let err = broken("max_iterations = ", "forgetting = 0.9\nmax_iterations = ");
    assert!(err.contains("learning.forgetting") && err.contains("learning.robot_state"), "{err}");
    for bad in ["1.5", "0.0", "-0.2", "nan"] {
        let err = broken("max_iterations = ", &format!("robot_state = \"arm\"\nforgetting = {bad}\nmax_iterations = "));
        assert!(err.contains("learning.forgetting") && err.contains("expected a weight in (0, 1]"), "{bad}: {err}");
    }
}

/// A fleet file or a robot file given where an experiment config goes is named for what it is,
/// with the command that takes it (not "unknown field `robots`").
#[test]
fn a_fleet_file_or_a_robot_file_is_named_for_what_it_is() {
    let err = chain(&load(&root().join("configs/fleets/fleet8.toml")).unwrap_err());
    assert!(err.contains("fleet8.toml") && err.contains("a fleet file") && err.contains("pliant fleet up"), "{err}");
    let err = chain(&load(&root().join("configs/robots/chain3.toml")).unwrap_err());
    assert!(err.contains("chain3.toml") && err.contains("a robot file") && err.contains("pliant simulate"), "{err}");
    // A config that is merely broken still gets the parser's message.
    let err = broken("duration_s = 2.0\n", "");
    assert!(err.contains("missing field `duration_s`"), "{err}");
}
