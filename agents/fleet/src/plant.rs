//! The plant node: the whole robot behind one node, the simulator of the config's robot or a bus
//! of devices ([`crate::actuators::ActuatorSpec`]), exposing each joint's encoder and motor input
//! as if every joint were separate hardware.
//!
//! On a [`TrialStart`] the robot is put at rest at the start pose; then for each tick `seq` the
//! node publishes every joint's encoder reading, collects that tick's [`Motor`] commands and steps
//! the physics one control period with the commands held. At the end it publishes a [`PlantLog`].
//! A new trial announcement aborts a running trial (a restarted learner); commands for another
//! trial or tick, duplicates and malformed ones are ignored (malformed ones counted).
//!
//! Clocks:
//! - lockstep (simulated time, deterministic): a tick waits for every joint's command. The tick
//!   is event-driven: the zenoh callback that receives the tick's last command steps the physics
//!   and publishes the next readings at once, so no thread wakes between a reply and the next
//!   fan-out. A supervising thread publishes again, every [`RESEND`], the readings of joints whose
//!   command is missing (a reading can overtake the trial announcement on another link), and
//!   abandons the trial after [`COMMAND_TIMEOUT`] without progress (the learner re-runs it).
//! - real time (wall clock at the control rate): a tick thread starts tick `seq` at `t0 + seq dt`
//!   (sleep, then spin the last [`crate::rt::SPIN`]) and takes commands until the tick's end less
//!   [`STEP_MARGIN`]; a joint whose command is late keeps its previous one and the late command is
//!   counted; a tick that starts more than one period late is a deadline miss. Every tick start's
//!   lateness is recorded.
//!
//! Both clocks record the period between successive tick starts (p50/p99/max in the log).
//!
//! Free run ([`FreeRun`], real time only): between trials the tick thread keeps the robot
//! running on the wall clock, publishing trial-0 readings and taking trial-0 commands (agents
//! answer in their mode: `teach`, `hold`, or `track`'s last command); a joint whose command is
//! late keeps its previous one. The first free run after start-up puts the robot at rest at the
//! config's start pose. A trial announcement ends the free run at the next tick; a runaway (a
//! hand yanking too hard) is reported and the free run restarts at rest at the start pose.
//!
//! A scripted hand ([`pliant_sim::hand`], a simulator's privilege) acts during free runs: it
//! grabs the end effector when a take starts (a `start` on `.../record/control`) and drags it
//! along its path; the ticks it acts on are published on `.../plant/hand`, 20 a message
//! ([`HandBatch`]).

use crate::actuators::{build_node_actuator, ActuatorSpec, Clock, NodeActuator};
use crate::bus::{control_publisher, decode_sample, put, Rejects};
use crate::error::{FleetError, Result};
use pliant_experiment::Experiment;
use pliant_model::actuator::Actuator;
use pliant_msgs::{
    encode, HandBatch, HandSample, Keys, Motor, PlantLog, RecordAction, RecordControl, TrialStart, STATE_BATCH,
};
use pliant_node::plant::{Accept, PlantCore, Schedule, TickEnd};
use pliant_sim::hand::{Hand, HandParams, HandPath};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};
use zenoh::pubsub::Publisher;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// Lockstep: how long a trial may go without a completed tick before it is abandoned.
pub const COMMAND_TIMEOUT: Duration = Duration::from_secs(5);
/// Lockstep: readings of joints whose command is missing are published again this often.
pub const RESEND: Duration = Duration::from_millis(50);
/// Real time: the part of each period kept for the physics step.
pub const STEP_MARGIN: Duration = Duration::from_micros(100);

/// Between trials (see the module docs).
#[derive(Debug, Clone, Default)]
pub struct FreeRun {
    /// A scripted hand: its path and parameters.
    pub hand: Option<(HandPath, HandParams)>,
}

/// The plant core, its publishers and the state of the trial's end, shared by the motor callback
/// and the node's thread.
struct Core {
    plant: PlantCore<NodeActuator>,
    sensors: Vec<Publisher<'static>>,
    clock: Clock,
    /// Set when the running trial is over: Ok (all ticks, or a blow-up recorded in the log) or an
    /// error.
    ended: Option<Result<(), String>>,
}

impl Core {
    /// Opens the free run's next tick: reads the encoders and publishes the readings.
    fn open_free_tick(&mut self) -> Result<()> {
        let readings = self.plant.free_open()?;
        for (p, reading) in self.sensors.iter().zip(readings) {
            p.put(encode(reading))
                .wait()
                .map_err(|source| FleetError::Zenoh { what: format!("publishing on {}", p.key_expr()), source })?;
        }
        Ok(())
    }

    /// Opens the current tick: reads the encoders and publishes the readings.
    fn open_tick(&mut self) -> Result<()> {
        let readings = self.plant.open_tick(Instant::now())?;
        for (p, reading) in self.sensors.iter().zip(readings) {
            p.put(encode(reading))
                .wait()
                .map_err(|source| FleetError::Zenoh { what: format!("publishing on {}", p.key_expr()), source })?;
        }
        Ok(())
    }

    /// Closes the open tick (steps the physics) and, in lockstep, opens the next.
    fn close_tick(&mut self) -> Result<()> {
        match self.plant.close_tick()? {
            TickEnd::Ended => self.ended = Some(Ok(())),
            TickEnd::Next if self.clock == Clock::Lockstep => self.open_tick()?,
            TickEnd::Next => {}
        }
        Ok(())
    }

    /// Lockstep: publishes again the readings of joints whose command is missing.
    fn resend_missing(&self) -> Result<()> {
        for (i, reading) in self.plant.missing_readings() {
            let p = &self.sensors[i];
            p.put(encode(reading))
                .wait()
                .map_err(|source| FleetError::Zenoh { what: format!("publishing on {}", p.key_expr()), source })?;
        }
        Ok(())
    }

    fn running(&self) -> bool {
        self.plant.trial().is_some() && self.ended.is_none()
    }
}

struct Shared {
    core: Mutex<Core>,
    /// Signalled when a tick completes (real time), a lockstep trial ends, or a trial is announced.
    wake: Condvar,
    announced: AtomicBool,
    stop: AtomicBool,
    /// A take started: the hand grabs at the next free-running tick.
    take_started: AtomicBool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Core> {
        self.core.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The motor callback.
    fn command(&self, sample: &Sample, keys: &Keys, rejects: &Rejects) {
        let Some(i) = keys.joint_of(sample.key_expr().as_str()) else { return };
        let Some(m) = decode_sample::<Motor>(sample, rejects) else { return };
        let mut core = self.lock();
        match core.plant.accept(i, &m) {
            Accept::Complete if core.clock == Clock::Lockstep => {
                if let Err(err) = core.close_tick() {
                    core.ended = Some(Err(format!("{err}")));
                }
                if core.ended.is_some() {
                    self.wake.notify_all();
                }
            }
            Accept::Complete | Accept::Taken => {
                if core.clock == Clock::Realtime {
                    self.wake.notify_all();
                }
            }
            refused => tracing::trace!(joint = i, seq = m.seq, ?refused, "command not taken"),
        }
    }
}

/// How a trial ended early.
enum Abort {
    /// A new trial was announced: run it.
    Announced(TrialStart),
    /// Lockstep commands did not come: drop the trial.
    Abandoned,
    /// Shutdown or the session closed.
    Stop,
}

/// Runs the plant node until the session closes or `shutdown` fires.
pub async fn run(
    session: Session,
    e: &Experiment,
    keys: Keys,
    clock: Clock,
    free_run: Option<FreeRun>,
    actuator: &ActuatorSpec,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) -> Result<()> {
    let n = e.dof();
    if free_run.is_some() && clock != Clock::Realtime {
        return Err(FleetError::Invalid {
            what: "--free-run".into(),
            why: "needs the real-time clock (--clock realtime): lockstep time stands still between trials".into(),
        });
    }
    if free_run.as_ref().is_some_and(|f| f.hand.is_some()) && *actuator != ActuatorSpec::Sim {
        return Err(FleetError::Invalid {
            what: "--hand".into(),
            why: "a scripted hand acts on a simulated robot only (on hardware, a hand moves it)".into(),
        });
    }
    let (node_actuator, estop) = build_node_actuator(e, actuator, clock)?;
    let plant = PlantCore::new(node_actuator);
    let mut sensors = Vec::with_capacity(n);
    for i in 0..n {
        sensors.push(control_publisher(&session, keys.sensor(i)).await?);
    }
    let shared = Arc::new(Shared {
        core: Mutex::new(Core { plant, sensors, clock, ended: None }),
        wake: Condvar::new(),
        announced: AtomicBool::new(false),
        stop: AtomicBool::new(false),
        take_started: AtomicBool::new(false),
    });
    let rejects = Arc::new(Rejects::default());
    let stats = crate::stats::StatsTask::spawn(
        &session,
        keys.plant_stats(),
        format!("{}.plant", keys.robot()),
        rejects.clone(),
    );
    let _alive = session
        .liveliness()
        .declare_token(keys.plant_alive())
        .await
        .map_err(FleetError::zenoh(format!("declaring the liveliness token {}", keys.plant_alive())))?;
    let (trial_tx, trial_rx) = mpsc::channel::<TrialStart>();
    let dt_s = e.grid.dt_s;
    let _trials = {
        let (shared, rejects) = (shared.clone(), rejects.clone());
        let trial_tx = Mutex::new(trial_tx);
        session
            .declare_subscriber(keys.trial())
            .callback(move |sample| {
                if let Some(s) = decode_sample::<TrialStart>(&sample, &rejects) {
                    if let Err(why) = s.check_for(n, dt_s) {
                        rejects.add_one();
                        tracing::warn!(%why, total = rejects.count(), "rejected a trial announcement");
                        return;
                    }
                    let _ = trial_tx.lock().unwrap_or_else(PoisonError::into_inner).send(s);
                    shared.announced.store(true, Ordering::SeqCst);
                    shared.wake.notify_all();
                }
            })
            .await
            .map_err(FleetError::zenoh(format!("subscribing to {}", keys.trial())))?
    };
    let _motors = {
        let (shared, rejects, keys) = (shared.clone(), rejects.clone(), keys.clone());
        let all_motors = keys.all_motors();
        session
            .declare_subscriber(all_motors.clone())
            .callback(move |sample| shared.command(&sample, &keys, &rejects))
            .await
            .map_err(FleetError::zenoh(format!("subscribing to {all_motors}")))?
    };
    let (estop_tx, mut estop_rx) = tokio::sync::watch::channel(false);
    let estopped = estop.clone();
    let acknowledged = {
        // Acknowledged as soon as the motors are off (the stop callback switched them off before
        // it signals), whatever the tick thread is doing.
        let (session, keys, mut stopped) = (session.clone(), keys.clone(), estop_rx.clone());
        let halt_result = halt_result_slot();
        let result = halt_result.clone();
        let task = tokio::spawn(async move {
            if stopped.wait_for(|s| *s).await.is_err() {
                return;
            }
            let why = result.lock().unwrap_or_else(|p| p.into_inner()).clone();
            let ack = pliant_msgs::EstopAck { node: "plant".into(), motors_off: why.is_none(), why };
            if let Err(err) = crate::bus::put_when_heard(
                &session,
                &keys.estop_ack("plant"),
                &ack,
                crate::bus::CONTROL_PRIORITY,
                crate::bus::ESTOP_ACK_WAIT,
            )
            .await
            {
                tracing::error!(%err, "could not acknowledge the emergency stop");
            }
        });
        (task, halt_result)
    };
    // What switching the motors off gave (acknowledged to the stop's sender).
    let (ack_task, halt_result) = acknowledged;
    let _estop = {
        let (keys, shared, halt_result) = (keys.clone(), shared.clone(), halt_result.clone());
        session
            .declare_subscriber(keys.estop())
            .callback(move |sample| {
                // `pliant estop` repeats the stop until it is acknowledged: the motors are off.
                if *estop_tx.borrow() {
                    return;
                }
                tracing::error!(from = %sample.key_expr(), "emergency stop");
                // A device bus: the flag stops it at its next call even before the lock is free
                // (the tick thread holds it for at most one tick); then every motor is switched
                // off. A simulated robot stops the same way (its motors go slack): the safety
                // chain is tested before the hardware.
                if let Some(flag) = &estop {
                    flag.store(true, Ordering::SeqCst);
                }
                let halted = shared.lock().plant.actuator_mut().halt();
                tracing::error!(ok = halted.is_ok(), "every motor switched off: the node stops");
                if let Err(e) = &halted {
                    *halt_result.lock().unwrap_or_else(|p| p.into_inner()) = Some(e.to_string());
                }
                shared.stop.store(true, Ordering::SeqCst);
                shared.wake.notify_all();
                let _ = estop_tx.send(true);
            })
            .await
            .map_err(FleetError::zenoh(format!("subscribing to {}", keys.estop())))?
    };
    let _takes = {
        let (shared, rejects) = (shared.clone(), rejects.clone());
        session
            .declare_subscriber(keys.record_control())
            .callback(move |sample| {
                if let Some(c) = decode_sample::<RecordControl>(&sample, &rejects) {
                    if c.action == RecordAction::Start {
                        shared.take_started.store(true, Ordering::SeqCst);
                    }
                }
            })
            .await
            .map_err(FleetError::zenoh(format!("subscribing to {}", keys.record_control())))?
    };
    let free = match free_run {
        Some(f) => Some(FreeTicks {
            q0: e.q0(),
            dt_s: e.grid.dt_s,
            hand: f.hand,
            hand_out: {
                // The hand's samples are telemetry: published off the tick thread.
                let publisher = crate::bus::telemetry_publisher(&session, keys.plant_hand(), false).await?;
                crate::bus::Telemetry::spawn("plant hand telemetry".into(), 256, move |batch: HandBatch| {
                    if let Err(err) = publisher.put(encode(&batch)).wait() {
                        tracing::debug!(%err, "could not publish the hand's samples");
                    }
                })?
            },
        }),
        None => None,
    };
    tracing::info!(robot = keys.robot_prefix(), joints = n, ?clock, free_run = free.is_some(), "plant node up");
    let (log_tx, mut log_rx) = tokio::sync::mpsc::unbounded_channel::<PlantLog>();
    let node = {
        let shared = shared.clone();
        std::thread::Builder::new()
            .name("plant ticks".into())
            .spawn(move || serve(&shared, &trial_rx, &log_tx, free.as_ref()))
            .map_err(FleetError::io("starting the plant's tick thread"))?
    };
    let outcome = loop {
        tokio::select! {
            _ = shutdown.changed() => break Ok(()),
            _ = estop_rx.changed() => break Err(FleetError::EmergencyStop),
            log = log_rx.recv() => match log {
                Some(log) => {
                    put(&session, &keys.plant_log(), &log).await?;
                    tracing::debug!(trial = log.trial, late = log.late_commands, misses = log.deadline_misses,
                        p99_us = log.tick_lateness_us[1], rejected = rejects.count(), "plant trial done");
                }
                None => break Ok(()),
            },
        }
    };
    shared.stop.store(true, Ordering::SeqCst);
    shared.wake.notify_all();
    stats.finish().await;
    let joined = node.join();
    // After an emergency stop the tick thread may have failed on the stopped bus first: the stop
    // is what happened.
    if *estop_rx.borrow() || estopped.is_some_and(|f| f.load(Ordering::SeqCst)) {
        // The stop callback holds the core while it switches the motors off and checks: wait
        // for it before the process ends, then say what became of the motors.
        drop(shared.lock());
        // The acknowledgement is out before the session closes.
        let _ = tokio::time::timeout(crate::bus::ESTOP_ACK_WAIT + std::time::Duration::from_secs(1), ack_task).await;
        return Err(FleetError::EmergencyStop);
    }
    match joined {
        Ok(r) => r.and(outcome),
        Err(_) => Err(FleetError::Panicked { what: "the plant's tick thread".into() }),
    }
}

/// The node's thread: waits for announcements and runs their trials until stopped.
fn serve(
    shared: &Shared,
    trials: &mpsc::Receiver<TrialStart>,
    logs: &tokio::sync::mpsc::UnboundedSender<PlantLog>,
    free: Option<&FreeTicks>,
) -> Result<()> {
    let n = shared.lock().plant.dof();
    let mut pending: Option<TrialStart> = None;
    while !shared.stop.load(Ordering::SeqCst) {
        if pending.is_none() {
            if let Some(free) = free {
                match free_run(shared, trials, free)? {
                    Some(start) => pending = Some(start),
                    None => return Ok(()),
                }
            }
        }
        let start = match pending.take() {
            Some(s) => s,
            None => match trials.recv_timeout(Duration::from_millis(100)) {
                Ok(s) => s,
                Err(mpsc::RecvTimeoutError::Timeout) => continue,
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
            },
        };
        // The newest announcement wins.
        let start = trials.try_iter().last().unwrap_or(start);
        shared.announced.store(false, Ordering::SeqCst);
        if start.q0_rad.len() != n {
            tracing::warn!(
                trial = start.trial,
                "trial start with {} joints for a {n}-joint robot: ignored",
                start.q0_rad.len()
            );
            continue;
        }
        let trial = start.trial;
        let clock = shared.lock().clock;
        let outcome: TrialRun = match clock {
            Clock::Lockstep => lockstep_trial(shared, start, trials),
            Clock::Realtime => realtime_trial(shared, start, trials),
        };
        let finished = {
            let mut core = shared.lock();
            let ended = core.ended.take();
            (core.plant.finish(schedule_of(&outcome)), ended)
        };
        match outcome?.map(|_| ()) {
            Ok(()) => {
                let sent = match finished {
                    (_, Some(Err(why))) => return Err(FleetError::Trial { trial, why }),
                    (Some(log), _) => logs.send(log).is_ok(),
                    (None, _) => true,
                };
                if !sent {
                    return Ok(());
                }
            }
            Err(Abort::Announced(next)) => {
                tracing::warn!(running = trial, new = next.trial, "new trial announced: abandoning the running one");
                pending = Some(next);
            }
            Err(Abort::Abandoned) => {}
            Err(Abort::Stop) => return Ok(()),
        }
    }
    Ok(())
}

/// A newer announcement, if one came.
fn announced(shared: &Shared, trials: &mpsc::Receiver<TrialStart>) -> Option<Abort> {
    if !shared.announced.swap(false, Ordering::SeqCst) {
        return None;
    }
    trials.try_iter().last().map(Abort::Announced)
}

/// How a trial went: over (with the real-time schedule, if any), or ended early.
type TrialRun = Result<Result<Option<Schedule>, Abort>>;

fn schedule_of(run: &TrialRun) -> Option<&Schedule> {
    match run {
        Ok(Ok(schedule)) => schedule.as_ref(),
        _ => None,
    }
}

/// Lockstep: starts the trial; the motor callback runs it; this thread resends, times out and
/// watches for announcements and shutdown.
fn lockstep_trial(shared: &Shared, start: TrialStart, trials: &mpsc::Receiver<TrialStart>) -> TrialRun {
    let mut core = shared.lock();
    core.ended = None;
    core.plant.begin(start)?;
    if core.plant.ended() {
        core.ended = Some(Ok(()));
    } else {
        core.open_tick()?;
    }
    let mut progress = (0usize, Instant::now());
    loop {
        if !core.running() {
            return Ok(Ok(None));
        }
        if shared.stop.load(Ordering::SeqCst) {
            return Ok(Err(Abort::Stop));
        }
        if shared.announced.load(Ordering::SeqCst) {
            drop(core);
            if let Some(next) = announced(shared, trials) {
                shared.lock().plant.abandon();
                return Ok(Err(next));
            }
            core = shared.lock();
            continue;
        }
        let now = Instant::now();
        let seq = core.plant.seq().unwrap_or(0);
        if seq != progress.0 {
            progress = (seq, now);
        } else if now - progress.1 >= COMMAND_TIMEOUT {
            tracing::warn!(
                trial = core.plant.trial(),
                seq,
                missing = core.plant.missing(),
                "commands did not arrive: trial abandoned"
            );
            core.plant.abandon();
            return Ok(Err(Abort::Abandoned));
        } else if now - progress.1 >= RESEND {
            tracing::debug!(seq, missing = core.plant.missing(), "commands missing: publishing the readings again");
            core.resend_missing()?;
        }
        core = shared.wake.wait_timeout(core, RESEND).unwrap_or_else(PoisonError::into_inner).0;
    }
}

/// Real time: one trial on the wall clock (see the module docs).
fn realtime_trial(shared: &Shared, start: TrialStart, trials: &mpsc::Receiver<TrialStart>) -> TrialRun {
    let dt = Duration::from_secs_f64(start.dt_s);
    let len = start.len as usize;
    {
        let mut core = shared.lock();
        core.ended = None;
        core.plant.begin(start)?;
    }
    // The clock starts once the robot is at its start (hardware takes a while to get there).
    let mut schedule = Schedule::new(Instant::now() + Duration::from_millis(20), dt);
    for seq in 0..len {
        crate::rt::sleep_until(schedule.due(seq));
        schedule.started(seq, Instant::now());
        if shared.stop.load(Ordering::SeqCst) {
            return Ok(Err(Abort::Stop));
        }
        if let Some(next) = announced(shared, trials) {
            shared.lock().plant.abandon();
            return Ok(Err(next));
        }
        let mut core = shared.lock();
        core.open_tick()?;
        let cutoff = schedule.cutoff(seq, STEP_MARGIN);
        loop {
            let now = Instant::now();
            if core.plant.missing() == 0 || now >= cutoff || shared.stop.load(Ordering::SeqCst) {
                break;
            }
            core = shared.wake.wait_timeout(core, cutoff - now).unwrap_or_else(PoisonError::into_inner).0;
        }
        core.close_tick()?;
        if !core.running() {
            break;
        }
    }
    Ok(Ok(Some(schedule)))
}

/// What a free run needs (see the module docs).
struct FreeTicks {
    q0: Vec<f64>,
    dt_s: f64,
    hand: Option<(HandPath, HandParams)>,
    hand_out: crate::bus::Telemetry<HandBatch>,
}

/// A hand at work: it grabbed at free-running tick `since_seq`, and follows its path from tick
/// `path_from` on (`None`: it holds the path's first point until a take starts).
struct ActiveHand {
    hand: Hand,
    since_seq: u64,
    path_from: Option<u64>,
}

impl ActiveHand {
    fn grab(path: &HandPath, params: &HandParams, seq: u64) -> Option<Self> {
        match Hand::new(path.clone(), *params) {
            Ok(hand) => Some(Self { hand, since_seq: seq, path_from: None }),
            Err(err) => {
                tracing::warn!(%err, "the hand cannot act");
                None
            }
        }
    }

    /// Ticks of the approach at `dt_s`.
    fn approach_ticks(params: &HandParams, dt_s: f64) -> u64 {
        (params.approach_s / dt_s).round() as u64
    }

    /// The hand's own time at tick `seq` (what [`Hand::act`] takes): through the approach, held
    /// at its end (the path's first point) until the path starts, then along the path.
    fn time_s(&self, seq: u64, params: &HandParams, dt_s: f64) -> f64 {
        let approach = params.approach_s;
        match self.path_from {
            Some(from) if seq >= from => approach + (seq - from) as f64 * dt_s,
            _ => ((seq.saturating_sub(self.since_seq)) as f64 * dt_s).min(approach),
        }
    }
}

/// Real time between trials (see the module docs): runs free until a trial is announced (its
/// start is returned) or the node stops (`None`).
fn free_run(shared: &Shared, trials: &mpsc::Receiver<TrialStart>, free: &FreeTicks) -> Result<Option<TrialStart>> {
    let dt = Duration::from_secs_f64(free.dt_s);
    shared.lock().plant.free_start(&free.q0, free.dt_s)?;
    let mut schedule = Schedule::new(Instant::now() + Duration::from_millis(20), dt);
    let mut hand: Option<ActiveHand> = None;
    let mut hand_batch: Vec<HandSample> = Vec::with_capacity(STATE_BATCH);
    tracing::debug!("free run started");
    for tick in 0usize.. {
        crate::rt::sleep_until(schedule.due(tick));
        schedule.started(tick, Instant::now());
        if shared.stop.load(Ordering::SeqCst) {
            return Ok(None);
        }
        if shared.announced.load(Ordering::SeqCst) {
            if let Some(Abort::Announced(start)) = announced(shared, trials) {
                shared.lock().plant.free_stop();
                tracing::debug!(ticks = tick, late = schedule.misses(), "free run ended by a trial");
                return Ok(Some(start));
            }
        }
        let mut core = shared.lock();
        if let Some((path, params)) = &free.hand {
            let seq = core.plant.free_seq().unwrap_or(0);
            // The operator's hand is on the robot from the free run's start: it brings the end
            // effector to the path's first point and holds it there; a take starts the path (a
            // later take grabs again, from wherever the last one left it).
            if hand.is_none() {
                hand = ActiveHand::grab(path, params, seq);
                tracing::info!("the hand grabs: to the path's start, held there until a take starts");
            }
            if shared.take_started.swap(false, Ordering::SeqCst) {
                let approach = ActiveHand::approach_ticks(params, free.dt_s);
                match hand.as_mut() {
                    Some(active) if active.path_from.is_none() => {
                        active.path_from = Some(seq.max(active.since_seq + approach));
                    }
                    _ => {
                        hand = ActiveHand::grab(path, params, seq);
                        if let Some(active) = hand.as_mut() {
                            active.path_from = Some(seq + approach);
                        }
                    }
                }
                tracing::info!(duration_s = path.duration_s(), "a take started: the hand follows its path");
            }
            if let Some(active) = hand.as_mut() {
                let Some(sim) = core.plant.actuator_mut().sim_mut() else {
                    return Err(FleetError::Invalid { what: "--hand".into(), why: "needs a simulated robot".into() });
                };
                let plant = sim.plant_mut();
                let t_s = active.time_s(seq, params, free.dt_s);
                let (ee, v) = plant.end_effector().map_err(|e| FleetError::Trial { trial: 0, why: e.to_string() })?;
                let action = active.hand.act(t_s, ee, v);

                plant.set_end_effector_force(action.force_n);
                let sample = HandSample { seq, t_s, target_m: action.target_m, ee_m: ee, force_n: action.force_n };
                hand_batch.push(sample);
                if hand_batch.len() >= STATE_BATCH {
                    let batch = HandBatch { samples: std::mem::take(&mut hand_batch) };
                    if !free.hand_out.offer(batch) {
                        tracing::debug!(
                            dropped = free.hand_out.dropped(),
                            "the hand's telemetry buffer is full: dropped a batch"
                        );
                    }
                }
            }
        }
        core.open_free_tick()?;
        let cutoff = schedule.cutoff(tick, STEP_MARGIN);
        loop {
            let now = Instant::now();
            if core.plant.free_commands_in() || now >= cutoff || shared.stop.load(Ordering::SeqCst) {
                break;
            }
            core = shared.wake.wait_timeout(core, cutoff - now).unwrap_or_else(PoisonError::into_inner).0;
        }
        if let Err(err) = core.plant.free_close() {
            tracing::warn!(%err, "the free run ran away: restarting it at rest at the start pose");
            hand = None;
            core.plant.actuator_mut().prepare(&free.q0, 0).map_err(pliant_node::PlantError::from)?;
            core.plant.free_start(&free.q0, free.dt_s)?;
        }
    }
    Ok(None)
}

/// Where the emergency stop's callback leaves why switching the motors off failed (`None`: it
/// did not).
fn halt_result_slot() -> std::sync::Arc<std::sync::Mutex<Option<String>>> {
    std::sync::Arc::default()
}
