//! Deployment across hosts: the learner, the plant and each agent in their own network namespace
//! (their own veth link and address) behind a fourth namespace:
//!
//! - as a zenoh router: nodes reach each other only through a `pliant router` process there;
//! - as an IP router, with the credentials of `pliant secure init`: the nodes link to each other
//!   directly over mutually authenticated TLS, each with its own certificate and the fleet's
//!   access control.
//!
//! Each runs Experiment 1 for a few trials and checks E(k) against the in-process run. Skips,
//! saying why, where namespaces cannot be created (no root / CAP_NET_ADMIN, no `ip`).

use super::support::{e_of, pliant, root, stderr, write};
use std::path::Path;
use std::process::{Command, Stdio};

fn ip(args: &[&str]) -> bool {
    Command::new("ip").args(args).stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success())
}

/// Namespaces and links made by the test; removed on drop, whatever happens.
struct Hosts {
    names: Vec<String>,
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for n in &self.names {
            ip(&["netns", "del", n]);
        }
    }
}

/// (role, namespace) of the learner, the plant and the agent.
type NodeHosts = [(&'static str, String); 3];

/// The three node namespaces (learner, plant, agent) behind a fourth (`router`): node `k` is
/// 10.213.<k+1>.2, its side of the router 10.213.<k+1>.1. `None` (having said why) where
/// namespaces cannot be made.
fn hosts(tag: u32) -> Option<(Hosts, String, NodeHosts)> {
    let probe = format!("plprobe{tag}");
    if !ip(&["netns", "add", &probe]) {
        eprintln!("SKIPPED: cannot create network namespaces here (needs root / CAP_NET_ADMIN and iproute2)");
        return None;
    }
    ip(&["netns", "del", &probe]);
    let router = format!("plr{tag}");
    let nodes = [("learner", format!("pll{tag}")), ("plant", format!("plp{tag}")), ("agent", format!("pla{tag}"))];
    let mut hosts = Hosts { names: vec![router.clone()] };
    assert!(ip(&["netns", "add", &router]));
    assert!(ip(&["-n", &router, "link", "set", "lo", "up"]));
    // One veth pair per node: router side 10.213.<k>.1/30, node side 10.213.<k>.2/30.
    for (k, (_, ns)) in nodes.iter().enumerate() {
        hosts.names.push(ns.clone());
        assert!(ip(&["netns", "add", ns]));
        let (a, b) = (format!("plv{tag}r{k}"), format!("plv{tag}n{k}"));
        assert!(ip(&["link", "add", &a, "netns", &router, "type", "veth", "peer", "name", &b, "netns", ns]));
        let net = k + 1;
        assert!(ip(&["-n", &router, "addr", "add", &format!("10.213.{net}.1/30"), "dev", &a]));
        assert!(ip(&["-n", ns, "addr", "add", &format!("10.213.{net}.2/30"), "dev", &b]));
        for (n, dev) in [(&router, &a), (ns, &b)] {
            assert!(ip(&["-n", n, "link", "set", dev, "up"]));
        }
        assert!(ip(&["-n", ns, "link", "set", "lo", "up"]));
    }
    Some((hosts, router, nodes))
}

/// Experiment 1 shortened to two trials, and its in-process run's output folder.
fn exp1_two_trials(dir: &Path) -> (String, std::path::PathBuf) {
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    let cfg = write(dir, "exp1.toml", &text.replacen("max_iterations = 100", "max_iterations = 2", 1));
    let inproc = dir.join("inproc");
    let o = pliant(&["run", &cfg, "--quiet", "--out", inproc.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    (cfg, inproc)
}

/// E(k) of every case of two output folders, equal.
fn same_e(a: &Path, b: &Path) {
    let read = |d: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap()
    };
    let (a, b) = (read(a), read(b));
    for (x, y) in a["cases"].as_array().unwrap().iter().zip(b["cases"].as_array().unwrap()) {
        assert_eq!(e_of(x), e_of(y), "{}", x["name"]);
    }
}

/// `pliant ARGS` inside namespace `ns`.
fn in_ns(ns: &str, args: &[String]) -> Command {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns, env!("CARGO_BIN_EXE_pliant")])
        .args(args)
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    c
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

#[test]
fn nodes_in_separate_namespaces_through_a_router_match_the_loopback_run() {
    let tag = std::process::id() % 10_000;
    let Some((hosts, router, nodes)) = hosts(tag) else { return };
    let dir = tempfile::tempdir().unwrap();
    let (cfg, inproc) = exp1_two_trials(dir.path());
    let fleet = dir.path().join("fleet");
    let s = strings;
    let mut router_proc = in_ns(&router, &s(&["router", "--listen", "tcp/0.0.0.0:7447"])).spawn().unwrap();
    // Start the nodes once the router listens (they would also wait for it: client mode retries).
    for _ in 0..100 {
        let out = Command::new("ip").args(["netns", "exec", &router, "ss", "-ltn"]).output();
        if out.is_ok_and(|o| String::from_utf8_lossy(&o.stdout).contains(":7447")) {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let place = ["--fleet", "netns", "--robot", "r0", "--mode", "client", "--insecure"];
    let connect = |k: usize| format!("tcp/10.213.{}.1:7447", k + 1);
    let mut plant =
        in_ns(&nodes[1].1, &[s(&["plant", &cfg]), s(&place), s(&["--connect", &connect(1)])].concat()).spawn().unwrap();
    let mut agent =
        in_ns(&nodes[2].1, &[s(&["agent", &cfg, "--joint", "0"]), s(&place), s(&["--connect", &connect(2)])].concat())
            .spawn()
            .unwrap();
    let learner = in_ns(
        &nodes[0].1,
        &[s(&["learner", &cfg]), s(&place), s(&["--connect", &connect(0), "--out", fleet.to_str().unwrap()])].concat(),
    )
    .output()
    .unwrap();
    for p in [&mut plant, &mut agent, &mut router_proc] {
        let _ = p.kill();
        let _ = p.wait();
    }
    assert!(learner.status.success(), "learner failed: {}", String::from_utf8_lossy(&learner.stderr));
    same_e(&inproc, &fleet);
    drop(hosts);
}

#[test]
fn authenticated_nodes_in_separate_namespaces_with_secure_init_match_the_loopback_run() {
    let tag = std::process::id() % 10_000 + 1;
    let Some((hosts, router, nodes)) = hosts(tag) else { return };
    // The fourth namespace forwards IP between the nodes' links.
    let o = Command::new("ip").args(["netns", "exec", &router, "sysctl", "-qw", "net.ipv4.ip_forward=1"]).status();
    assert!(o.is_ok_and(|s| s.success()), "enabling forwarding");
    for (k, (_, ns)) in nodes.iter().enumerate() {
        assert!(ip(&["-n", ns, "route", "add", "default", "via", &format!("10.213.{}.1", k + 1)]));
    }
    let dir = tempfile::tempdir().unwrap();
    let (cfg, inproc) = exp1_two_trials(dir.path());
    let keys = dir.path().join("keys");
    let at = |k: usize| format!("10.213.{}.2:7447", k + 1);
    let listen = format!("r0.learner={},r0.plant={},r0.agent0={}", at(0), at(1), at(2));
    let o = pliant(&[
        "secure",
        "init",
        "--fleet",
        "netsec",
        "--robot",
        "r0=1",
        "--nodes",
        &listen,
        "--out",
        keys.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let config = |user: &str| keys.join(user).join("zenoh.json5").display().to_string();
    let place = ["--fleet", "netsec", "--robot", "r0"];
    let s = strings;
    let fleet = dir.path().join("fleet");
    let mut plant =
        in_ns(&nodes[1].1, &[s(&["plant", &cfg, "--zenoh-config", &config("r0.plant")]), s(&place)].concat())
            .spawn()
            .unwrap();
    let mut agent = in_ns(
        &nodes[2].1,
        &[s(&["agent", &cfg, "--joint", "0", "--zenoh-config", &config("r0.agent0")]), s(&place)].concat(),
    )
    .spawn()
    .unwrap();
    let learner = in_ns(
        &nodes[0].1,
        &[s(&["learner", &cfg, "--zenoh-config", &config("r0.learner"), "--out", fleet.to_str().unwrap()]), s(&place)]
            .concat(),
    )
    .output()
    .unwrap();
    for p in [&mut plant, &mut agent] {
        let _ = p.kill();
        let _ = p.wait();
    }
    assert!(learner.status.success(), "learner failed: {}", String::from_utf8_lossy(&learner.stderr));
    same_e(&inproc, &fleet);
    drop(hosts);
}
