//! The fleet subcommands: `plant`, `agent`, `learner`, `fleet up`, `fleet status`.

use anyhow::{Context, Result};
use pliant_experiment::{load, run_with, write_outputs, CaseResult, Progress};
use pliant_fleet::bus::{self, ZenohArgs};
use pliant_fleet::learner::FleetExecutor;
use pliant_msgs::{Keys, LearnerStatus};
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

fn shutdown_on_ctrl_c() -> tokio::sync::watch::Receiver<bool> {
    let (tx, rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            let _ = tx.send(true);
        }
    });
    rx
}

pub fn plant(config: &Path, place: &Placement, z: &ZenohArgs, clock: pliant_fleet::plant::Clock) -> Result<()> {
    let e = load(config)?;
    let keys = Keys::new(&place.fleet, &place.robot)?;
    runtime()?.block_on(async {
        let session = bus::open(z).await?;
        pliant_fleet::plant::run(session, &e, keys, clock, shutdown_on_ctrl_c()).await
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
        pliant_fleet::agent::run(session, &e, keys, joint, shutdown_on_ctrl_c()).await
    })
}

/// Prints progress and publishes the learner's status after each trial.
struct LearnerProgress {
    runtime: tokio::runtime::Handle,
    session: zenoh::Session,
    keys: Keys,
    es: std::cell::RefCell<Vec<Option<f64>>>,
}

impl LearnerProgress {
    fn publish(&self, status: LearnerStatus) {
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
        let exec =
            FleetExecutor::new(tokio::runtime::Handle::current(), session.clone(), keys.clone(), e.dof()).await?;
        let alive =
            session.liveliness().declare_token(keys.learner_alive()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        anyhow::Ok((session, exec, alive))
    })?;
    let progress = LearnerProgress {
        runtime: rt.handle().clone(),
        session: session.clone(),
        keys: keys.clone(),
        es: Default::default(),
    };
    let mut exec = pliant_experiment::Persisting::new(exec, &state)
        .with_context(|| format!("state folder {}", state.display()))?;
    let result = run_with(&e, &progress, &mut exec)?;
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

pub fn fleet_up(
    config: &Path,
    place: &Placement,
    out: Option<PathBuf>,
    clock: pliant_fleet::plant::Clock,
) -> Result<()> {
    let e = load(config)?;
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(format!("{}-fleet", e.name)));
    let plan = pliant_fleet::supervisor::FleetPlan {
        exe: std::env::current_exe().context("locating the pliant executable")?,
        config: config.to_path_buf(),
        fleet: place.fleet.clone(),
        robot: place.robot.clone(),
        joints: e.dof(),
        out,
        port: pliant_fleet::supervisor::free_port()?,
        clock,
    };
    eprintln!(
        "fleet: starting learner, plant and {} agents for `{}` on tcp/127.0.0.1:{}",
        plan.joints, e.name, plan.port
    );
    let status = pliant_fleet::supervisor::up(&plan)?;
    if !status.success() {
        anyhow::bail!("the learner exited with {status}");
    }
    Ok(())
}

pub fn fleet_status(place: &Placement, z: &ZenohArgs) -> Result<()> {
    let rt = runtime()?;
    rt.block_on(async {
        let session = bus::open(z).await?;
        let wildcard = Keys::fleet_wildcard(&place.fleet)?;
        let replies = session.liveliness().get(wildcard.clone()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut alive = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                alive.push(sample.key_expr().as_str().to_string());
            }
        }
        alive.sort();
        println!("fleet `{}`: {} live nodes", place.fleet, alive.len());
        for a in &alive {
            println!("  {a}");
        }
        let status = session
            .declare_subscriber(format!("pliant/{}/*/learner/status", place.fleet))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Ok(Ok(sample)) = tokio::time::timeout(std::time::Duration::from_secs(3), status.recv_async()).await {
            let rejects = bus::Rejects::default();
            if let Some(s) = bus::decode_sample::<LearnerStatus>(&sample, &rejects) {
                println!(
                    "learner: case `{}`, trial {}, {}: E = {:?}",
                    s.case,
                    s.trial,
                    s.state,
                    s.e_rad.last().copied().flatten()
                );
            }
        } else {
            println!("learner: no status within 3 s");
        }
        anyhow::Ok(())
    })
}
