//! One joint's agent driving its own device (`pliant agent --actuator qbmove:PORT,id=N`): the
//! same [`JointAgent`] core as an agent of a plant node, run by [`LocalJoint`] against an
//! [`Actuator`] on this node, with no plant node in the robot.
//!
//! A trial (docs/PROTOCOL.md, "Agents that drive their own devices"): the table arrives and is
//! acknowledged as usual; on the announcement the agent brings its joint to the start pose
//! ([`Actuator::prepare`]: a qbmove is switched on near the start, ramped and settled) and
//! publishes `joint/<i>/ready`; on the learner's `trial/go` it runs the trial's ticks on its own
//! clock (real time: one tick per period on the wall clock; lockstep, on an emulated device
//! only: as fast as the device answers) and then uploads its `joint/<i>/log` and its one-joint
//! plant log on `joint/<i>/device_log`. A reading the device did not answer is logged the moment
//! it starts, counted in the device log's `stale_readings`, and the learner does not learn from
//! that trial.
//!
//! The device is owned by one thread, which runs the ticks; the async loop only decodes and
//! publishes. An emergency stop (`.../estop`) sets the device's stop flag (a qbmove bus switches
//! every motor off at its next call, within one tick, even during the approach to the start) and
//! the thread halts the actuator; the node exits with [`crate::error::EXIT_EMERGENCY_STOP`]. A
//! planned stop (Ctrl-C, SIGTERM) sets the same flag, so the motors go off at once there too, and
//! the thread drops the device; the node exits normally. Between trials the device holds its last
//! command; the `teach` and `hold` modes need a plant node's free run and are refused here,
//! saying so.

use crate::actuators::Clock;
use crate::agent::{accepted_start, accepted_table, joint_presence, undeclare_listeners, StateOut};
use crate::bus::{decode_sample, put, Rejects};
use crate::error::{FleetError, Result};
use crate::rt::sleep_until;
use pliant_experiment::Experiment;
use pliant_model::actuator::Actuator;
use pliant_msgs::{encode, JointLog, JointReady, Keys, ModeReply, PlantLog, Table, TableAck, TrialGo, TrialStart};
use pliant_node::agent::JointAgent;
use pliant_node::local::LocalJoint;
use pliant_node::plant::Schedule;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Session;

/// How often the device thread looks at the stop flag between trials.
const IDLE_POLL: Duration = Duration::from_millis(5);

/// What the async loop hands the device thread.
enum ToDevice {
    Table(Table),
    Trial(TrialStart),
    Go(TrialGo),
}

/// What the device thread hands back, to publish.
enum FromDevice {
    Ack(TableAck),
    Ready(JointReady),
    /// The trial's logs: the joint's (absent when the device ran away before the last tick) and
    /// the device's.
    Done(Box<(Option<JointLog>, PlantLog)>),
    /// The thread has stopped: why (an emergency stop, or a device error).
    Stopped(Result<()>),
}

/// Runs joint `joint`'s agent on `actuator` (one joint) until the session closes, `shutdown`
/// fires or an emergency stop (see the module docs). `device_stop`: the device's own stop flag
/// (a qbmove bus's [`pliant_qbmove::QbmoveBus::emergency_stop`]), set on an emergency stop so the
/// device stops at its next call whatever the thread is doing.
#[allow(clippy::too_many_arguments)]
pub async fn run<A: Actuator + Send + 'static>(
    session: Session,
    e: &Experiment,
    keys: Keys,
    joint: usize,
    actuator: A,
    device_stop: Option<Arc<AtomicBool>>,
    clock: Clock,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) -> Result<()> {
    if actuator.dof() != 1 {
        return Err(FleetError::Invalid {
            what: "--actuator".into(),
            why: format!("an agent drives one joint; this device has {}", actuator.dof()),
        });
    }
    let rejects = Arc::new(Rejects::default());
    let (stats, _alive) = joint_presence(&session, &keys, joint, rejects.clone()).await?;
    let sub = |key: String| {
        let session = session.clone();
        async move {
            let what = format!("subscribing to {key}");
            session.declare_subscriber(key).await.map_err(FleetError::zenoh(what))
        }
    };
    let tables = sub(keys.ff(joint)).await?;
    let trials = sub(keys.trial()).await?;
    let gos = sub(keys.trial_go()).await?;
    let estops = sub(keys.estop()).await?;
    let modes = session
        .declare_queryable(keys.mode(joint))
        .await
        .map_err(FleetError::zenoh(format!("declaring the mode queryable on {}", keys.mode(joint))))?;
    let mut states = StateOut::declare(&session, &keys, joint).await?;
    let listeners = states.take_listeners();
    let estop = Arc::new(AtomicBool::new(false));
    // Why switching the motors off failed, after an emergency stop (acknowledged to its sender).
    let halt_error: Arc<std::sync::Mutex<Option<String>>> = Arc::default();
    let (to_device, device_rx) = mpsc::channel::<ToDevice>();
    let (device_tx, mut from_device) = tokio::sync::mpsc::unbounded_channel::<FromDevice>();
    let device = {
        let agent = JointAgent::new(joint, e.sensors.clone());
        let local = LocalJoint::new(agent, actuator);
        let dt = Duration::from_secs_f64(e.grid.dt_s);
        let (estop, halt_error) = (estop.clone(), halt_error.clone());
        std::thread::Builder::new()
            .name(format!("joint {joint} device"))
            .spawn(move || {
                let mut thread =
                    DeviceThread { local, states, dt, clock, estop, halt_error, out: device_tx.clone(), rx: device_rx };
                let outcome = thread.serve();
                let _ = device_tx.send(FromDevice::Stopped(outcome));
                // The device goes (a qbmove bus: motors off); the publishers are handed back.
                drop(thread.local);
                thread.states
            })
            .map_err(FleetError::io("starting the device thread"))?
    };
    tracing::info!(joint, robot = keys.robot_prefix(), ?clock, "agent up, driving its own device");
    let send = |m: ToDevice| to_device.send(m).is_ok();
    let outcome: Result<()> = loop {
        tokio::select! {
            _ = shutdown.changed() => {
                // A planned stop: the device stops at its next call whatever the thread is doing
                // (even in the middle of the approach to a start), then the thread drops it.
                if let Some(flag) = &device_stop {
                    flag.store(true, Ordering::SeqCst);
                }
                break Ok(());
            }
            s = estops.recv_async() => {
                let Ok(sample) = s else { break Ok(()) };
                tracing::error!(joint, from = %sample.key_expr(), "emergency stop");
                if let Some(flag) = &device_stop {
                    flag.store(true, Ordering::SeqCst);
                }
                estop.store(true, Ordering::SeqCst);
            }
            s = tables.recv_async() => {
                let Ok(sample) = s else { break Ok(()) };
                let Some(t) = accepted_table(&sample, joint, e.grid.dt_s, &rejects) else { continue };
                if !send(ToDevice::Table(t)) { break Ok(()) }
            }
            s = trials.recv_async() => {
                let Ok(sample) = s else { break Ok(()) };
                let Some(start) = accepted_start(&sample, joint, e, &rejects) else { continue };
                if !send(ToDevice::Trial(start)) { break Ok(()) }
            }
            s = gos.recv_async() => {
                let Ok(sample) = s else { break Ok(()) };
                let Some(go) = decode_sample::<TrialGo>(&sample, &rejects) else { continue };
                if !send(ToDevice::Go(go)) { break Ok(()) }
            }
            q = modes.recv_async() => {
                let Ok(query) = q else { break Ok(()) };
                let reply = ModeReply {
                    joint: joint as u64,
                    mode: pliant_msgs::AgentMode::Track,
                    accepted: false,
                    reason: Some("this agent drives its own device: it runs trials only (`teach` and `hold` need a plant node's free run)".into()),
                };
                if let Err(err) = query.reply(keys.mode(joint), encode(&reply)).encoding(zenoh::bytes::Encoding::APPLICATION_JSON).await {
                    tracing::warn!(joint, %err, "could not answer a mode query");
                }
            }
            m = from_device.recv() => match m {
                Some(FromDevice::Ack(ack)) => put(&session, &keys.ack(joint), &ack).await?,
                Some(FromDevice::Ready(ready)) => put(&session, &keys.ready(joint), &ready).await?,
                Some(FromDevice::Done(logs)) => {
                    let (log, plant) = *logs;
                    put(&session, &keys.device_log(joint), &plant).await?;
                    if let Some(log) = &log {
                        put(&session, &keys.log(joint), log).await?;
                    }
                    tracing::debug!(joint, trial = plant.trial, late = plant.late_commands, misses = plant.deadline_misses,
                        blowup = plant.blowup.is_some(), "trial logs uploaded");
                }
                Some(FromDevice::Stopped(r)) => break r,
                None => break Ok(()),
            },
        }
    };
    // Stop the thread (it drops the device: motors off) and wait for it; the matching listeners
    // go before the publishers they watch, which the thread hands back.
    drop(to_device);
    let Ok(states) = device.join() else {
        return Err(FleetError::Panicked { what: format!("joint {joint}'s device thread") });
    };
    let undeclared = undeclare_listeners(listeners).await;
    drop(states);
    stats.finish().await;
    if estop.load(Ordering::SeqCst) {
        // The device thread has stopped and dropped the device: say so to the stop's sender.
        let why = halt_error.lock().unwrap_or_else(|p| p.into_inner()).clone();
        let node = format!("agent{joint}");
        let ack = pliant_msgs::EstopAck { node: node.clone(), motors_off: why.is_none(), why };
        if let Err(err) = crate::bus::put_when_heard(
            &session,
            &keys.estop_ack(&node),
            &ack,
            crate::bus::CONTROL_PRIORITY,
            crate::bus::ESTOP_ACK_WAIT,
        )
        .await
        {
            tracing::error!(%err, "could not acknowledge the emergency stop");
        }
        return Err(FleetError::EmergencyStop);
    }
    outcome.and(undeclared)
}

/// The device thread's state (see the module docs).
struct DeviceThread<A> {
    local: LocalJoint<A>,
    states: StateOut,
    dt: Duration,
    clock: Clock,
    estop: Arc<AtomicBool>,
    halt_error: Arc<std::sync::Mutex<Option<String>>>,
    out: tokio::sync::mpsc::UnboundedSender<FromDevice>,
    rx: mpsc::Receiver<ToDevice>,
}

impl<A: Actuator> DeviceThread<A> {
    fn joint(&self) -> usize {
        self.local.agent().joint()
    }

    /// Serves until the loop lets go of the channel (a planned stop) or an emergency stop.
    fn serve(&mut self) -> Result<()> {
        // A trial prepared and waiting for its go.
        let mut prepared: Option<TrialStart> = None;
        loop {
            self.check_estop()?;
            let message = match self.rx.recv_timeout(IDLE_POLL) {
                Ok(m) => m,
                Err(mpsc::RecvTimeoutError::Timeout) => continue,
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
            };
            let mut next = Some(message);
            while let Some(m) = next.take() {
                match m {
                    ToDevice::Table(t) => self.on_table(t),
                    ToDevice::Trial(start) => prepared = self.prepare(start)?,
                    ToDevice::Go(go) => match prepared.take() {
                        Some(start) if start.names(&go.case, go.phase, go.trial) && go.attempt == start.attempt => {
                            next = self.run_trial(start)?
                        }
                        other => {
                            tracing::debug!(
                                joint = self.joint(),
                                trial = go.trial,
                                "a go for a trial not prepared: ignored"
                            );
                            prepared = other;
                        }
                    },
                }
            }
        }
    }

    fn check_estop(&mut self) -> Result<()> {
        if !self.estop.load(Ordering::SeqCst) {
            return Ok(());
        }
        let halted = self.local.halt();
        tracing::error!(joint = self.joint(), ok = halted.is_ok(), "every motor switched off: the agent stops");
        if let Err(e) = halted {
            *self.halt_error.lock().unwrap_or_else(|p| p.into_inner()) = Some(e.to_string());
        }
        Err(FleetError::EmergencyStop)
    }

    fn on_table(&mut self, t: Table) {
        let ack = self.local.agent_mut().on_table(t);
        let _ = self.out.send(FromDevice::Ack(ack));
    }

    /// Brings the joint to `start`'s pose; the start if the joint is ready (reported).
    fn prepare(&mut self, start: TrialStart) -> Result<Option<TrialStart>> {
        let joint = self.joint();
        let warnings = match self.local.start(start.clone()) {
            Ok(w) => w,
            Err(err) => {
                self.check_estop()?;
                return Err(FleetError::Invalid { what: format!("joint {joint}'s device"), why: err.to_string() });
            }
        };
        for w in &warnings {
            tracing::warn!(joint, "{w}");
        }
        if !self.local.running() {
            return Ok(None);
        }
        tracing::debug!(joint, trial = start.trial, "at the start pose: ready");
        let _ = self.out.send(FromDevice::Ready(start.ready()));
        Ok(Some(start))
    }

    /// Runs the prepared trial's ticks; a message that came meanwhile and ends the trial (a new
    /// announcement) is returned to be handled next.
    fn run_trial(&mut self, start: TrialStart) -> Result<Option<ToDevice>> {
        let joint = self.joint();
        let mut schedule = Schedule::new(Instant::now(), self.dt);
        let mut seq = 0usize;
        let mut log = None;
        while self.local.running() {
            self.check_estop()?;
            // Tables for a later trial are taken; a new announcement drops this one.
            match self.rx.try_recv() {
                Ok(ToDevice::Table(t)) => self.on_table(t),
                Ok(ToDevice::Go(_)) => {}
                Ok(trial @ ToDevice::Trial(_)) => {
                    tracing::warn!(joint, running = start.trial, "a new announcement during the trial: dropped it");
                    self.local.abandon();
                    return Ok(Some(trial));
                }
                Err(mpsc::TryRecvError::Empty) => {}
                Err(mpsc::TryRecvError::Disconnected) => {
                    self.local.abandon();
                    return Ok(None);
                }
            }
            if self.clock == Clock::Realtime {
                sleep_until(schedule.due(seq));
            }
            let now = Instant::now();
            schedule.started(seq, now);
            let tick = match self.local.tick(now) {
                Ok(Some(t)) => t,
                Ok(None) => break,
                Err(err) => {
                    self.check_estop()?;
                    return Err(FleetError::Invalid { what: format!("joint {joint}'s device"), why: err.to_string() });
                }
            };
            if tick.device_silent {
                tracing::warn!(
                    joint,
                    trial = start.trial,
                    seq,
                    total = self.local.agent().stats().device_stale,
                    "the joint's device did not answer: its last reading is repeated"
                );
            }
            let last = tick.finished.is_some();
            self.states.publish(tick.state, last);
            if let Some(l) = tick.finished {
                log = Some(l);
            }
            seq += 1;
        }
        let plant = self.local.finish((self.clock == Clock::Realtime).then_some(&schedule));
        if let Some(plant) = plant {
            let _ = self.out.send(FromDevice::Done(Box::new((log, plant))));
        }
        Ok(None)
    }
}
