//! The learner's status on the bus: [`StatusBoard`] publishes a [`LearnerStatus`] after every
//! trial and answers queries with the latest (a [`pliant_experiment::Progress`], so the runner
//! reports to it); [`query`] is the other side, what `pliant fleet status` asks a running fleet.

use crate::bus::{self, decode_sample, Rejects};
use pliant_experiment::{CaseResult, Progress};
use pliant_msgs::{encode, Keys, LearnerState, LearnerStatus};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;
use zenoh::query::Queryable;
use zenoh::{Session, Wait};

/// Errors of the status queries.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StatusError {
    #[error("zenoh: {0}")]
    Zenoh(zenoh::Error),
    #[error(transparent)]
    Key(#[from] pliant_msgs::KeyError),
}

/// Publishes the learner's progress and answers status queries (see the module docs). Progress
/// lines go to stderr, prefixed `learner:`.
pub struct StatusBoard {
    runtime: tokio::runtime::Handle,
    session: Session,
    keys: Keys,
    es: std::cell::RefCell<Vec<Option<f64>>>,
    /// The current case's warm start, when it has one (in every status of the case).
    warm: std::cell::RefCell<Option<pliant_msgs::WarmStartStatus>>,
    latest: Arc<Mutex<Option<LearnerStatus>>>,
    /// Trials refused so far (the executor counts them: [`crate::learner::FleetExecutor::refusals`]).
    refused: Arc<std::sync::atomic::AtomicU64>,
    _queryable: Queryable<()>,
}

impl std::fmt::Debug for StatusBoard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StatusBoard").field("robot", &self.keys.robot_prefix()).finish_non_exhaustive()
    }
}

impl StatusBoard {
    /// Declares the status queryable of `keys`' robot.
    pub fn new(runtime: tokio::runtime::Handle, session: Session, keys: Keys) -> Result<Self, StatusError> {
        let latest: Arc<Mutex<Option<LearnerStatus>>> = Arc::default();
        let queryable = {
            let (latest, key) = (latest.clone(), keys.learner_status());
            session
                .declare_queryable(keys.learner_status())
                .callback(move |query| {
                    let status = latest.lock().unwrap_or_else(PoisonError::into_inner).clone();
                    if let Some(status) = status {
                        let reply = query
                            .reply(&key, encode(&status))
                            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                            .wait();
                        if let Err(err) = reply {
                            tracing::debug!(%err, "could not answer a status query");
                        }
                    }
                })
                .wait()
                .map_err(StatusError::Zenoh)?
        };
        Ok(Self {
            runtime,
            session,
            keys,
            es: Default::default(),
            warm: Default::default(),
            latest,
            refused: Arc::default(),
            _queryable: queryable,
        })
    }

    /// Reports `refused` (a counter of refused trials) in every status.
    pub fn with_refusals(mut self, refused: Arc<std::sync::atomic::AtomicU64>) -> Self {
        self.refused = refused;
        self
    }

    /// The run is over: republishes the latest status with `run` done (every case finished and
    /// the outputs written, `ok`) or failed (the learner stops on an error).
    pub fn finish_run(&self, ok: bool) {
        let latest = self.latest.lock().unwrap_or_else(PoisonError::into_inner).clone();
        let mut status = latest.unwrap_or(LearnerStatus {
            case: String::new(),
            trial: 0,
            e_rad: Vec::new(),
            state: LearnerState::Learning,
            run: LearnerState::Learning,
            refused: 0,
            warm_start: None,
        });
        status.run = if ok { LearnerState::Done } else { LearnerState::Failed };
        // The last status is waited for (a watcher learns the run's end from it).
        self.publish_with(status, false);
    }

    fn publish(&self, status: LearnerStatus) {
        self.publish_with(status, true);
    }

    fn publish_with(&self, mut status: LearnerStatus, droppable: bool) {
        status.refused = self.refused.load(std::sync::atomic::Ordering::Relaxed);
        if status.warm_start.is_none() {
            status.warm_start = self.warm.borrow().clone();
        }
        *self.latest.lock().unwrap_or_else(PoisonError::into_inner) = Some(status.clone());
        let key = self.keys.learner_status();
        if let Err(err) = self.runtime.block_on(bus::put_telemetry(&self.session, &key, &status, droppable)) {
            tracing::warn!(%err, "could not publish the learner status");
        }
    }
}

impl Progress for StatusBoard {
    fn case_started(&self, name: &str, max_iterations: usize) {
        self.es.borrow_mut().clear();
        *self.warm.borrow_mut() = None;
        eprintln!("learner: case `{name}`, up to {max_iterations} trials");
    }
    fn iteration(&self, name: &str, k: usize, e: f64) {
        self.es.borrow_mut().push(e.is_finite().then_some(e));
        eprintln!("learner: {name} trial {k}: E = {e:.4e} rad");
        self.publish(LearnerStatus {
            case: name.into(),
            trial: k as u64,
            e_rad: self.es.borrow().clone(),
            state: LearnerState::Learning,
            run: LearnerState::Learning,
            refused: 0,
            warm_start: None,
        });
    }
    fn case_finished(&self, r: &CaseResult) {
        self.publish(LearnerStatus {
            case: r.name.clone(),
            trial: r.iterations as u64,
            e_rad: r.e.iter().map(|e| e.is_finite().then_some(*e)).collect(),
            state: if r.diverged { LearnerState::Failed } else { LearnerState::Done },
            run: LearnerState::Learning,
            refused: 0,
            warm_start: None,
        });
    }
    fn message(&self, text: &str) {
        eprintln!("learner: {text}");
    }
    fn warm_start(&self, _name: &str, joints: &[pliant_experiment::transfer::JointWarmStart]) {
        *self.warm.borrow_mut() = joints.first().map(|first| pliant_msgs::WarmStartStatus {
            extrapolation: pliant_experiment::transfer::robot_figure(joints.iter().map(|j| j.figure)),
            weight: first.weight,
            restarted_cold: joints.iter().filter(|j| j.restarted_cold).map(|j| j.joint as u32).collect(),
        });
    }
}

/// One robot of a running fleet, as the bus shows it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RobotStatus {
    /// Live nodes, sorted: "joint 0", "learner", "plant".
    pub nodes: Vec<String>,
    /// The learner's latest status, if it answered.
    pub learner: Option<LearnerStatus>,
}

/// What [`query`] found, per robot name.
pub type FleetStatus = BTreeMap<String, RobotStatus>;

/// Asks the fleet `fleet` which nodes are alive (liveliness) and what each learner's latest
/// status is (a query answered by its [`StatusBoard`]); waits `settle` first for `session` to
/// meet the fleet's peers.
pub async fn query(session: &Session, fleet: &str, settle: Duration) -> Result<FleetStatus, StatusError> {
    let any = Keys::any_robot(fleet)?;
    tokio::time::sleep(settle).await;
    let mut robots = FleetStatus::new();
    let replies = session.liveliness().get(Keys::fleet_wildcard(fleet)?).await.map_err(StatusError::Zenoh)?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            if let Some((robot, rest)) = Keys::split_robot(sample.key_expr().as_str()) {
                // `joint/2/alive` -> "joint 2", `plant/alive` -> "plant".
                let node = rest.strip_suffix("/alive").unwrap_or(rest).replace('/', " ");
                robots.entry(robot.to_string()).or_default().nodes.push(node);
            }
        }
    }
    let rejects = Rejects::default();
    let replies =
        session.get(any.learner_status()).timeout(Duration::from_secs(2)).await.map_err(StatusError::Zenoh)?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            let robot = Keys::split_robot(sample.key_expr().as_str()).map(|(r, _)| r.to_string());
            if let (Some(robot), Some(status)) = (robot, decode_sample::<LearnerStatus>(sample, &rejects)) {
                robots.entry(robot).or_default().learner = Some(status);
            }
        }
    }
    for r in robots.values_mut() {
        r.nodes.sort();
    }
    Ok(robots)
}
