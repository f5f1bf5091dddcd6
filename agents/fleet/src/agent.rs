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
//! The actuator is chosen with [`ActuatorChoice`]: today the plant node over zenoh; a device
//! driver on the agent's own node drives the same core through [`pliant_node::LocalJoint`].

use crate::bus::{batched_publisher, decode_sample, publisher, put, Rejects};
use crate::error::{FleetError, Result};
use pliant_experiment::Experiment;
use pliant_msgs::{
    decode, encode, JointLog, Keys, ModeRequest, Sensor, State, StateBatch, Table, TrialStart, STATE_BATCH,
};
use pliant_node::agent::{JointAgent, PlantLiveliness, Tick, Warning};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use zenoh::pubsub::Publisher;
use zenoh::{Session, Wait};

/// Where a joint agent's actuator is (`pliant agent --actuator`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ActuatorChoice {
    /// The fleet's plant node: encoder readings arrive on `joint/<i>/sensor`, commands leave on
    /// `joint/<i>/motor` (the simulator, or a driver node that owns a bus of devices).
    #[default]
    SimOverZenoh,
}

/// The core and the per-tick publishers, shared by the reading callback and the async loop.
struct Node {
    agent: JointAgent,
    motor: Publisher<'static>,
    state: Publisher<'static>,
    /// Whether anyone subscribes to the state (zenoh's matching status): without subscribers the
    /// state is not even encoded (zenoh would drop it anyway).
    state_wanted: Arc<AtomicBool>,
    /// The state batches, likewise only while someone subscribes.
    batches: Publisher<'static>,
    batch_wanted: Arc<AtomicBool>,
    batch: Vec<State>,
}

impl Node {
    /// Publishes what a tick produced; returns the trial's log when it finished.
    fn publish(&mut self, tick: Tick) -> Option<JointLog> {
        let joint = self.agent.joint();
        if let Err(err) = self.motor.put(encode(&tick.motor)).wait() {
            tracing::warn!(joint, %err, "could not publish a command");
        }
        if self.state_wanted.load(Ordering::Relaxed) {
            if let Err(err) = self.state.put(encode(&tick.state)).wait() {
                tracing::debug!(joint, %err, "could not publish the state");
            }
        }
        if self.batch_wanted.load(Ordering::Relaxed) {
            self.batch.push(tick.state);
            if self.batch.len() >= STATE_BATCH || tick.finished.is_some() {
                let batch = StateBatch { states: std::mem::take(&mut self.batch) };
                if let Err(err) = self.batches.put(encode(&batch)).wait() {
                    tracing::debug!(joint, %err, "could not publish a state batch");
                }
            }
        } else {
            self.batch.clear();
        }
        tick.finished
    }
}

fn warn(joint: usize, warnings: &[Warning]) {
    for w in warnings {
        tracing::warn!(joint, "{w}");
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
    let stats = crate::stats::StatsTask::spawn(
        &session,
        keys.joint_stats(joint),
        format!("{}.agent{joint}", keys.robot()),
        rejects.clone(),
    );
    let _alive = session
        .liveliness()
        .declare_token(keys.joint_alive(joint))
        .await
        .map_err(FleetError::zenoh(format!("declaring the liveliness token {}", keys.joint_alive(joint))))?;
    let tables = session
        .declare_subscriber(keys.ff(joint))
        .await
        .map_err(FleetError::zenoh(format!("subscribing to {}", keys.ff(joint))))?;
    let trials = session
        .declare_subscriber(keys.trial())
        .await
        .map_err(FleetError::zenoh(format!("subscribing to {}", keys.trial())))?;
    let state_publisher = batched_publisher(&session, keys.state(joint)).await?;
    let state_wanted = Arc::new(AtomicBool::new(false));
    let state_matching = {
        let wanted = state_wanted.clone();
        state_publisher
            .matching_listener()
            .callback(move |m| wanted.store(m.matching(), Ordering::Relaxed))
            .await
            .map_err(FleetError::zenoh(format!("declaring a matching listener on {}", keys.state(joint))))?
    };
    let holding = pliant_experiment::teach::holding_models(e)?;
    let setup = pliant_experiment::teach::teach_setup(e, joint, holding[joint]);
    tracing::debug!(joint, model = ?setup.holding, "load model for teach and hold");
    let modes = session
        .declare_queryable(keys.mode(joint))
        .await
        .map_err(FleetError::zenoh(format!("declaring the mode queryable on {}", keys.mode(joint))))?;
    let batch_publisher = batched_publisher(&session, keys.state_batches(joint)).await?;
    let batch_wanted = Arc::new(AtomicBool::new(false));
    let batch_matching = {
        let wanted = batch_wanted.clone();
        batch_publisher
            .matching_listener()
            .callback(move |m| wanted.store(m.matching(), Ordering::Relaxed))
            .await
            .map_err(FleetError::zenoh(format!("declaring a matching listener on {}", keys.state_batches(joint))))?
    };
    let state = Arc::new(Mutex::new(Node {
        agent: JointAgent::new(joint, e.sensors.clone()).with_teach(setup, e.grid.dt_s),
        motor: publisher(&session, keys.motor(joint), false).await?,
        state: state_publisher,
        state_wanted,
        batches: batch_publisher,
        batch_wanted,
        batch: Vec::with_capacity(STATE_BATCH),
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
                let Some(t) = decode_sample::<Table>(&sample, &rejects) else { continue };
                // A table of another period or an unbounded length is refused, not acknowledged.
                if let Err(why) = t.check_for(e.grid.dt_s) {
                    rejects.add_one();
                    tracing::warn!(joint, %why, total = rejects.count(), "rejected a table");
                    continue;
                }
                let ack = lock().agent.on_table(t);
                put(&session, &keys.ack(joint), &ack).await?;
            }
            s = trials.recv_async() => {
                let Ok(sample) = s else { break Ok(()) };
                let Some(start) = decode_sample::<TrialStart>(&sample, &rejects) else { continue };
                if let Err(why) = start.check_for(e.dof(), e.grid.dt_s) {
                    rejects.add_one();
                    tracing::warn!(joint, %why, total = rejects.count(), "rejected a trial announcement");
                    continue;
                }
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
    // The matching listeners go before the publishers they watch (zenoh complains otherwise).
    state_matching
        .undeclare()
        .await
        .map_err(FleetError::zenoh(format!("undeclaring the matching listener on {}", keys.state(joint))))?;
    batch_matching
        .undeclare()
        .await
        .map_err(FleetError::zenoh(format!("undeclaring the matching listener on {}", keys.state_batches(joint))))?;
    stats.finish().await;
    outcome
}
