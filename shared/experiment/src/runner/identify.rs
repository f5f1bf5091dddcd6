//! Identification of every joint's model (paper Section IV) from open-loop trials: the holding
//! torque `Delta_i` from the resting deflection, then `I_i`, `beta_i` from a step response.

use super::{RunError, TrialError, TrialExecutor, TrialKind, TrialPlan, TrialTrace};
use crate::config::Experiment;
use pliant_control::gains::JointGains;
use pliant_control::ident::{fit_step_response, holding_torque, StepEstimate};
use pliant_control::{ControlError, JointModel};
use pliant_model::{SampledProfile, Spring};

/// Identifies every joint (paper Section IV) with open-loop trials run by `executor` (the
/// simulator in process, the plant and agents in a fleet): `Delta_i` from the resting deflection
/// at the start pose (two hold trials: the second with the reference corrected so the rest pose is
/// near `q0`), then `I_i`, `beta_i` from a step of joint i's reference after a hold, the others
/// held (one trial per joint). Trials are numbered 1, 2, then 3 + i, and carry the case's name
/// (`case`) with the identification phase: (case, phase, trial) names each trial of a run once.
pub(super) fn identify(
    e: &Experiment,
    case: &str,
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
            case,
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
            other => RunError::Trial { case: case.into(), trial, source: other },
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
            delta[i] = holding_torque(&e.robot.joints()[i].spring, avg, r_hold[i], d0[i]);
        }
        for i in 0..n {
            let spring = &e.robot.joints()[i].spring;
            let x = spring.deflection_for_torque(-delta[i], d0[i]).map_err(|source| RunError::Control {
                case: case.into(),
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
        let spring = e.robot.joints()[i].spring;
        let est = fit_step_response(i, &spring, q, &rs, &ds, e.grid.dt_s)
            .map_err(|source| RunError::Control { case: case.into(), source })?;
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
