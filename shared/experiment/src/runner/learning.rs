//! The learning phase of a case: its joint models (identified or the simulator's own), the gain
//! design (R fixed or found from a delta budget), and the learning loop over trials.

use super::identify::identify;
use super::{
    sim_err, CaseResult, DeltaBudget, JointReport, ObstacleReport, Progress, RunError, StopReason, TrialError,
    TrialExecutor, TrialKind, TrialPlan, TrialTrace,
};
use crate::config::{Case, Experiment, ModelSource, RChoice};
use pliant_control::gains::{design_joint, smallest_r_for_delta, Delta, GainSettings, JointGains};
use pliant_control::ident::StepEstimate;
use pliant_control::session::{plateaued, LearningSession, TrialDecision};
use pliant_control::{
    contraction, inversion_check, metrics, next_table, ControlError, JointModel, JointPlan, OfflineLaw,
};
use pliant_sim::build_model;
use std::time::Instant;

/// The simulator's own decoupled values at the start pose (from the model side: inverse dynamics
/// and inertia of the chain).
pub(super) fn true_models(e: &Experiment) -> Result<Vec<JointModel>, RunError> {
    let model = build_model(&e.robot).map_err(sim_err("building the model"))?;
    let q0 = e.q0();
    let inertia = model.inertia_diagonal(&q0);
    let zeros = vec![0.0; e.dof()];
    let gravity = model.inverse_dynamics(&q0, &zeros, &zeros);
    Ok((0..e.dof())
        .map(|i| {
            let j = &e.robot.joints()[i];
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

/// Every joint's gains at weight `r` of (19), from `models` and the stiffness inputs `d` (rad).
pub(super) fn design_all(
    e: &Experiment,
    models: &[JointModel],
    d: &[Vec<f64>],
    r: f64,
) -> Result<Vec<JointGains>, ControlError> {
    let settings = GainSettings { r, ..e.gains };
    (0..e.dof()).map(|i| design_joint(i, &models[i], &e.references[i], &d[i], e.grid.dt_s, &settings)).collect()
}

/// Runs case `case_index` of `e`: its joint models, the gains (R fixed or found from the delta
/// budget), then learning trials run by `executor` until the stop rule or the guard ends them.
pub(super) fn run_case(
    e: &Experiment,
    case_index: usize,
    case: &Case,
    progress: &dyn Progress,
    executor: &mut dyn TrialExecutor,
    warm: Option<&crate::transfer::FeedforwardModel>,
) -> Result<CaseResult, RunError> {
    let start = Instant::now();
    let n = e.dof();
    let d: Vec<Vec<f64>> = case.stiffness.iter().map(|p| p.value.clone()).collect();
    let d0: Vec<f64> = d.iter().map(|v| v[0]).collect();
    let truth = true_models(e)?;
    let (models, fits): (Vec<JointModel>, Vec<Option<StepEstimate>>) = match e.model {
        ModelSource::True => (truth.clone(), vec![None; n]),
        ModelSource::Identified => {
            identify(e, &case.name, case_index, &d0, executor)?.into_iter().map(|(m, f)| (m, Some(f))).unzip()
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
    let mut gains =
        design_all(e, &models, &d, r).map_err(|source| RunError::Control { case: case.name.clone(), source })?;
    if let OfflineLaw::Inversion { gamma } = e.learning.law {
        // (21)'s analogue on the controller's own model: |1 - gamma I / I| (K_off is not used).
        for g in &mut gains {
            g.checks.offline_max = (1.0 - gamma).abs();
        }
    }
    for (i, g) in gains.iter().enumerate() {
        if !g.checks.hold() {
            tracing::warn!(case = %case.name, joint = i, online = g.checks.online_max, offline = g.checks.offline_max, "convergence conditions (16)/(21) do not hold");
        }
    }
    let q0 = e.q0();
    // The first tables: r^0 (11), or a feedforward model's prediction blended with it by how far
    // the task lies from the model's training (the gains, and so delta, are the same either way:
    // designed along r^0).
    let cold: Vec<Vec<f64>> = gains.iter().map(|g| g.r0.clone()).collect();
    let (initial, mut warm_joints) = match warm {
        None => (cold.clone(), Vec::new()),
        Some(m) => {
            let w =
                m.warm_start(e, &d, &cold).map_err(|source| RunError::Control { case: case.name.clone(), source })?;
            (w.tables, w.joints)
        }
    };
    let mut session = LearningSession::new(initial, e.stop, e.guard);
    progress.case_started(&case.name, e.stop.max_iterations);
    if !warm_joints.is_empty() {
        // Said once the case has started (a status board starts each case afresh).
        if let Some(weight) = warm_joints.first().map(|j| j.weight).filter(|w| *w < 1.0) {
            let figures: Vec<String> =
                warm_joints.iter().map(|j| format!("{:.3}", j.figure.unwrap_or(f64::NAN))).collect();
            progress.message(&format!(
                "case `{}`: the task lies outside the feedforward model's training (extrapolation figure per joint {}, trusted up to {}): its first tables are {:.0}% the model's, {:.0}% the cold start's",
                case.name,
                figures.join(", "),
                crate::transfer::EXTRAPOLATION_TRUSTED,
                100.0 * weight,
                100.0 * (1.0 - weight)
            ));
        }
        progress.warm_start(&case.name, &warm_joints);
    }
    let (mut es, mut e_joint, mut e_true, mut rms, mut rms_joint) =
        (Vec::new(), vec![Vec::new(); n], Vec::new(), Vec::new(), vec![Vec::new(); n]);
    let mut first_trial = None;
    let mut last_trial = TrialTrace::default();
    let mut limited = 0u64;
    let mut rt = (0u64, 0u64, 0.0_f64, 0.0_f64);
    let obstacle_names: Vec<String> =
        e.robot.delta().map(|d| d.obstacles.iter().map(|o| o.name.clone()).collect()).unwrap_or_default();
    let mut obstacle_peaks: Vec<Vec<f64>> = vec![Vec::new(); obstacle_names.len()];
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
                for (o, peaks) in obstacle_peaks.iter_mut().enumerate() {
                    peaks.push(
                        trace.obstacle_force_n.get(o).map_or(f64::NAN, |f| f.iter().copied().fold(0.0, f64::max)),
                    );
                }
                let mut next = (0..n)
                    .map(|i| {
                        next_table(
                            &tables[i],
                            &trace.logs[i],
                            &JointPlan { qhat: &e.references[i], gains: &gains[i], model: &models[i] },
                            session.gain_scale(),
                            &e.learning,
                            e.grid.dt_s,
                        )
                    })
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|source| RunError::Control { case: case.name.clone(), source })?;
                if let (Some(m), true) = (warm, k == 1) {
                    restart_worse_joints_cold(
                        e,
                        case,
                        m,
                        &trace,
                        &d,
                        &models,
                        &cold,
                        &mut warm_joints,
                        &mut next,
                        progress,
                    )?;
                    progress.warm_start(&case.name, &warm_joints);
                }
                progress.iteration(&case.name, k, ek);
                tracing::debug!(e = ek, rms = rms.last().copied().unwrap_or(0.0), "trial done");
                if first_trial.is_none() {
                    first_trial = Some(trace.clone());
                }
                limited += trace.clamped_ticks;
                rt = (
                    rt.0 + trace.realtime.map_or(0, |r| r.late_commands),
                    rt.1 + trace.realtime.map_or(0, |r| r.deadline_misses),
                    rt.2.max(trace.realtime.map_or(0.0, |r| r.tick_lateness_p99_us)),
                    rt.3.max(trace.realtime.map_or(0.0, |r| r.tick_lateness_max_us)),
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
                obstacle_peaks.iter_mut().for_each(|p| p.push(f64::NAN));
                progress.iteration(&case.name, k, f64::NAN);
                session.record_failure(err.to_string())
            }
            Err(other) => {
                return Err(RunError::Trial { case: case.name.clone(), trial: k, source: other });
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
            offline_check_on_true_inertia: match e.learning.law {
                OfflineLaw::Paper => gains[i]
                    .kd_off
                    .iter()
                    .zip(&gains[i].sigma)
                    .map(|(kd, s)| (1.0 - kd * s / truth[i].inertia_kg_m2).abs())
                    .fold(0.0, f64::max),
                OfflineLaw::Inversion { gamma } => {
                    inversion_check(gamma, models[i].inertia_kg_m2, truth[i].inertia_kg_m2)
                }
            },
            contraction_on_true_model: contraction(
                &JointPlan { qhat: &e.references[i], gains: &gains[i], model: &models[i] },
                &truth[i],
                &e.learning,
                1.0,
                e.grid.dt_s,
            ),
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
        learning_law: e.learning.law.name(),
        encoder_floor_rad: encoder_floor(e),
        iterations_to_2x_floor: encoder_floor(e).and_then(|f| first_at_most(&es, 2.0 * f)),
        warm_start: None,
        warm_joints,
        deflection_limited_ticks: limited,
        late_commands: rt.0,
        deadline_misses: rt.1,
        tick_lateness_p99_us: rt.2,
        tick_lateness_max_us: rt.3,
        obstacles: (!obstacle_names.is_empty()).then(|| ObstacleReport::new(obstacle_names, obstacle_peaks)),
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

/// After a warm-started case's first trial: each joint whose first table's load explained the
/// torque its spring supplied worse than the cold model's (`I q'' + beta q' + Delta`) is restarted
/// from the cold start `cold` at trial 2; the residuals go into `warm_joints`.
#[allow(clippy::too_many_arguments)]
fn restart_worse_joints_cold(
    e: &Experiment,
    case: &Case,
    model: &crate::transfer::FeedforwardModel,
    trace: &TrialTrace,
    d: &[Vec<f64>],
    models: &[JointModel],
    cold: &[Vec<f64>],
    warm_joints: &mut [crate::transfer::JointWarmStart],
    next: &mut [Vec<f64>],
    progress: &dyn Progress,
) -> Result<(), RunError> {
    let weights: Vec<f64> = warm_joints.iter().map(|j| j.weight).collect();
    let cold_load = |i: usize, _q: f64, qd: f64, qdd: f64| models[i].load_nm(qd, qdd);
    let residuals = model
        .first_trial_residuals(e, trace, d, &weights, cold_load)
        .map_err(|source| RunError::Control { case: case.name.clone(), source })?;
    for (j, (warm, cold_rms)) in warm_joints.iter_mut().zip(residuals.unwrap_or_default()) {
        j.trial1_residual_warm_nm = Some(warm);
        j.trial1_residual_cold_nm = Some(cold_rms);
        if j.weight > 0.0 && warm > crate::transfer::RESTART_MARGIN * cold_rms {
            j.restarted_cold = true;
            next[j.joint] = cold[j.joint].clone();
            progress.message(&format!(
                "case `{}`: joint {}: the warm start explained trial 1's spring torque worse than the cold model ({warm:.3e} vs {cold_rms:.3e} N·m rms): the joint restarts from the cold start at trial 2",
                case.name, j.joint
            ));
        }
    }
    Ok(())
}

/// The E a perfect tracker shows through `e`'s encoders (see [`CaseResult::encoder_floor_rad`]).
pub fn encoder_floor(e: &Experiment) -> Option<f64> {
    let bits = e.sensors.encoder_bits;
    (bits > 0).then(|| 2.0 * std::f64::consts::PI / f64::from(bits).exp2() / 4.0)
}

/// The first iteration (1-based) whose E is at most `target`.
pub fn first_at_most(es: &[f64], target: f64) -> Option<usize> {
    es.iter().position(|e| *e <= target).map(|k| k + 1)
}
