//! A failure stops fast, says why, and leaves nothing behind: a serial port that is not there,
//! an emergency stop of a simulated real-time fleet, and the run-time folder (the nodes' keys)
//! on every way out of `fleet up`.

use super::fleet::machinery_config;
use super::support::{real_time_admission, real_time_test, root, stderr, write, HostSteal};
use std::io::BufRead as _;
use std::path::Path;
use std::time::{Duration, Instant};

/// `pliant ARGS` with `XDG_RUNTIME_DIR` set to `run` (where `fleet up` keeps its run-time folder
/// and endpoints file).
fn pliant_in(run: &Path, args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_pliant"))
        .args(args)
        .current_dir(root())
        .env("XDG_RUNTIME_DIR", run)
        .output()
        .unwrap()
}

/// A running `fleet up`, stopped (SIGINT, then waited for) if dropped still running: a test
/// that fails midway leaves no fleet beside the next.
struct Running(std::process::Child);

impl std::ops::Deref for Running {
    type Target = std::process::Child;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl std::ops::DerefMut for Running {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.0
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        super::support::stop_fleet_up(&mut self.0);
    }
}

/// `fleet up ARGS` in `run`, its stderr forwarded line by line.
fn fleet_up_in(run: &Path, args: &[&str]) -> (Running, std::sync::mpsc::Receiver<String>) {
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pliant"))
        .args(["fleet", "up"])
        .args(args)
        .current_dir(root())
        .env("XDG_RUNTIME_DIR", run)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let err = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(err).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    (Running(child), rx)
}

/// Waits for a line containing `needle`; all lines read so far.
fn wait_line(rx: &std::sync::mpsc::Receiver<String>, needle: &str, seen: &mut String) -> bool {
    let deadline = Instant::now() + Duration::from_secs(120);
    while let Ok(line) = rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        seen.push_str(&line);
        seen.push('\n');
        if line.contains(needle) {
            return true;
        }
    }
    false
}

/// The run-time folders of fleet `fleet` under `run` (`pliant/<fleet>-<pid>`).
fn run_dirs(run: &Path, fleet: &str) -> Vec<String> {
    let Ok(d) = std::fs::read_dir(run.join("pliant")) else { return vec![] };
    d.flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&format!("{fleet}-")))
        .collect()
}

#[test]
fn a_serial_port_that_is_not_there_fails_before_any_node_starts() {
    let dir = tempfile::tempdir().unwrap();
    let fleet = write(
        dir.path(),
        "f.toml",
        &format!(
            "[[robots]]\nname = \"arm\"\nconfig = \"{}\"\nactuator = \"qbmove:/dev/ttyPLIANT-NOT-THERE,ids=1\"\n",
            root().join("configs/exp1.toml").display()
        ),
    );
    let started = Instant::now();
    let o = pliant_in(dir.path(), &["fleet", "up", &fleet, "--fleet", "noport", "--clock", "realtime"]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("robot `arm`: serial port /dev/ttyPLIANT-NOT-THERE does not exist"), "{err}");
    assert!(!err.contains("starting 1 robots") && !err.contains("restarting"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(20), "took {:?}", started.elapsed());
    assert!(run_dirs(dir.path(), "noport").is_empty());
}

#[test]
fn an_emergency_stop_stops_a_simulated_real_time_fleet_and_leaves_no_keys() {
    real_time_test("an_emergency_stop_stops_a_simulated_real_time_fleet_and_leaves_no_keys", || {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        std::fs::create_dir(&run).unwrap();
        let cfg = machinery_config(dir.path(), "exp1.toml", 40);
        let text = std::fs::read_to_string(&cfg).unwrap() + &real_time_admission();
        std::fs::write(&cfg, text).unwrap();
        let out = dir.path().join("out");
        let steal = HostSteal::start();
        let (mut child, lines) =
            fleet_up_in(&run, &[&cfg, "--fleet", "simstop", "--clock", "realtime", "--out", out.to_str().unwrap()]);
        let mut seen = String::new();
        assert!(wait_line(&lines, ": E = ", &mut seen), "no first trial ({}):\n{seen}", steal.since());
        // While it runs, the run-time folder holds the nodes' private keys.
        let dirs = run_dirs(&run, "simstop");
        assert_eq!(dirs.len(), 1, "{dirs:?}");
        let keys = std::fs::read_dir(run.join("pliant").join(&dirs[0])).unwrap().count();
        assert!(keys > 0);
        // One `fleet up` per name: a second is refused, naming the running one.
        let o = pliant_in(
            &run,
            &["fleet", "up", &cfg, "--fleet", "simstop", "--out", dir.path().join("o2").to_str().unwrap()],
        );
        assert!(!o.status.success());
        let err = stderr(&o);
        assert!(
            err.contains("fleet `simstop`: already running (fleet up pid ") && err.contains(&child.id().to_string()),
            "{err}"
        );
        assert!(!err.contains("starting"), "{err}");
        // The robot's operator (what `mode`, `record`, `take` and `estop` join a fleet of this
        // machine as) may ask the agents for modes: they answer (`track` changes nothing; refused
        // while a trial runs), access control drops nothing.
        let o = pliant_in(&run, &["mode", "track", "--joints", "1", "--fleet", "simstop"]);
        let replies: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or_default();
        assert_eq!(replies[0]["joint"], 0, "{}", stderr(&o));
        let o = pliant_in(&run, &["estop", "--fleet", "simstop"]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(String::from_utf8_lossy(&o.stdout).contains("acknowledged by robot0.plant: motors off"), "{:?}", o);
        let sent = Instant::now();
        let status = child.wait().unwrap();
        let stopped_in = sent.elapsed();
        while let Ok(line) = lines.recv_timeout(Duration::from_secs(2)) {
            seen.push_str(&line);
            seen.push('\n');
        }
        assert!(!status.success(), "fleet up exited 0 after an emergency stop:\n{seen}");
        assert!(
            seen.contains("robot0 plant stopped by an emergency stop: stopping the fleet, restarting nothing"),
            "{seen}"
        );
        assert!(!seen.contains("restarting it"), "{seen}");
        assert!(stopped_in < Duration::from_secs(15), "stopped {stopped_in:?} after the stop");
        assert!(
            run_dirs(&run, "simstop").is_empty(),
            "the run-time folder (keys) is left: {:?}",
            run_dirs(&run, "simstop")
        );
        assert!(!run.join("pliant/simstop.json").exists(), "the endpoints file is left");
    });
}

#[test]
fn a_killed_fleet_ups_run_time_folder_is_removed_by_the_next_status() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir(&run).unwrap();
    let cfg = machinery_config(dir.path(), "exp1.toml", 40);
    let out = dir.path().join("out");
    let (mut child, lines) = fleet_up_in(&run, &[&cfg, "--fleet", "killed", "--out", out.to_str().unwrap()]);
    let mut seen = String::new();
    assert!(wait_line(&lines, ": E = ", &mut seen), "no first trial:\n{seen}");
    child.kill().unwrap();
    child.wait().unwrap();
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(run_dirs(&run, "killed").len(), 1, "SIGKILL leaves the folder (nothing can remove it then)");
    let o = pliant_in(&run, &["fleet", "status", "--fleet", "killed"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("left by a `fleet up` (pid"), "{}", stderr(&o));
    assert!(run_dirs(&run, "killed").is_empty(), "{:?}", run_dirs(&run, "killed"));
}

/// Trust on disk (issue 31): the fleets' folder and the files in it must be this user's alone.
/// A folder of ours with wide access is narrowed to 0700; an endpoints file others may write is
/// refused by `fleet status` and `estop` (never taken for a fleet); a folder of another user is
/// refused by every command (checked when the test runs as root, which can hand it to `nobody`);
/// an emergency stop that no plant acknowledges exits 1 and says so.
#[test]
fn the_fleets_folder_must_be_this_users_and_an_unacknowledged_stop_fails() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path();
    let folder = run.join("pliant");
    std::fs::create_dir(&folder).unwrap();
    std::fs::set_permissions(&folder, std::fs::Permissions::from_mode(0o777)).unwrap();
    let o = pliant_in(run, &["fleet", "status", "--fleet", "nothere"]);
    assert!(!o.status.success() && stderr(&o).contains("no running fleet `nothere`"), "{}", stderr(&o));
    assert_eq!(std::fs::metadata(&folder).unwrap().mode() & 0o777, 0o700, "narrowed");
    // A forged endpoints file: any other user could have written it.
    let forged = folder.join("forged.json");
    let pid = std::process::id();
    std::fs::write(&forged, format!(r#"{{"fleet": "forged", "pid": {pid}, "endpoints": ["tcp/127.0.0.1:9"]}}"#))
        .unwrap();
    std::fs::set_permissions(&forged, std::fs::Permissions::from_mode(0o666)).unwrap();
    for args in [&["fleet", "status", "--fleet", "forged"][..], &["estop", "--fleet", "forged"][..]] {
        let o = pliant_in(run, args);
        let err = stderr(&o);
        assert!(!o.status.success() && err.contains("forged.json") && err.contains("mode 666"), "{args:?}: {err}");
        assert!(!String::from_utf8_lossy(&o.stdout).contains("acknowledged"), "{args:?}");
    }
    // Another user's folder.
    let me = std::fs::metadata(&folder).unwrap().uid();
    if me == 0 {
        std::os::unix::fs::chown(&folder, Some(65534), None).unwrap();
        for args in
            [&["fleet", "status", "--fleet", "x"][..], &["fleet", "up", "configs/exp1.toml", "--fleet", "x"][..]]
        {
            let o = pliant_in(run, args);
            let err = stderr(&o);
            assert!(!o.status.success() && err.contains("belongs to uid 65534, not to this user"), "{args:?}: {err}");
        }
        std::os::unix::fs::chown(&folder, Some(0), None).unwrap();
    } else {
        eprintln!("SKIPPED the other user's folder: it needs root to hand a folder to another user");
    }
    // An emergency stop no node subscribes to (a bare zenoh peer, no robot): exit 1, saying so.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let peer = super::support::zenoh_peer(&endpoint);
    let o = pliant_in(run, &["estop", "--fleet", "lonely", "--connect", &endpoint]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("no node of `robot0` subscribed to pliant/lonely/robot0/estop within 5 s"), "{err}");
    assert!(!String::from_utf8_lossy(&o.stdout).contains("acknowledged by"), "{err}");
    // One that hears the stop but never acknowledges it (no motors switched off): exit 1 too.
    use zenoh::Wait;
    let _deaf = peer.declare_subscriber("pliant/lonely/robot0/estop").wait().unwrap();
    let o = pliant_in(run, &["estop", "--fleet", "lonely", "--connect", &endpoint]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("no plant or device agent of `robot0` acknowledged the emergency stop within 5 s"), "{err}");
    assert!(!String::from_utf8_lossy(&o.stdout).contains("acknowledged by"), "{err}");
}
