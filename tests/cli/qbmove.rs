//! The qbmove stack with no hardware: learner -> agents -> plant node's qbmove driver -> a
//! pseudo-terminal -> emulated firmware (`pliant plant --serve-qbmove`) -> the simulator's physics.

use super::fleet::{summary, FleetUp};
use super::support::{e_of, pliant, real_time_admission, real_time_test, root, stderr, stdout, write, HostSteal};
use std::io::BufRead as _;
use std::path::Path;

/// `pliant plant CONFIG --serve-qbmove LINK`, up once it printed its line.
struct EmulatedBus {
    child: Option<std::process::Child>,
}

/// A test that fails before `stop` leaves no emulator behind.
impl Drop for EmulatedBus {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl EmulatedBus {
    fn start(config: &str, link: &Path) -> Self {
        Self::start_with(config, link, &[])
    }

    fn start_with(config: &str, link: &Path, extra: &[&str]) -> Self {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pliant"))
            .args(["plant", config, "--serve-qbmove", link.to_str().unwrap()])
            .args(extra)
            .current_dir(root())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        std::io::BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        assert!(line.starts_with("qbmove emulator:"), "{line}");
        Self { child: Some(child) }
    }

    /// Stops it (SIGTERM) and returns its report.
    fn stop(mut self) -> String {
        let child = self.child.take().unwrap();
        let pid = nix::unistd::Pid::from_raw(child.id() as i32);
        nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM).unwrap();
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stderr).into_owned()
    }
}

/// A fleet file in `dir` of one robot `arm` on `config` (in `dir`), its plant on the bus at `link`.
fn bus_fleet(dir: &Path, config: &str, link: &Path) -> String {
    let text =
        format!("[[robots]]\nname = \"arm\"\nconfig = \"{config}\"\nactuator = \"qbmove:{},ids=1\"\n", link.display());
    write(dir, "bus.toml", &text)
}

/// A fleet file in `dir` of one robot `arm` on `config` whose single joint's agent drives the
/// device with id 1 on the bus at `link` itself (no plant node).
fn device_fleet(dir: &Path, config: &str, link: &Path) -> String {
    let text = format!(
        "[[robots]]\nname = \"arm\"\nconfig = \"{config}\"\njoint_actuators = [\"qbmove:{},id=1\"]\n",
        link.display()
    );
    write(dir, "devices.toml", &text)
}

/// Experiment 1's learning (no impact phase) with `iterations` trials per case, in `dir`.
fn exp1_learning(dir: &Path, iterations: usize) -> String {
    let text = std::fs::read_to_string(root().join("configs/exp1.toml")).unwrap();
    let text = text[..text.find("[impact]").unwrap()].replacen(
        "max_iterations = 100",
        &format!("max_iterations = {iterations}"),
        1,
    );
    write(dir, "exp1.toml", &text)
}

#[test]
fn experiment_1_learned_through_an_emulated_qbmove_bus_converges_like_the_simulated_plant() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = exp1_learning(dir.path(), 8);
    let link = dir.path().join("bus");
    let fleet_bus = bus_fleet(dir.path(), "exp1.toml", &link);
    let fleet_sim = write(dir.path(), "sim.toml", "[[robots]]\nname = \"arm\"\nconfig = \"exp1.toml\"\n");
    let emulator = EmulatedBus::start(&cfg, &link);
    // Both runs share one output folder: the bus run's state folder must not be replayed into
    // the simulated one (the actuator is part of its fingerprint).
    let out = dir.path().join("out");
    let o = pliant(&["fleet", "up", &fleet_bus, "--fleet", "qbbus", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    assert!(stdout(&o).contains(" 0 incomplete trials re-run"), "{}", stdout(&o));
    let report = emulator.stop();
    assert!(report.contains("device 1: motors off"), "the fleet's stop switched the motors off: {report}");
    assert!(report.contains(" 0 bad checksums"), "{report}");
    let sa = summary(&out.join("arm"));
    let o = pliant(&["fleet", "up", &fleet_sim, "--fleet", "qbsim", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    assert!(stderr(&o).contains("written by another experiment"), "{}", stderr(&o));
    assert!(stdout(&o).contains("0 trials replayed"), "{}", stdout(&o));
    let sb = summary(&out.join("arm"));
    for (x, y) in sa["cases"].as_array().unwrap().iter().zip(sb["cases"].as_array().unwrap()) {
        let (bus, sim) = (e_of(x), e_of(y));
        assert_eq!(bus.len(), 8);
        let (last_bus, last_sim) = (bus[7], sim[7]);
        // It learns: E falls by 2x or more over 8 trials (R = 5 learns slowest), and ends within
        // 1.5x of the simulated plant's E (the bus starts each trial settled at rest, the
        // simulator exactly at its start; motor references are quantised to wire ticks).
        assert!(last_bus < 0.5 * bus[0], "{}: E {bus:?}", x["name"]);
        assert!(last_bus < 1.5 * last_sim && last_sim < 1.5 * last_bus, "{}: bus {bus:?} sim {sim:?}", x["name"]);
        assert_eq!(x["deflection_limited_ticks"], 0, "the driver's limits did not bite");
    }
    // The same devices driven by the joint's own agent (no plant node), on a fresh emulator:
    // the same core code in the same order (read, law, command, step), so the same E, bit for
    // bit (a lockstep bus waits long enough for a reply that a loaded machine cannot turn a late
    // one into a stale reading and a re-run trial).
    let emulator = EmulatedBus::start(&cfg, &link);
    let fleet_devices = device_fleet(dir.path(), "exp1.toml", &link);
    let out_devices = dir.path().join("out-devices");
    let o = pliant(&["fleet", "up", &fleet_devices, "--fleet", "qbdev", "--out", out_devices.to_str().unwrap()]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    assert!(stderr(&o).contains("(1 learners, 0 plants, 1 agents)"), "{}", stderr(&o));
    assert!(stdout(&o).contains(" 0 incomplete trials re-run"), "{}", stdout(&o));
    let report = emulator.stop();
    assert!(report.contains("device 1: motors off") && report.contains(" 0 bad checksums"), "{report}");
    let sd = summary(&out_devices.join("arm"));
    for (x, y) in sd["cases"].as_array().unwrap().iter().zip(sa["cases"].as_array().unwrap()) {
        let (dev, bus) = (e_of(x), e_of(y));
        assert_eq!(dev, bus, "{}: agents with their own devices vs the bus plant node", x["name"]);
    }
}

#[test]
fn a_real_time_fleet_learns_through_an_emulated_bus_with_wire_pacing() {
    real_time_test("a_real_time_fleet_learns_through_an_emulated_bus_with_wire_pacing", || {
        let dir = tempfile::tempdir().unwrap();
        let text = std::fs::read_to_string(root().join("configs/fleets/chain1.toml")).unwrap();
        // What this checks is learning through a paced bus; how many commands come late is the
        // machine's (asserted reported, not bounded, below; the admission as `real_time_admission`).
        let text = text.replacen("max_iterations = 10", "max_iterations = 3", 1) + &real_time_admission();
        let cfg = write(dir.path(), "chain1.toml", &text);
        let link = dir.path().join("bus");
        let fleet = bus_fleet(dir.path(), "chain1.toml", &link);
        let emulator = EmulatedBus::start_with(&cfg, &link, &["--clock", "realtime", "--wire-pacing"]);
        let out = dir.path().join("out");
        let steal = HostSteal::start();
        let o =
            pliant(&["fleet", "up", &fleet, "--fleet", "qbrt", "--clock", "realtime", "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}\n{}\n{}", steal.since(), stdout(&o), stderr(&o));
        let report = emulator.stop();
        assert!(report.contains("device 1: motors off"), "{report}");
        let s = summary(&out.join("arm"));
        let case = &s["cases"][0];
        let e = e_of(case);
        assert_eq!(e.len(), 3);
        assert!(e[2] < e[0], "learns in real time: {e:?}");
        // How many came late depends on the machine's load (docs/hardware.md, "Measured", gives a measured run).
        assert!(case["late_commands"].is_number() && case["deadline_misses"].is_number());
    });
}

#[test]
fn an_emergency_stop_switches_the_motors_off_and_stops_the_fleet() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = exp1_learning(dir.path(), 50);
    let link = dir.path().join("bus");
    let fleet = bus_fleet(dir.path(), "exp1.toml", &link);
    let emulator = EmulatedBus::start(&cfg, &link);
    let out = dir.path().join("out");
    let mut up = FleetUp::start(&[&fleet, "--fleet", "qbstop", "--out", out.to_str().unwrap()]);
    assert!(up.wait_trials(2));
    let o = pliant(&["estop", "--fleet", "qbstop", "--robot", "arm"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("emergency stop acknowledged by arm.plant: motors off"), "{}", stdout(&o));
    let o = up.finish();
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("stopped by an emergency stop: stopping the fleet, restarting nothing"), "{err}");
    assert!(!err.contains("restarting it"), "nothing restarted: {err}");
    let report = emulator.stop();
    assert!(report.contains("device 1: motors off"), "{report}");
}

#[test]
fn an_emergency_stop_switches_off_the_device_of_an_agent_that_drives_it() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = exp1_learning(dir.path(), 50);
    let link = dir.path().join("bus");
    let fleet = device_fleet(dir.path(), "exp1.toml", &link);
    let emulator = EmulatedBus::start(&cfg, &link);
    let out = dir.path().join("out");
    let mut up = FleetUp::start(&[&fleet, "--fleet", "qbdevstop", "--out", out.to_str().unwrap()]);
    assert!(up.wait_trials(2));
    let o = pliant(&["estop", "--fleet", "qbdevstop", "--robot", "arm"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("emergency stop acknowledged by arm.agent0: motors off"), "{}", stdout(&o));
    let o = up.finish();
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("arm agent 0 stopped by an emergency stop: stopping the fleet, restarting nothing"), "{err}");
    assert!(!err.contains("restarting it"), "nothing restarted: {err}");
    let report = emulator.stop();
    assert!(report.contains("device 1: motors off"), "{report}");
}

#[test]
fn scan_lists_the_emulated_devices_and_bad_actuator_lines_are_refused_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("bus");
    let emulator = EmulatedBus::start("configs/exp2-3dof.toml", &link);
    let o = pliant(&["qbmove", "scan", link.to_str().unwrap(), "--max-id", "6"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let ids: Vec<u64> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [1, 2, 3]);
    assert!(stdout(&o).contains("\"max_stiffness_ticks\":3000"));
    emulator.stop();
    for (line, says) in [
        ("qbmove:/dev/null,ids=1,2", "2 ids for the 3 joints"),
        ("qbmove:/dev/null,ids=1,2,2", "listed twice"),
        ("serial:/dev/null", "expected `sim` or `qbmove:"),
    ] {
        let fleet = write(
            dir.path(),
            "f.toml",
            &format!(
                "[[robots]]\nname = \"arm\"\nconfig = \"{}\"\nactuator = \"{line}\"\n",
                root().join("configs/exp2-3dof.toml").display()
            ),
        );
        let o = pliant(&["fleet", "up", &fleet, "--fleet", "qbbad", "--out", dir.path().join("o").to_str().unwrap()]);
        assert!(!o.status.success());
        let err = stderr(&o);
        assert!(err.contains("robots[0].actuator") && err.contains(says), "{line}: {err}");
    }
    // Lockstep on a port that is not a pseudo-terminal is refused (hardware does not wait), by
    // `fleet up` before anything starts, and by the plant node itself.
    let fleet = write(
        dir.path(),
        "f.toml",
        &format!(
            "[[robots]]\nname = \"arm\"\nconfig = \"{}\"\nactuator = \"qbmove:/dev/null,ids=1\"\n",
            root().join("configs/exp1.toml").display()
        ),
    );
    let o = pliant(&["fleet", "up", &fleet, "--fleet", "qbbad", "--out", dir.path().join("o").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("not a pseudo-terminal") && !stderr(&o).contains("starting 1 robots"),
        "{}",
        stderr(&o)
    );
    let o = pliant(&["plant", "configs/exp1.toml", "--actuator", "qbmove:/dev/null,ids=1", "--insecure"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("not a pseudo-terminal"), "{}", stderr(&o));
    // Agents that drive their own devices: one device per agent, one per joint, never beside a
    // plant node's bus; refused before anything starts.
    let exp2 = root().join("configs/exp2-3dof.toml");
    for (lines, says) in [
        ("joint_actuators = [\"qbmove:/dev/null,id=1\"]", "1 devices for the 3 joints"),
        ("joint_actuators = [\"qbmove:/dev/null,ids=1,2\", \"qbmove:/dev/a,id=3\", \"qbmove:/dev/b,id=4\"]", "[0]"),
        (
            "joint_actuators = [\"plant\", \"qbmove:/dev/a,id=3\", \"qbmove:/dev/b,id=4\"]",
            "[0] `plant`: expected `qbmove:PORT,id=N`",
        ),
        ("actuator = \"qbmove:/dev/null,ids=1,2,3\"\njoint_actuators = [\"qbmove:/dev/null,id=1\"]", "not both"),
    ] {
        let fleet = write(
            dir.path(),
            "f.toml",
            &format!("[[robots]]\nname = \"arm\"\nconfig = \"{}\"\n{lines}\n", exp2.display()),
        );
        let o = pliant(&["fleet", "up", &fleet, "--fleet", "qbbad", "--out", dir.path().join("o").to_str().unwrap()]);
        assert!(!o.status.success());
        let err = stderr(&o);
        assert!(err.contains("robots[0].joint_actuators") && err.contains(says), "{lines}: {err}");
    }
    let o = pliant(&["agent", "configs/exp1.toml", "--joint", "0", "--actuator", "qbmove:/dev/null,ids=1,2"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("an agent drives one device"), "{}", stderr(&o));
    let o = pliant(&[
        "agent",
        "configs/exp1.toml",
        "--joint",
        "0",
        "--actuator",
        "qbmove:/dev/null,id=1",
        "--clock",
        "lockstep",
        "--insecure",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("not a pseudo-terminal"), "{}", stderr(&o));
}

/// A device that is not on the bus: the plant node's setup is wrong, and no restart can fix it.
/// The plant exits with code 78 and `fleet up` stops at once with its error, restarting nothing.
#[test]
fn a_device_that_is_not_on_the_bus_stops_the_fleet_at_once_with_its_error() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = exp1_learning(dir.path(), 3);
    let link = dir.path().join("bus");
    // The emulator serves id 1; the fleet asks for id 7.
    let emulator = EmulatedBus::start(&cfg, &link);
    let text =
        format!("[[robots]]\nname = \"arm\"\nconfig = \"exp1.toml\"\nactuator = \"qbmove:{},ids=7\"\n", link.display());
    let fleet = write(dir.path(), "bus.toml", &text);
    let started = std::time::Instant::now();
    let o = pliant(&["fleet", "up", &fleet, "--fleet", "qbmissing", "--out", dir.path().join("o").to_str().unwrap()]);
    let took = started.elapsed();
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("arm plant failed with an error a restart cannot fix"), "{err}");
    assert!(err.contains("(exit status: 78)") && err.contains("device 7"), "{err}");
    assert!(!err.contains("restarting it"), "{err}");
    assert!(took < std::time::Duration::from_secs(30), "took {took:?}");
    drop(emulator);
}

/// A real-time plant times its bus before the first trial (300 ticks of its I/O, motors off)
/// and refuses a period the bus cannot hold, naming both figures and the period it can: here
/// three devices paced on the wire at 2 kHz.
#[test]
fn a_real_time_bus_too_slow_for_its_period_is_refused_at_start_up_naming_both_figures() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("configs/exp2-3dof.toml")).unwrap();
    let text =
        text.replacen("period_s = 0.001", "period_s = 0.0005", 1).replacen("duration_s = 20.0", "duration_s = 2.0", 1);
    let cfg = write(dir.path(), "fast3.toml", &text);
    let link = dir.path().join("bus");
    let emulator = EmulatedBus::start_with(&cfg, &link, &["--clock", "realtime", "--wire-pacing"]);
    let fleet = write(
        dir.path(),
        "bus3.toml",
        &format!(
            "[[robots]]\nname = \"arm\"\nconfig = \"fast3.toml\"\nactuator = \"qbmove:{},ids=1,2,3\"\n",
            link.display()
        ),
    );
    let started = std::time::Instant::now();
    let o = pliant(&[
        "fleet",
        "up",
        &fleet,
        "--fleet",
        "qbslow",
        "--clock",
        "realtime",
        "--out",
        dir.path().join("o").to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("arm plant failed with an error a restart cannot fix"), "{err}");
    assert!(err.contains("the bus of 3 devices on") && err.contains("of the 0.50 ms period"), "{err}");
    let at = err.find("set [timing] period_s >= ").unwrap() + "set [timing] period_s >= ".len();
    let suggested: f64 = err[at..].split(|c: char| c != '.' && !c.is_ascii_digit()).next().unwrap().parse().unwrap();
    assert!(suggested > 0.0005, "suggests {suggested} s");
    eprintln!("{}", err.lines().find(|l| l.contains("the bus of 3 devices")).unwrap_or_default());
    assert!(!err.contains("restarting it"), "{err}");
    assert!(started.elapsed() < std::time::Duration::from_secs(30), "took {:?}", started.elapsed());
    drop(emulator);
}
