//! The impact phase: a rigid bar is placed and one trial is run under each learned controller and
//! under the PII baseline (28), each followed by a hold phase; its contact forces are reported.

use super::executor::{run_trial, Rig};
use super::{
    sim_err, trial_start, trial_tables, CaseResult, ImpactResult, PiiReport, Progress, RunError, TrialError, TrialKind,
    TrialPlan,
};
use crate::config::{Experiment, Impact};
use pliant_control::gains::JointGains;
use pliant_control::law::{JointController, PiiController};
use pliant_model::SampledProfile;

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

/// The impact phase: the bar is placed, one trial per learned controller (its best tables and
/// its gains) and one under the PII controller (28), each followed by the hold phase.
pub(super) fn run_impact(
    e: &Experiment,
    im: &Impact,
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
            // Trials are 1-based (trial 0 is a plant's free run between trials).
            trial: 1,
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
                other => RunError::Trial { case: stage.clone(), trial: 1, source: other },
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
