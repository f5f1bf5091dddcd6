//! The plant node's tick logic with no I/O, over any [`Actuator`]: the simulator in a simulated
//! fleet, a hardware driver on a real one.
//!
//! A trial: [`PlantCore::begin`] on a [`TrialStart`] brings the robot to rest at the start pose;
//! then for each tick `seq`, [`PlantCore::open_tick`] reads every encoder and returns the readings
//! to publish; [`PlantCore::accept`] takes each joint's [`Motor`] command for that tick (the first
//! one; duplicates, other ticks and other trials are refused with the reason); [`PlantCore::close_tick`]
//! commands the actuator with the held commands and lets one period pass. A joint whose command
//! did not come by the close keeps its previous one and the late command is counted. After the
//! last tick, or a runaway (recorded as the log's `blowup`), [`PlantCore::finish`] returns the
//! [`PlantLog`].
//!
//! Between trials a real-time node may run the robot free ([`PlantCore::free_start`]): ticks of
//! trial 0 ([`PlantCore::free_open`], [`PlantCore::accept`], [`PlantCore::free_close`]) with the
//! command in force held for a joint whose command is late, no log, until a trial begins. This is
//! what a robot does between trials anyway (hardware does not stop); agents command it in their
//! mode (`teach`, `hold`, or the last command in `track`).
//!
//! Clocks (the adapter calls the same functions on either): in lockstep a tick closes when
//! [`Accept::Complete`] says every command is in; in real time it closes at its deadline whatever
//! came ([`Schedule`] gives the tick starts and counts deadline misses). Time is passed in
//! (`Instant`), never read here, so both clocks are tested without waiting.

use pliant_model::actuator::{Actuator, ActuatorError};
use pliant_msgs::{Blowup, Motor, PlantLog, Sensor, TrialStart};
use std::time::{Duration, Instant};

/// The plant node's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Clock {
    /// Simulated time: each tick waits for every joint's command (deterministic).
    #[default]
    Lockstep,
    /// Wall clock at the control rate: late commands are replaced by the previous ones.
    Realtime,
}

/// Why the plant core could not go on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlantError {
    /// A trial start for another number of joints.
    #[error("trial {trial} starts {got} joints on a {expected}-joint robot")]
    WrongJoints { trial: u64, got: usize, expected: usize },
    /// The actuator failed (other than a runaway, which ends the trial as diverged).
    #[error(transparent)]
    Actuator(#[from] ActuatorError),
}

/// What became of a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accept {
    /// Taken; other joints' commands are still missing.
    Taken,
    /// Taken, and it was the tick's last missing one.
    Complete,
    /// No tick is open (none running, or between close and open).
    NotOpen,
    /// For another trial or another tick (a late one in real time, a stale resend).
    OtherTick,
    /// This joint's command for the tick is already in.
    Duplicate,
    /// No such joint on this robot.
    UnknownJoint,
}

/// How a closed tick left the trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TickEnd {
    /// More ticks to run: open the next.
    Next,
    /// The trial is over (its last tick, or a runaway): call [`PlantCore::finish`].
    Ended,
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

/// Real time: when each tick starts, and how late it did.
#[derive(Debug, Clone)]
pub struct Schedule {
    t0: Instant,
    dt: Duration,
    lateness_us: Vec<f64>,
    misses: u64,
}

impl Schedule {
    /// Tick `seq` starts at `t0 + seq dt`.
    pub fn new(t0: Instant, dt: Duration) -> Self {
        Self { t0, dt, lateness_us: Vec::new(), misses: 0 }
    }

    /// When tick `seq` is due.
    pub fn due(&self, seq: usize) -> Instant {
        self.t0 + self.dt * seq as u32
    }

    /// When tick `seq`'s commands must be in (its end less `margin`, kept for the step).
    pub fn cutoff(&self, seq: usize, margin: Duration) -> Instant {
        self.due(seq) + self.dt.saturating_sub(margin)
    }

    /// Records that tick `seq` started at `now`; a start more than one period late is a miss.
    pub fn started(&mut self, seq: usize, now: Instant) {
        let late = now.saturating_duration_since(self.due(seq));
        self.lateness_us.push(late.as_secs_f64() * 1e6);
        if late > self.dt {
            self.misses += 1;
        }
    }

    /// Ticks started more than a period late.
    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// p50, p99, max of the tick-start lateness, µs.
    pub fn lateness_us(&self) -> [f64; 3] {
        percentiles(self.lateness_us.clone())
    }
}

#[derive(Debug)]
struct Run {
    start: TrialStart,
    /// The tick being collected (or, once ended, the number of ticks run).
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
    ended: bool,
}

/// Between trials: the free run's open tick.
#[derive(Debug)]
struct FreeRun {
    seq: u64,
    dt_s: f64,
    open: bool,
    have: Vec<bool>,
    readings: Vec<Sensor>,
    /// Ticks closed without a joint's command (that joint kept its previous one).
    late: u64,
}

/// The plant node's state (see the module docs).
#[derive(Debug)]
pub struct PlantCore<A> {
    actuator: A,
    run: Option<Run>,
    free: Option<FreeRun>,
    /// The command in force `(r, d)`, once the actuator has been prepared.
    held: Option<(Vec<f64>, Vec<f64>)>,
    q_buf: Vec<f64>,
    /// Per joint, the actuator's stale-reading count after the last read.
    stale_seen: Vec<u64>,
    /// Per joint, whether the last read repeated the previous reading (see [`Sensor::stale`]).
    stale_now: Vec<bool>,
}

impl<A: Actuator> PlantCore<A> {
    pub fn new(actuator: A) -> Self {
        let n = actuator.dof();
        Self {
            actuator,
            run: None,
            free: None,
            held: None,
            q_buf: vec![0.0; n],
            stale_seen: vec![0; n],
            stale_now: vec![false; n],
        }
    }

    /// Takes the actuator's stale-reading counts as seen (after `prepare`, which may reset them).
    fn sync_stale(&mut self) {
        if let Some(counts) = self.actuator.stale_readings() {
            self.stale_seen.iter_mut().zip(counts).for_each(|(seen, &c)| *seen = c);
        }
        self.stale_now.fill(false);
    }

    /// Starts a free run (see the module docs): ticks of trial 0 at period `dt_s` from the
    /// command in force, or, on an actuator never prepared, at rest at `q0_rad` with `r = q0`,
    /// `d = 0`. Ends a running trial's run (call between trials).
    pub fn free_start(&mut self, q0_rad: &[f64], dt_s: f64) -> Result<(), PlantError> {
        let n = self.dof();
        if self.held.is_none() {
            if q0_rad.len() != n {
                return Err(PlantError::WrongJoints { trial: 0, got: q0_rad.len(), expected: n });
            }
            self.actuator.prepare(q0_rad, 0)?;
            self.sync_stale();
            self.held = Some((q0_rad.to_vec(), vec![0.0; n]));
        }
        self.run = None;
        self.free =
            Some(FreeRun { seq: 0, dt_s, open: false, have: vec![false; n], readings: Vec::with_capacity(n), late: 0 });
        Ok(())
    }

    /// Whether a free run is on.
    pub fn free_running(&self) -> bool {
        self.free.is_some()
    }

    /// The free run's next (or open) tick.
    pub fn free_seq(&self) -> Option<u64> {
        self.free.as_ref().map(|f| f.seq)
    }

    /// Whether every joint's command for the free run's open tick is in.
    pub fn free_commands_in(&self) -> bool {
        self.free.as_ref().is_some_and(|f| f.open && f.have.iter().all(|h| *h))
    }

    /// Free-run ticks closed without some joint's command so far.
    pub fn free_late(&self) -> u64 {
        self.free.as_ref().map_or(0, |f| f.late)
    }

    /// Reads every encoder for the free run's next tick; the readings (trial 0) to publish.
    pub fn free_open(&mut self) -> Result<&[Sensor], PlantError> {
        let Self { actuator, free, q_buf, stale_seen, stale_now, .. } = self;
        let Some(free) = free.as_mut() else { return Ok(&[]) };
        read_into(actuator, q_buf, stale_seen, stale_now)?;
        let t_s = free.seq as f64 * free.dt_s;
        free.readings.clear();
        for (&q, &stale) in q_buf.iter().zip(stale_now.iter()) {
            free.readings.push(Sensor { trial: 0, seq: free.seq, t_s, q_rad: q, stale });
        }
        free.have.fill(false);
        free.open = true;
        Ok(&free.readings)
    }

    /// Closes the free run's open tick: the commands taken (a joint without one keeps its
    /// previous), one period. A runaway ends the free run with the error.
    pub fn free_close(&mut self) -> Result<(), PlantError> {
        let (Some(free), Some((r, d))) = (self.free.as_mut(), self.held.as_ref()) else { return Ok(()) };
        free.open = false;
        if free.have.iter().any(|h| !h) {
            free.late += 1;
        }
        free.seq += 1;
        let outcome = self.actuator.command(r, d).and_then(|()| self.actuator.advance());
        if outcome.is_err() {
            self.free = None;
        }
        Ok(outcome?)
    }

    /// Ends the free run.
    pub fn free_stop(&mut self) {
        self.free = None;
    }

    pub fn dof(&self) -> usize {
        self.q_buf.len()
    }

    /// The actuator (e.g. a simulator's contact forces after a tick).
    pub fn actuator(&self) -> &A {
        &self.actuator
    }

    pub fn actuator_mut(&mut self) -> &mut A {
        &mut self.actuator
    }

    /// The running trial.
    pub fn trial(&self) -> Option<u64> {
        self.run.as_ref().map(|r| r.start.trial)
    }

    /// The tick being collected.
    pub fn seq(&self) -> Option<usize> {
        self.run.as_ref().map(|r| r.seq)
    }

    /// Whether the running trial is over (call [`Self::finish`]).
    pub fn ended(&self) -> bool {
        self.run.as_ref().is_some_and(|r| r.ended)
    }

    /// Commands still missing for the open tick.
    pub fn missing(&self) -> usize {
        self.run.as_ref().filter(|r| r.open).map_or(0, |r| r.missing)
    }

    /// Starts `start`: the robot at rest at its start pose, ready to open tick 0. A trial of length
    /// 0 is over at once.
    pub fn begin(&mut self, start: TrialStart) -> Result<(), PlantError> {
        let n = self.dof();
        if start.q0_rad.len() != n {
            return Err(PlantError::WrongJoints { trial: start.trial, got: start.q0_rad.len(), expected: n });
        }
        self.run = None;
        self.free = None;
        self.held = Some((start.q0_rad.clone(), vec![0.0; n]));
        let len = start.len as usize;
        self.actuator.prepare(&start.q0_rad, start.episode)?;
        self.sync_stale();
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
                case: start.case.clone(),
                phase: start.phase,
                len: start.len,
                q_true_rad: vec![Vec::with_capacity(len); n],
                r_applied_rad: vec![Vec::with_capacity(len); n],
                contact_force_n: vec![Vec::with_capacity(len); self.actuator.contact_forces_n().map_or(0, |f| f.len())],
                clamped_ticks: 0,
                late_commands: 0,
                deadline_misses: 0,
                tick_lateness_us: [0.0; 3],
                tick_period_us: [0.0; 3],
                blowup: None,
                stale_readings: Vec::new(),
                attempt: start.attempt,
            },
            periods_us: Vec::with_capacity(len),
            last_start: None,
            ended: len == 0,
            start,
        });
        Ok(())
    }

    /// Reads every encoder for the current tick (started at `now`) and returns the readings to
    /// publish, one per joint. Empty when no trial runs or it has ended.
    pub fn open_tick(&mut self, now: Instant) -> Result<&[Sensor], PlantError> {
        let Some(run) = self.run.as_mut().filter(|r| !r.ended) else { return Ok(&[]) };
        if let Some(prev) = run.last_start.replace(now) {
            run.periods_us.push(now.saturating_duration_since(prev).as_secs_f64() * 1e6);
        }
        read_into(&mut self.actuator, &mut self.q_buf, &mut self.stale_seen, &mut self.stale_now)?;
        let truth = self.actuator.true_positions().unwrap_or(&self.q_buf);
        let t_s = run.seq as f64 * run.start.dt_s;
        run.readings.clear();
        for (i, (&q, &stale)) in self.q_buf.iter().zip(&self.stale_now).enumerate() {
            run.log.q_true_rad[i].push(truth[i]);
            run.readings.push(Sensor { trial: run.start.trial, seq: run.seq as u64, t_s, q_rad: q, stale });
        }
        run.have.fill(false);
        run.missing = run.have.len();
        run.open = true;
        Ok(&run.readings)
    }

    /// Takes joint `joint`'s command if it is the first for the open tick.
    pub fn accept(&mut self, joint: usize, m: &Motor) -> Accept {
        if let Some(free) = self.free.as_mut().filter(|f| f.open) {
            let Some((r, d)) = self.held.as_mut() else { return Accept::NotOpen };
            if joint >= free.have.len() {
                return Accept::UnknownJoint;
            }
            if m.trial != 0 || m.seq != free.seq {
                return Accept::OtherTick;
            }
            if free.have[joint] {
                return Accept::Duplicate;
            }
            r[joint] = m.r_rad;
            d[joint] = m.d_rad;
            free.have[joint] = true;
            return if free.have.iter().all(|h| *h) { Accept::Complete } else { Accept::Taken };
        }
        let Some(run) = self.run.as_mut().filter(|r| r.open) else { return Accept::NotOpen };
        if joint >= run.have.len() {
            return Accept::UnknownJoint;
        }
        if m.trial != run.start.trial || m.seq != run.seq as u64 {
            return Accept::OtherTick;
        }
        if run.have[joint] {
            return Accept::Duplicate;
        }
        run.r[joint] = m.r_rad;
        run.d[joint] = m.d_rad;
        run.have[joint] = true;
        run.missing -= 1;
        if run.missing == 0 {
            Accept::Complete
        } else {
            Accept::Taken
        }
    }

    /// The readings of the open tick whose joint's command is missing (lockstep resends them).
    pub fn missing_readings(&self) -> impl Iterator<Item = (usize, &Sensor)> {
        self.run.iter().filter(|r| r.open).flat_map(|r| r.readings.iter().enumerate().filter(|(i, _)| !r.have[*i]))
    }

    /// Closes the open tick: counts missing commands as late, commands the actuator with the held
    /// commands and lets one period pass.
    pub fn close_tick(&mut self) -> Result<TickEnd, PlantError> {
        let Some(run) = self.run.as_mut().filter(|r| !r.ended) else { return Ok(TickEnd::Ended) };
        run.open = false;
        run.log.late_commands += run.missing as u64;
        if let Some((r, d)) = self.held.as_mut() {
            r.copy_from_slice(&run.r);
            d.copy_from_slice(&run.d);
        }
        self.actuator.command(&run.r, &run.d)?;
        match self.actuator.advance() {
            Ok(()) => {}
            Err(ActuatorError::Runaway { t_s, joint, q_rad, qd_rad_per_s }) => {
                run.log.blowup = Some(Blowup { t_s, joint: joint as u64, q_rad, qd_rad_per_s });
                run.ended = true;
                return Ok(TickEnd::Ended);
            }
            Err(other) => return Err(other.into()),
        }
        // What reached the motors with this command (letting the period pass does not change it).
        let applied = self.actuator.applied_references().unwrap_or(&run.r);
        for (log, &a) in run.log.r_applied_rad.iter_mut().zip(applied) {
            log.push(a);
        }
        if let Some(forces) = self.actuator.contact_forces_n() {
            for (log, &f) in run.log.contact_force_n.iter_mut().zip(forces) {
                log.push(f);
            }
        }
        run.seq += 1;
        if run.seq == run.start.len as usize {
            run.ended = true;
            return Ok(TickEnd::Ended);
        }
        Ok(TickEnd::Next)
    }

    /// Drops the running trial (a newer announcement, commands that never came, a lost peer) and
    /// stops the actuator. Returns the dropped trial.
    pub fn abandon(&mut self) -> Option<u64> {
        let dropped = self.run.take().map(|r| r.start.trial);
        if let Err(err) = self.actuator.stop() {
            tracing::warn!(%err, "stopping the actuator");
        }
        dropped
    }

    /// The trial's log (with the clamp count and period statistics; real time: with `schedule`'s
    /// misses and lateness). `None` when no trial ran.
    pub fn finish(&mut self, schedule: Option<&Schedule>) -> Option<PlantLog> {
        let mut run = self.run.take()?;
        run.log.clamped_ticks = self.actuator.altered_commands();
        if let Some(stale) = self.actuator.stale_readings().filter(|s| s.iter().any(|n| *n > 0)) {
            run.log.stale_readings = stale.to_vec();
        }
        run.log.tick_period_us = percentiles(std::mem::take(&mut run.periods_us));
        if let Some(s) = schedule {
            run.log.deadline_misses = s.misses();
            run.log.tick_lateness_us = s.lateness_us();
        }
        Some(run.log)
    }
}

/// Reads every encoder of `actuator` into `q` and marks in `stale_now` the joints whose device did
/// not answer (their stale-reading count grew past `stale_seen`).
fn read_into<A: Actuator>(
    actuator: &mut A,
    q: &mut [f64],
    stale_seen: &mut [u64],
    stale_now: &mut [bool],
) -> Result<(), ActuatorError> {
    actuator.read_joints(q)?;
    stale_now.fill(false);
    if let Some(counts) = actuator.stale_readings() {
        for ((seen, now), &c) in stale_seen.iter_mut().zip(stale_now.iter_mut()).zip(counts) {
            *now = c > *seen;
            *seen = c;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use pliant_model::actuator::{ScriptStep, ScriptedActuator};

    fn script(ticks: usize) -> ScriptedActuator {
        let steps = (0..ticks).map(|j| ScriptStep { joints_rad: vec![0.01 * j as f64, -0.01 * j as f64], fault: None });
        ScriptedActuator::new(2, steps.collect()).unwrap()
    }

    fn start(len: u64) -> TrialStart {
        TrialStart {
            trial: 7,
            case: "c".into(),
            phase: pliant_msgs::Phase::Learning,
            len,
            dt_s: 0.001,
            q0_rad: vec![0.1, 0.2],
            episode: 7,
            attempt: 0,
        }
    }

    fn motor(seq: u64, r: f64) -> Motor {
        Motor { trial: 7, seq, r_rad: r, d_rad: 0.3 }
    }

    #[test]
    fn a_lockstep_tick_closes_on_the_last_command_and_refuses_the_rest() {
        let mut p = PlantCore::new(script(2));
        assert_eq!(p.accept(0, &motor(0, 0.0)), Accept::NotOpen);
        p.begin(start(2)).unwrap();
        let readings = p.open_tick(Instant::now()).unwrap().to_vec();
        assert_eq!(readings.len(), 2);
        assert_eq!((readings[1].trial, readings[1].seq, readings[1].q_rad), (7, 0, -0.0));
        assert_eq!(p.accept(0, &motor(0, 0.5)), Accept::Taken);
        assert_eq!(p.accept(0, &motor(0, 0.9)), Accept::Duplicate);
        assert_eq!(p.accept(1, &motor(1, 0.9)), Accept::OtherTick);
        assert_eq!(p.accept(2, &motor(0, 0.9)), Accept::UnknownJoint);
        assert_eq!(p.missing_readings().map(|(i, _)| i).collect::<Vec<_>>(), vec![1]);
        assert_eq!(p.accept(1, &motor(0, 0.6)), Accept::Complete);
        assert_eq!(p.close_tick().unwrap(), TickEnd::Next);
        p.open_tick(Instant::now()).unwrap();
        p.accept(0, &motor(1, 0.7));
        p.accept(1, &motor(1, 0.8));
        assert_eq!(p.close_tick().unwrap(), TickEnd::Ended);
        assert!(p.ended());
        let log = p.finish(None).unwrap();
        assert_eq!(log.r_applied_rad, vec![vec![0.5, 0.7], vec![0.6, 0.8]]);
        // No simulator: the log's positions are the encoders'.
        assert_eq!(log.q_true_rad, vec![vec![0.0, 0.01], vec![0.0, -0.01]]);
        assert_eq!(log.late_commands, 0);
        assert_eq!(p.actuator().commands[0], (vec![0.5, 0.6], vec![0.3, 0.3]));
        assert_eq!(p.actuator().prepared, vec![(vec![0.1, 0.2], 7)]);
    }

    #[test]
    fn a_late_command_in_real_time_keeps_the_previous_one_and_is_counted() {
        let mut p = PlantCore::new(script(3));
        p.begin(start(3)).unwrap();
        let t0 = Instant::now();
        let mut schedule = Schedule::new(t0, Duration::from_millis(1));
        schedule.started(0, t0);
        p.open_tick(t0).unwrap();
        p.accept(0, &motor(0, 0.5));
        p.accept(1, &motor(0, 0.6));
        p.close_tick().unwrap();
        // Tick 1: joint 1's command misses the cutoff; tick 1 starts 2.5 periods late (a miss),
        // tick 2 two periods late (another).
        schedule.started(1, t0 + Duration::from_micros(3500));
        p.open_tick(t0 + Duration::from_micros(3500)).unwrap();
        p.accept(0, &motor(1, 0.7));
        p.close_tick().unwrap();
        // It arrives during tick 2 and is not taken for tick 2.
        schedule.started(2, t0 + Duration::from_millis(4));
        p.open_tick(t0 + Duration::from_millis(4)).unwrap();
        assert_eq!(p.accept(1, &motor(1, 0.9)), Accept::OtherTick);
        p.accept(0, &motor(2, 0.7));
        p.accept(1, &motor(2, 0.1));
        p.close_tick().unwrap();
        let log = p.finish(Some(&schedule)).unwrap();
        assert_eq!(log.late_commands, 1);
        assert_eq!(log.r_applied_rad[1], vec![0.6, 0.6, 0.1]);
        assert_eq!(log.deadline_misses, 2);
        assert_eq!(log.tick_lateness_us[2], 2500.0);
        assert_eq!(log.tick_period_us[2], 3500.0);
    }

    #[test]
    fn a_runaway_ends_the_trial_as_a_blowup_and_other_faults_are_errors() {
        #[derive(Debug)]
        struct Runaway(ScriptedActuator);
        impl Actuator for Runaway {
            fn dof(&self) -> usize {
                2
            }
            fn prepare(&mut self, q: &[f64], e: u64) -> Result<(), ActuatorError> {
                self.0.prepare(q, e)
            }
            fn read_joints(&mut self, out: &mut [f64]) -> Result<(), ActuatorError> {
                self.0.read_joints(out)
            }
            fn command(&mut self, r: &[f64], d: &[f64]) -> Result<(), ActuatorError> {
                self.0.command(r, d)
            }
            fn advance(&mut self) -> Result<(), ActuatorError> {
                Err(ActuatorError::Runaway { t_s: 0.001, joint: 1, q_rad: 9.0, qd_rad_per_s: 1e5 })
            }
        }
        let mut p = PlantCore::new(Runaway(script(3)));
        p.begin(start(3)).unwrap();
        p.open_tick(Instant::now()).unwrap();
        assert_eq!(p.close_tick().unwrap(), TickEnd::Ended);
        let log = p.finish(None).unwrap();
        assert_eq!(log.blowup.map(|b| b.joint), Some(1));
        // Missing commands at the close were late (the start pose held).
        assert_eq!(log.late_commands, 2);

        let steps = vec![ScriptStep { joints_rad: vec![0.0, 0.0], fault: Some("encoder lost".into()) }];
        let mut p = PlantCore::new(ScriptedActuator::new(2, steps).unwrap());
        p.begin(start(3)).unwrap();
        p.open_tick(Instant::now()).unwrap();
        assert!(matches!(p.close_tick(), Err(PlantError::Actuator(ActuatorError::Fault { .. }))));
    }

    #[test]
    fn a_reading_the_device_did_not_answer_is_marked_stale_and_prepare_resets_the_count() {
        /// Joint 1's device is silent on the ticks in `silent`; `prepare` zeroes the counts (as a
        /// qbmove bus does).
        #[derive(Debug)]
        struct Silent {
            inner: ScriptedActuator,
            silent: Vec<usize>,
            reads: usize,
            stale: Vec<u64>,
        }
        impl Actuator for Silent {
            fn dof(&self) -> usize {
                2
            }
            fn prepare(&mut self, q: &[f64], e: u64) -> Result<(), ActuatorError> {
                self.stale.fill(0);
                self.inner.prepare(q, e)
            }
            fn read_joints(&mut self, out: &mut [f64]) -> Result<(), ActuatorError> {
                if self.silent.contains(&self.reads) {
                    self.stale[1] += 1;
                }
                self.reads += 1;
                self.inner.read_joints(out)
            }
            fn command(&mut self, r: &[f64], d: &[f64]) -> Result<(), ActuatorError> {
                self.inner.command(r, d)
            }
            fn advance(&mut self) -> Result<(), ActuatorError> {
                self.inner.advance()
            }
            fn stale_readings(&self) -> Option<&[u64]> {
                Some(&self.stale)
            }
        }
        let mut p = PlantCore::new(Silent { inner: script(8), silent: vec![1, 2, 4], reads: 0, stale: vec![5, 5] });
        p.begin(start(3)).unwrap();
        let mut marks = Vec::new();
        for seq in 0..3 {
            let r = p.open_tick(Instant::now()).unwrap().to_vec();
            marks.push((r[0].stale, r[1].stale));
            p.accept(0, &motor(seq, 0.0));
            p.accept(1, &motor(seq, 0.0));
            p.close_tick().unwrap();
        }
        assert_eq!(marks, [(false, false), (false, true), (false, true)]);
        assert_eq!(p.finish(None).unwrap().stale_readings, vec![0, 2]);
        // The next trial's prepare zeroes the device's counts: the next silent read is marked.
        p.begin(start(3)).unwrap();
        let r = p.open_tick(Instant::now()).unwrap().to_vec();
        assert!(!r[1].stale);
        p.accept(0, &motor(0, 0.0));
        p.accept(1, &motor(0, 0.0));
        p.close_tick().unwrap();
        assert!(p.open_tick(Instant::now()).unwrap()[1].stale);
    }

    #[test]
    fn a_start_for_another_robot_is_refused_and_abandon_stops_the_actuator() {
        let mut p = PlantCore::new(script(3));
        let bad = TrialStart { q0_rad: vec![0.0; 3], ..start(3) };
        assert_eq!(p.begin(bad), Err(PlantError::WrongJoints { trial: 7, got: 3, expected: 2 }));
        p.begin(start(3)).unwrap();
        assert_eq!(p.abandon(), Some(7));
        assert_eq!(p.actuator().stops, 1);
        assert!(p.open_tick(Instant::now()).unwrap().is_empty());
    }

    #[test]
    fn a_free_run_holds_the_last_command_takes_trial_0_commands_and_ends_at_a_trial() {
        let mut p = PlantCore::new(script(8));
        // Never prepared: the free run starts at rest at q0 with r = q0, d = 0.
        p.free_start(&[0.1, 0.2], 0.001).unwrap();
        assert_eq!(p.actuator().prepared, vec![(vec![0.1, 0.2], 0)]);
        let readings = p.free_open().unwrap().to_vec();
        assert_eq!((readings[0].trial, readings[0].seq), (0, 0));
        assert_eq!(p.accept(0, &Motor { trial: 0, seq: 0, r_rad: 0.5, d_rad: 0.0 }), Accept::Taken);
        assert_eq!(p.accept(0, &Motor { trial: 0, seq: 0, r_rad: 0.9, d_rad: 0.0 }), Accept::Duplicate);
        assert_eq!(p.accept(1, &motor(0, 0.9)), Accept::OtherTick);
        p.free_close().unwrap();
        // Joint 1 sent nothing: it kept r = q0.
        assert_eq!(p.actuator().commands[0], (vec![0.5, 0.2], vec![0.0, 0.0]));
        assert_eq!((p.free_late(), p.free_seq()), (1, Some(1)));
        p.free_open().unwrap();
        assert_eq!(p.accept(1, &Motor { trial: 0, seq: 1, r_rad: 0.3, d_rad: 0.1 }), Accept::Taken);
        assert_eq!(p.accept(0, &Motor { trial: 0, seq: 1, r_rad: 0.4, d_rad: 0.1 }), Accept::Complete);
        p.free_close().unwrap();
        assert_eq!(p.actuator().commands[1], (vec![0.4, 0.3], vec![0.1, 0.1]));
        // A trial ends the free run; after it, a new free run holds the trial's last command.
        p.begin(start(1)).unwrap();
        assert!(!p.free_running());
        p.open_tick(Instant::now()).unwrap();
        p.accept(0, &motor(0, 0.7));
        p.accept(1, &motor(0, 0.8));
        p.close_tick().unwrap();
        p.finish(None).unwrap();
        p.free_start(&[0.0, 0.0], 0.001).unwrap();
        assert_eq!(p.actuator().prepared.len(), 2);
        p.free_open().unwrap();
        p.free_close().unwrap();
        assert_eq!(p.actuator().commands.last().unwrap(), &(vec![0.7, 0.8], vec![0.3, 0.3]));
    }
}
