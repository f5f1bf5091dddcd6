//! Kinesthetic teaching end to end, with real processes over zenoh on loopback: a real-time plant
//! node with the scripted hand (configs/teach/hand.csv), three agents, `pliant record`, `pliant
//! plan` on the take, `pliant run` learning the plan; the learned platform path against the
//! demonstrated one.

use super::support::{pliant, real_time_test, root, stderr, stdout, write};
use pliant_report::take::read_take;
use std::path::Path;
use std::process::{Child, Command, Stdio};

/// The robot's nodes; killed when dropped.
struct Robot {
    children: Vec<Child>,
    /// How `mode` and `record` join: `--connect` to the router, or the operator's config.
    client: Vec<String>,
}

impl Drop for Robot {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_pliant"))
        .args(args)
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// A router, the real-time plant with the hand and `fleet`'s three agents of configs/teach.toml.
fn robot(fleet: &str) -> Robot {
    robot_of(fleet, "configs/teach.toml", "configs/teach/hand.csv")
}

/// The same for any 3-joint config and hand path.
fn robot_of(fleet: &str, config: &str, hand: &str) -> Robot {
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let router = spawn(&["router", "--listen", &listen]);
    std::thread::sleep(std::time::Duration::from_millis(300));
    let node = |_: &str| vec!["--connect".to_string(), listen.clone(), "--insecure".into()];
    start(fleet, config, hand, vec![router], node, vec!["--connect".into(), listen.clone()])
}

/// The same robot authenticated as a lab deploys one (`pliant secure init` into `creds`: each
/// node with its certificate, listening on its own port), `mode` and `record` as its operator.
fn secure_robot(fleet: &str, creds: &Path) -> Robot {
    let nodes: Vec<String> = ["plant", "agent0", "agent1", "agent2"]
        .iter()
        .map(|n| format!("robot0.{n}=127.0.0.1:{}", free_port()))
        .collect();
    let o = pliant(&[
        "secure",
        "init",
        "--fleet",
        fleet,
        "--robot",
        "robot0=3",
        "--nodes",
        &nodes.join(","),
        "--out",
        creds.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let config = |user: &str| creds.join(user).join("zenoh.json5").display().to_string();
    let node = |user: &str| vec!["--zenoh-config".to_string(), config(&format!("robot0.{user}"))];
    let operator = vec!["--zenoh-config".to_string(), config("robot0.operator")];
    start(fleet, "configs/teach.toml", "configs/teach/hand.csv", Vec::new(), node, operator)
}

/// Starts the plant (real time, with the hand) and the three agents, each joining with
/// `node(its name)`; then holds the robot (as `client`) where it sagged to and lets it settle.
fn start(
    fleet: &str,
    config: &str,
    hand: &str,
    children: Vec<Child>,
    node: impl Fn(&str) -> Vec<String>,
    client: Vec<String>,
) -> Robot {
    let mut robot = Robot { children, client };
    let args = |head: &[&str], who: &str| -> Vec<String> {
        let mut a: Vec<String> = head.iter().map(|s| s.to_string()).collect();
        a.extend(["--fleet".to_string(), fleet.to_string()]);
        a.extend(node(who));
        a
    };
    let plant = args(&["plant", config, "--clock", "realtime", "--rt-priority", "0", "--hand", hand], "plant");
    robot.children.push(spawn(&plant.iter().map(String::as_str).collect::<Vec<_>>()));
    for j in ["0", "1", "2"] {
        let agent = args(&["agent", config, "--joint", j], &format!("agent{j}"));
        robot.children.push(spawn(&agent.iter().map(String::as_str).collect::<Vec<_>>()));
    }
    // Held where it sagged to since the plant started, and settled, before any take.
    let mut hold = vec!["mode", "hold", "--joints", "3", "--ramp-s", "0.2", "--fleet", fleet];
    hold.extend(robot.client.iter().map(String::as_str));
    let o = pliant(&hold);
    assert!(o.status.success(), "pliant mode hold failed:\n{}\n{}", stdout(&o), stderr(&o));
    std::thread::sleep(std::time::Duration::from_secs(2));
    robot
}

/// Records a take of configs/teach.toml's robot in `mode` for 13 s; returns the summary.
fn record(robot: &Robot, fleet: &str, out: &Path, mode: &str) -> serde_json::Value {
    record_of(robot, fleet, "configs/teach.toml", "13", out, mode)
}

fn record_of(robot: &Robot, fleet: &str, config: &str, seconds: &str, out: &Path, mode: &str) -> serde_json::Value {
    let mut args = vec![
        "record",
        "--config",
        config,
        "--out",
        out.to_str().unwrap(),
        "--seconds",
        seconds,
        "--agent-mode",
        mode,
        "--quiet",
        "--fleet",
        fleet,
    ];
    args.extend(robot.client.iter().map(String::as_str));
    let mut o = pliant(&args);
    // States travel to the recorder as droppable telemetry (a watcher must never hold the control
    // loop back), and on a loaded 2-core machine a few are dropped now and then; the recorder then
    // rightly refuses the take as not whole (the row assembler's giving up is tested in
    // `shared/report/src/take.rs`). Here what is checked is the hand's force, so such a take is
    // recorded once more, said, and a second loss fails the test.
    if !o.status.success() && stderr(&o).contains("the take lost samples on their way to the recorder") {
        eprintln!("record: the take lost samples (retrying once):\n{}", stderr(&o));
        o = pliant(&args);
    }
    assert!(o.status.success(), "pliant record failed:\n{}\n{}", stdout(&o), stderr(&o));
    serde_json::from_str(&stdout(&o)).unwrap()
}

/// Records a 13 s take with `record --wait-start`, started by `take start` once the recorder
/// waits; a `mark` published meanwhile with the observer's credential (which may not) is dropped
/// by access control, and `take` says that no recorder acknowledged it. Returns the summary.
fn record_on_start(robot: &Robot, fleet: &str, out: &Path, creds: &Path) -> serde_json::Value {
    use std::io::BufRead;
    let mut args = vec!["record", "--config", "configs/teach.toml", "--out", out.to_str().unwrap()];
    args.extend(["--seconds", "13", "--wait-start", "--quiet", "--fleet", fleet]);
    args.extend(robot.client.iter().map(String::as_str));
    // The operator's config listens nowhere (it links to the plant): the recorder listens, so
    // that `take` (another peer) can link to it.
    args.extend(["--listen", "quic/127.0.0.1:0"]);
    let mut recorder = Command::new(env!("CARGO_BIN_EXE_pliant"))
        .args(&args)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = std::io::BufReader::new(recorder.stderr.take().unwrap()).lines();
    let mut seen = String::new();
    for line in err.by_ref() {
        let line = line.unwrap();
        seen.push_str(&line);
        seen.push('\n');
        if line.contains("waiting for a `start`") {
            break;
        }
    }
    assert!(seen.contains("waiting for a `start`"), "the recorder never waited:\n{seen}");
    let rest = std::thread::spawn(move || err.map_while(Result::ok).collect::<Vec<_>>().join("\n"));
    let operator: Vec<&str> = robot.client.iter().map(String::as_str).collect();
    let mut start = vec!["take", "start", "--fleet", fleet];
    start.extend(&operator);
    let o = pliant(&start);
    assert!(o.status.success(), "take start failed:\n{}", stderr(&o));
    assert!(
        stdout(&o).contains(&format!("take start acknowledged by the recorder of {}", out.display())),
        "{}",
        stdout(&o)
    );
    let observer = creds.join("observer/zenoh.json5");
    let o =
        pliant(&["take", "mark", "--segment", "stiff", "--fleet", fleet, "--zenoh-config", observer.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no recorder acknowledged `mark` within 5 s") && stderr(&o).contains("access control"),
        "{}",
        stderr(&o)
    );
    let output = recorder.wait_with_output().unwrap();
    let rest = rest.join().unwrap();
    assert!(output.status.success(), "pliant record failed:\n{seen}{rest}");
    serde_json::from_slice(&output.stdout).unwrap()
}

fn numbers(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

#[test]
fn a_scripted_hand_teaches_the_delta_and_the_learned_motion_follows_the_demonstration() {
    real_time_test("a_scripted_hand_teaches_the_delta_and_the_learned_motion_follows_the_demonstration", || {
        // The robot as a lab deploys one: authenticated, each node with its own certificate, the
        // take recorded and controlled with the operator's.
        let dir = tempfile::tempdir().unwrap();
        let creds = dir.path().join("creds");
        let robot = secure_robot("teach-e2e", &creds);
        let take = dir.path().join("take.mcap");
        let summary = record_on_start(&robot, "teach-e2e", &take, &creds);
        drop(robot);
        eprintln!("{summary:#}");
        // Nothing lost between the agents and the recorder.
        assert!(numbers(&summary["missing_per_joint"]).iter().all(|&m| m == 0.0), "{summary}");
        assert_eq!(summary["ticks_without_row"], 0, "{summary}");
        // The hand's path: three motions cut at the two 0.9 s pauses between them, labelled alternately
        // from `soft` as configs/teach/make_hand.py writes them (the hand brought the platform to
        // the path's start before the take, and holds the last point until the take ends).
        let segments: Vec<&str> =
            summary["segments"].as_array().unwrap().iter().map(|s| s["segment"].as_str().unwrap()).collect();
        assert_eq!(segments, ["soft", "stiff", "soft"], "{summary}");
        // Teach mode is soft: the hand pulls with about half a newton.
        let hand_rms = summary["hand_force"]["rms_n"].as_f64().unwrap();
        assert!(hand_rms < 1.5, "teach-mode hand force {hand_rms} N rms");

        // The file: every channel with its schema, the robot named, idle ends trimmed.
        let t = read_take(&take, false).unwrap();
        assert!(t.complete && t.meta.robot_kind == "delta" && t.meta.robot_toml.contains("[robot.delta]"));
        let (a, b) = t.trim.unwrap();
        assert!(b - a > 6.0 && b - a < 10.0, "trim {a}..{b}");
        assert_eq!(t.rows.len() as f64, summary["rows_written"].as_f64().unwrap());

        // Plan the take, then learn the plan.
        let plan_dir = dir.path().join("plan");
        let o = pliant(&[
            "plan",
            take.to_str().unwrap(),
            "--config",
            "configs/teach.toml",
            "--out",
            plan_dir.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "pliant plan failed:\n{}\n{}", stdout(&o), stderr(&o));
        let planned: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        assert_eq!(planned["stiffness_source"], "annotations");
        // `plan --config` wrote the config that learns the plan beside it (`learn.toml`); here
        // learned for 100 trials instead of teach.toml's 40.
        let learn_config = std::path::PathBuf::from(planned["learn_config"].as_str().unwrap());
        assert_eq!(learn_config, plan_dir.join("learn.toml"));
        let generated = std::fs::read_to_string(&learn_config).unwrap();
        assert!(
            generated.contains("plan = \"plan.csv\"") && generated.contains("name = \"teach-plan\""),
            "{generated}"
        );
        // One line `key = value` set to `value`.
        let set = |text: &str, key: &str, value: &str| {
            let prefix = format!("{key} = ");
            assert!(text.lines().any(|l| l.starts_with(&prefix)), "no `{key}` in\n{text}");
            text.lines()
                .map(|l| if l.starts_with(&prefix) { format!("{prefix}{value}") } else { l.to_string() })
                .collect::<Vec<_>>()
                .join("\n")
        };
        let learn = set(&generated, "max_iterations", "100");
        let learn_toml = write(&plan_dir, "learn100.toml", &learn);
        let out = dir.path().join("learn");
        let o = pliant(&["run", &learn_toml, "--quiet", "--out", out.to_str().unwrap()]);
        assert!(o.status.success(), "pliant run failed:\n{}\n{}", stdout(&o), stderr(&o));

        // Its first 2 s learned on an authenticated lockstep fleet (`fleet up`'s default) as in
        // process: identification, then a trial, E(1) the same.
        let short = set(&set(&learn, "duration_s", "2.0"), "max_iterations", "1");
        let short_toml = write(&plan_dir, "short.toml", &short);
        let (a, b) = (dir.path().join("short-inproc"), dir.path().join("short-fleet"));
        let o = pliant(&["run", &short_toml, "--quiet", "--out", a.to_str().unwrap()]);
        assert!(o.status.success(), "pliant run failed:\n{}", stderr(&o));
        let o = pliant(&["fleet", "up", &short_toml, "--fleet", "teach-learn", "--out", b.to_str().unwrap()]);
        assert!(o.status.success(), "fleet up failed:\n{}", stderr(&o));
        let e = |dir: &Path| {
            let v: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
            v["cases"].as_array().unwrap().iter().map(super::support::e_of).collect::<Vec<_>>()
        };
        let (ea, eb) = (e(&a), e(&b));
        assert!(!ea.is_empty() && ea.iter().all(|c| c.len() == 1), "{ea:?}");
        for (x, y) in ea.iter().zip(&eb) {
            assert!((x[0] - y[0]).abs() <= 1e-9 * x[0], "E(1) in process {x:?}, on the fleet {y:?}");
        }

        // The learned platform path against the demonstrated one (the take's poses), sample by sample.
        let paths = std::fs::read_to_string(out.join("cases/R3/paths.csv")).unwrap();
        let mut lines = paths.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
        let range = t.trimmed();
        let t0 = t.rows[range.start].t_s;
        // The distance between two of the paths sample by sample over the trimmed take: `demo` (the
        // take's poses), `planned`, `first` and `last` (paths.csv). Its rms, its max and where the
        // max is (s into the trimmed take), and how many samples it covers.
        let point = |which: &str, k: usize, j: usize| -> Option<[f64; 3]> {
            if which == "demo" {
                return Some(t.pose_m[k]);
            }
            let r = rows.get(j)?;
            Some([r[col(&format!("{which}_x_m"))], r[col(&format!("{which}_y_m"))], r[col(&format!("{which}_z_m"))]])
        };
        let deviation = |a: &str, b: &str| {
            let mut errors = Vec::new();
            for k in range.clone() {
                let j = ((t.rows[k].t_s - t0) / 1e-3).round() as usize;
                let (Some(p), Some(q)) = (point(a, k, j), point(b, k, j)) else { continue };
                errors.push((((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt(), k));
            }
            let rms = (errors.iter().map(|e| e.0 * e.0).sum::<f64>() / errors.len() as f64).sqrt();
            let (max, at) = errors.iter().copied().fold((0.0, range.start), |m, e| if e.0 > m.0 { e } else { m });
            (rms, max, t.rows[at].t_s - t0, errors.len())
        };
        let (first_rms, first_max, _, n) = deviation("first", "demo");
        let (last_rms, last_max, last_at, _) = deviation("last", "demo");
        let (plan_rms, plan_max, plan_at, _) = deviation("planned", "demo");
        let (track_rms, track_max, track_at, _) = deviation("last", "planned");
        let report = format!(
            "over {n} samples (mm, max at s of the trimmed take): first trial to the demonstration rms {:.3} max {:.3}; \
             trial 100 to the demonstration rms {:.3} max {:.3} at {last_at:.3}; the plan to the demonstration rms \
             {:.3} max {:.3} at {plan_at:.3}; trial 100 to the plan rms {:.3} max {:.3} at {track_at:.3}",
            first_rms * 1e3,
            first_max * 1e3,
            last_rms * 1e3,
            last_max * 1e3,
            plan_rms * 1e3,
            plan_max * 1e3,
            track_rms * 1e3,
            track_max * 1e3,
        );
        eprintln!("learned path vs the demonstration {report}");
        assert!(n as f64 > 0.95 * range.len() as f64);
        // What learning promises, against what it was asked to follow: the plan, sample by sample
        // (here 0.11 mm rms, 0.24 mm max).
        assert!(track_rms < 0.3e-3 && track_max < 1.5e-3, "the learned path off its plan: {report}");
        // The plan through the take's poses (here 0.13 mm rms, 0.42 mm max). A tick the host delayed
        // during the recording leaves a bump of a few milliseconds in the demonstration that a smooth
        // plan does not follow, nor a soft robot: once 1.6 mm between the demonstration and trial 100
        // (0.22 mm rms), so the max is bounded looser here than the tracking is.
        assert!(plan_rms < 0.4e-3 && plan_max < 2.5e-3, "the plan off the demonstration: {report}");
        // The learned motion follows the demonstration.
        assert!(last_rms < 0.5e-3, "learned path off the demonstration: {report}");
        assert!(first_rms > 5.0 * last_rms, "learning did not close in: {first_rms} -> {last_rms} m rms");
    });
}

#[test]
fn the_hand_needs_several_times_the_force_when_the_agents_do_not_teach() {
    real_time_test("the_hand_needs_several_times_the_force_when_the_agents_do_not_teach", || {
        let dir = tempfile::tempdir().unwrap();
        let robot = robot("teach-track");
        let teach = record(&robot, "teach-track", &dir.path().join("teach.mcap"), "teach");
        // Back in track: the last command (hold's) is held, the anchor no longer follows.
        let o =
            pliant(&["mode", "track", "--joints", "3", "--fleet", "teach-track", &robot.client[0], &robot.client[1]]);
        assert!(o.status.success(), "pliant mode failed:\n{}\n{}", stdout(&o), stderr(&o));
        let track = record(&robot, "teach-track", &dir.path().join("track.mcap"), "track");
        let (soft, stiff) =
            (teach["hand_force"]["rms_n"].as_f64().unwrap(), track["hand_force"]["rms_n"].as_f64().unwrap());
        eprintln!("hand force rms: teach {soft:.3} N, track {stiff:.3} N ({:.1}x)", stiff / soft);
        assert!(stiff > 4.0 * soft, "teach {soft} N vs track {stiff} N");
    });
}

#[test]
fn a_chain_is_taught_by_its_tip_with_a_fraction_of_the_force_it_takes_in_track() {
    real_time_test("a_chain_is_taught_by_its_tip_with_a_fraction_of_the_force_it_takes_in_track", || {
        let dir = tempfile::tempdir().unwrap();
        let (config, hand) = ("configs/exp2-3dof.toml", "configs/teach/hand-chain.csv");
        let robot = robot_of("teach-chain", config, hand);
        let teach = record_of(&robot, "teach-chain", config, "9", &dir.path().join("teach.mcap"), "teach");
        let o =
            pliant(&["mode", "track", "--joints", "3", "--fleet", "teach-chain", &robot.client[0], &robot.client[1]]);
        assert!(o.status.success(), "{}", stderr(&o));
        let track = record_of(&robot, "teach-chain", config, "9", &dir.path().join("track.mcap"), "track");
        assert!(numbers(&teach["missing_per_joint"]).iter().all(|&m| m == 0.0), "{teach}");
        // Two motions around a pause.
        let segments: Vec<&str> =
            teach["segments"].as_array().unwrap().iter().map(|s| s["segment"].as_str().unwrap()).collect();
        assert_eq!(segments, ["soft", "stiff"], "{teach}");
        let (soft, stiff) =
            (teach["hand_force"]["rms_n"].as_f64().unwrap(), track["hand_force"]["rms_n"].as_f64().unwrap());
        eprintln!("chain, hand force rms: teach {soft:.3} N, track {stiff:.3} N ({:.1}x)", stiff / soft);
        assert!(soft < 2.5 && stiff > 4.0 * soft, "teach {soft} N vs track {stiff} N");
        // The take's pose is the chain's tip, in its plane.
        let t = read_take(&dir.path().join("teach.mcap"), false).unwrap();
        assert_eq!(t.meta.robot_kind, "chain");
        assert!(t.pose_m.iter().all(|p| p[2] == 0.0 && (p[0].hypot(p[1]) - 0.27).abs() < 0.27));
    });
}

/// A synthetic take of the qbDelta (configs/teach.toml's robot): `moving_s` of motion between
/// 1 s rests; `fk` maps the joints to the recorded pose.
fn synthetic_take(path: &Path, moving_s: f64, kind: &str, fk: pliant_report::take::ForwardKinematics) {
    synthetic_take_losing(path, moving_s, kind, fk, 0..0);
}

/// [`synthetic_take`] whose ticks `lost` never reached the recorder.
fn synthetic_take_losing(
    path: &Path,
    moving_s: f64,
    kind: &str,
    fk: pliant_report::take::ForwardKinematics,
    lost: std::ops::Range<u64>,
) {
    use pliant_report::take::{TakeMeta, TakeRow, TakeSettings, TakeWriter};
    let geometry = pliant_model::delta::DeltaGeometry::qb_delta();
    let meta = TakeMeta {
        robot_file: "configs/teach.toml".into(),
        robot_toml: std::fs::read_to_string(root().join("configs/teach.toml")).unwrap(),
        robot_kind: kind.into(),
        geometry: serde_json::to_value(geometry).unwrap(),
        joints: 3,
        dt_s: 1e-3,
        fleet: "local".into(),
        robot: "robot0".into(),
        settings: TakeSettings::default(),
        pliant_version: "test".into(),
    };
    let mut w = TakeWriter::create(path, meta, fk).unwrap();
    let total = ((2.0 + moving_s) * 1000.0) as u64;
    for k in (0..total).filter(|k| !lost.contains(k)) {
        let t = k as f64 * 1e-3;
        let u = ((t - 1.0) / moving_s).clamp(0.0, 1.0);
        let q: Vec<f64> = [0.98, 0.75, 0.41].iter().map(|q0| q0 + 0.3 * u).collect();
        w.push(TakeRow {
            seq: k,
            t_s: t,
            qd_rad_per_s: vec![0.0; 3],
            r_rad: q.clone(),
            d_rad: vec![0.0; 3],
            q_rad: q,
            hand: None,
        })
        .unwrap();
    }
    w.finish().unwrap();
}

fn delta_fk() -> pliant_report::take::ForwardKinematics {
    let g = pliant_model::delta::DeltaGeometry::qb_delta();
    Box::new(move |q| g.forward([q[0], q[1], q[2]]).ok())
}

/// `pliant plan` on `take`: fails, saying `expected`, and writes nothing.
fn plan_refuses(take: &Path, extra: &[&str], expected: &str) {
    let out = take.with_extension("plan");
    let mut args = vec!["plan", take.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend(extra);
    let o = pliant(&args);
    let err = stderr(&o);
    assert!(!o.status.success(), "planned {}:\n{}", take.display(), stdout(&o));
    let name = take.file_name().unwrap().to_str().unwrap();
    assert!(err.contains(name) && err.contains(expected), "{}: expected `{expected}`:\n{err}", take.display());
    assert!(!out.exists(), "{} was written", out.display());
}

#[test]
fn bad_takes_are_clear_errors_naming_the_file_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.mcap");
    synthetic_take(&good, 3.0, "delta", delta_fk());
    let bytes = std::fs::read(&good).unwrap();
    // Damaged: a byte flipped inside a chunk.
    let mut flipped = bytes.clone();
    let middle = flipped.len() / 2;
    flipped[middle] ^= 0xff;
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, flipped).unwrap();
    plan_refuses(&damaged, &[], "error: take `");
    // Cut short (a crash): refused without --recover, planned with it.
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).unwrap();
    plan_refuses(&cut, &[], "--recover");
    let recovered = dir.path().join("recovered");
    let o = pliant(&["plan", cut.to_str().unwrap(), "--recover", "--out", recovered.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Another robot: a geometry other than the take's.
    let qbdelta = std::fs::read_to_string(root().join("configs/robots/qbdelta.toml")).unwrap();
    let other = write(dir.path(), "other.toml", &qbdelta.replace("upper_arm_m = 0.090", "upper_arm_m = 0.100"));
    plan_refuses(&good, &["--robot", &other], "recorded on another robot");
    // Samples lost on the way to the recorder (40 ticks in the middle of the motion).
    let gappy = dir.path().join("gappy.mcap");
    synthetic_take_losing(&gappy, 3.0, "delta", delta_fk(), 2000..2040);
    plan_refuses(
        &gappy,
        &[],
        "40 samples of its motion are missing (1 gap in `seq`, the longest 40 ticks after t = 1.999 s)",
    );
    // Too little motion.
    let short = dir.path().join("short.mcap");
    synthetic_take(&short, 0.05, "delta", delta_fk());
    plan_refuses(&short, &[], "samples of motion");
    // A path the robot cannot reach: the poses 0.4 m off to the side.
    let far = dir.path().join("far.mcap");
    let g = pliant_model::delta::DeltaGeometry::qb_delta();
    synthetic_take(
        &far,
        3.0,
        "delta",
        Box::new(move |q| g.forward([q[0], q[1], q[2]]).ok().map(|p| [p[0] + 0.4, p[1], p[2]])),
    );
    plan_refuses(&far, &[], "far.mcap");
    // A chain's take.
    let chain = dir.path().join("chain.mcap");
    synthetic_take(&chain, 3.0, "chain", delta_fk());
    plan_refuses(&chain, &[], "plans Delta robots");
    // Not a take at all: a CSV named .mcap, an empty file.
    let junk = write(dir.path(), "junk.mcap", "t_s,x_m,y_m,z_m\n0,0,0,-0.15\n");
    plan_refuses(Path::new(&junk), &[], "not an MCAP file");
}
