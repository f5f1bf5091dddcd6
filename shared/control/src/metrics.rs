//! Per-trial metrics.
//!
//! Error metric (26): `E(k) = sum_i integral_0^tf |qhat_i - q_i^k| dt / (N t_f)` (rad), computed
//! on the control grid as the mean of `|qhat_i - q_i|` over samples and joints, and per joint
//! `E_i(k)`. The RMS of the feedback action `r - r_ff` (rad) shows how much the robot relies on
//! feedback; it should fall as the feedforward is learned.

/// `E_i` of one joint: mean absolute tracking error over the trial, rad.
pub fn joint_error(qhat: &[f64], q: &[f64]) -> f64 {
    let n = qhat.len().min(q.len());
    if n == 0 {
        return 0.0;
    }
    qhat.iter().zip(q).map(|(a, b)| (a - b).abs()).sum::<f64>() / n as f64
}

/// `E` of (26) from the per-joint values.
pub fn total_error(per_joint: &[f64]) -> f64 {
    if per_joint.is_empty() {
        return 0.0;
    }
    per_joint.iter().sum::<f64>() / per_joint.len() as f64
}

/// RMS of the feedback action `r - r_ff` of one joint over the trial, rad.
pub fn rms_feedback(r: &[f64], r_ff: &[f64]) -> f64 {
    let n = r.len().min(r_ff.len());
    if n == 0 {
        return 0.0;
    }
    (r.iter().zip(r_ff).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / n as f64).sqrt()
}

/// RMS over joints of per-joint RMS values (the RMS over all samples of all joints).
pub fn rms_over_joints(per_joint: &[f64]) -> f64 {
    if per_joint.is_empty() {
        return 0.0;
    }
    (per_joint.iter().map(|v| v * v).sum::<f64>() / per_joint.len() as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn metrics_match_hand_values() {
        assert_relative_eq!(joint_error(&[0.0, 1.0, 2.0], &[0.1, 0.8, 2.0]), 0.1, epsilon = 1e-15);
        assert_relative_eq!(total_error(&[0.1, 0.3]), 0.2);
        assert_relative_eq!(rms_feedback(&[1.0, -1.0], &[0.0, 0.0]), 1.0);
        assert_relative_eq!(rms_over_joints(&[3.0, 4.0]), (12.5f64).sqrt());
    }
}
