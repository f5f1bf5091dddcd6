//! The learner node's run: a robot's plan asked of its planner service (a Delta task planned from
//! a demonstration), every trial of the experiment run over the fleet ([`FleetExecutor`]), each
//! completed trial kept in a state folder (replayed, not re-run, when the node restarts), the
//! trials logged to MCAP when asked, and the run's output folder written. `pliant learner` is
//! this, a zenoh session, a liveliness token, the node's stats and its status board.

use crate::actuators::ActuatorSpec;
use crate::actuators::AgentActuator;
use crate::error::{FleetError, Result};
use crate::learner::FleetExecutor;
use pliant_experiment::{run_with, Experiment, Progress, RunResult};
use pliant_msgs::Keys;
use pliant_report::checkpoint::StateOpen;
use pliant_report::{Logging, Persisting, RunLog, RunLogMeta, RunLogSummary};
use std::path::PathBuf;
use std::time::Duration;

/// How long the learner waits for the planner's answer (a long demonstration takes seconds).
pub const PLAN_TIMEOUT: Duration = Duration::from_secs(30);

/// Where a learner node writes.
#[derive(Debug, Clone)]
pub struct LearnerFiles {
    /// The run's output folder (summary.json, tables, figures), replaced atomically at the end.
    pub out: PathBuf,
    /// The state folder: every completed trial, and the fingerprint of what ran them.
    pub state: PathBuf,
    /// An MCAP run log of every trial (those replayed from the state folder too).
    pub log: Option<PathBuf>,
}

impl LearnerFiles {
    /// `out` with the state folder beside it (`<out>.state`) and no run log.
    pub fn beside(out: PathBuf) -> Self {
        let mut state = out.clone().into_os_string();
        state.push(".state");
        Self { out, state: PathBuf::from(state), log: None }
    }
}

/// What a learner node's run did.
#[derive(Debug)]
pub struct LearnerRun {
    /// The run's results, as written to the output folder.
    pub result: RunResult,
    /// The output folder written.
    pub written: PathBuf,
    /// Trials replayed from the state folder instead of run.
    pub replayed: usize,
    /// Stored trials found damaged (each kept as `<file>.damaged`, the trial run again), and why.
    pub damaged: Vec<(PathBuf, String)>,
    /// Trials that ended incomplete over the fleet and were run again.
    pub incomplete_trials: u64,
    /// Payloads the learner rejected.
    pub rejected: u64,
    /// The run log written, with what it holds.
    pub logged: Option<RunLogSummary>,
}

/// A plan the planner service answered, and how it compares with the config's own.
#[derive(Debug, Clone, PartialEq)]
pub struct ServicePlan {
    /// Plan samples.
    pub samples: u64,
    /// The inverse kinematics' rms residual over the whole plan, m (NaN if not reported).
    pub residual_rms_m: f64,
    /// The largest difference from the config's own plan, rad (0: identical).
    pub change_rad: f64,
}

/// Asks the robot's planner service for the task's plan and learns on its answer, when the task
/// is planned from a demonstration (`None` otherwise). The config's own plan checked the springs'
/// reach at load; the service runs the same planner, so the two agree unless the nodes differ in
/// version: a difference is logged.
pub async fn ask_the_planner(session: &zenoh::Session, keys: &Keys, e: &mut Experiment) -> Result<Option<ServicePlan>> {
    let Some(plan) = e.task_plan.as_ref() else { return Ok(None) };
    let (Some(demo), Some(settings), Some(delta)) = (&plan.demonstration, &plan.settings, e.robot.delta()) else {
        return Ok(None);
    };
    let request = pliant_planner::wire::request(demo, &delta.geometry, settings);
    crate::learner::wait_alive(session, &keys.planner_alive(), crate::learner::ACK_TIMEOUT).await?;
    let reply = crate::planner::request_plan(session, keys, &request, PLAN_TIMEOUT).await?;
    let invalid =
        |why: String| FleetError::Invalid { what: format!("the planner's reply on {}", keys.planner_plan()), why };
    let table = pliant_planner::wire::table(&reply).ok_or_else(|| invalid("has no 3-joint plan".into()))?;
    let change_rad = e.use_plan(&table).map_err(|why| invalid(format!("cannot be learned: {why}")))?;
    if change_rad > 1e-9 {
        tracing::warn!(change_rad, "the planner service's plan differs from the config's own");
    }
    Ok(Some(ServicePlan {
        samples: reply.len,
        residual_rms_m: reply.report.get("residual_full_rms_m").and_then(|v| v.as_f64()).unwrap_or(f64::NAN),
        change_rad,
    }))
}

/// A qbmove line's part of a fingerprint: its ids and settings, not its port (the same devices
/// on another port run the same trials).
fn qbmove_fingerprint(q: &pliant_qbmove::QbmoveSpec) -> String {
    let ids: Vec<String> = q.ids.iter().map(u8::to_string).collect();
    format!("qbmove ids={} {:?} {:?}", ids.join(","), q.max_speed_rad_per_s, q.activate_within_rad)
}

/// The state folder's fingerprint: the experiment's, and for devices their qbmove lines without
/// the port (`plant`: what the plant node drives; `joints`: without a plant node, each agent's
/// own device). The simulator's is the experiment's alone. A state folder written under another
/// fingerprint is not replayed.
pub fn state_fingerprint(e: &Experiment, plant: &ActuatorSpec, joints: &[AgentActuator]) -> String {
    match devices(plant, joints) {
        None => e.fingerprint(),
        Some(text) => format!("{}-{:016x}", e.fingerprint(), pliant_msgs::fnv1a64(text.as_bytes())),
    }
}

/// The devices a robot's trials run on, as text (`None`: the simulator).
fn devices(plant: &ActuatorSpec, joints: &[AgentActuator]) -> Option<String> {
    Some(match (plant, joints) {
        (ActuatorSpec::Sim, []) => return None,
        (ActuatorSpec::Qbmove(q), _) => qbmove_fingerprint(q),
        (_, joints) => {
            let lines: Vec<String> = joints
                .iter()
                .map(|a| match a {
                    AgentActuator::Plant => "plant".to_string(),
                    AgentActuator::Qbmove(q) => qbmove_fingerprint(q),
                })
                .collect();
            format!("agents: {}", lines.join("; "))
        }
    })
}

/// Where a robot's trials run, for the robot state's record of the runs it holds
/// (`pliant_experiment::transfer::run_key`).
pub fn run_plant(plant: &ActuatorSpec, joints: &[AgentActuator]) -> pliant_experiment::transfer::RunPlant {
    match devices(plant, joints) {
        None => pliant_experiment::transfer::RunPlant::Simulator,
        Some(text) => pliant_experiment::transfer::RunPlant::Devices(text),
    }
}

/// Runs every trial of `e` through `exec`, keeping them in `files.state` under `fingerprint`
/// (`opened` hears how the state folder was found before the first trial), logging them when
/// `files.log` is set, and writes the output folder. Blocking: call it outside the runtime that
/// `exec` was made with.
pub fn run_trials(
    exec: FleetExecutor,
    e: &Experiment,
    progress: &dyn Progress,
    files: &LearnerFiles,
    fingerprint: &str,
    opened: impl FnOnce(&StateOpen),
) -> Result<LearnerRun> {
    let report = |what: String| move |source| FleetError::Report { what, source };
    let (exec, state) = Persisting::open(exec, &files.state, fingerprint)
        .map_err(report(format!("state folder {}", files.state.display())))?;
    opened(&state);
    let (mut result, exec, logged) = match &files.log {
        None => {
            let mut exec = exec;
            (run_with(e, progress, &mut exec)?, exec, None)
        }
        Some(file) => {
            let run_log =
                RunLog::create(file, RunLogMeta::of(e)).map_err(report(format!("run log {}", file.display())))?;
            let mut logging = Logging::new(exec, run_log);
            let result = run_with(e, progress, &mut logging)?;
            let (exec, summary) = logging.finish();
            (result, exec, Some(summary.map_err(report(format!("run log {}", file.display())))?))
        }
    };
    if !result.impact.is_empty() {
        result.impact_ran_on = Some("the learner's own simulator, not the fleet".into());
    }
    let (replayed, damaged) = (exec.replayed, exec.damaged.clone());
    let fleet = exec.inner();
    result.refused_trials = fleet.refused.clone();
    let written = pliant_report::write_outputs(&result, &files.out)
        .map_err(report(format!("writing {}", files.out.display())))?;
    Ok(LearnerRun {
        result,
        written,
        replayed,
        damaged,
        incomplete_trials: fleet.incomplete_trials,
        rejected: fleet.rejected(),
        logged,
    })
}
