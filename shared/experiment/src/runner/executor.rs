//! How trials are run: the plan of one trial ([`TrialPlan`]), the executor seam
//! ([`TrialExecutor`]) with its in-process implementation on the simulator ([`InProcess`]), the
//! wire form of a trial (tables, start) and its trace from the logs, and the simulated rig the
//! other phases (PII, impact, bench) run on.

use super::{sim_err, RealtimeStats, RunError, TrialTrace};
use crate::config::Experiment;
use pliant_control::gains::JointGains;
use pliant_control::law::JointController;
use pliant_control::TrialLog;
use pliant_model::actuator::{Actuator, ActuatorError, DeflectionLimiter};
use pliant_model::{SampledProfile, VelocityFilter};
use pliant_msgs::{Blowup, JointLog, Phase, PlantLog, Table, TrialStart};
use pliant_node::{lockstep_trial, JointAgent, PlantCore, PlantError, RoundOutcome};
use pliant_sim::{build_actuator, Integration, SimActuator, SimError};

/// What a trial is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrialKind {
    /// A learning trial of a case.
    Learning,
    /// An open-loop identification trial (hold, then a step of one joint's reference).
    Identification,
}

/// What one trial needs: the case's fixed design and this trial's tables.
#[derive(Debug, Clone, Copy)]
pub struct TrialPlan<'a> {
    pub case: &'a str,
    pub case_index: usize,
    pub kind: TrialKind,
    /// 1-based trial number (within the case and kind).
    pub trial: usize,
    /// Seeds the sensors' noise for this trial.
    pub episode: u64,
    /// `r_ff^k` per joint, rad.
    pub tables: &'a [Vec<f64>],
    pub gains: &'a [JointGains],
    pub references: &'a [SampledProfile],
    /// `d_i` per joint and sample, rad.
    pub stiffness: &'a [Vec<f64>],
    /// Start pose, rad.
    pub q0: &'a [f64],
    pub dt_s: f64,
}

/// Why a trial produced no trace. All but [`TrialError::Diverged`] stop the run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrialError {
    /// The plant blew up: a diverging trial (the guard rolls back).
    #[error(transparent)]
    Diverged(SimError),
    /// The plant core or its actuator failed other than by running away (inputs of the wrong
    /// size, a device fault, a trial start for another number of joints).
    #[error(transparent)]
    Plant(PlantError),
    /// The transport to the agents or the plant failed (a fleet: delivery, liveliness, publishing).
    #[error("{message}")]
    Transport { message: String },
    /// Trial `trial` yielded no complete set of logs, after `attempts` re-runs (0: it ran once);
    /// `reason` says why the last run was incomplete, where the executor knows it.
    #[error("{}", incomplete_message(*.trial, *.attempts, .reason.as_deref()))]
    Incomplete { trial: usize, attempts: usize, reason: Option<String> },
    /// Trial `trial` was refused `refusals` times (`[admission]`): its integrity
    /// figures were past the bounds each time; `last` holds the last refusal's figures and the
    /// diagnosis.
    #[error(
        "trial {trial} refused {refusals} times ({last}): not learning from a disturbed trial. {}",
        .last.diagnosis
    )]
    Refused { trial: usize, refusals: usize, last: Box<pliant_node::Refusal> },
    /// The trial ran but could not be stored in the state folder (`source`: the storage's error,
    /// e.g. a `pliant_report::ReportError` from `pliant_report::Persisting`).
    #[error("persisting trial {trial}: {source}")]
    Persist { trial: usize, source: Box<dyn std::error::Error + Send + Sync> },
}

fn incomplete_message(trial: usize, attempts: usize, reason: Option<&str>) -> String {
    let head = match attempts {
        0 => format!("trial {trial} incomplete"),
        _ => format!("trial {trial} stayed incomplete after {attempts} re-runs"),
    };
    match reason {
        Some(why) => format!("{head}: {why}"),
        None => head,
    }
}

/// Executes learning trials: [`InProcess`] on the simulator, or a transport to agents and a plant.
pub trait TrialExecutor {
    /// Runs one trial with `plan.tables` and returns what the joints logged.
    fn run(&mut self, plan: &TrialPlan<'_>) -> Result<TrialTrace, TrialError>;
}

/// Trials on the in-process simulator (with its sensors and the deflection limiter), run by the
/// very [`JointAgent`]s and [`PlantCore`] a lockstep fleet runs, wired without a transport
/// ([`pliant_node::lockstep_trial`]).
pub struct InProcess {
    rig: Rig,
}

impl std::fmt::Debug for InProcess {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("InProcess").finish_non_exhaustive()
    }
}

impl InProcess {
    pub fn new(e: &Experiment) -> Result<Self, RunError> {
        Ok(Self { rig: Rig::new(e, e.integration)? })
    }
}

/// The tables of a trial as the learner sends them to the agents: `Table` `i` holds joint `i`'s
/// feedforward, gains, reference and stiffness input.
pub fn trial_tables(plan: &TrialPlan<'_>) -> Vec<Table> {
    let start = trial_start(plan);
    (0..plan.q0.len())
        .map(|i| {
            Table::new(
                &start,
                plan.tables[i].clone(),
                plan.gains[i].kp_on.clone(),
                plan.gains[i].kd_on.clone(),
                plan.references[i].value.clone(),
                plan.references[i].rate.clone(),
                plan.stiffness[i].clone(),
            )
        })
        .collect()
}

/// The announcement of a trial.
pub fn trial_start(plan: &TrialPlan<'_>) -> TrialStart {
    TrialStart {
        trial: plan.trial as u64,
        case: plan.case.to_string(),
        phase: match plan.kind {
            TrialKind::Learning => Phase::Learning,
            TrialKind::Identification => Phase::Identification,
        },
        len: plan.references.first().map_or(0, |r| r.len()) as u64,
        dt_s: plan.dt_s,
        q0_rad: plan.q0.to_vec(),
        episode: plan.episode,
        // The fleet learner numbers its attempts; in process there is one.
        attempt: 0,
    }
}

/// A trial's trace from the logs of its plant and joints (joint order): what the learner learns
/// from. The motor references are those that reached the actuator (the plant's deflection limiter
/// may have clamped a command), the feedforward and measurements the agents'.
pub fn trace_from_logs(plant: PlantLog, joints: Vec<JointLog>) -> TrialTrace {
    let mut trace = TrialTrace {
        clamped_ticks: plant.clamped_ticks,
        // Only a plant on the wall clock records the lateness of its tick starts.
        realtime: (plant.tick_lateness_us != [0.0; 3] || plant.late_commands > 0 || plant.deadline_misses > 0)
            .then_some(RealtimeStats {
                late_commands: plant.late_commands,
                deadline_misses: plant.deadline_misses,
                tick_lateness_p99_us: plant.tick_lateness_us[1],
                tick_lateness_max_us: plant.tick_lateness_us[2],
            }),
        ..TrialTrace::default()
    };
    let mut applied = plant.r_applied_rad.into_iter();
    for l in joints {
        let r = applied.next().unwrap_or_default();
        trace.logs.push(TrialLog { q: l.q_rad, qd: l.qd_rad_per_s, r });
        trace.feedforward.push(l.r_ff_rad);
    }
    trace.q_true = plant.q_true_rad;
    trace.obstacle_force_n = plant.contact_force_n;
    trace
}

/// The trial error of a plant log's blow-up: a diverged simulation (the guard rolls back).
pub fn diverged(b: &Blowup) -> TrialError {
    TrialError::Diverged(SimError::Diverged { t_s: b.t_s, joint: b.joint as usize, q: b.q_rad, qd: b.qd_rad_per_s })
}

impl TrialExecutor for InProcess {
    fn run(&mut self, plan: &TrialPlan<'_>) -> Result<TrialTrace, TrialError> {
        self.rig.agent_trial(&trial_start(plan), trial_tables(plan), false).map(|(trace, _)| trace)
    }
}

type SimRobot = DeflectionLimiter<SimActuator>;

/// A simulated robot with its agents (and velocity filters for controllers other than the agents').
pub(super) struct Rig {
    plant: PlantCore<SimRobot>,
    agents: Vec<JointAgent>,
    sensors: pliant_model::SensorConfig,
}

impl Rig {
    pub(super) fn new(e: &Experiment, integration: Integration) -> Result<Self, RunError> {
        let robot =
            build_actuator(&e.robot, e.grid.dt_s, integration, &e.sensors).map_err(sim_err("building the plant"))?;
        let agents = (0..e.dof()).map(|i| JointAgent::new(i, e.sensors.clone())).collect();
        Ok(Self { plant: PlantCore::new(robot), agents, sensors: e.sensors.clone() })
    }

    /// One trial of the joint agents (see [`InProcess`]); with `record_truth`, the largest contact
    /// force of each control period too.
    pub(super) fn agent_trial(
        &mut self,
        start: &TrialStart,
        tables: Vec<Table>,
        record_truth: bool,
    ) -> Result<(TrialTrace, Vec<f64>), TrialError> {
        let mut force = Vec::new();
        let outcome = lockstep_trial(&mut self.plant, &mut self.agents, start, tables, |robot| {
            if record_truth {
                force.push(robot.inner().plant().peak_contact_force_n());
            }
        })
        .map_err(|err| match err {
            PlantError::Actuator(runaway @ ActuatorError::Runaway { .. }) => TrialError::Diverged(runaway.into()),
            other => TrialError::Plant(other),
        })?;
        match outcome {
            RoundOutcome::Done { plant, joints } => Ok((trace_from_logs(*plant, joints), force)),
            RoundOutcome::Blowup(b) => Err(diverged(&b)),
            RoundOutcome::Incomplete(why) => {
                Err(TrialError::Incomplete { trial: start.trial as usize, attempts: 0, reason: Some(why) })
            }
            RoundOutcome::Refused(refusal) => {
                Err(TrialError::Refused { trial: start.trial as usize, refusals: 1, last: refusal })
            }
        }
    }

    pub(super) fn robot(&mut self) -> &mut SimRobot {
        self.plant.actuator_mut()
    }
}

/// Runs one trial of controllers other than the agents' (the PII baseline): at each tick measure,
/// command every joint, step the plant. With `record_truth`, the largest contact force of each
/// period is recorded.
pub(super) fn run_trial(
    rig: &mut Rig,
    controllers: &mut [Box<dyn JointController + '_>],
    q0: &[f64],
    d: &[Vec<f64>],
    len: usize,
    record_truth: bool,
    episode: u64,
) -> Result<TrialTrace, SimError> {
    let n = q0.len();
    let dt = rig.robot().inner().plant().period_s();
    let sensors = rig.sensors.clone();
    let robot = rig.robot();
    robot.prepare(q0, episode)?;
    let mut filters: Vec<VelocityFilter> = (0..n).map(|_| VelocityFilter::new(&sensors, dt)).collect();
    let mut q_read = vec![0.0; n];
    robot.read_joints(&mut q_read)?;
    let mut meas: Vec<(f64, f64)> = filters.iter_mut().zip(&q_read).map(|(f, &q)| (q, f.reset(q))).collect();
    let mut trace = TrialTrace {
        logs: (0..n).map(|_| TrialLog::with_capacity(len)).collect(),
        feedforward: (0..n).map(|_| Vec::with_capacity(len)).collect(),
        q_true: (0..n).map(|_| Vec::with_capacity(len)).collect(),
        ..TrialTrace::default()
    };
    let (mut r, mut dj) = (vec![0.0; n], vec![0.0; n]);
    for j in 0..len {
        let truth = robot.inner().plant().positions();
        for i in 0..n {
            let (q, qd) = meas[i];
            r[i] = controllers[i].command(j, q, qd);
            dj[i] = d[i][j];
            trace.logs[i].push(q, qd, r[i]);
            trace.feedforward[i].push(controllers[i].feedforward(j));
            trace.q_true[i].push(truth[i]);
        }
        robot.command(&r, &dj)?;
        robot.advance()?;
        if let Some(applied) = robot.applied_references() {
            // Learn from what reached the actuator, not from a command a safety limit changed.
            for i in 0..n {
                if let Some(last) = trace.logs[i].r.last_mut() {
                    *last = applied[i];
                }
            }
        }
        if record_truth {
            trace.contact_force_n.push(robot.inner().plant().peak_contact_force_n());
        }
        robot.read_joints(&mut q_read)?;
        for i in 0..n {
            meas[i] = (q_read[i], filters[i].update(q_read[i]));
        }
    }
    trace.clamped_ticks = robot.altered_commands();
    Ok(trace)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CLI and the fleet carry these through `anyhow` and across threads.
    #[test]
    fn errors_are_send_and_sync() {
        fn check<T: std::error::Error + Send + Sync + 'static>() {}
        check::<TrialError>();
        check::<RunError>();
    }

    #[test]
    fn an_incomplete_trial_says_how_often_it_ran_and_why() {
        let fleet = TrialError::Incomplete { trial: 3, attempts: 5, reason: None };
        assert_eq!(fleet.to_string(), "trial 3 stayed incomplete after 5 re-runs");
        let once =
            TrialError::Incomplete { trial: 2, attempts: 0, reason: Some("joint 1 ran on another table".into()) };
        assert_eq!(once.to_string(), "trial 2 incomplete: joint 1 ran on another table");
    }
}
