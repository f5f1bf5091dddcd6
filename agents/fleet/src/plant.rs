//! The simulated plant node: the coupled robot physics of the simulator, exposing each joint's
//! encoder and motor input as if every joint were separate hardware.
//!
//! Lockstep clock (simulated time, deterministic): on a [`TrialStart`] the robot is put at rest at
//! the start pose; then for each tick `seq` the node publishes every joint's encoder reading, waits
//! for every joint's [`Motor`] command of that tick, and steps the physics one control period with
//! the commands held. At the end it publishes a [`PlantLog`]. A new trial announcement aborts a
//! running trial (a restarted learner); commands for another trial or tick are ignored.
//!
//! Real-time clock (wall clock at the control rate): tick `seq` starts at `t0 + seq dt` (sleep
//! then spin, on a blocking thread); the node publishes the encoders, takes the commands that
//! arrive before the tick's end (less a margin for the physics step) and steps; a joint whose
//! command is late keeps its previous one and the late command is counted; a tick that starts
//! more than one period late is a deadline miss. The lateness of every tick start is recorded.

use crate::bus::{decode_sample, publisher, put, send, Rejects};
use anyhow::Result;
use pliant_experiment::Experiment;
use pliant_model::{Encoder, Spring};
use pliant_msgs::{Blowup, Keys, Motor, PlantLog, Sensor, TrialStart};
use pliant_sim::{build_plant, DeflectionLimiter, Plant, SimError};
use std::time::Duration;
use zenoh::Session;

/// How long a tick may wait for its commands before the trial is abandoned.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(5);
/// Real time: the part of each period kept for the physics step.
const STEP_MARGIN: Duration = Duration::from_micros(100);

/// The plant node's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Clock {
    /// Simulated time: each tick waits for every joint's command (deterministic).
    Lockstep,
    /// Wall clock at the control rate: late commands are replaced by the previous ones.
    Realtime,
}

/// Percentiles of tick-start lateness, µs: (p50, p99, max).
fn lateness_stats(mut v: Vec<f64>) -> (f64, f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0, 0.0);
    }
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (at(0.5), at(0.99), v[v.len() - 1])
}

/// Runs the plant node until the session closes or `shutdown` fires.
pub async fn run(
    session: Session,
    e: &Experiment,
    keys: Keys,
    clock: Clock,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) -> Result<()> {
    let n = e.dof();
    let bare = build_plant(&e.chain, e.grid.dt_s, e.substeps)?;
    let limits = e.chain.joints.iter().map(|j| j.spring.max_deflection()).collect();
    let mut plant: Box<dyn Plant> = Box::new(DeflectionLimiter::new(bare, limits)?);
    let mut encoders: Vec<Encoder> = (0..n).map(|i| Encoder::new(&e.sensors, i)).collect();
    let rejects = Rejects::default();
    let _alive = session.liveliness().declare_token(keys.plant_alive()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let trials = session.declare_subscriber(keys.trial()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let motors = session.declare_subscriber(keys.all_motors()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut sensors = Vec::with_capacity(n);
    for i in 0..n {
        sensors.push(publisher(&session, keys.sensor(i), false).await?);
    }
    tracing::info!(robot = keys.robot_prefix(), joints = n, "plant node up");
    let mut pending: Option<TrialStart> = None;
    'trials: loop {
        let start = match pending.take() {
            Some(s) => s,
            None => tokio::select! {
                _ = shutdown.changed() => return Ok(()),
                s = trials.recv_async() => match s {
                    Ok(sample) => match decode_sample::<TrialStart>(&sample, &rejects) { Some(s) => s, None => continue },
                    Err(_) => return Ok(()),
                },
            },
        };
        if start.q0_rad.len() != n {
            tracing::warn!(
                trial = start.trial,
                "trial start with {} joints for a {n}-joint robot: ignored",
                start.q0_rad.len()
            );
            continue;
        }
        let _span = tracing::debug_span!("plant trial", trial = start.trial).entered();
        let len = start.len as usize;
        plant.reset(&start.q0_rad)?;
        for enc in encoders.iter_mut() {
            enc.reseed(start.episode);
        }
        let mut log = PlantLog {
            trial: start.trial,
            len: start.len,
            q_true_rad: vec![Vec::with_capacity(len); n],
            r_applied_rad: vec![Vec::with_capacity(len); n],
            clamped_ticks: 0,
            late_commands: 0,
            deadline_misses: 0,
            tick_lateness_us: [0.0; 3],
            blowup: None,
        };
        if clock == Clock::Realtime {
            let outcome = tokio::task::block_in_place(|| {
                realtime_trial(
                    &start,
                    &mut *plant,
                    &mut encoders,
                    &sensors,
                    &motors,
                    &trials,
                    &keys,
                    &rejects,
                    &mut log,
                )
            })?;
            if let Some(next) = outcome {
                pending = Some(next);
                continue 'trials;
            }
            put(&session, &keys.plant_log(), &log).await?;
            tracing::info!(
                trial = start.trial,
                late = log.late_commands,
                misses = log.deadline_misses,
                p99_us = log.tick_lateness_us[1],
                "real-time trial done"
            );
            continue 'trials;
        }
        let (mut r, mut d) = (vec![0.0; n], vec![0.0; n]);
        for seq in 0..len {
            let t_s = seq as f64 * start.dt_s;
            for i in 0..n {
                let q_true = plant.positions()[i];
                log.q_true_rad[i].push(q_true);
                let q = encoders[i].read(q_true);
                send(&sensors[i], &Sensor { trial: start.trial, seq: seq as u64, t_s, q_rad: q }).await?;
            }
            let mut have = vec![false; n];
            let mut missing = n;
            while missing > 0 {
                tokio::select! {
                    _ = shutdown.changed() => return Ok(()),
                    s = trials.recv_async() => {
                        if let Ok(sample) = s {
                            if let Some(s) = decode_sample::<TrialStart>(&sample, &rejects) {
                                tracing::warn!(running = start.trial, new = s.trial, "new trial announced: abandoning the running one");
                                pending = Some(s);
                                continue 'trials;
                            }
                        }
                    }
                    m = tokio::time::timeout(COMMAND_TIMEOUT, motors.recv_async()) => match m {
                        Err(_) => {
                            tracing::warn!(trial = start.trial, seq, missing, "commands did not arrive: trial abandoned");
                            continue 'trials;
                        }
                        Ok(Err(_)) => return Ok(()),
                        Ok(Ok(sample)) => {
                            if accept_command(&sample, &keys, &rejects, start.trial, seq, &mut have, &mut r, &mut d) {
                                missing -= 1;
                            }
                        }
                    },
                }
            }
            if !step_and_record(&mut *plant, &r, &d, &mut log)? {
                break;
            }
        }
        log.clamped_ticks = plant.clamped_ticks();
        put(&session, &keys.plant_log(), &log).await?;
        tracing::debug!(trial = start.trial, rejected = rejects.count(), "plant trial done");
    }
}

/// One trial on the wall clock (see the module docs). Returns a new trial announcement if one
/// arrived and aborted this trial.
#[allow(clippy::too_many_arguments)]
fn realtime_trial(
    start: &TrialStart,
    plant: &mut dyn Plant,
    encoders: &mut [Encoder],
    sensors: &[zenoh::pubsub::Publisher<'static>],
    motors: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    trials: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    keys: &Keys,
    rejects: &Rejects,
    log: &mut PlantLog,
) -> Result<Option<TrialStart>> {
    use zenoh::Wait;
    let n = encoders.len();
    let len = start.len as usize;
    let dt = Duration::from_secs_f64(start.dt_s);
    // Until a joint's first command arrives it holds its start position (no deflection).
    let (mut r, mut d) = (start.q0_rad.clone(), vec![0.0; n]);
    let mut lateness = Vec::with_capacity(len);
    let t0 = std::time::Instant::now() + Duration::from_millis(20);
    while let Ok(Some(_)) = motors.try_recv() {}
    for seq in 0..len {
        let tick = t0 + dt * seq as u32;
        // Sleep to just before the tick, then spin.
        let now = std::time::Instant::now();
        if tick > now + Duration::from_micros(300) {
            std::thread::sleep(tick - now - Duration::from_micros(300));
        }
        while std::time::Instant::now() < tick {
            std::hint::spin_loop();
        }
        let late = std::time::Instant::now() - tick;
        lateness.push(late.as_secs_f64() * 1e6);
        if late > dt {
            log.deadline_misses += 1;
        }
        if let Ok(Some(sample)) = trials.try_recv() {
            if let Some(next) = decode_sample::<TrialStart>(&sample, rejects) {
                tracing::warn!(
                    running = start.trial,
                    new = next.trial,
                    "new trial announced: abandoning the running one"
                );
                return Ok(Some(next));
            }
        }
        let t_s = seq as f64 * start.dt_s;
        for i in 0..n {
            let q_true = plant.positions()[i];
            log.q_true_rad[i].push(q_true);
            let q = encoders[i].read(q_true);
            let msg = Sensor { trial: start.trial, seq: seq as u64, t_s, q_rad: q };
            sensors[i].put(pliant_msgs::encode(&msg)).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        let mut have = vec![false; n];
        let mut missing = n;
        let cutoff = tick + dt.saturating_sub(STEP_MARGIN);
        while missing > 0 && std::time::Instant::now() < cutoff {
            match motors.try_recv() {
                Ok(Some(sample)) => {
                    if accept_command(&sample, keys, rejects, start.trial, seq, &mut have, &mut r, &mut d) {
                        missing -= 1;
                    }
                }
                Ok(None) => std::hint::spin_loop(),
                Err(_) => return Ok(None),
            }
        }
        log.late_commands += missing as u64;
        if !step_and_record(plant, &r, &d, log)? {
            break;
        }
    }
    log.clamped_ticks = plant.clamped_ticks();
    let (p50, p99, max) = lateness_stats(lateness);
    log.tick_lateness_us = [p50, p99, max];
    Ok(None)
}

/// Takes a command sample for tick `seq` of `trial`: stores it in `r`, `d` and returns true when
/// it is the first for its joint; anything else (other trial or tick, duplicate, malformed) is
/// ignored (malformed ones are counted).
#[allow(clippy::too_many_arguments)]
fn accept_command(
    sample: &zenoh::sample::Sample,
    keys: &Keys,
    rejects: &Rejects,
    trial: u64,
    seq: usize,
    have: &mut [bool],
    r: &mut [f64],
    d: &mut [f64],
) -> bool {
    let Some(i) = keys.joint_of(sample.key_expr().as_str()).filter(|i| *i < have.len()) else { return false };
    let Some(m) = decode_sample::<Motor>(sample, rejects) else { return false };
    if m.trial != trial || m.seq != seq as u64 || have[i] {
        return false;
    }
    r[i] = m.r_rad;
    d[i] = m.d_rad;
    have[i] = true;
    true
}

/// Steps the physics one period with `r`, `d` held and records the applied references; returns
/// false after a blow-up (recorded in the log: the trial ends there).
fn step_and_record(plant: &mut dyn Plant, r: &[f64], d: &[f64], log: &mut PlantLog) -> Result<bool> {
    match plant.step(r, d) {
        Ok(()) => {}
        Err(SimError::Diverged { t_s, joint, q, qd }) => {
            log.blowup = Some(Blowup { t_s, joint: joint as u64, q_rad: q, qd_rad_per_s: qd });
            return Ok(false);
        }
        Err(other) => return Err(other.into()),
    }
    let applied = plant.applied_references().map(<[f64]>::to_vec).unwrap_or_else(|| r.to_vec());
    for (log, a) in log.r_applied_rad.iter_mut().zip(applied) {
        log.push(a);
    }
    Ok(true)
}
