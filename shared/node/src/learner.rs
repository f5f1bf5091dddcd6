//! The learner's sequence for one trial, with no I/O: deliver every joint's table until each agent
//! acknowledges it, announce the trial, collect every joint's log and the plant's log. The zenoh
//! learner (`pliant_fleet::learner`) publishes and waits; this decides.
//!
//! A trial is [`RoundOutcome::Incomplete`] (nothing is learned from it; the learner runs it again)
//! when a log shows the joint ran on another table than the one sent, when a node of the robot
//! goes away during the trial, or when logs are still missing at the deadline. A plant log with a
//! blow-up ends it as [`RoundOutcome::Blowup`]. Acknowledgements and logs count only for the
//! trial they name (case, phase and number: [`TrialStart::names`]) and, for readiness and logs,
//! only for its attempt ([`TrialStart::attempt`]; a log with attempt 0 counts for any). A log of this trial with another length or joint
//! count than the trial's is [`LogReceipt::Rejected`]: one such message cannot end a round.
//!
//! On a robot whose agents drive their own devices (no plant node; [`TrialRound::with_devices`])
//! two steps change: after the announcement every agent brings its own joint to the start pose and
//! reports [`JointReady`]; once all have, the learner sends [`pliant_msgs::TrialGo`] and every
//! agent starts its first tick on receipt. Each agent then uploads a one-joint plant log (its
//! device's view: `device_log`) beside its joint log, and the round merges them into the robot's
//! [`PlantLog`] ([`merge_device_logs`]).

use crate::admission::{Admission, Integrity, Refusal};
use pliant_msgs::{Blowup, JointLog, JointReady, PlantLog, Table, TableAck, TrialStart};

/// How a trial round ended.
#[derive(Debug, Clone, PartialEq)]
pub enum RoundOutcome {
    /// Every log in: the plant's and one per joint, in joint order.
    Done { plant: Box<PlantLog>, joints: Vec<JointLog> },
    /// The plant blew up.
    Blowup(Blowup),
    /// Not usable; why.
    Incomplete(String),
    /// Complete, but its integrity figures are past the bounds of [`Admission`]: not learned
    /// from (the learner runs it again).
    Refused(Box<Refusal>),
}

/// What a log did to the round.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogReceipt {
    /// Kept; others still missing.
    Kept,
    /// Kept; the round has every log.
    Complete,
    /// For another trial or an unknown joint: ignored.
    Ignored,
    /// The round is over (see [`TrialRound::outcome`]).
    Ended,
    /// For this trial but not usable (a length other than the trial's, the wrong number of
    /// joints): dropped and to be counted as a rejected payload; the round keeps waiting for a
    /// good one.
    Rejected,
}

/// One trial of the learner (see the module docs).
#[derive(Debug, Clone)]
pub struct TrialRound {
    tables: Vec<Table>,
    acked: Vec<bool>,
    start: TrialStart,
    joints: Vec<Option<JointLog>>,
    plant: Option<PlantLog>,
    /// With agents driving their own devices: each joint's one-joint plant log, and readiness.
    devices: Option<Devices>,
    ended: Option<RoundOutcome>,
    admission: Admission,
}

#[derive(Debug, Clone)]
struct Devices {
    logs: Vec<Option<PlantLog>>,
    ready: Vec<bool>,
}

impl TrialRound {
    /// A round for `start` with one table per joint (joint `i`'s is `tables[i]`).
    pub fn new(start: TrialStart, tables: Vec<Table>) -> Self {
        let n = tables.len();
        Self {
            acked: vec![false; n],
            joints: vec![None; n],
            tables,
            start,
            plant: None,
            devices: None,
            ended: None,
            admission: Admission::default(),
        }
    }

    /// The bounds a complete trial must keep to be learned from (default [`Admission::default`]).
    pub fn with_admission(mut self, admission: Admission) -> Self {
        self.admission = admission;
        self
    }

    /// The round of a robot whose agents drive their own devices (see the module docs): every
    /// agent reports ready before the go, and each uploads its own one-joint plant log.
    pub fn with_devices(mut self) -> Self {
        let n = self.tables.len();
        self.devices = Some(Devices { logs: vec![None; n], ready: vec![false; n] });
        self
    }

    /// Joint `joint` is at the start pose of the trial `ready` names; true once every joint is
    /// (always true on a robot with a plant node).
    pub fn on_ready(&mut self, joint: usize, ready: &JointReady) -> bool {
        if let Some(d) = self.devices.as_mut() {
            if joint < d.ready.len()
                && self.start.names(&ready.case, ready.phase, ready.trial)
                && ready.len == self.start.len
                && ready.attempt == self.start.attempt
            {
                d.ready[joint] = true;
            }
        }
        self.all_ready()
    }

    /// Whether every joint is ready for the go (see [`TrialRound::on_ready`]).
    pub fn all_ready(&self) -> bool {
        match &self.devices {
            Some(d) => d.ready.iter().all(|r| *r),
            None => true,
        }
    }

    /// Joints not ready yet.
    pub fn unready_joints(&self) -> Vec<usize> {
        self.devices.as_ref().map_or_else(Vec::new, |d| (0..d.ready.len()).filter(|i| !d.ready[*i]).collect())
    }

    /// The announcement to publish once every table is acknowledged.
    pub fn start(&self) -> &TrialStart {
        &self.start
    }

    /// The tables still to (re)publish: joint and table.
    pub fn unacknowledged(&self) -> impl Iterator<Item = (usize, &Table)> {
        self.tables.iter().enumerate().filter(|(i, _)| !self.acked[*i])
    }

    /// Joints that have not acknowledged.
    pub fn unacknowledged_joints(&self) -> Vec<usize> {
        self.unacknowledged().map(|(i, _)| i).collect()
    }

    /// An acknowledgement from joint `joint`; true once every joint has acknowledged its table.
    /// One for another trial or table (a stale ack) counts for nothing.
    pub fn on_ack(&mut self, joint: usize, ack: &TableAck) -> bool {
        if let Some(t) = self.tables.get(joint) {
            if ack.trial == t.trial && ack.case == t.case && ack.phase == t.phase && ack.checksum == t.checksum {
                self.acked[joint] = true;
            }
        }
        self.all_acknowledged()
    }

    pub fn all_acknowledged(&self) -> bool {
        self.acked.iter().all(|a| *a)
    }

    /// Whether a log of `attempt` counts for this round: its own attempt, or 0 (a sender that
    /// does not echo attempts).
    fn this_attempt(&self, attempt: u64) -> bool {
        attempt == 0 || attempt == self.start.attempt
    }

    fn end(&mut self, outcome: RoundOutcome) -> LogReceipt {
        self.ended = Some(outcome);
        LogReceipt::Ended
    }

    fn receipt(&self) -> LogReceipt {
        let plant_in = match &self.devices {
            Some(d) => d.logs.iter().all(Option::is_some),
            None => self.plant.is_some(),
        };
        if plant_in && self.joints.iter().all(Option::is_some) {
            LogReceipt::Complete
        } else {
            LogReceipt::Kept
        }
    }

    /// Joint `joint`'s log.
    pub fn on_joint_log(&mut self, joint: usize, log: JointLog) -> LogReceipt {
        if self.ended.is_some() {
            return LogReceipt::Ended;
        }
        if !self.start.names(&log.case, log.phase, log.trial)
            || !self.this_attempt(log.attempt)
            || joint >= self.tables.len()
        {
            return LogReceipt::Ignored;
        }
        if log.len != self.start.len {
            return LogReceipt::Rejected;
        }
        if log.table_checksum != self.tables[joint].checksum {
            return self.end(RoundOutcome::Incomplete(format!("joint {joint} ran on another table")));
        }
        self.joints[joint] = Some(log);
        self.receipt()
    }

    /// The plant's log.
    pub fn on_plant_log(&mut self, log: PlantLog) -> LogReceipt {
        if self.ended.is_some() {
            return LogReceipt::Ended;
        }
        if !self.start.names(&log.case, log.phase, log.trial) || !self.this_attempt(log.attempt) {
            return LogReceipt::Ignored;
        }
        let n = self.tables.len();
        if log.q_true_rad.len() != n || log.len != self.start.len {
            return LogReceipt::Rejected;
        }
        if let Some(b) = &log.blowup {
            if b.joint as usize >= n {
                return LogReceipt::Rejected;
            }
            return self.end(RoundOutcome::Blowup(b.clone()));
        }
        self.plant = Some(log);
        self.receipt()
    }

    /// Joint `joint`'s one-joint plant log (an agent that drives its own device). Ignored on a
    /// robot with a plant node.
    pub fn on_device_log(&mut self, joint: usize, mut log: PlantLog) -> LogReceipt {
        if self.ended.is_some() {
            return LogReceipt::Ended;
        }
        if self.devices.is_none()
            || !self.start.names(&log.case, log.phase, log.trial)
            || !self.this_attempt(log.attempt)
            || joint >= self.tables.len()
        {
            return LogReceipt::Ignored;
        }
        if log.q_true_rad.len() != 1 || log.len != self.start.len || log.stale_readings.len() > 1 {
            return LogReceipt::Rejected;
        }
        if let Some(b) = log.blowup.as_mut() {
            if b.joint != 0 {
                return LogReceipt::Rejected;
            }
            b.joint = joint as u64;
            let b = b.clone();
            return self.end(RoundOutcome::Blowup(b));
        }
        if let Some(d) = self.devices.as_mut() {
            d.logs[joint] = Some(log);
        }
        self.receipt()
    }

    /// A node of the robot (`what`, e.g. its liveliness key) went away during the trial.
    pub fn on_node_gone(&mut self, what: &str) -> LogReceipt {
        if self.ended.is_some() {
            return LogReceipt::Ended;
        }
        self.end(RoundOutcome::Incomplete(format!("{what} went away during the trial")))
    }

    /// Whether the round is decided (complete or ended).
    pub fn decided(&self) -> bool {
        self.ended.is_some() || self.receipt() == LogReceipt::Complete
    }

    /// The outcome: decided, or (at the deadline) incomplete naming what is missing.
    pub fn outcome(self) -> RoundOutcome {
        if let Some(o) = self.ended {
            return o;
        }
        let missing: Vec<usize> = (0..self.joints.len()).filter(|i| self.joints[*i].is_none()).collect();
        let clocks = self.devices.as_ref().map_or(1, |d| d.logs.len());
        let plant = match self.devices {
            Some(d) => {
                let absent: Vec<usize> = (0..d.logs.len()).filter(|i| d.logs[*i].is_none()).collect();
                if !absent.is_empty() {
                    return RoundOutcome::Incomplete(format!(
                        "no log from joints {missing:?}; no device log from joints {absent:?}"
                    ));
                }
                Some(merge_device_logs(&self.start, d.logs.into_iter().flatten().collect()))
            }
            None => self.plant,
        };
        match plant {
            Some(plant) if missing.is_empty() => {
                let figures = Integrity::of(&plant, self.joints.len(), clocks, self.start.dt_s);
                if let Err(refusal) = self.admission.check(&figures) {
                    return RoundOutcome::Refused(refusal);
                }
                RoundOutcome::Done { plant: Box::new(plant), joints: self.joints.into_iter().flatten().collect() }
            }
            plant => RoundOutcome::Incomplete(format!(
                "no log from joints {missing:?}{}",
                if plant.is_none() { " nor from the plant" } else { "" }
            )),
        }
    }
}

/// The robot's plant log from its joints' one-joint logs, in joint order (see the module docs):
/// positions, applied references and stale readings joint by joint; counts (clamped ticks, late
/// commands, deadline misses) summed; the timing percentiles are the worst joint's, element by
/// element; contact forces (a simulator's privilege) are empty.
pub fn merge_device_logs(start: &TrialStart, logs: Vec<PlantLog>) -> PlantLog {
    let worst = |f: fn(&PlantLog) -> [f64; 3]| {
        logs.iter().map(f).fold([0.0f64; 3], |acc, x| [acc[0].max(x[0]), acc[1].max(x[1]), acc[2].max(x[2])])
    };
    let tick_lateness_us = worst(|l| l.tick_lateness_us);
    let tick_period_us = worst(|l| l.tick_period_us);
    let any_stale = logs.iter().any(|l| l.stale_readings.iter().any(|n| *n > 0));
    let mut merged = PlantLog {
        trial: start.trial,
        case: start.case.clone(),
        phase: start.phase,
        len: start.len,
        q_true_rad: Vec::with_capacity(logs.len()),
        r_applied_rad: Vec::with_capacity(logs.len()),
        contact_force_n: Vec::new(),
        clamped_ticks: 0,
        late_commands: 0,
        deadline_misses: 0,
        tick_lateness_us,
        tick_period_us,
        blowup: None,
        stale_readings: Vec::new(),
        attempt: start.attempt,
    };
    for log in logs {
        merged.clamped_ticks += log.clamped_ticks;
        merged.late_commands += log.late_commands;
        merged.deadline_misses += log.deadline_misses;
        if any_stale {
            merged.stale_readings.push(log.stale_readings.first().copied().unwrap_or(0));
        }
        merged.q_true_rad.extend(log.q_true_rad);
        merged.r_applied_rad.extend(log.r_applied_rad);
    }
    merged
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn start(trial: u64) -> TrialStart {
        TrialStart {
            trial,
            case: "c".into(),
            phase: pliant_msgs::Phase::Learning,
            len: 2,
            dt_s: 0.001,
            q0_rad: vec![0.0; 2],
            episode: trial,
            attempt: 0,
        }
    }

    fn table(trial: u64, v: f64) -> Table {
        Table::new(&start(trial), vec![v; 2], vec![0.0; 2], vec![0.0; 2], vec![0.0; 2], vec![0.0; 2], vec![0.0; 2])
    }

    fn ack(t: &Table) -> TableAck {
        TableAck { trial: t.trial, case: t.case.clone(), phase: t.phase, len: t.len, checksum: t.checksum }
    }

    fn round() -> TrialRound {
        TrialRound::new(start(3), vec![table(3, 0.1), table(3, 0.2)])
    }

    fn joint_log(t: &Table) -> JointLog {
        JointLog {
            trial: t.trial,
            case: t.case.clone(),
            phase: t.phase,
            len: 2,
            table_checksum: t.checksum,
            q_rad: vec![0.0; 2],
            qd_rad_per_s: vec![0.0; 2],
            r_rad: vec![0.0; 2],
            r_ff_rad: vec![0.0; 2],
            attempt: 0,
        }
    }

    fn plant_log(trial: u64, len: usize) -> PlantLog {
        PlantLog {
            trial,
            case: "c".into(),
            phase: pliant_msgs::Phase::Learning,
            len: len as u64,
            q_true_rad: vec![vec![0.0; len]; 2],
            r_applied_rad: vec![vec![0.0; len]; 2],
            contact_force_n: Vec::new(),
            clamped_ticks: 0,
            late_commands: 0,
            deadline_misses: 0,
            tick_lateness_us: [0.0; 3],
            tick_period_us: [0.0; 3],
            blowup: None,
            stale_readings: Vec::new(),
            attempt: 0,
        }
    }

    #[test]
    fn acknowledgements_count_only_for_the_table_sent() {
        let mut r = round();
        assert!(!r.on_ack(0, &ack(&table(2, 0.1))));
        // The same trial number and data of another case or phase is not this trial's.
        let t0 = table(3, 0.1);
        assert!(!r.on_ack(0, &TableAck { case: "d".into(), ..ack(&t0) }));
        assert!(!r.on_ack(0, &TableAck { phase: pliant_msgs::Phase::Identification, ..ack(&t0) }));
        assert_eq!(r.unacknowledged_joints(), vec![0, 1]);
        assert!(!r.on_ack(0, &ack(&t0)));
        // Joint 1 acknowledging joint 0's table is not joint 1's acknowledgement.
        assert!(!r.on_ack(1, &ack(&t0)));
        assert!(r.on_ack(1, &ack(&table(3, 0.2))));
    }

    #[test]
    fn logs_of_another_length_are_rejected_and_the_round_goes_on() {
        let mut r = round();
        let mut short = joint_log(&table(3, 0.1));
        (short.len, short.q_rad, short.qd_rad_per_s, short.r_rad, short.r_ff_rad) =
            (1, vec![0.0], vec![0.0], vec![0.0], vec![0.0]);
        assert_eq!(r.on_joint_log(0, short), LogReceipt::Rejected);
        assert_eq!(r.on_plant_log(plant_log(3, 1)), LogReceipt::Rejected);
        let mut one_joint = plant_log(3, 2);
        one_joint.q_true_rad.pop();
        one_joint.r_applied_rad.pop();
        assert_eq!(r.on_plant_log(one_joint), LogReceipt::Rejected);
        let mut far = plant_log(3, 2);
        far.blowup = Some(Blowup { t_s: 0.0, joint: 7, q_rad: 0.0, qd_rad_per_s: 0.0 });
        assert_eq!(r.on_plant_log(far), LogReceipt::Rejected);
        assert!(!r.decided());
        assert_eq!(r.on_joint_log(0, joint_log(&table(3, 0.1))), LogReceipt::Kept);
        assert_eq!(r.on_plant_log(plant_log(3, 2)), LogReceipt::Kept);
        assert_eq!(r.on_joint_log(1, joint_log(&table(3, 0.2))), LogReceipt::Complete);
    }

    #[test]
    fn collects_every_log_and_ignores_other_trials() {
        let mut r = round();
        assert_eq!(r.on_plant_log(plant_log(2, 2)), LogReceipt::Ignored);
        assert_eq!(r.on_joint_log(0, joint_log(&table(3, 0.1))), LogReceipt::Kept);
        assert_eq!(r.on_plant_log(plant_log(3, 2)), LogReceipt::Kept);
        assert_eq!(r.on_joint_log(1, joint_log(&table(3, 0.2))), LogReceipt::Complete);
        match r.outcome() {
            RoundOutcome::Done { joints, .. } => assert_eq!(joints.len(), 2),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn another_table_a_lost_node_or_missing_logs_make_it_incomplete() {
        let mut r = round();
        assert_eq!(r.on_joint_log(1, joint_log(&table(3, 0.1))), LogReceipt::Ended);
        assert_eq!(r.outcome(), RoundOutcome::Incomplete("joint 1 ran on another table".into()));
        let mut r = round();
        r.on_node_gone("local/robot0/joint/1/alive");
        assert!(matches!(r.outcome(), RoundOutcome::Incomplete(w) if w.contains("joint/1/alive")));
        let r = round();
        assert_eq!(r.outcome(), RoundOutcome::Incomplete("no log from joints [0, 1] nor from the plant".into()));
    }

    #[test]
    fn stale_readings_refuse_the_round() {
        let mut r = round();
        let mut log = plant_log(3, 2);
        log.stale_readings = vec![0, 4];
        r.on_joint_log(0, joint_log(&table(3, 0.1)));
        r.on_plant_log(log);
        r.on_joint_log(1, joint_log(&table(3, 0.2)));
        assert!(matches!(r.outcome(), RoundOutcome::Refused(w) if w.broken[0].contains("per joint [0, 4]")));
        let mut r = round();
        let mut log = plant_log(3, 2);
        log.stale_readings = vec![0, 0];
        r.on_joint_log(0, joint_log(&table(3, 0.1)));
        r.on_plant_log(log);
        r.on_joint_log(1, joint_log(&table(3, 0.2)));
        assert!(matches!(r.outcome(), RoundOutcome::Done { .. }));
    }

    #[test]
    fn a_complete_trial_past_the_admission_bounds_is_refused_with_its_figures() {
        // 2 ticks x 2 joints: one late command is 25 % of the commands.
        let mut log = plant_log(3, 2);
        log.late_commands = 1;
        log.tick_period_us = [1000.0, 1000.0, 1000.0];
        let run = |log: PlantLog, admission: Admission| {
            let mut r = round().with_admission(admission);
            r.on_joint_log(0, joint_log(&table(3, 0.1)));
            r.on_plant_log(log);
            r.on_joint_log(1, joint_log(&table(3, 0.2)));
            r.outcome()
        };
        match run(log.clone(), Admission::default()) {
            RoundOutcome::Refused(r) => {
                assert_eq!(r.figures.late_commands, 1);
                assert_eq!(r.figures.ticks * r.figures.joints, 4);
                assert!(r.broken[0].starts_with("late commands 25.0 % of 4"), "{:?}", r.broken);
                assert!(r.diagnosis.contains("1 of 4 commands missed their tick"), "{}", r.diagnosis);
            }
            other => panic!("{other:?}"),
        }
        // Looser bounds admit the same trial.
        let lenient = Admission { max_late_commands: 0.25, ..Admission::default() };
        assert!(matches!(run(log, lenient), RoundOutcome::Done { .. }));
    }

    #[test]
    fn a_blowup_ends_the_round() {
        let mut r = round();
        // The plant announces the trial's length; its arrays stop at the blow-up.
        let mut log = plant_log(3, 2);
        log.q_true_rad = vec![vec![0.0]; 2];
        log.r_applied_rad = vec![vec![0.0]; 2];
        log.blowup = Some(Blowup { t_s: 0.001, joint: 1, q_rad: 1e9, qd_rad_per_s: 1e12 });
        assert_eq!(r.on_plant_log(log), LogReceipt::Ended);
        assert!(matches!(r.outcome(), RoundOutcome::Blowup(b) if b.joint == 1));
    }

    fn device_log(trial: u64, q: f64, late: u64, lateness: [f64; 3]) -> PlantLog {
        let mut log = plant_log(trial, 2);
        log.q_true_rad = vec![vec![q; 2]];
        log.r_applied_rad = vec![vec![q + 0.1; 2]];
        log.late_commands = late;
        log.tick_lateness_us = lateness;
        log
    }

    #[test]
    fn agents_with_devices_are_ready_before_the_go_and_their_device_logs_merge_in_joint_order() {
        // Admission takes every figure here: this test is about the merge (a two-tick trial with
        // three late commands would be refused).
        let lenient = Admission {
            max_late_commands: 1.0,
            max_deadline_misses: 1.0,
            max_tick_lateness_p99: 100.0,
            ..Admission::default()
        };
        let mut r = round().with_devices().with_admission(lenient);
        assert!(!r.all_ready());
        let ready = start(3).ready();
        assert!(!r.on_ready(1, &ready));
        // Another trial's readiness counts for nothing.
        assert!(!r.on_ready(0, &start(2).ready()));
        assert_eq!(r.unready_joints(), vec![0]);
        assert!(r.on_ready(0, &ready));
        // A plant node's log is no part of this round; a two-joint log is not a device's.
        assert_eq!(r.on_plant_log(plant_log(3, 2)), LogReceipt::Kept);
        assert_eq!(r.on_device_log(0, plant_log(3, 2)), LogReceipt::Rejected);
        r.on_joint_log(0, joint_log(&table(3, 0.1)));
        r.on_joint_log(1, joint_log(&table(3, 0.2)));
        assert_eq!(r.on_device_log(1, device_log(3, 0.5, 2, [10.0, 40.0, 90.0])), LogReceipt::Kept);
        assert!(!r.decided());
        assert_eq!(r.on_device_log(0, device_log(3, 0.25, 1, [20.0, 30.0, 50.0])), LogReceipt::Complete);
        let RoundOutcome::Done { plant, joints } = r.outcome() else { panic!("not done") };
        assert_eq!(joints.len(), 2);
        assert_eq!(plant.q_true_rad, vec![vec![0.25; 2], vec![0.5; 2]]);
        assert_eq!(plant.r_applied_rad, vec![vec![0.35; 2], vec![0.6; 2]]);
        assert_eq!(plant.late_commands, 3);
        assert_eq!(plant.tick_lateness_us, [20.0, 40.0, 90.0]);
        assert!(plant.stale_readings.is_empty());
    }

    #[test]
    fn a_device_that_did_not_answer_or_blew_up_ends_the_device_round() {
        let mut r = round().with_devices();
        r.on_joint_log(0, joint_log(&table(3, 0.1)));
        r.on_joint_log(1, joint_log(&table(3, 0.2)));
        r.on_device_log(0, device_log(3, 0.0, 0, [0.0; 3]));
        let mut silent = device_log(3, 0.0, 0, [0.0; 3]);
        silent.stale_readings = vec![4];
        r.on_device_log(1, silent);
        assert!(
            matches!(r.outcome(), RoundOutcome::Refused(why) if why.broken[0].contains("per joint [0, 4]")),
            "stale readings name the joint"
        );
        // A device log missing at the deadline is named.
        let mut r = round().with_devices();
        r.on_joint_log(0, joint_log(&table(3, 0.1)));
        r.on_device_log(0, device_log(3, 0.0, 0, [0.0; 3]));
        assert!(matches!(r.outcome(), RoundOutcome::Incomplete(why) if why.contains("no device log from joints [1]")));
        // A runaway names the joint of the robot, not the device's own index 0.
        let mut r = round().with_devices();
        let mut blown = device_log(3, 0.0, 0, [0.0; 3]);
        blown.blowup = Some(Blowup { t_s: 0.001, joint: 0, q_rad: 9.0, qd_rad_per_s: 1e3 });
        assert_eq!(r.on_device_log(1, blown), LogReceipt::Ended);
        assert!(matches!(r.outcome(), RoundOutcome::Blowup(b) if b.joint == 1));
    }

    #[test]
    fn readiness_and_logs_of_another_attempt_count_for_nothing() {
        let mut second = start(3);
        second.attempt = 2;
        let mut r = TrialRound::new(second.clone(), vec![table(3, 0.1), table(3, 0.2)]).with_devices();
        let mut late = second.ready();
        late.attempt = 1;
        assert!(!r.on_ready(0, &late), "a ready of the failed attempt");
        assert!(!r.on_ready(0, &second.ready()));
        assert!(r.on_ready(1, &second.ready()));
        let mut old = device_log(3, 0.9, 0, [0.0; 3]);
        old.attempt = 1;
        assert_eq!(r.on_device_log(0, old), LogReceipt::Ignored);
        let mut old_joint = joint_log(&table(3, 0.1));
        old_joint.attempt = 1;
        assert_eq!(r.on_joint_log(0, old_joint), LogReceipt::Ignored);
        // This attempt's, and an older sender's (attempt 0), count.
        let mut mine = device_log(3, 0.5, 0, [0.0; 3]);
        mine.attempt = 2;
        assert_eq!(r.on_device_log(0, mine), LogReceipt::Kept);
        r.on_device_log(1, device_log(3, 0.5, 0, [0.0; 3]));
        r.on_joint_log(0, joint_log(&table(3, 0.1)));
        assert_eq!(r.on_joint_log(1, joint_log(&table(3, 0.2))), LogReceipt::Complete);
        let RoundOutcome::Done { plant, .. } = r.outcome() else { panic!("not done") };
        assert_eq!(plant.q_true_rad[0], vec![0.5; 2]);
        assert_eq!(plant.attempt, 2);
    }
}
