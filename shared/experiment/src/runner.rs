//! The in-process runner: identification, gain design, learning trials, impact phase.

use crate::config::{Case, Experiment, ModelSource, RChoice};
use pliant_control::gains::{
    design_joint, smallest_r_for_delta, ConvergenceChecks, Delta, DeltaDefinition, GainSettings, JointGains,
};
use pliant_control::ident::{fit_step_response, holding_torque, StepEstimate};
use pliant_control::law::{JointController, PiiController, PiiGains};
use pliant_control::session::{plateaued, LearningSession, RollbackEvent, TrialDecision};
use pliant_control::{metrics, next_table, ControlError, JointModel, TrialLog};
use pliant_model::actuator::{Actuator, ActuatorError, DeflectionLimiter};
use pliant_model::{SampledProfile, Spring, VelocityFilter};
use pliant_msgs::{JointLog, PlantLog, Table, TrialStart};
use pliant_node::{lockstep_trial, JointAgent, PlantCore, RoundOutcome};
use pliant_sim::{build_actuator, build_model, Integration, SimActuator, SimError};
use serde::Serialize;
use std::time::Instant;

/// Errors of a run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("case `{case}`: {source}")]
    Control { case: String, source: ControlError },
    #[error("{stage}: {source}")]
    Sim { stage: String, source: SimError },
    #[error("case `{case}`, trial {trial}: {message}")]
    Trial { case: String, trial: usize, message: String },
}

/// Progress reports, e.g. for a progress bar.
pub trait Progress {
    fn case_started(&self, _name: &str, _max_iterations: usize) {}
    fn iteration(&self, _name: &str, _k: usize, _e: f64) {}
    fn case_finished(&self, _result: &CaseResult) {}
    fn message(&self, _text: &str) {}
}

/// No progress output.
#[derive(Debug, Clone, Copy, Default)]
pub struct Quiet;
impl Progress for Quiet {}

/// One trial's samples of all joints (measured unless noted).
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrialTrace {
    /// The trial's number (1-based; 0 outside learning).
    pub iteration: usize,
    pub t_s: Vec<f64>,
    pub logs: Vec<TrialLog>,
    /// The feedforward part of each joint's command, rad.
    pub feedforward: Vec<Vec<f64>>,
    /// The simulator's true positions, rad.
    pub q_true: Vec<Vec<f64>>,
    /// Largest total contact force over each control period `[t_j, t_j+1)`, N.
    pub contact_force_n: Vec<f64>,
    /// Ticks on which the deflection limiter changed a command.
    pub clamped_ticks: u64,
    /// Real-time fleets: commands replaced by the previous one, ticks started a period late, and
    /// the p99 and max lateness of tick starts (µs). Zero in process and in lockstep.
    pub late_commands: u64,
    pub deadline_misses: u64,
    pub tick_lateness_p99_us: f64,
    pub tick_lateness_max_us: f64,
}

/// What the controller of one joint was built from.
#[derive(Debug, Clone, Serialize)]
pub struct JointReport {
    pub model: JointModel,
    /// The step-response fit, when identified.
    pub identification: Option<StepEstimate>,
    /// The simulator's values for comparison: diagonal inertia at the start pose and damping.
    pub true_inertia_kg_m2: f64,
    pub true_damping_nms_per_rad: f64,
    /// Lemma 1 as the paper reports it: `max_t sigma(0, d(t)) |K_pon(t)|`, N·m/rad.
    pub delta_nm_per_rad: f64,
    /// The worst case along the trajectory: `max_t sigma(qhat - r^0, d) |K_pon|`, N·m/rad.
    pub delta_loaded_max_nm_per_rad: f64,
    pub checks: ConvergenceChecks,
    /// Identified over true inertia (1 when the model is the simulator's own).
    pub inertia_ratio: f64,
    /// Condition (21) evaluated with the simulator's inertia instead of the model's:
    /// `max_t |1 - K_doff sigma / I_true|`; above 1, the learning law is not guaranteed to converge
    /// on the real joint.
    pub offline_check_on_true_inertia: f64,
}

/// Why learning stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    Threshold,
    MaxIterations,
    Diverged,
}

/// The outcome of one case.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub name: String,
    #[serde(rename = "R")]
    pub r: f64,
    /// Lemma 1 as the paper reports it, `max_i max_t sigma_i(0, d_i(t)) |K_pon,i(t)|`, N·m/rad.
    pub delta_nm_per_rad: f64,
    pub delta_per_joint_nm_per_rad: Vec<f64>,
    /// The worst case along the trajectory, `max_i max_t sigma_i(qhat_i - r_i^0, d_i) |K_pon,i|`.
    pub delta_loaded_max_nm_per_rad: f64,
    pub delta_loaded_max_per_joint_nm_per_rad: Vec<f64>,
    /// The budget R was found from, when the case gave one.
    pub delta_budget: Option<DeltaBudget>,
    pub joints: Vec<JointReport>,
    /// E(k) of (26), measured positions, rad.
    #[serde(rename = "E")]
    pub e: Vec<f64>,
    #[serde(rename = "E_per_joint")]
    pub e_per_joint: Vec<Vec<f64>>,
    /// E(k) on the simulator's true positions, rad.
    #[serde(rename = "E_true")]
    pub e_true: Vec<f64>,
    pub rms_feedback: Vec<f64>,
    pub rms_feedback_per_joint: Vec<Vec<f64>>,
    pub iterations: usize,
    pub converged: bool,
    pub stop_reason: StopReason,
    pub diverged: bool,
    pub rolled_back: Vec<RollbackEvent>,
    pub best_iteration: usize,
    /// Control ticks, over all trials and joints, on which the deflection limiter changed a
    /// command (the learning law then learns from the applied value).
    pub deflection_limited_ticks: u64,
    /// Real-time fleets (0 otherwise): commands that arrived too late over all trials, ticks that
    /// started a period late, and the worst p99 / max tick-start lateness of any trial, µs.
    pub late_commands: u64,
    pub deadline_misses: u64,
    pub tick_lateness_p99_us: f64,
    pub tick_lateness_max_us: f64,
    pub wall_time_s: f64,
    #[serde(skip)]
    pub first_trial: TrialTrace,
    #[serde(skip)]
    pub last_trial: TrialTrace,
    #[serde(skip)]
    pub stiffness: Vec<Vec<f64>>,
    #[serde(skip)]
    pub references: Vec<SampledProfile>,
    #[serde(skip)]
    pub final_tables: Vec<Vec<f64>>,
    #[serde(skip)]
    pub gains: Vec<JointGains>,
}

/// One PII controller's figures on the free trajectory (no bar), as a learned case's last trial
/// would give them.
#[derive(Debug, Clone, Serialize)]
pub struct PiiFreeRun {
    pub gains: PiiGains,
    /// The gains over the paper's (2, 2, 0.3).
    pub scale: f64,
    /// E (26) on the measured positions, rad.
    #[serde(rename = "E")]
    pub e_rad: f64,
    /// RMS of the feedback action over the joints: all of a PII's command is feedback, rad.
    pub rms_feedback_rad: f64,
    /// `max_i max_t sigma_i(0, d_i(t)) kp`: Lemma 1's figure for the proportional gain, as the
    /// paper reports it (the integrators come on top: the PII's static stiffness is unbounded).
    pub delta_nm_per_rad: f64,
    /// `max_i max_t sigma_i(q_i - r_i, d_i) kp` along this free trial, N·m/rad.
    pub delta_loaded_max_nm_per_rad: f64,
}

/// How the PII baseline was tuned (README, "PII tuning").
#[derive(Debug, Clone, Serialize)]
pub struct PiiReport {
    /// The procedure in words.
    pub procedure: String,
    pub tracking_factor: f64,
    /// The learned case whose best E sets the target, and that E, rad.
    pub reference_case: String,
    pub reference_e_rad: f64,
    /// `tracking_factor * reference_e_rad`.
    pub target_e_rad: f64,
    /// Whether some scale met the target (if not, `tuned` is the scale of lowest E).
    pub met: bool,
    pub tuned: PiiFreeRun,
    /// The paper's gains as written, on the same free trajectory.
    pub paper: PiiFreeRun,
    /// Every scale tried, with its E (rad; null if the simulation blew up).
    pub sweep: Vec<(f64, f64)>,
}

/// A delta budget as a case asked for it.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct DeltaBudget {
    pub nm_per_rad: f64,
    /// `unloaded` or `loaded_max`: which delta the budget bounds.
    pub definition: DeltaDefinition,
}

/// Contact forces of one controller against the bar.
#[derive(Debug, Clone, Serialize)]
pub struct ImpactResult {
    pub controller: String,
    #[serde(rename = "R")]
    pub r: Option<f64>,
    /// Largest force during the trial (over the integrator's substeps), N.
    pub peak_force_n: f64,
    /// Largest force during the hold phase, N.
    pub hold_peak_force_n: f64,
    /// Mean over a window common to all controllers, from the time the reference reaches the bar
    /// (`window_start_s`) to the end of the trial, N.
    pub mean_force_n: f64,
    pub window_start_s: f64,
    /// Mean over the hold phase after the trial (0 without one), N.
    pub hold_mean_force_n: f64,
    /// At the end of the hold phase, N.
    pub final_force_n: f64,
    pub contact_duration_s: f64,
    pub first_contact_s: Option<f64>,
    pub impulse_n_s: f64,
    /// Time during which the deflection limiter clamped this controller's commands, s.
    pub deflection_limited_s: f64,
    #[serde(skip)]
    pub force_n: Vec<f64>,
}

/// A whole run.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub name: String,
    pub config: String,
    pub cases: Vec<CaseResult>,
    pub impact: Vec<ImpactResult>,
    /// The PII baseline's tuning and its free-trajectory figures (with an impact phase that
    /// runs it).
    pub pii: Option<PiiReport>,
    /// Where the impact phase ran: the in-process simulator (`pliant run`, and the learner's own
    /// copy of it in a fleet: the impact phase is not run on the fleet's plant).
    pub impact_ran_on: String,
    pub wall_time_s: f64,
    #[serde(skip)]
    pub t_s: Vec<f64>,
}

/// Runs every case of `e`, then the impact phase.
pub fn run(e: &Experiment, progress: &dyn Progress) -> Result<RunResult, RunError> {
    let mut executor = InProcess::new(e)?;
    run_with(e, progress, &mut executor)
}

/// Runs every case of `e` with the learning trials executed by `executor` (in process, or over
/// a transport by the learner service), then the impact phase in process.
pub fn run_with(
    e: &Experiment,
    progress: &dyn Progress,
    executor: &mut dyn TrialExecutor,
) -> Result<RunResult, RunError> {
    let start = Instant::now();
    let mut cases = Vec::with_capacity(e.cases.len());
    for (index, case) in e.cases.iter().enumerate() {
        cases.push(run_case(e, index, case, progress, executor)?);
    }
    let pii = match e.impact.as_ref().and_then(|im| im.pii) {
        Some(plan) => Some(tune_pii(e, plan, &cases, progress)?),
        None => None,
    };
    let impact = match &e.impact {
        Some(im) => run_impact(e, im, &cases, pii.as_ref(), progress)?,
        None => Vec::new(),
    };
    Ok(RunResult {
        name: e.name.clone(),
        config: e.source.display().to_string(),
        cases,
        impact,
        pii,
        impact_ran_on: "in-process simulator".into(),
        wall_time_s: start.elapsed().as_secs_f64(),
        t_s: e.grid.times(),
    })
}

fn sim_err(stage: impl Into<String>) -> impl FnOnce(SimError) -> RunError {
    let stage = stage.into();
    move |source| RunError::Sim { stage, source }
}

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

/// Why a trial produced no trace.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    /// The plant blew up: a diverging trial (the guard rolls back).
    #[error(transparent)]
    Diverged(SimError),
    /// Anything else: the run stops.
    #[error("{0}")]
    Fatal(String),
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
    (0..plan.q0.len())
        .map(|i| {
            Table::new(
                plan.trial as u64,
                plan.dt_s,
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
        len: plan.references.first().map_or(0, |r| r.len()) as u64,
        dt_s: plan.dt_s,
        q0_rad: plan.q0.to_vec(),
        episode: plan.episode,
    }
}

/// A trial's trace from the logs of its plant and joints (joint order): what the learner learns
/// from. The motor references are those that reached the actuator (the plant's deflection limiter
/// may have clamped a command), the feedforward and measurements the agents'.
pub fn trace_from_logs(plant: PlantLog, joints: Vec<JointLog>) -> TrialTrace {
    let mut trace = TrialTrace {
        clamped_ticks: plant.clamped_ticks,
        late_commands: plant.late_commands,
        deadline_misses: plant.deadline_misses,
        tick_lateness_p99_us: plant.tick_lateness_us[1],
        tick_lateness_max_us: plant.tick_lateness_us[2],
        ..TrialTrace::default()
    };
    let mut applied = plant.r_applied_rad.into_iter();
    for l in joints {
        let r = applied.next().unwrap_or_default();
        trace.logs.push(TrialLog { q: l.q_rad, qd: l.qd_rad_per_s, r });
        trace.feedforward.push(l.r_ff_rad);
    }
    trace.q_true = plant.q_true_rad;
    trace
}

impl TrialExecutor for InProcess {
    fn run(&mut self, plan: &TrialPlan<'_>) -> Result<TrialTrace, TrialError> {
        self.rig.agent_trial(&trial_start(plan), trial_tables(plan), false).map(|(trace, _)| trace)
    }
}

type SimRobot = DeflectionLimiter<SimActuator>;

/// A simulated robot with its agents (and velocity filters for controllers other than the agents').
struct Rig {
    plant: PlantCore<SimRobot>,
    agents: Vec<JointAgent>,
    sensors: pliant_model::SensorConfig,
}

fn sim_error(err: ActuatorError) -> SimError {
    match err {
        ActuatorError::Runaway { t_s, joint, q_rad, qd_rad_per_s } => {
            SimError::Diverged { t_s, joint, q: q_rad, qd: qd_rad_per_s }
        }
        ActuatorError::WrongLength { what, expected, got } => SimError::WrongLength { what, expected, got },
        other => SimError::InvalidParameter { what: other.to_string(), expected: "a working simulated actuator" },
    }
}

fn fatal(err: impl std::fmt::Display) -> TrialError {
    TrialError::Fatal(err.to_string())
}

impl Rig {
    fn new(e: &Experiment, integration: Integration) -> Result<Self, RunError> {
        let robot =
            build_actuator(&e.chain, e.grid.dt_s, integration, &e.sensors).map_err(sim_err("building the plant"))?;
        let agents = (0..e.dof()).map(|i| JointAgent::new(i, e.sensors.clone())).collect();
        Ok(Self { plant: PlantCore::new(robot), agents, sensors: e.sensors.clone() })
    }

    /// One trial of the joint agents (see [`InProcess`]); with `record_truth`, the largest contact
    /// force of each control period too.
    fn agent_trial(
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
            pliant_node::PlantError::Actuator(a) => match sim_error(a) {
                d @ SimError::Diverged { .. } => TrialError::Diverged(d),
                other => fatal(other),
            },
            other => fatal(other),
        })?;
        match outcome {
            RoundOutcome::Done { plant, joints } => Ok((trace_from_logs(plant, joints), force)),
            RoundOutcome::Blowup(b) => Err(TrialError::Diverged(SimError::Diverged {
                t_s: b.t_s,
                joint: b.joint as usize,
                q: b.q_rad,
                qd: b.qd_rad_per_s,
            })),
            RoundOutcome::Incomplete(why) => Err(TrialError::Fatal(format!("in-process trial incomplete: {why}"))),
        }
    }

    fn robot(&mut self) -> &mut SimRobot {
        self.plant.actuator_mut()
    }
}

/// Runs one trial of controllers other than the agents' (the PII baseline): at each tick measure,
/// command every joint, step the plant. With `record_truth`, the largest contact force of each
/// period is recorded.
fn run_trial(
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
    robot.prepare(q0, episode).map_err(sim_error)?;
    let mut filters: Vec<VelocityFilter> = (0..n).map(|_| VelocityFilter::new(&sensors, dt)).collect();
    let mut q_read = vec![0.0; n];
    robot.read_joints(&mut q_read).map_err(sim_error)?;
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
        robot.command(&r, &dj).map_err(sim_error)?;
        robot.advance().map_err(sim_error)?;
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
        robot.read_joints(&mut q_read).map_err(sim_error)?;
        for i in 0..n {
            meas[i] = (q_read[i], filters[i].update(q_read[i]));
        }
    }
    trace.clamped_ticks = robot.altered_commands();
    Ok(trace)
}

/// Identifies every joint (paper Section IV) with open-loop trials run by `executor` (the
/// simulator in process, the plant and agents in a fleet): `Delta_i` from the resting deflection
/// at the start pose (two hold trials: the second with the reference corrected so the rest pose is
/// near `q0`), then `I_i`, `beta_i` from a step of joint i's reference after a hold, the others
/// held (one trial per joint). Trials are numbered 1, 2, then 3 + i.
fn identify(
    e: &Experiment,
    case_index: usize,
    d0: &[f64],
    executor: &mut dyn TrialExecutor,
) -> Result<Vec<(JointModel, StepEstimate)>, RunError> {
    let n = e.dof();
    let q0 = e.q0();
    let settle = (e.identification.settle_s / e.grid.dt_s).round() as usize;
    let record = (e.identification.record_s / e.grid.dt_s).round() as usize;
    let mut run = |trial: usize, tables: Vec<Vec<f64>>| -> Result<TrialTrace, RunError> {
        let len = tables.first().map_or(0, Vec::len);
        let references: Vec<SampledProfile> = q0
            .iter()
            .map(|&q| SampledProfile { value: vec![q; len], rate: vec![0.0; len], accel: vec![0.0; len] })
            .collect();
        let stiffness: Vec<Vec<f64>> = d0.iter().map(|&d| vec![d; len]).collect();
        let gains: Vec<JointGains> = (0..n).map(|_| JointGains::open_loop(len)).collect();
        let plan = TrialPlan {
            case: "identification",
            case_index,
            kind: TrialKind::Identification,
            trial,
            episode: u64::MAX - trial as u64,
            tables: &tables,
            gains: &gains,
            references: &references,
            stiffness: &stiffness,
            q0: &q0,
            dt_s: e.grid.dt_s,
        };
        executor.run(&plan).map_err(|err| match err {
            TrialError::Diverged(source) => RunError::Sim { stage: format!("identification trial {trial}"), source },
            TrialError::Fatal(message) => RunError::Trial { case: "identification".into(), trial, message },
        })
    };
    // Hold with r = q0, measure the rest deflection, correct r once so the rest pose is near q0.
    let mut r_hold = q0.clone();
    let mut delta = vec![0.0; n];
    let tail = (settle / 5).max(1);
    for pass in 0..2 {
        let trace = run(pass + 1, r_hold.iter().map(|&r| vec![r; settle]).collect())?;
        for i in 0..n {
            let q = &trace.logs[i].q;
            let avg = q[q.len().saturating_sub(tail)..].iter().sum::<f64>() / tail.min(q.len()).max(1) as f64;
            delta[i] = holding_torque(&e.chain.joints[i].spring, avg, r_hold[i], d0[i]);
        }
        for i in 0..n {
            let spring = &e.chain.joints[i].spring;
            let x = spring.deflection_for_torque(-delta[i], d0[i]).map_err(|source| RunError::Control {
                case: "identification".into(),
                source: ControlError::Spring { joint: i, source },
            })?;
            r_hold[i] = q0[i] - x;
        }
    }
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let r_step = r_hold[i] + e.identification.step_rad;
        let tables: Vec<Vec<f64>> = (0..n)
            .map(|j| {
                let mut t = vec![r_hold[j]; settle + record];
                if j == i {
                    t[settle..].fill(r_step);
                }
                t
            })
            .collect();
        let trace = run(3 + i, tables)?;
        let q = &trace.logs[i].q[settle..];
        let rs = vec![r_step; record];
        let ds = vec![d0[i]; record];
        let spring = e.chain.joints[i].spring;
        let est = fit_step_response(i, &spring, q, &rs, &ds, e.grid.dt_s)
            .map_err(|source| RunError::Control { case: "identification".into(), source })?;
        tracing::debug!(
            joint = i,
            inertia = est.inertia_kg_m2,
            damping = est.damping_nms_per_rad,
            delta = delta[i],
            "identified"
        );
        out.push((
            JointModel {
                inertia_kg_m2: est.inertia_kg_m2,
                damping_nms_per_rad: est.damping_nms_per_rad,
                holding_torque_nm: delta[i],
                spring,
            },
            est,
        ));
    }
    Ok(out)
}

/// The simulator's own decoupled values at the start pose (from the model side: inverse dynamics
/// and inertia of the chain).
fn true_models(e: &Experiment) -> Result<Vec<JointModel>, RunError> {
    let model = build_model(&e.chain).map_err(sim_err("building the model"))?;
    let q0 = e.q0();
    let inertia = model.inertia_diagonal(&q0);
    let zeros = vec![0.0; e.dof()];
    let gravity = model.inverse_dynamics(&q0, &zeros, &zeros);
    Ok((0..e.dof())
        .map(|i| {
            let j = &e.chain.joints[i];
            let parallel = j.parallel_spring.map_or(0.0, |(k, rest)| k * (q0[i] - rest));
            JointModel {
                inertia_kg_m2: inertia[i],
                damping_nms_per_rad: j.damping_nms_per_rad,
                holding_torque_nm: gravity[i] + parallel,
                spring: j.spring,
            }
        })
        .collect())
}

fn design_all(e: &Experiment, models: &[JointModel], d: &[Vec<f64>], r: f64) -> Result<Vec<JointGains>, ControlError> {
    let settings = GainSettings { r, ..e.gains };
    (0..e.dof()).map(|i| design_joint(i, &models[i], &e.references[i], &d[i], e.grid.dt_s, &settings)).collect()
}

fn run_case(
    e: &Experiment,
    case_index: usize,
    case: &Case,
    progress: &dyn Progress,
    executor: &mut dyn TrialExecutor,
) -> Result<CaseResult, RunError> {
    let start = Instant::now();
    let n = e.dof();
    let d: Vec<Vec<f64>> = case.stiffness.iter().map(|p| p.value.clone()).collect();
    let d0: Vec<f64> = d.iter().map(|v| v[0]).collect();
    let truth = true_models(e)?;
    let (models, fits): (Vec<JointModel>, Vec<Option<StepEstimate>>) = match e.model {
        ModelSource::True => (truth.clone(), vec![None; n]),
        ModelSource::Identified => {
            identify(e, case_index, &d0, executor)?.into_iter().map(|(m, f)| (m, Some(f))).unzip()
        }
    };
    let (r, delta_budget) = match case.r {
        RChoice::Fixed(r) => (r, None),
        RChoice::Budget { nm_per_rad, definition } => {
            let (r, _) = smallest_r_for_delta(nm_per_rad, definition, |r| {
                let g = design_all(e, &models, &d, r)?;
                Ok(g.iter().map(|g| g.delta).fold(Delta::default(), Delta::max))
            })
            .map_err(|source| RunError::Control { case: case.name.clone(), source })?;
            progress.message(&format!(
                "case `{}`: delta budget {nm_per_rad} N·m/rad ({}) gives R = {r:.4}",
                case.name,
                definition.name()
            ));
            (r, Some(DeltaBudget { nm_per_rad, definition }))
        }
    };
    let gains =
        design_all(e, &models, &d, r).map_err(|source| RunError::Control { case: case.name.clone(), source })?;
    for (i, g) in gains.iter().enumerate() {
        if !g.checks.hold() {
            tracing::warn!(case = %case.name, joint = i, online = g.checks.online_max, offline = g.checks.offline_max, "convergence conditions (16)/(21) do not hold");
        }
    }
    let q0 = e.q0();
    let mut session = LearningSession::new(gains.iter().map(|g| g.r0.clone()).collect(), e.stop, e.guard);
    progress.case_started(&case.name, e.stop.max_iterations);
    let (mut es, mut e_joint, mut e_true, mut rms, mut rms_joint) =
        (Vec::new(), vec![Vec::new(); n], Vec::new(), Vec::new(), vec![Vec::new(); n]);
    let mut first_trial = None;
    let mut last_trial = TrialTrace::default();
    let mut limited = 0u64;
    let mut rt = (0u64, 0u64, 0.0_f64, 0.0_f64);
    let stop_reason = loop {
        let k = session.next_iteration();
        let _span = tracing::debug_span!("trial", case = %case.name, k).entered();
        let tables = session.tables().to_vec();
        let plan = TrialPlan {
            case: &case.name,
            case_index,
            kind: TrialKind::Learning,
            trial: k,
            episode: k as u64,
            tables: &tables,
            gains: &gains,
            references: &e.references,
            stiffness: &d,
            q0: &q0,
            dt_s: e.grid.dt_s,
        };
        let decision = match executor.run(&plan) {
            Ok(mut trace) => {
                trace.iteration = k;
                let per: Vec<f64> =
                    (0..n).map(|i| metrics::joint_error(&e.references[i].value, &trace.logs[i].q)).collect();
                let per_true: Vec<f64> =
                    (0..n).map(|i| metrics::joint_error(&e.references[i].value, &trace.q_true[i])).collect();
                let per_rms: Vec<f64> =
                    (0..n).map(|i| metrics::rms_feedback(&trace.logs[i].r, &trace.feedforward[i])).collect();
                let ek = metrics::total_error(&per);
                es.push(ek);
                e_true.push(metrics::total_error(&per_true));
                rms.push(metrics::rms_over_joints(&per_rms));
                for i in 0..n {
                    e_joint[i].push(per[i]);
                    rms_joint[i].push(per_rms[i]);
                }
                let next = (0..n)
                    .map(|i| {
                        next_table(
                            &tables[i],
                            &trace.logs[i],
                            &e.references[i],
                            &gains[i],
                            session.gain_scale(),
                            &e.learning,
                            e.grid.dt_s,
                        )
                    })
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|source| RunError::Control { case: case.name.clone(), source })?;
                progress.iteration(&case.name, k, ek);
                tracing::debug!(e = ek, rms = rms.last().copied().unwrap_or(0.0), "trial done");
                if first_trial.is_none() {
                    first_trial = Some(trace.clone());
                }
                limited += trace.clamped_ticks;
                rt = (
                    rt.0 + trace.late_commands,
                    rt.1 + trace.deadline_misses,
                    rt.2.max(trace.tick_lateness_p99_us),
                    rt.3.max(trace.tick_lateness_max_us),
                );
                last_trial = trace;
                session.record(ek, next)
            }
            Err(TrialError::Diverged(err)) => {
                es.push(f64::NAN);
                e_true.push(f64::NAN);
                rms.push(f64::NAN);
                for i in 0..n {
                    e_joint[i].push(f64::NAN);
                    rms_joint[i].push(f64::NAN);
                }
                progress.iteration(&case.name, k, f64::NAN);
                session.record_failure(err.to_string())
            }
            Err(TrialError::Fatal(message)) => {
                return Err(RunError::Trial { case: case.name.clone(), trial: k, message });
            }
        };
        match decision {
            TrialDecision::Converged => break StopReason::Threshold,
            TrialDecision::MaxIterations => break StopReason::MaxIterations,
            TrialDecision::Diverged => break StopReason::Diverged,
            TrialDecision::Continue | TrialDecision::RolledBack => {}
        }
    };
    let deltas: Vec<f64> = gains.iter().map(|g| g.delta.unloaded_nm_per_rad).collect();
    let deltas_loaded: Vec<f64> = gains.iter().map(|g| g.delta.loaded_max_nm_per_rad).collect();
    let joints = (0..n)
        .map(|i| JointReport {
            model: models[i],
            identification: fits[i],
            true_inertia_kg_m2: truth[i].inertia_kg_m2,
            true_damping_nms_per_rad: truth[i].damping_nms_per_rad,
            delta_nm_per_rad: deltas[i],
            delta_loaded_max_nm_per_rad: deltas_loaded[i],
            checks: gains[i].checks,
            inertia_ratio: models[i].inertia_kg_m2 / truth[i].inertia_kg_m2,
            offline_check_on_true_inertia: gains[i]
                .kd_off
                .iter()
                .zip(&gains[i].sigma)
                .map(|(kd, s)| (1.0 - kd * s / truth[i].inertia_kg_m2).abs())
                .fold(0.0, f64::max),
        })
        .collect();
    let result = CaseResult {
        name: case.name.clone(),
        r,
        delta_nm_per_rad: deltas.iter().copied().fold(0.0, f64::max),
        delta_per_joint_nm_per_rad: deltas,
        delta_loaded_max_nm_per_rad: deltas_loaded.iter().copied().fold(0.0, f64::max),
        delta_loaded_max_per_joint_nm_per_rad: deltas_loaded,
        delta_budget,
        joints,
        iterations: es.len(),
        converged: stop_reason == StopReason::Threshold
            || (stop_reason != StopReason::Diverged
                && plateaued(&es, 10, 0.05)
                && es.last().is_some_and(|last| *last <= 0.5 * es[0])),
        stop_reason,
        diverged: stop_reason == StopReason::Diverged,
        rolled_back: session.rollbacks().to_vec(),
        best_iteration: session.best().map_or(0, |(k, _)| k),
        deflection_limited_ticks: limited,
        late_commands: rt.0,
        deadline_misses: rt.1,
        tick_lateness_p99_us: rt.2,
        tick_lateness_max_us: rt.3,
        e: es,
        e_per_joint: e_joint,
        e_true,
        rms_feedback: rms,
        rms_feedback_per_joint: rms_joint,
        wall_time_s: start.elapsed().as_secs_f64(),
        first_trial: first_trial.unwrap_or_default(),
        last_trial,
        stiffness: d,
        references: e.references.clone(),
        final_tables: session.best_tables().to_vec(),
        gains,
    };
    progress.case_finished(&result);
    Ok(result)
}

/// `v` followed by `extra` copies of its last value (0 for an empty `v`): a table, gain or input
/// held at its final value past the end of the trial.
pub fn hold_last(v: &[f64], extra: usize) -> Vec<f64> {
    let mut out = v.to_vec();
    out.extend(std::iter::repeat_n(v.last().copied().unwrap_or(0.0), extra));
    out
}

/// A reference held at its final value for `extra` samples (at rest).
fn hold_profile(p: &SampledProfile, extra: usize) -> SampledProfile {
    let mut rate = p.rate.clone();
    rate.extend(std::iter::repeat_n(0.0, extra));
    let mut accel = p.accel.clone();
    accel.extend(std::iter::repeat_n(0.0, extra));
    SampledProfile { value: hold_last(&p.value, extra), rate, accel }
}

fn hold_gains(g: &JointGains, extra: usize) -> JointGains {
    JointGains {
        r0: hold_last(&g.r0, extra),
        sigma: hold_last(&g.sigma, extra),
        sigma_unloaded: hold_last(&g.sigma_unloaded, extra),
        kp_on: hold_last(&g.kp_on, extra),
        kd_on: hold_last(&g.kd_on, extra),
        kp_off: hold_last(&g.kp_off, extra),
        kd_off: hold_last(&g.kd_off, extra),
        checks: g.checks,
        delta: g.delta,
    }
}

/// One PII trial on the free trajectory (no bar) at the learning integration, with the first
/// case's stiffness inputs: its E, feedback RMS and deltas. A trial that blows up gives E = inf.
fn pii_free_run(e: &Experiment, cases: &[CaseResult], gains: PiiGains, scale: f64) -> Result<PiiFreeRun, RunError> {
    let n = e.dof();
    let mut rig = Rig::new(e, e.integration)?;
    let q0 = e.q0();
    let d: Vec<Vec<f64>> = match cases.first() {
        Some(c) => c.stiffness.clone(),
        None => vec![vec![0.0; e.grid.len]; n],
    };
    let mut controllers: Vec<Box<dyn JointController + '_>> =
        (0..n).map(|i| Box::new(PiiController::new(&e.references[i], e.grid.dt_s, gains)) as _).collect();
    let failed = PiiFreeRun {
        gains,
        scale,
        e_rad: f64::INFINITY,
        rms_feedback_rad: f64::INFINITY,
        delta_nm_per_rad: f64::NAN,
        delta_loaded_max_nm_per_rad: f64::NAN,
    };
    let trace = match run_trial(&mut rig, &mut controllers, &q0, &d, e.grid.len, false, 3_000_000) {
        Ok(trace) => trace,
        Err(SimError::Diverged { .. }) => return Ok(failed),
        Err(other) => return Err(RunError::Sim { stage: "PII on the free trajectory".into(), source: other }),
    };
    let per: Vec<f64> = (0..n).map(|i| metrics::joint_error(&e.references[i].value, &trace.logs[i].q)).collect();
    let rms: Vec<f64> = (0..n).map(|i| metrics::rms_feedback(&trace.logs[i].r, &trace.feedforward[i])).collect();
    let mut delta = Delta::default();
    for i in 0..n {
        let spring = &e.chain.joints[i].spring;
        let kp = vec![gains.kp; e.grid.len];
        let loaded: Vec<f64> =
            (0..e.grid.len).map(|j| spring.stiffness(trace.q_true[i][j] - trace.logs[i].r[j], d[i][j])).collect();
        let unloaded: Vec<f64> = d[i].iter().map(|&dj| spring.stiffness(0.0, dj)).collect();
        delta = delta.max(Delta::along(&kp, &loaded, &unloaded));
    }
    Ok(PiiFreeRun {
        gains,
        scale,
        e_rad: metrics::total_error(&per),
        rms_feedback_rad: metrics::rms_over_joints(&rms),
        delta_nm_per_rad: delta.unloaded_nm_per_rad,
        delta_loaded_max_nm_per_rad: delta.loaded_max_nm_per_rad,
    })
}

/// Tunes the PII baseline to track comparably to the learned controllers (the paper tunes it
/// "to achieve performance comparable to the proposed algorithm"): the gains are the paper's
/// (2, 2, 0.3) times one scale `s`; `s` runs over `2^(k/4)`, k = -8..=48 (0.25 to 4096), until
/// E on the free trajectory is at most `tracking_factor` times the best E of the best learned
/// case; then `s` is bisected on `log s` between that point and the one before (12 halvings,
/// 0.004 %) for the smallest scale that meets it. If no scale meets it, the scale of lowest E is
/// taken and `met` is false.
fn tune_pii(
    e: &Experiment,
    plan: crate::config::PiiPlan,
    cases: &[CaseResult],
    progress: &dyn Progress,
) -> Result<PiiReport, RunError> {
    let (reference_case, reference_e) = cases
        .iter()
        .filter_map(|c| c.e.get(c.best_iteration.checked_sub(1)?).map(|&ek| (c.name.clone(), ek)))
        .filter(|(_, ek)| ek.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or_else(|| ("none".into(), f64::NAN));
    let target = plan.tracking_factor * reference_e;
    let run_at = |s: f64| pii_free_run(e, cases, PiiGains::PAPER.scaled(s), s);
    let mut sweep = Vec::new();
    let mut met_at = None;
    let mut best: Option<PiiFreeRun> = None;
    for k in -8..=48 {
        let s = 2f64.powf(f64::from(k) / 4.0);
        let run = run_at(s)?;
        sweep.push((s, run.e_rad));
        if best.as_ref().is_none_or(|b| run.e_rad < b.e_rad) {
            best = Some(run.clone());
        }
        if run.e_rad <= target {
            met_at = Some((k, run));
            break;
        }
    }
    let tuned = match met_at {
        Some((-8, run)) => run,
        Some((k, run)) => {
            let (mut lo, mut hi) = ((f64::from(k) - 1.0) / 4.0, f64::from(k) / 4.0);
            let mut found = run;
            for _ in 0..12 {
                let mid = 0.5 * (lo + hi);
                let s = 2f64.powf(mid);
                let run = run_at(s)?;
                sweep.push((s, run.e_rad));
                if run.e_rad <= target {
                    hi = mid;
                    found = run;
                } else {
                    lo = mid;
                }
            }
            found
        }
        None => best.ok_or_else(|| RunError::Trial {
            case: "PII tuning".into(),
            trial: 0,
            message: "no PII trial ran".into(),
        })?,
    };
    let met = tuned.e_rad <= target;
    let paper = run_at(1.0)?;
    progress.message(&format!(
        "PII tuning: gains x{:.3} = ({:.3}, {:.3}, {:.3}) give E = {:.3e} rad on the free trajectory ({} {:.3e} = {} x {:.3e}, case {}); paper gains give E = {:.3e} rad",
        tuned.scale,
        tuned.gains.kp,
        tuned.gains.ki,
        tuned.gains.kii,
        tuned.e_rad,
        if met { "within the target" } else { "target NOT met:" },
        target,
        plan.tracking_factor,
        reference_e,
        reference_case,
        paper.e_rad
    ));
    Ok(PiiReport {
        procedure: format!(
            "gains (2, 2, 0.3) x s, s the smallest in [0.25, 4096] (log sweep 2^(k/4), then bisection) with E on the free trajectory <= {} x the best learned E",
            plan.tracking_factor
        ),
        tracking_factor: plan.tracking_factor,
        reference_case,
        reference_e_rad: reference_e,
        target_e_rad: target,
        met,
        tuned,
        paper,
        sweep,
    })
}

/// The impact phase: the bar is placed, one trial per learned controller (its best tables and
/// its gains) and one under the PII controller (28), each followed by the hold phase.
fn run_impact(
    e: &Experiment,
    im: &crate::config::Impact,
    cases: &[CaseResult],
    pii: Option<&PiiReport>,
    progress: &dyn Progress,
) -> Result<Vec<ImpactResult>, RunError> {
    let n = e.dof();
    let extra = im.hold_len;
    let len = e.grid.len + extra;
    let mut rig = Rig::new(e, im.integration)?;
    rig.robot().inner_mut().plant_mut().set_walls(vec![im.wall]).map_err(sim_err("impact: placing the bar"))?;
    let q0 = e.q0();
    let refs: Vec<SampledProfile> = e.references.iter().map(|p| hold_profile(p, extra)).collect();
    let mut out = Vec::new();
    for case in cases {
        let tables: Vec<Vec<f64>> = case.final_tables.iter().map(|t| hold_last(t, extra)).collect();
        let gains: Vec<JointGains> = case.gains.iter().map(|g| hold_gains(g, extra)).collect();
        let d: Vec<Vec<f64>> = case.stiffness.iter().map(|v| hold_last(v, extra)).collect();
        let plan = TrialPlan {
            case: &case.name,
            case_index: 0,
            kind: TrialKind::Learning,
            trial: 0,
            episode: 1_000_000,
            tables: &tables,
            gains: &gains,
            references: &refs,
            stiffness: &d,
            q0: &q0,
            dt_s: e.grid.dt_s,
        };
        let stage = format!("impact under `{}`", case.name);
        let (trace, force) =
            rig.agent_trial(&trial_start(&plan), trial_tables(&plan), true).map_err(|err| match err {
                TrialError::Diverged(source) => RunError::Sim { stage: stage.clone(), source },
                TrialError::Fatal(message) => RunError::Trial { case: stage.clone(), trial: 0, message },
            })?;
        out.push(impact_result(
            format!("learned {}", case.name),
            Some(case.r),
            force,
            e.grid.dt_s,
            (im.nominal_contact, e.grid.len),
            trace.clamped_ticks,
        ));
    }
    if let Some(pii) = pii {
        let d: Vec<Vec<f64>> = match cases.first() {
            Some(c) => c.stiffness.iter().map(|v| hold_last(v, extra)).collect(),
            None => vec![vec![0.0; len]; n],
        };
        let mut variants = vec![("PII (28), tuned".to_string(), pii.tuned.gains)];
        if im.pii.is_some_and(|p| p.paper_gains) {
            variants.push(("PII (28), paper gains".to_string(), pii.paper.gains));
        }
        for (k, (name, gains)) in variants.into_iter().enumerate() {
            let mut controllers: Vec<Box<dyn JointController + '_>> =
                (0..n).map(|i| Box::new(PiiController::new(&refs[i], e.grid.dt_s, gains)) as _).collect();
            let trace = run_trial(&mut rig, &mut controllers, &q0, &d, len, true, 2_000_000 + k as u64)
                .map_err(sim_err(format!("impact under {name}")))?;
            out.push(impact_result(
                name,
                None,
                trace.contact_force_n,
                e.grid.dt_s,
                (im.nominal_contact, e.grid.len),
                trace.clamped_ticks,
            ));
        }
    }
    for r in &out {
        progress.message(&format!(
            "impact, {}: peak {:.3} N, mean {:.3} N from t = {:.3} s to the end of the trial, {:.3} N over the hold",
            r.controller, r.peak_force_n, r.mean_force_n, r.window_start_s, r.hold_mean_force_n
        ));
    }
    Ok(out)
}

fn impact_result(
    controller: String,
    r: Option<f64>,
    force: Vec<f64>,
    dt: f64,
    window: (usize, usize),
    clamped: u64,
) -> ImpactResult {
    let in_contact = force.iter().filter(|f| **f > 0.0).count();
    let (start, end) = (window.0.min(force.len()), window.1.min(force.len()));
    let mean = |s: &[f64]| {
        if s.is_empty() {
            0.0
        } else {
            s.iter().sum::<f64>() / s.len() as f64
        }
    };
    ImpactResult {
        controller,
        r,
        peak_force_n: force[..end].iter().copied().fold(0.0, f64::max),
        hold_peak_force_n: force[end..].iter().copied().fold(0.0, f64::max),
        mean_force_n: mean(&force[start..end]),
        window_start_s: start as f64 * dt,
        hold_mean_force_n: mean(&force[end..]),
        final_force_n: force.last().copied().unwrap_or(0.0),
        contact_duration_s: in_contact as f64 * dt,
        first_contact_s: force.iter().position(|f| *f > 0.0).map(|j| j as f64 * dt),
        impulse_n_s: force.iter().sum::<f64>() * dt,
        deflection_limited_s: clamped as f64 * dt,
        force_n: force,
    }
}

/// Pieces of a run exposed for benchmarks: one trial of case 0 on the simulator, from the
/// designed gains (true model, no identification), returning E of that trial.
#[derive(Debug)]
pub struct TrialBench<'e> {
    e: &'e Experiment,
    rig_integration: Integration,
    gains: Vec<JointGains>,
    d: Vec<Vec<f64>>,
}

impl<'e> TrialBench<'e> {
    /// Designs case 0's gains with the simulator's own joint model.
    pub fn new(e: &'e Experiment) -> Result<Self, RunError> {
        let case = &e.cases[0];
        let models = true_models(e)?;
        let d: Vec<Vec<f64>> = case.stiffness.iter().map(|p| p.value.clone()).collect();
        let r = match case.r {
            RChoice::Fixed(r) => r,
            RChoice::Budget { .. } => 1.0,
        };
        let gains =
            design_all(e, &models, &d, r).map_err(|source| RunError::Control { case: case.name.clone(), source })?;
        Ok(Self { e, rig_integration: e.integration, gains, d })
    }

    /// Case 0's gains per joint (their `r0` is the initial table).
    pub fn gains(&self) -> &[JointGains] {
        &self.gains
    }

    /// Case 0's stiffness inputs per joint and sample, rad.
    pub fn stiffness(&self) -> &[Vec<f64>] {
        &self.d
    }

    /// Runs one trial on the initial tables `r^0`; returns E (26).
    pub fn trial(&self) -> Result<f64, RunError> {
        let e = self.e;
        let mut rig = Rig::new(e, self.rig_integration)?;
        let q0 = e.q0();
        let tables: Vec<Vec<f64>> = self.gains.iter().map(|g| g.r0.clone()).collect();
        let plan = TrialPlan {
            case: "bench",
            case_index: 0,
            kind: TrialKind::Learning,
            trial: 1,
            episode: 0,
            tables: &tables,
            gains: &self.gains,
            references: &e.references,
            stiffness: &self.d,
            q0: &q0,
            dt_s: e.grid.dt_s,
        };
        let (trace, _) = rig.agent_trial(&trial_start(&plan), trial_tables(&plan), false).map_err(|err| match err {
            TrialError::Diverged(source) => RunError::Sim { stage: "bench trial".into(), source },
            TrialError::Fatal(message) => RunError::Trial { case: "bench".into(), trial: 1, message },
        })?;
        let per: Vec<f64> =
            (0..e.dof()).map(|i| metrics::joint_error(&e.references[i].value, &trace.logs[i].q)).collect();
        Ok(metrics::total_error(&per))
    }
}
