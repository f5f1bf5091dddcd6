//! The paper's experiments on their default configs (12-bit encoders, identified models): the
//! acceptance figures of the issue, and the shape of the output folder.

use super::support::{e_of, pliant, run_config, stderr, stdout};

fn reduction(e: &[f64], at: usize) -> f64 {
    1.0 - e[at - 1] / e[0]
}

/// The first iteration at which E is at most `fraction` of E(1).
fn first_below(e: &[f64], fraction: f64) -> usize {
    e.iter().position(|v| *v <= fraction * e[0]).map_or(usize::MAX, |k| k + 1)
}

#[test]
fn experiment_1_learns_and_lower_r_learns_faster_and_pii_presses_hardest() {
    let (s, dir) = run_config("exp1.toml");
    let cases = s["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 3);
    let rs: Vec<f64> = cases.iter().map(|c| c["R"].as_f64().unwrap()).collect();
    assert_eq!(rs, [1.0, 3.0, 5.0]);
    let es: Vec<Vec<f64>> = cases.iter().map(e_of).collect();
    for e in &es {
        assert_eq!(e.len(), 100);
    }
    let r1 = reduction(&es[0], 100);
    assert!(r1 >= 0.70, "R = 1 reduces E by only {:.1}% from iteration 1 to 100", 100.0 * r1);
    // Lower R converges faster: fewer trials to halve E.
    let halving: Vec<usize> = es.iter().map(|e| first_below(e, 0.5)).collect();
    assert!(halving[0] < halving[1] && halving[1] < halving[2], "trials to halve E for R = 1, 3, 5: {halving:?}");
    // delta falls as R grows (Proposition 2), in both definitions, and is reported per joint;
    // the loaded worst case is never below the paper's unloaded figure.
    for key in ["delta_nm_per_rad", "delta_loaded_max_nm_per_rad"] {
        let deltas: Vec<f64> = cases.iter().map(|c| c[key].as_f64().unwrap()).collect();
        assert!(deltas[0] > deltas[1] && deltas[1] > deltas[2], "{key}: {deltas:?}");
    }
    for c in cases {
        assert!(c["delta_loaded_max_nm_per_rad"].as_f64().unwrap() >= c["delta_nm_per_rad"].as_f64().unwrap());
        assert_eq!(c["delta_per_joint_nm_per_rad"].as_array().unwrap().len(), 1);
        assert_eq!(c["delta_loaded_max_per_joint_nm_per_rad"].as_array().unwrap().len(), 1);
        assert_eq!(c["rms_feedback"].as_array().unwrap().len(), 100);
        assert!(c["converged"].is_boolean() && c["rolled_back"].is_array());
    }

    // The PII baseline is tuned by the documented procedure and reported with its E, gains and
    // delta; the procedure either meets its factor or says it did not and keeps the lowest E.
    let tuning = &s["pii"];
    let target = tuning["target_e_rad"].as_f64().unwrap();
    assert_eq!(tuning["tracking_factor"], 1.5);
    let tuned_e = tuning["tuned"]["E"].as_f64().unwrap();
    let sweep_min =
        tuning["sweep"].as_array().unwrap().iter().filter_map(|p| p[1].as_f64()).fold(f64::INFINITY, f64::min);
    if tuning["met"].as_bool().unwrap() {
        assert!(tuned_e <= target, "tuned E {tuned_e} above the target {target}");
    } else {
        assert!(
            sweep_min > target && tuned_e == sweep_min,
            "tuned E {tuned_e}, sweep min {sweep_min}, target {target}"
        );
    }
    assert!(tuned_e < tuning["paper"]["E"].as_f64().unwrap(), "tuning did not improve on the paper's gains");
    assert!(tuning["tuned"]["gains"]["kp"].as_f64().unwrap() > 2.0);
    assert!(
        tuning["tuned"]["delta_nm_per_rad"].as_f64().unwrap() > 10.0 * cases[0]["delta_nm_per_rad"].as_f64().unwrap()
    );

    // Impact phase: once against the bar, the tuned PII presses harder than any learned
    // controller at the impact and after it (high gain, integrators wound up; the learned ones
    // keep their soft feedforward); among the learned ones the force while the trajectory runs
    // into the bar falls as R grows. The paper's gains run too, for comparison.
    let impact = s["impact"].as_array().unwrap();
    assert_eq!(impact.len(), 5);
    let named =
        |n: &str| impact.iter().find(|i| i["controller"] == n).unwrap_or_else(|| panic!("no `{n}` in {impact:?}"));
    let pii = named("PII (28), tuned");
    named("PII (28), paper gains");
    let learned: Vec<&serde_json::Value> = impact.iter().filter(|i| i["R"].is_number()).collect();
    for l in &learned {
        for key in ["peak_force_n", "hold_peak_force_n", "hold_mean_force_n"] {
            assert!(
                pii[key].as_f64().unwrap() > l[key].as_f64().unwrap(),
                "{key}: PII {} vs {} {}",
                pii[key],
                l["controller"],
                l[key]
            );
        }
    }
    let means: Vec<f64> = learned.iter().map(|l| l["mean_force_n"].as_f64().unwrap()).collect();
    assert!(means[0] > means[1] && means[1] > means[2], "mean contact force for R = 1, 3, 5: {means:?}");

    // The output folder holds the CSVs and the plots, and no temporary folder is left.
    let out = dir.path().join("out");
    for f in [
        "impact.csv",
        "cases/R1/iterations.csv",
        "cases/R3/trial_first.csv",
        "cases/R5/trial_last.csv",
        "plots/E.png",
        "plots/E.svg",
        "plots/rms_feedback.png",
        "plots/tracking_R1_j0.svg",
        "plots/impact_force.png",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    // d = 0 throughout: a number in the summary, not a figure.
    assert!(!out.join("plots/stiffness_R3.png").exists());
    let leftovers: Vec<_> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).filter(|n| n != "out").collect();
    assert!(leftovers.is_empty(), "left behind: {leftovers:?}");
    let iterations = std::fs::read_to_string(out.join("cases/R1/iterations.csv")).unwrap();
    assert_eq!(iterations.lines().count(), 101);
    assert!(iterations.starts_with("iteration,E,E_true,rms_feedback,E_j0,rms_feedback_j0"));
    assert!(s["wall_time_s"].as_f64().unwrap() > 0.0);
    assert_eq!(s["schema_version"], 1);
}

#[test]
fn experiment_2_chains_reduce_e_by_60_percent() {
    for (name, joints) in [("exp2-1dof.toml", 1), ("exp2-2dof.toml", 2), ("exp2-3dof.toml", 3)] {
        let (s, _dir) = run_config(name);
        let case = &s["cases"][0];
        assert_eq!(case["R"], 3.0);
        let e = e_of(case);
        let r = reduction(&e, e.len());
        assert!(r >= 0.60, "{name}: E falls by only {:.1}%", 100.0 * r);
        assert_eq!(case["E_per_joint"].as_array().unwrap().len(), joints);
        assert_eq!(case["joints"].as_array().unwrap().len(), joints);
    }
}

#[test]
fn experiment_3_reduces_e_by_90_percent_for_each_d() {
    let (s, _dir) = run_config("exp3.toml");
    let cases = s["cases"].as_array().unwrap();
    let names: Vec<&str> = cases.iter().map(|c| c["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["d=0", "d=0.17", "d=0.44"]);
    for c in cases {
        let e = e_of(c);
        assert!(e.len() <= 150);
        let best = e.iter().copied().fold(f64::INFINITY, f64::min);
        let r = 1.0 - best / e[0];
        assert!(r >= 0.90, "{}: E falls by only {:.1}% within 150 iterations", c["name"], 100.0 * r);
        assert!(1.0 - e[e.len() - 1] / e[0] >= 0.90, "{}: the last E is not 90% below the first", c["name"]);
    }
    // Stiffer co-contraction means more closed-loop stiffness change at the same R.
    let deltas: Vec<f64> = cases.iter().map(|c| c["delta_nm_per_rad"].as_f64().unwrap()).collect();
    assert!(deltas[0] < deltas[2], "{deltas:?}");
    // Gravity loads the spring along the trajectory: the loaded worst case exceeds the paper's
    // unloaded figure, most at the softest setting (the qbmove stiffens with deflection).
    let loaded: Vec<f64> = cases.iter().map(|c| c["delta_loaded_max_nm_per_rad"].as_f64().unwrap()).collect();
    assert!(loaded[0] > 1.2 * deltas[0], "d = 0: loaded {} vs unloaded {}", loaded[0], deltas[0]);
    assert!(loaded.iter().zip(&deltas).all(|(l, u)| l >= u), "{loaded:?} vs {deltas:?}");
}

#[test]
fn literal_law_is_caught_by_the_divergence_guard() {
    let (s, _dir) = run_config("exp1-literal.toml");
    let cases = s["cases"].as_array().unwrap();
    // Without the Q-filter E does not settle; the guard rolls back at least once and says so.
    let rollbacks: usize = cases.iter().map(|c| c["rolled_back"].as_array().unwrap().len()).sum();
    assert!(rollbacks >= 1, "no roll-back in the literal-law run");
    for c in cases {
        for ev in c["rolled_back"].as_array().unwrap() {
            assert!(ev["best_iteration"].as_u64().unwrap() < ev["iteration"].as_u64().unwrap());
            assert!(ev["gain_scale"].as_f64().unwrap() < 1.0);
            assert!(ev["reason"].as_str().unwrap().contains("grew"));
        }
    }
}

#[test]
fn every_shipped_config_validates() {
    let root = super::support::root();
    let mut names = Vec::new();
    for folder in ["configs", "configs/robots", "configs/fleets"] {
        for entry in std::fs::read_dir(root.join(folder)).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().is_some_and(|e| e == "toml") && !p.starts_with(root.join("configs/robots")) {
                names.push(p);
            }
        }
    }
    assert!(names.len() >= 10, "{names:?}");
    for p in names {
        let o = super::support::pliant(&["check", p.to_str().unwrap()]);
        assert!(o.status.success(), "{}: {}", p.display(), super::support::stderr(&o));
    }
}

/// `pliant compare` on Experiment 1: the inversion law reaches twice the encoder floor within 5
/// trials at R = 5 (the softest case) where the paper's law needs several times more, at the same
/// online gains; the table is printed and compare.json written.
#[test]
fn compare_shows_the_inversion_law_learning_in_a_few_trials_at_the_same_delta() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cmp");
    let o = pliant(&["compare", "configs/exp1.toml", "--iterations", "40", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("encoder floor 3.835e-4 rad"), "{}", stdout(&o));
    let c: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("compare.json")).unwrap()).unwrap();
    let cases = c["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 3);
    for x in cases {
        let (paper, inv) = (&x["paper"], &x["inversion"]);
        // Both laws start from the same r^0 on the same plant and seeds.
        assert_eq!(paper["E"][0], inv["E"][0], "{}", x["case"]);
        let k_inv = inv["iterations_to_2x_floor"].as_u64().expect("the inversion law reaches 2x the floor");
        assert!(k_inv <= 5, "{}: {k_inv} trials", x["case"]);
        let k_paper = paper["iterations_to_2x_floor"].as_u64().unwrap_or(41);
        assert!(k_paper >= 2 * k_inv, "{}: paper {k_paper}, inversion {k_inv}", x["case"]);
        assert!(inv["in_band_contraction"].as_f64().unwrap() < 0.5, "{}", x["case"]);
    }
    let r5 = &cases[2];
    assert_eq!(r5["case"], "R=5");
    let k_paper = r5["paper"]["iterations_to_2x_floor"].as_u64();
    assert!(!matches!(k_paper, Some(k) if k < 15), "{r5}");
}

/// Feedforward that carries over: a model trained on three tasks of the 3-joint chain
/// (`configs/transfer/train-*.toml`) warm-starts a held-out task (Experiment 2 time-scaled by
/// 0.7): E(1) at most half of the cold start's, and twice the encoder floor reached in at least
/// 3 times fewer trials, on the same plant, seeds and gains.
#[test]
fn a_feedforward_model_trained_on_three_tasks_warm_starts_a_held_out_one() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("chain3-ff.json");
    let mut args = vec!["train-ff", "--out", model.to_str().unwrap()];
    args.extend([
        "configs/transfer/train-exp2.toml",
        "configs/transfer/train-wide.toml",
        "configs/transfer/train-fast.toml",
    ]);
    let o = pliant(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("joint 2 (coupled):"), "{}", stdout(&o));
    let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&model).unwrap()).unwrap();
    assert_eq!(m["format"], "pliant-feedforward-model");
    assert_eq!(m["trained_on"].as_array().unwrap().len(), 3);
    let text = std::fs::read_to_string(super::support::root().join("configs/transfer/test-time-0.7x.toml")).unwrap();
    let cfg = super::support::write(dir.path(), "test.toml", &text);
    let out = dir.path().join("out");
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    let w = &s["cases"][0]["warm_start"];
    let (cold, warm) = (w["E1_cold"].as_f64().unwrap(), w["E1_warm"].as_f64().unwrap());
    assert!(warm <= 0.5 * cold, "E(1) warm {warm:e}, cold {cold:e}");
    // Within the training: the model's tables whole, each joint's figure reported.
    for j in w["extrapolation"].as_array().unwrap() {
        assert_eq!(j["weight"], 1.0, "{j}");
        assert!(j["figure"].as_f64().unwrap() < 5.0, "{j}");
    }
    assert!(stdout(&o).contains("within the model's training (extrapolation figure"), "{}", stdout(&o));
    let k_cold = w["iterations_to_2x_floor_cold"].as_u64().unwrap();
    let k_warm = w["iterations_to_2x_floor_warm"].as_u64().unwrap();
    assert!(3 * k_warm <= k_cold, "to 2x the floor: warm {k_warm}, cold {k_cold}");
    // The same gains (the warm start changes only the first table): the same delta.
    assert_eq!(w["E_cold"].as_array().unwrap().len(), s["cases"][0]["E"].as_array().unwrap().len());
}

/// A robot's state folder keeps its feedforward model across tasks: each training task run with
/// `robot_state` adds to it (the first starts it), and what it holds after the three is the
/// model `pliant train-ff` fits on the same three at once; a held-out task with
/// `warm_start = "robot"` then starts from it, as from that file, and adds to it in turn.
#[test]
fn a_robot_state_folder_keeps_the_feedforward_model_across_tasks() {
    let dir = tempfile::tempdir().unwrap();
    let root = super::support::root();
    let state = dir.path().join("arm-state");
    let with_state = |name: &str, extra: &str| {
        let text = std::fs::read_to_string(root.join("configs/transfer").join(name)).unwrap();
        let text = text.replacen("[learning]\n", &format!("[learning]\nrobot_state = \"arm-state\"\n{extra}"), 1);
        super::support::write(dir.path(), name, &text)
    };
    let trains = ["train-exp2.toml", "train-wide.toml", "train-fast.toml"];
    for (k, name) in trains.iter().enumerate() {
        let cfg = with_state(name, "");
        let out = dir.path().join(format!("out-{k}"));
        let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        let said = if k == 0 { "started the feedforward model in" } else { "grew the feedforward model in" };
        assert!(stdout(&o).contains(said), "{}", stdout(&o));
    }
    let kept = state.join("feedforward-model.json");
    let read =
        |p: &std::path::Path| -> serde_json::Value { serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap() };
    let m = read(&kept);
    assert_eq!(m["version"], 3);
    assert_eq!(m["trained_on"].as_array().unwrap().len(), 3);
    let fitted = dir.path().join("fitted.json");
    let mut args = vec!["train-ff", "--out", fitted.to_str().unwrap()];
    let train_paths: Vec<String> =
        trains.iter().map(|t| root.join("configs/transfer").join(t).display().to_string()).collect();
    args.extend(train_paths.iter().map(String::as_str));
    let o = pliant(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let f = read(&fitted);
    for (a, b) in m["joints"].as_array().unwrap().iter().zip(f["joints"].as_array().unwrap()) {
        assert_eq!(a["samples"], b["samples"]);
        for (x, y) in a["theta"].as_array().unwrap().iter().zip(b["theta"].as_array().unwrap()) {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= 1e-9 * y.abs() + 1e-12, "kept {x:e}, fitted at once {y:e}");
        }
    }
    // A held-out task, warm-started from the state and from the fitted file, without the cold
    // baseline: the same E(1); the state grows by its case.
    let test = "test-time-0.7x.toml";
    let from_state = with_state(test, "cold_baseline = false\n");
    let text = std::fs::read_to_string(&from_state)
        .unwrap()
        .replace("warm_start = \"chain3-ff.json\"", "warm_start = \"robot\"");
    let from_state = super::support::write(dir.path(), test, &text);
    let out = dir.path().join("out-state");
    let o = pliant(&["run", &from_state, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("(no cold baseline)"), "{}", stdout(&o));
    let s = read(&out.join("summary.json"));
    let w = &s["cases"][0]["warm_start"];
    assert!(w["E1_cold"].is_null() && w["E_cold"].as_array().unwrap().is_empty(), "{w}");
    let text = std::fs::read_to_string(root.join("configs/transfer").join(test)).unwrap().replace(
        "warm_start = \"chain3-ff.json\"",
        &format!("warm_start = \"{}\"\ncold_baseline = false", fitted.display()),
    );
    let from_file = super::support::write(dir.path(), "from-file.toml", &text);
    let out = dir.path().join("out-file");
    let o = pliant(&["run", &from_file, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let wf = &read(&out.join("summary.json"))["cases"][0]["warm_start"];
    let (a, b) = (w["E1_warm"].as_f64().unwrap(), wf["E1_warm"].as_f64().unwrap());
    assert!((a - b).abs() <= 1e-6 * b, "E(1) from the state {a:e}, from the file {b:e}");
    assert!(w["iterations_to_2x_floor_warm"].as_u64().unwrap() <= 3, "{w}");
    assert_eq!(read(&kept)["trained_on"].as_array().unwrap().len(), 4);
    // The held-out task again, from the state it grew: other first tables, but the same task on
    // the same simulator, which the model already holds.
    let before = std::fs::read(&kept).unwrap();
    let out = dir.path().join("out-state-again");
    let o = pliant(&["run", &from_state, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("unchanged (it already holds this task on this plant"), "{}", stdout(&o));
    assert_eq!(std::fs::read(&kept).unwrap(), before);
    // The same training task again: the same trials, which the model already holds.
    let before = std::fs::read(&kept).unwrap();
    let out = dir.path().join("out-again");
    let o =
        pliant(&["run", &dir.path().join(trains[2]).display().to_string(), "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("unchanged (it already holds this task on this plant"), "{}", stdout(&o));
    assert_eq!(std::fs::read(&kept).unwrap(), before);
    // Statistics edited into other valid numbers: refused before anything runs, naming the file.
    let mut edited = read(&kept);
    for x in edited["joints"][2]["statistics"]["moment"].as_array_mut().unwrap() {
        *x = serde_json::json!(3.0 * x.as_f64().unwrap());
    }
    std::fs::write(&kept, serde_json::to_vec(&edited).unwrap()).unwrap();
    let o = pliant(&["run", &from_state, "--quiet", "--out", dir.path().join("out-edited").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("feedforward-model.json") && stderr(&o).contains("edited or damaged"),
        "{}",
        stderr(&o)
    );
}
