//! What the tests share: the repository's root, zenoh peers on loopback, and a robot's nodes
//! started in this process.

use std::path::{Path, PathBuf};
use zenoh::Wait;

/// The repository root (configs live in `configs/`).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("repo root")
}

/// A zenoh peer listening on an ephemeral loopback port and linked to `connect`; returns the
/// session and the locator it listens on.
pub fn peer(connect: &[String]) -> (zenoh::Session, String) {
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

/// A robot's nodes in this process: the plant node and one agent per joint, each a task on its
/// own peer session (every peer linked to every earlier one), and a client peer linked to all.
pub struct InProcessRobot {
    /// The client's session (a learner's, a recorder's).
    pub client: zenoh::Session,
    stop: tokio::sync::watch::Sender<bool>,
    nodes: Vec<tokio::task::JoinHandle<pliant_fleet::error::Result<()>>>,
    sessions: Vec<zenoh::Session>,
}

impl InProcessRobot {
    /// Starts the nodes of `e` on `rt` (the caller has entered it) with `clock` and `free`.
    pub fn start(
        rt: &tokio::runtime::Runtime,
        e: &std::sync::Arc<pliant_experiment::Experiment>,
        keys: &pliant_msgs::Keys,
        clock: pliant_fleet::actuators::Clock,
        free: Option<pliant_fleet::plant::FreeRun>,
    ) -> Self {
        let (stop, shutdown) = tokio::sync::watch::channel(false);
        let (plant_session, plant_at) = peer(&[]);
        let mut linked = vec![plant_at];
        let mut sessions = vec![plant_session.clone()];
        let mut nodes = Vec::new();
        {
            let (e, keys, shutdown) = (e.clone(), keys.clone(), shutdown.clone());
            nodes.push(rt.spawn(async move {
                let sim = pliant_fleet::actuators::ActuatorSpec::Sim;
                pliant_fleet::plant::run(plant_session, &e, keys, clock, free, &sim, shutdown).await
            }));
        }
        for joint in 0..e.dof() {
            let (session, at) = peer(&linked);
            linked.push(at);
            sessions.push(session.clone());
            let (e, keys, shutdown) = (e.clone(), keys.clone(), shutdown.clone());
            nodes.push(rt.spawn(async move { pliant_fleet::agent::run(session, &e, keys, joint, shutdown).await }));
        }
        let (client, _) = peer(&linked);
        sessions.push(client.clone());
        Self { client, stop, nodes, sessions }
    }

    /// Stops the nodes (each must end without an error) and closes every session.
    pub fn stop(self, rt: &tokio::runtime::Runtime) {
        self.stop.send(true).expect("the nodes listen for the stop");
        for node in self.nodes {
            rt.block_on(node).expect("a node panicked").expect("a node failed");
        }
        for s in self.sessions {
            rt.block_on(async { s.close().await }).expect("closing a session");
        }
    }
}
