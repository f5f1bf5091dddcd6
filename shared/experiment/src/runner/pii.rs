//! The PII baseline (28): its tuning to track comparably to the learned controllers (docs/method.md,
//! "PII tuning") and its figures on the free trajectory.

use super::executor::{run_trial, Rig};
use super::{CaseResult, PiiFreeRun, PiiReport, Progress, RunError};
use crate::config::{Experiment, PiiPlan};
use pliant_control::gains::Delta;
use pliant_control::law::{JointController, PiiController, PiiGains};
use pliant_control::metrics;
use pliant_model::Spring;
use pliant_sim::SimError;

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
        let spring = &e.robot.joints()[i].spring;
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
pub(super) fn tune_pii(
    e: &Experiment,
    plan: PiiPlan,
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
        None => match best {
            Some(best) => best,
            None => unreachable!("the sweep runs at least one scale"),
        },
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
