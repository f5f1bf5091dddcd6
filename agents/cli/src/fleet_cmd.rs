//! The fleet subcommands: `plant`, `agent`, `learner`, `fleet up`, `fleet status`.

use anyhow::{Context, Result};
use pliant_experiment::load;
use pliant_fleet::bus::{self, ZenohArgs};
use pliant_fleet::learner::FleetExecutor;
use pliant_fleet::learner_node::{self, LearnerFiles};
use pliant_fleet::stats::StatsTask;
use pliant_msgs::Keys;
use std::path::{Path, PathBuf};
use std::time::Duration;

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

/// A whole fleet (`fleet status`, `fleet endpoints`: every robot of it).
#[derive(Debug, Clone, clap::Args)]
pub struct FleetName {
    /// Fleet name (one key chunk).
    #[arg(long, default_value = "local")]
    pub fleet: String,
}

pub(crate) fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// A node's stop request: fires on Ctrl-C or `SIGTERM` (the supervisor's stop, or its death
/// through `PR_SET_PDEATHSIG`). The node then finishes the message in hand, leaves its liveliness
/// and closes its session; should that take longer than [`STOP_DEADLINE`], the process exits.
pub(crate) fn shutdown_on_signal() -> tokio::sync::watch::Receiver<bool> {
    let (tx, rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        pliant_fleet::signal::interrupted().await;
        let _ = tx.send(true);
        std::thread::spawn(|| {
            std::thread::sleep(STOP_DEADLINE);
            say(&format!("pliant: not stopped {STOP_DEADLINE:?} after the signal: exiting"));
            std::process::exit(143);
        });
    });
    rx
}

/// A line on stderr that cannot panic: a node's stderr is a pipe to its supervisor, gone once the
/// supervisor is (`eprintln!` would panic on the broken pipe, and a stop path must not).
pub(crate) fn say(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

/// How long a node may take to stop after a stop signal (under the supervisor's grace,
/// [`pliant_fleet::supervisor::STOP_GRACE`]).
const STOP_DEADLINE: std::time::Duration = std::time::Duration::from_millis(2500);

/// How long a node waits for its zenoh session to close once its work is done. Closing an
/// authenticated (QUIC) session whose peers are stopping too can take seconds; everything the
/// node owed the fleet (its last log, stats and liveliness) is out by then, and the process's
/// exit closes the sockets anyway.
const CLOSE_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(1000);

/// Closes a node's session, waiting at most [`CLOSE_TIMEOUT`].
pub(crate) async fn close_session(session: &zenoh::Session) -> Result<()> {
    match tokio::time::timeout(CLOSE_TIMEOUT, session.close()).await {
        Ok(closed) => closed.map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}")),
        Err(_) => {
            tracing::debug!(after = ?CLOSE_TIMEOUT, "the zenoh session is still closing: exiting anyway");
            Ok(())
        }
    }
}

/// A zenoh router; with access control in its config, it logs the messages it denies (at most
/// once a second) and reports their total when it stops (on stderr, and in `stats_file`).
pub fn router(z: &ZenohArgs, stats_file: Option<&Path>) -> Result<()> {
    runtime()?.block_on(async {
        let session = bus::open(z).await?;
        eprintln!("router up (zid {})", session.zid());
        let mut shutdown = shutdown_on_signal();
        let mut reported = 0;
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                _ = shutdown.changed() => break,
                _ = tick.tick() => {
                    let (denied, latest) = pliant_fleet::acl_audit::denied();
                    if denied > reported {
                        tracing::warn!(denied, latest = latest.as_deref().unwrap_or(""), "access control denied messages");
                        reported = denied;
                    }
                }
            }
        }
        let (denied, _) = pliant_fleet::acl_audit::denied();
        eprintln!("router: access control denied {denied} messages");
        if let Some(path) = stats_file {
            pliant_fleet::secure::write_private(path, &serde_json::json!({ "denied": denied }).to_string())?;
        }
        close_session(&session).await
    })
}

pub fn plant(
    config: &Path,
    place: &Placement,
    z: &ZenohArgs,
    clock: pliant_fleet::actuators::Clock,
    free: Option<pliant_fleet::plant::FreeRun>,
    actuator: &pliant_fleet::actuators::ActuatorSpec,
) -> Result<()> {
    let e = load(config)?;
    let keys = Keys::new(&place.fleet, &place.robot)?;
    runtime()?.block_on(async {
        let session = bus::open(z).await?;
        let outcome =
            pliant_fleet::plant::run(session.clone(), &e, keys, clock, free, actuator, shutdown_on_signal()).await;
        close_session(&session).await?;
        anyhow::Ok(outcome?)
    })
}

/// How `pliant mode`, `record`, `take` and `estop` join a fleet: as given (`--connect`,
/// `--zenoh-config`), or, with neither, a fleet that `fleet up` started on this machine at its
/// endpoints: as the robot's operator when it is authenticated (the role with these commands'
/// rights), as a plain peer when it runs `--insecure`.
///
/// A one-shot command (`mode`, `take`, `estop`: [`as_operator_tool`]) sends no gossip: it dials
/// the nodes it hears of and nobody dials it (no two links opened at once from both ends while a
/// stop is on its way); `pliant record` gossips within its robot, so that `take` can reach it.
pub fn as_operator_tool(place: &Placement, z: &ZenohArgs) -> Result<ZenohArgs> {
    let mut z = as_operator(place, z)?;
    z.tool = true;
    Ok(z)
}

/// See [`as_operator_tool`]: the operator's session of a command that others must reach.
pub fn as_operator(place: &Placement, z: &ZenohArgs) -> Result<ZenohArgs> {
    let mut z = z.clone();
    if z.connect.is_empty() && z.config_file.is_none() {
        // The robot's learner only: an operator's tool (a recorder others link to) joins that
        // robot's mesh and gossips in it, and links no other robot's nodes to it.
        let endpoints = pliant_fleet::supervisor::read_robot_endpoints(&place.fleet, &place.robot)
            .context("pass --connect tcp/HOST:PORT of one of the fleet's nodes, or --zenoh-config")?;
        match pliant_fleet::supervisor::operator_config(&place.fleet, &place.robot)
            .with_context(|| format!("the operator's config of fleet `{}` is not usable", place.fleet))?
        {
            Some(operator) => z.config_file = Some(operator),
            None => z.connect = endpoints,
        }
    }
    Ok(z)
}

/// Publishes an emergency stop on the robot's `.../estop`.
/// Without --connect or --zenoh-config, a fleet started by `fleet up` on this machine is
/// reached at its endpoints ([`as_operator`]).
pub fn estop(place: &Placement, z: &ZenohArgs) -> Result<()> {
    let keys = Keys::new(&place.fleet, &place.robot)?;
    let z = as_operator_tool(place, z)?;
    runtime()?.block_on(async {
        let session = bus::open(&z).await?;
        let acks = session
            .declare_subscriber(keys.all_estop_acks())
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", keys.all_estop_acks()))?;
        // Published once this session knows a subscriber of the stop (the plant's, or each
        // device agent's): a put made before would be dropped here, unseen.
        let stop = session
            .declare_publisher(keys.estop())
            .priority(zenoh::qos::Priority::RealTime)
            .express(true)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .map_err(|e| anyhow::anyhow!("declaring a publisher on {}: {e}", keys.estop()))?;
        let heard = pliant_fleet::bus::wait_for_subscriber(&stop, ESTOP_ACK_TIMEOUT).await?;
        stop.put("estop").await.map_err(|e| anyhow::anyhow!("publishing on {}: {e}", keys.estop()))?;
        if !heard {
            close_session(&session).await?;
            anyhow::bail!(
                "no node of `{}` subscribed to {} within {} s (is the fleet running, and reachable?): the stop was \
                 published but no one may have heard it; switch the robot off at its power supply",
                place.robot,
                keys.estop(),
                ESTOP_ACK_TIMEOUT.as_secs_f64()
            );
        }
        eprintln!("emergency stop published on {}: waiting for the robot's acknowledgements", keys.estop());
        // Every node that drives motors (the plant, or each device agent) acknowledges once its
        // motors are off. The stop is published again every ESTOP_REPEAT until one does: the
        // subscriber heard first may be another node's (an agent of a plant node ignores the
        // stop), and the link to the plant may come up a moment later. Then a little more time
        // for other nodes' acknowledgements; ESTOP_ACK_TIMEOUT in all.
        let mut deadline = tokio::time::Instant::now() + ESTOP_ACK_TIMEOUT;
        let mut repeat = tokio::time::Instant::now() + ESTOP_REPEAT;
        let (mut off, mut failed) = (Vec::new(), Vec::new());
        let rejects = pliant_fleet::bus::Rejects::default();
        loop {
            let wake = if off.is_empty() && failed.is_empty() { deadline.min(repeat) } else { deadline };
            match tokio::time::timeout_at(wake, acks.recv_async()).await {
                Ok(Ok(sample)) => {
                    let Some(ack) = bus::decode_sample::<pliant_msgs::EstopAck>(&sample, &rejects) else { continue };
                    let who = format!("{}.{}", place.robot, ack.node);
                    if off.contains(&who) || failed.contains(&who) {
                        continue;
                    }
                    if ack.motors_off {
                        println!("emergency stop acknowledged by {who}: motors off");
                        off.push(who);
                    } else {
                        println!(
                            "emergency stop reached {who}, but its motors may be on: {}",
                            ack.why.unwrap_or_default()
                        );
                        failed.push(who);
                    }
                    deadline = deadline.min(tokio::time::Instant::now() + Duration::from_millis(500));
                }
                Ok(Err(_)) => break,
                Err(_) if tokio::time::Instant::now() >= deadline => break,
                Err(_) => {
                    stop.put("estop").await.map_err(|e| anyhow::anyhow!("publishing on {}: {e}", keys.estop()))?;
                    repeat = tokio::time::Instant::now() + ESTOP_REPEAT;
                }
            }
        }
        close_session(&session).await?;
        if !failed.is_empty() {
            anyhow::bail!(
                "{} could not switch its motors off: switch the robot off at its power supply",
                failed.join(", ")
            );
        }
        if off.is_empty() {
            anyhow::bail!(
                "no plant or device agent of `{}` acknowledged the emergency stop within {} s: it may not have reached \
                 the robot; switch the robot off at its power supply",
                place.robot,
                ESTOP_ACK_TIMEOUT.as_secs_f64()
            );
        }
        anyhow::Ok(())
    })
}

/// How long `pliant estop` waits for the first acknowledgement.
const ESTOP_ACK_TIMEOUT: Duration = Duration::from_secs(5);
/// How often `pliant estop` publishes the stop again until a node acknowledges it.
const ESTOP_REPEAT: Duration = Duration::from_millis(250);

pub fn agent(
    config: &Path,
    joint: usize,
    place: &Placement,
    z: &ZenohArgs,
    actuator: &pliant_fleet::actuators::AgentActuator,
    clock: pliant_fleet::actuators::Clock,
) -> Result<()> {
    let e = load(config)?;
    if joint >= e.dof() {
        return Err(pliant_fleet::FleetError::Setup {
            what: format!("--joint {joint}"),
            why: format!("the robot of {} has joints 0..{}", config.display(), e.dof()),
        }
        .into());
    }
    let keys = Keys::new(&place.fleet, &place.robot)?;
    // The device is opened (and checked: ping, info, parameters) before joining the fleet.
    let device = match actuator {
        pliant_fleet::actuators::AgentActuator::Plant => None,
        pliant_fleet::actuators::AgentActuator::Qbmove(q) => Some(
            pliant_fleet::actuators::open_qbmove(&e, q, clock, &[joint])
                .with_context(|| format!("joint {joint}'s device {q}"))?,
        ),
    };
    runtime()?.block_on(async {
        let session = bus::open(z).await?;
        let outcome = match device {
            None => pliant_fleet::agent::run(session.clone(), &e, keys, joint, shutdown_on_signal()).await,
            Some((device, stop)) => {
                let shutdown = shutdown_on_signal();
                pliant_fleet::device_agent::run(session.clone(), &e, keys, joint, device, Some(stop), clock, shutdown)
                    .await
            }
        };
        close_session(&session).await?;
        anyhow::Ok(outcome?)
    })
}

/// The planner service of one robot: answers plan queries until stopped.
pub fn planner(place: &Placement, z: &ZenohArgs) -> Result<()> {
    let keys = Keys::new(&place.fleet, &place.robot)?;
    runtime()?.block_on(async {
        let session = bus::open(z).await?;
        let stats = pliant_fleet::planner::PlannerStats::default();
        let published = StatsTask::spawn(
            &session,
            keys.planner_stats(),
            format!("{}.planner", keys.robot()),
            stats.rejects.clone(),
        );
        let mut stop = shutdown_on_signal();
        tokio::select! {
            served = pliant_fleet::planner::serve(&session, &keys, &stats) => served?,
            _ = stop.changed() => {}
        }
        published.finish().await;
        // (Said before closing: a session's close may outlast the stop's grace.)
        eprintln!(
            "planner: {} planned, {} could not be planned, {} malformed queries rejected",
            stats.planned.load(std::sync::atomic::Ordering::Relaxed),
            stats.failed.load(std::sync::atomic::Ordering::Relaxed),
            stats.rejects.count()
        );
        close_session(&session).await?;
        anyhow::Ok(())
    })
}

/// Where a learner writes, and what it may cost.
#[derive(Debug)]
pub struct LearnerOptions {
    /// Output folder (default out/<name>-fleet).
    pub out: Option<PathBuf>,
    /// State folder (default <out>.state).
    pub state: Option<PathBuf>,
    /// Run log (MCAP).
    pub log: Option<PathBuf>,
    /// What the plant node drives (part of the state fingerprint).
    pub plant: pliant_fleet::actuators::ActuatorSpec,
    /// Without a plant node: each joint agent's own device, in joint order.
    pub joint_actuators: Vec<pliant_fleet::actuators::AgentActuator>,
    pub limits: crate::limits::LimitArgs,
}

pub fn learner(config: &Path, place: &Placement, z: &ZenohArgs, options: LearnerOptions) -> Result<()> {
    let LearnerOptions { out, state, log, plant, joint_actuators, limits } = options;
    let (mut e, _) = crate::limits::load_within(config, &limits)?;
    let plant_logs = if joint_actuators.is_empty() {
        pliant_fleet::learner::PlantLogs::PlantNode
    } else {
        if joint_actuators.len() != e.dof() {
            anyhow::bail!(
                "--joint-actuator: {} given for the {} joints of {}",
                joint_actuators.len(),
                e.dof(),
                config.display()
            );
        }
        if let Some(i) = joint_actuators.iter().position(|a| *a == pliant_fleet::actuators::AgentActuator::Plant) {
            anyhow::bail!(
                "--joint-actuator: joint {i} is `plant`, but a robot whose agents drive devices has no plant node"
            );
        }
        pliant_fleet::learner::PlantLogs::Agents
    };
    let keys = Keys::new(&place.fleet, &place.robot)?;
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{}-fleet", e.name)));
    pliant_report::check_output_target(&out)?;
    let mut files = LearnerFiles::beside(out);
    if let Some(state) = state {
        files.state = state;
    }
    files.log = log;
    let fingerprint = learner_node::state_fingerprint(&e, &plant, &joint_actuators);
    let rt = runtime()?;
    let (session, exec, (_alive, stats)) = rt.block_on(async {
        let session = bus::open(z).await?;
        // A stop signal: leave the fleet cleanly (completed trials are in the state folder).
        let mut stop = shutdown_on_signal();
        let closing = session.clone();
        tokio::spawn(async move {
            if stop.changed().await.is_ok() {
                let _ = closing.close().await;
                say("learner: stopped by a signal; completed trials are in the state folder");
                std::process::exit(143);
            }
        });
        if let Some(plan) = learner_node::ask_the_planner(&session, &keys, &mut e).await? {
            eprintln!(
                "learner: plan from the planner service ({} samples, residual rms {:.2e} m), {} the config's own",
                plan.samples,
                plan.residual_rms_m,
                if plan.change_rad == 0.0 { "identical to" } else { "differing from" }
            );
        }
        let exec =
            FleetExecutor::new(tokio::runtime::Handle::current(), session.clone(), keys.clone(), e.dof(), plant_logs)
                .await?
                .with_admission(e.admission);
        let alive =
            session.liveliness().declare_token(keys.learner_alive()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let stats =
            StatsTask::spawn(&session, keys.learner_stats(), format!("{}.learner", keys.robot()), exec.rejects());
        anyhow::Ok((session, exec, (alive, stats)))
    })?;
    let progress = pliant_fleet::status::StatusBoard::new(rt.handle().clone(), session.clone(), keys.clone())?
        .with_refusals(exec.refusals());
    // The whole run, then its final status: done once the outputs are written, failed otherwise.
    let run = || -> Result<()> {
        let run = learner_node::run_trials(exec, &e, &progress, &files, &fingerprint, |opened| {
            eprintln!("learner: {}: {opened}", files.state.display())
        })?;
        if let Some(s) = &run.logged {
            eprintln!("learner: logged {} trials, {} messages to {}", s.trials, s.messages, s.path.display());
        }
        if run.replayed > 0 {
            eprintln!("learner: resumed: {} trials replayed from {}", run.replayed, files.state.display());
        }
        for (file, why) in &run.damaged {
            eprintln!(
                "learner: {} was damaged ({why}): kept as {}.damaged, the trial ran again",
                file.display(),
                file.display()
            );
        }
        let result = &run.result;
        println!(
            "{}: {} over the fleet in {:.2} s ({} trials replayed from the state folder, {} incomplete trials re-run, {} refused trials re-run, {} payloads rejected)",
            e.name,
            pliant_experiment::runner::plural(result.cases.len(), "case", "cases"),
            result.wall_time_s,
            run.replayed,
            run.incomplete_trials,
            result.refused_trials.len(),
            run.rejected
        );
        for c in &result.cases {
            println!("  {:<10} E(1) = {:.6e}  E({}) = {:.6e} rad", c.name, c.e[0], c.iterations, c.e[c.iterations - 1]);
            if let Some(w) = &c.warm_start {
                println!("  {:<10} {}", "", crate::run_cmd::warm_start_line(w));
            }
        }
        if let Some(k) = crate::transfer_cmd::keep(&e, result, &learner_node::run_plant(&plant, &joint_actuators))? {
            println!("{}", crate::transfer_cmd::kept_line(&k));
        }
        println!("wrote {}", run.written.display());
        Ok(())
    };
    let outcome = run();
    progress.finish_run(outcome.is_ok());
    outcome?;
    rt.block_on(async {
        stats.finish().await;
        close_session(&session).await
    })
}

/// Whether `path` is a fleet file (it has `[[robots]]`).
pub fn is_fleet_file(path: &Path) -> bool {
    matches!(pliant_fleet::fleet_file::kind(path), Ok(pliant_fleet::fleet_file::Kind::Fleet))
}

/// Validates a fleet file and every robot config it names; returns the number of robots.
/// Validates a fleet file and every robot's config, and checks each run's estimate against
/// `limits`; the number of robots.
pub fn check_fleet(path: &Path, limits: &crate::limits::LimitArgs) -> Result<usize> {
    let robots = pliant_fleet::fleet_file::robots(path, "check", "robot0", Path::new("out"))?;
    within_limits(path, &robots, limits)?;
    Ok(robots.len())
}

/// Refuses a fleet one of whose robots' runs is estimated over `limits`.
fn within_limits(
    path: &Path,
    robots: &[pliant_fleet::supervisor::RobotPlan],
    limits: &crate::limits::LimitArgs,
) -> Result<()> {
    for r in robots {
        r.estimate
            .check(&limits.limits())
            .map_err(|err| anyhow::anyhow!("{}: robot `{}` ({}): {err}", path.display(), r.name, r.config.display()))?;
    }
    Ok(())
}

/// How `fleet up` runs its nodes.
#[derive(Debug)]
pub struct FleetUpOptions {
    pub out: Option<PathBuf>,
    pub clock: pliant_fleet::actuators::Clock,
    pub transport: pliant_fleet::supervisor::Transport,
    pub log: Option<PathBuf>,
    pub limits: crate::limits::LimitArgs,
    /// No authentication nor access control.
    pub insecure: bool,
}

pub fn fleet_up(config: &Path, place: &Placement, options: FleetUpOptions) -> Result<()> {
    let FleetUpOptions { out, clock, transport, log, limits, insecure } = options;
    let limits = &limits;
    let stem = config.file_stem().and_then(|s| s.to_str()).unwrap_or("fleet").to_string();
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{stem}-fleet")));
    let mut robots = pliant_fleet::fleet_file::robots(config, &place.fleet, &place.robot, &out)?;
    within_limits(config, &robots, limits)?;
    for r in &robots {
        let joint_devices = r.joint_actuators.iter().filter_map(|a| match a {
            pliant_fleet::actuators::AgentActuator::Qbmove(q) => Some(q),
            pliant_fleet::actuators::AgentActuator::Plant => None,
        });
        let bus = match &r.actuator {
            Some(pliant_fleet::actuators::ActuatorSpec::Qbmove(q)) => Some(q),
            _ => None,
        };
        for q in bus.into_iter().chain(joint_devices) {
            // Before any node starts: a port that is not there fails now, not as a node that
            // restarts.
            if std::fs::metadata(&q.port).is_err() {
                anyhow::bail!(
                    "robot `{}`: serial port {} does not exist (is the adapter plugged in? `ls /dev/serial/by-id`; an \
                     emulator prints its port when it starts)",
                    r.name,
                    q.port.display()
                );
            }
            if clock == pliant_fleet::actuators::Clock::Lockstep && !q.is_emulated() {
                anyhow::bail!(
                    "robot `{}`: {} is not a pseudo-terminal (an emulated bus): hardware does not wait for \
                     lockstep ticks; use --clock realtime",
                    r.name,
                    q.port.display()
                );
            }
        }
    }
    if let Some(log) = &log {
        let fleet_file = is_fleet_file(config);
        for r in &mut robots {
            r.log = Some(if fleet_file { log.join(format!("{}.mcap", r.name)) } else { log.clone() });
        }
    }
    let joints: usize = robots.iter().map(|r| r.joints).sum();
    let plants = robots.iter().filter(|r| r.has_plant()).count();
    let plan = pliant_fleet::supervisor::FleetPlan {
        exe: std::env::current_exe().context("locating the pliant executable")?,
        fleet: place.fleet.clone(),
        robots,
        clock,
        transport,
        learner_args: limits.to_args(),
        security: if insecure {
            pliant_fleet::supervisor::Security::Insecure
        } else {
            pliant_fleet::supervisor::Security::Authenticated
        },
    };
    // One `fleet up` per fleet name, in a folder of this user's alone: refused before it says
    // anything of starting.
    let lock = pliant_fleet::supervisor::FleetLock::take(&plan.fleet)?;
    eprintln!(
        "fleet `{}`: starting {} robots ({} learners, {} plants, {joints} agents) on this host ({})",
        plan.fleet,
        plan.robots.len(),
        plan.robots.len(),
        plants,
        if insecure {
            format!(
                "{transport:?}; INSECURE: no authentication nor access control, any local process can join and publish"
            )
        } else {
            "authenticated: QUIC (TLS 1.3) on loopback with one certificate per node, access control on every node"
                .into()
        }
    );
    let pliant_fleet::supervisor::FleetOutcome { learners: statuses, stats, stopped_by_signal } =
        pliant_fleet::supervisor::up(&plan, lock)?;
    eprintln!(
        "fleet `{}`: over {} node runs, {} payloads rejected, {} messages denied by access control, at most {} peers linked to one node{}",
        plan.fleet,
        stats.nodes(),
        stats.rejected(),
        stats.denied(),
        stats.max_peers(),
        if stats.ignored > 0 { format!(" ({} stats messages not believed)", stats.ignored) } else { String::new() }
    );
    if stopped_by_signal && statuses.iter().any(|(_, s)| !s.success()) {
        anyhow::bail!(
            "stopped by a signal before every learner finished: completed trials are in the learners' state folders \
             (run `fleet up` again to resume)"
        );
    }
    let failed: Vec<String> = statuses.iter().filter(|(_, s)| !s.success()).map(|(r, s)| format!("{r}: {s}")).collect();
    if !failed.is_empty() {
        anyhow::bail!("learners failed: {}", failed.join(", "));
    }
    eprintln!("fleet `{}`: every learner finished; outputs under {}", plan.fleet, out.display());
    Ok(())
}

/// `fleet endpoints`: the running fleet's endpoints file, checked (a stale one is removed and
/// refused), as it is on disk.
pub fn fleet_endpoints(place: &FleetName) -> Result<()> {
    pliant_fleet::supervisor::read_endpoints(&place.fleet)?;
    let path = pliant_fleet::supervisor::endpoints_path(&place.fleet);
    let text = pliant_fleet::supervisor::read_own_file(&path)?;
    let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
    println!("{}", serde_json::to_string_pretty(&v)?);
    Ok(())
}

pub fn fleet_status(place: &FleetName, z: &ZenohArgs) -> Result<()> {
    // A killed `fleet up` left its run-time folder (with the nodes' keys): remove it.
    pliant_fleet::supervisor::remove_dead_run_dirs();
    let mut z = z.clone();
    z.tool = true;
    if z.connect.is_empty() && z.config_file.is_none() {
        // A fleet started by `fleet up` on this machine lists its endpoints (an error if that
        // `fleet up` is gone); an authenticated one is watched as its observer.
        let endpoints = pliant_fleet::supervisor::read_endpoints(&place.fleet)
            .context("pass --connect tcp/HOST:PORT of one of the fleet's nodes, or --zenoh-config")?;
        match pliant_fleet::supervisor::observer_config(&place.fleet)? {
            Some(observer) => z.config_file = Some(observer),
            None => z.connect = endpoints,
        }
    }
    let rt = runtime()?;
    let robots = rt.block_on(async {
        let session = bus::open(&z).await?;
        // Let the session meet the fleet's peers before asking.
        let robots = pliant_fleet::status::query(&session, &place.fleet, std::time::Duration::from_millis(500)).await?;
        close_session(&session).await?;
        anyhow::Ok(robots)
    })?;
    let live: usize = robots.values().map(|r| r.nodes.len()).sum();
    println!("fleet `{}`: {} robots, {live} live nodes", place.fleet, robots.len());
    for (robot, r) in robots {
        println!("  {robot}: live {}", r.nodes.join(", "));
        match r.learner {
            Some(s) => {
                let e = s.e_rad.last().copied().flatten().map_or("failed".to_string(), |e| format!("{e:.4e} rad"));
                let mut refused =
                    if s.refused > 0 { format!("; {} trials refused and run again", s.refused) } else { String::new() };
                if let Some(w) = &s.warm_start {
                    refused.push_str(&format!(
                        "; warm start {:.0}% the model's (extrapolation figure {})",
                        100.0 * w.weight,
                        w.extrapolation.map_or("not scored".to_string(), |x| format!("{x:.2}"))
                    ));
                    if !w.restarted_cold.is_empty() {
                        let joints: Vec<String> = w.restarted_cold.iter().map(u32::to_string).collect();
                        refused.push_str(&format!(", joint(s) {} restarted cold", joints.join(", ")));
                    }
                }
                println!(
                    "    learner: case `{}`, trial {} ({}), E({}) = {e}{refused}",
                    s.case, s.trial, s.state, s.trial
                );
            }
            None => println!("    learner: no status yet"),
        }
    }
    Ok(())
}
