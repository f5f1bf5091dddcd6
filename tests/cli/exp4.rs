//! Experiment 4 end to end (a Delta robot learns a demonstrated task through two obstacles): the
//! default config in process, a short lockstep fleet with its planner service matching it bit for
//! bit, `pliant plan`, and the planner service against malformed and unplannable queries.

use super::support::{pliant, pliant_capped, root, stderr, stdout, write, zenoh_peer};
use pliant_msgs::{decode, encode, Keys, PlanReply, PlanRequest};
use std::time::Duration;
use zenoh::Wait;

fn summary(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// configs/exp4.toml with `iterations` trials, its relative paths made absolute, in `dir`.
fn exp4_copy(dir: &std::path::Path, iterations: usize) -> String {
    let configs = root().join("configs");
    let text = std::fs::read_to_string(configs.join("exp4.toml")).unwrap();
    let text = text
        .replacen("max_iterations = 400", &format!("max_iterations = {iterations}"), 1)
        .replacen("\"robots/qbdelta.toml\"", &format!("{:?}", configs.join("robots/qbdelta.toml")), 1)
        .replacen("\"exp4/demo.csv\"", &format!("{:?}", configs.join("exp4/demo.csv")), 1);
    write(dir, "exp4.toml", &text)
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect()
}

#[test]
fn experiment_4_hits_the_obstacles_early_then_clears_both_and_learns() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = pliant(&["run", "configs/exp4.toml", "--quiet", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&out);
    let case = &s["cases"][0];
    assert_eq!(case["iterations"], 400);
    let obstacles = &case["obstacles"];
    let names: Vec<&str> = obstacles["names"].as_array().unwrap().iter().map(|n| n.as_str().unwrap()).collect();
    assert_eq!(names, ["O1 outer column", "O1 inner column", "O2 barrier"]);
    let per: Vec<Vec<f64>> = obstacles["peak_force_per_obstacle_n"].as_array().unwrap().iter().map(floats).collect();
    // Early trials hit the inner column (cutting the turn) and the barrier (sagging).
    assert!(per[1][0] > 0.1, "inner column in trial 1: {} N", per[1][0]);
    assert!(per[2][0] > 1.0, "barrier in trial 1: {} N", per[2][0]);
    // Then both obstacles are cleared for good, well before the end.
    for (o, cleared) in obstacles["cleared_from_iteration"].as_array().unwrap().iter().enumerate() {
        let k = cleared.as_u64().unwrap_or_else(|| panic!("{} is still touched in the last trial", names[o]));
        assert!(k <= 50, "{} cleared only from iteration {k}", names[o]);
    }
    let peak = floats(&obstacles["peak_force_n"]);
    assert!(peak[100..].iter().all(|f| *f == 0.0), "contact after iteration 100");
    // E per joint falls by more than 10x on every joint.
    for (i, e) in case["E_per_joint"].as_array().unwrap().iter().map(floats).enumerate() {
        let (first, last) = (e[0], e[e.len() - 1]);
        assert!(last < first / 10.0, "joint {i}: E {first} -> {last}");
    }
    for f in ["E_per_joint_R3.svg", "platform_path_R3.svg", "contact_force_R3.svg", "stiffness_R3.svg"] {
        assert!(out.join("plots").join(f).metadata().is_ok_and(|m| m.len() > 1000), "{f}");
    }
    assert!(out.join("cases/R3/paths.csv").exists());
}

#[test]
fn lockstep_fleet_with_its_planner_reproduces_experiment_4() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = exp4_copy(dir.path(), 3);
    let (a, b) = (dir.path().join("inproc"), dir.path().join("fleet"));
    let (log_a, log_b) = (dir.path().join("inproc.mcap"), dir.path().join("fleet.mcap"));
    let o = pliant(&["run", &cfg, "--quiet", "--out", a.to_str().unwrap(), "--log", log_a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = pliant(&[
        "fleet",
        "up",
        &cfg,
        "--fleet",
        "exp4test",
        "--out",
        b.to_str().unwrap(),
        "--log",
        log_b.to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(o.status.success(), "fleet up failed:\n{}\n{err}", stdout(&o));
    assert!(err.contains("plan from the planner service") && err.contains("identical to the config's own"), "{err}");
    assert!(err.contains("planner: 1 planned, 0 could not be planned, 0 malformed"), "{err}");
    assert!(!err.contains("ERROR") && !err.contains("WARN"), "{err}");
    let (sa, sb) = (summary(&a), summary(&b));
    let (ca, cb) = (&sa["cases"][0], &sb["cases"][0]);
    assert_eq!(ca["E"], cb["E"], "E(k) in process vs fleet");
    assert_eq!(ca["E_per_joint"], cb["E_per_joint"]);
    assert_eq!(ca["obstacles"], cb["obstacles"], "contact forces logged by the plant node");
    // The fleet learner's run log holds the same trials, tick by tick, as the in-process one.
    let only_trials = |topic: &str, _| topic == "pliant/trial";
    let options = pliant_report::ReadOptions { keep: Some(&only_trials), recover_truncated: false };
    let (la, lb) = (
        pliant_report::read_run_log_with(&log_a, &options).unwrap(),
        pliant_report::read_run_log_with(&log_b, &options).unwrap(),
    );
    let counts = |c: &pliant_report::RunLogContents| {
        c.channels.values().map(|ch| (ch.topic.clone(), ch.count)).collect::<Vec<_>>()
    };
    assert_eq!(counts(&la), counts(&lb));
    let trials = |c: &pliant_report::RunLogContents| c.messages.iter().map(|m| m.json.clone()).collect::<Vec<_>>();
    assert_eq!(trials(&la), trials(&lb));
}

#[test]
fn pliant_plan_writes_the_plan_its_metadata_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plan");
    let o = pliant(&["plan", "configs/exp4/demo.csv", "--config", "configs/exp4.toml", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(j["samples"], 6001);
    assert_eq!(j["stiffness_source"], "annotations");
    // The demonstration's tremor is 0.3 mm: the smooth plan stays within a few tenths of a mm.
    assert!(j["residual_full_rate_rms_m"].as_f64().unwrap() < 1e-3, "{j}");
    let csv = std::fs::read_to_string(out.join("plan.csv")).unwrap();
    assert!(csv.starts_with("t_s,q0_rad,q1_rad,q2_rad,"));
    assert_eq!(csv.lines().count(), 6002);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("plan.json")).unwrap()).unwrap();
    assert_eq!(meta["format"], "pliant-plan");
    for f in ["plan_path.svg", "plan_joints.svg", "plan_path.png"] {
        assert!(out.join(f).metadata().is_ok_and(|m| m.len() > 1000), "{f}");
    }
    // A config can use the plan file as it is: the same references as planning at load.
    let cfg = std::fs::read_to_string(root().join("configs/exp4.toml")).unwrap();
    let configs = root().join("configs");
    let (head, _) = cfg.split_once("[task]").unwrap();
    let (_, tail) = cfg.split_once("[controller]").unwrap();
    let text = format!(
        "{}[task]\nplan = {:?}\n\n[controller]{}",
        head.replacen("\"robots/qbdelta.toml\"", &format!("{:?}", configs.join("robots/qbdelta.toml")), 1),
        out.join("plan.csv"),
        tail.replacen("max_iterations = 400", "max_iterations = 2", 1)
    );
    let from_file = write(dir.path(), "from_plan.toml", &text);
    let planned = exp4_copy(dir.path(), 2);
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    assert!(pliant(&["run", &from_file, "--quiet", "--out", a.to_str().unwrap()]).status.success());
    assert!(pliant(&["run", &planned, "--quiet", "--out", b.to_str().unwrap()]).status.success());
    assert_eq!(summary(&a)["cases"][0]["E"], summary(&b)["cases"][0]["E"]);

    // `plan --config` wrote the config that learns the plan (its whole length, 6001 samples):
    // the same trials as the config above made as long, from any folder (its paths resolve
    // from its own), and PLIANT_MAX_ITERATIONS caps it as it says.
    let learn = out.join("learn.toml");
    assert_eq!(j["learn_config"].as_str().unwrap(), learn.to_str().unwrap());
    let learn_text = std::fs::read_to_string(&learn).unwrap();
    assert!(learn_text.contains("name = \"exp4-plan\"") && learn_text.contains("plan = \"plan.csv\""), "{learn_text}");
    let long = write(dir.path(), "long.toml", &text.replacen("duration_s = 6.0\n", "duration_s = 6.001\n", 1));
    let (c, d) = (dir.path().join("c"), dir.path().join("d"));
    assert!(pliant(&["run", &long, "--quiet", "--out", c.to_str().unwrap()]).status.success());
    let o = pliant_capped("2", &["run", learn.to_str().unwrap(), "--quiet", "--out", d.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("PLIANT_MAX_ITERATIONS=2:") && stderr(&o).contains("its config says 400"),
        "{}",
        stderr(&o)
    );
    assert_eq!(summary(&c)["cases"][0]["E"], summary(&d)["cases"][0]["E"]);
    assert_eq!(summary(&d)["cases"][0]["E"].as_array().unwrap().len(), 2);
    let o = pliant_capped("none", &["check", learn.to_str().unwrap()]);
    assert!(!o.status.success() && stderr(&o).contains("PLIANT_MAX_ITERATIONS=`none`"), "{}", stderr(&o));
}

#[test]
fn an_unreachable_demonstration_is_an_error_naming_its_sample() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("configs/exp4/demo.csv")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    // Sample 100 (line 102) a metre below the robot.
    let fields: Vec<&str> = lines[101].split(',').collect();
    lines[101] = format!("{},{},{},-1.0,{}", fields[0], fields[1], fields[2], fields[4]);
    let demo = write(dir.path(), "demo.csv", &(lines.join("\n") + "\n"));
    let o = pliant(&["plan", &demo, "--out", dir.path().join("p").to_str().unwrap()]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("sample 100"), "{err}");
    assert!(!dir.path().join("p/plan.csv").exists());
}

/// Queries `.../planner/plan` with `payload`; the reply's bytes, `Err` for an error reply.
fn query(s: &zenoh::Session, key: &str, payload: Vec<u8>) -> Result<Vec<u8>, String> {
    let replies = s.get(key).payload(payload).timeout(Duration::from_secs(20)).wait().unwrap();
    let reply = replies.recv().unwrap();
    match reply.result() {
        Ok(sample) => Ok(sample.payload().to_bytes().to_vec()),
        Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
    }
}

/// Waits (20 s at most) for the planner of `keys`' robot to show its liveliness token to `s`.
fn wait_for_planner(s: &zenoh::Session, keys: &Keys) {
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while s.liveliness().get(keys.planner_alive()).wait().unwrap().recv().is_err() {
        assert!(std::time::Instant::now() < deadline, "the planner did not come up");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn the_planner_service_plans_rejects_malformed_queries_and_says_why_it_cannot_plan() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let s = zenoh_peer(&endpoint);
    let keys = Keys::new("plansvc", "d0").unwrap();
    let planner = std::process::Command::new(env!("CARGO_BIN_EXE_pliant"))
        .args(["planner", "--fleet", "plansvc", "--robot", "d0", "--connect", &endpoint, "--insecure"])
        .env("RUST_LOG", "warn")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_for_planner(&s, &keys);
    let demo = pliant_planner::Demonstration::read_csv(&root().join("configs/exp4/demo.csv")).unwrap();
    let geometry = pliant_model::delta::DeltaGeometry::qb_delta();
    let settings = pliant_planner::PlanSettings::default();
    let request = pliant_planner::wire::request(&demo, &geometry, &settings);
    let reply: PlanReply = decode(&query(&s, &keys.planner_plan(), encode(&request)).unwrap()).unwrap();
    let local = pliant_planner::plan_demonstration(&demo, &geometry, &settings).unwrap();
    assert_eq!(pliant_planner::wire::table(&reply).unwrap(), local.table(), "the service plans as the library does");
    // Malformed: not JSON, the wrong kind, a missing field.
    assert!(query(&s, &keys.planner_plan(), b"{not json".to_vec()).unwrap_err().contains("JSON"));
    let mut wrong: serde_json::Value = serde_json::from_slice(&encode(&request)).unwrap();
    wrong["kind"] = "plan".into();
    assert!(query(&s, &keys.planner_plan(), serde_json::to_vec(&wrong).unwrap()).unwrap_err().contains("kind"));
    wrong["kind"] = "plan_request".into();
    wrong.as_object_mut().unwrap().remove("geometry");
    assert!(query(&s, &keys.planner_plan(), serde_json::to_vec(&wrong).unwrap()).unwrap_err().contains("geometry"));
    // An unknown field inside `settings` is malformed too (counted), not "could not plan".
    let mut odd: serde_json::Value = serde_json::from_slice(&encode(&request)).unwrap();
    odd["settings"] = serde_json::json!({ "trajectory": { "knot_spacing": 0.02 } });
    let why = query(&s, &keys.planner_plan(), serde_json::to_vec(&odd).unwrap()).unwrap_err();
    assert!(why.contains("`settings`") && why.contains("unknown field `knot_spacing`"), "{why}");
    // Well formed but unplannable: a sample out of reach.
    let mut far: PlanRequest = request.clone();
    far.p_m[7] = [0.0, 0.0, -1.0];
    let why = query(&s, &keys.planner_plan(), encode(&far)).unwrap_err();
    assert!(why.contains("sample 7"), "{why}");
    let _ = std::process::Command::new("kill").args(["-TERM", &planner.id().to_string()]).status();
    let out = planner.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("planner: 1 planned, 1 could not be planned, 4 malformed queries rejected"), "{err}");
}

#[test]
fn a_run_log_holds_every_trial_of_the_delta_with_its_contact_forces() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = exp4_copy(dir.path(), 2);
    let log = dir.path().join("logs/exp4.mcap");
    let out = dir.path().join("out");
    let o = pliant(&["run", &cfg, "--quiet", "--out", out.to_str().unwrap(), "--log", log.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("logged"), "{}", stdout(&o));
    let contents = pliant_report::read_run_log(&log).unwrap();
    assert!(contents.complete);
    let ticks = 6000;
    for topic in ["pliant/joint/0", "pliant/joint/1", "pliant/joint/2", "pliant/contact", "pliant/trial"] {
        let ch = contents.channels.get(topic).unwrap_or_else(|| panic!("no channel {topic}"));
        assert_eq!(ch.message_encoding, "json");
        assert_eq!(ch.schema_encoding, "jsonschema");
    }
    // The learning trials' ticks are all there (identification trials come on top).
    let trials = contents.channels["pliant/trial"].count;
    assert!(trials >= 2, "{trials} trials logged");
    assert!(contents.channels["pliant/joint/1"].count >= 2 * ticks);
    assert_eq!(contents.channels["pliant/contact"].count, contents.channels["pliant/joint/0"].count);
    // Nothing is left under a temporary name.
    let left: Vec<_> = std::fs::read_dir(dir.path().join("logs")).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from("exp4.mcap")]);
    // Replayed open loop on its recorded commands, trial 2 retraces its recorded true path
    // exactly (the simulator is deterministic; the log keeps every number exactly).
    let o = pliant(&["replay", log.to_str().unwrap(), "--trial", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(j["ticks"], ticks);
    assert_eq!(j["max_deviation_rad"], 0.0, "{j}");
    assert_eq!(j["max_deviation_per_joint_rad"].as_array().unwrap().len(), 3);
    // A trial that is not in the log, a truncated log and a file that is not MCAP: errors that
    // name the file.
    let o = pliant(&["replay", log.to_str().unwrap(), "--trial", "3"]);
    assert!(!o.status.success() && stderr(&o).contains("no learning trial 3"), "{}", stderr(&o));
    let bytes = std::fs::read(&log).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let o = pliant(&["replay", cut.to_str().unwrap(), "--trial", "1"]);
    assert!(
        !o.status.success() && stderr(&o).contains("cut.mcap") && stderr(&o).contains("truncated"),
        "{}",
        stderr(&o)
    );
    let o = pliant(&["replay", cfg.as_str(), "--trial", "1"]);
    assert!(!o.status.success() && stderr(&o).contains("not an MCAP file"), "{}", stderr(&o));
}

/// The planner is a node like the others (issue 24): it refuses to start unauthenticated unless
/// told `--insecure`; with `secure init`'s credentials only its robot's `planner-client` (and
/// learner) may ask it, from Rust and from Python's `eclipse-zenoh`; the observer's query is
/// dropped by access control and gets no answer.
#[test]
fn the_planner_runs_authenticated_and_answers_only_its_clients() {
    let dir = tempfile::tempdir().unwrap();
    // No credentials, or a config that authenticates no one: refused at once, exit 78.
    let o = pliant(&["planner", "--fleet", "plansec", "--robot", "d0", "--listen", "tcp/127.0.0.1:0"]);
    assert_eq!(o.status.code(), Some(78), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("runs authenticated by default") && stderr(&o).contains("--insecure"),
        "{}",
        stderr(&o)
    );
    let open = write(dir.path(), "open.json5", r#"{ mode: "peer", scouting: { multicast: { enabled: false } } }"#);
    let o = pliant(&["planner", "--fleet", "plansec", "--robot", "d0", "--zenoh-config", &open]);
    assert_eq!(o.status.code(), Some(78), "{}", stderr(&o));
    assert!(stderr(&o).contains("open.json5") && stderr(&o).contains("authenticates no one"), "{}", stderr(&o));

    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let creds = dir.path().join("creds");
    let o = pliant(&[
        "secure",
        "init",
        "--fleet",
        "plansec",
        "--robot",
        "d0=3",
        "--planner",
        "d0",
        "--nodes",
        &format!("d0.planner=127.0.0.1:{port}"),
        "--out",
        creds.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let config = |user: &str| creds.join(user).join("zenoh.json5");
    assert!(config("d0.planner-client").exists(), "{}", stdout(&o));
    let mut planner = std::process::Command::new(env!("CARGO_BIN_EXE_pliant"))
        .args(["planner", "--fleet", "plansec", "--robot", "d0", "--zenoh-config"])
        .arg(config("d0.planner"))
        .env("RUST_LOG", "warn")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let session = |user: &str| zenoh::open(zenoh::Config::from_file(config(user)).unwrap()).wait().unwrap();
    let client = session("d0.planner-client");
    let keys = Keys::new("plansec", "d0").unwrap();
    wait_for_planner(&client, &keys);
    let demo = pliant_planner::Demonstration::read_csv(&root().join("configs/exp4/demo.csv")).unwrap();
    let geometry = pliant_model::delta::DeltaGeometry::qb_delta();
    let request = pliant_planner::wire::request(&demo, &geometry, &pliant_planner::PlanSettings::default());
    let reply: PlanReply = decode(&query(&client, &keys.planner_plan(), encode(&request)).unwrap()).unwrap();
    assert_eq!(reply.len, 6001);
    // The observer may watch, not plan: its query is dropped, no reply comes.
    let observer = session("observer");
    std::thread::sleep(Duration::from_millis(500));
    let replies =
        observer.get(keys.planner_plan()).payload(encode(&request)).timeout(Duration::from_secs(3)).wait().unwrap();
    assert!(replies.recv().is_err(), "the observer got an answer from the planner");

    // From Python, with the client's config file alone (docs/PROTOCOL.md's client).
    let py = std::env::var("PLIANT_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_zenoh =
        std::process::Command::new(&py).args(["-c", "import zenoh"]).output().is_ok_and(|o| o.status.success());
    if has_zenoh {
        let script = r#"
import csv, json, sys, zenoh
rows = list(csv.DictReader(open("configs/exp4/demo.csv")))
request = {"v": 2, "kind": "plan_request",
           "t_s": [float(r["t_s"]) for r in rows],
           "p_m": [[float(r["x_m"]), float(r["y_m"]), float(r["z_m"])] for r in rows],
           "segment": [r["segment"] for r in rows],
           "geometry": {"base_radius_m": 0.1, "platform_radius_m": 0.0445, "upper_arm_m": 0.09,
                        "forearm_m": 0.156, "arm_angles_rad": [0.0, 2.0943951023931953, 4.1887902047863905],
                        "q_min_rad": -0.5, "q_max_rad": 1.5},
           "settings": {}}
with zenoh.open(zenoh.Config.from_file(sys.argv[1])) as s:
    got = []
    for _ in range(100):
        if list(s.liveliness().get("pliant/plansec/d0/planner/alive", timeout=1.0)):
            break
    for reply in s.get("pliant/plansec/d0/planner/plan", payload=json.dumps(request), timeout=float(sys.argv[2])):
        if reply.ok:
            plan = json.loads(reply.ok.payload.to_bytes())
            got.append(f"plan {plan['len']} {plan['report']['peak_velocity_rad_per_s'][1]:.4f}")
        else:
            got.append("error " + reply.err.payload.to_string())
    print(got[0] if got else "no reply")
"#;
        let run = |user: &str, timeout: &str| {
            let o = std::process::Command::new(&py)
                .args(["-c", script])
                .arg(config(user))
                .arg(timeout)
                .current_dir(root())
                .output()
                .unwrap();
            assert!(o.status.success(), "python as {user}: {}", String::from_utf8_lossy(&o.stderr));
            String::from_utf8_lossy(&o.stdout).trim().to_string()
        };
        let answer = run("d0.planner-client", "30");
        assert_eq!(answer, "plan 6001 1.0663", "python as the planner client");
        assert_eq!(run("observer", "3"), "no reply", "python as the observer");
        eprintln!("python (eclipse-zenoh) as d0.planner-client: {answer}; as the observer: no reply");
    } else {
        eprintln!(
            "SKIPPED the Python client: `{py} -c \"import zenoh\"` failed (set PLIANT_PYTHON to a python with \
             `pip install eclipse-zenoh==1.10.2`; .ci/run installs it)"
        );
    }
    let _ = std::process::Command::new("kill").args(["-TERM", &planner.id().to_string()]).status();
    let status = planner.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(planner.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{err}");
    let planned = if has_zenoh { 2 } else { 1 };
    assert!(err.contains(&format!("planner: {planned} planned, 0 could not be planned, 0 malformed")), "{err}");
}
