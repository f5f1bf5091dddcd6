//! The learner service: runs the experiment's learning trials on the fleet. It is the in-process
//! runner ([`pliant_experiment::run_with`]: gain design, the per-joint update, the learning
//! session, the stopping rule and the divergence guard) with trials executed over zenoh by
//! [`FleetExecutor`]: for trial k it pushes every joint's table, waits for every agent's
//! acknowledgement, announces the trial, and collects every joint's log and the plant's log.
//!
//! A trial whose logs do not all arrive (an agent or the plant died), or that ran on another table
//! than the one sent, is incomplete: nothing is learned from it and it is run again once every
//! node acknowledges again.
//!
//! On a robot whose agents drive their own devices (`pliant learner --joint-actuator`, no plant
//! node) the announcement is followed by every agent's `ready` (its joint at the start pose), then
//! the learner's `trial/go`, and each agent uploads its device's one-joint plant log
//! ([`pliant_node::learner`] merges them).
//!
//! Identification trials (open loop: hold, then a step of one joint) run over the fleet like the
//! learning trials. Not distributed yet (a documented limitation): the impact phase runs on the
//! learner's own copy of the simulator, built from the same config.

use crate::bus::{decode_sample, put, Rejects};
use crate::error::{FleetError, Result};
use pliant_experiment::runner::{diverged, trace_from_logs, trial_start, trial_tables};
use pliant_experiment::{TrialError, TrialExecutor, TrialPlan};
use pliant_msgs::{JointLog, JointReady, Keys, LearnerStatus, PlantLog, TableAck};
use pliant_node::learner::{LogReceipt, RoundOutcome, TrialRound};
use std::time::{Duration, Instant};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

/// How often unacknowledged tables are pushed again.
pub const REPUSH: Duration = Duration::from_secs(1);
/// How long to wait for every node to acknowledge before giving up.
pub const ACK_TIMEOUT: Duration = Duration::from_secs(60);
/// Re-runs of an incomplete trial before the run stops.
const MAX_RERUNS: usize = 5;

/// Publishes every joint's table of `round` on its `ff` key, again every [`REPUSH`], until every
/// agent has acknowledged its table (trial and checksum) on `acks` (a subscription to
/// `keys.all_acks()`); fails after [`ACK_TIMEOUT`] naming the joints that did not answer.
pub async fn deliver_tables(
    session: &Session,
    keys: &Keys,
    acks: &Subscriber<FifoChannelHandler<Sample>>,
    round: &mut TrialRound,
    rejects: &Rejects,
) -> Result<()> {
    let deadline = Instant::now() + ACK_TIMEOUT;
    while !round.all_acknowledged() {
        if Instant::now() > deadline {
            return Err(FleetError::Timeout {
                what: format!("agents {:?} did not acknowledge their tables", round.unacknowledged_joints()),
                after: ACK_TIMEOUT,
            });
        }
        for (i, table) in round.unacknowledged() {
            put(session, &keys.ff(i), table).await?;
        }
        let until = Instant::now() + REPUSH;
        while !round.all_acknowledged() {
            let left = until.saturating_duration_since(Instant::now());
            let Ok(Ok(sample)) = tokio::time::timeout(left, acks.recv_async()).await else {
                break;
            };
            let Some(i) = keys.joint_of(sample.key_expr().as_str()) else { continue };
            if let Some(a) = decode_sample::<TableAck>(&sample, rejects) {
                round.on_ack(i, &a);
            }
        }
    }
    Ok(())
}

/// Waits until a liveliness token on `key` is alive (asking every 200 ms); fails after `timeout`.
pub async fn wait_alive(session: &Session, key: &str, timeout: Duration) -> Result<()> {
    let deadline = Instant::now() + timeout;
    loop {
        let replies = session
            .liveliness()
            .get(key)
            .await
            .map_err(|source| FleetError::Zenoh { what: format!("asking for the liveliness of `{key}`"), source })?;
        let mut alive = false;
        while let Ok(reply) = replies.recv_async().await {
            alive |= reply.result().is_ok();
        }
        if alive {
            return Ok(());
        }
        if Instant::now() > deadline {
            return Err(FleetError::Timeout { what: format!("`{key}` did not come up"), after: timeout });
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The next device log within `left` (never, on a robot with a plant node).
async fn device_log(devices: Option<&DeviceSubscribers>, left: Duration) -> Option<Sample> {
    match devices {
        Some(d) => tokio::time::timeout(left, d.logs.recv_async()).await.ok()?.ok(),
        None => std::future::pending().await,
    }
}

/// Trials over zenoh (see the module docs).
pub struct FleetExecutor {
    runtime: tokio::runtime::Handle,
    session: Session,
    keys: Keys,
    joints: usize,
    acks: Subscriber<FifoChannelHandler<Sample>>,
    logs: Subscriber<FifoChannelHandler<Sample>>,
    plant_logs: Subscriber<FifoChannelHandler<Sample>>,
    /// With agents driving their own devices: their readiness and device logs.
    devices: Option<DeviceSubscribers>,
    /// Liveliness of the robot's plant and agents: a node that dies makes the trial incomplete.
    alive: Subscriber<FifoChannelHandler<Sample>>,
    rejects: std::sync::Arc<Rejects>,
    /// Trials re-run because they were incomplete.
    pub incomplete_trials: u64,
    /// Trials refused by [`Self::admission`] (and run again), in order.
    pub refused: Vec<pliant_experiment::runner::RefusedTrial>,
    refused_count: std::sync::Arc<std::sync::atomic::AtomicU64>,
    admission: pliant_node::Admission,
    /// Attempts announced so far (each announcement carries the next: `TrialStart::attempt`).
    attempts: std::sync::atomic::AtomicU64,
}

struct DeviceSubscribers {
    ready: Subscriber<FifoChannelHandler<Sample>>,
    logs: Subscriber<FifoChannelHandler<Sample>>,
}

/// Where a robot's plant log comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantLogs {
    /// The robot's plant node (`.../plant/log`).
    PlantNode,
    /// Every agent, from the device it drives (`.../joint/<i>/device_log`), after a ready and a go.
    Agents,
}

impl std::fmt::Debug for FleetExecutor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FleetExecutor")
            .field("robot", &self.keys.robot_prefix())
            .field("joints", &self.joints)
            .finish_non_exhaustive()
    }
}

impl FleetExecutor {
    /// Declares the learner's subscriptions for a robot of `joints` joints.
    pub async fn new(
        runtime: tokio::runtime::Handle,
        session: Session,
        keys: Keys,
        joints: usize,
        plant_logs: PlantLogs,
    ) -> Result<Self> {
        let sub = |key: String| {
            let session = session.clone();
            async move {
                let what = format!("subscribing to {key}");
                session.declare_subscriber(key).await.map_err(FleetError::zenoh(what))
            }
        };
        let alive = format!("{}/**/alive", keys.robot_prefix());
        let devices = match plant_logs {
            PlantLogs::PlantNode => None,
            PlantLogs::Agents => Some(DeviceSubscribers {
                ready: sub(keys.all_ready()).await?,
                logs: sub(keys.all_device_logs()).await?,
            }),
        };
        Ok(Self {
            devices,
            acks: sub(keys.all_acks()).await?,
            logs: sub(keys.all_logs()).await?,
            plant_logs: sub(keys.plant_log()).await?,
            alive: session
                .liveliness()
                .declare_subscriber(alive.clone())
                .await
                .map_err(FleetError::zenoh(format!("subscribing to the liveliness of {alive}")))?,
            runtime,
            session,
            keys,
            joints,
            rejects: std::sync::Arc::default(),
            incomplete_trials: 0,
            refused: Vec::new(),
            refused_count: std::sync::Arc::default(),
            admission: pliant_node::Admission::default(),
            attempts: std::sync::atomic::AtomicU64::new(0),
        })
    }

    /// The bounds a trial must keep to be learned from (the config's `[admission]`).
    pub fn with_admission(mut self, admission: pliant_node::Admission) -> Self {
        self.admission = admission;
        self
    }

    /// The count of refused trials, as it grows (for the learner's status).
    pub fn refusals(&self) -> std::sync::Arc<std::sync::atomic::AtomicU64> {
        self.refused_count.clone()
    }

    /// Payloads rejected so far.
    pub fn rejected(&self) -> u64 {
        self.rejects.count()
    }

    /// The counter of rejected payloads (for the learner's [`crate::stats::StatsTask`]).
    pub fn rejects(&self) -> std::sync::Arc<Rejects> {
        self.rejects.clone()
    }

    fn drain(&self) {
        while let Ok(Some(_)) = self.acks.try_recv() {}
        while let Ok(Some(_)) = self.logs.try_recv() {}
        while let Ok(Some(_)) = self.plant_logs.try_recv() {}
        while let Ok(Some(_)) = self.alive.try_recv() {}
        if let Some(d) = &self.devices {
            while let Ok(Some(_)) = d.ready.try_recv() {}
            while let Ok(Some(_)) = d.logs.try_recv() {}
        }
    }

    /// Agents driving their own devices: waits for every joint's `ready` (at most
    /// [`ACK_TIMEOUT`]), then sends the go. `Some` outcome when the trial cannot start.
    async fn ready_and_go(&self, d: &DeviceSubscribers, round: &mut TrialRound) -> Result<Option<RoundOutcome>> {
        let deadline = Instant::now() + ACK_TIMEOUT;
        while !round.all_ready() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                let unready = round.unready_joints();
                return Ok(Some(RoundOutcome::Incomplete(format!(
                    "joints {unready:?} did not reach the start pose within {ACK_TIMEOUT:?}"
                ))));
            }
            tokio::select! {
                s = tokio::time::timeout(left, d.ready.recv_async()) => {
                    let Ok(Ok(sample)) = s else { continue };
                    let Some(i) = self.keys.joint_of(sample.key_expr().as_str()) else { continue };
                    if let Some(r) = decode_sample::<JointReady>(&sample, &self.rejects) {
                        round.on_ready(i, &r);
                    }
                }
                s = self.alive.recv_async() => {
                    let Ok(sample) = s else { continue };
                    if sample.kind() != zenoh::sample::SampleKind::Delete { continue }
                    let what = sample.key_expr().as_str().to_string();
                    return Ok(Some(RoundOutcome::Incomplete(format!("{what} went away before the trial started"))));
                }
            }
        }
        crate::bus::put_control(&self.session, &self.keys.trial_go(), &round.start().go()).await?;
        Ok(None)
    }

    async fn attempt(&self, plan: &TrialPlan<'_>) -> Result<RoundOutcome, TrialError> {
        let fatal = |e: FleetError| TrialError::Transport { message: format!("{e}") };
        self.drain();
        let mut start = trial_start(plan);
        // Each attempt has its own number: a late message of a failed attempt never counts here.
        start.attempt = self.attempts.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        let mut round = TrialRound::new(start.clone(), trial_tables(plan)).with_admission(self.admission);
        if self.devices.is_some() {
            round = round.with_devices();
        }
        // 1. Tables out, until every agent acknowledges this trial's table.
        deliver_tables(&self.session, &self.keys, &self.acks, &mut round, &self.rejects).await.map_err(fatal)?;
        // 2. Wait for the plant to be alive (it may be starting, or restarting), then go. Agents
        // with their own devices: announce, wait until every joint is at the start, then go.
        if self.devices.is_none() {
            wait_alive(&self.session, &self.keys.plant_alive(), ACK_TIMEOUT)
                .await
                .map_err(|e| TrialError::Transport { message: format!("the plant: {e}") })?;
        }
        put(&self.session, &self.keys.trial(), &start).await.map_err(fatal)?;
        if let Some(d) = &self.devices {
            if let Some(outcome) = self.ready_and_go(d, &mut round).await.map_err(fatal)? {
                return Ok(outcome);
            }
        }
        // 3. Logs in. Lockstep needs a round trip per tick: allow 20 ms per tick plus slack (a
        // loaded host: eight robots' 33 processes on two cores took over 5 ms per tick); a node
        // whose liveliness token goes away ends the wait at once.
        let deadline = Instant::now() + Duration::from_secs(10) + Duration::from_millis(20) * start.len as u32;
        while !round.decided() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            let receipt = tokio::select! {
                s = tokio::time::timeout(left, self.logs.recv_async()) => {
                    let Ok(Ok(sample)) = s else { continue };
                    let Some(i) = self.keys.joint_of(sample.key_expr().as_str()) else { continue };
                    let Some(l) = decode_sample::<JointLog>(&sample, &self.rejects) else { continue };
                    round.on_joint_log(i, l)
                }
                s = self.alive.recv_async() => {
                    let Ok(sample) = s else { continue };
                    if sample.kind() != zenoh::sample::SampleKind::Delete { continue }
                    round.on_node_gone(sample.key_expr().as_str())
                }
                s = tokio::time::timeout(left, self.plant_logs.recv_async()) => {
                    let Ok(Ok(sample)) = s else { continue };
                    let Some(p) = decode_sample::<PlantLog>(&sample, &self.rejects) else { continue };
                    round.on_plant_log(p)
                }
                s = device_log(self.devices.as_ref(), left) => {
                    let Some(sample) = s else { continue };
                    let Some(i) = self.keys.joint_of(sample.key_expr().as_str()) else { continue };
                    let Some(p) = decode_sample::<PlantLog>(&sample, &self.rejects) else { continue };
                    round.on_device_log(i, p)
                }
            };
            match receipt {
                LogReceipt::Ended => break,
                LogReceipt::Rejected => {
                    self.rejects.add_one();
                    tracing::warn!(
                        total = self.rejects.count(),
                        trial = start.trial,
                        "rejected a log of another length or joint count than the trial's"
                    );
                }
                _ => {}
            }
        }
        Ok(round.outcome())
    }

    /// Publishes the learner's status (best effort).
    pub fn publish_status(&self, status: &LearnerStatus) {
        let key = self.keys.learner_status();
        if let Err(err) = self.runtime.block_on(crate::bus::put_telemetry(&self.session, &key, status, true)) {
            tracing::warn!(%err, "could not publish the learner status");
        }
    }
}

impl TrialExecutor for FleetExecutor {
    fn run(&mut self, plan: &TrialPlan<'_>) -> Result<pliant_experiment::TrialTrace, TrialError> {
        // Incomplete runs and refused ones of this trial are counted apart:
        // `admission.max_refusals` stops the run with its diagnosis.
        let (mut incomplete, mut refusals) = (0usize, 0usize);
        loop {
            let runtime = self.runtime.clone();
            match runtime.block_on(self.attempt(plan))? {
                RoundOutcome::Done { plant, joints } => return Ok(trace_from_logs(*plant, joints)),
                RoundOutcome::Blowup(b) => return Err(diverged(&b)),
                RoundOutcome::Incomplete(why) => {
                    self.incomplete_trials += 1;
                    incomplete += 1;
                    tracing::warn!(case = plan.case, trial = plan.trial, attempt = incomplete, %why, "trial incomplete: not learning from it, running it again");
                    if incomplete > MAX_RERUNS {
                        return Err(TrialError::Incomplete {
                            trial: plan.trial,
                            attempts: MAX_RERUNS,
                            reason: Some(why),
                        });
                    }
                }
                RoundOutcome::Refused(refusal) => {
                    refusals += 1;
                    let attempt = self.attempts.load(std::sync::atomic::Ordering::Relaxed);
                    tracing::warn!(
                        case = plan.case,
                        trial = plan.trial,
                        attempt,
                        refusals,
                        diagnosis = %refusal.diagnosis,
                        "trial refused ({refusal}): not learning from a disturbed trial"
                    );
                    self.refused_count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    self.refused.push(pliant_experiment::runner::RefusedTrial {
                        case: plan.case.to_string(),
                        phase: trial_start(plan).phase.to_string(),
                        trial: plan.trial,
                        attempt,
                        why: refusal.broken.clone(),
                        diagnosis: refusal.diagnosis.clone(),
                        figures: refusal.figures.clone(),
                    });
                    if refusals >= self.admission.max_refusals {
                        return Err(TrialError::Refused { trial: plan.trial, refusals, last: refusal });
                    }
                }
            }
        }
    }
}
