//! Backward sweep of the time-varying Riccati equation (19) for the linearised joint (15):
//!
//! ```text
//! A(t) = [[0, 1], [-s(t)/I, -beta/I]],  B(t) = [0, s(t)/I]^T,   s = sigma(qhat - r^0, d)
//! S' = -S A - A^T S + S B R^-1 B^T S - Q,   S(t_f) = 0
//! ```
//!
//! integrated backward from `t_f = len * dt` with classical RK4, in substeps of each control
//! period short enough for the equation's local rate (`h L <= 0.5`, so a small `R` stays
//! stable); the coefficients between samples are linearly interpolated. Accuracy (tested): for
//! constant coefficients the sweep reaches the closed-form algebraic Riccati solution to better
//! than 1e-8 relative (R from 1e-6 to 5), and halving the step changes `S` by less than 1e-9 of
//! its peak on time-varying coefficients.

/// Symmetric 2x2 Riccati solution `[[s11, s12], [s12, s22]]` at one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sym2 {
    pub s11: f64,
    pub s12: f64,
    pub s22: f64,
}

/// Coefficients of (15) at one instant: `a = sigma / I`, `b = beta / I`, `c = sigma / I`
/// (so `A = [[0, 1], [-a, -b]]`, `B = [0, c]^T`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coefficients {
    pub a: f64,
    pub b: f64,
    pub c: f64,
}

/// Weights of the quadratic cost: `Q = diag(q1, q2)`, scalar `R`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weights {
    pub q1: f64,
    pub q2: f64,
    pub r: f64,
}

/// `dS/dt` from (19), evaluated for the symmetric entries.
#[inline]
fn rhs(s: Sym2, k: Coefficients, w: Weights) -> Sym2 {
    let g = k.c * k.c / w.r;
    Sym2 {
        s11: 2.0 * k.a * s.s12 + g * s.s12 * s.s12 - w.q1,
        s12: -(s.s11 - k.b * s.s12 - k.a * s.s22) + g * s.s12 * s.s22,
        s22: -2.0 * (s.s12 - k.b * s.s22) + g * s.s22 * s.s22 - w.q2,
    }
}

#[inline]
fn axpy(s: Sym2, h: f64, d: Sym2) -> Sym2 {
    Sym2 { s11: s.s11 + h * d.s11, s12: s.s12 + h * d.s12, s22: s.s22 + h * d.s22 }
}

fn lerp(a: Coefficients, b: Coefficients, t: f64) -> Coefficients {
    Coefficients { a: a.a + t * (b.a - a.a), b: a.b + t * (b.b - a.b), c: a.c + t * (b.c - a.c) }
}

/// Sweeps (19) backward. `coeffs[j]` holds the coefficients at `t_j = j dt`, `j < len`; beyond
/// the last sample they are held. Returns `S(t_j)` for every sample, or the index of the first
/// sample where the solution became non-finite.
pub fn sweep(coeffs: &[Coefficients], w: Weights, dt: f64) -> Result<Vec<Sym2>, usize> {
    let n = coeffs.len();
    let mut out = vec![Sym2::default(); n];
    if n == 0 {
        return Ok(out);
    }
    // Terminal condition at t_f = n dt, with the coefficients of the last sample held.
    let mut s = Sym2::default();
    let mut upper = coeffs[n - 1];
    // Step backward from t_{j+1} to t_j: in reversed time tau = t_f - t, dS/dtau = -dS/dt. Each
    // interval is split into substeps short enough for the local rate of the equation (stiff when
    // R is small), h * L <= 0.5 with L a bound on the Jacobian of (19).
    for j in (0..n).rev() {
        let lower = coeffs[j];
        let mut done = 0.0; // fraction of the interval covered, from its upper end
        while done < 1.0 {
            let at = lerp(upper, lower, done);
            let g = at.c * at.c / w.r;
            let rate = 2.0
                * (at.a.abs().sqrt() + at.b.abs() + 1.0 + g * (s.s12.abs() + s.s22.abs()) + (g * (w.q1 + w.q2)).sqrt());
            let frac = (0.5 / (rate * dt)).min(1.0 - done);
            let h = -frac * dt;
            let mid = lerp(upper, lower, done + 0.5 * frac);
            let end = lerp(upper, lower, done + frac);
            let k1 = rhs(s, at, w);
            let k2 = rhs(axpy(s, 0.5 * h, k1), mid, w);
            let k3 = rhs(axpy(s, 0.5 * h, k2), mid, w);
            let k4 = rhs(axpy(s, h, k3), end, w);
            s = Sym2 {
                s11: s.s11 + h / 6.0 * (k1.s11 + 2.0 * k2.s11 + 2.0 * k3.s11 + k4.s11),
                s12: s.s12 + h / 6.0 * (k1.s12 + 2.0 * k2.s12 + 2.0 * k3.s12 + k4.s12),
                s22: s.s22 + h / 6.0 * (k1.s22 + 2.0 * k2.s22 + 2.0 * k3.s22 + k4.s22),
            };
            done += frac;
            if done > 1.0 - 1e-12 {
                done = 1.0;
            }
        }
        if !(s.s11.is_finite() && s.s12.is_finite() && s.s22.is_finite()) {
            return Err(j);
        }
        out[j] = s;
        upper = lower;
    }
    Ok(out)
}

/// Closed-form stabilising solution of the algebraic Riccati equation (S' = 0) for constant
/// coefficients: the reference the sweep is tested against.
pub fn algebraic(k: Coefficients, w: Weights) -> Sym2 {
    let g = k.c * k.c / w.r;
    let s12 = (-k.a + (k.a * k.a + g * w.q1).sqrt()) / g;
    let s22 = (-k.b + (k.b * k.b + g * (w.q2 + 2.0 * s12)).sqrt()) / g;
    let s11 = k.b * s12 + k.a * s22 + g * s12 * s22;
    Sym2 { s11, s12, s22 }
}

/// The residual of (19) at `s` (zero for an exact steady state), entry-wise.
pub fn residual(s: Sym2, k: Coefficients, w: Weights) -> Sym2 {
    rhs(s, k, w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    const W: Weights = Weights { q1: 1.0, q2: 0.01, r: 1.0 };

    #[test]
    fn algebraic_solution_has_zero_residual() {
        for &(a, b) in &[(1000.0, 10.0), (300.0, 2.0), (5.0, 0.1)] {
            let k = Coefficients { a, b, c: a };
            let s = algebraic(k, W);
            let res = residual(s, k, W);
            let scale = s.s11.abs().max(1.0);
            assert!(res.s11.abs() < 1e-10 * scale && res.s12.abs() < 1e-10 * scale && res.s22.abs() < 1e-10 * scale);
        }
    }

    #[test]
    fn sweep_reaches_the_algebraic_solution() {
        // sigma/I = 1400 1/s^2 (a qbmove at d = 0 on a 5.7e-4 kg m^2 link), beta/I = 17 1/s.
        let k = Coefficients { a: 1400.0, b: 17.0, c: 1400.0 };
        for &r in &[1.0, 3.0, 5.0] {
            let w = Weights { r, ..W };
            let s = sweep(&vec![k; 5000], w, 1e-3).unwrap();
            let exact = algebraic(k, w);
            assert_relative_eq!(s[0].s11, exact.s11, max_relative = 1e-9);
            assert_relative_eq!(s[0].s12, exact.s12, max_relative = 1e-9);
            assert_relative_eq!(s[0].s22, exact.s22, max_relative = 1e-9);
            // The terminal condition holds at t_f and S grows backward from it.
            assert!(s[4999].s22 > 0.0 && s[4999].s22 < exact.s22);
        }
    }

    #[test]
    fn small_r_stays_stable() {
        let k = Coefficients { a: 350.0, b: 4.3, c: 350.0 };
        // The slowest closed-loop pole tends to -sqrt(q1/q2) = -10 1/s as R -> 0: 3 s is 30 time constants.
        for &r in &[1e-6, 1e-3] {
            let w = Weights { r, ..W };
            let s = sweep(&vec![k; 3000], w, 1e-3).unwrap();
            let exact = algebraic(k, w);
            assert_relative_eq!(s[0].s12, exact.s12, max_relative = 1e-8);
        }
    }

    #[test]
    fn halving_the_step_changes_little_on_time_varying_coefficients() {
        // Stiffness varying like a co-contraction profile, 2 s horizon.
        let coeff = |t: f64| {
            let a = 1400.0 * (1.0 + 0.5 * (3.0 * t).sin());
            Coefficients { a, b: 17.0, c: a }
        };
        let coarse: Vec<_> = (0..2000).map(|j| coeff(j as f64 * 1e-3)).collect();
        // The fine grid carries the same piecewise-linear coefficients (the sweep's own
        // interpolation), so the difference is the integration error alone.
        let fine: Vec<_> = (0..4000)
            .map(|j| if j % 2 == 0 { coarse[j / 2] } else { lerp(coarse[j / 2], coarse[(j / 2 + 1).min(1999)], 0.5) })
            .collect();
        let sc = sweep(&coarse, W, 1e-3).unwrap();
        let sf = sweep(&fine, W, 5e-4).unwrap();
        let max12 = sc.iter().map(|s| s.s12.abs()).fold(0.0, f64::max);
        let max22 = sc.iter().map(|s| s.s22.abs()).fold(0.0, f64::max);
        for j in 0..2000 {
            let (a, b) = (sc[j], sf[2 * j]);
            assert!((a.s12 - b.s12).abs() < 1e-9 * max12, "j = {j}: {} vs {}", a.s12, b.s12);
            assert!((a.s22 - b.s22).abs() < 1e-9 * max22, "j = {j}: {} vs {}", a.s22, b.s22);
        }
    }
}
