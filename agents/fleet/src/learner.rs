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
//! Identification trials (open loop: hold, then a step of one joint) run over the fleet like the
//! learning trials. Not distributed yet (a documented limitation): the impact phase runs on the
//! learner's own copy of the simulator, built from the same config.

use crate::bus::{decode_sample, put, Rejects};
use pliant_control::TrialLog;
use pliant_experiment::{TrialError, TrialExecutor, TrialPlan, TrialTrace};
use pliant_msgs::{JointLog, Keys, LearnerStatus, PlantLog, Table, TableAck, TrialStart};
use pliant_sim::SimError;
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

/// Publishes joint i's table `tables[i]` on its `ff` key, again every [`REPUSH`], until every
/// agent has acknowledged that table (trial and checksum) on `acks` (a subscription to
/// `keys.all_acks()`); fails after [`ACK_TIMEOUT`] naming the joints that did not answer.
pub async fn deliver_tables(
    session: &Session,
    keys: &Keys,
    acks: &Subscriber<FifoChannelHandler<Sample>>,
    tables: &[Table],
    rejects: &Rejects,
) -> anyhow::Result<()> {
    let n = tables.len();
    let mut acked = vec![false; n];
    let deadline = Instant::now() + ACK_TIMEOUT;
    while acked.iter().any(|a| !a) {
        if Instant::now() > deadline {
            let missing: Vec<usize> = (0..n).filter(|i| !acked[*i]).collect();
            anyhow::bail!("agents {missing:?} did not acknowledge their tables within {ACK_TIMEOUT:?}");
        }
        for i in (0..n).filter(|i| !acked[*i]) {
            put(session, &keys.ff(i), &tables[i]).await?;
        }
        let until = Instant::now() + REPUSH;
        while acked.iter().any(|a| !a) {
            let left = until.saturating_duration_since(Instant::now());
            let Ok(Ok(sample)) = tokio::time::timeout(left, acks.recv_async()).await else {
                break;
            };
            let Some(i) = keys.joint_of(sample.key_expr().as_str()).filter(|i| *i < n) else {
                continue;
            };
            if let Some(a) = decode_sample::<TableAck>(&sample, rejects) {
                if a.trial == tables[i].trial && a.checksum == tables[i].checksum {
                    acked[i] = true;
                }
            }
        }
    }
    Ok(())
}

/// Waits until a liveliness token on `key` is alive (asking every 200 ms); fails after `timeout`.
pub async fn wait_alive(session: &Session, key: &str, timeout: Duration) -> anyhow::Result<()> {
    let deadline = Instant::now() + timeout;
    loop {
        let replies = session.liveliness().get(key).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut alive = false;
        while let Ok(reply) = replies.recv_async().await {
            alive |= reply.result().is_ok();
        }
        if alive {
            return Ok(());
        }
        if Instant::now() > deadline {
            anyhow::bail!("`{key}` did not come up within {timeout:?}");
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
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
    /// Liveliness of the robot's plant and agents: a node that dies makes the trial incomplete.
    alive: Subscriber<FifoChannelHandler<Sample>>,
    rejects: Rejects,
    /// Trials re-run because they were incomplete.
    pub incomplete_trials: u64,
}

impl std::fmt::Debug for FleetExecutor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FleetExecutor")
            .field("robot", &self.keys.robot_prefix())
            .field("joints", &self.joints)
            .finish_non_exhaustive()
    }
}

enum Outcome {
    Done(TrialTrace),
    Blowup(SimError),
    Incomplete(String),
}

impl FleetExecutor {
    /// Declares the learner's subscriptions for a robot of `joints` joints.
    pub async fn new(
        runtime: tokio::runtime::Handle,
        session: Session,
        keys: Keys,
        joints: usize,
    ) -> anyhow::Result<Self> {
        let sub = |key: String| {
            let session = session.clone();
            async move { session.declare_subscriber(key).await.map_err(|e| anyhow::anyhow!("{e}")) }
        };
        Ok(Self {
            acks: sub(keys.all_acks()).await?,
            logs: sub(keys.all_logs()).await?,
            plant_logs: sub(keys.plant_log()).await?,
            alive: session
                .liveliness()
                .declare_subscriber(format!("{}/**/alive", keys.robot_prefix()))
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?,
            runtime,
            session,
            keys,
            joints,
            rejects: Rejects::default(),
            incomplete_trials: 0,
        })
    }

    /// Payloads rejected so far.
    pub fn rejected(&self) -> u64 {
        self.rejects.count()
    }

    fn drain(&self) {
        while let Ok(Some(_)) = self.acks.try_recv() {}
        while let Ok(Some(_)) = self.logs.try_recv() {}
        while let Ok(Some(_)) = self.plant_logs.try_recv() {}
        while let Ok(Some(_)) = self.alive.try_recv() {}
    }

    async fn attempt(&self, plan: &TrialPlan<'_>, tables: &[Table]) -> Result<Outcome, TrialError> {
        let n = self.joints;
        let fatal = |e: anyhow::Error| TrialError::Fatal(e.to_string());
        self.drain();
        // 1. Tables out, until every agent acknowledges this trial's table.
        deliver_tables(&self.session, &self.keys, &self.acks, tables, &self.rejects)
            .await
            .map_err(|e| TrialError::Fatal(format!("{e:#}")))?;
        // 2. Wait for the plant to be alive (it may be starting, or restarting), then go.
        wait_alive(&self.session, &self.keys.plant_alive(), ACK_TIMEOUT)
            .await
            .map_err(|e| TrialError::Fatal(format!("the plant: {e:#}")))?;
        let len = plan.references.first().map_or(0, |r| r.len());
        let start = TrialStart {
            trial: plan.trial as u64,
            len: len as u64,
            dt_s: plan.dt_s,
            q0_rad: plan.q0.to_vec(),
            episode: plan.episode,
        };
        put(&self.session, &self.keys.trial(), &start).await.map_err(fatal)?;
        // 3. Logs in. Lockstep needs a round trip per tick: allow 5 ms per tick plus slack; a node
        // whose liveliness token goes away ends the wait at once.
        let deadline = Instant::now() + Duration::from_secs(10) + Duration::from_millis(5) * len as u32;
        let mut logs: Vec<Option<JointLog>> = vec![None; n];
        let mut plant: Option<PlantLog> = None;
        while logs.iter().any(Option::is_none) || plant.is_none() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                let missing: Vec<usize> = (0..n).filter(|i| logs[*i].is_none()).collect();
                return Ok(Outcome::Incomplete(format!(
                    "no log from joints {missing:?}{}",
                    if plant.is_none() { " nor from the plant" } else { "" }
                )));
            }
            tokio::select! {
                s = tokio::time::timeout(left, self.logs.recv_async()) => {
                    let Ok(Ok(sample)) = s else { continue };
                    let Some(i) = self.keys.joint_of(sample.key_expr().as_str()).filter(|i| *i < n) else { continue };
                    if let Some(l) = decode_sample::<JointLog>(&sample, &self.rejects) {
                        if l.trial == start.trial {
                            if l.table_checksum != tables[i].checksum {
                                return Ok(Outcome::Incomplete(format!("joint {i} ran on another table")));
                            }
                            logs[i] = Some(l);
                        }
                    }
                }
                s = self.alive.recv_async() => {
                    if let Ok(sample) = s {
                        if sample.kind() == zenoh::sample::SampleKind::Delete {
                            return Ok(Outcome::Incomplete(format!("{} went away during the trial", sample.key_expr())));
                        }
                    }
                }
                s = tokio::time::timeout(left, self.plant_logs.recv_async()) => {
                    let Ok(Ok(sample)) = s else { continue };
                    if let Some(p) = decode_sample::<PlantLog>(&sample, &self.rejects) {
                        if p.trial == start.trial {
                            if let Some(b) = &p.blowup {
                                return Ok(Outcome::Blowup(SimError::Diverged { t_s: b.t_s, joint: b.joint as usize, q: b.q_rad, qd: b.qd_rad_per_s }));
                            }
                            if p.q_true_rad.len() != n || p.q_true_rad.iter().any(|q| q.len() != len) {
                                return Ok(Outcome::Incomplete("plant log of the wrong size".into()));
                            }
                            plant = Some(p);
                        }
                    }
                }
            }
        }
        let (Some(plant), logs) = (plant, logs.into_iter().flatten().collect::<Vec<_>>()) else {
            return Ok(Outcome::Incomplete("logs missing".into()));
        };
        let mut trace = TrialTrace {
            clamped_ticks: plant.clamped_ticks,
            late_commands: plant.late_commands,
            deadline_misses: plant.deadline_misses,
            tick_lateness_p99_us: plant.tick_lateness_us[1],
            tick_lateness_max_us: plant.tick_lateness_us[2],
            ..TrialTrace::default()
        };
        for (i, l) in logs.into_iter().enumerate() {
            // Learn from what reached the actuator (the plant's deflection limiter may clamp).
            trace.logs.push(TrialLog { q: l.q_rad, qd: l.qd_rad_per_s, r: plant.r_applied_rad[i].clone() });
            trace.feedforward.push(l.r_ff_rad);
        }
        trace.q_true = plant.q_true_rad;
        Ok(Outcome::Done(trace))
    }

    /// Publishes the learner's status (best effort).
    pub fn publish_status(&self, status: &LearnerStatus) {
        let key = self.keys.learner_status();
        if let Err(err) = self.runtime.block_on(put(&self.session, &key, status)) {
            tracing::warn!(%err, "could not publish the learner status");
        }
    }
}

impl TrialExecutor for FleetExecutor {
    fn run(&mut self, plan: &TrialPlan<'_>) -> Result<TrialTrace, TrialError> {
        let tables: Vec<Table> = (0..self.joints)
            .map(|i| {
                Table::new(
                    plan.trial as u64,
                    plan.dt_s,
                    plan.tables[i].clone(),
                    plan.gains[i].kp_on.clone(),
                    plan.gains[i].kd_on.clone(),
                    plan.references[i].value.clone(),
                    plan.references[i].rate.clone(),
                    plan.stiffness[i].clone(),
                )
            })
            .collect();
        for attempt in 0..=MAX_RERUNS {
            let runtime = self.runtime.clone();
            match runtime.block_on(self.attempt(plan, &tables))? {
                Outcome::Done(trace) => return Ok(trace),
                Outcome::Blowup(err) => return Err(TrialError::Diverged(err)),
                Outcome::Incomplete(why) => {
                    self.incomplete_trials += 1;
                    tracing::warn!(case = plan.case, trial = plan.trial, attempt, %why, "trial incomplete: not learning from it, running it again");
                }
            }
        }
        Err(TrialError::Fatal(format!("trial {} stayed incomplete after {MAX_RERUNS} re-runs", plan.trial)))
    }
}
