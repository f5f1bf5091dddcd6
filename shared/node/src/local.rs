//! The cores wired together in one process, with the transport taken out.
//!
//! - [`lockstep_trial`]: one trial of every joint's [`JointAgent`] against a [`PlantCore`], in
//!   exactly the order a lockstep fleet delivers the messages (tables and acknowledgements, the
//!   announcement, then per tick: readings out, one command per joint in, the step). The
//!   in-process runner executes its trials with it, so a lockstep fleet and `pliant run` run the
//!   same code on the same values.
//! - [`LocalJoint`]: one joint's agent driving its own actuator (a device on the agent's node, as
//!   a serial driver will be), one tick per call; the caller's timer sets the rate.

use crate::agent::{JointAgent, Tick, Warning};
use crate::learner::{RoundOutcome, TrialRound};
use crate::plant::{Accept, PlantCore, PlantError, Schedule, TickEnd};
use pliant_model::actuator::Actuator;
use pliant_msgs::{PlantLog, Sensor, Table, TrialStart};
use std::time::Instant;

/// Runs trial `start` in process (see the module docs): `tables[i]` goes to `agents[i]`.
/// `after_tick` sees the actuator after every step (e.g. a simulator's contact force).
pub fn lockstep_trial<A: Actuator>(
    plant: &mut PlantCore<A>,
    agents: &mut [JointAgent],
    start: &TrialStart,
    tables: Vec<Table>,
    mut after_tick: impl FnMut(&A),
) -> Result<RoundOutcome, PlantError> {
    let mut round = TrialRound::new(start.clone(), tables.clone());
    for (i, (agent, table)) in agents.iter_mut().zip(tables).enumerate() {
        let ack = agent.on_table(table);
        round.on_ack(i, &ack);
    }
    debug_assert!(round.all_acknowledged());
    let mut ticks: Vec<Option<Tick>> = Vec::with_capacity(agents.len());
    for agent in agents.iter_mut() {
        let (warnings, tick) = agent.on_trial(start.clone());
        log_warnings(agent.joint(), &warnings);
        ticks.push(tick);
    }
    plant.begin(start.clone())?;
    let mut readings: Vec<Sensor> = Vec::with_capacity(agents.len());
    while !plant.ended() {
        readings.clear();
        readings.extend_from_slice(plant.open_tick(Instant::now())?);
        let mut complete = false;
        for (i, (agent, reading)) in agents.iter_mut().zip(readings.drain(..)).enumerate() {
            let Some(tick) = agent.on_reading(reading) else { continue };
            complete = plant.accept(i, &tick.motor) == Accept::Complete;
            if let Some(log) = tick.finished {
                round.on_joint_log(i, log);
            }
        }
        if !complete {
            // A lockstep fleet would wait for the command and abandon the trial: so does this.
            let seq = plant.seq().unwrap_or(0);
            let missing = plant.missing();
            plant.abandon();
            return Ok(RoundOutcome::Incomplete(format!("{missing} joint(s) sent no command for tick {seq}")));
        }
        let end = plant.close_tick()?;
        after_tick(plant.actuator());
        if end == TickEnd::Ended {
            break;
        }
    }
    if let Some(log) = plant.finish(None) {
        round.on_plant_log(log);
    }
    Ok(round.outcome())
}

fn log_warnings(joint: usize, warnings: &[Warning]) {
    for w in warnings {
        tracing::warn!(joint, "{w}");
    }
}

/// One joint's agent and its own actuator (see the module docs).
#[derive(Debug)]
pub struct LocalJoint<A> {
    agent: JointAgent,
    plant: PlantCore<A>,
}

impl<A: Actuator> LocalJoint<A> {
    /// `agent` driving `actuator` (one joint).
    pub fn new(agent: JointAgent, actuator: A) -> Self {
        Self { agent, plant: PlantCore::new(actuator) }
    }

    pub fn agent(&self) -> &JointAgent {
        &self.agent
    }

    pub fn agent_mut(&mut self) -> &mut JointAgent {
        &mut self.agent
    }

    pub fn actuator(&self) -> &A {
        self.plant.actuator()
    }

    /// Starts `start` on the agent's latest table and brings the joint to its start pose (an
    /// actuator of one joint gets the joint's own start angle). The agent may sit the trial out
    /// (see the warnings); then nothing is prepared and [`LocalJoint::tick`] commands nothing.
    pub fn start(&mut self, start: TrialStart) -> Result<Vec<Warning>, PlantError> {
        let (warnings, _) = self.agent.on_trial(start.clone());
        if self.agent.running_trial().is_none() {
            return Ok(warnings);
        }
        let mut own = start;
        if self.plant.dof() == 1 && own.q0_rad.len() > 1 {
            let q0 = own.q0_rad.get(self.agent.joint()).copied();
            own.q0_rad = q0.into_iter().collect();
        }
        self.plant.begin(own)?;
        Ok(warnings)
    }

    /// Whether a trial is started and has ticks left.
    pub fn running(&self) -> bool {
        !self.plant.ended() && self.agent.running_trial().is_some()
    }

    /// One tick at `now`: read the encoder, run the law, command, let the period pass. `None`
    /// when no trial runs (nothing is commanded). After the last tick, [`LocalJoint::finish`]
    /// gives the actuator's log.
    pub fn tick(&mut self, now: Instant) -> Result<Option<Tick>, PlantError> {
        if !self.running() {
            return Ok(None);
        }
        let Some(reading) = self.plant.open_tick(now)?.first().cloned() else { return Ok(None) };
        let Some(tick) = self.agent.on_reading(reading) else { return Ok(None) };
        self.plant.accept(0, &tick.motor);
        self.plant.close_tick()?;
        Ok(Some(tick))
    }

    /// The trial's plant log, as the joint's actuator saw it (real time: with `schedule`'s
    /// misses and lateness); `None` when no trial ran.
    pub fn finish(&mut self, schedule: Option<&Schedule>) -> Option<PlantLog> {
        self.plant.finish(schedule)
    }

    /// Switches the actuator off at once (an emergency stop; [`Actuator::halt`]).
    pub fn halt(&mut self) -> Result<(), pliant_model::actuator::ActuatorError> {
        self.plant.actuator_mut().halt()
    }

    /// Drops the running trial and stops the actuator (holds still where it is).
    pub fn abandon(&mut self) {
        self.plant.abandon();
        self.agent.on_plant(crate::agent::PlantLiveliness::Gone);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use pliant_control::law::online_command;
    use pliant_model::actuator::{ActuatorError, ScriptStep, ScriptedActuator};
    use pliant_model::SensorConfig;

    fn table(len: usize) -> Table {
        let ff: Vec<f64> = (0..len).map(|j| 0.01 * j as f64).collect();
        Table::new(
            &start(len as u64),
            ff,
            vec![0.8; len],
            vec![0.0; len],
            vec![0.05; len],
            vec![0.0; len],
            vec![0.2; len],
        )
    }

    fn start(len: u64) -> TrialStart {
        TrialStart {
            trial: 1,
            case: "c".into(),
            phase: pliant_msgs::Phase::Learning,
            len,
            dt_s: 0.001,
            q0_rad: vec![0.0],
            episode: 1,
            attempt: 0,
        }
    }

    #[test]
    fn a_local_joint_commands_what_the_law_gives_for_the_scripted_readings() {
        let readings = [0.0, 0.002, 0.004];
        let mut joint =
            LocalJoint::new(JointAgent::new(0, SensorConfig::ideal()), ScriptedActuator::single_joint(&readings));
        joint.agent_mut().on_table(table(3));
        assert!(joint.start(start(3)).unwrap().is_empty());
        let mut logs = Vec::new();
        while let Some(tick) = joint.tick(Instant::now()).unwrap() {
            logs.extend(tick.finished);
        }
        let plant = joint.finish(None).unwrap();
        assert_eq!(plant.q_true_rad, vec![readings.to_vec()]);
        assert_eq!(plant.r_applied_rad[0].len(), 3);
        let cmds = &joint.actuator().commands;
        assert_eq!(cmds.len(), 3);
        // The raw backward difference (ideal sensors): q' = (q_j - q_j-1) / dt.
        let qd = [0.0, 2.0, 2.0];
        for j in 0..3 {
            let r = online_command(0.01 * j as f64, 0.8, 0.0, 0.05, 0.0, readings[j], qd[j]);
            assert!((cmds[j].0[0] - r).abs() < 1e-12, "tick {j}: {} vs {r}", cmds[j].0[0]);
            assert_eq!(cmds[j].1[0], 0.2);
        }
        assert_eq!(logs.len(), 1);
        assert_eq!(logs[0].q_rad, readings.to_vec());
        assert_eq!(joint.actuator().prepared, vec![(vec![0.0], 1)]);
        // The trial is over: further ticks command nothing.
        assert!(joint.tick(Instant::now()).unwrap().is_none());
        assert_eq!(joint.actuator().commands.len(), 3);
    }

    #[test]
    fn a_device_fault_stops_the_local_joint_with_the_fault() {
        let steps = vec![
            ScriptStep { joints_rad: vec![0.0], fault: None },
            ScriptStep { joints_rad: vec![0.0], fault: Some("over-current on motor 2".into()) },
            ScriptStep { joints_rad: vec![0.0], fault: None },
        ];
        let mut joint =
            LocalJoint::new(JointAgent::new(0, SensorConfig::ideal()), ScriptedActuator::new(1, steps).unwrap());
        joint.agent_mut().on_table(table(3));
        joint.start(start(3)).unwrap();
        assert!(joint.tick(Instant::now()).unwrap().is_some());
        let err = joint.tick(Instant::now()).unwrap_err();
        assert_eq!(
            err,
            PlantError::Actuator(ActuatorError::Fault { joint: None, message: "over-current on motor 2".into() })
        );
    }

    #[test]
    fn a_local_joint_prepares_its_own_start_angle_and_sits_out_a_trial_without_a_table() {
        let mut joint = LocalJoint::new(
            JointAgent::new(1, SensorConfig::ideal()),
            ScriptedActuator::single_joint(&[0.3, 0.3, 0.3]),
        );
        let mut two = start(3);
        two.q0_rad = vec![0.1, 0.3];
        // No table yet: the agent sits it out and nothing moves.
        assert!(!joint.start(two.clone()).unwrap().is_empty());
        assert!(joint.actuator().prepared.is_empty());
        assert!(joint.tick(Instant::now()).unwrap().is_none());
        joint.agent_mut().on_table(table(3));
        assert!(joint.start(two).unwrap().is_empty());
        assert_eq!(joint.actuator().prepared, vec![(vec![0.3], 1)]);
        assert!(joint.running());
    }
}
