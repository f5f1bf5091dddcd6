//! A deployment secured through zenoh config files (the way docs/PROTOCOL.md describes): a
//! `pliant router` listening only on QUIC (TLS 1.3; not zenoh's `tls/` link, unsound under
//! concurrent reads and writes, eclipse-zenoh/zenoh#2557) with user/password authentication, and
//! the learner, plant and agent as clients presenting the CA and their credentials. Experiment 1
//! runs for two trials and matches the in-process run; a client with a wrong password, or one
//! that does not trust the CA, does not get in. Certificates are made by `openssl` (installed by
//! `.ci/run` where missing).

use super::support::{e_of, pliant, root, stderr, write};
use std::path::Path;
use std::process::{Command, Stdio};

fn openssl(dir: &Path, args: &[&str]) {
    let o = Command::new("openssl").args(args).current_dir(dir).output().expect("openssl not found");
    assert!(o.status.success(), "openssl {args:?}: {}", String::from_utf8_lossy(&o.stderr));
}

/// A CA, and a server certificate for 127.0.0.1 signed by it.
fn certificates(dir: &Path) {
    openssl(
        dir,
        &[
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "ca.key",
            "-out",
            "ca.pem",
            "-days",
            "2",
            "-subj",
            "/CN=pliant test CA",
        ],
    );
    openssl(
        dir,
        &[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-keyout",
            "server.key",
            "-out",
            "server.csr",
            "-subj",
            "/CN=127.0.0.1",
        ],
    );
    std::fs::write(dir.join("san.ext"), "subjectAltName=IP:127.0.0.1\nbasicConstraints=CA:FALSE\n").unwrap();
    openssl(
        dir,
        &[
            "x509",
            "-req",
            "-in",
            "server.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            "server.pem",
            "-days",
            "2",
            "-extfile",
            "san.ext",
        ],
    );
}

fn client_config(dir: &Path, name: &str, endpoint: &str, user: &str, password: &str) -> String {
    let ca = dir.join("ca.pem");
    write(
        dir,
        name,
        &format!(
            r#"{{
  mode: "client",
  connect: {{ endpoints: ["{endpoint}"], timeout_ms: 5000, exit_on_failure: true }},
  scouting: {{ multicast: {{ enabled: false }} }},
  transport: {{
    link: {{ tls: {{ root_ca_certificate: "{}" }} }},
    auth: {{ usrpwd: {{ user: "{user}", password: "{password}" }} }},
  }},
}}"#,
            ca.display()
        ),
    )
}

#[test]
fn tls_and_user_password_through_config_files() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    certificates(d);
    std::fs::write(d.join("credentials.txt"), "learner:l-secret\nplant:p-secret\nagent:a-secret\n").unwrap();
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("quic/127.0.0.1:{port}");
    let router_cfg = write(
        d,
        "router.json5",
        &format!(
            r#"{{
  mode: "router",
  listen: {{ endpoints: ["{endpoint}"] }},
  scouting: {{ multicast: {{ enabled: false }} }},
  transport: {{
    link: {{ tls: {{ listen_private_key: "{}", listen_certificate: "{}" }} }},
    auth: {{ usrpwd: {{ user: "router", password: "r-secret", dictionary_file: "{}" }} }},
  }},
}}"#,
            d.join("server.key").display(),
            d.join("server.pem").display(),
            d.join("credentials.txt").display()
        ),
    );
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    let cfg = write(d, "exp1.toml", &text.replacen("max_iterations = 100", "max_iterations = 2", 1));
    let (inproc, fleet) = (d.join("inproc"), d.join("fleet"));
    let o = pliant(&["run", &cfg, "--quiet", "--out", inproc.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));

    let exe = env!("CARGO_BIN_EXE_pliant");
    let node = |args: &[&str]| {
        let mut c = Command::new(exe);
        c.args(args).current_dir(root()).stdout(Stdio::null()).stderr(Stdio::piped());
        c
    };
    let mut router = node(&["router", "--zenoh-config", &router_cfg]).spawn().unwrap();
    let place = ["--fleet", "secure", "--robot", "r0"];
    let conf = |who: &str, pw: &str| client_config(d, &format!("{who}.json5"), &endpoint, who, pw);
    let (plant_cfg, agent_cfg, learner_cfg) =
        (conf("plant", "p-secret"), conf("agent", "a-secret"), conf("learner", "l-secret"));
    let mut plant = node(&[&["plant", &cfg, "--zenoh-config", &plant_cfg][..], &place[..]].concat()).spawn().unwrap();
    let mut agent = node(&[&["agent", &cfg, "--joint", "0", "--zenoh-config", &agent_cfg][..], &place[..]].concat())
        .spawn()
        .unwrap();
    let learner = node(
        &[&["learner", &cfg, "--zenoh-config", &learner_cfg, "--out", fleet.to_str().unwrap()][..], &place[..]]
            .concat(),
    )
    .output()
    .unwrap();
    // A wrong password, and a client that does not trust the CA (its default roots), are refused.
    let wrong = client_config(d, "wrong.json5", &endpoint, "agent", "not-the-password");
    let refused = pliant(&["fleet", "status", "--fleet", "secure", "--zenoh-config", &wrong]);
    let untrusting = client_config(d, "untrusting.json5", &endpoint, "agent", "a-secret");
    let text = std::fs::read_to_string(&untrusting).unwrap();
    let text = text.replace(&format!("root_ca_certificate: \"{}\"", d.join("ca.pem").display()), "");
    std::fs::write(&untrusting, text).unwrap();
    let plain = pliant(&["fleet", "status", "--fleet", "secure", "--zenoh-config", &untrusting]);
    for p in [&mut plant, &mut agent, &mut router] {
        let _ = p.kill();
        let _ = p.wait();
    }
    assert!(learner.status.success(), "learner failed: {}", String::from_utf8_lossy(&learner.stderr));
    let read = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
    };
    let (a, b) = (read(&inproc), read(&fleet));
    for (x, y) in a["cases"].as_array().unwrap().iter().zip(b["cases"].as_array().unwrap()) {
        assert_eq!(e_of(x), e_of(y), "{}", x["name"]);
    }
    assert!(!refused.status.success(), "a wrong password got in: {}", String::from_utf8_lossy(&refused.stdout));
    assert!(!plain.status.success(), "a client not trusting the CA got in: {}", String::from_utf8_lossy(&plain.stdout));
}
