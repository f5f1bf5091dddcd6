//! A lockstep fleet in one process learns exactly what the in-process runner learns, and a
//! learner node restarted on its state folder replays its trials instead of running them.

use crate::support::{root, InProcessRobot};
use pliant_experiment::{load, run, Experiment, Quiet};
use pliant_fleet::actuators::{ActuatorSpec, Clock};
use pliant_fleet::learner::{FleetExecutor, PlantLogs};
use pliant_fleet::learner_node::{run_trials, state_fingerprint, LearnerFiles, LearnerRun};
use pliant_msgs::Keys;
use std::path::Path;
use std::sync::Arc;

/// `configs/<name>` with `iterations` learning trials per case, written into `dir`, and loaded.
fn short(dir: &Path, name: &str, iterations: usize) -> Experiment {
    let text = std::fs::read_to_string(root().join("configs").join(name)).expect("config");
    assert!(text.contains("max_iterations = 100"), "{name}");
    let path = dir.join(name);
    std::fs::write(&path, text.replacen("max_iterations = 100", &format!("max_iterations = {iterations}"), 1))
        .expect("write config");
    load(&path).expect("the config loads")
}

/// Runs `e` over a lockstep fleet of one plant node and one agent per joint, in this process,
/// through the learner node's run (`files`: its output and state folders).
fn fleet_run(e: &Experiment, fleet: &str, files: &LearnerFiles) -> LearnerRun {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let keys = Keys::new(fleet, "robot0").expect("keys");
    let e = Arc::new(e.clone());
    let _guard = rt.enter();
    let robot = InProcessRobot::start(&rt, &e, &keys, Clock::Lockstep, None);
    let learner = robot.client.clone();
    let exec = rt
        .block_on(FleetExecutor::new(rt.handle().clone(), learner, keys, e.dof(), PlantLogs::PlantNode))
        .expect("the learner's executor")
        .with_admission(e.admission);
    let fingerprint = state_fingerprint(&e, &ActuatorSpec::Sim, &[]);
    let run = run_trials(exec, &e, &Quiet, files, &fingerprint, |_| {}).expect("the fleet run");
    assert_eq!(run.rejected, 0, "the learner rejected payloads");
    assert_eq!(run.incomplete_trials, 0);
    assert!(run.result.refused_trials.is_empty(), "a lockstep trial was refused: {:?}", run.result.refused_trials);
    assert!(run.written.join("summary.json").is_file());
    robot.stop(&rt);
    run
}

/// E(k) of every case, as bits.
fn e_bits(result: &pliant_experiment::RunResult) -> Vec<(String, Vec<u64>)> {
    result.cases.iter().map(|c| (c.name.clone(), c.e.iter().map(|v| v.to_bits()).collect())).collect()
}

/// Runs `name` (shortened to `iterations` trials per case) in process and over a fleet in this
/// process; returns the in-process and the fleet's runs, and the fleet's files.
fn same_learning(
    dir: &Path,
    name: &str,
    iterations: usize,
) -> (pliant_experiment::RunResult, LearnerRun, LearnerFiles) {
    let e = short(dir, name, iterations);
    let alone = run(&e, &Quiet).expect("the in-process run");
    let files = LearnerFiles::beside(dir.join("out"));
    let fleet = fleet_run(&e, &format!("it-{}", name.trim_end_matches(".toml")), &files);
    assert_eq!(fleet.replayed, 0);
    assert_eq!(alone.cases.len(), fleet.result.cases.len());
    for c in &fleet.result.cases {
        assert_eq!(c.e.len(), iterations, "{}", c.name);
    }
    // Bit for bit: the same core code runs the same trials in the same order.
    assert_eq!(
        e_bits(&alone),
        e_bits(&fleet.result),
        "in process {:?}\nover the fleet {:?}",
        alone.cases,
        fleet.result.cases
    );
    (alone, fleet, files)
}

#[test]
fn a_lockstep_fleet_in_one_process_learns_experiment_1_bit_for_bit_and_resumes_from_its_state() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (alone, first, files) = same_learning(dir.path(), "exp1.toml", 3);
    // Restarted on its state folder, the learner replays every trial (identification included)
    // and runs none: the same results, bit for bit.
    let stored = |kind: &str| {
        std::fs::read_dir(&files.state)
            .expect("the state folder")
            .filter(|f| f.as_ref().is_ok_and(|f| f.file_name().to_string_lossy().contains(kind)))
            .count()
    };
    // Three cases: three identification trials and three learning trials each.
    assert_eq!((stored("-trial"), stored("-ident")), (9, 9));
    let e = load(&dir.path().join("exp1.toml")).expect("the config loads");
    let again = fleet_run(&e, "it-exp1-again", &files);
    assert_eq!(again.replayed, 18);
    assert_eq!(e_bits(&again.result), e_bits(&alone));
    assert_eq!(e_bits(&again.result), e_bits(&first.result));
}

#[test]
fn a_lockstep_fleet_in_one_process_learns_the_3_joint_chain_bit_for_bit() {
    let dir = tempfile::tempdir().expect("tempdir");
    same_learning(dir.path(), "exp2-3dof.toml", 3);
}
