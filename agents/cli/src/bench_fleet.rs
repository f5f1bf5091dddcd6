//! `pliant bench --fleet`: the fleet's speed figures, measured in one run beside a plain zenoh
//! ping-pong between two processes (the floor of any per-tick exchange):
//!
//! - the agent path against the raw ping-pong (`pliant_fleet::pingpong`);
//! - lockstep: one simulated 1 ms tick of a robot across its processes (plant + one agent per
//!   joint, real OS processes and zenoh sessions on loopback), in round trips and as a real-time
//!   factor;
//! - real time at 1 kHz: tick-start lateness (jitter against the schedule) p50/p99/max, the loop
//!   period, deadline misses, late commands and state messages lost over one long trial;
//! - how many joints this machine holds at 1 kHz: 1, 2, 3... robots of the 3-joint chain at once.
//!
//! This process stands in for the learner: it pushes every joint's table (case 0's designed gains
//! and initial tables, held at their last value when the trial is longer than the config), waits
//! for the acknowledgements and the plants' liveliness, announces one trial on every robot, and
//! collects the plant logs while counting every state message the agents publish.

use anyhow::{bail, Context, Result};
use pliant_experiment::{hold_last, load, Experiment, TrialBench};
use pliant_fleet::actuators::Clock;
use pliant_fleet::learner::{deliver_tables, wait_alive};
use pliant_fleet::pingpong;
use pliant_fleet::supervisor::{socket_dir, stop_in_order, NodeProcess, Transport};
use pliant_msgs::{decode, Keys, PlantLog, State, Table, TrialStart};
use pliant_node::TrialRound;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

const FLEET: &str = "bench";

/// What one trial on a benchmarked fleet gave.
struct FleetTrial {
    /// One plant log per robot.
    plants: Vec<PlantLog>,
    /// Announcement to the last plant log, s.
    wall_s: f64,
    /// State messages received, per (robot, joint) key.
    states: HashMap<String, StateCount>,
    joints: usize,
    len: usize,
}

#[derive(Debug, Default, Clone, Copy)]
struct StateCount {
    received: u64,
    /// Ticks skipped between consecutive state messages of a joint.
    gaps: u64,
    last_seq: Option<u64>,
}

impl FleetTrial {
    fn states_lost(&self) -> u64 {
        let expected = (self.joints * self.len) as u64;
        let received: u64 = self.states.values().map(|c| c.received).sum();
        expected.saturating_sub(received)
    }
    fn gaps(&self) -> u64 {
        self.states.values().map(|c| c.gaps).sum()
    }
    fn misses(&self) -> u64 {
        self.plants.iter().map(|p| p.deadline_misses).sum()
    }
    fn late(&self) -> u64 {
        self.plants.iter().map(|p| p.late_commands).sum()
    }
    /// The worst robot's figure `f`.
    fn worst(&self, f: impl Fn(&PlantLog) -> f64) -> f64 {
        self.plants.iter().map(f).fold(0.0, f64::max)
    }
}

/// The benchmarked nodes, started by the fleet's launcher; stopped as `fleet up` stops them
/// (agents, then plants, each `SIGTERM` then a grace period) when dropped.
struct Nodes(Vec<NodeProcess>);

impl Drop for Nodes {
    fn drop(&mut self) {
        stop_in_order(&mut self.0);
    }
}

/// The locator a session bound for a port-0 listener.
fn bound_locator(session: &zenoh::Session) -> Result<String> {
    session.info().locators().wait().first().map(ToString::to_string).context("the session listens on nothing")
}

/// How a benchmarked fleet's nodes link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FleetLink {
    /// Insecure peers over this transport.
    Plain(Transport),
    /// As an authenticated fleet (one robot): a certificate per node, QUIC, access control; this
    /// process is the robot's learner.
    Authenticated,
}

/// Starts `robots` copies of the robot of `config` (plant + agents) with `clock`, runs one trial
/// of `len` ticks on all of them at once, and stops them.
fn fleet_trial(
    exe: &Path,
    config: &Path,
    e: &Experiment,
    robots: usize,
    clock: Clock,
    len: usize,
    link: FleetLink,
) -> Result<FleetTrial> {
    use pliant_fleet::secure::{user_name, FleetCredentials, Pki, RobotNodes, RunFiles, LOOPBACK_HOSTS};
    let err = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let n = e.dof();
    // In the user's own fleets' folder (0700), as `fleet up` keeps its files.
    pliant_fleet::supervisor::own_run_root(true)?;
    std::fs::create_dir_all(socket_dir(FLEET))?;
    let transport = match link {
        FleetLink::Plain(t) => t,
        FleetLink::Authenticated => Transport::Tcp,
    };
    let files = match link {
        FleetLink::Plain(_) => None,
        FleetLink::Authenticated => {
            if robots != 1 {
                bail!("an authenticated benchmark fleet has one robot");
            }
            let creds = FleetCredentials::generate(
                FLEET,
                &[RobotNodes { name: "r0".into(), joints: n, planner: false }],
                false,
            )?;
            let pki = Pki::generate(&creds, 1, |_| LOOPBACK_HOSTS.map(String::from).to_vec())?;
            let listen =
                |_: &pliant_fleet::secure::User| vec![pliant_fleet::supervisor::SECURE_LOOPBACK_ANY_PORT.to_string()];
            Some(RunFiles::write(&socket_dir(FLEET).join("mesh"), &creds, &pki, listen, &[])?)
        }
    };
    let session = match &files {
        None => zenoh::open(pingpong::config(Some(&transport.listen_endpoint(FLEET, "bench")), None)?),
        Some(f) => zenoh::open(
            zenoh::Config::from_file(f.client(&user_name("r0", "learner"))).map_err(|e| anyhow::anyhow!("{e}"))?,
        ),
    }
    .wait()
    .map_err(err)?;
    let endpoint = bound_locator(&session)?;
    // A node's own place on the bus: its config (authenticated) and where it listens.
    let place = |user: &str, node: &str| -> Vec<String> {
        match &files {
            None => vec!["--insecure".into(), "--listen".into(), transport.listen_endpoint(FLEET, node)],
            Some(f) => vec![
                "--zenoh-config".into(),
                f.client(user).display().to_string(),
                "--listen".into(),
                pliant_fleet::supervisor::SECURE_LOOPBACK_ANY_PORT.into(),
            ],
        }
    };
    let clock_arg = match clock {
        Clock::Lockstep => "lockstep",
        Clock::Realtime => "realtime",
    };
    let names: Vec<String> = (0..robots).map(|r| format!("r{r}")).collect();
    let mut procs = Nodes(Vec::new());
    for name in &names {
        let common = |sub: &str| -> Vec<String> {
            let mut a = vec![sub.to_string(), config.display().to_string()];
            a.extend(["--fleet", FLEET, "--robot", name, "--connect", &endpoint].map(String::from));
            a
        };
        let mut plant = common("plant");
        plant.extend(["--clock".into(), clock_arg.into()]);
        plant.extend(place(&user_name(name, "plant"), &format!("{name}-plant")));
        // (Reported, so the agents link to it at once, as `fleet up` does.)
        let plant = NodeProcess::start_reporting(exe, format!("{name} plant"), plant)?;
        let to_plant: Vec<String> = plant.locators.iter().flat_map(|l| ["--connect".to_string(), l.clone()]).collect();
        procs.0.push(plant);
        for i in 0..n {
            let mut agent = common("agent");
            agent.extend(["--joint".into(), i.to_string()]);
            agent.extend(place(&user_name(name, &format!("agent{i}")), &format!("{name}-agent{i}")));
            agent.extend(to_plant.iter().cloned());
            if clock == Clock::Realtime {
                agent.extend(["--rt-priority".into(), pliant_fleet::supervisor::AGENT_RT_PRIORITY.to_string()]);
            }
            procs.0.push(NodeProcess::start(exe, format!("{name} agent {i}"), agent)?);
        }
    }
    // Tables: case 0's designed gains and initial tables (true model), held to `len`.
    let start = TrialStart {
        trial: 1,
        case: e.cases.first().map_or_else(String::new, |c| c.name.clone()),
        phase: pliant_msgs::Phase::Learning,
        len: len as u64,
        dt_s: e.grid.dt_s,
        q0_rad: e.q0(),
        episode: 1,
        attempt: 0,
    };
    let design = TrialBench::new(e)?;
    let tables: Vec<Table> = (0..n)
        .map(|i| {
            let g = &design.gains()[i];
            let h = |v: &[f64]| hold_last(&v[..v.len().min(len)], len.saturating_sub(v.len()));
            Table::new(
                &start,
                h(&g.r0),
                h(&g.kp_on),
                h(&g.kd_on),
                h(&e.references[i].value),
                h(&e.references[i].rate),
                h(&design.stiffness()[i]),
            )
        })
        .collect();
    let keys: Vec<Keys> = names.iter().map(|r| Keys::new(FLEET, r)).collect::<Result<_, _>>()?;
    let any = Keys::any_robot(FLEET)?;
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    // 1. Tables out until every agent acknowledges; 2. every plant alive (the learner's steps).
    let rejects = pliant_fleet::bus::Rejects::default();

    for k in &keys {
        let acks = session.declare_subscriber(k.all_acks()).wait().map_err(err)?;
        let mut round = TrialRound::new(start.clone(), tables.clone());
        runtime.block_on(deliver_tables(&session, k, &acks, &mut round, &rejects))?;
    }
    for k in &keys {
        runtime.block_on(wait_alive(&session, &k.plant_alive(), Duration::from_secs(30)))?;
    }
    // 3. Count states, announce, collect the plant logs.
    let states: Arc<Mutex<HashMap<String, StateCount>>> = Arc::default();
    // (Not in lockstep: a watcher is one more process woken every tick, which a learner is not.)
    let _state_sub = if clock == Clock::Lockstep {
        None
    } else {
        let states = states.clone();
        session
            .declare_subscriber(any.all_states())
            .callback(move |s| {
                let Ok(st) = decode::<State>(&s.payload().to_bytes()) else { return };
                let mut map = states.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                let c = map.entry(s.key_expr().as_str().to_string()).or_default();
                c.received += 1;
                if let Some(last) = c.last_seq {
                    c.gaps += st.seq.saturating_sub(last + 1);
                }
                c.last_seq = Some(st.seq);
            })
            .wait()
            .map(Some)
            .map_err(err)?
    };
    let plant_logs = session.declare_subscriber(any.plant_log()).wait().map_err(err)?;
    std::thread::sleep(Duration::from_millis(300));
    let t0 = Instant::now();
    for k in &keys {
        runtime.block_on(pliant_fleet::bus::put(&session, &k.trial(), &start))?;
    }
    let mut plants: Vec<Option<PlantLog>> = vec![None; robots];
    let deadline = t0 + Duration::from_secs(30) + Duration::from_millis(5) * len as u32;
    let mut wall_s = 0.0;
    while plants.iter().any(Option::is_none) {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Some(s)) = plant_logs.recv_timeout(left) else {
            bail!("plant logs missing after {:.0} s", t0.elapsed().as_secs_f64());
        };
        let key = s.key_expr().as_str().to_string();
        let Some(r) = keys.iter().position(|k| key.starts_with(&format!("{}/", k.robot_prefix()))) else { continue };
        let log: PlantLog = decode(&s.payload().to_bytes()).context("a plant log")?;
        wall_s = t0.elapsed().as_secs_f64();
        plants[r] = Some(log);
    }
    std::thread::sleep(Duration::from_millis(500));
    drop(procs);
    let states = states.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
    Ok(FleetTrial { plants: plants.into_iter().flatten().collect(), wall_s, states, joints: robots * n, len })
}

/// Raw and agent round trips between `plant` (with `learner`, the same session outside an
/// authenticated bench) and a pong process started with `pong_config`.
fn round_trips(
    exe: &Path,
    configs: &Path,
    plant: &zenoh::Session,
    learner: &zenoh::Session,
    pong_config: Option<&Path>,
    rounds: usize,
) -> Result<(pingpong::RoundTrips, pingpong::RoundTrips)> {
    let endpoint = bound_locator(plant)?;
    let mut args = vec!["bench".into(), "--pong".into(), endpoint, "--configs".into(), configs.display().to_string()];
    if let Some(c) = pong_config {
        args.extend(["--pong-config".into(), c.display().to_string()]);
    }
    let mut pong = NodeProcess::start(exe, "pong", args)?;
    let result = pingpong::ping(plant, learner, rounds);
    pong.stop();
    Ok(result?)
}

/// CPU time stolen by the hypervisor so far, s (the `steal` column of `/proc/stat`, in USER_HZ =
/// 100 per second); None where it is not available.
fn steal_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let cpu = stat.lines().find(|l| l.starts_with("cpu "))?;
    let steal: f64 = cpu.split_whitespace().nth(8)?.parse().ok()?;
    Some(steal / 100.0)
}

/// `kernel.sched_rt_runtime_us` (-1: no RT throttling).
fn rt_runtime_us() -> Option<i64> {
    std::fs::read_to_string("/proc/sys/kernel/sched_rt_runtime_us").ok()?.trim().parse().ok()
}

fn row(what: &str, value: String, target: &str) {
    println!("  {what:<58} {value:>22}   {target}");
}

/// The links a round trip is measured over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Link {
    Tcp,
    Unix,
    /// QUIC (TLS 1.3) with a certificate per side, no access control.
    Quic,
    /// As an authenticated fleet: QUIC with a certificate per side and the fleet's access control.
    QuicAcl,
}

impl Link {
    const ALL: [Link; 4] = [Link::Tcp, Link::Unix, Link::Quic, Link::QuicAcl];

    fn name(self) -> &'static str {
        match self {
            Link::Tcp => "tcp",
            Link::Unix => "unix",
            Link::Quic => "quic (certificates, no access control)",
            Link::QuicAcl => "quic + access control (authenticated fleet)",
        }
    }

    /// Raw and agent round trips over this link.
    fn measure(
        self,
        exe: &Path,
        configs: &Path,
        rounds: usize,
    ) -> Result<(pingpong::RoundTrips, pingpong::RoundTrips)> {
        let err = |e: zenoh::Error| anyhow::anyhow!("{e}");
        match self {
            Link::Tcp | Link::Unix => {
                let transport = if self == Link::Tcp { Transport::Tcp } else { Transport::Unix };
                let listen = transport.listen_endpoint(FLEET, "ping");
                let session = zenoh::open(pingpong::config(Some(&listen), None)?).wait().map_err(err)?;
                round_trips(exe, configs, &session, &session, None, rounds)
            }
            Link::Quic | Link::QuicAcl => {
                let dir = socket_dir(FLEET).join(if self == Link::QuicAcl { "quic-acl" } else { "quic" });
                let bench = pingpong::AuthenticatedBench::write(&dir, self == Link::QuicAcl)?;
                let plant = zenoh::open(bench.config("plant")?).wait().map_err(err)?;
                let endpoint = bound_locator(&plant)?;
                let mut learner_config = bench.config("learner")?;
                learner_config.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).map_err(err)?;
                let learner = zenoh::open(learner_config).wait().map_err(err)?;
                round_trips(exe, configs, &plant, &learner, Some(&bench.pong_config()), rounds)
            }
        }
    }
}

/// The round trips over every [`Link`], `repeats` times in turn (so a noisy moment hits all of
/// them alike); prints each link's median p50 and p99 and the ratios, each computed within one
/// repeat and then the median taken. Returns raw TCP's median p50, µs.
fn round_trip_section(exe: &Path, configs: &Path, rounds: usize, repeats: usize) -> Result<f64> {
    println!("zenoh round trips between two processes ({rounds} each, {repeats} repeats in turn, medians):");
    // In the user's own fleets' folder (0700), as `fleet up` keeps its files.
    pliant_fleet::supervisor::own_run_root(true)?;
    std::fs::create_dir_all(socket_dir(FLEET))?;
    let mut runs: Vec<Vec<(pingpong::RoundTrips, pingpong::RoundTrips)>> = vec![Vec::new(); Link::ALL.len()];
    for _ in 0..repeats {
        for (k, link) in Link::ALL.iter().enumerate() {
            runs[k].push(link.measure(exe, configs, rounds)?);
        }
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let fmt2 = |p50: f64, p99: f64| format!("{p50:.1} / {p99:.1} us");
    let tcp = &runs[0];
    for (k, link) in Link::ALL.iter().enumerate() {
        let r = &runs[k];
        let t = link.name();
        let m = |f: &dyn Fn(&(pingpong::RoundTrips, pingpong::RoundTrips)) -> f64| median(r.iter().map(f).collect());
        row(&format!("{t}: raw zenoh, 64 B (p50 / p99)"), fmt2(m(&|x| x.0.p50_us), m(&|x| x.0.p99_us)), "");
        row(&format!("{t}: agent path, Sensor -> Motor (p50 / p99)"), fmt2(m(&|x| x.1.p50_us), m(&|x| x.1.p99_us)), "");
        row(
            &format!("{t}: agent / raw on this link (p50, p99)"),
            format!("{:.3}, {:.3}", m(&|x| x.1.p50_us / x.0.p50_us), m(&|x| x.1.p99_us / x.0.p99_us)),
            if matches!(link, Link::Tcp | Link::Unix) { "targets <= 1.10, <= 1.25" } else { "" },
        );
        if matches!(link, Link::Quic | Link::QuicAcl) {
            let against_tcp = |f: fn(&pingpong::RoundTrips) -> f64| {
                median(r.iter().zip(tcp).map(|(a, t)| f(&a.1) / f(&t.0)).collect())
            };
            row(
                &format!("{t}: agent path / raw tcp (p50, p99)"),
                format!("{:.3}, {:.3}", against_tcp(|x| x.p50_us), against_tcp(|x| x.p99_us)),
                if *link == Link::QuicAcl { "targets <= 1.10, <= 1.25" } else { "" },
            );
        }
    }
    Ok(median(tcp.iter().map(|x| x.0.p50_us).collect()))
}

/// The fleet figures (see the module docs). `seconds`: length of the real-time trial;
/// `round_trips_only`: stop after the round trips.
pub fn run(configs: &Path, quick: bool, seconds: f64, round_trips_only: bool) -> Result<()> {
    let exe = std::env::current_exe().context("locating the pliant binary")?;
    let cfg = |name: &str| -> Result<(PathBuf, Experiment)> {
        let p = configs.join(name);
        let e = load(&p).with_context(|| format!("loading {}", p.display()))?;
        Ok((p, e))
    };
    let rounds = if quick { 2_000 } else { 10_000 };
    println!("pliant bench --fleet (real processes, zenoh peers on loopback, one run)");

    let fmt3 = |p50: f64, p99: f64, max: f64| format!("{p50:.1} / {p99:.1} / {max:.0} us");
    let raw_tcp_p50 = round_trip_section(&exe, configs, rounds, if quick { 1 } else { 3 })?;
    if round_trips_only {
        let _ = std::fs::remove_dir_all(socket_dir(FLEET));
        return Ok(());
    }

    println!("lockstep: one simulated 1 ms tick across plant and agent processes:");
    for link in [FleetLink::Plain(Transport::Tcp), FleetLink::Plain(Transport::Unix), FleetLink::Authenticated] {
        let t = match link {
            FleetLink::Plain(transport) => format!("{transport:?}").to_lowercase(),
            FleetLink::Authenticated => "authenticated (quic + access control)".into(),
        };
        for name in ["exp1.toml", "exp2-3dof.toml"] {
            let (path, e) = cfg(name)?;
            let len = if quick { 2_000 } else { e.grid.len };
            let trial = fleet_trial(&exe, &path, &e, 1, Clock::Lockstep, len, link)?;
            let p = &trial.plants[0];
            let per_tick_us = trial.wall_s * 1e6 / len as f64;
            row(
                &format!("{t}, {} joints ({name}, {len} ticks): tick p50 / p99 / max", e.dof()),
                fmt3(p.tick_period_us[0], p.tick_period_us[1], p.tick_period_us[2]),
                "",
            );
            row(
                &format!("{t}, {} joints: p50 tick in raw round trips; real-time factor", e.dof()),
                format!("{:.2} RT; {:.2}x", p.tick_period_us[0] / raw_tcp_p50, 1e3 / per_tick_us),
                if e.dof() == 3 { "target <= 1.5 raw TCP round trips" } else { "raw = TCP p50" },
            );
        }
    }

    let (path, e) = cfg("exp2-3dof.toml")?;
    let n = e.dof();
    let len = (seconds / e.grid.dt_s).round() as usize;
    println!("real time at 1 kHz, {seconds:.0} s trial of the {n}-joint chain (exp2-3dof.toml):");
    let steal_before = steal_s();
    let t = fleet_trial(&exe, &path, &e, 1, Clock::Realtime, len, FleetLink::Plain(Transport::default()))?;
    let stolen = steal_s().zip(steal_before).map(|(a, b)| a - b);
    let p = &t.plants[0];
    row(
        "tick-start lateness p50 / p99 / max",
        fmt3(p.tick_lateness_us[0], p.tick_lateness_us[1], p.tick_lateness_us[2]),
        "target p99 < 200 us",
    );
    row("loop period p50 / p99 / max", fmt3(p.tick_period_us[0], p.tick_period_us[1], p.tick_period_us[2]), "");
    row(
        "deadline misses",
        format!("{} of {len} ({:.3}%)", p.deadline_misses, 100.0 * p.deadline_misses as f64 / len as f64),
        "target < 0.1%",
    );
    row(
        "late commands (previous one held)",
        format!("{} of {} ({:.3}%)", p.late_commands, n * len, 100.0 * p.late_commands as f64 / (n * len) as f64),
        "",
    );
    row(
        "machine: CPU steal during the trial; RT throttling budget",
        format!(
            "{}; {}",
            stolen.map_or("n/a".into(), |s| format!("{s:.2} s")),
            rt_runtime_us().map_or("n/a".into(), |r| if r < 0 { "off".into() } else { format!("{r} us/s") })
        ),
        "",
    );
    row(
        "state messages lost (of joints x ticks)",
        format!("{} of {} ({} gaps)", t.states_lost(), n * len, t.gaps()),
        "target 0",
    );

    let sweep_s = if quick { 2.0 } else { 10.0 };
    let len = (sweep_s / e.grid.dt_s).round() as usize;
    println!("joints held at 1 kHz in real time: k robots of {n} joints at once, {sweep_s:.0} s each:");
    let mut held = 0;
    for robots in 1..=6 {
        let t = fleet_trial(&exe, &path, &e, robots, Clock::Realtime, len, FleetLink::Plain(Transport::default()))?;
        let ticks = (robots * len) as f64;
        let miss_rate = t.misses() as f64 / ticks;
        let ok = miss_rate < 1e-3 && t.states_lost() == 0;
        row(
            &format!("{robots} robots, {} joints: misses, late commands, states lost", t.joints),
            format!(
                "{:.3}%, {:.2}%, {}",
                100.0 * miss_rate,
                100.0 * t.late() as f64 / (t.joints * len) as f64,
                t.states_lost()
            ),
            &format!("worst lateness p99 {:.0} us", t.worst(|p| p.tick_lateness_us[1])),
        );
        if !ok {
            break;
        }
        held = t.joints;
    }
    row("largest number of joints with < 0.1% misses and no state lost", format!("{held}"), "");
    let _ = std::fs::remove_dir_all(socket_dir(FLEET));
    Ok(())
}
