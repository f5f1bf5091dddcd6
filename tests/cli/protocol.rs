//! The agent against a hand-driven protocol peer (this test, with its own zenoh session): stale
//! and malformed tables. Real agent and plant processes, real zenoh on loopback.

use super::support::{root, write};
use pliant_msgs::{decode, encode, JointLog, Keys, Table, TableAck, TrialStart};
use std::process::{Command, Stdio};
use std::time::Duration;
use zenoh::Wait;

fn session(listen: &str) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("listen/endpoints", &format!("[\"{listen}\"]")).unwrap();
    zenoh::open(c).wait().unwrap()
}

#[test]
fn agent_acks_valid_tables_rejects_malformed_ones_and_runs_a_stale_trial_on_its_last_valid_table() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    let cfg = write(dir.path(), "exp1.toml", &text);
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let s = session(&endpoint);
    let keys = Keys::new("proto", "r0").unwrap();
    let exe = env!("CARGO_BIN_EXE_pliant");
    let spawn = |args: &[&str]| {
        Command::new(exe).args(args).current_dir(root()).env("RUST_LOG", "warn").stderr(Stdio::piped()).spawn().unwrap()
    };
    let base = ["--fleet", "proto", "--robot", "r0", "--connect", &endpoint];
    let mut agent = spawn(&[&["agent", &cfg, "--joint", "0"][..], &base[..]].concat());
    let mut plant = spawn(&[&["plant", &cfg][..], &base[..]].concat());
    let acks = s.declare_subscriber(keys.ack(0)).wait().unwrap();
    let logs = s.declare_subscriber(keys.log(0)).wait().unwrap();

    let len = 200usize;
    let table = |trial: u64, r: f64| {
        Table::new(
            trial,
            1e-3,
            vec![r; len],
            vec![0.3; len],
            vec![0.05; len],
            vec![0.0; len],
            vec![0.0; len],
            vec![0.0; len],
        )
    };
    // Malformed first: garbage, then a table whose checksum does not match: no ack for either.
    let mut bad = table(1, 0.0);
    bad.checksum ^= 1;
    // A valid table, pushed until acknowledged (the agent may still be connecting).
    let good = table(1, 0.0);
    let mut acked = None;
    for _ in 0..100 {
        s.put(keys.ff(0), b"{not json".to_vec()).wait().unwrap();
        s.put(keys.ff(0), encode(&bad)).wait().unwrap();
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
    let run = |trial: u64| -> JointLog {
        let start = TrialStart { trial, len: len as u64, dt_s: 1e-3, q0_rad: vec![0.0], episode: trial };
        s.put(keys.trial(), encode(&start)).wait().unwrap();
        let sample = logs.recv_timeout(Duration::from_secs(20)).unwrap().expect("no log");
        decode::<JointLog>(&sample.payload().to_bytes()).unwrap()
    };
    let first = run(1);
    assert_eq!((first.trial, first.table_checksum, first.q_rad.len()), (1, good.checksum, len));
    // Trial 2 is announced without a table for it: the agent runs on its last valid table and
    // says so through the checksum in its log.
    let second = run(2);
    assert_eq!((second.trial, second.table_checksum), (2, good.checksum));
    for p in [&mut agent, &mut plant] {
        let _ = p.kill();
    }
    let err = String::from_utf8_lossy(&agent.wait_with_output().unwrap().stderr).into_owned();
    assert!(err.contains("rejected a payload"), "{err}");
    assert!(err.contains("running on the last valid one"), "{err}");
}
