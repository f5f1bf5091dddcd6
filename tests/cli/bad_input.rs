//! Bad input through the binary: a refused config exits non-zero with an error naming the file
//! and the field, before anything runs or is written. (What each config error says is checked in
//! process, by pliant-experiment's `bad_config` tests; the ones here need the binary: output
//! folders, fleet files, `check`'s planning, robot states.)

use super::support::{pliant, root, stderr, write};

/// Writes exp1.toml with `from` replaced by `to` and runs it; returns stderr. Asserts that the run
/// fails and that no output folder appears.
fn run_broken(from: &str, to: &str) -> String {
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    assert!(text.contains(from), "fixture text `{from}` not in exp1.toml");
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "broken.toml", &text.replacen(from, to, 1));
    let out = dir.path().join("out");
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success(), "a broken config ran: {from} -> {to}");
    assert!(!out.exists(), "an output folder was written for a broken config");
    let entries: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(entries.len(), 1, "files left behind: {entries:?}");
    let err = stderr(&o);
    assert!(err.contains("broken.toml"), "error does not name the file: {err}");
    err
}

#[test]
fn unknown_key_is_named() {
    let err = run_broken("damping_nms_per_rad = 0.01", "damping_nms_per_rad = 0.01\ndampnig = 3");
    assert!(err.contains("unknown field `dampnig`"), "{err}");
}

#[test]
fn missing_config_file_is_an_error() {
    let o = pliant(&["run", "configs/does-not-exist.toml", "--quiet"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("does-not-exist.toml"));
}

#[test]
fn rerun_replaces_the_output_folder_atomically() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("stale.txt"), "from an older run").unwrap();
    std::fs::write(out.join("summary.json"), "{}").unwrap();
    // A previous run's folder says so with its marker (without it, the folder is refused).
    std::fs::write(out.join(".pliant-output"), pliant_report::output_marker("run", "exp1", "0")).unwrap();
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    let text = text.replacen("max_iterations = 100", "max_iterations = 3", 1);
    let cfg = write(dir.path(), "short.toml", &text);
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("summary.json").is_file());
    assert!(!out.join("stale.txt").exists(), "the old folder was not replaced");
    let names: Vec<_> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(names.iter().all(|n| !n.contains("partial") && !n.contains(".old")), "{names:?}");
}

#[test]
fn stiffness_schedule_validates_and_runs() {
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    let text = text
        .replacen(
            "stiffness = [{ kind = \"constant\", value = 0.0 }]",
            "stiffness = [{ kind = \"schedule\", blend_s = 0.2, levels = [{ until_s = 0.5, value = 0.3 }, { until_s = 1.5, value = 0.0 }, { value = 0.3 }] }]",
            1,
        )
        .replacen("max_iterations = 100", "max_iterations = 5", 1);
    let text = text.split("[impact]").next().unwrap().to_string();
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "sched.toml", &text);
    let out = dir.path().join("out");
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let trial = std::fs::read_to_string(out.join("cases/R1/trial_first.csv")).unwrap();
    let d: Vec<f64> = trial.lines().skip(1).map(|l| l.split(',').next_back().unwrap().parse().unwrap()).collect();
    assert_eq!(d[0], 0.3);
    assert!(d[1000].abs() < 1e-12 && (d[1999] - 0.3).abs() < 1e-12);
}

#[test]
fn fleet_files_name_the_robot_that_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let chain = root().join("configs/fleets/chain1.toml");
    let chain = chain.to_str().unwrap();
    let check = |name: &str, text: &str| {
        let f = write(dir.path(), name, text);
        let o = pliant(&["check", &f]);
        assert!(!o.status.success(), "{name} passed the check");
        let err = stderr(&o);
        assert!(err.contains(name), "error does not name the file: {err}");
        err
    };
    let err = check(
        "dup.toml",
        &format!("[[robots]]\nname = \"a\"\nconfig = \"{chain}\"\n[[robots]]\nname = \"a\"\nconfig = \"{chain}\"\n"),
    );
    assert!(err.contains("robots[1].name: duplicate robot `a`"), "{err}");
    let err = check("badname.toml", &format!("[[robots]]\nname = \"a/b\"\nconfig = \"{chain}\"\n"));
    assert!(err.contains("robots[0].name"), "{err}");
    let err = check("missing.toml", "[[robots]]\nname = \"a\"\nconfig = \"nowhere.toml\"\n");
    assert!(err.contains("robots[0] `a`") && err.contains("nowhere.toml"), "{err}");
    let err = check("empty.toml", "robots = []\n");
    assert!(err.contains("`robots` is empty"), "{err}");
}

/// configs/exp4.toml (paths made absolute) with `from` replaced by `to`, checked (`pliant check`);
/// returns stderr. Asserts that the check fails and names the file.
fn check_broken_delta(from: &str, to: &str, demo: Option<&str>) -> String {
    let configs = root().join("configs");
    let text = std::fs::read_to_string(configs.join("exp4.toml")).unwrap();
    assert!(text.contains(from), "fixture text `{from}` not in exp4.toml");
    let dir = tempfile::tempdir().unwrap();
    let demo_path = match demo {
        Some(csv) => std::path::PathBuf::from(write(dir.path(), "demo.csv", csv)),
        None => configs.join("exp4/demo.csv"),
    };
    let text = text
        .replacen("\"robots/qbdelta.toml\"", &format!("{:?}", configs.join("robots/qbdelta.toml")), 1)
        .replacen("\"exp4/demo.csv\"", &format!("{demo_path:?}"), 1)
        .replacen(from, to, 1);
    let cfg = write(dir.path(), "broken.toml", &text);
    let o = pliant(&["check", &cfg]);
    assert!(!o.status.success(), "a broken config passed: {from} -> {to}");
    let err = stderr(&o);
    assert!(err.contains("broken.toml") || err.contains("demo.csv"), "error does not name the file: {err}");
    err
}

#[test]
fn delta_configs_name_what_is_wrong() {
    let joint = "[[robot.joints]]\narmature_kg_m2 = 1e-4";
    let err = check_broken_delta(joint, "[[robot.joints]]\nlink_length_m = 0.1\narmature_kg_m2 = 1e-4", None);
    assert!(err.contains("robot.joints[0]") && err.contains("link_"), "{err}");
    let err = check_broken_delta("kind = \"delta\"", "kind = \"delta\"\nplane = \"vertical\"", None);
    assert!(err.contains("plane"), "{err}");
    let err = check_broken_delta("\nradius_m = 0.005", "\nradius_m = 0.0", None);
    assert!(err.contains("robot.obstacles[0]") && err.contains("O1 outer column"), "{err}");
    let err = check_broken_delta("platform_mass_kg = 0.15", "platform_mass_kg = -1.0", None);
    assert!(err.contains("robot.delta.platform_mass_kg"), "{err}");
    let err = check_broken_delta("shape = \"block\"", "shape = \"pyramid\"", None);
    assert!(err.contains("pyramid"), "{err}");
    // Two sources for the references.
    let err = check_broken_delta("[task]\n", "[task]\nplan = \"plan.csv\"\n", None);
    assert!(err.contains("not both"), "{err}");
    // A demonstration with a bad line, and one out of reach: the sample is named.
    let err = check_broken_delta("[task]", "[task]", Some("t_s,x_m,y_m,z_m\n0.0,0,0,-0.15\n0.1,0,zero,-0.15\n"));
    assert!(err.contains("demo.csv:3") && err.contains("y_m"), "{err}");
    let mut demo = String::from("t_s,x_m,y_m,z_m\n");
    for k in 0..=100 {
        let z = if k == 40 { -1.0 } else { -0.15 };
        demo.push_str(&format!("{},0,0,{z}\n", k as f64 * 0.06));
    }
    let err = check_broken_delta("[task]", "[task]", Some(&demo));
    assert!(err.contains("sample 40"), "{err}");
}

#[test]
fn a_chain_config_cannot_take_a_demonstration() {
    let err = run_broken("[task]\n", "[task]\ndemonstration = \"demo.csv\"\n");
    assert!(err.contains("Delta"), "{err}");
}

#[test]
fn the_offline_law_and_its_gain_are_validated() {
    let err = run_broken("max_iterations = 100", "max_iterations = 100\nlaw = \"newton\"");
    assert!(err.contains("learning.law") && err.contains("`newton`: expected \"paper\" or \"inversion\""), "{err}");
    let err = run_broken("max_iterations = 100", "max_iterations = 100\nlaw = \"inversion\"\ninversion_gain = 2.0");
    assert!(err.contains("learning.inversion_gain") && err.contains("must lie in (0, 2), got 2"), "{err}");
    let err = run_broken("max_iterations = 100", "max_iterations = 100\ninversion_gain = 0.5");
    assert!(err.contains("learning.inversion_gain") && err.contains("the inversion law's"), "{err}");
}

#[test]
fn a_warm_start_model_must_exist_and_be_of_the_config_s_robot() {
    let err = run_broken("max_iterations = 100", "max_iterations = 100\nwarm_start = \"missing.json\"");
    assert!(err.contains("learning.warm_start") && err.contains("missing.json"), "{err}");
    // The chain's model on Experiment 1's single link.
    let model = root().join("configs/transfer/chain3-ff.json");
    let line = format!("max_iterations = 100\nwarm_start = \"{}\"", model.display());
    let err = run_broken("max_iterations = 100", &line);
    assert!(err.contains("learning.warm_start") && err.contains("3 joints, the config's robot has 1"), "{err}");
}

#[test]
fn a_robot_state_must_be_named_for_the_robot_s_model_and_hold_this_robot_s() {
    let err = run_broken("max_iterations = 100", "max_iterations = 100\nwarm_start = \"robot\"");
    assert!(err.contains("learning.warm_start") && err.contains("set `learning.robot_state`"), "{err}");
    let err = run_broken("max_iterations = 100", "max_iterations = 100\ncold_baseline = false");
    assert!(err.contains("learning.cold_baseline") && err.contains("warm_start"), "{err}");
    // A state folder holding the chain's model, for Experiment 1's single link: refused before
    // anything runs, whether the run would warm-start from it or only add to it.
    let state = tempfile::tempdir().unwrap();
    std::fs::copy(root().join("configs/transfer/chain3-ff.json"), state.path().join("feedforward-model.json")).unwrap();
    for extra in ["", "\nwarm_start = \"robot\""] {
        let line = format!("max_iterations = 100\nrobot_state = \"{}\"{extra}", state.path().display());
        let err = run_broken("max_iterations = 100", &line);
        assert!(err.contains("feedforward-model.json") && err.contains("3 joints, the config's robot has 1"), "{err}");
    }
}

#[test]
fn a_robot_state_refuses_trials_too_short_to_start_its_model() {
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    // 0.21 s: 210 samples a trial, 10 once 0.1 s at each end are left out, 30 for the 3 cases.
    let text = text[..text.find("[impact]").unwrap()]
        .replacen("duration_s = 2.0\n", "duration_s = 0.21\n", 1)
        .replacen("max_iterations = 100", "max_iterations = 100\nrobot_state = \"arm\"", 1);
    let dir = tempfile::tempdir().unwrap();
    let cfg = write(dir.path(), "short.toml", &text);
    let out = dir.path().join("out");
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("short.toml")
            && err.contains("learning.robot_state")
            && err.contains("(3 cases: 30")
            && err.contains("a model needs 60"),
        "{err}"
    );
    assert!(!out.exists() && !dir.path().join("arm").exists());
}

#[test]
fn the_inversion_law_without_its_q_filter_is_refused() {
    let err = run_broken("q_filter_hz = 10.0", "q_filter_hz = 0.0\nlaw = \"inversion\"");
    assert!(err.contains("learning.law") && err.contains("needs the Q-filter"), "{err}");
}
