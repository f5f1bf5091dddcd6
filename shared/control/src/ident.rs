//! Identification as in the paper's Section IV: each joint's `I_i` and `beta_i` from a step
//! response, and `Delta_i` as the holding torque at the start pose.
//!
//! The joint starts at rest; at `t = 0` its motor reference steps. The joint is modelled as
//! `I q'' + beta q' + c = -tau(q - r, d)`, `c` a constant load (gravity near the pose, springs the
//! model does not know, friction while the joint swings one way). Fitting it directly would need
//! `q''` of a quantised signal, so the equation is integrated twice from rest (`q'(0) = 0`):
//!
//! `I (q(t) - q(0)) + beta integral_0^t (q - q(0)) + c t^2 / 2 = -integral_0^t integral_0^s tau`
//!
//! which is linear in `(I, beta, c)` and uses measured positions only; it is solved by least
//! squares over the samples until the joint first sticks (20 ms without moving by a centred
//! difference over +-5 samples), or over the whole record when that window is shorter
//! than 100 samples or gives no positive inertia (a joint that sticks within its first
//! swing): once Coulomb friction holds the link against the spring the model
//! no longer describes it, and fitting the whole record made a lightly damped link with 20 mN m
//! of friction come out 1.6x too heavy, enough to break condition (21) on the real joint.
//! (A Coulomb term `f_c sgn q'` and a load stiffness `k (q - q0)` were tried as extra regressors:
//! over a few swings the first is collinear with `c`, the second with the inertia term.)

use crate::ControlError;
use nalgebra::{SMatrix, SVector};
use pliant_model::Spring;
use serde::Serialize;

const P: usize = 3;

/// Result of a step-response fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepEstimate {
    pub inertia_kg_m2: f64,
    pub damping_nms_per_rad: f64,
    /// Constant load torque absorbed by the fit (load at the pose, and friction during the first
    /// swing), N·m.
    pub load_torque_nm: f64,
    /// RMS of the fit residual in the twice-integrated equation, N·m·s².
    pub residual_rms: f64,
    /// Samples used by the fit (from the step until the joint first sticks).
    pub samples_used: usize,
}

/// Fits the model above to a step response sampled every `dt_s` from the step instant, with `q`
/// the measured position, `r` the applied motor reference and `d` the stiffness input.
pub fn fit_step_response<S: Spring + ?Sized>(
    joint: usize,
    spring: &S,
    q: &[f64],
    r: &[f64],
    d: &[f64],
    dt_s: f64,
) -> Result<StepEstimate, ControlError> {
    let n = q.len();
    if r.len() != n || d.len() != n {
        return Err(ControlError::LengthMismatch { what: "step response r/d", got: r.len().min(d.len()), expected: n });
    }
    if n < 50 {
        return Err(ControlError::Identification { joint, reason: format!("only {n} samples (at least 50 needed)") });
    }
    // Direction of motion from a centred difference; zero below a small speed.
    let half = 5usize;
    let min_step = q.windows(2).map(|w| (w[1] - w[0]).abs()).filter(|v| *v > 0.0).fold(f64::INFINITY, f64::min);
    let deadband = if min_step.is_finite() { min_step / (2.0 * half as f64 * dt_s) } else { 0.0 };
    let sgn: Vec<f64> = (0..n)
        .map(|j| {
            let (a, b) = (j.saturating_sub(half), (j + half).min(n - 1));
            let v = (q[b] - q[a]) / ((b - a).max(1) as f64 * dt_s);
            if v.abs() <= deadband {
                0.0
            } else {
                v.signum()
            }
        })
        .collect();
    // Fit only while the joint moves: once it sticks (friction holding it against the spring,
    // 20 ms without motion after it started), static friction is not `f_c sgn(q')`.
    let started = sgn.iter().position(|v| *v != 0.0).unwrap_or(0);
    let mut still = 0;
    let mut end = n;
    for j in started..n {
        if sgn[j] == 0.0 {
            still += 1;
            if still >= 20 {
                end = j + 1 - still;
                break;
            }
        } else {
            still = 0;
        }
    }
    // A window shorter than 100 samples (too little of a swing to tell inertia from damping) or
    // one that gives no positive inertia falls back to the whole record.
    if end >= 100 {
        if let Ok(est) = fit_window(joint, spring, &q[..end], &r[..end], &d[..end], dt_s) {
            return Ok(est);
        }
    }
    fit_window(joint, spring, q, r, d, dt_s)
}

/// Least squares over one window (see the module docs).
fn fit_window<S: Spring + ?Sized>(
    joint: usize,
    spring: &S,
    q: &[f64],
    r: &[f64],
    d: &[f64],
    dt_s: f64,
) -> Result<StepEstimate, ControlError> {
    let n = q.len();
    let q0 = q[0];
    // Running integrals by the trapezoidal rule.
    let (mut int_tau, mut int2_tau, mut int_q) = (0.0, 0.0, 0.0);
    let mut prev_tau = spring.torque(q[0] - r[0], d[0]);
    let (mut prev_int_tau, mut prev_dq) = (0.0, 0.0);
    let mut ata = SMatrix::<f64, P, P>::zeros();
    let mut atb = SVector::<f64, P>::zeros();
    let mut rows = Vec::with_capacity(n);
    for j in 1..n {
        let tau = spring.torque(q[j] - r[j], d[j]);
        int_tau += 0.5 * dt_s * (tau + prev_tau);
        int2_tau += 0.5 * dt_s * (int_tau + prev_int_tau);
        let dq = q[j] - q0;
        int_q += 0.5 * dt_s * (dq + prev_dq);
        let t = j as f64 * dt_s;
        let phi = SVector::<f64, P>::from([dq, int_q, 0.5 * t * t]);
        let y = -int2_tau;
        ata += phi * phi.transpose();
        atb += phi * y;
        rows.push((phi, y));
        prev_tau = tau;
        prev_int_tau = int_tau;
        prev_dq = dq;
    }
    // Scale columns so the normal equations are well conditioned; a regressor that is zero (no
    // friction reversal seen, say) is dropped by pinning its coefficient to 0.
    let mut scale = SVector::<f64, P>::zeros();
    for i in 0..P {
        scale[i] = ata[(i, i)].sqrt();
    }
    if !(scale[0].is_finite() && scale[0] > 0.0) {
        return Err(ControlError::Identification { joint, reason: "the joint did not move after the step".into() });
    }
    let mut scaled = ata;
    let mut rhs = atb;
    for i in 0..P {
        let si = if scale[i] > 0.0 { scale[i] } else { 1.0 };
        for k in 0..P {
            let sk = if scale[k] > 0.0 { scale[k] } else { 1.0 };
            scaled[(i, k)] /= si * sk;
        }
        rhs[i] /= si;
        if scale[i] == 0.0 {
            scaled[(i, i)] = 1.0;
            rhs[i] = 0.0;
        }
    }
    let mut sol = scaled
        .cholesky()
        .ok_or_else(|| ControlError::Identification { joint, reason: "singular regression (step too small?)".into() })?
        .solve(&rhs);
    for i in 0..P {
        sol[i] /= if scale[i] > 0.0 { scale[i] } else { 1.0 };
    }
    let (inertia, damping, load) = (sol[0], sol[1], sol[2]);
    if !(inertia.is_finite() && inertia > 0.0) {
        return Err(ControlError::Identification {
            joint,
            reason: format!("estimated inertia {inertia:e} kg m^2 is not positive"),
        });
    }
    let residual_rms =
        (rows.iter().map(|(phi, y)| (phi.dot(&sol) - y).powi(2)).sum::<f64>() / rows.len() as f64).sqrt();
    Ok(StepEstimate {
        inertia_kg_m2: inertia,
        // A slightly negative damping estimate (friction-dominated joints) is clamped to zero.
        damping_nms_per_rad: damping.max(0.0),
        load_torque_nm: load,
        residual_rms,
        samples_used: n,
    })
}

/// `Delta_i` of (11) from the joint at rest at `q_rest` under reference `r_hold`: the transmission
/// then supplies `tau = -Delta`.
pub fn holding_torque<S: Spring + ?Sized>(spring: &S, q_rest: f64, r_hold: f64, d: f64) -> f64 {
    -spring.torque(q_rest - r_hold, d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use pliant_model::QbmoveSpring;

    /// Simulates `I q'' = -beta q' - tau(q - r) - c` with RK4 at 0.1 ms, sampled at 1 ms.
    fn simulate(i: f64, beta: f64, c: f64, r_step: f64, quantum: f64) -> (Vec<f64>, Vec<f64>) {
        simulate_with_friction(i, beta, c, 0.0, r_step, quantum)
    }

    fn simulate_with_friction(i: f64, beta: f64, c: f64, fc: f64, r_step: f64, quantum: f64) -> (Vec<f64>, Vec<f64>) {
        let s = QbmoveSpring::default();
        // Start at rest: tau(q0 - r0) = -c with r0 = 0.
        let x0 = s.deflection_for_torque(-c, 0.0).unwrap();
        let (mut q, mut v) = (x0, 0.0);
        let f = |q: f64, v: f64| (-beta * v - fc * (v / 0.01).tanh() - s.torque(q - r_step, 0.0) - c) / i;
        let mut qs = Vec::new();
        let h = 1e-4;
        for _ in 0..1500 {
            qs.push(if quantum > 0.0 { (q / quantum).round() * quantum } else { q });
            for _ in 0..10 {
                let (k1q, k1v) = (v, f(q, v));
                let (k2q, k2v) = (v + 0.5 * h * k1v, f(q + 0.5 * h * k1q, v + 0.5 * h * k1v));
                let (k3q, k3v) = (v + 0.5 * h * k2v, f(q + 0.5 * h * k2q, v + 0.5 * h * k2v));
                let (k4q, k4v) = (v + h * k3v, f(q + h * k3q, v + h * k3v));
                q += h / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
                v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
            }
        }
        let n = qs.len();
        (qs, vec![r_step; n])
    }

    #[test]
    fn recovers_inertia_and_damping_without_quantisation() {
        let s = QbmoveSpring::default();
        let (q, r) = simulate(2.3e-3, 0.01, 0.02, 0.1, 0.0);
        let d = vec![0.0; q.len()];
        let est = fit_step_response(0, &s, &q, &r, &d, 1e-3).unwrap();
        assert_relative_eq!(est.inertia_kg_m2, 2.3e-3, max_relative = 1e-3);
        assert_relative_eq!(est.damping_nms_per_rad, 0.01, max_relative = 1e-2);
        assert_relative_eq!(est.load_torque_nm, 0.02, max_relative = 1e-2);
    }

    #[test]
    fn stays_close_with_12_bit_encoders() {
        let s = QbmoveSpring::default();
        let (q, r) = simulate(2.3e-3, 0.01, 0.0, 0.1, std::f64::consts::TAU / 4096.0);
        let d = vec![0.0; q.len()];
        let est = fit_step_response(0, &s, &q, &r, &d, 1e-3).unwrap();
        assert_relative_eq!(est.inertia_kg_m2, 2.3e-3, max_relative = 0.05);
        assert_relative_eq!(est.damping_nms_per_rad, 0.01, max_relative = 0.3);
    }

    #[test]
    fn coulomb_friction_does_not_inflate_the_inertia() {
        // Experiment 1's joint: Coulomb friction of 20 mN m against a 0.1 rad step.
        let s = QbmoveSpring::default();
        let (q, r) = simulate_with_friction(2.35e-3, 0.01, 0.0, 0.02, 0.1, std::f64::consts::TAU / 4096.0);
        let d = vec![0.0; q.len()];
        let est = fit_step_response(0, &s, &q, &r, &d, 1e-3).unwrap();
        assert_relative_eq!(est.inertia_kg_m2, 2.35e-3, max_relative = 0.05);
        assert_relative_eq!(est.damping_nms_per_rad, 0.01, max_relative = 0.3);
    }

    #[test]
    fn a_joint_that_does_not_move_is_an_error() {
        let s = QbmoveSpring::default();
        let q = vec![0.0; 100];
        let err = fit_step_response(4, &s, &q, &q, &q, 1e-3).unwrap_err();
        assert!(err.to_string().contains("joint 4"), "{err}");
    }

    #[test]
    fn holding_torque_sign() {
        let s = QbmoveSpring::default();
        // Link held 0.05 rad below its motor: the spring pushes up, so the load pushes down (> 0).
        assert!(holding_torque(&s, -0.05, 0.0, 0.0) > 0.0);
    }
}
