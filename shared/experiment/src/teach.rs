//! The joint agents' load models for `teach` and `hold` ([`pliant_node::teach`]): per joint, the
//! fit of `g_hat(q_i) = c0 + c_sin sin q_i + c_cos cos q_i` to the robot model's static load
//! (gravity through the dynamics, plus a parallel spring) over poses the robot visits: every
//! sample of the task's references and a grid of +-[`POSE_SPREAD_RAD`] around the start pose
//! (poses where the model has no finite load, outside a Delta's workspace, are left out). On a
//! chain the other joints' angles vary over the poses, and their effect is averaged into each
//! joint's fit: its `fit_rms_nm` says by how much the model misses.

use crate::Experiment;
use pliant_node::teach::{HoldingModel, TeachSetup, FOLLOW_BAND_RAD};
use pliant_sim::build_model;

/// Half-width of the pose grid around the start pose, rad.
pub const POSE_SPREAD_RAD: f64 = 0.4;
/// Points per joint of the pose grid.
const GRID_POINTS: usize = 5;
/// At most this many reference samples enter the fit (evenly spaced).
const MAX_REFERENCE_POSES: usize = 2000;

/// Every joint's load model (see the module docs).
pub fn holding_models(e: &Experiment) -> Result<Vec<HoldingModel>, pliant_sim::SimError> {
    let model = build_model(&e.robot)?;
    let n = e.dof();
    let q0 = e.q0();
    let mut poses: Vec<Vec<f64>> = Vec::new();
    let len = e.references.first().map_or(0, |p| p.value.len());
    let stride = len.div_ceil(MAX_REFERENCE_POSES).max(1);
    for k in (0..len).step_by(stride) {
        poses.push(e.references.iter().map(|p| p.value[k]).collect());
    }
    let offsets: Vec<f64> = (0..GRID_POINTS)
        .map(|k| -POSE_SPREAD_RAD + 2.0 * POSE_SPREAD_RAD * k as f64 / (GRID_POINTS - 1) as f64)
        .collect();
    for index in 0..GRID_POINTS.pow(n as u32) {
        let mut rest = index;
        let pose: Vec<f64> = (0..n)
            .map(|i| {
                let o = offsets[rest % GRID_POINTS];
                rest /= GRID_POINTS;
                q0[i] + o
            })
            .collect();
        poses.push(pose);
    }
    let zeros = vec![0.0; n];
    let mut samples: Vec<Vec<(f64, f64)>> = vec![Vec::with_capacity(poses.len()); n];
    for q in &poses {
        let load = model.inverse_dynamics(q, &zeros, &zeros);
        if load.iter().any(|g| !g.is_finite()) {
            continue;
        }
        for i in 0..n {
            let parallel = e.robot.joints()[i].parallel_spring.map_or(0.0, |(k, rest)| k * (q[i] - rest));
            samples[i].push((q[i], load[i] + parallel));
        }
    }
    Ok(samples.iter().map(|s| HoldingModel::fit(s).unwrap_or_default()).collect())
}

/// Joint `joint`'s [`TeachSetup`]: its spring, its load model, the softest input `d = 0` and the
/// default play of the teach anchor.
pub fn teach_setup(e: &Experiment, joint: usize, holding: HoldingModel) -> TeachSetup {
    TeachSetup { spring: e.robot.joints()[joint].spring, holding, teach_d_rad: 0.0, follow_band_rad: FOLLOW_BAND_RAD }
}
