//! One joint's agent on zenoh: a thin adapter around [`pliant_node::JointAgent`], which holds the
//! behaviour (tables, trials, the online law (24), the trial log, ordering rules, the plant's
//! liveliness; see its docs). This module decodes, calls the core and publishes what it returns.
//!
//! The per-tick path runs in the zenoh callback of the encoder subscription: decode the reading,
//! call [`JointAgent::on_reading`], publish the command (express) and the state (only when anyone
//! subscribes to it). No executor hop lies between a reading and its command. Tables (each
//! acknowledged on `joint/<i>/ack`), trial announcements, the plant's liveliness and log uploads
//! go through the async loop, and so do mode requests: a queryable on `joint/<i>/mode` takes a
//! [`ModeRequest`] and answers the [`ModeReply`] (a malformed request is counted and answered with
//! an error reply saying why). The agent's load model for `teach` and `hold` is fitted at start-up
//! from the robot file ([`pliant_experiment::teach`]).
//!
//! The actuator is chosen with [`crate::actuators::AgentActuator`]: the plant node over zenoh (this module), or a
//! device on the agent's own node ([`crate::device_agent`], the same core through
//! [`pliant_node::LocalJoint`]).

use crate::bus::{control_publisher, decode_sample, put, telemetry_publisher, Rejects};
use crate::error::{FleetError, Result};
use pliant_experiment::Experiment;
use pliant_msgs::{
    decode, encode, JointLog, Keys, ModeRequest, Sensor, State, StateBatch, Table, TrialStart, STATE_BATCH,
};
use pliant_node::agent::{JointAgent, PlantLiveliness, Tick, Warning};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use zenoh::matching::MatchingListener;
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

/// Telemetry buffer of a joint's states (a few seconds at 1 kHz): what a congested watcher has not
/// taken by then is dropped, and counted.
pub(crate) const STATE_BUFFER: usize = 4096;

/// A joint's `state` and `states` (batch) telemetry: published by a thread of its own
/// ([`crate::bus::Telemetry`]) and only while someone subscribes (zenoh's matching status;
/// without subscribers nothing is even copied). The control thread only offers each tick's state
/// to a bounded buffer: a slow or stuck watcher never delays a command.
pub(crate) struct StateOut {
    state_wanted: Arc<AtomicBool>,
    batch_wanted: Arc<AtomicBool>,
    stream: crate::bus::Telemetry<(State, bool)>,
    listeners: Vec<MatchingListener<()>>,
    joint: usize,
    reported_dropped: u64,
}

impl StateOut {
    pub(crate) async fn declare(session: &Session, keys: &Keys, joint: usize) -> Result<Self> {
        let watched = |publisher: Publisher<'static>, key: String| async move {
            let wanted = Arc::new(AtomicBool::new(false));
            let flag = wanted.clone();
            let listener = publisher
                .matching_listener()
                .callback(move |m| flag.store(m.matching(), Ordering::Relaxed))
                .await
                .map_err(FleetError::zenoh(format!("declaring a matching listener on {key}")))?;
            Ok::<_, FleetError>((publisher, wanted, listener))
        };
        // Per-tick states are dropped under congestion; batches (what recorders take) are not:
        // they block the telemetry thread, whose bounded buffer then drops (a gap in `seq`).
        let (state_pub, state_wanted, l1) =
            watched(telemetry_publisher(session, keys.state(joint), true).await?, keys.state(joint)).await?;
        let (batches, batch_wanted, l2) =
            watched(telemetry_publisher(session, keys.state_batches(joint), false).await?, keys.state_batches(joint))
                .await?;
        let (want_state, want_batch) = (state_wanted.clone(), batch_wanted.clone());
        let mut batch: Vec<State> = Vec::with_capacity(STATE_BATCH);
        let stream = crate::bus::Telemetry::spawn(
            format!("joint {joint} telemetry"),
            STATE_BUFFER,
            move |(state, last): (State, bool)| {
                if want_batch.load(Ordering::Relaxed) {
                    // A trial's last state may have been dropped: its batch goes before the next
                    // trial's first state, never mixed with it.
                    if batch.first().is_some_and(|s: &State| s.trial != state.trial) {
                        let full = StateBatch { states: std::mem::take(&mut batch) };
                        if let Err(err) = batches.put(encode(&full)).wait() {
                            tracing::debug!(joint, %err, "could not publish a state batch");
                        }
                    }
                    batch.push(state.clone());
                    if batch.len() >= STATE_BATCH || last {
                        let full = StateBatch { states: std::mem::take(&mut batch) };
                        if let Err(err) = batches.put(encode(&full)).wait() {
                            tracing::debug!(joint, %err, "could not publish a state batch");
                        }
                    }
                } else {
                    batch.clear();
                }
                if want_state.load(Ordering::Relaxed) {
                    if let Err(err) = state_pub.put(encode(&state)).wait() {
                        tracing::debug!(joint, %err, "could not publish the state");
                    }
                }
            },
        )?;
        Ok(Self { state_wanted, batch_wanted, stream, listeners: vec![l1, l2], joint, reported_dropped: 0 })
    }

    /// Offers a tick's state to the telemetry thread (`last`: the trial's last tick, which
    /// flushes the batch). Never blocks.
    pub(crate) fn publish(&mut self, state: State, last: bool) {
        if self.state_wanted.load(Ordering::Relaxed) || self.batch_wanted.load(Ordering::Relaxed) {
            let (trial, joint) = (state.trial, self.joint);
            self.stream.offer((state, last));
            let dropped = self.stream.dropped();
            // Said at a trial's end, and every 1000 during a free run (a take).
            if dropped > self.reported_dropped && (last || dropped - self.reported_dropped >= 1000) {
                tracing::info!(
                    joint,
                    trial,
                    dropped = dropped - self.reported_dropped,
                    total = dropped,
                    "a watcher too slow for the rate: states dropped from the telemetry buffer (control unaffected)"
                );
                self.reported_dropped = dropped;
            }
        }
    }

    /// The matching listeners, to undeclare with [`undeclare_listeners`] before the publishers
    /// they watch go (zenoh complains otherwise).
    pub(crate) fn take_listeners(&mut self) -> Vec<MatchingListener<()>> {
        std::mem::take(&mut self.listeners)
    }
}

/// Undeclares matching listeners taken with [`StateOut::take_listeners`].
pub(crate) async fn undeclare_listeners(listeners: Vec<MatchingListener<()>>) -> Result<()> {
    {
        for listener in listeners {
            listener.undeclare().await.map_err(FleetError::zenoh("undeclaring a matching listener on a state key"))?;
        }
        Ok(())
    }
}

/// The core and the per-tick publishers, shared by the reading callback and the async loop.
struct Node {
    agent: JointAgent,
    motor: Publisher<'static>,
    states: StateOut,
}

impl Node {
    /// Publishes what a tick produced; returns the trial's log when it finished.
    fn publish(&mut self, tick: Tick) -> Option<JointLog> {
        let joint = self.agent.joint();
        if tick.device_silent {
            tracing::warn!(
                joint,
                trial = tick.motor.trial,
                seq = tick.motor.seq,
                total = self.agent.stats().device_stale,
                "the joint's device did not answer: its last reading is repeated"
            );
        }
        if let Err(err) = self.motor.put(encode(&tick.motor)).wait() {
            tracing::warn!(joint, %err, "could not publish a command");
        }
        self.states.publish(tick.state, tick.finished.is_some());
        tick.finished
    }
}

fn warn(joint: usize, warnings: &[Warning]) {
    for w in warnings {
        tracing::warn!(joint, "{w}");
    }
}

/// What every joint agent shows the fleet, whatever drives its actuator: its counters on
/// `joint/<i>/stats` and its liveliness token `joint/<i>/alive`. Dropping the token leaves.
pub(crate) async fn joint_presence(
    session: &Session,
    keys: &Keys,
    joint: usize,
    rejects: Arc<Rejects>,
) -> Result<(crate::stats::StatsTask, zenoh::liveliness::LivelinessToken)> {
    let stats = crate::stats::StatsTask::spawn(
        session,
        keys.joint_stats(joint),
        format!("{}.agent{joint}", keys.robot()),
        rejects,
    );
    let alive = session
        .liveliness()
        .declare_token(keys.joint_alive(joint))
        .await
        .map_err(FleetError::zenoh(format!("declaring the liveliness token {}", keys.joint_alive(joint))))?;
    Ok((stats, alive))
}

/// Decodes a table and checks it against this node's period and bounds: a table of another
/// period or an unbounded length is refused (counted, logged), never acknowledged.
pub(crate) fn accepted_table(
    sample: &zenoh::sample::Sample,
    joint: usize,
    dt_s: f64,
    rejects: &Rejects,
) -> Option<Table> {
    let t = decode_sample::<Table>(sample, rejects)?;
    if let Err(why) = t.check_for(dt_s) {
        rejects.add_one();
        tracing::warn!(joint, %why, total = rejects.count(), "rejected a table");
        return None;
    }
    Some(t)
}

/// Decodes a trial announcement and checks it against this node's robot and period (refused,
/// counted and logged otherwise).
pub(crate) fn accepted_start(
    sample: &zenoh::sample::Sample,
    joint: usize,
    e: &Experiment,
    rejects: &Rejects,
) -> Option<TrialStart> {
    let start = decode_sample::<TrialStart>(sample, rejects)?;
    if let Err(why) = start.check_for(e.dof(), e.grid.dt_s) {
        rejects.add_one();
        tracing::warn!(joint, %why, total = rejects.count(), "rejected a trial announcement");
        return None;
    }
    Some(start)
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
    let (stats, _alive) = joint_presence(&session, &keys, joint, rejects.clone()).await?;
    let tables = session
        .declare_subscriber(keys.ff(joint))
        .await
        .map_err(FleetError::zenoh(format!("subscribing to {}", keys.ff(joint))))?;
    let trials = session
        .declare_subscriber(keys.trial())
        .await
        .map_err(FleetError::zenoh(format!("subscribing to {}", keys.trial())))?;
    let holding = pliant_experiment::teach::holding_models(e)?;
    let setup = pliant_experiment::teach::teach_setup(e, joint, holding[joint]);
    tracing::debug!(joint, model = ?setup.holding, "load model for teach and hold");
    let modes = session
        .declare_queryable(keys.mode(joint))
        .await
        .map_err(FleetError::zenoh(format!("declaring the mode queryable on {}", keys.mode(joint))))?;
    let state = Arc::new(Mutex::new(Node {
        agent: JointAgent::new(joint, e.sensors.clone()).with_teach(setup, e.grid.dt_s),
        motor: control_publisher(&session, keys.motor(joint)).await?,
        states: StateOut::declare(&session, &keys, joint).await?,
    }));
    let (done_tx, mut done_rx) = tokio::sync::mpsc::unbounded_channel::<JointLog>();
    let _readings = {
        let (state, rejects, done_tx) = (state.clone(), rejects.clone(), done_tx.clone());
        session
            .declare_subscriber(keys.sensor(joint))
            .callback(move |sample| {
                let Some(m) = decode_sample::<Sensor>(&sample, &rejects) else { return };
                let mut node = state.lock().unwrap_or_else(PoisonError::into_inner);
                let Some(tick) = node.agent.on_reading(m) else { return };
                if let Some(log) = node.publish(tick) {
                    let _ = done_tx.send(log);
                }
            })
            .await
            .map_err(FleetError::zenoh(format!("subscribing to {}", keys.sensor(joint))))?
    };
    let plant_alive = session
        .liveliness()
        .declare_subscriber(keys.plant_alive())
        .history(true)
        .await
        .map_err(FleetError::zenoh(format!("subscribing to the liveliness of {}", keys.plant_alive())))?;
    tracing::info!(joint, robot = keys.robot_prefix(), "agent up");
    let lock = || state.lock().unwrap_or_else(PoisonError::into_inner);
    let outcome: Result<()> = loop {
        tokio::select! {
            _ = shutdown.changed() => break Ok(()),
            s = tables.recv_async() => {
                let Ok(sample) = s else { break Ok(()) };
                let Some(t) = accepted_table(&sample, joint, e.grid.dt_s, &rejects) else { continue };
                let ack = lock().agent.on_table(t);
                put(&session, &keys.ack(joint), &ack).await?;
            }
            s = trials.recv_async() => {
                let Ok(sample) = s else { break Ok(()) };
                let Some(start) = accepted_start(&sample, joint, e, &rejects) else { continue };
                let done = {
                    let mut node = lock();
                    let (warnings, tick) = node.agent.on_trial(start);
                    warn(joint, &warnings);
                    tick.and_then(|t| node.publish(t))
                };
                if let Some(log) = done {
                    let _ = done_tx.send(log);
                }
            }
            s = plant_alive.recv_async() => {
                let Ok(sample) = s else { break Ok(()) };
                if sample.kind() == zenoh::sample::SampleKind::Delete {
                    match lock().agent.on_plant(PlantLiveliness::Gone) {
                        Some(w) => tracing::warn!(joint, "the plant went away: waiting for it ({w})"),
                        // Between trials (a planned stop, a restart): nothing was lost.
                        None => tracing::info!(joint, "the plant went away: waiting for it (no trial was running)"),
                    }
                } else {
                    lock().agent.on_plant(PlantLiveliness::Up);
                    tracing::info!(joint, "plant is up");
                }
            }
            q = modes.recv_async() => {
                let Ok(query) = q else { break Ok(()) };
                let request = query.payload().map(|p| decode::<ModeRequest>(&p.to_bytes()));
                let sent = match request {
                    Some(Ok(request)) => {
                        let reply = lock().agent.on_mode(&request);
                        match &reply.reason {
                            None => tracing::info!(joint, mode = %reply.mode, ramp_s = request.ramp_s, "mode switched"),
                            Some(why) => tracing::warn!(joint, wanted = %request.mode, "mode change refused: {why}"),
                        }
                        query.reply(keys.mode(joint), encode(&reply)).encoding(zenoh::bytes::Encoding::APPLICATION_JSON).await
                    }
                    other => {
                        rejects.add_one();
                        let why = match other {
                            Some(Err(e)) => e.to_string(),
                            _ => "a mode query carries a `mode_request` payload".into(),
                        };
                        tracing::warn!(joint, %why, total = rejects.count(), "rejected a mode query");
                        query.reply_err(why.into_bytes()).encoding(zenoh::bytes::Encoding::TEXT_PLAIN).await
                    }
                };
                if let Err(err) = sent {
                    tracing::warn!(joint, %err, "could not answer a mode query");
                }
            }
            Some(log) = done_rx.recv() => {
                put(&session, &keys.log(joint), &log).await?;
                tracing::debug!(joint, trial = log.trial, rejected = rejects.count(), stats = ?lock().agent.stats(), "trial log uploaded");
            }
        }
    };
    let listeners = lock().states.take_listeners();
    undeclare_listeners(listeners).await?;
    stats.finish().await;
    outcome
}
