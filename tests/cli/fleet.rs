//! The fleet over zenoh: real processes (learner, plant, one agent per joint) and real zenoh
//! sessions on loopback, started by `pliant fleet up`.

use super::support::{e_of, pliant, real_time_admission, real_time_test, root, stderr, stdout, write, HostSteal};

/// A shipped config with fewer trials, written to `dir`.
pub fn short_config(dir: &std::path::Path, name: &str, iterations: usize) -> String {
    let text = std::fs::read_to_string(root().join("configs").join(name)).unwrap();
    let text = text.replacen("max_iterations = 100", &format!("max_iterations = {iterations}"), 1);
    write(dir, name, &text)
}

/// [`short_config`] on the simulator's own joint model (`model = "true"`): learning starts at
/// once, without the identification trials (one hold of each case and a step per joint), for
/// tests of the fleet's machinery (kills, restarts, status, stops) rather than of identification,
/// which `fleet_matches_in_process` checks over the fleet.
pub fn machinery_config(dir: &std::path::Path, name: &str, iterations: usize) -> String {
    let path = short_config(dir, name, iterations);
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("model = \"identified\""), "{name} does not identify");
    std::fs::write(&path, text.replacen("model = \"identified\"", "model = \"true\"", 1)).unwrap();
    path
}

pub fn summary(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// Files in a learner's state folder whose name contains `kind` ("-trial" or "-ident").
fn stored_files(state: &std::path::Path, kind: &str) -> usize {
    std::fs::read_dir(state)
        .map(|d| d.filter(|f| f.as_ref().is_ok_and(|f| f.file_name().to_string_lossy().contains(kind))).count())
        .unwrap_or(0)
}

/// Runs `config` in process and over a lockstep fleet and checks that E(k) agree to 1e-9.
fn fleet_matches_in_process(name: &str, iterations: usize) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path(), name, iterations);
    let (a, b) = (dir.path().join("inproc"), dir.path().join("fleet"));
    let o = pliant(&["run", &cfg, "--quiet", "--out", a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // A fleet name per config: two of these tests may run at once, and a name is one fleet's.
    let fleet = format!("test-{}", name.trim_end_matches(".toml"));
    let o = pliant(&["fleet", "up", &cfg, "--fleet", &fleet, "--out", b.to_str().unwrap()]);
    assert!(o.status.success(), "fleet up failed:\n{}\n{}", stdout(&o), stderr(&o));
    // A planned stop is quiet: no agent takes it for a lost plant, no node logs an error.
    let err = stderr(&o);
    assert!(!err.contains("went away") && !err.contains("ERROR") && !err.contains("WARN"), "{err}");
    let (sa, sb) = (summary(&a), summary(&b));
    let (ca, cb) = (sa["cases"].as_array().unwrap(), sb["cases"].as_array().unwrap());
    assert_eq!(ca.len(), cb.len());
    for (x, y) in ca.iter().zip(cb) {
        let (ex, ey) = (e_of(x), e_of(y));
        assert_eq!(ex.len(), iterations);
        assert_eq!(ex.len(), ey.len());
        for (k, (p, q)) in ex.iter().zip(&ey).enumerate() {
            assert!((p - q).abs() <= 1e-9, "{name} {}: E({}) in process {p:e}, fleet {q:e}", x["name"], k + 1);
        }
        assert_eq!(x["E_true"], y["E_true"]);
    }
    // The impact phase is not distributed, and the fleet's summary says so.
    if !sa["impact"].as_array().unwrap().is_empty() {
        assert_eq!(sa["impact_ran_on"], "in-process simulator");
        assert_eq!(sb["impact_ran_on"], "the learner's own simulator, not the fleet");
    }
    // Identification ran over the fleet too: two hold trials and one step per joint, per case.
    let joints = ca[0]["joints"].as_array().unwrap().len();
    assert_eq!(stored_files(&dir.path().join("fleet.state"), "-ident"), ca.len() * (joints + 2));
    assert_eq!(stored_files(&dir.path().join("fleet.state"), "-trial"), ca.len() * iterations);
}

#[test]
fn lockstep_fleet_reproduces_experiment_1() {
    fleet_matches_in_process("exp1.toml", 3);
}

/// Trials are named uniquely from a watcher's view (issue 24): over an Experiment 1 fleet (its
/// three cases, each identified then learned), an observer that joins with the fleet's credential
/// sees every announcement on `.../trial` and every trial record of the run log once per
/// (case, phase, trial) (a re-announced trial keeps its name and carries a new `attempt`), and
/// every case's identification trials carry the case's name.
#[test]
fn a_watcher_sees_each_trial_of_an_experiment_1_fleet_named_once() {
    use zenoh::Wait;
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path(), "exp1.toml", 3);
    let (out, log) = (dir.path().join("fleet"), dir.path().join("run.mcap"));
    let up =
        FleetUp::start(&[&cfg, "--fleet", "names", "--out", out.to_str().unwrap(), "--log", log.to_str().unwrap()]);
    let session = super::observer::observer("names");
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let sink = seen.clone();
    let _sub = session
        .declare_subscriber("pliant/names/*/trial")
        .callback(move |sample| {
            let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
            let key = (
                v["case"].as_str().unwrap().to_string(),
                v["phase"].as_str().unwrap().to_string(),
                v["trial"].as_u64().unwrap(),
            );
            sink.lock().unwrap().push((key, v["attempt"].as_u64().unwrap_or(0)));
        })
        .wait()
        .unwrap();
    let o = up.finish();
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let cases: Vec<String> =
        summary(&out)["cases"].as_array().unwrap().iter().map(|c| c["name"].as_str().unwrap().to_string()).collect();
    assert_eq!(cases.len(), 3);
    let seen = seen.lock().unwrap().clone();
    let mut names = std::collections::BTreeSet::new();
    for (key, attempt) in &seen {
        assert!(cases.contains(&key.0), "announcement {key:?} names no case of the run");
        assert!(names.insert((key.clone(), *attempt)), "{key:?} attempt {attempt} announced twice");
    }
    let unique: std::collections::BTreeSet<_> = seen.iter().map(|(k, _)| k.clone()).collect();
    // Joined before the second case began: its and the third case's every trial was seen.
    for case in &cases[1..] {
        for (phase, n) in [("identification", 3), ("learning", 3)] {
            for trial in 1..=n {
                assert!(unique.contains(&(case.clone(), phase.to_string(), trial)), "{case} {phase} {trial} not seen");
            }
        }
    }
    // The run log: each trial once, identification under its case's name.
    let contents = pliant_report::read_run_log(&log).unwrap();
    let mut logged = std::collections::BTreeSet::new();
    for m in contents.messages.iter().filter(|m| m.topic == "pliant/trial") {
        let key = (
            m.json["case"].as_str().unwrap().to_string(),
            m.json["kind"].as_str().unwrap().to_string(),
            m.json["trial"].as_u64().unwrap(),
        );
        assert!(cases.contains(&key.0), "logged trial {key:?} names no case");
        assert!(logged.insert(key.clone()), "trial {key:?} logged twice");
    }
    assert_eq!(logged.len(), 3 * 6, "{logged:?}");
    eprintln!(
        "{} announcements seen ({} distinct trials), {} trials logged, every one named once",
        seen.len(),
        unique.len(),
        logged.len()
    );
}

#[test]
fn lockstep_fleet_reproduces_the_3_joint_chain() {
    fleet_matches_in_process("exp2-3dof.toml", 2);
}

/// `pliant fleet up ARGS` with its stderr read line by line: `wait_trials(n)` blocks until the
/// learners have reported `n` learning trials (their `learner: <case> trial <k>: E = ...` lines),
/// an event rather than a poll; `finish()` waits for the exit and returns the whole output.
/// Dropped before `finish` (a test that failed, or one `real_time_test` found inconclusive), it
/// stops the fleet: nothing runs on beside the next test.
pub struct FleetUp {
    child: std::process::Child,
    lines: std::sync::mpsc::Receiver<String>,
    reader: Option<std::thread::JoinHandle<String>>,
    trials: usize,
}

impl Drop for FleetUp {
    fn drop(&mut self) {
        super::support::stop_fleet_up(&mut self.child);
    }
}

impl FleetUp {
    pub fn start(args: &[&str]) -> Self {
        use std::io::BufRead;
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pliant"))
            .args(["fleet", "up"])
            .args(args)
            .current_dir(root())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = child.stderr.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        let reader = std::thread::spawn(move || {
            let mut all = String::new();
            for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
                all.push_str(&line);
                all.push('\n');
                let _ = tx.send(line);
            }
            all
        });
        Self { child, lines, reader: Some(reader), trials: 0 }
    }

    /// Blocks until `n` learning trials have been reported in all (generous timeout: the whole
    /// suite runs in parallel on 2 cores); false if the fleet ended or timed out first.
    pub fn wait_trials(&mut self, n: usize) -> bool {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
        while self.trials < n {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.starts_with("learner: ") && line.contains(" trial ") && line.contains(": E = ") => {
                    self.trials += 1;
                }
                Ok(_) => {}
                Err(_) => return false,
            }
        }
        true
    }

    pub fn finish(mut self) -> std::process::Output {
        use std::io::Read;
        let mut stdout = Vec::new();
        if let Some(mut pipe) = self.child.stdout.take() {
            pipe.read_to_end(&mut stdout).unwrap();
        }
        let status = self.child.wait().unwrap();
        let stderr = self.reader.take().map(|r| r.join().unwrap()).unwrap_or_default();
        std::process::Output { status, stdout, stderr: stderr.into_bytes() }
    }
}

/// The children of process `pid` (every thread's `/proc/<pid>/task/<tid>/children`) with their
/// command lines (arguments joined by spaces).
fn children_of(pid: u32) -> Vec<(u32, String)> {
    let mut out = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).into_iter().flatten().flatten() {
        let Ok(list) = std::fs::read_to_string(task.path().join("children")) else { continue };
        for child in list.split_whitespace().filter_map(|c| c.parse::<u32>().ok()) {
            let cmdline = std::fs::read(format!("/proc/{child}/cmdline")).unwrap_or_default();
            let args: Vec<String> = cmdline
                .split(|b| *b == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).into())
                .collect();
            out.push((child, args.join(" ")));
        }
    }
    out
}

/// What a test does to one node of a running fleet.
#[derive(Clone, Copy)]
enum Disturb {
    /// SIGKILL: the node dies (the supervisor restarts it).
    Kill,
    /// SIGSTOP for this long, then SIGCONT: the node freezes (a swapping laptop, a starved
    /// process) and its links outlive their zenoh lease, then it carries on where it was.
    Freeze(std::time::Duration),
}

/// Starts `pliant fleet up` on `cfg`, disturbs its node whose command line contains `pattern`
/// (one of this fleet up's own children, by pid) once the learners have reported `after` learning
/// trials, and returns the supervisor's output.
fn fleet_up_disturbing(
    cfg: &str,
    fleet: &str,
    out: &std::path::Path,
    pattern: &str,
    after: usize,
    disturb: Disturb,
) -> std::process::Output {
    let mut up = FleetUp::start(&[cfg, "--fleet", fleet, "--out", out.to_str().unwrap()]);
    assert!(up.wait_trials(after), "the fleet did not get to trial {after}");
    let nodes = children_of(up.child.id());
    let matching: Vec<u32> = nodes.iter().filter(|(_, cmd)| cmd.contains(pattern)).map(|(pid, _)| *pid).collect();
    assert_eq!(matching.len(), 1, "`{pattern}` among fleet up's nodes: {nodes:?}");
    let pid = matching[0].to_string();
    let signal = |sig: &str| {
        let sent = std::process::Command::new("kill").args([sig, &pid]).status().unwrap();
        assert!(sent.success(), "could not send {sig} to {pid}");
    };
    match disturb {
        Disturb::Kill => signal("-KILL"),
        Disturb::Freeze(d) => {
            signal("-STOP");
            std::thread::sleep(d);
            signal("-CONT");
        }
    }
    up.finish()
}

/// Disturbs the node whose command line is `<which> <cfg> --fleet <fleet> ...` once learning
/// runs, and checks that the fleet finished with E(k) still the in-process one. Returns the
/// supervisor's stderr (every node's log lines).
fn disturb_node_mid_run(which: &str, extra: &str, fleet: &str, disturb: Disturb) -> String {
    let dir = tempfile::tempdir().unwrap();
    let cfg = machinery_config(dir.path(), "exp1.toml", 4);
    let (a, b) = (dir.path().join("inproc"), dir.path().join("fleet"));
    let o = pliant(&["run", &cfg, "--quiet", "--out", a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let pattern = format!("{which} {cfg} --fleet {fleet} --robot robot0{extra}");
    let o = fleet_up_disturbing(&cfg, fleet, &b, &pattern, 1, disturb);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    // Nothing was learned from a broken trial: E(k) is the in-process one.
    let (sa, sb) = (summary(&a), summary(&b));
    for (x, y) in sa["cases"].as_array().unwrap().iter().zip(sb["cases"].as_array().unwrap()) {
        assert_eq!(e_of(x), e_of(y));
    }
    stderr(&o)
}

/// Kills the node (see [`disturb_node_mid_run`]) and checks that the supervisor restarted it.
fn kill_node_mid_run(which: &str, extra: &str, fleet: &str) -> String {
    let err = disturb_node_mid_run(which, extra, fleet, Disturb::Kill);
    assert!(
        err.contains(&format!("{which}{} exited", extra.replace(" --joint", ""))) && err.contains("restarting"),
        "{err}"
    );
    err
}

/// Freezes the node for 3 s, past its links' 2 s lease (see [`disturb_node_mid_run`]): its
/// robot-mates drop it, the trial it was in is run again, and once it thaws it rejoins by itself
/// (nothing restarted it).
fn freeze_node_mid_run(which: &str, extra: &str, fleet: &str) -> String {
    let err = disturb_node_mid_run(which, extra, fleet, Disturb::Freeze(std::time::Duration::from_secs(3)));
    assert!(err.contains("went away during the trial"), "the freeze was not noticed: {err}");
    assert!(!err.contains("restarting"), "nothing restarted: {err}");
    err
}

#[test]
fn an_agent_killed_mid_trial_is_restarted_and_the_trial_rerun() {
    let _ = kill_node_mid_run("agent", " --joint 0", "killagent");
}

#[test]
fn a_restarted_plant_is_waited_for_and_the_trial_rerun() {
    let err = kill_node_mid_run("plant", "", "killplant");
    // The agent noticed (the plant's liveliness token went) and waited.
    assert!(err.contains("the plant went away: waiting for it"), "{err}");
}

#[test]
fn a_plant_frozen_past_its_lease_rejoins_and_the_trial_is_rerun() {
    let err = freeze_node_mid_run("plant", "", "freezeplant");
    assert!(err.contains("the plant went away: waiting for it"), "{err}");
}

#[test]
fn an_agent_frozen_past_its_lease_rejoins_and_the_trial_is_rerun() {
    let _ = freeze_node_mid_run("agent", " --joint 0", "freezeagent");
}

#[test]
fn a_killed_learner_resumes_from_its_state_with_identical_results() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = short_config(dir.path(), "exp1.toml", 4);
    let (a, b) = (dir.path().join("inproc"), dir.path().join("fleet"));
    let o = pliant(&["run", &cfg, "--quiet", "--out", a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Kill the learner once it has run some trials (2 of the 12).
    let o = fleet_up_disturbing(&cfg, "resume", &b, &format!("learner {cfg} --fleet resume"), 2, Disturb::Kill);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("learner killed") && err.contains("trials replayed"), "{err}");
    let (sa, sb) = (summary(&a), summary(&b));
    for (x, y) in sa["cases"].as_array().unwrap().iter().zip(sb["cases"].as_array().unwrap()) {
        assert_eq!(e_of(x), e_of(y));
        assert_eq!(x["rolled_back"], y["rolled_back"]);
    }
    // Stored state proves itself (issue 31): one flipped bit of a stored trial's q is found, the
    // file kept aside, the trial run again, and the results are still the in-process ones.
    let stored = dir.path().join("fleet.state/case0-trial2.bin");
    let mut bytes = std::fs::read(&stored).unwrap();
    bytes[8 + 64 + 8 * 100] ^= 0x01;
    std::fs::write(&stored, &bytes).unwrap();
    let o = pliant(&["fleet", "up", &cfg, "--fleet", "resume", "--out", b.to_str().unwrap()]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("case0-trial2.bin was damaged (its checksum does not match its contents)"), "{err}");
    assert_eq!(std::fs::read(dir.path().join("fleet.state/case0-trial2.bin.damaged")).unwrap(), bytes);
    let sb = summary(&b);
    for (x, y) in sa["cases"].as_array().unwrap().iter().zip(sb["cases"].as_array().unwrap()) {
        assert_eq!(e_of(x), e_of(y));
    }
}

#[test]
fn a_real_time_fleet_converges_and_counts_late_commands() {
    real_time_test("a_real_time_fleet_converges_and_counts_late_commands", || {
        let dir = tempfile::tempdir().unwrap();
        let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
        // Learning on the simulator's own joint model (no identification trials first).
        let text = text
            .split("[[cases]]\nr = 3.0")
            .next()
            .unwrap()
            .replacen("max_iterations = 100", "max_iterations = 6", 1)
            .replacen("model = \"identified\"", "model = \"true\"", 1)
            + &real_time_admission();
        let cfg = write(dir.path(), "rt.toml", &text);
        let out = dir.path().join("fleet");
        let steal = HostSteal::start();
        let o = pliant(&["fleet", "up", &cfg, "--clock", "realtime", "--fleet", "rt", "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}\n{}\n{}", steal.since(), stdout(&o), stderr(&o));
        let s = summary(&out);
        let case = &s["cases"][0];
        let e = e_of(case);
        assert_eq!(e.len(), 6);
        assert!(e[5] < 0.5 * e[0], "real-time learning did not halve E: {e:?}");
        for key in ["late_commands", "deadline_misses", "tick_lateness_p99_us", "tick_lateness_max_us"] {
            assert!(case[key].is_number(), "{key} missing");
        }
        assert!(case["tick_lateness_max_us"].as_f64().unwrap() > 0.0);
    });
}

#[test]
fn eight_robots_learn_concurrently_in_one_fleet() {
    let dir = tempfile::tempdir().unwrap();
    for n in 1..=3 {
        let text = std::fs::read_to_string(root().join(format!("configs/fleets/chain{n}.toml"))).unwrap();
        // Two 1 s learning trials per robot on the simulator's own model (the demo identifies
        // each joint first and runs ten of 4 s): the fleet's scale is the point, 33 processes on
        // this machine; identification over a fleet is tested with one robot.
        let text = text
            .replacen("max_iterations = 10", "max_iterations = 2", 1)
            .replacen("duration_s = 4.0", "duration_s = 1.0", 1)
            .replacen("model = \"identified\"", "model = \"true\"", 1);
        assert!(
            text.contains("duration_s = 1.0")
                && text.contains("max_iterations = 2")
                && text.contains("model = \"true\""),
            "chain{n}.toml changed"
        );
        write(dir.path(), &format!("chain{n}.toml"), &text);
    }
    let fleet = std::fs::read_to_string(root().join("configs/fleets/fleet8.toml")).unwrap();
    let cfg = write(dir.path(), "fleet8.toml", &fleet);
    let out = dir.path().join("out");
    let o = pliant(&["fleet", "up", &cfg, "--fleet", "eight", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    assert!(stderr(&o).contains("8 robots") && stderr(&o).contains("17 agents"), "{}", stderr(&o));
    for robot in ["c1-a", "c1-b", "c2-a", "c2-b", "c2-c", "c3-a", "c3-b", "c3-c"] {
        let s = summary(&out.join(robot));
        let e = e_of(&s["cases"][0]);
        assert_eq!(e.len(), 2, "{robot}");
        assert!(e[1] < e[0], "{robot}: E did not fall: {e:?}");
    }
    // Each robot is a mesh of its own nodes: a node of the largest robot (learner, plant, three
    // agents) links to its 4 robot-mates and `fleet up`'s watch, never to the other robots' 28
    // nodes (one mesh of the whole fleet starved nodes past their lease on 2 cores).
    let err = stderr(&o);
    let peers: u32 = err
        .lines()
        .find_map(|l| l.split(" peers linked to one node").next().filter(|_| l.contains(" peers linked to one node")))
        .and_then(|head| head.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no peer count in: {err}"));
    assert!(!err.contains("restarting it"), "a node restarted (its old and new runs would both count): {err}");
    assert!((1..=5).contains(&peers), "a node linked to {peers} peers: the robots are not apart");
}

#[test]
fn fleet_status_finds_a_running_fleet_and_lists_its_nodes_and_progress() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = machinery_config(dir.path(), "exp1.toml", 40);
    let out = dir.path().join("fleet");
    let mut up = FleetUp::start(&[&cfg, "--fleet", "status-test", "--out", out.to_str().unwrap()]);
    assert!(up.wait_trials(2), "the fleet did not get to its second trial");
    // No --connect: the running fleet's endpoints are found on this machine.
    let o = pliant(&["fleet", "status", "--fleet", "status-test"]);
    let text = stdout(&o);
    let e = pliant(&["fleet", "endpoints", "--fleet", "status-test"]);
    let endpoints: serde_json::Value = serde_json::from_slice(&e.stdout).unwrap();
    let _ = std::process::Command::new("kill").args(["-INT", &up.child.id().to_string()]).status();
    let stopped = up.finish();
    // Ctrl-C stops every node gently: nothing is killed for overstaying its grace period.
    assert!(!stderr(&stopped).contains("did not stop within"), "{}", stderr(&stopped));
    assert!(o.status.success(), "{text}\n{}", stderr(&o));
    assert!(text.contains("fleet `status-test`: 1 robots, 3 live nodes"), "{text}");
    assert!(text.contains("robot0: live joint 0, learner, plant"), "{text}");
    assert!(text.contains("learner: case `R=1`, trial "), "{text}");
    assert!(endpoints["endpoints"][0].as_str().unwrap().starts_with("quic/127.0.0.1:"), "{endpoints}");
    assert!(endpoints["observer_config"].as_str().unwrap().ends_with("observer.json5"), "{endpoints}");
    // Stopped: the endpoints are gone, and status says there is no such fleet.
    let o = pliant(&["fleet", "status", "--fleet", "status-test"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no running fleet `status-test`"), "{}", stderr(&o));
    let o = pliant(&["fleet", "endpoints", "--fleet", "status-test"]);
    assert!(!o.status.success() && stderr(&o).contains("no running fleet `status-test`"), "{}", stderr(&o));
}

/// Command lines of live processes that contain `needle`.
fn processes_with(needle: &str) -> Vec<String> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        if !entry.file_name().to_string_lossy().bytes().all(|b| b.is_ascii_digit()) {
            continue;
        }
        let Ok(raw) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let line = String::from_utf8_lossy(&raw).replace('\0', " ");
        if line.contains(needle) {
            found.push(line);
        }
    }
    found
}

#[test]
fn a_killed_fleet_up_leaves_no_orphan() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = machinery_config(dir.path(), "exp1.toml", 40);
    let out = dir.path().join("fleet");
    let mut up = FleetUp::start(&[&cfg, "--fleet", "orphans", "--out", out.to_str().unwrap()]);
    assert!(up.wait_trials(1), "the fleet did not get to its first trial");
    let nodes = processes_with("--fleet orphans");
    // fleet up itself, the learner, the plant and one agent.
    assert!(nodes.len() >= 4, "{nodes:#?}");
    up.child.kill().unwrap();
    up.child.wait().unwrap();
    // (Not `finish`: the output pipes stay open as long as any child lives.)
    std::thread::sleep(std::time::Duration::from_secs(2));
    let left = processes_with("--fleet orphans");
    assert!(left.is_empty(), "left behind 2 s after SIGKILL of fleet up: {left:#?}");
    // The endpoints file it could not remove is recognised as stale.
    let o = pliant(&["fleet", "status", "--fleet", "orphans"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("no running fleet `orphans`") && stderr(&o).contains("which is gone"),
        "{}",
        stderr(&o)
    );
}

/// A fleet config with `[learning] warm_start` learns each case cold and warm over the fleet,
/// with the same E(k) as in process.
#[test]
fn a_warm_started_fleet_learns_cold_and_warm_as_in_process() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("exp1-ff.json");
    let o = pliant(&["train-ff", "--out", model.to_str().unwrap(), "configs/exp1.toml"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    let text = text[..text.find("[impact]").unwrap()].replacen(
        "max_iterations = 100",
        "max_iterations = 3\nwarm_start = \"exp1-ff.json\"",
        1,
    );
    // Each keeps what it learned in a robot state folder of its own.
    let with_state =
        |state: &str| text.replacen("[learning]\n", &format!("[learning]\nrobot_state = \"{state}\"\n"), 1);
    let cfg = write(dir.path(), "warm.toml", &with_state("state-inproc"));
    let cfg_fleet = write(dir.path(), "warm-fleet.toml", &with_state("state-fleet"));
    let (a, b) = (dir.path().join("inproc"), dir.path().join("fleet"));
    let o = pliant(&["run", &cfg, "--quiet", "--out", a.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = pliant(&["fleet", "up", &cfg_fleet, "--fleet", "warm", "--out", b.to_str().unwrap()]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains("started the feedforward model in"), "{}", stdout(&o));
    let (sa, sb) = (summary(&a), summary(&b));
    for (x, y) in sa["cases"].as_array().unwrap().iter().zip(sb["cases"].as_array().unwrap()) {
        assert_eq!(x["warm_start"], y["warm_start"], "{}", x["name"]);
        assert_eq!(e_of(x), e_of(y));
        let w = &x["warm_start"];
        assert!(w["E1_warm"].as_f64().unwrap() < 0.5 * w["E1_cold"].as_f64().unwrap(), "{w}");
    }
    // The same trials, the same model kept.
    let kept = |state: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.path().join(state).join("feedforward-model.json")).unwrap()).unwrap()
    };
    assert_eq!(kept("state-inproc")["joints"], kept("state-fleet")["joints"]);
}
