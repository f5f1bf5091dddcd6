//! Round trips between two processes over zenoh on loopback (peer to peer, TCP), measured in one
//! run: (1) a plain zenoh ping-pong of 64-byte payloads, built from the zenoh crate alone: the
//! floor for any per-tick exchange; (2) the agents' own path: the ping side publishes an encoded
//! `Sensor` with the project's publisher helpers and keys, the pong side decodes it, computes a
//! command and answers with an encoded `Motor`, which the ping side decodes (serialisation, keys,
//! executor). Prints p50 / p99 / max in µs and the ratios of (2) to (1).
//!
//! `cargo bench -p pliant-fleet --bench pingpong [-- --rounds N]`

use std::time::{Duration, Instant};
use zenoh::Wait;

const RAW_PING: &str = "bench/raw/ping";
const RAW_PONG: &str = "bench/raw/pong";

fn config(listen: Option<&str>, connect: Option<&str>) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").expect("mode");
    c.insert_json5("scouting/multicast/enabled", "false").expect("scouting");
    if let Some(l) = listen {
        c.insert_json5("listen/endpoints", &format!("[\"{l}\"]")).expect("listen");
    }
    if let Some(e) = connect {
        c.insert_json5("connect/endpoints", &format!("[\"{e}\"]")).expect("connect");
    }
    c
}

fn percentiles(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(0.99), v[v.len() - 1])
}

fn pong(endpoint: &str) {
    let keys = pliant_msgs::Keys::new("bench", "r").expect("keys");
    let session = zenoh::open(config(None, Some(endpoint))).wait().expect("open");
    // (1) raw: echo the bytes.
    let raw_pub = session.declare_publisher(RAW_PONG).express(true).wait().expect("pub");
    let _raw = session
        .declare_subscriber(RAW_PING)
        .callback(move |s| {
            raw_pub.put(s.payload().clone()).wait().ok();
        })
        .wait()
        .expect("sub");
    // (2) the agent's path: decode Sensor, command, encode Motor.
    let motor = session.declare_publisher(keys.motor(0)).express(true).wait().expect("pub");
    let _agent = session
        .declare_subscriber(keys.sensor(0))
        .callback(move |s| {
            if let Ok(m) = pliant_msgs::decode::<pliant_msgs::Sensor>(&s.payload().to_bytes()) {
                let r = pliant_control::law::online_command(0.1, 0.4, 0.1, 0.2, 0.0, m.q_rad, 0.0);
                let out = pliant_msgs::Motor { trial: m.trial, seq: m.seq, r_rad: r, d_rad: 0.0 };
                motor.put(pliant_msgs::encode(&out)).wait().ok();
            }
        })
        .wait()
        .expect("sub");
    std::thread::sleep(Duration::from_secs(3600));
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--pong") {
        pong(&args[i + 1]);
        return;
    }
    let rounds: usize =
        args.iter().position(|a| a == "--rounds").and_then(|i| args.get(i + 1)?.parse().ok()).unwrap_or(20_000);
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("port").port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let session = zenoh::open(config(Some(&endpoint), None)).wait().expect("open");
    let mut child = std::process::Command::new(std::env::current_exe().expect("exe"))
        .args(["--pong", &endpoint])
        .spawn()
        .expect("pong");
    let keys = pliant_msgs::Keys::new("bench", "r").expect("keys");

    // (1) raw
    let raw_pub = session.declare_publisher(RAW_PING).express(true).wait().expect("pub");
    let raw_sub = session.declare_subscriber(RAW_PONG).wait().expect("sub");
    let payload = vec![0u8; 64];
    let wait_ready = |f: &dyn Fn() -> bool| {
        let until = Instant::now() + Duration::from_secs(10);
        while Instant::now() < until {
            if f() {
                return;
            }
        }
        panic!("pong side did not answer");
    };
    wait_ready(&|| {
        raw_pub.put(payload.clone()).wait().ok();
        raw_sub.recv_timeout(Duration::from_millis(100)).ok().flatten().is_some()
    });
    while raw_sub.try_recv().ok().flatten().is_some() {}
    let mut raw = Vec::with_capacity(rounds);
    for _ in 0..rounds {
        let t = Instant::now();
        raw_pub.put(payload.clone()).wait().expect("put");
        raw_sub.recv().expect("pong");
        raw.push(t.elapsed().as_secs_f64() * 1e6);
    }

    // (2) the agent's path
    let sensor = session.declare_publisher(keys.sensor(0)).express(true).wait().expect("pub");
    let motors = session.declare_subscriber(keys.motor(0)).wait().expect("sub");
    let send = |seq: u64| {
        let s = pliant_msgs::Sensor { trial: 1, seq, t_s: seq as f64 * 1e-3, q_rad: 0.123 };
        sensor.put(pliant_msgs::encode(&s)).wait().expect("put");
    };
    wait_ready(&|| {
        send(0);
        motors.recv_timeout(Duration::from_millis(100)).ok().flatten().is_some()
    });
    while motors.try_recv().ok().flatten().is_some() {}
    let mut agent = Vec::with_capacity(rounds);
    for seq in 0..rounds as u64 {
        let t = Instant::now();
        send(seq);
        let m = motors.recv().expect("motor");
        let m: pliant_msgs::Motor = pliant_msgs::decode(&m.payload().to_bytes()).expect("decode");
        assert_eq!(m.seq, seq);
        agent.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let _ = child.kill();
    let _ = child.wait();
    let (r50, r99, rmax) = percentiles(raw);
    let (a50, a99, amax) = percentiles(agent);
    println!("zenoh round trips over loopback, {rounds} rounds each (µs)");
    println!("  raw zenoh ping-pong, 64 B      p50 {r50:8.1}  p99 {r99:8.1}  max {rmax:8.1}");
    println!("  agent path (Sensor -> Motor)   p50 {a50:8.1}  p99 {a99:8.1}  max {amax:8.1}");
    println!(
        "  ratio agent / raw              p50 {:8.3}  p99 {:8.3}   (targets: <= 1.10, <= 1.25)",
        a50 / r50,
        a99 / r99
    );
}
