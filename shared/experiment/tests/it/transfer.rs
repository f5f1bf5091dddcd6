//! Feedforward that carries over (`pliant_experiment::transfer`), in process: the shipped model
//! of the 3-joint chain warm-starts held-out tasks no worse than cold, however far they lie from
//! its training, and the Delta's model carries over to variations of its task; the robot state
//! counts a task once per plant, forgets when told to, and refuses a model file whose statistics
//! were edited.

use pliant_control::Structure;
use pliant_experiment::transfer::{run_key, task_fingerprint, FeedforwardModel, RobotState, RunPlant};
use pliant_experiment::{load, run, Experiment, Quiet};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("repo root")
}

/// `configs/transfer/NAME.toml`, learning `trials` trials.
fn task(name: &str, trials: usize) -> Experiment {
    let mut e = load(&root().join("configs/transfer").join(format!("{name}.toml"))).expect(name);
    e.stop.max_iterations = trials;
    e
}

/// Every held-out task of `configs/transfer/`, inside the training range and outside it (a far
/// pose, only the tip moving, wider and faster swings): warm E(1) is never above cold E(1); within
/// the range the warm start is used whole and keeps its gains (a rest-to-rest move at most 10 % of
/// cold); a task far outside starts cold.
#[test]
fn a_warm_start_is_never_worse_than_cold_and_keeps_its_gains_within_range() {
    let mut report = Vec::new();
    for (name, within) in [
        ("test-rest-to-rest", true),
        ("test-time-0.7x", true),
        ("test-sines", true),
        ("test-dvar", true),
        ("test-time-1.5x", true),
        ("test-far-pose", false),
        ("test-tip-only", false),
        ("test-wide", false),
        ("test-fast", false),
    ] {
        let r = run(&task(name, 1), &Quiet).expect(name);
        let w = r.cases[0].warm_start.as_ref().expect("a warm start");
        let (cold, warm) = (w.e1_cold.expect("a cold baseline"), w.e1_warm);
        let weight = w.extrapolation[0].weight;
        let figure = w.extrapolation.iter().filter_map(|j| j.figure).fold(0.0, f64::max);
        report.push(format!("{name}: warm/cold {:.3}, figure {figure:.2}, weight {weight:.2}", warm / cold));
        assert!(warm <= cold, "{name}: warm E(1) {warm:e} above cold {cold:e}\n{}", report.join("\n"));
        assert!(w.extrapolation.iter().all(|j| j.weight == weight), "one weight for the robot: {:?}", w.extrapolation);
        if within {
            assert_eq!(weight, 1.0, "{name}: within the training, the model's tables whole\n{}", report.join("\n"));
        }
    }
    let rest = run(&task("test-rest-to-rest", 1), &Quiet).expect("rest-to-rest");
    let w = rest.cases[0].warm_start.as_ref().expect("a warm start");
    assert!(w.e1_warm <= 0.1 * w.e1_cold.expect("cold"), "rest-to-rest within range: {w:?}");
    let far = run(&task("test-far-pose", 1), &Quiet).expect("far pose");
    let w = far.cases[0].warm_start.as_ref().expect("a warm start");
    assert!(w.extrapolation.iter().all(|j| j.weight == 0.0 && j.figure.unwrap() > 50.0), "{:?}", w.extrapolation);
    eprintln!("{}", report.join("\n"));
}

/// After trial 1 a joint whose start explained its spring's torque worse than the cold model is
/// restarted cold, and the residuals behind the decision are reported; a joint whose start did
/// better keeps learning from it.
#[test]
fn after_the_first_trial_a_worse_start_restarts_cold_and_says_why() {
    // The far pose with the model's tables forced whole (a model whose statistics are dropped
    // cannot be scored and is used whole, as a version 1 file).
    let mut e = task("test-far-pose", 2);
    let model = e.warm_start.as_mut().expect("warm start");
    model.joints.iter_mut().for_each(|j| j.statistics = None);
    let r = run(&e, &Quiet).expect("far pose");
    let w = r.cases[0].warm_start.as_ref().expect("a warm start");
    assert!(w.extrapolation.iter().all(|j| j.weight == 1.0 && j.figure.is_none()), "{:?}", w.extrapolation);
    assert!(w.e1_warm > 2.0 * w.e1_cold.unwrap(), "the whole model hurts on a far pose: {w:?}");
    let restarted: Vec<usize> = w.extrapolation.iter().filter(|j| j.restarted_cold).map(|j| j.joint).collect();
    assert!(!restarted.is_empty(), "{:?}", w.extrapolation);
    for j in &w.extrapolation {
        let (warm, cold) = (j.trial1_residual_warm_nm.unwrap(), j.trial1_residual_cold_nm.unwrap());
        assert_eq!(j.restarted_cold, warm > pliant_experiment::transfer::RESTART_MARGIN * cold, "{j:?}");
    }
}

/// The robot state's record of runs: the same task on the simulator is the same run whatever
/// tables it started from; on devices a repeat is the same run unless `keep_repeats`, which keys it
/// by its measurements; another task is another run.
#[test]
fn a_task_is_kept_once_per_plant_unless_repeats_are_kept() {
    let e = task("test-time-0.7x", 1);
    let r = run(&e, &Quiet).expect("run");
    let mut cold = e.clone();
    cold.warm_start = None;
    cold.cold_baseline = true;
    let sim = run_key(&e, &r, &RunPlant::Simulator, false);
    assert_eq!(sim, run_key(&cold, &r, &RunPlant::Simulator, false), "the tables are not the task");
    assert_eq!(sim, run_key(&e, &r, &RunPlant::Simulator, true), "a simulator repeats its measurements");
    let bus = RunPlant::Devices("qbmove /dev/ttyUSB0 ids 1,2,3".into());
    assert_ne!(run_key(&e, &r, &bus, false), sim);
    assert_eq!(run_key(&e, &r, &bus, false), run_key(&cold, &r, &bus, false));
    assert!(run_key(&e, &r, &bus, true).starts_with("trials "));
    let other = task("test-sines", 1);
    assert_ne!(task_fingerprint(&other), task_fingerprint(&e));

    // Growing: the same run is not added twice; with forgetting and repeats kept on devices it is,
    // the samples so far weighing `forgetting`.
    let mut m = FeedforwardModel::from_run(&e, &r, &RunPlant::Simulator, Structure::Coupled).expect("model");
    assert_eq!(m.structure(), Structure::Coupled);
    let count = m.joints[0].samples;
    assert!(!m.grow(&e, &r, &RunPlant::Simulator).expect("grow"), "the same run again");
    let mut e2 = e.clone();
    e2.robot_state = Some(RobotState { dir: PathBuf::from("unused"), keep_repeats: true, forgetting: 0.5 });
    let r2 = run(&e2, &Quiet).expect("run");
    assert!(m.grow(&e2, &r2, &bus).expect("grow"), "a repeat on devices, kept");
    let st = m.joints[0].statistics.as_ref().expect("statistics");
    assert_eq!(st.count, 2 * count);
    assert!((st.total_weight() - 1.5 * count as f64).abs() < 1e-6, "{}", st.total_weight());
    // A second repeat with the same measurements is the same run.
    assert!(!m.grow(&e2, &r2, &bus).expect("grow"));
    // What was grown writes and reads back.
    let bytes = m.to_file_bytes().expect("bytes");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("m.json");
    std::fs::write(&path, bytes).expect("write");
    assert_eq!(FeedforwardModel::read(&path).expect("read"), m);
}

/// A model file whose statistics were edited into other valid numbers (a moment tripled) is
/// refused when read, naming the joint and the coefficient; so is a version 2 file claiming
/// coupled features. The shipped version 3 model reads.
#[test]
fn a_model_whose_statistics_were_edited_is_refused() {
    let shipped = root().join("configs/transfer/chain3-ff.json");
    let m = FeedforwardModel::read(&shipped).expect("the shipped model reads");
    assert_eq!((m.version, m.structure()), (3, Structure::Coupled));
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&shipped).unwrap()).unwrap();
    for x in v["joints"][1]["statistics"]["moment"].as_array_mut().unwrap() {
        *x = serde_json::json!(3.0 * x.as_f64().unwrap());
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("edited.json");
    std::fs::write(&path, serde_json::to_vec(&v).unwrap()).unwrap();
    let why = FeedforwardModel::read(&path).unwrap_err();
    assert!(why.contains("joints[1]: theta[0] (qdd)") && why.contains("edited or damaged"), "{why}");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&shipped).unwrap()).unwrap();
    v["version"] = serde_json::json!(2);
    std::fs::write(&path, serde_json::to_vec(&v).unwrap()).unwrap();
    let why = FeedforwardModel::read(&path).unwrap_err();
    assert!(why.contains("own features only"), "{why}");
}

/// The Delta (Experiment 4's robot, in free space): a model trained on three variations of the
/// demonstration (`configs/transfer/delta/train-*.toml`: scaled, shifted, slower) warm-starts
/// held-out variations at a small fraction of the cold E(1).
#[test]
fn the_delta_carries_its_feedforward_over_to_held_out_variations_of_its_task() {
    let mut report = Vec::new();
    for name in ["test-large", "test-moved", "test-slow"] {
        let path = root().join("configs/transfer/delta").join(format!("{name}.toml"));
        let mut e = load(&path).expect(name);
        e.stop.max_iterations = 1;
        let r = run(&e, &Quiet).expect(name);
        let w = r.cases[0].warm_start.as_ref().expect("a warm start");
        let ratio = w.e1_warm / w.e1_cold.expect("a cold baseline");
        report.push(format!("{name}: warm/cold {ratio:.3}, weight {:.2}", w.extrapolation[0].weight));
        assert!(ratio <= 0.1, "{}", report.join("\n"));
    }
    eprintln!("{}", report.join("\n"));
}
