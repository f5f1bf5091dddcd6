//! The learner's sequence for one trial, with no I/O: deliver every joint's table until each agent
//! acknowledges it, announce the trial, collect every joint's log and the plant's log. The zenoh
//! learner (`pliant_fleet::learner`) publishes and waits; this decides.
//!
//! A trial is [`RoundOutcome::Incomplete`] (nothing is learned from it; the learner runs it again)
//! when a log shows the joint ran on another table than the one sent, when a node of the robot
//! goes away during the trial, or when logs are still missing at the deadline. A plant log with a
//! blow-up ends it as [`RoundOutcome::Blowup`]. Acknowledgements and logs count only for the
//! trial they name (case, phase and number: [`TrialStart::names`]). A log of this trial with another length or joint
//! count than the trial's is [`LogReceipt::Rejected`]: one such message cannot end a round.

use pliant_msgs::{Blowup, JointLog, PlantLog, Table, TableAck, TrialStart};

/// How a trial round ended.
#[derive(Debug, Clone, PartialEq)]
pub enum RoundOutcome {
    /// Every log in: the plant's and one per joint, in joint order.
    Done { plant: Box<PlantLog>, joints: Vec<JointLog> },
    /// The plant blew up.
    Blowup(Blowup),
    /// Not usable; why.
    Incomplete(String),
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
    ended: Option<RoundOutcome>,
}

impl TrialRound {
    /// A round for `start` with one table per joint (joint `i`'s is `tables[i]`).
    pub fn new(start: TrialStart, tables: Vec<Table>) -> Self {
        let n = tables.len();
        Self { acked: vec![false; n], joints: vec![None; n], tables, start, plant: None, ended: None }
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

    fn end(&mut self, outcome: RoundOutcome) -> LogReceipt {
        self.ended = Some(outcome);
        LogReceipt::Ended
    }

    fn receipt(&self) -> LogReceipt {
        if self.plant.is_some() && self.joints.iter().all(Option::is_some) {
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
        if !self.start.names(&log.case, log.phase, log.trial) || joint >= self.tables.len() {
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
        if !self.start.names(&log.case, log.phase, log.trial) {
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
        if let Some(stale) = self.plant.as_ref().map(|p| &p.stale_readings).filter(|s| s.iter().any(|n| *n > 0)) {
            return RoundOutcome::Incomplete(format!(
                "stale readings per joint {stale:?}: a device did not answer, not learning from the trial"
            ));
        }
        match self.plant {
            Some(plant) if missing.is_empty() => {
                RoundOutcome::Done { plant: Box::new(plant), joints: self.joints.into_iter().flatten().collect() }
            }
            plant => RoundOutcome::Incomplete(format!(
                "no log from joints {missing:?}{}",
                if plant.is_none() { " nor from the plant" } else { "" }
            )),
        }
    }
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
    fn stale_readings_make_the_round_incomplete() {
        let mut r = round();
        let mut log = plant_log(3, 2);
        log.stale_readings = vec![0, 4];
        r.on_joint_log(0, joint_log(&table(3, 0.1)));
        r.on_plant_log(log);
        r.on_joint_log(1, joint_log(&table(3, 0.2)));
        assert!(matches!(r.outcome(), RoundOutcome::Incomplete(w) if w.contains("[0, 4]")));
        let mut r = round();
        let mut log = plant_log(3, 2);
        log.stale_readings = vec![0, 0];
        r.on_joint_log(0, joint_log(&table(3, 0.1)));
        r.on_plant_log(log);
        r.on_joint_log(1, joint_log(&table(3, 0.2)));
        assert!(matches!(r.outcome(), RoundOutcome::Done { .. }));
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
}
