//! The fleet subcommands: `plant`, `agent`, `learner`, `fleet up`, `fleet status`.

use anyhow::{Context, Result};
use pliant_experiment::{load, run_with, CaseResult, Progress};
use pliant_fleet::bus::{self, ZenohArgs};
use pliant_fleet::learner::FleetExecutor;
use pliant_msgs::{Keys, LearnerStatus};
use pliant_report::write_outputs;
use std::path::{Path, PathBuf};

/// Where a process belongs.
#[derive(Debug, Clone, clap::Args)]
pub struct Placement {
    /// Fleet name (one key chunk).
    #[arg(long, default_value = "local")]
    pub fleet: String,
    /// Robot name within the fleet (one key chunk).
    #[arg(long, default_value = "robot0")]
    pub robot: String,
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// A node's stop request: fires on Ctrl-C or `SIGTERM` (the supervisor's stop, or its death
/// through `PR_SET_PDEATHSIG`). The node then finishes the message in hand, leaves its liveliness
/// and closes its session; should that take longer than [`STOP_DEADLINE`], the process exits.
fn shutdown_on_signal() -> tokio::sync::watch::Receiver<bool> {
    let (tx, rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        let Ok(mut term) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) else {
            return;
        };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        let _ = tx.send(true);
        std::thread::spawn(|| {
            std::thread::sleep(STOP_DEADLINE);
            eprintln!("pliant: not stopped {STOP_DEADLINE:?} after the signal: exiting");
            std::process::exit(143);
        });
    });
    rx
}

/// How long a node may take to stop after a stop signal.
const STOP_DEADLINE: std::time::Duration = std::time::Duration::from_millis(1500);

/// Prints the locators `session` listens on as the supervisor expects them
/// ([`pliant_fleet::supervisor::LOCATORS_LINE`]).
async fn report_locators(session: &zenoh::Session) -> Result<()> {
    use std::io::Write;
    let locators: Vec<String> = session.info().locators().await.iter().map(ToString::to_string).collect();
    let mut out = std::io::stdout().lock();
    writeln!(out, "{}{}", pliant_fleet::supervisor::LOCATORS_LINE, serde_json::to_string(&locators)?)?;
    out.flush()?;
    Ok(())
}

pub fn router(z: &ZenohArgs) -> Result<()> {
    runtime()?.block_on(async {
        let session = bus::open(z).await?;
        eprintln!("router up (zid {})", session.zid());
        let mut shutdown = shutdown_on_signal();
        let _ = shutdown.changed().await;
        session.close().await.map_err(|e| anyhow::anyhow!("{e}"))
    })
}

pub fn plant(config: &Path, place: &Placement, z: &ZenohArgs, clock: pliant_fleet::plant::Clock) -> Result<()> {
    let e = load(config)?;
    let keys = Keys::new(&place.fleet, &place.robot)?;
    runtime()?.block_on(async {
        let session = bus::open(z).await?;
        let outcome = pliant_fleet::plant::run(session.clone(), &e, keys, clock, shutdown_on_signal()).await;
        session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        outcome
    })
}

pub fn agent(config: &Path, joint: usize, place: &Placement, z: &ZenohArgs) -> Result<()> {
    let e = load(config)?;
    if joint >= e.dof() {
        anyhow::bail!("--joint {joint}: the robot of {} has joints 0..{}", config.display(), e.dof());
    }
    let keys = Keys::new(&place.fleet, &place.robot)?;
    runtime()?.block_on(async {
        let session = bus::open(z).await?;
        let outcome = pliant_fleet::agent::run(session.clone(), &e, keys, joint, shutdown_on_signal()).await;
        session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        outcome
    })
}

/// Prints progress and publishes the learner's status after each trial; the latest status is
/// also answered to queries on the same key (`fleet status`).
struct LearnerProgress {
    runtime: tokio::runtime::Handle,
    session: zenoh::Session,
    keys: Keys,
    es: std::cell::RefCell<Vec<Option<f64>>>,
    latest: std::sync::Arc<std::sync::Mutex<Option<LearnerStatus>>>,
}

impl LearnerProgress {
    fn publish(&self, status: LearnerStatus) {
        if let Ok(mut latest) = self.latest.lock() {
            *latest = Some(status.clone());
        }
        let key = self.keys.learner_status();
        if let Err(err) = self.runtime.block_on(bus::put(&self.session, &key, &status)) {
            tracing::warn!(%err, "could not publish the learner status");
        }
    }
}

impl Progress for LearnerProgress {
    fn case_started(&self, name: &str, max_iterations: usize) {
        self.es.borrow_mut().clear();
        eprintln!("learner: case `{name}`, up to {max_iterations} trials");
    }
    fn iteration(&self, name: &str, k: usize, e: f64) {
        self.es.borrow_mut().push(e.is_finite().then_some(e));
        eprintln!("learner: {name} trial {k}: E = {e:.4e} rad");
        self.publish(LearnerStatus {
            case: name.into(),
            trial: k as u64,
            e_rad: self.es.borrow().clone(),
            state: "learning".into(),
        });
    }
    fn case_finished(&self, r: &CaseResult) {
        self.publish(LearnerStatus {
            case: r.name.clone(),
            trial: r.iterations as u64,
            e_rad: r.e.iter().map(|e| e.is_finite().then_some(*e)).collect(),
            state: "done".into(),
        });
    }
    fn message(&self, text: &str) {
        eprintln!("learner: {text}");
    }
}

pub fn learner(
    config: &Path,
    place: &Placement,
    z: &ZenohArgs,
    out: Option<PathBuf>,
    state: Option<PathBuf>,
    report: bool,
) -> Result<()> {
    let e = load(config)?;
    let keys = Keys::new(&place.fleet, &place.robot)?;
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{}-fleet", e.name)));
    let state = state.unwrap_or_else(|| {
        let mut s = out.clone().into_os_string();
        s.push(".state");
        PathBuf::from(s)
    });
    let rt = runtime()?;
    let (session, exec, _alive) = rt.block_on(async {
        let session = bus::open(z).await?;
        if report {
            report_locators(&session).await?;
        }
        // A stop signal: leave the fleet cleanly (completed trials are in the state folder).
        let mut stop = shutdown_on_signal();
        let closing = session.clone();
        tokio::spawn(async move {
            if stop.changed().await.is_ok() {
                let _ = closing.close().await;
                eprintln!("learner: stopped by a signal; completed trials are in the state folder");
                std::process::exit(143);
            }
        });
        let exec =
            FleetExecutor::new(tokio::runtime::Handle::current(), session.clone(), keys.clone(), e.dof()).await?;
        let alive =
            session.liveliness().declare_token(keys.learner_alive()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::Ok((session, exec, alive))
    })?;
    let latest: std::sync::Arc<std::sync::Mutex<Option<LearnerStatus>>> = Default::default();
    let _status_queryable = {
        use zenoh::Wait;
        let (latest, key) = (latest.clone(), keys.learner_status());
        session
            .declare_queryable(keys.learner_status())
            .callback(move |query| {
                let status = latest.lock().ok().and_then(|l| l.clone());
                if let Some(status) = status {
                    let reply = query
                        .reply(&key, pliant_msgs::encode(&status))
                        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                        .wait();
                    if let Err(err) = reply {
                        tracing::debug!(%err, "could not answer a status query");
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the status queryable: {e}"))?
    };
    let progress = LearnerProgress {
        runtime: rt.handle().clone(),
        session: session.clone(),
        keys: keys.clone(),
        es: Default::default(),
        latest,
    };
    let mut exec =
        pliant_report::Persisting::new(exec, &state).with_context(|| format!("state folder {}", state.display()))?;
    let mut result = run_with(&e, &progress, &mut exec)?;
    if !result.impact.is_empty() {
        result.impact_ran_on = "the learner's own simulator, not the fleet".into();
    }
    let replayed = exec.replayed;
    if replayed > 0 {
        eprintln!("learner: resumed: {replayed} trials replayed from {}", state.display());
    }
    let exec = exec.inner();
    let path = write_outputs(&result, &out).with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{}: {} cases over the fleet in {:.2} s ({replayed} trials replayed from the state folder, {} incomplete trials re-run, {} payloads rejected)",
        e.name,
        result.cases.len(),
        result.wall_time_s,
        exec.incomplete_trials,
        exec.rejected()
    );
    for c in &result.cases {
        println!("  {:<10} E(1) = {:.6e}  E({}) = {:.6e} rad", c.name, c.e[0], c.iterations, c.e[c.iterations - 1]);
    }
    println!("wrote {}", path.display());
    rt.block_on(async { session.close().await }).map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// A fleet file: `[[robots]]` with `name` and `config` (relative to the fleet file).
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct FleetFile {
    #[serde(default)]
    description: String,
    robots: Vec<FleetRobot>,
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct FleetRobot {
    name: String,
    config: PathBuf,
}

/// The robots of `config`: a fleet file, or one experiment config as robot `place.robot`.
fn fleet_robots(config: &Path, place: &Placement, out: &Path) -> Result<Vec<pliant_fleet::supervisor::RobotPlan>> {
    let text = std::fs::read_to_string(config).with_context(|| format!("reading {}", config.display()))?;
    let table: toml::Table = toml::from_str(&text).with_context(|| format!("parsing {}", config.display()))?;
    let entries: Vec<(String, PathBuf)> = if table.contains_key("robots") {
        let f: FleetFile =
            toml::from_str(&text).with_context(|| format!("{}: not a valid fleet file", config.display()))?;
        let _ = f.description;
        if f.robots.is_empty() {
            anyhow::bail!("{}: `robots` is empty", config.display());
        }
        let base = config.parent().unwrap_or(Path::new("."));
        f.robots.into_iter().map(|r| (r.name, base.join(r.config))).collect()
    } else {
        vec![(place.robot.clone(), config.to_path_buf())]
    };
    let mut robots = Vec::new();
    for (k, (name, cfg)) in entries.into_iter().enumerate() {
        Keys::new(&place.fleet, &name).with_context(|| format!("{}: robots[{k}].name", config.display()))?;
        if robots.iter().any(|r: &pliant_fleet::supervisor::RobotPlan| r.name == name) {
            anyhow::bail!("{}: robots[{k}].name: duplicate robot `{name}`", config.display());
        }
        let e = load(&cfg).with_context(|| format!("{}: robots[{k}] `{name}`", config.display()))?;
        let robot_out = if table.contains_key("robots") { out.join(&name) } else { out.to_path_buf() };
        robots.push(pliant_fleet::supervisor::RobotPlan { name, config: cfg, joints: e.dof(), out: robot_out });
    }
    Ok(robots)
}

/// Whether `path` is a fleet file (it has `[[robots]]`).
pub fn is_fleet_file(path: &Path) -> bool {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| toml::from_str::<toml::Table>(&t).ok())
        .is_some_and(|t| t.contains_key("robots"))
}

/// Validates a fleet file and every robot config it names; returns the number of robots.
pub fn check_fleet(path: &Path) -> Result<usize> {
    let place = Placement { fleet: "check".into(), robot: "robot0".into() };
    Ok(fleet_robots(path, &place, Path::new("out"))?.len())
}

pub fn fleet_up(
    config: &Path,
    place: &Placement,
    out: Option<PathBuf>,
    clock: pliant_fleet::plant::Clock,
    transport: pliant_fleet::supervisor::Transport,
) -> Result<()> {
    let stem = config.file_stem().and_then(|s| s.to_str()).unwrap_or("fleet").to_string();
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{stem}-fleet")));
    let robots = fleet_robots(config, place, &out)?;
    let joints: usize = robots.iter().map(|r| r.joints).sum();
    let plan = pliant_fleet::supervisor::FleetPlan {
        exe: std::env::current_exe().context("locating the pliant executable")?,
        fleet: place.fleet.clone(),
        robots,
        clock,
        transport,
    };
    eprintln!(
        "fleet `{}`: starting {} robots ({} learners, {} plants, {joints} agents) on this host ({transport:?})",
        plan.fleet,
        plan.robots.len(),
        plan.robots.len(),
        plan.robots.len()
    );
    let statuses = pliant_fleet::supervisor::up(&plan)?;
    let failed: Vec<String> = statuses.iter().filter(|(_, s)| !s.success()).map(|(r, s)| format!("{r}: {s}")).collect();
    if !failed.is_empty() {
        anyhow::bail!("learners failed: {}", failed.join(", "));
    }
    eprintln!("fleet `{}`: every learner finished; outputs under {}", plan.fleet, out.display());
    Ok(())
}

pub fn fleet_status(place: &Placement, z: &ZenohArgs) -> Result<()> {
    let mut z = z.clone();
    if z.connect.is_empty() && z.config_file.is_none() {
        // A fleet started by `fleet up` on this machine lists its endpoints.
        z.connect = pliant_fleet::supervisor::read_endpoints(&place.fleet)
            .context("pass --connect tcp/HOST:PORT of one of the fleet's nodes, or --zenoh-config")?;
    }
    let rt = runtime()?;
    rt.block_on(async {
        let session = bus::open(&z).await?;
        let err = |e: zenoh::Error| anyhow::anyhow!("{e}");
        let any = Keys::any_robot(&place.fleet)?;
        // Let the session meet the fleet's peers before asking.
        tokio::time::sleep(std::time::Duration::from_millis(500)).await;
        let replies = session.liveliness().get(Keys::fleet_wildcard(&place.fleet)?).await.map_err(err)?;
        let mut robots: std::collections::BTreeMap<String, (Vec<String>, Option<LearnerStatus>)> = Default::default();
        let robot_of = |key: &str| Keys::split_robot(key).map(|(robot, _)| robot.to_string());
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                let key = sample.key_expr().as_str();
                if let Some((robot, rest)) = Keys::split_robot(key) {
                    // `joint/2/alive` -> "joint 2", `plant/alive` -> "plant".
                    let node = rest.strip_suffix("/alive").unwrap_or(rest).replace('/', " ");
                    robots.entry(robot.to_string()).or_default().0.push(node);
                }
            }
        }
        let rejects = bus::Rejects::default();
        let replies =
            session.get(any.learner_status()).timeout(std::time::Duration::from_secs(2)).await.map_err(err)?;
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                if let (Some(robot), Some(status)) =
                    (robot_of(sample.key_expr().as_str()), bus::decode_sample::<LearnerStatus>(sample, &rejects))
                {
                    robots.entry(robot).or_default().1 = Some(status);
                }
            }
        }
        let live: usize = robots.values().map(|(n, _)| n.len()).sum();
        println!("fleet `{}`: {} robots, {live} live nodes", place.fleet, robots.len());
        for (robot, (mut nodes, status)) in robots {
            nodes.sort();
            println!("  {robot}: live {}", nodes.join(", "));
            match status {
                Some(s) => {
                    let e = s.e_rad.last().copied().flatten().map_or("failed".to_string(), |e| format!("{e:.4e} rad"));
                    println!("    learner: case `{}`, trial {} ({}), E({}) = {e}", s.case, s.trial, s.state, s.trial);
                }
                None => println!("    learner: no status yet"),
            }
        }
        anyhow::Ok(())
    })
}
