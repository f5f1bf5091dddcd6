//! The agent against a hand-driven protocol peer (this test, with its own zenoh session): stale
//! and malformed tables, readings that overtake their announcement, resent readings and duplicate
//! commands. Real agent and plant processes, real zenoh on loopback.

use super::support::{root, write, zenoh_peer};
use pliant_msgs::{decode, encode, JointLog, Keys, Motor, Phase, PlantLog, Sensor, Table, TableAck, TrialStart};
use std::process::{Command, Stdio};
use std::time::Duration;
use zenoh::Wait;

/// This test's side of the protocol: its own zenoh session listening on a loopback port, Experiment
/// 1's config in a temporary folder, and real `pliant` nodes of robot `r0` connecting to it.
struct Peer {
    _dir: tempfile::TempDir,
    cfg: String,
    endpoint: String,
    session: zenoh::Session,
    keys: Keys,
    fleet: &'static str,
}

impl Peer {
    fn new(fleet: &'static str) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
        let cfg = write(dir.path(), "exp1.toml", &text);
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let session = zenoh_peer(&endpoint);
        Self { _dir: dir, cfg, endpoint, session, keys: Keys::new(fleet, "r0").unwrap(), fleet }
    }

    /// `pliant <node> CONFIG <extra> --fleet F --robot r0 --connect ENDPOINT`, stderr to `err`.
    fn spawn(&self, node: &str, extra: &[&str], err: Stdio) -> std::process::Child {
        Command::new(env!("CARGO_BIN_EXE_pliant"))
            .args([node, self.cfg.as_str()])
            .args(extra)
            .args(["--fleet", self.fleet, "--robot", "r0", "--connect", &self.endpoint, "--insecure"])
            .current_dir(root())
            .env("RUST_LOG", "warn")
            .stderr(err)
            .spawn()
            .unwrap()
    }
}

#[test]
fn agent_acks_valid_tables_rejects_malformed_ones_and_runs_a_trial_only_on_its_own_table() {
    let p = Peer::new("proto");
    let (s, keys) = (&p.session, &p.keys);
    // (The agent logs as JSON lines, checked at the end.)
    let mut agent = p.spawn("agent", &["--joint", "0", "--log-format", "json"], Stdio::piped());
    let mut plant = p.spawn("plant", &[], Stdio::piped());
    let acks = s.declare_subscriber(keys.ack(0)).wait().unwrap();
    let logs = s.declare_subscriber(keys.log(0)).wait().unwrap();

    let len = 200usize;
    let start = |trial: u64| TrialStart {
        trial,
        case: "R=1".into(),
        phase: Phase::Learning,
        len: len as u64,
        dt_s: 1e-3,
        q0_rad: vec![0.0],
        episode: trial,
        attempt: 0,
    };
    let table = |trial: u64, r: f64| {
        Table::new(
            &start(trial),
            vec![r; len],
            vec![0.3; len],
            vec![0.05; len],
            vec![0.0; len],
            vec![0.0; len],
            vec![0.0; len],
        )
    };
    // Malformed first: garbage, a table whose checksum does not match, one of another period: no
    // ack for any.
    let mut bad = table(1, 0.0);
    bad.checksum ^= 1;
    let mut other_period = table(1, 0.0);
    other_period.dt_s = 2e-3;
    // A valid table, pushed until acknowledged (the agent may still be connecting).
    let good = table(1, 0.0);
    let mut acked = None;
    for _ in 0..100 {
        s.put(keys.ff(0), b"{not json".to_vec()).wait().unwrap();
        s.put(keys.ff(0), encode(&bad)).wait().unwrap();
        s.put(keys.ff(0), encode(&other_period)).wait().unwrap();
        s.put(keys.ff(0), encode(&good)).wait().unwrap();
        if let Ok(Some(sample)) = acks.recv_timeout(Duration::from_millis(200)) {
            acked = Some(decode::<TableAck>(&sample.payload().to_bytes()).unwrap());
            break;
        }
    }
    let ack = acked.expect("no acknowledgement from the agent");
    assert_eq!((ack.trial, ack.checksum), (1, good.checksum));
    while let Ok(Some(sample)) = acks.try_recv() {
        // Every ack is for the valid table: malformed ones are never acknowledged.
        assert_eq!(decode::<TableAck>(&sample.payload().to_bytes()).unwrap().checksum, good.checksum);
    }
    let run = |trial: u64, wait: Duration| -> Option<JointLog> {
        s.put(keys.trial(), encode(&start(trial))).wait().unwrap();
        let sample = logs.recv_timeout(wait).unwrap()?;
        Some(decode::<JointLog>(&sample.payload().to_bytes()).unwrap())
    };
    let first = run(1, Duration::from_secs(20)).expect("no log");
    assert_eq!((first.trial, first.table_checksum, first.q_rad.len()), (1, good.checksum, len));
    assert_eq!((first.case.as_str(), first.phase), ("R=1", Phase::Learning));
    // Trial 2 is announced without a table for it: the agent sits it out (a table of another
    // trial is never run), so no log comes.
    assert!(run(2, Duration::from_secs(3)).is_none(), "trial 2 ran on trial 1's table");
    for p in [&mut agent, &mut plant] {
        let _ = p.kill();
    }
    let err = String::from_utf8_lossy(&agent.wait_with_output().unwrap().stderr).into_owned();
    assert!(err.contains("rejected a payload"), "{err}");
    assert!(err.contains("no table for trial 2 (the latest is for trial 1): sitting it out"), "{err}");
    for line in err.lines().filter(|l| !l.trim().is_empty()) {
        let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"));
        assert!(v["level"].is_string() && v["fields"].is_object(), "{line}");
    }
    assert!(err.contains("rejected a table") && err.contains("this node's period is 0.001"), "{err}");
}

/// The announcement comes from the learner and the first reading from the plant, on different
/// links: the reading can arrive first. The agent keeps it and answers once the trial starts;
/// the plant, missing a command, publishes the reading again. Both sides ignore duplicates.
#[test]
fn a_reading_that_overtakes_its_announcement_is_answered_and_missing_commands_are_asked_again() {
    let p = Peer::new("race");
    let (s, keys) = (&p.session, &p.keys);
    let len = 50usize;

    // Agent side: this test plays learner and plant.
    let mut agent = p.spawn("agent", &["--joint", "0"], Stdio::null());
    let acks = s.declare_subscriber(keys.ack(0)).wait().unwrap();
    let motors = s.declare_subscriber(keys.motor(0)).wait().unwrap();
    let start = TrialStart {
        trial: 1,
        case: "R=1".into(),
        phase: Phase::Learning,
        len: len as u64,
        dt_s: 1e-3,
        q0_rad: vec![0.0],
        episode: 1,
        attempt: 0,
    };
    let table = Table::new(
        &start,
        vec![0.1; len],
        vec![0.3; len],
        vec![0.05; len],
        vec![0.0; len],
        vec![0.0; len],
        vec![0.2; len],
    );
    let mut acked = false;
    for _ in 0..100 {
        s.put(keys.ff(0), encode(&table)).wait().unwrap();
        if let Ok(Some(_)) = acks.recv_timeout(Duration::from_millis(200)) {
            acked = true;
            break;
        }
    }
    assert!(acked, "no acknowledgement from the agent");
    let reading = |seq: u64| Sensor { trial: 1, seq, t_s: seq as f64 * 1e-3, q_rad: 0.01, stale: false };
    s.put(keys.sensor(0), encode(&reading(0))).wait().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    assert!(motors.try_recv().unwrap().is_none(), "the agent answered a reading before its trial started");
    s.put(keys.trial(), encode(&start)).wait().unwrap();
    let m = motors.recv_timeout(Duration::from_secs(5)).unwrap().expect("the kept reading was not answered");
    let m: Motor = decode(&m.payload().to_bytes()).unwrap();
    assert_eq!((m.trial, m.seq, m.d_rad), (1, 0, 0.2));
    // r = r_ff + kp (qhat - q) + kd (qhat_rate - qd) with qd = 0 at the first reading.
    assert!((m.r_rad - (0.1 + 0.3 * (0.0 - 0.01))).abs() < 1e-12, "{}", m.r_rad);
    // A duplicate of tick 0 is ignored; tick 1 is answered.
    s.put(keys.sensor(0), encode(&reading(0))).wait().unwrap();
    s.put(keys.sensor(0), encode(&reading(1))).wait().unwrap();
    let m: Motor = decode(&motors.recv_timeout(Duration::from_secs(5)).unwrap().unwrap().payload().to_bytes()).unwrap();
    assert_eq!(m.seq, 1);
    std::thread::sleep(Duration::from_millis(200));
    assert!(motors.try_recv().unwrap().is_none(), "a duplicate reading was answered");
    let _ = agent.kill();
    let _ = agent.wait();

    // Plant side: this test plays learner and agent.
    let mut plant = p.spawn("plant", &[], Stdio::null());
    let sensors = s.declare_subscriber(keys.sensor(0)).wait().unwrap();
    let plant_logs = s.declare_subscriber(keys.plant_log()).wait().unwrap();
    let mut alive = false;
    for _ in 0..100 {
        if s.liveliness().get(keys.plant_alive()).wait().unwrap().iter().any(|r| r.result().is_ok()) {
            alive = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(alive, "the plant did not come up");
    let start = TrialStart {
        trial: 7,
        case: "R=1".into(),
        phase: Phase::Learning,
        len: len as u64,
        dt_s: 1e-3,
        q0_rad: vec![0.3],
        episode: 7,
        attempt: 0,
    };
    s.put(keys.trial(), encode(&start)).wait().unwrap();
    let next = || -> Sensor {
        let sample = sensors.recv_timeout(Duration::from_secs(5)).unwrap().expect("no reading");
        decode(&sample.payload().to_bytes()).unwrap()
    };
    let first = next();
    assert_eq!((first.trial, first.seq), (7, 0));
    // No command: the same reading comes again (RESEND), unchanged.
    let again = next();
    assert_eq!(again, first);
    for seq in 0..len as u64 {
        let cmd = Motor { trial: 7, seq, r_rad: 0.3, d_rad: 0.0 };
        s.put(keys.motor(0), encode(&cmd)).wait().unwrap();
        // A duplicate command is ignored, not taken for the next tick.
        s.put(keys.motor(0), encode(&cmd)).wait().unwrap();
        if seq + 1 < len as u64 {
            let mut r = next();
            while r.seq == seq {
                r = next();
            }
            assert_eq!(r.seq, seq + 1);
        }
    }
    let log = plant_logs.recv_timeout(Duration::from_secs(10)).unwrap().expect("no plant log");
    let log: PlantLog = decode(&log.payload().to_bytes()).unwrap();
    assert_eq!((log.trial, log.q_true_rad[0].len(), log.late_commands), (7, len, 0));
    assert!(log.tick_period_us[0] > 0.0 && log.tick_period_us[2] >= log.tick_period_us[1]);
    // Announcements that would size an allocation or a loop from a lie: rejected and counted, the
    // plant unharmed (a len of 10^12 used to abort it).
    for bad in [
        TrialStart { trial: 8, len: 1_000_000_000_000, ..start.clone() },
        TrialStart { trial: 8, len: 0, ..start.clone() },
        TrialStart { trial: 8, dt_s: -1.0, ..start.clone() },
        TrialStart { trial: 8, dt_s: 1e300, ..start.clone() },
        TrialStart { trial: 8, q0_rad: vec![f64::NAN], ..start.clone() },
        TrialStart { trial: 8, q0_rad: vec![0.0, 0.0], ..start.clone() },
    ] {
        s.put(keys.trial(), encode(&bad)).wait().unwrap();
    }
    std::thread::sleep(Duration::from_millis(300));
    assert!(plant.try_wait().unwrap().is_none(), "the plant stopped");
    let good = TrialStart { trial: 9, ..start };
    s.put(keys.trial(), encode(&good)).wait().unwrap();
    let mut first = next();
    while first.trial != 9 {
        first = next();
    }
    assert_eq!(first.seq, 0);
    let _ = plant.kill();
    let _ = plant.wait();
}

/// A version 1 sender (a learner and plant from before payload v2) still drives a v2 agent: its
/// table, trial and readings are upgraded on receipt (no case, phase "learning", a numeric
/// checksum), the agent runs the trial and says the sender is older.
#[test]
fn a_version_1_sender_still_drives_the_agent_and_is_told_it_is_older() {
    let p = Peer::new("v1");
    let (s, keys) = (&p.session, &p.keys);
    let len = 5usize;
    let mut agent = p.spawn("agent", &["--joint", "0"], Stdio::piped());
    let acks = s.declare_subscriber(keys.ack(0)).wait().unwrap();
    let motors = s.declare_subscriber(keys.motor(0)).wait().unwrap();
    let logs = s.declare_subscriber(keys.log(0)).wait().unwrap();
    // A v2 payload made v1: no case or phase, 64-bit values as numbers, "v": 1.
    let as_v1 = |bytes: Vec<u8>| -> Vec<u8> {
        let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        let o = v.as_object_mut().unwrap();
        o.remove("case");
        o.remove("phase");
        for key in ["checksum", "episode"] {
            if let Some(text) = o.get(key).and_then(|t| t.as_str()).map(String::from) {
                o.insert(key.into(), text.parse::<u64>().unwrap().into());
            }
        }
        o.insert("v".into(), 1.into());
        serde_json::to_vec(&v).unwrap()
    };
    let start = TrialStart {
        trial: 1,
        case: String::new(),
        phase: Phase::Learning,
        len: len as u64,
        dt_s: 1e-3,
        q0_rad: vec![0.0],
        episode: 1,
        attempt: 0,
    };
    let table = Table::new(
        &start,
        vec![0.1; len],
        vec![0.3; len],
        vec![0.0; len],
        vec![0.0; len],
        vec![0.0; len],
        vec![0.2; len],
    );
    let v1_table = as_v1(encode(&table));
    assert!(String::from_utf8_lossy(&v1_table).contains(&format!("\"checksum\":{}", table.checksum)));
    let mut ack = None;
    for _ in 0..100 {
        s.put(keys.ff(0), v1_table.clone()).wait().unwrap();
        if let Ok(Some(sample)) = acks.recv_timeout(Duration::from_millis(200)) {
            ack = Some(decode::<TableAck>(&sample.payload().to_bytes()).unwrap());
            break;
        }
    }
    let ack = ack.expect("no acknowledgement of the v1 table");
    assert_eq!((ack.trial, ack.checksum), (1, table.checksum));
    s.put(keys.trial(), as_v1(encode(&start))).wait().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    for seq in 0..len as u64 {
        let reading = Sensor { trial: 1, seq, t_s: seq as f64 * 1e-3, q_rad: 0.0, stale: false };
        s.put(keys.sensor(0), as_v1(encode(&reading))).wait().unwrap();
        let m = motors.recv_timeout(Duration::from_secs(5)).unwrap().expect("no command for a v1 reading");
        assert_eq!(decode::<Motor>(&m.payload().to_bytes()).unwrap().seq, seq);
    }
    let log = logs.recv_timeout(Duration::from_secs(5)).unwrap().expect("no log");
    let log = decode::<JointLog>(&log.payload().to_bytes()).unwrap();
    assert_eq!((log.trial, log.len, log.case.as_str(), log.phase), (1, len as u64, "", Phase::Learning));
    assert_eq!(log.table_checksum, table.checksum);
    let _ = agent.kill();
    let err = String::from_utf8_lossy(&agent.wait_with_output().unwrap().stderr).into_owned();
    assert!(err.contains("decoded a payload from an older sender; upgrade it"), "{err}");
}
