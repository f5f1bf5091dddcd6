//! Round trips between two processes over zenoh on loopback (peer to peer, TCP):
//!
//! 1. a plain zenoh ping-pong of 64-byte payloads, built from the zenoh crate alone: the floor for
//!    any per-tick exchange between processes;
//! 2. the agents' own path: the ping side plays the plant (it pushes a table, announces a trial,
//!    then publishes an encoded [`Sensor`] per tick and waits for the [`Motor`] reply), the pong
//!    side runs the real joint agent ([`crate::agent::run`]): keys, decoding, the law, encoding,
//!    the state publication and the agent's executor are all in the path.
//!
//! The pong side is a separate process ([`pong`]); [`ping`] measures from this one.
//!
//! [`AuthenticatedBench`] makes the same exchange run as in an authenticated fleet: TLS with one
//! certificate per side and the fleet's access control on both (the ping side holds two sessions,
//! the plant's and the learner's, as their rights differ).

use crate::bus::{control_publisher, put, Rejects};
use crate::error::{FleetError, Result};
use pliant_experiment::Experiment;
use pliant_msgs::{decode, encode, Keys, Motor, Sensor, Table, TrialStart};
use std::time::{Duration, Instant};
use zenoh::Wait;

const RAW_PING: &str = "bench/raw/ping";
const RAW_PONG: &str = "bench/raw/pong";
const RAW_KEYS: &str = "bench/raw/*";
const FLEET: &str = "bench";
const ROBOT: &str = "pingpong";
/// How long the pong process has to answer its first payloads.
const READY: Duration = Duration::from_secs(20);
/// How long the agent has to answer a reading.
const AGENT_ANSWER: Duration = Duration::from_secs(5);
const PUBLISHING_RAW_PING: &str = "publishing on bench/raw/ping";
const RECEIVING_RAW_PONG: &str = "receiving on bench/raw/pong";

/// p50, p99 and max of round trips, µs.
#[derive(Debug, Clone, Copy)]
pub struct RoundTrips {
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl RoundTrips {
    fn of(v: Vec<f64>) -> Self {
        let [p50_us, p99_us, max_us] = pliant_node::plant::percentiles(v);
        Self { p50_us, p99_us, max_us }
    }
}

/// A peer on loopback with multicast scouting off.
pub fn config(listen: Option<&str>, connect: Option<&str>) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).map_err(FleetError::zenoh(format!("zenoh config {k}")));
    set("mode", "\"peer\"".into())?;
    set("scouting/multicast/enabled", "false".into())?;
    set("listen/endpoints", format!("[\"{}\"]", listen.unwrap_or("tcp/127.0.0.1:0")))?;
    if let Some(e) = connect {
        set("connect/endpoints", format!("[\"{e}\"]"))?;
    }
    Ok(c)
}

/// The pong process: echoes raw payloads, and runs joint 0's agent of `e`; never returns.
/// `zenoh_config`: the session's config file (an authenticated bench's agent), else a plain peer.
pub fn pong(endpoint: &str, e: &Experiment, zenoh_config: Option<&std::path::Path>) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(FleetError::io("starting the async runtime"))?;
    runtime.block_on(async {
        let config = match zenoh_config {
            None => config(None, Some(endpoint))?,
            Some(path) => {
                let mut c = zenoh::Config::from_file(path)
                    .map_err(FleetError::zenoh(format!("reading the zenoh config {}", path.display())))?;
                c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]"))
                    .map_err(FleetError::zenoh("zenoh config connect/endpoints"))?;
                c
            }
        };
        let session = zenoh::open(config).await.map_err(FleetError::zenoh("opening the zenoh session"))?;
        let raw_pub = session
            .declare_publisher(RAW_PONG)
            .express(true)
            .await
            .map_err(FleetError::zenoh(format!("declaring a publisher on {RAW_PONG}")))?;
        let _raw = session
            .declare_subscriber(RAW_PING)
            .callback(move |s| {
                raw_pub.put(s.payload().clone()).wait().ok();
            })
            .await
            .map_err(FleetError::zenoh(format!("subscribing to {RAW_PING}")))?;
        let (_never, shutdown) = tokio::sync::watch::channel(false);
        crate::agent::run(session, e, Keys::new(FLEET, ROBOT)?, 0, shutdown).await
    })
}

/// Measures `rounds` raw and `rounds` agent round trips against a [`pong`] process connected to
/// `session` (which plays the plant); `learner` pushes the table and announces the trial (the
/// same session as `session` outside an authenticated bench). Returns (raw, agent).
pub fn ping(session: &zenoh::Session, learner: &zenoh::Session, rounds: usize) -> Result<(RoundTrips, RoundTrips)> {
    let until_ready = |what: &str, f: &mut dyn FnMut() -> Result<bool>| -> Result<()> {
        let until = Instant::now() + READY;
        while Instant::now() < until {
            if f()? {
                return Ok(());
            }
        }
        Err(FleetError::Timeout { what: format!("the pong process did not answer ({what})"), after: READY })
    };
    // (1) raw
    let raw_pub = session
        .declare_publisher(RAW_PING)
        .express(true)
        .wait()
        .map_err(FleetError::zenoh(format!("declaring a publisher on {RAW_PING}")))?;
    let raw_sub =
        session.declare_subscriber(RAW_PONG).wait().map_err(FleetError::zenoh(format!("subscribing to {RAW_PONG}")))?;
    let payload = vec![0u8; 64];
    until_ready("raw", &mut || {
        raw_pub.put(payload.clone()).wait().map_err(FleetError::zenoh(PUBLISHING_RAW_PING))?;
        Ok(raw_sub.recv_timeout(Duration::from_millis(100)).ok().flatten().is_some())
    })?;
    std::thread::sleep(Duration::from_millis(200));
    while raw_sub.try_recv().ok().flatten().is_some() {}
    let mut raw = Vec::with_capacity(rounds);
    for _ in 0..rounds {
        let t = Instant::now();
        raw_pub.put(payload.clone()).wait().map_err(FleetError::zenoh(PUBLISHING_RAW_PING))?;
        raw_sub.recv().map_err(FleetError::zenoh(RECEIVING_RAW_PONG))?;
        raw.push(t.elapsed().as_secs_f64() * 1e6);
    }

    // (2) the agent's path: a table and a trial of `rounds` ticks, then one reading per tick.
    let keys = Keys::new(FLEET, ROBOT)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(FleetError::io("starting the async runtime"))?;
    let sensor = runtime.block_on(control_publisher(session, keys.sensor(0)))?;
    let motors = session
        .declare_subscriber(keys.motor(0))
        .wait()
        .map_err(FleetError::zenoh(format!("subscribing to {}", keys.motor(0))))?;
    let acks = learner
        .declare_subscriber(keys.ack(0))
        .wait()
        .map_err(FleetError::zenoh(format!("subscribing to {}", keys.ack(0))))?;
    let zeros = vec![0.0; rounds];
    let start = TrialStart {
        trial: 1,
        case: "bench".into(),
        phase: pliant_msgs::Phase::Learning,
        len: rounds as u64,
        dt_s: 1e-3,
        q0_rad: vec![0.0],
        episode: 1,
        attempt: 0,
    };
    let table =
        Table::new(&start, zeros.clone(), vec![0.4; rounds], vec![0.01; rounds], zeros.clone(), zeros.clone(), zeros);
    let mut round = pliant_node::TrialRound::new(start.clone(), vec![table]);
    runtime.block_on(crate::learner::deliver_tables(learner, &keys, &acks, &mut round, &Rejects::default()))?;
    runtime.block_on(put(learner, &keys.trial(), &start))?;
    std::thread::sleep(Duration::from_millis(200));
    let mut agent = Vec::with_capacity(rounds);
    for seq in 0..rounds as u64 {
        let reading =
            Sensor { trial: 1, seq, t_s: seq as f64 * 1e-3, q_rad: 1e-3 * (seq as f64 * 1e-2).sin(), stale: false };
        let t = Instant::now();
        sensor
            .put(encode(&reading))
            .wait()
            .map_err(|source| FleetError::Zenoh { what: format!("publishing on {}", sensor.key_expr()), source })?;
        let m = motors
            .recv_timeout(AGENT_ANSWER)
            .map_err(|source| FleetError::Zenoh { what: format!("receiving on {}", motors.key_expr()), source })?
            .ok_or_else(|| FleetError::Timeout { what: "the agent did not answer".into(), after: AGENT_ANSWER })?;
        let m: Motor = decode(&m.payload().to_bytes())
            .map_err(|source| FleetError::Decode { what: "the agent's command".into(), source })?;
        agent.push(t.elapsed().as_secs_f64() * 1e6);
        if m.seq != seq {
            return Err(FleetError::Invalid {
                what: "the agent".into(),
                why: format!("answered tick {} to tick {seq}", m.seq),
            });
        }
    }
    Ok((RoundTrips::of(raw), RoundTrips::of(agent)))
}

/// The credentials and configs of an authenticated ping-pong: users `pingpong.plant` and
/// `pingpong.learner` (the ping side) and `pingpong.agent0` (the pong side), each a TLS peer with
/// its own certificate listening on loopback; the fleet's access control, plus a rule that lets
/// every user put and receive the raw ping-pong's keys (so the raw figure crosses the same checks).
#[derive(Debug)]
pub struct AuthenticatedBench {
    pub files: crate::secure::RunFiles,
}

impl AuthenticatedBench {
    /// Writes the files into `dir`; with `access_control` false, the same TLS links without it.
    pub fn write(dir: &std::path::Path, access_control: bool) -> Result<Self> {
        use crate::secure::{FleetCredentials, Pki, RobotNodes, RunFiles, LOOPBACK_HOSTS};
        let creds =
            FleetCredentials::generate(FLEET, &[RobotNodes { name: ROBOT.into(), joints: 1, planner: false }], false)?;
        let pki = Pki::generate(&creds, 1, |_| LOOPBACK_HOSTS.map(String::from).to_vec())?;
        let listen = |_: &crate::secure::User| vec![crate::supervisor::SECURE_LOOPBACK_ANY_PORT.to_string()];
        let files = RunFiles::write(dir, &creds, &pki, listen, &[])?;
        for u in &creds.users {
            let path = files.client(&u.user);
            let text = std::fs::read_to_string(&path)
                .map_err(|source| FleetError::Io { what: format!("reading {}", path.display()), source })?;
            let mut v: serde_json::Value = serde_json::from_str(&text)
                .map_err(|source| FleetError::Json { what: format!("reading {}", path.display()), source })?;
            let acl = &mut v["access_control"];
            if access_control {
                let raw = serde_json::json!({ "id": "raw-pingpong", "permission": "allow",
                    "flows": ["ingress", "egress"], "messages": ["put", "declare_subscriber"], "key_exprs": [RAW_KEYS] });
                if let Some(rules) = acl["rules"].as_array_mut() {
                    rules.push(raw);
                }
                if let Some(policies) = acl["policies"].as_array_mut() {
                    for p in policies {
                        if let Some(r) = p["rules"].as_array_mut() {
                            r.push("raw-pingpong".into());
                        }
                    }
                }
            } else {
                *acl = serde_json::json!({ "enabled": false });
            }
            crate::secure::write_private(&path, &v.to_string())?;
        }
        Ok(Self { files })
    }

    /// The config of the ping side's `node` (`plant` or `learner`) or the pong side's (`agent0`).
    pub fn config(&self, node: &str) -> Result<zenoh::Config> {
        let path = self.files.client(&crate::secure::user_name(ROBOT, node));
        zenoh::Config::from_file(&path).map_err(FleetError::zenoh(format!("reading {}", path.display())))
    }

    /// The pong side's config file.
    pub fn pong_config(&self) -> std::path::PathBuf {
        self.files.client(&crate::secure::user_name(ROBOT, "agent0"))
    }
}
