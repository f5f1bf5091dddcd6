//! One joint's agent as a state machine with no I/O: events in, values out. It holds the
//! feedforward table and gains of the current trial, runs the online law (24) on its own joint's
//! encoder readings and keeps the trial's log; it never uses another joint's data. The zenoh
//! node (`pliant_fleet::agent`), the in-process runner and a local actuator loop
//! ([`crate::local`]) all drive this one type, so they agree by construction.
//!
//! Events and what they return:
//! - [`JointAgent::on_table`]: a decoded [`Table`] (its checksum already verified by decoding)
//!   becomes the latest; the [`TableAck`] to publish comes back.
//! - [`JointAgent::on_trial`]: a [`TrialStart`]. The trial runs only on the table for that trial
//!   (the same case, phase, number and length, [`Table::is_for`]); without it the agent sits the
//!   trial out ([`Warning::NoTable`]), so a table of another trial is never run. A first reading
//!   that overtook the announcement (see below) is applied at once and its [`Tick`] returned.
//! - [`JointAgent::on_reading`]: a [`Sensor`] reading. For the running trial's next tick it returns
//!   the [`Tick`]: the [`Motor`] command, the [`State`] sample, and the finished [`JointLog`] after
//!   the last tick. Anything else returns `None` and is counted in [`AgentStats`]: a duplicate or
//!   an out-of-order reading, one for another trial, one past the table's end. A first reading
//!   (`seq` 0) of a trial not started here yet is kept: the announcement comes from the learner and
//!   the readings from the plant, on different links, so the reading can arrive first.
//! - Free-running readings (`trial` 0: a real-time plant between trials) go to the mode logic of
//!   [`crate::teach`]: every one is answered with the mode's command (trial 0, the same `seq`)
//!   and a state sample; a resent or older `seq` (other than 0, which starts a new free run) is a
//!   duplicate.
//! - [`JointAgent::on_mode`]: a [`ModeRequest`]; the [`ModeReply`] says whether it was taken.
//!   Refused while a trial runs (modes change between trials or while idle), without a
//!   [`TeachSetup`] for `teach`/`hold`, and for a `hold` input outside `[0, MAX_HOLD_D_RAD]`. An
//!   agent that is not in `track` sits trials out ([`Warning::NotTracking`]).
//! - [`JointAgent::on_plant`]: the plant's liveliness. When it goes away during a trial, the
//!   trial is dropped (its readings will not come) with [`Warning::PlantLost`]; while idle, that
//!   is a planned stop or a restart between trials and nothing is said.

use crate::teach::{follow_with_play, holding_reference, AgentMode, Ramp, TeachSetup, MAX_HOLD_D_RAD};
use pliant_control::law::online_command;
use pliant_model::{SensorConfig, VelocityFilter};
use pliant_msgs::{JointLog, ModeReply, ModeRequest, Motor, Phase, Sensor, State, Table, TableAck, TrialStart};

/// The `trial` of the plant's free-running readings and the commands that answer them.
pub const FREE_RUN_TRIAL: u64 = 0;

/// What one tick of the running trial produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Tick {
    /// The command for this tick, to the actuator.
    pub motor: Motor,
    /// The joint's state at this tick (for observers).
    pub state: State,
    /// The trial's log, after its last tick.
    pub finished: Option<JointLog>,
    /// The joint's device stopped answering at this tick (the reading is [`Sensor::stale`] and
    /// the previous one was not): the adapter tells the operator.
    pub device_silent: bool,
}

/// Something the agent's operator should hear about.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Warning {
    /// No table for this trial (the latest is for trial `table_trial`, if any): the agent sits
    /// the trial out.
    NoTable { trial: u64, table_trial: Option<u64> },
    /// The plant went away while trial `trial` ran: dropped.
    PlantLost { trial: u64 },
    /// A new announcement replaced a trial that had not finished.
    Replaced { running: u64, new: u64 },
    /// A trial was announced while the agent teaches or holds: it sits the trial out.
    NotTracking { trial: u64, mode: AgentMode },
}

impl std::fmt::Display for Warning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NoTable { trial, table_trial: Some(t) } => {
                write!(f, "no table for trial {trial} (the latest is for trial {t}): sitting it out")
            }
            Self::NoTable { trial, table_trial: None } => write!(f, "no table for trial {trial}: sitting it out"),
            Self::PlantLost { trial } => write!(f, "the plant went away during trial {trial}: dropped it"),
            Self::Replaced { running, new } => {
                write!(f, "trial {new} announced while {running} ran: dropped {running}")
            }
            Self::NotTracking { trial, mode } => {
                write!(f, "trial {trial} announced in mode `{mode}`: sitting it out (switch to `track` to run trials)")
            }
        }
    }
}

/// The plant's liveliness, as the agent sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlantLiveliness {
    Up,
    Gone,
}

/// Readings the agent did not act on, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AgentStats {
    /// Ticks run.
    pub ticks: u64,
    /// A reading for a tick already run (a resend, a duplicate).
    pub duplicate: u64,
    /// A reading ahead of the next tick (one was lost or reordered).
    pub out_of_order: u64,
    /// A reading for another trial than the running one, or with no trial running.
    pub other_trial: u64,
    /// A reading past the end of the table.
    pub past_end: u64,
    /// Tables acknowledged.
    pub tables: u64,
    /// Free-running ticks answered.
    pub free_ticks: u64,
    /// Free-running readings not newer than the last one answered (resent, reordered).
    pub free_stale: u64,
    /// Trial readings that repeated the previous one because the joint's device did not answer
    /// ([`Sensor::stale`]).
    pub device_stale: u64,
}

/// Between trials: the mode, the blend into it, and what the free run has seen.
#[derive(Debug)]
struct FreeRun {
    mode: AgentMode,
    ramp: Option<Ramp>,
    /// `hold`: the position to hold (None until the next reading) and the input.
    hold_q: Option<f64>,
    hold_d: f64,
    /// `teach`: the anchor (None until the next reading).
    anchor: Option<f64>,
    last_seq: Option<u64>,
    filter: Option<VelocityFilter>,
}

#[derive(Debug)]
struct Running {
    start: TrialStart,
    table: Table,
    filter: VelocityFilter,
    log: JointLog,
    /// Whether the last reading was stale.
    stale: bool,
}

/// One joint's agent (see the module docs).
#[derive(Debug)]
pub struct JointAgent {
    joint: usize,
    sensors: SensorConfig,
    latest: Option<Table>,
    running: Option<Running>,
    /// A first reading that overtook its trial's announcement.
    early: Option<Sensor>,
    stats: AgentStats,
    teach: Option<(TeachSetup, f64)>,
    free: FreeRun,
    /// The last command sent `(r, d)`, rad, in a trial or free-running.
    last_command: Option<(f64, f64)>,
}

impl JointAgent {
    /// The agent of joint `joint` (0-based) with the velocity filter of `sensors`.
    pub fn new(joint: usize, sensors: SensorConfig) -> Self {
        Self {
            joint,
            sensors,
            latest: None,
            running: None,
            early: None,
            stats: AgentStats::default(),
            teach: None,
            free: FreeRun {
                mode: AgentMode::Track,
                ramp: None,
                hold_q: None,
                hold_d: 0.0,
                anchor: None,
                last_seq: None,
                filter: None,
            },
            last_command: None,
        }
    }

    /// Enables `teach` and `hold` with `setup`; `period_s` is the free run's control period (for
    /// the velocity filter of the state samples).
    pub fn with_teach(mut self, setup: TeachSetup, period_s: f64) -> Self {
        self.teach = Some((setup, period_s));
        self
    }

    /// The current mode.
    pub fn mode(&self) -> AgentMode {
        self.free.mode
    }

    /// A mode request (see the module docs).
    pub fn on_mode(&mut self, request: &ModeRequest) -> ModeReply {
        let refuse = |agent: &Self, reason: String| ModeReply {
            joint: agent.joint as u64,
            mode: agent.free.mode,
            accepted: false,
            reason: Some(reason),
        };
        if let Some(trial) = self.running_trial() {
            return refuse(self, format!("trial {trial} is running: modes change between trials or while idle"));
        }
        if request.mode != AgentMode::Track && self.teach.is_none() {
            return refuse(
                self,
                format!("joint {} has no holding model: `{}` is not available", self.joint, request.mode),
            );
        }
        let d_hold = match request.mode {
            AgentMode::Hold => request.d_rad.or(self.last_command.map(|(_, d)| d)).unwrap_or(0.0),
            _ => 0.0,
        };
        if !(0.0..=MAX_HOLD_D_RAD).contains(&d_hold) {
            return refuse(self, format!("hold stiffness input d = {d_hold} rad is outside [0, {MAX_HOLD_D_RAD}] rad"));
        }
        self.free.mode = request.mode;
        self.free.ramp = Some(Ramp::new(request.ramp_s));
        self.free.hold_q = None;
        self.free.anchor = None;
        self.free.hold_d = d_hold;
        ModeReply { joint: self.joint as u64, mode: request.mode, accepted: true, reason: None }
    }

    /// A free-running reading (see the module docs).
    fn on_free_reading(&mut self, m: Sensor) -> Option<Tick> {
        if let Some(last) = self.free.last_seq {
            if m.seq <= last && m.seq != 0 {
                self.stats.free_stale += 1;
                return None;
            }
        }
        let new_run = m.seq == 0 || self.free.last_seq.is_none();
        self.free.last_seq = Some(m.seq);
        let period = self.teach.map_or(1e-3, |(_, dt)| dt);
        let filter = self.free.filter.get_or_insert_with(|| VelocityFilter::new(&self.sensors, period));
        let qd = if new_run { filter.reset(m.q_rad) } else { filter.update(m.q_rad) };
        let q = m.q_rad;
        let previous = self.last_command.unwrap_or((q, 0.0));
        let hold_q = *self.free.hold_q.get_or_insert(q);
        let target = match (self.free.mode, &self.teach) {
            (AgentMode::Teach, Some((setup, _))) => {
                let anchor = follow_with_play(self.free.anchor.unwrap_or(q), q, setup.follow_band_rad);
                self.free.anchor = Some(anchor);
                (holding_reference(setup, anchor, setup.teach_d_rad), setup.teach_d_rad)
            }
            (AgentMode::Hold, Some((setup, _))) => {
                (holding_reference(setup, hold_q, self.free.hold_d), self.free.hold_d)
            }
            _ => previous,
        };
        let (r, d) = match self.free.ramp.as_mut() {
            Some(ramp) => {
                let (command, done) = ramp.blend(m.t_s, previous, target);
                if done {
                    self.free.ramp = None;
                }
                command
            }
            None => target,
        };
        self.last_command = Some((r, d));
        self.stats.free_ticks += 1;
        let e = if self.free.mode == AgentMode::Hold { hold_q - q } else { 0.0 };
        let e_rate = if self.free.mode == AgentMode::Hold { -qd } else { 0.0 };
        Some(Tick {
            device_silent: false,
            motor: Motor { trial: FREE_RUN_TRIAL, seq: m.seq, r_rad: r, d_rad: d },
            state: State {
                trial: FREE_RUN_TRIAL,
                case: String::new(),
                phase: Phase::FreeRun,
                seq: m.seq,
                t_s: m.t_s,
                q_rad: q,
                qd_rad_per_s: qd,
                r_rad: r,
                d_rad: d,
                e_rad: e,
                e_rate_rad_per_s: e_rate,
            },
            finished: None,
        })
    }

    pub fn joint(&self) -> usize {
        self.joint
    }

    /// The running trial, if any.
    pub fn running_trial(&self) -> Option<u64> {
        self.running.as_ref().map(|r| r.start.trial)
    }

    /// The latest valid table.
    pub fn latest_table(&self) -> Option<&Table> {
        self.latest.as_ref()
    }

    pub fn stats(&self) -> AgentStats {
        self.stats
    }

    /// A new table (see the module docs); returns its acknowledgement.
    pub fn on_table(&mut self, table: Table) -> TableAck {
        let ack = TableAck {
            trial: table.trial,
            case: table.case.clone(),
            phase: table.phase,
            len: table.len,
            checksum: table.checksum,
        };
        self.latest = Some(table);
        self.stats.tables += 1;
        ack
    }

    /// A trial announcement (see the module docs). Returns warnings and, when a kept first
    /// reading belongs to it, that tick.
    pub fn on_trial(&mut self, start: TrialStart) -> (Vec<Warning>, Option<Tick>) {
        let mut warnings = Vec::new();
        if self.free.mode != AgentMode::Track {
            warnings.push(Warning::NotTracking { trial: start.trial, mode: self.free.mode });
            return (warnings, None);
        }
        if let Some(running) = self.running.take() {
            if running.start.trial != start.trial || !running.log.q_rad.is_empty() {
                warnings.push(Warning::Replaced { running: running.start.trial, new: start.trial });
            }
        }
        let table = match &self.latest {
            Some(t) if t.is_for(&start) => t.clone(),
            other => {
                warnings.push(Warning::NoTable { trial: start.trial, table_trial: other.as_ref().map(|t| t.trial) });
                return (warnings, None);
            }
        };
        let len = start.len as usize;
        self.running = Some(Running {
            stale: false,
            log: JointLog {
                trial: start.trial,
                case: start.case.clone(),
                phase: start.phase,
                len: start.len,
                table_checksum: table.checksum,
                q_rad: Vec::with_capacity(len),
                qd_rad_per_s: Vec::with_capacity(len),
                r_rad: Vec::with_capacity(len),
                r_ff_rad: Vec::with_capacity(len),
                attempt: start.attempt,
            },
            filter: VelocityFilter::new(&self.sensors, start.dt_s),
            start,
            table,
        });
        let tick = match self.early.take() {
            Some(m) if Some(m.trial) == self.running_trial() => self.on_reading(m),
            _ => None,
        };
        (warnings, tick)
    }

    /// One encoder reading (see the module docs).
    pub fn on_reading(&mut self, m: Sensor) -> Option<Tick> {
        if m.trial == FREE_RUN_TRIAL {
            return self.on_free_reading(m);
        }
        let Some(run) = self.running.as_mut() else {
            self.stats.other_trial += 1;
            if m.seq == 0 {
                self.early = Some(m);
            }
            return None;
        };
        let j = m.seq as usize;
        let next = run.log.q_rad.len();
        if m.trial != run.start.trial {
            self.stats.other_trial += 1;
            if m.trial > run.start.trial && m.seq == 0 {
                self.early = Some(m);
            }
            return None;
        }
        if j < next {
            self.stats.duplicate += 1;
            return None;
        }
        if j > next {
            self.stats.out_of_order += 1;
            return None;
        }
        if j >= run.table.r_ff_rad.len() {
            self.stats.past_end += 1;
            return None;
        }
        let qd = if j == 0 { run.filter.reset(m.q_rad) } else { run.filter.update(m.q_rad) };
        let t = &run.table;
        let r =
            online_command(t.r_ff_rad[j], t.kp_on[j], t.kd_on[j], t.qhat_rad[j], t.qhat_rate_rad_per_s[j], m.q_rad, qd);
        let motor = Motor { trial: m.trial, seq: m.seq, r_rad: r, d_rad: t.d_rad[j] };
        let state = State {
            trial: m.trial,
            case: run.start.case.clone(),
            phase: run.start.phase,
            seq: m.seq,
            t_s: m.t_s,
            q_rad: m.q_rad,
            qd_rad_per_s: qd,
            r_rad: r,
            d_rad: t.d_rad[j],
            e_rad: t.qhat_rad[j] - m.q_rad,
            e_rate_rad_per_s: t.qhat_rate_rad_per_s[j] - qd,
        };
        run.log.q_rad.push(m.q_rad);
        run.log.qd_rad_per_s.push(qd);
        run.log.r_rad.push(r);
        run.log.r_ff_rad.push(t.r_ff_rad[j]);
        self.stats.ticks += 1;
        self.stats.device_stale += u64::from(m.stale);
        let device_silent = m.stale && !run.stale;
        run.stale = m.stale;
        self.last_command = Some((r, t.d_rad[j]));
        let finished =
            if run.log.q_rad.len() == run.start.len as usize { self.running.take().map(|done| done.log) } else { None };
        Some(Tick { motor, state, finished, device_silent })
    }

    /// The plant's liveliness changed (see the module docs).
    pub fn on_plant(&mut self, liveliness: PlantLiveliness) -> Option<Warning> {
        match liveliness {
            PlantLiveliness::Up => None,
            PlantLiveliness::Gone => {
                self.early = None;
                self.running.take().map(|r| Warning::PlantLost { trial: r.start.trial })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn table(trial: u64, len: usize, r_ff: f64) -> Table {
        Table::new(
            &start(trial, len as u64),
            vec![r_ff; len],
            vec![0.5; len],
            vec![0.01; len],
            vec![0.2; len],
            vec![0.0; len],
            vec![0.1; len],
        )
    }

    fn start(trial: u64, len: u64) -> TrialStart {
        TrialStart {
            trial,
            case: "c".into(),
            phase: pliant_msgs::Phase::Learning,
            len,
            dt_s: 0.001,
            q0_rad: vec![0.0],
            episode: trial,
            attempt: 0,
        }
    }

    fn reading(trial: u64, seq: u64, q: f64) -> Sensor {
        Sensor { trial, seq, t_s: seq as f64 * 0.001, q_rad: q, stale: false }
    }

    fn agent() -> JointAgent {
        JointAgent::new(0, SensorConfig::ideal())
    }

    #[test]
    fn runs_a_trial_and_logs_it() {
        let mut a = agent();
        let ack = a.on_table(table(1, 3, 0.1));
        assert_eq!((ack.trial, ack.len), (1, 3));
        let (w, tick) = a.on_trial(start(1, 3));
        assert!(w.is_empty() && tick.is_none());
        let t0 = a.on_reading(reading(1, 0, 0.0)).unwrap();
        // (24) at rest: r = r_ff + kp (qhat - q) + kd (qhat' - q') = 0.1 + 0.5 * 0.2.
        assert_eq!(t0.motor.r_rad, 0.1 + 0.5 * 0.2);
        assert_eq!(t0.motor.d_rad, 0.1);
        assert_eq!(t0.state.e_rad, 0.2);
        assert!(t0.finished.is_none());
        a.on_reading(reading(1, 1, 0.05)).unwrap();
        let last = a.on_reading(reading(1, 2, 0.1)).unwrap();
        let log = last.finished.unwrap();
        assert_eq!(log.q_rad, vec![0.0, 0.05, 0.1]);
        assert_eq!(log.r_ff_rad, vec![0.1; 3]);
        assert_eq!(log.table_checksum, table(1, 3, 0.1).checksum);
        assert_eq!(a.running_trial(), None);
        assert_eq!(a.stats().ticks, 3);
    }

    #[test]
    fn a_reading_before_the_announcement_is_kept_and_applied() {
        let mut a = agent();
        a.on_table(table(4, 2, 0.0));
        assert!(a.on_reading(reading(4, 0, 0.0)).is_none());
        let (w, tick) = a.on_trial(start(4, 2));
        assert!(w.is_empty());
        let tick = tick.unwrap();
        assert_eq!((tick.motor.trial, tick.motor.seq), (4, 0));
        // Only a first reading is kept: a later one before the announcement is not.
        let mut b = agent();
        b.on_table(table(4, 2, 0.0));
        b.on_reading(reading(4, 1, 0.0));
        assert!(b.on_trial(start(4, 2)).1.is_none());
    }

    #[test]
    fn the_first_stale_reading_of_a_silence_is_flagged_and_every_one_counted() {
        let mut a = JointAgent::new(0, SensorConfig::ideal());
        a.on_table(table(1, 5, 0.0));
        a.on_trial(start(1, 5));
        let stale = |seq, s| Sensor { stale: s, ..reading(1, seq, 0.0) };
        let flags: Vec<bool> = [false, true, true, false, true]
            .iter()
            .enumerate()
            .map(|(seq, s)| a.on_reading(stale(seq as u64, *s)).unwrap().device_silent)
            .collect();
        assert_eq!(flags, [false, true, false, false, true]);
        assert_eq!(a.stats().device_stale, 3);
    }

    #[test]
    fn duplicate_and_out_of_order_readings_are_ignored_and_counted() {
        let mut a = agent();
        a.on_table(table(1, 4, 0.0));
        a.on_trial(start(1, 4));
        let first = a.on_reading(reading(1, 0, 0.0)).unwrap();
        // A resend of tick 0 does not run it again.
        assert!(a.on_reading(reading(1, 0, 0.0)).is_none());
        // Tick 2 before tick 1.
        assert!(a.on_reading(reading(1, 2, 0.0)).is_none());
        let second = a.on_reading(reading(1, 1, 0.0)).unwrap();
        assert_eq!((first.motor.seq, second.motor.seq), (0, 1));
        let s = a.stats();
        assert_eq!((s.ticks, s.duplicate, s.out_of_order), (2, 1, 1));
        // Another trial's readings do nothing either.
        assert!(a.on_reading(reading(5, 2, 0.0)).is_none());
        assert_eq!(a.stats().other_trial, 1);
    }

    #[test]
    fn a_trial_runs_only_on_its_own_table() {
        let mut a = agent();
        a.on_table(table(2, 3, 0.3));
        // Another trial number, length, case or phase: sat out, nothing applied.
        let (w, _) = a.on_trial(start(3, 3));
        assert_eq!(w, vec![Warning::NoTable { trial: 3, table_trial: Some(2) }]);
        assert!(a.on_reading(reading(3, 0, 0.0)).is_none());
        let (w, _) = a.on_trial(start(2, 5));
        assert_eq!(w, vec![Warning::NoTable { trial: 2, table_trial: Some(2) }]);
        let (w, _) = a.on_trial(TrialStart { case: "other".into(), ..start(2, 3) });
        assert_eq!(w, vec![Warning::NoTable { trial: 2, table_trial: Some(2) }]);
        let (w, _) = a.on_trial(TrialStart { phase: pliant_msgs::Phase::Identification, ..start(2, 3) });
        assert_eq!(w, vec![Warning::NoTable { trial: 2, table_trial: Some(2) }]);
        assert_eq!(a.running_trial(), None);
        // Its own trial runs, and the state names the trial.
        let (w, _) = a.on_trial(start(2, 3));
        assert!(w.is_empty(), "{w:?}");
        let t = a.on_reading(reading(2, 0, 0.0)).unwrap();
        assert_eq!(t.motor.r_rad, 0.3 + 0.5 * 0.2);
        assert_eq!((t.state.case.as_str(), t.state.phase), ("c", pliant_msgs::Phase::Learning));
    }

    #[test]
    fn a_plant_lost_mid_trial_drops_it_and_an_idle_loss_is_quiet() {
        let mut a = agent();
        a.on_table(table(1, 3, 0.0));
        a.on_trial(start(1, 3));
        a.on_reading(reading(1, 0, 0.0)).unwrap();
        assert_eq!(a.on_plant(PlantLiveliness::Gone), Some(Warning::PlantLost { trial: 1 }));
        assert!(a.on_reading(reading(1, 1, 0.0)).is_none());
        assert_eq!(a.on_plant(PlantLiveliness::Gone), None);
        assert_eq!(a.on_plant(PlantLiveliness::Up), None);
        // The table survives: the re-run of the trial runs on it.
        a.on_trial(start(1, 3));
        assert!(a.on_reading(reading(1, 0, 0.0)).is_some());
    }

    fn teaching_agent() -> JointAgent {
        use crate::teach::{HoldingModel, TeachSetup};
        let setup = TeachSetup {
            spring: pliant_model::SpringModel::default(),
            holding: HoldingModel { c0_nm: 0.0, c_sin_nm: 0.0, c_cos_nm: 0.05, fit_rms_nm: 0.0 },
            teach_d_rad: 0.0,
            follow_band_rad: crate::teach::FOLLOW_BAND_RAD,
        };
        agent().with_teach(setup, 0.001)
    }

    fn free(seq: u64, q: f64) -> Sensor {
        Sensor { trial: FREE_RUN_TRIAL, seq, t_s: seq as f64 * 0.001, q_rad: q, stale: false }
    }

    fn mode(mode: AgentMode, d_rad: Option<f64>, ramp_s: f64) -> ModeRequest {
        ModeRequest { mode, d_rad, ramp_s }
    }

    #[test]
    fn teach_ramps_from_the_last_command_to_the_holding_law_without_a_jump() {
        let mut a = teaching_agent();
        // A trial leaves its last command in force.
        a.on_table(table(1, 1, 0.1));
        a.on_trial(start(1, 1));
        let last = a.on_reading(reading(1, 0, 0.0)).unwrap().motor;
        let reply = a.on_mode(&mode(AgentMode::Teach, None, 0.1));
        assert!(reply.accepted && reply.mode == AgentMode::Teach, "{reply:?}");
        let first = a.on_reading(free(0, 0.3)).unwrap();
        assert_eq!((first.motor.trial, first.motor.r_rad, first.motor.d_rad), (0, last.r_rad, last.d_rad));
        let mut prev = first.motor;
        for seq in 1..=100 {
            let m = a.on_reading(free(seq, 0.3)).unwrap().motor;
            // A smooth step over 100 ticks moves the command by at most 1.5 x (step / 100) a tick.
            assert!((m.r_rad - prev.r_rad).abs() < 0.015 * 0.5, "seq {seq}: {} -> {}", prev.r_rad, m.r_rad);
            prev = m;
        }
        // Blended: the holding law at the measured position, softest input.
        let (setup, _) = a.teach.unwrap();
        assert_eq!((prev.r_rad, prev.d_rad), (holding_reference(&setup, 0.3, 0.0), 0.0));
        // It follows the position with play: within the band the anchor stays...
        let small = a.on_reading(free(101, 0.31)).unwrap().motor;
        assert_eq!(small.r_rad, prev.r_rad);
        // ...beyond, it is dragged along at the band's edge.
        let moved = a.on_reading(free(102, 0.5)).unwrap().motor;
        assert_eq!(moved.r_rad, holding_reference(&setup, 0.5 - setup.follow_band_rad, 0.0));
        // A resent reading is not answered again.
        assert!(a.on_reading(free(102, 0.5)).is_none());
        assert_eq!(a.stats().free_stale, 1);
    }

    #[test]
    fn modes_are_refused_during_a_trial_and_trials_wait_for_track() {
        let mut a = teaching_agent();
        a.on_table(table(1, 3, 0.0));
        a.on_trial(start(1, 3));
        let reply = a.on_mode(&mode(AgentMode::Teach, None, 1.0));
        assert!(!reply.accepted && reply.mode == AgentMode::Track);
        assert!(reply.reason.unwrap().contains("trial 1 is running"));
        a.on_reading(reading(1, 0, 0.0));
        a.on_reading(reading(1, 1, 0.0));
        a.on_reading(reading(1, 2, 0.0)).unwrap().finished.unwrap();
        assert!(a.on_mode(&mode(AgentMode::Hold, Some(0.2), 1.0)).accepted);
        let (w, _) = a.on_trial(start(2, 3));
        assert_eq!(w, vec![Warning::NotTracking { trial: 2, mode: AgentMode::Hold }]);
        assert!(a.on_reading(reading(2, 0, 0.0)).is_none());
        let out_of_range = a.on_mode(&mode(AgentMode::Hold, Some(1.5), 1.0));
        assert!(!out_of_range.accepted && out_of_range.reason.unwrap().contains("outside"));
        // Without a holding model, only track.
        let mut plain = agent();
        assert!(!plain.on_mode(&mode(AgentMode::Teach, None, 1.0)).accepted);
        assert!(plain.on_mode(&mode(AgentMode::Track, None, 1.0)).accepted);
    }

    #[test]
    fn hold_keeps_the_position_at_the_switch_and_track_holds_the_last_command() {
        let mut a = teaching_agent();
        // Track, nothing commanded yet: the first reading's position at d = 0.
        let t = a.on_reading(free(0, 0.2)).unwrap();
        assert_eq!((t.motor.r_rad, t.motor.d_rad), (0.2, 0.0));
        assert_eq!(a.on_reading(free(1, 0.25)).unwrap().motor.r_rad, 0.2);
        assert!(a.on_mode(&mode(AgentMode::Hold, Some(0.3), 0.0)).accepted);
        let (setup, _) = a.teach.unwrap();
        let held = a.on_reading(free(2, 0.25)).unwrap();
        assert_eq!((held.motor.r_rad, held.motor.d_rad), (holding_reference(&setup, 0.25, 0.3), 0.3));
        // Pushed away, it keeps commanding the held position; the state's error says how far.
        let pushed = a.on_reading(free(3, 0.4)).unwrap();
        assert_eq!(pushed.motor.r_rad, held.motor.r_rad);
        assert!((pushed.state.e_rad - (0.25 - 0.4)).abs() < 1e-15);
        // A new free run (seq 0 again) is answered.
        assert!(a.on_reading(free(0, 0.4)).is_some());
    }
}
