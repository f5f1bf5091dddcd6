//! One joint's agent: holds the feedforward table and gains of the current trial, runs the online
//! law (24) on its own joint's encoder readings, publishes its state each tick (when anyone
//! subscribes to it), and uploads the trial's log in one message at the end. It never uses
//! another joint's data.
//!
//! The per-tick path runs in the zenoh callback of the encoder subscription: decode the reading,
//! compute the command, publish it (express), publish the state. No executor hop lies between a
//! reading and its command. Tables, trial announcements and log uploads go through the async loop.
//!
//! Tables: a [`Table`] is acknowledged once it decodes with a matching checksum. When a trial
//! starts, the agent runs it on the table for that trial; if there is none (stale or missing), it
//! runs on its last valid table of the same length and says so (`table_trial` in its log differs
//! from the trial), and if it has none it sits the trial out.
//!
//! The plant: the agent watches the plant's liveliness token. When the plant goes away the agent
//! drops the running trial (its readings will not come) and waits, saying so; when the plant is
//! back it says so and takes the next announcement.
//!
//! Ordering: the announcement comes from the learner and the first reading from the plant, on
//! different links, so the reading can arrive first. A first reading (`seq` 0) of a trial that has
//! not started here is kept and applied as soon as its announcement arrives.

use crate::bus::{decode_sample, publisher, put, Rejects};
use anyhow::Result;
use pliant_control::law::online_command;
use pliant_experiment::Experiment;
use pliant_model::{SensorConfig, VelocityFilter};
use pliant_msgs::{encode, JointLog, Keys, Motor, Sensor, State, Table, TableAck, TrialStart};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

struct Running {
    start: TrialStart,
    table: Table,
    filter: VelocityFilter,
    log: JointLog,
}

/// What the agent holds between ticks (shared by the reading callback and the async loop).
struct Joint {
    joint: usize,
    sensors: SensorConfig,
    latest: Option<Table>,
    running: Option<Running>,
    /// A first reading that overtook its trial's announcement.
    early: Option<Sensor>,
    motor: Publisher<'static>,
    state: Publisher<'static>,
    /// Whether anyone subscribes to the state (zenoh's matching status): without subscribers the
    /// state is not even encoded (zenoh would drop it anyway).
    state_wanted: Arc<AtomicBool>,
}

impl Joint {
    /// Starts trial `start` on the right table (see the module docs); applies a kept first reading.
    /// Returns the finished log if that reading completed the trial (a one-tick trial).
    fn start(&mut self, start: TrialStart) -> Option<JointLog> {
        let joint = self.joint;
        let table = match &self.latest {
            Some(t) if t.trial == start.trial && t.len == start.len => t.clone(),
            Some(t) if t.len == start.len => {
                tracing::warn!(
                    joint,
                    trial = start.trial,
                    table_trial = t.trial,
                    "no table for this trial: running on the last valid one"
                );
                t.clone()
            }
            _ => {
                tracing::warn!(
                    joint,
                    trial = start.trial,
                    "no valid table of the right length: sitting this trial out"
                );
                self.running = None;
                return None;
            }
        };
        let len = start.len as usize;
        self.running = Some(Running {
            log: JointLog {
                trial: start.trial,
                len: start.len,
                table_checksum: table.checksum,
                q_rad: Vec::with_capacity(len),
                qd_rad_per_s: Vec::with_capacity(len),
                r_rad: Vec::with_capacity(len),
                r_ff_rad: Vec::with_capacity(len),
            },
            filter: VelocityFilter::new(&self.sensors, start.dt_s),
            start,
            table,
        });
        match self.early.take() {
            Some(m) if m.trial == self.running.as_ref().map_or(0, |r| r.start.trial) => self.reading(m),
            _ => None,
        }
    }

    /// One tick: the command for reading `m`, published with the state. Returns the trial's log
    /// when this was its last tick.
    fn reading(&mut self, m: Sensor) -> Option<JointLog> {
        let Some(run) = self.running.as_mut() else {
            if m.seq == 0 {
                self.early = Some(m);
            }
            return None;
        };
        let j = m.seq as usize;
        if m.trial != run.start.trial || j != run.log.q_rad.len() || j >= run.table.r_ff_rad.len() {
            if m.trial > run.start.trial && m.seq == 0 {
                self.early = Some(m);
            }
            return None;
        }
        let qd = if j == 0 { run.filter.reset(m.q_rad) } else { run.filter.update(m.q_rad) };
        let t = &run.table;
        let r =
            online_command(t.r_ff_rad[j], t.kp_on[j], t.kd_on[j], t.qhat_rad[j], t.qhat_rate_rad_per_s[j], m.q_rad, qd);
        let motor = Motor { trial: m.trial, seq: m.seq, r_rad: r, d_rad: t.d_rad[j] };
        if let Err(err) = self.motor.put(encode(&motor)).wait() {
            tracing::warn!(joint = self.joint, %err, "could not publish a command");
        }
        if self.state_wanted.load(Ordering::Relaxed) {
            let state = State {
                trial: m.trial,
                seq: m.seq,
                t_s: m.t_s,
                q_rad: m.q_rad,
                qd_rad_per_s: qd,
                r_rad: r,
                d_rad: t.d_rad[j],
                e_rad: t.qhat_rad[j] - m.q_rad,
                e_rate_rad_per_s: t.qhat_rate_rad_per_s[j] - qd,
            };
            if let Err(err) = self.state.put(encode(&state)).wait() {
                tracing::debug!(joint = self.joint, %err, "could not publish the state");
            }
        }
        run.log.q_rad.push(m.q_rad);
        run.log.qd_rad_per_s.push(qd);
        run.log.r_rad.push(r);
        run.log.r_ff_rad.push(t.r_ff_rad[j]);
        if run.log.q_rad.len() == run.start.len as usize {
            return self.running.take().map(|done| done.log);
        }
        None
    }
}

/// Runs joint `joint`'s agent until the session closes or `shutdown` fires.
pub async fn run(
    session: Session,
    e: &Experiment,
    keys: Keys,
    joint: usize,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) -> Result<()> {
    let rejects = Arc::new(Rejects::default());
    let _alive =
        session.liveliness().declare_token(keys.joint_alive(joint)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let tables = session.declare_subscriber(keys.ff(joint)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let trials = session.declare_subscriber(keys.trial()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let state_publisher = publisher(&session, keys.state(joint), true).await?;
    let state_wanted = Arc::new(AtomicBool::new(false));
    let _state_matching = {
        let wanted = state_wanted.clone();
        state_publisher
            .matching_listener()
            .callback(move |m| wanted.store(m.matching(), Ordering::Relaxed))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?
    };
    let state = Arc::new(Mutex::new(Joint {
        joint,
        sensors: e.sensors.clone(),
        latest: None,
        running: None,
        early: None,
        motor: publisher(&session, keys.motor(joint), false).await?,
        state: state_publisher,
        state_wanted,
    }));
    let (done_tx, mut done_rx) = tokio::sync::mpsc::unbounded_channel::<JointLog>();
    let _readings = {
        let (state, rejects, done_tx) = (state.clone(), rejects.clone(), done_tx.clone());
        session
            .declare_subscriber(keys.sensor(joint))
            .callback(move |sample| {
                let Some(m) = decode_sample::<Sensor>(&sample, &rejects) else { return };
                let done = state.lock().unwrap_or_else(PoisonError::into_inner).reading(m);
                if let Some(log) = done {
                    let _ = done_tx.send(log);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?
    };
    let plant_alive = session
        .liveliness()
        .declare_subscriber(keys.plant_alive())
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    tracing::info!(joint, robot = keys.robot_prefix(), "agent up");
    let lock = || state.lock().unwrap_or_else(PoisonError::into_inner);
    loop {
        tokio::select! {
            _ = shutdown.changed() => return Ok(()),
            s = tables.recv_async() => {
                let Ok(sample) = s else { return Ok(()) };
                if let Some(t) = decode_sample::<Table>(&sample, &rejects) {
                    put(&session, &keys.ack(joint), &TableAck { trial: t.trial, len: t.len, checksum: t.checksum }).await?;
                    lock().latest = Some(t);
                }
            }
            s = trials.recv_async() => {
                let Ok(sample) = s else { return Ok(()) };
                let Some(start) = decode_sample::<TrialStart>(&sample, &rejects) else { continue };
                let done = lock().start(start);
                if let Some(log) = done {
                    let _ = done_tx.send(log);
                }
            }
            s = plant_alive.recv_async() => {
                let Ok(sample) = s else { return Ok(()) };
                if sample.kind() == zenoh::sample::SampleKind::Delete {
                    let dropped = lock().running.take().map(|r| r.start.trial);
                    tracing::warn!(joint, ?dropped, "the plant went away: waiting for it");
                } else {
                    tracing::info!(joint, "plant is up");
                }
            }
            Some(log) = done_rx.recv() => {
                put(&session, &keys.log(joint), &log).await?;
                tracing::debug!(joint, trial = log.trial, rejected = rejects.count(), "trial log uploaded");
            }
        }
    }
}
