//! A lockstep fleet in one process learns exactly what the in-process runner learns.

use pliant_experiment::{load, run, run_with, Experiment, Quiet};
use pliant_fleet::learner::{FleetExecutor, PlantLogs};
use pliant_fleet::plant::{ActuatorSpec, Clock};
use pliant_msgs::Keys;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use zenoh::Wait;

/// The repository root (configs live in `configs/`).
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("repo root")
}

/// `configs/<name>` with `iterations` learning trials per case, written into `dir`, and loaded.
fn short(dir: &Path, name: &str, iterations: usize) -> Experiment {
    let text = std::fs::read_to_string(root().join("configs").join(name)).expect("config");
    assert!(text.contains("max_iterations = 100"), "{name}");
    let path = dir.join(name);
    std::fs::write(&path, text.replacen("max_iterations = 100", &format!("max_iterations = {iterations}"), 1))
        .expect("write config");
    load(&path).expect("the config loads")
}

/// A zenoh peer listening on an ephemeral loopback port and linked to `connect`; returns the
/// session and the locator it listens on.
fn peer(connect: &[String]) -> (zenoh::Session, String) {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").expect("mode");
    c.insert_json5("scouting/multicast/enabled", "false").expect("scouting");
    c.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]").expect("listen");
    let connect: Vec<String> = connect.iter().map(|l| format!("\"{l}\"")).collect();
    c.insert_json5("connect/endpoints", &format!("[{}]", connect.join(","))).expect("connect");
    let session = zenoh::open(c).wait().expect("a zenoh session");
    let locator = session.info().locators().wait().first().expect("a locator").to_string();
    (session, locator)
}

/// Runs `e` over a lockstep fleet of one plant node and one agent per joint, in this process.
fn fleet_run(e: &Experiment, fleet: &str) -> pliant_experiment::RunResult {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let keys = Keys::new(fleet, "robot0").expect("keys");
    let e = Arc::new(e.clone());
    let (stop, shutdown) = tokio::sync::watch::channel(false);
    let _guard = rt.enter();
    let (plant_session, plant_at) = peer(&[]);
    let mut linked = vec![plant_at];
    let mut nodes = Vec::new();
    let mut sessions = vec![plant_session.clone()];
    {
        let (e, keys, shutdown) = (e.clone(), keys.clone(), shutdown.clone());
        nodes.push(rt.spawn(async move {
            pliant_fleet::plant::run(plant_session, &e, keys, Clock::Lockstep, None, &ActuatorSpec::Sim, shutdown).await
        }));
    }
    for joint in 0..e.dof() {
        let (session, at) = peer(&linked);
        linked.push(at);
        sessions.push(session.clone());
        let (e, keys, shutdown) = (e.clone(), keys.clone(), shutdown.clone());
        nodes.push(rt.spawn(async move { pliant_fleet::agent::run(session, &e, keys, joint, shutdown).await }));
    }
    let (learner, _) = peer(&linked);
    sessions.push(learner.clone());
    let mut exec = rt
        .block_on(FleetExecutor::new(rt.handle().clone(), learner, keys, e.dof(), PlantLogs::PlantNode))
        .expect("the learner's executor")
        .with_admission(e.admission);
    let result = run_with(&e, &Quiet, &mut exec).expect("the fleet run");
    assert_eq!(exec.rejected(), 0, "the learner rejected payloads");
    assert!(exec.refused.is_empty(), "a lockstep trial was refused: {:?}", exec.refused);
    stop.send(true).expect("the nodes listen for the stop");
    for node in nodes {
        rt.block_on(node).expect("a node panicked").expect("a node failed");
    }
    for s in sessions {
        rt.block_on(async { s.close().await }).expect("closing a session");
    }
    result
}

fn same_learning(name: &str, iterations: usize) {
    let dir = tempfile::tempdir().expect("tempdir");
    let e = short(dir.path(), name, iterations);
    let alone = run(&e, &Quiet).expect("the in-process run");
    let fleet = fleet_run(&e, &format!("it-{}", name.trim_end_matches(".toml").replace('/', "-")));
    assert_eq!(alone.cases.len(), fleet.cases.len());
    for (a, b) in alone.cases.iter().zip(&fleet.cases) {
        assert_eq!(a.name, b.name);
        assert_eq!(a.e.len(), iterations, "{}", a.name);
        // Bit for bit: the same core code runs the same trials in the same order.
        let (ea, eb): (Vec<u64>, Vec<u64>) =
            (a.e.iter().map(|v| v.to_bits()).collect(), b.e.iter().map(|v| v.to_bits()).collect());
        assert_eq!(ea, eb, "{}: E(k) in process {:?}, over the fleet {:?}", a.name, a.e, b.e);
    }
}

#[test]
fn a_lockstep_fleet_in_one_process_learns_experiment_1_bit_for_bit() {
    same_learning("exp1.toml", 3);
}

#[test]
fn a_lockstep_fleet_in_one_process_learns_the_3_joint_chain_bit_for_bit() {
    same_learning("exp2-3dof.toml", 3);
}
