//! Hostile input (issue "Trust nothing on the wire"): configs that would exhaust the machine,
//! names that would escape `out/`, files that are not what a config says, and state folders of
//! another run. Each is refused by `check` and by `run` (or, for state, not replayed), with an
//! error naming the file and the field, and nothing is written or deleted.

use super::support::{pliant, root, stderr, stdout, write};
use std::path::Path;

fn exp1() -> String {
    std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap()
}

/// exp1.toml with `from` replaced by `to`, in `dir`.
fn broken(dir: &Path, from: &str, to: &str) -> String {
    let text = exp1();
    assert!(text.contains(from), "fixture text `{from}` not in exp1.toml");
    write(dir, "hostile.toml", &text.replacen(from, to, 1))
}

/// `check` and `run` both refuse `cfg`, with `expected` in the message; nothing appears in
/// `dir` but the config, and nothing under `out/`.
fn refused(dir: &Path, cfg: &str, expected: &str) {
    let check = pliant(&["check", cfg]);
    assert!(!check.status.success(), "check accepted it ({expected}): {}", stdout(&check));
    assert!(stderr(&check).contains(expected), "check: {}", stderr(&check));
    let out = dir.join("out");
    let run = pliant(&["run", cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(!run.status.success(), "run accepted it ({expected})");
    assert!(stderr(&run).contains(expected), "run: {}", stderr(&run));
    assert!(!out.exists());
}

#[test]
fn configs_that_would_exhaust_the_machine_are_refused_before_running() {
    let cases: &[(&str, &str, &str)] = &[
        ("period_s = 0.001", "period_s = 1e-12", "`timing.period_s`: must lie in [1e-5, 0.1] s, got 1e-12"),
        ("period_s = 0.001", "period_s = 1e-7", "`timing.period_s`"),
        ("duration_s = 2.0", "duration_s = 1e9", "`timing.duration_s`: must lie in [0, 3600] s, got 1e9"),
        ("hold_s = 1.0", "hold_s = 1e9", "`impact.hold_s`"),
        ("max_iterations = 100", "max_iterations = 1000000000", "`learning.max_iterations`: must be 1 to 100000"),
        ("r = 1.0", "r = 1e-300", "`cases[0].r`: must lie in [1e-6, 1e6], got 1e-300"),
        ("r = 1.0", "r = 1e300", "`cases[0].r`: must lie in [1e-6, 1e6], got 1e300"),
        ("substeps = 10", "substeps = 1000000000", "`impact.substeps`: must be 1 to 256"),
        ("[learning]", "[identification]\nsettle_s = 1e9\n\n[learning]", "`identification.settle_s`"),
    ];
    for (from, to, expected) in cases {
        let dir = tempfile::tempdir().unwrap();
        let cfg = broken(dir.path(), from, to);
        refused(dir.path(), &cfg, expected);
    }
}

#[test]
fn a_run_estimated_over_the_limits_is_refused_and_the_limit_can_be_raised() {
    let dir = tempfile::tempdir().unwrap();
    // 3 cases x 100 000 trials of 2 s: valid field by field, about 5 min of simulation.
    let cfg = broken(dir.path(), "max_iterations = 100", "max_iterations = 100000");
    let o = pliant(&["check", &cfg, "--max-cpu-hours", "0.01"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("hostile.toml") && err.contains("over the limit of 36.0 s") && err.contains("--max-cpu-hours"),
        "{err}"
    );
    let o = pliant(&["check", &cfg]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("of simulation on one core, 300083 trials"), "{}", stdout(&o));
    // 200 000 samples per trial (a 10 us period): about 180 MiB, refused under a 0.1 GiB limit.
    let cfg = broken(dir.path(), "period_s = 0.001", "period_s = 0.00001");
    let o = pliant(&["check", &cfg, "--max-memory-gib", "0.1"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("GiB of memory") && stderr(&o).contains("--max-memory-gib"), "{}", stderr(&o));
    let o =
        pliant(&["run", &cfg, "--quiet", "--max-memory-gib", "0.1", "--out", dir.path().join("o").to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("GiB of memory"), "{}", stderr(&o));
}

#[test]
fn files_that_are_not_configs_or_tables_are_refused_without_quoting_them() {
    let dir = tempfile::tempdir().unwrap();
    // A device: refused before reading a byte.
    let o = pliant(&["run", "/dev/zero", "--quiet"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/dev/zero: cannot read: not a regular file"), "{}", stderr(&o));
    // A large file: refused by its size.
    let big = dir.path().join("big.toml");
    std::fs::write(&big, vec![b'#'; 5 << 20]).unwrap();
    let o = pliant(&["check", big.to_str().unwrap()]);
    assert!(stderr(&o).contains("larger than the 4 MiB"), "{}", stderr(&o));
    // A secret-looking text file as a config and as a table: the error names the line, never its
    // text.
    let secret = write(dir.path(), "secret.txt", "root:hunter2:0:0\nline two\n");
    let o = pliant(&["check", &secret]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("secret.txt, line 1"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("hunter2"), "the error quotes the file: {}", stderr(&o));
    let table = "references = [{ kind = \"table\", path = \"secret.txt\", column = \"q\" }]";
    let text = exp1();
    let line = text.lines().find(|l| l.starts_with("references = ")).unwrap();
    let cfg = write(dir.path(), "hostile.toml", &text.replacen(line, table, 1));
    let o = pliant(&["check", &cfg]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("secret.txt, line 1") && err.contains("no column `t_s`"), "{err}");
    assert!(!err.contains("hunter2"), "the error quotes the table: {err}");
    let cfg = write(dir.path(), "hostile.toml", &text.replacen(line, &table.replace("secret.txt", "/dev/zero"), 1));
    assert!(stderr(&pliant(&["check", &cfg])).contains("not a regular file"));
}

#[test]
fn names_are_identifiers_and_outputs_never_leave_out_or_replace_foreign_folders() {
    for (name, shown) in
        [("/some/dir", "`/some/dir` is not an identifier"), ("../../x", "`../../x` is not an identifier")]
    {
        let dir = tempfile::tempdir().unwrap();
        let cfg = broken(dir.path(), "name = \"exp1\"", &format!("name = \"{name}\""));
        refused(dir.path(), &cfg, shown);
    }
    // A folder that is not a run's output is not replaced by --out.
    let dir = tempfile::tempdir().unwrap();
    let precious = dir.path().join("thesis");
    std::fs::create_dir(&precious).unwrap();
    std::fs::write(precious.join("chapter1.tex"), "years of work").unwrap();
    let cfg = broken(dir.path(), "max_iterations = 100", "max_iterations = 2");
    let o = pliant(&["run", &cfg, "--quiet", "--out", precious.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("is not a Pliant output folder"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(precious.join("chapter1.tex")).unwrap(), "years of work");
    // Even with a file named summary.json in it (issue 31): only a folder Pliant marked is replaced.
    std::fs::write(precious.join("summary.json"), "not json at all").unwrap();
    let o = pliant(&["run", &cfg, "--quiet", "--out", precious.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("holds a summary.json but no .pliant-output marker"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(precious.join("chapter1.tex")).unwrap(), "years of work");
    // `plan --out` never writes into a folder of the user's either.
    let mine = dir.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("plan.csv"), "my own plan").unwrap();
    let o = pliant(&["plan", "configs/exp4/demo.csv", "--out", mine.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("is not a Pliant output folder"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(mine.join("plan.csv")).unwrap(), "my own plan");
    // A run's own folder is replaced by the next run (its marker says it is Pliant's).
    let ours = dir.path().join("ours");
    for _ in 0..2 {
        let o = pliant(&["run", &cfg, "--quiet", "--out", ours.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let marker: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ours.join(".pliant-output")).unwrap()).unwrap();
    assert_eq!((marker["format"].as_str(), marker["kind"].as_str()), (Some("pliant-output"), Some("run")));
    assert_eq!(marker["fingerprint"].as_str().map(str::len), Some(16), "{marker}");
    // A long case name still gives short file names.
    let long = "x".repeat(64);
    let cfg = broken(dir.path(), "max_iterations = 100", "max_iterations = 2");
    let text = std::fs::read_to_string(&cfg).unwrap();
    let cfg = write(dir.path(), "hostile.toml", &text.replacen("r = 1.0", &format!("r = 1.0\nname = \"{long}\""), 1));
    let out = dir.path().join("long");
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("cases").join(&long).join("iterations.csv").is_file());
    let too_long = "y".repeat(65);
    let cfg =
        write(dir.path(), "hostile.toml", &text.replacen("r = 1.0", &format!("r = 1.0\nname = \"{too_long}\""), 1));
    refused(dir.path(), &cfg, "`cases[0].name`: must be 1 to 64 printable characters");
}

#[test]
fn leftovers_of_a_killed_run_are_removed_by_the_next() {
    let dir = tempfile::tempdir().unwrap();
    let dead = 4_194_305u32; // above the kernel's largest pid
    let partial = dir.path().join(format!(".out.partial-{dead}"));
    let old = dir.path().join(format!(".out.old-{dead}-0"));
    std::fs::create_dir_all(partial.join("cases")).unwrap();
    std::fs::create_dir_all(&old).unwrap();
    let cfg = broken(dir.path(), "max_iterations = 100", "max_iterations = 2");
    let out = dir.path().join("out");
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!partial.exists() && !old.exists());
    // Run again: the old folder is exchanged atomically; nothing is left beside it.
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}

/// Where a running `fleet up` lists its endpoints and credentials.
fn endpoints_file(fleet: &str) -> std::path::PathBuf {
    let base = std::env::var_os("XDG_RUNTIME_DIR").map(std::path::PathBuf::from).unwrap_or_else(std::env::temp_dir);
    base.join("pliant").join(format!("{fleet}.json"))
}

/// The endpoints file of running fleet `fleet`, once `fleet up` has written it (60 s at most).
fn wait_endpoints(fleet: &str) -> serde_json::Value {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        if let Some(v) = std::fs::read_to_string(endpoints_file(fleet)).ok().and_then(|t| serde_json::from_str(&t).ok())
        {
            return v;
        }
        assert!(std::time::Instant::now() < deadline, "no endpoints file");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// A total of `fleet up`'s last line, e.g. `what` = " payloads rejected" in "fleet `F`: over 5
/// node runs, 80 payloads rejected, 0 messages denied by access control".
fn fleet_total(err: &str, what: &str) -> u64 {
    err.lines()
        .find(|l| l.starts_with("fleet") && l.contains("messages denied by access control"))
        .and_then(|l| l.split(what).next()?.rsplit(", ").next()?.split(' ').next()?.parse().ok())
        .unwrap_or_else(|| panic!("no count before `{what}`:\n{err}"))
}

/// A zenoh session from a fleet's per-node config file, linking to `connect` and `edit`ed;
/// `Err` if no node lets it in.
fn session_as(config: &Path, connect: &[String], edit: &[(&str, &str)]) -> Result<zenoh::Session, String> {
    use zenoh::Wait;
    let mut c = zenoh::Config::from_file(config).map_err(|e| e.to_string())?;
    c.insert_json5("connect/endpoints", &serde_json::to_string(connect).unwrap()).unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    // Fail fast instead of retrying (the fleet's nodes retry for ever).
    c.insert_json5("connect/timeout_ms", "3000").unwrap();
    c.insert_json5("connect/exit_on_failure", "true").unwrap();
    for (k, v) in edit {
        c.insert_json5(k, v).unwrap();
    }
    zenoh::open(c).wait().map_err(|e| e.to_string())
}

#[test]
fn in_an_authenticated_fleet_forgeries_are_denied_and_the_observer_watches() {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::Arc;
    use zenoh::Wait;
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("configs/fleets/chain2.toml")).unwrap();
    assert!(text.contains("max_iterations = 10"));
    let cfg = write(dir.path(), "chain2.toml", &text.replacen("max_iterations = 10", "max_iterations = 4", 1));
    let (inproc, fleet_out) = (dir.path().join("inproc"), dir.path().join("fleet"));
    let o = pliant(&["run", &cfg, "--quiet", "--out", inproc.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let fleet = "forge";
    let _ = std::fs::remove_file(endpoints_file(fleet));
    let mut up = super::fleet::FleetUp::start(&[&cfg, "--fleet", fleet, "--out", fleet_out.to_str().unwrap()]);
    // The endpoints file names the credentials once the learner is started.
    let endpoints = wait_endpoints(fleet);
    let creds_path = Path::new(endpoints["credentials"].as_str().unwrap()).to_path_buf();
    {
        use std::os::unix::fs::PermissionsExt;
        assert_eq!(std::fs::metadata(&creds_path).unwrap().permissions().mode() & 0o777, 0o600);
    }
    let run_dir = creds_path.parent().unwrap().to_path_buf();
    let user_config = |user: &str| run_dir.join(format!("{user}.json5"));
    let connect: Vec<String> =
        endpoints["endpoints"].as_array().unwrap().iter().map(|e| e.as_str().unwrap().to_string()).collect();
    assert!(connect.iter().all(|e| e.starts_with("quic/")), "{connect:?}");

    // The observer watches: states and statuses arrive, readings, commands and tables do not.
    let observer = session_as(&user_config("observer"), &connect, &[]).unwrap();
    let seen: Arc<std::sync::Mutex<std::collections::BTreeMap<String, u64>>> = Arc::default();
    let seen2 = seen.clone();
    let _watch = observer
        .declare_subscriber("pliant/forge/**")
        .callback(move |s| {
            let key = s.key_expr().as_str();
            let kind = key.rsplit('/').next().unwrap_or("").to_string();
            *seen2.lock().unwrap().entry(kind).or_default() += 1;
        })
        .wait()
        .unwrap();

    // A real node's credential (agent 1) forging what other nodes publish, and the observer
    // trying to publish, until the fleet ends.
    let forger = session_as(&user_config("robot0.agent1"), &connect, &[]).unwrap();
    // (Another session: a session delivers its own puts to its own subscribers.)
    let observer_forging = session_as(&user_config("observer"), &connect, &[]).unwrap();
    let p = "pliant/forge/robot0";
    let forged_log = r#"{"v":2,"kind":"log","trial":1,"case":"R=3","phase":"learning","len":1,"table_checksum":"0","q_rad":[9.0],"qd_rad_per_s":[0.0],"r_rad":[0.0],"r_ff_rad":[0.0]}"#.to_string();
    let forgeries: Vec<(&zenoh::Session, String, String)> = vec![
        (&forger, format!("{p}/joint/0/log"), forged_log.clone()),
        (&forger, format!("{p}/plant/log"), r#"{"v":2,"kind":"plant_log"}"#.into()),
        (
            &forger,
            format!("{p}/joint/0/motor"),
            r#"{"v":2,"kind":"motor","trial":1,"seq":0,"r_rad":1.0,"d_rad":0.0}"#.into(),
        ),
        (
            &forger,
            format!("{p}/joint/0/sensor"),
            r#"{"v":2,"kind":"sensor","trial":1,"seq":0,"t_s":0.0,"q_rad":1.0}"#.into(),
        ),
        (
            &forger,
            format!("{p}/trial"),
            r#"{"v":2,"kind":"trial","trial":99,"case":"R=3","phase":"learning","len":10,"dt_s":0.001,"q0_rad":[0,0],"episode":"1"}"#.into(),
        ),
        (&forger, format!("{p}/joint/0/ff"), "{}".into()),
        (
            &forger,
            format!("{p}/learner/stats"),
            r#"{"v":2,"kind":"stats","node":"robot0.learner","started_unix_ms":1,"rejected":0,"denied":0}"#.into(),
        ),
        (&forger, format!("{p}/joint/*/log"), forged_log.clone()),
        (
            &observer_forging,
            format!("{p}/joint/1/motor"),
            r#"{"v":2,"kind":"motor","trial":1,"seq":0,"r_rad":1.0,"d_rad":0.0}"#.into(),
        ),
        (&observer_forging, format!("{p}/trial"), "{}".into()),
    ];
    let sent = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    // Outsiders are refused (tried while the fleet runs): without a client certificate; with a
    // certificate of another CA (a fleet made by `secure init`, common name `robot0.agent0` as in
    // this fleet).
    let other = dir.path().join("other");
    let o = pliant(&[
        "secure",
        "init",
        "--fleet",
        "forge",
        "--robot",
        "robot0=2",
        "--nodes",
        "robot0.learner=127.0.0.1:7447",
        "--out",
        other.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    /// What an outsider is, its config, where it links, the edits to the config.
    type Outsider<'a> = (&'a str, std::path::PathBuf, Vec<String>, Vec<(&'a str, &'a str)>);
    let outsiders: Vec<Outsider> = vec![
        (
            "a session without a certificate",
            user_config("observer"),
            connect.clone(),
            vec![
                ("transport/link/tls/connect_certificate", "null"),
                ("transport/link/tls/connect_private_key", "null"),
            ],
        ),
        ("a certificate of another CA", other.join("robot0.agent0/zenoh.json5"), connect.clone(), vec![]),
    ];
    std::thread::scope(|scope| {
        let refusals: Vec<_> = outsiders
            .iter()
            .map(|(what, config, to, edit)| scope.spawn(move || (*what, session_as(config, to, edit).is_err())))
            .collect();
        let (sent, stop) = (sent.clone(), done.clone());
        scope.spawn(move || {
            while !stop.load(Ordering::SeqCst) {
                for (s, key, payload) in &forgeries {
                    s.put(key.as_str(), payload.as_str()).wait().unwrap();
                    sent.fetch_add(1, Ordering::SeqCst);
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
        });
        for r in refusals {
            let (what, refused) = r.join().unwrap();
            assert!(refused, "{what} got in");
        }
        assert!(up.wait_trials(2), "the fleet did not learn under forgery");
        done.store(true, Ordering::SeqCst);
    });
    let o = up.finish();
    let err = stderr(&o);
    assert!(o.status.success(), "fleet up failed:\n{err}");
    let sent = sent.load(Ordering::SeqCst);
    assert!(sent >= 10, "{sent}");
    // Every forgery was refused by each node it was sent to, and counted (every forged key has a
    // subscriber among the fleet's nodes: `fleet up` itself watches the stats keys).
    let count = |what: &str| fleet_total(&err, what);
    let denied = count(" messages denied by access control");
    assert!(denied >= sent, "sent {sent} forgeries, the nodes denied {denied}");
    eprintln!("forgeries: {sent} sent, {denied} denied by the nodes' access control");
    assert_eq!(count(" payloads rejected"), 0, "a forgery was decoded by a node:\n{err}");
    let out = stdout(&o);
    assert!(out.contains(", 0 payloads rejected)"), "a forgery reached the learner:\n{out}");
    // E(k) exactly as in process: nothing forged was applied.
    let (a, b) = (super::fleet::summary(&inproc), super::fleet::summary(&fleet_out));
    for (x, y) in a["cases"].as_array().unwrap().iter().zip(b["cases"].as_array().unwrap()) {
        let (ex, ey) = (super::support::e_of(x), super::support::e_of(y));
        assert_eq!(ex.len(), ey.len());
        for (p, q) in ex.iter().zip(&ey) {
            assert!((p - q).abs() <= 1e-9, "E in process {p:e}, fleet {q:e}");
        }
    }
    let seen = seen.lock().unwrap().clone();
    for kind in ["state", "trial", "log", "status"] {
        assert!(seen.get(kind).copied().unwrap_or(0) > 0, "the observer saw no {kind}: {seen:?}");
    }
    for kind in ["sensor", "motor", "ff"] {
        assert!(!seen.contains_key(kind), "the observer received {kind}: {seen:?}");
    }
    eprintln!("forgeries sent {sent}, denied by the nodes {denied}, applied 0; observer saw {seen:?}");
}

#[test]
fn one_malformed_log_cannot_stop_an_insecure_fleet() {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::Arc;
    use zenoh::Wait;
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("configs/fleets/chain2.toml")).unwrap();
    let cfg = write(dir.path(), "chain2.toml", &text.replacen("max_iterations = 10", "max_iterations = 4", 1));
    let (inproc, fleet_out) = (dir.path().join("inproc"), dir.path().join("fleet"));
    let o = pliant(&["run", &cfg, "--quiet", "--out", inproc.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let fleet = "malformed";
    let _ = std::fs::remove_file(endpoints_file(fleet));
    let mut up = super::fleet::FleetUp::start(&[
        &cfg,
        "--fleet",
        fleet,
        "--out",
        fleet_out.to_str().unwrap(),
        "--insecure",
        "--transport",
        "tcp",
    ]);
    let endpoints: Vec<String> = wait_endpoints(fleet)["endpoints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_str().unwrap().to_string())
        .collect();
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("connect/endpoints", &serde_json::to_string(&endpoints).unwrap()).unwrap();
    let session = zenoh::open(c).wait().unwrap();
    let p = format!("pliant/{fleet}/robot0");
    // For every announced trial: a 1-sample log of it from "joint 0" (a log of the trial with
    // another length), and a plant log without its `blowup` field.
    let trials = session.declare_subscriber(format!("{p}/trial")).wait().unwrap();
    let sent = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicBool::new(false));
    std::thread::scope(|scope| {
        let (sent, stop) = (sent.clone(), done.clone());
        let (session, p, trials) = (&session, &p, &trials);
        scope.spawn(move || {
            while !stop.load(Ordering::SeqCst) {
                let Ok(Some(s)) = trials.recv_timeout(std::time::Duration::from_millis(100)) else { continue };
                let t: serde_json::Value = serde_json::from_slice(&s.payload().to_bytes()).unwrap();
                let short = serde_json::json!({"v": 2, "kind": "log", "trial": t["trial"], "case": t["case"],
                    "phase": t["phase"], "len": 1, "table_checksum": "0", "q_rad": [9.0], "qd_rad_per_s": [0.0],
                    "r_rad": [0.0], "r_ff_rad": [0.0]});
                let no_blowup = serde_json::json!({"v": 2, "kind": "plant_log", "trial": t["trial"], "case": t["case"],
                    "phase": t["phase"], "len": 1, "q_true_rad": [[0.0], [0.0]], "r_applied_rad": [[0.0], [0.0]],
                    "contact_force_n": [], "clamped_ticks": 0, "late_commands": 0, "deadline_misses": 0,
                    "tick_lateness_us": [0.0, 0.0, 0.0], "tick_period_us": [0.0, 0.0, 0.0]});
                for _ in 0..5 {
                    session.put(format!("{p}/joint/0/log"), short.to_string()).wait().unwrap();
                    session.put(format!("{p}/plant/log"), no_blowup.to_string()).wait().unwrap();
                    sent.fetch_add(2, Ordering::SeqCst);
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
            }
        });
        assert!(up.wait_trials(4), "the fleet stopped under malformed logs");
        done.store(true, Ordering::SeqCst);
    });
    let o = up.finish();
    let err = stderr(&o);
    assert!(o.status.success(), "fleet up failed:\n{err}");
    let sent = sent.load(Ordering::SeqCst);
    assert!(sent >= 10, "{sent}");
    // Counted as rejected by the learner (those that reached it during a round), never applied:
    // E(k) exactly as in process.
    let rejected = fleet_total(&err, " payloads rejected");
    assert!(rejected > 0, "sent {sent} malformed logs, none counted:\n{err}");
    let (a, b) = (super::fleet::summary(&inproc), super::fleet::summary(&fleet_out));
    for (x, y) in a["cases"].as_array().unwrap().iter().zip(b["cases"].as_array().unwrap()) {
        assert_eq!(super::support::e_of(x), super::support::e_of(y), "{}", x["name"]);
    }
    eprintln!("malformed logs sent {sent}, rejected {rejected}, applied 0");
}

/// Limits that hold (issue 31): what would take minutes or fail only after the whole run is
/// refused by `check` (and `run`) before anything runs, naming the field.
#[test]
fn limits_hold_before_anything_runs() {
    // robot_state: empty, under /proc or /dev, a regular file.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a-file"), "x").unwrap();
    for (state, expected) in [
        ("", "`learning.robot_state`: must not be empty"),
        ("/proc", "is under /proc"),
        ("/dev/null", "is under /dev"),
        ("a-file", "exists and is not a folder"),
    ] {
        let cfg = broken(dir.path(), "[learning]", &format!("[learning]\nrobot_state = \"{state}\""));
        refused(dir.path(), &cfg, expected);
    }
    // 65 obstacles in a Delta scene.
    // (Written beside the test's other files: the robot file and demonstration by absolute path.)
    let exp4 = std::fs::read_to_string(root().join("configs/exp4.toml"))
        .unwrap()
        .replacen(
            "\"robots/qbdelta.toml\"",
            &format!("\"{}\"", root().join("configs/robots/qbdelta.toml").display()),
            1,
        )
        .replacen("\"exp4/demo.csv\"", &format!("\"{}\"", root().join("configs/exp4/demo.csv").display()), 1);
    let block = "[[robot.obstacles]]\nname = \"pin\"\nshape = \"column\"\ncentre_m = [0.2, 0.2]\nradius_m = 0.001\ntop_z_m = -0.3\nstiffness_n_per_m1_5 = 1e6\ndamping_s_per_m = 0.5\n\n";
    let many = exp4.replacen("[[robot.obstacles]]", &format!("{}[[robot.obstacles]]", block.repeat(62)), 1);
    let cfg = write(dir.path(), "obstacles.toml", &many);
    let check = pliant(&["check", &cfg]);
    assert!(
        !check.status.success() && stderr(&check).contains("`robot.obstacles`: 65 obstacles, at most 64"),
        "{}",
        stderr(&check)
    );
    // A plan file beyond the joint limits.
    let plan_dir = dir.path().join("plan");
    let o = pliant(&[
        "plan",
        "configs/exp4/demo.csv",
        "--config",
        "configs/exp4.toml",
        "--out",
        plan_dir.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(plan_dir.join("plan.csv")).unwrap();
    let mut lines: Vec<String> = csv.lines().map(String::from).collect();
    let mut fields: Vec<String> = lines[101].split(',').map(String::from).collect();
    fields[1] = "10".into();
    lines[101] = fields.join(",");
    std::fs::write(plan_dir.join("bad.csv"), lines.join("\n") + "\n").unwrap();
    let (a, b) = (exp4.find("[task.planner.trajectory]").unwrap(), exp4.find("[controller]").unwrap());
    let planned = format!("{}{}", &exp4[..a], &exp4[b..]).replacen(
        &format!("demonstration = \"{}\"", root().join("configs/exp4/demo.csv").display()),
        &format!("plan = \"{}\"", plan_dir.join("bad.csv").display()),
        1,
    );
    let cfg = write(dir.path(), "planned.toml", &planned);
    let check = pliant(&["check", &cfg]);
    assert!(
        !check.status.success()
            && stderr(&check).contains("row 102")
            && stderr(&check).contains("q0_rad = 10 rad is outside the joint limits"),
        "{}",
        stderr(&check)
    );
    // A fleet of 65 robots; a fleet name that is not a key chunk is named as --fleet.
    let robots: String = (0..65)
        .map(|i| format!("[[robots]]\nname = \"r{i}\"\nconfig = \"{}\"\n", root().join("configs/exp1.toml").display()))
        .collect();
    let fleet = write(dir.path(), "big.toml", &robots);
    let o = pliant(&["fleet", "up", &fleet, "--fleet", "big"]);
    assert!(
        !o.status.success() && stderr(&o).contains("65 robots") && stderr(&o).contains("at most 64 robots"),
        "{}",
        stderr(&o)
    );
    let o = pliant(&["fleet", "up", "configs/exp1.toml", "--fleet", "a.b"]);
    assert!(!o.status.success() && stderr(&o).contains("--fleet: `a.b` cannot be a key chunk"), "{}", stderr(&o));
}
