//! Identification as in the paper's Section IV: each joint's `I_i` and `beta_i` from a step
//! response, and `Delta_i` as the holding torque at the start pose.
//!
//! The joint starts at rest; at `t = 0` its motor reference steps. Fitting
//! `I q'' + beta q' + c = -tau(q - r, d)` directly would need `q''` of a quantised signal, so the
//! equation is integrated twice from rest (`q'(0) = 0`):
//!
//! `I (q(t) - q(0)) + beta integral_0^t (q - q(0)) + c t^2 / 2 = -integral_0^t integral_0^s tau`
//!
//! which is linear in `(I, beta, c)` and uses measured positions only; it is solved by least
//! squares over all samples. `c` absorbs the constant part of the load (gravity near the pose).

use crate::ControlError;
use nalgebra::{Matrix3, Vector3};
use pliant_model::Spring;
use serde::Serialize;

/// Result of a step-response fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepEstimate {
    pub inertia_kg_m2: f64,
    pub damping_nms_per_rad: f64,
    /// Constant load torque absorbed by the fit, N·m.
    pub load_torque_nm: f64,
    /// RMS of the fit residual in the twice-integrated equation, N·m·s².
    pub residual_rms: f64,
}

/// Fits `(I, beta, c)` to a step response sampled every `dt_s` from the step instant, with `q`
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
        return Err(ControlError::LengthMismatch {
            what: "step response r/d",
            got: r.len().min(d.len()),
            expected: n,
        });
    }
    if n < 10 {
        return Err(ControlError::Identification {
            joint,
            reason: format!("only {n} samples"),
        });
    }
    let q0 = q[0];
    // Running integrals by the trapezoidal rule.
    let (mut int_tau, mut int2_tau, mut int_q) = (0.0, 0.0, 0.0);
    let mut prev_tau = spring.torque(q[0] - r[0], d[0]);
    let mut prev_int_tau = 0.0;
    let mut prev_dq = 0.0;
    let mut ata = Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    let mut rows = Vec::with_capacity(n);
    for j in 1..n {
        let tau = spring.torque(q[j] - r[j], d[j]);
        int_tau += 0.5 * dt_s * (tau + prev_tau);
        int2_tau += 0.5 * dt_s * (int_tau + prev_int_tau);
        let dq = q[j] - q0;
        int_q += 0.5 * dt_s * (dq + prev_dq);
        let t = j as f64 * dt_s;
        let phi = Vector3::new(dq, int_q, 0.5 * t * t);
        let y = -int2_tau;
        ata += phi * phi.transpose();
        atb += phi * y;
        rows.push((phi, y));
        prev_tau = tau;
        prev_int_tau = int_tau;
        prev_dq = dq;
    }
    // Scale columns so the normal equations are well conditioned.
    let scale = Vector3::new(ata[(0, 0)].sqrt(), ata[(1, 1)].sqrt(), ata[(2, 2)].sqrt());
    if scale.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(ControlError::Identification {
            joint,
            reason: "the joint did not move after the step".into(),
        });
    }
    let mut scaled = ata;
    for i in 0..3 {
        for k in 0..3 {
            scaled[(i, k)] /= scale[i] * scale[k];
        }
    }
    let rhs = atb.component_div(&scale);
    let sol = scaled
        .cholesky()
        .ok_or_else(|| ControlError::Identification {
            joint,
            reason: "singular regression (step too small?)".into(),
        })?
        .solve(&rhs)
        .component_div(&scale);
    let (inertia, damping, load) = (sol[0], sol[1], sol[2]);
    if !(inertia.is_finite() && inertia > 0.0) {
        return Err(ControlError::Identification {
            joint,
            reason: format!("estimated inertia {inertia:e} kg m^2 is not positive"),
        });
    }
    let residual_rms = (rows
        .iter()
        .map(|(phi, y)| (phi.dot(&sol) - y).powi(2))
        .sum::<f64>()
        / rows.len() as f64)
        .sqrt();
    Ok(StepEstimate {
        inertia_kg_m2: inertia,
        // A slightly negative damping estimate (friction-dominated joints) is clamped to zero.
        damping_nms_per_rad: damping.max(0.0),
        load_torque_nm: load,
        residual_rms,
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
        let s = QbmoveSpring::default();
        // Start at rest: tau(q0 - r0) = -c with r0 = 0.
        let x0 = s.deflection_for_torque(-c, 0.0).unwrap();
        let (mut q, mut v) = (x0, 0.0);
        let f = |q: f64, v: f64| (-beta * v - s.torque(q - r_step, 0.0) - c) / i;
        let mut qs = Vec::new();
        let h = 1e-4;
        for _ in 0..1500 {
            qs.push(if quantum > 0.0 {
                (q / quantum).round() * quantum
            } else {
                q
            });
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
    fn recovers_inertia_and_damping_exactly_without_quantisation() {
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
