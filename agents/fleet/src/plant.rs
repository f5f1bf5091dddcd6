//! The simulated plant node: the coupled robot physics of the simulator, exposing each joint's
//! encoder and motor input as if every joint were separate hardware.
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
//!   (sleep, then spin the last [`SPIN`]) and takes commands until the tick's end less
//!   [`STEP_MARGIN`]; a joint whose command is late keeps its previous one and the late command is
//!   counted; a tick that starts more than one period late is a deadline miss. Every tick start's
//!   lateness is recorded.
//!
//! Both clocks record the period between successive tick starts (p50/p99/max in the log).

use crate::bus::{decode_sample, publisher, put, Rejects};
use anyhow::Result;
use pliant_experiment::Experiment;
use pliant_model::Encoder;
use pliant_msgs::{encode, Blowup, Keys, Motor, PlantLog, Sensor, TrialStart};
use pliant_sim::{build_limited_plant, Plant, SimError};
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
/// Real time: the last part of the wait for a tick start is spent spinning, not sleeping.
pub const SPIN: Duration = Duration::from_micros(200);

/// The plant node's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Clock {
    /// Simulated time: each tick waits for every joint's command (deterministic).
    Lockstep,
    /// Wall clock at the control rate: late commands are replaced by the previous ones.
    Realtime,
}

/// p50, p99 and max of `v` (zeros when empty).
pub fn percentiles(mut v: Vec<f64>) -> [f64; 3] {
    if v.is_empty() {
        return [0.0; 3];
    }
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    [at(0.5), at(0.99), v[v.len() - 1]]
}

/// The trial in progress.
struct Run {
    start: TrialStart,
    /// The tick being collected (or, once `ended`, the number of ticks run).
    seq: usize,
    /// True while the tick's readings are out and its commands are being taken.
    open: bool,
    have: Vec<bool>,
    missing: usize,
    /// Held commands, rad: a late joint keeps its previous one.
    r: Vec<f64>,
    d: Vec<f64>,
    readings: Vec<Sensor>,
    log: PlantLog,
    periods_us: Vec<f64>,
    last_start: Option<Instant>,
    /// Set when the trial is over: Ok (all ticks, or a blow-up recorded in the log) or an error.
    ended: Option<Result<(), String>>,
}

/// The robot and its trial, shared by the motor callback and the node's thread.
struct Core {
    plant: Box<dyn Plant>,
    encoders: Vec<Encoder>,
    sensors: Vec<Publisher<'static>>,
    clock: Clock,
    run: Option<Run>,
}

impl Core {
    /// Puts the robot at rest at the start pose, ready to open tick 0.
    fn begin(&mut self, start: TrialStart) -> Result<()> {
        let n = self.encoders.len();
        let len = start.len as usize;
        self.plant.reset(&start.q0_rad)?;
        for enc in self.encoders.iter_mut() {
            enc.reseed(start.episode);
        }
        self.run = Some(Run {
            seq: 0,
            open: false,
            have: vec![false; n],
            missing: n,
            // Until a joint's first command arrives it holds its start position (no deflection).
            r: start.q0_rad.clone(),
            d: vec![0.0; n],
            readings: Vec::with_capacity(n),
            log: PlantLog {
                trial: start.trial,
                len: start.len,
                q_true_rad: vec![Vec::with_capacity(len); n],
                r_applied_rad: vec![Vec::with_capacity(len); n],
                clamped_ticks: 0,
                late_commands: 0,
                deadline_misses: 0,
                tick_lateness_us: [0.0; 3],
                tick_period_us: [0.0; 3],
                blowup: None,
            },
            periods_us: Vec::with_capacity(len),
            last_start: None,
            ended: (len == 0).then_some(Ok(())),
            start,
        });
        Ok(())
    }

    /// Reads every encoder and publishes the readings of the current tick.
    fn open_tick(&mut self) -> Result<()> {
        let Some(run) = self.run.as_mut() else { return Ok(()) };
        let now = Instant::now();
        if let Some(prev) = run.last_start.replace(now) {
            run.periods_us.push((now - prev).as_secs_f64() * 1e6);
        }
        let t_s = run.seq as f64 * run.start.dt_s;
        run.readings.clear();
        for (i, enc) in self.encoders.iter_mut().enumerate() {
            let q_true = self.plant.positions()[i];
            run.log.q_true_rad[i].push(q_true);
            run.readings.push(Sensor { trial: run.start.trial, seq: run.seq as u64, t_s, q_rad: enc.read(q_true) });
        }
        run.have.fill(false);
        run.missing = run.have.len();
        run.open = true;
        for (p, reading) in self.sensors.iter().zip(&run.readings) {
            p.put(encode(reading)).wait().map_err(|e| anyhow::anyhow!("publishing on {}: {e}", p.key_expr()))?;
        }
        Ok(())
    }

    /// Takes joint `i`'s command if it is the first for the open tick; true when the tick has all.
    fn accept(&mut self, i: usize, m: &Motor) -> bool {
        let Some(run) = self.run.as_mut() else { return false };
        if !run.open || i >= run.have.len() || m.trial != run.start.trial || m.seq != run.seq as u64 || run.have[i] {
            return false;
        }
        run.r[i] = m.r_rad;
        run.d[i] = m.d_rad;
        run.have[i] = true;
        run.missing -= 1;
        run.missing == 0
    }

    /// Closes the open tick: counts late commands, steps the physics with the held commands and
    /// moves to the next tick (opening it in lockstep). Marks the run ended after the last tick
    /// or a blow-up.
    fn close_tick(&mut self) -> Result<()> {
        let Some(run) = self.run.as_mut() else { return Ok(()) };
        run.open = false;
        run.log.late_commands += run.missing as u64;
        match self.plant.step(&run.r, &run.d) {
            Ok(()) => {}
            Err(SimError::Diverged { t_s, joint, q, qd }) => {
                run.log.blowup = Some(Blowup { t_s, joint: joint as u64, q_rad: q, qd_rad_per_s: qd });
                run.ended = Some(Ok(()));
                return Ok(());
            }
            Err(other) => return Err(other.into()),
        }
        let applied = self.plant.applied_references().map(<[f64]>::to_vec).unwrap_or_else(|| run.r.clone());
        for (log, a) in run.log.r_applied_rad.iter_mut().zip(applied) {
            log.push(a);
        }
        run.seq += 1;
        if run.seq == run.start.len as usize {
            run.ended = Some(Ok(()));
        } else if self.clock == Clock::Lockstep {
            self.open_tick()?;
        }
        Ok(())
    }

    /// Lockstep: publishes again the readings of joints whose command is missing.
    fn resend_missing(&self) -> Result<()> {
        let Some(run) = self.run.as_ref().filter(|r| r.open) else { return Ok(()) };
        for i in (0..run.have.len()).filter(|i| !run.have[*i]) {
            let p = &self.sensors[i];
            p.put(encode(&run.readings[i]))
                .wait()
                .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", p.key_expr()))?;
        }
        Ok(())
    }

    /// The finished trial's log (with the clamp count and period statistics).
    fn finish(&mut self) -> Option<(PlantLog, Result<(), String>)> {
        let mut run = self.run.take()?;
        let ended = run.ended.take().unwrap_or(Ok(()));
        run.log.clamped_ticks = self.plant.clamped_ticks();
        run.log.tick_period_us = percentiles(std::mem::take(&mut run.periods_us));
        Some((run.log, ended))
    }
}

struct Shared {
    core: Mutex<Core>,
    /// Signalled when a tick completes (real time), a lockstep trial ends, or a trial is announced.
    wake: Condvar,
    announced: AtomicBool,
    stop: AtomicBool,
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
        if !core.accept(i, &m) {
            return;
        }
        if core.clock == Clock::Lockstep {
            if let Err(err) = core.close_tick() {
                if let Some(run) = core.run.as_mut() {
                    run.ended = Some(Err(format!("{err:#}")));
                }
            }
            if core.run.as_ref().is_some_and(|r| r.ended.is_some()) {
                self.wake.notify_all();
            }
        } else {
            self.wake.notify_all();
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
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) -> Result<()> {
    let n = e.dof();
    let plant = build_limited_plant(&e.chain, e.grid.dt_s, e.integration)?;
    let mut sensors = Vec::with_capacity(n);
    for i in 0..n {
        sensors.push(publisher(&session, keys.sensor(i), false).await?);
    }
    let shared = Arc::new(Shared {
        core: Mutex::new(Core {
            plant,
            encoders: (0..n).map(|i| Encoder::new(&e.sensors, i)).collect(),
            sensors,
            clock,
            run: None,
        }),
        wake: Condvar::new(),
        announced: AtomicBool::new(false),
        stop: AtomicBool::new(false),
    });
    let rejects = Arc::new(Rejects::default());
    let _alive = session.liveliness().declare_token(keys.plant_alive()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let (trial_tx, trial_rx) = mpsc::channel::<TrialStart>();
    let _trials = {
        let (shared, rejects) = (shared.clone(), rejects.clone());
        let trial_tx = Mutex::new(trial_tx);
        session
            .declare_subscriber(keys.trial())
            .callback(move |sample| {
                if let Some(s) = decode_sample::<TrialStart>(&sample, &rejects) {
                    let _ = trial_tx.lock().unwrap_or_else(PoisonError::into_inner).send(s);
                    shared.announced.store(true, Ordering::SeqCst);
                    shared.wake.notify_all();
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?
    };
    let _motors = {
        let (shared, rejects, keys) = (shared.clone(), rejects.clone(), keys.clone());
        session
            .declare_subscriber(keys.all_motors())
            .callback(move |sample| shared.command(&sample, &keys, &rejects))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?
    };
    tracing::info!(robot = keys.robot_prefix(), joints = n, ?clock, "plant node up");
    let (log_tx, mut log_rx) = tokio::sync::mpsc::unbounded_channel::<PlantLog>();
    let node = {
        let shared = shared.clone();
        std::thread::Builder::new().name("plant ticks".into()).spawn(move || serve(&shared, &trial_rx, &log_tx))?
    };
    let outcome = loop {
        tokio::select! {
            _ = shutdown.changed() => break Ok(()),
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
    match node.join() {
        Ok(r) => r.and(outcome),
        Err(_) => anyhow::bail!("the plant's tick thread panicked"),
    }
}

/// The node's thread: waits for announcements and runs their trials until stopped.
fn serve(
    shared: &Shared,
    trials: &mpsc::Receiver<TrialStart>,
    logs: &tokio::sync::mpsc::UnboundedSender<PlantLog>,
) -> Result<()> {
    let n = shared.lock().encoders.len();
    let mut pending: Option<TrialStart> = None;
    while !shared.stop.load(Ordering::SeqCst) {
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
        let outcome = match clock {
            Clock::Lockstep => lockstep_trial(shared, start, trials),
            Clock::Realtime => realtime_trial(shared, start, trials),
        };
        let finished = shared.lock().finish();
        match outcome? {
            Ok(()) => {
                let sent = match finished {
                    Some((_, Err(err))) => anyhow::bail!("trial {trial}: {err}"),
                    Some((log, Ok(()))) => logs.send(log).is_ok(),
                    None => true,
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

/// Lockstep: starts the trial; the motor callback runs it; this thread resends, times out and
/// watches for announcements and shutdown.
fn lockstep_trial(
    shared: &Shared,
    start: TrialStart,
    trials: &mpsc::Receiver<TrialStart>,
) -> Result<Result<(), Abort>> {
    let mut core = shared.lock();
    core.begin(start)?;
    if core.run.as_ref().is_some_and(|r| r.ended.is_none()) {
        core.open_tick()?;
    }
    let mut progress = (0usize, Instant::now());
    loop {
        let Some(run) = core.run.as_ref() else { return Ok(Ok(())) };
        if run.ended.is_some() {
            return Ok(Ok(()));
        }
        if shared.stop.load(Ordering::SeqCst) {
            return Ok(Err(Abort::Stop));
        }
        if shared.announced.load(Ordering::SeqCst) {
            drop(core);
            if let Some(next) = announced(shared, trials) {
                shared.lock().run = None;
                return Ok(Err(next));
            }
            core = shared.lock();
            continue;
        }
        let now = Instant::now();
        if run.seq != progress.0 {
            progress = (run.seq, now);
        } else if now - progress.1 >= COMMAND_TIMEOUT {
            tracing::warn!(
                trial = run.start.trial,
                seq = run.seq,
                missing = run.missing,
                "commands did not arrive: trial abandoned"
            );
            core.run = None;
            return Ok(Err(Abort::Abandoned));
        } else if now - progress.1 >= RESEND {
            tracing::debug!(seq = run.seq, missing = run.missing, "commands missing: publishing the readings again");
            core.resend_missing()?;
        }
        core = shared.wake.wait_timeout(core, RESEND).unwrap_or_else(PoisonError::into_inner).0;
    }
}

/// Real time: one trial on the wall clock (see the module docs).
fn realtime_trial(
    shared: &Shared,
    start: TrialStart,
    trials: &mpsc::Receiver<TrialStart>,
) -> Result<Result<(), Abort>> {
    let dt = Duration::from_secs_f64(start.dt_s);
    let len = start.len as usize;
    let mut lateness = Vec::with_capacity(len);
    let mut misses = 0u64;
    let t0 = Instant::now() + Duration::from_millis(20);
    shared.lock().begin(start)?;
    for seq in 0..len {
        let tick = t0 + dt * seq as u32;
        let now = Instant::now();
        if tick > now + SPIN {
            std::thread::sleep(tick - now - SPIN);
        }
        while Instant::now() < tick {
            std::hint::spin_loop();
        }
        let late = Instant::now() - tick;
        lateness.push(late.as_secs_f64() * 1e6);
        if late > dt {
            misses += 1;
        }
        if shared.stop.load(Ordering::SeqCst) {
            return Ok(Err(Abort::Stop));
        }
        if let Some(next) = announced(shared, trials) {
            shared.lock().run = None;
            return Ok(Err(next));
        }
        let mut core = shared.lock();
        core.open_tick()?;
        let cutoff = tick + dt.saturating_sub(STEP_MARGIN);
        loop {
            let now = Instant::now();
            let waiting = core.run.as_ref().is_some_and(|r| r.missing > 0);
            if !waiting || now >= cutoff || shared.stop.load(Ordering::SeqCst) {
                break;
            }
            core = shared.wake.wait_timeout(core, cutoff - now).unwrap_or_else(PoisonError::into_inner).0;
        }
        core.close_tick()?;
        if core.run.as_ref().is_none_or(|r| r.ended.is_some()) {
            break;
        }
    }
    let mut core = shared.lock();
    if let Some(run) = core.run.as_mut() {
        run.log.deadline_misses = misses;
        run.log.tick_lateness_us = percentiles(lateness);
    }
    Ok(Ok(()))
}
