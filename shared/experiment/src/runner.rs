//! The in-process runner: identification, gain design, learning trials, impact phase. [`run`] and
//! [`run_with`] are the entry points.
//!
//! - `results`: what a run reports ([`RunResult`], [`CaseResult`], [`TrialTrace`], ...);
//! - `executor`: the plan of a trial and who runs it ([`TrialExecutor`], [`InProcess`]), the
//!   trial's wire form and trace, and the simulated rig;
//! - `identify`: step-response identification of the joints (paper Section IV);
//! - `learning`: a case's models, gain design and learning loop;
//! - `pii`: tuning of the PII baseline (28) on the free trajectory;
//! - `impact`: the impact phase against the bar;
//! - `bench`: one trial for benchmarks ([`TrialBench`]).

mod bench;
mod executor;
mod identify;
mod impact;
mod learning;
mod pii;
mod results;

pub use bench::TrialBench;
pub use executor::{
    diverged, trace_from_logs, trial_start, trial_tables, InProcess, TrialError, TrialExecutor, TrialKind, TrialPlan,
};
pub use impact::hold_last;
pub use learning::{encoder_floor, first_at_most};
pub use results::{
    e_change, plural, CaseResult, DeltaBudget, DeltaScene, ImpactResult, JointReport, ObstacleReport, PiiFreeRun,
    PiiReport, RealtimeStats, RefusedTrial, RunResult, StopReason, TrialTrace, WarmStartReport,
};

use crate::config::Experiment;
use pliant_control::ControlError;
use pliant_sim::SimError;
use std::time::Instant;

/// Errors of a run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("case `{case}`: {source}")]
    Control { case: String, source: ControlError },
    #[error("{stage}: {source}")]
    Sim { stage: String, source: SimError },
    /// A trial failed other than by diverging (see [`TrialError`]).
    #[error("case `{case}`, trial {trial}: {source}")]
    Trial { case: String, trial: usize, source: TrialError },
}

/// Progress reports, e.g. for a progress bar.
pub trait Progress {
    fn case_started(&self, _name: &str, _max_iterations: usize) {}
    fn iteration(&self, _name: &str, _k: usize, _e: f64) {}
    fn case_finished(&self, _result: &CaseResult) {}
    fn message(&self, _text: &str) {}
    /// A warm-started case's first tables were made (`joints`: per joint, how), and again after
    /// its first trial (which joints restarted cold).
    fn warm_start(&self, _name: &str, _joints: &[crate::transfer::JointWarmStart]) {}
}

/// No progress output.
#[derive(Debug, Clone, Copy, Default)]
pub struct Quiet;
impl Progress for Quiet {}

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
        let Some(model) = &e.warm_start else {
            cases.push(learning::run_case(e, index, case, progress, executor, None)?);
            continue;
        };
        // Warm start: the case is learned cold first (as `<name>.cold`), for the comparison
        // (unless `cold_baseline` is false).
        // Its trials are stored apart from the warm run's in a state folder (which names them by
        // case index): the cold run takes index `index + number of cases`.
        let cold = if e.cold_baseline {
            let cold_case = crate::config::Case { name: format!("{}.cold", case.name), ..case.clone() };
            Some(learning::run_case(e, index + e.cases.len(), &cold_case, progress, executor, None)?)
        } else {
            None
        };
        let mut warm = learning::run_case(e, index, case, progress, executor, Some(model))?;
        warm.warm_start = Some(results::WarmStartReport::new(model, cold.as_ref(), &warm));
        cases.push(warm);
    }
    let pii = match e.impact.as_ref().and_then(|im| im.pii) {
        Some(plan) => Some(pii::tune_pii(e, plan, &cases, progress)?),
        None => None,
    };
    let impact = match &e.impact {
        Some(im) => impact::run_impact(e, im, &cases, pii.as_ref(), progress)?,
        None => Vec::new(),
    };
    Ok(RunResult {
        name: e.name.clone(),
        config: e.source.display().to_string(),
        fingerprint: e.fingerprint(),
        cases,
        impact,
        pii,
        impact_ran_on: e.impact.as_ref().map(|_| "in-process simulator".into()),
        refused_trials: Vec::new(),
        wall_time_s: start.elapsed().as_secs_f64(),
        t_s: e.grid.times(),
        delta_scene: DeltaScene::of(e),
    })
}

fn sim_err(stage: impl Into<String>) -> impl FnOnce(SimError) -> RunError {
    let stage = stage.into();
    move |source| RunError::Sim { stage, source }
}
