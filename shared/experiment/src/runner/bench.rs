//! Pieces of a run exposed for benchmarks ([`TrialBench`]): one learning trial of case 0 from the
//! designed gains.

use super::executor::Rig;
use super::learning::{design_all, true_models};
use super::{trial_start, trial_tables, RunError, TrialError, TrialKind, TrialPlan};
use crate::config::{Experiment, RChoice};
use pliant_control::gains::JointGains;
use pliant_control::metrics;
use pliant_sim::Integration;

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
            other => RunError::Trial { case: "bench".into(), trial: 1, source: other },
        })?;
        let per: Vec<f64> =
            (0..e.dof()).map(|i| metrics::joint_error(&e.references[i].value, &trace.logs[i].q)).collect();
        Ok(metrics::total_error(&per))
    }
}
