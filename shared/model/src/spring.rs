//! Elastic transmissions: torque `tau(x, d)` and stiffness `sigma(x, d) = d tau / d x`.
//!
//! Sign convention (the paper's eq. 3-4): the deflection is `x = q - r` (link minus motor reference,
//! rad) and the transmission acts on the link with `-tau(x, d)`, so raising `r` pulls the link up.
//! Every model here is strictly increasing in `x` (`sigma > 0`), which makes the inverse
//! [`Spring::deflection_for_torque`] unique.

use serde::{Deserialize, Serialize};
use std::fmt::Debug;

/// Errors of the spring models.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpringError {
    /// The requested torque is not finite.
    #[error("cannot invert the spring for a non-finite torque ({torque_nm} N·m)")]
    NonFiniteTorque { torque_nm: f64 },
    /// The inverse did not converge (it should not happen for a strictly increasing model).
    #[error("spring inverse did not converge for torque {torque_nm} N·m at d = {d} (last x = {x} rad)")]
    NoConvergence { torque_nm: f64, d: f64, x: f64 },
    /// A parameter is out of its domain.
    #[error("invalid spring parameter `{field}` = {value}: {expected}")]
    InvalidParameter { field: &'static str, value: f64, expected: &'static str },
}

/// An elastic transmission seen from the link.
pub trait Spring: Debug + Send + Sync {
    /// Elastic torque `tau(x, d)` in N·m for deflection `x = q - r` (rad) and stiffness input `d`.
    fn torque(&self, x: f64, d: f64) -> f64;

    /// Stiffness `sigma(x, d) = d tau / d x` in N·m/rad; strictly positive.
    fn stiffness(&self, x: f64, d: f64) -> f64;

    /// Torque and stiffness together (models may share work between the two).
    fn torque_and_stiffness(&self, x: f64, d: f64) -> (f64, f64) {
        (self.torque(x, d), self.stiffness(x, d))
    }

    /// Largest admissible deflection |x| (rad), e.g. the mechanical range of the actuator.
    fn max_deflection(&self) -> f64;

    /// The deflection `x` with `tau(x, d) = torque_nm`: safeguarded Newton on a bracket that is
    /// grown until it holds the root, falling back to bisection whenever a Newton step leaves it.
    /// Converges to |dx| < 1e-14 rad or |residual| < 1e-14 N·m. The result is not clipped to
    /// [`Spring::max_deflection`]; callers decide what an out-of-range deflection means.
    fn deflection_for_torque(&self, torque_nm: f64, d: f64) -> Result<f64, SpringError> {
        invert_monotone(self, torque_nm, d)
    }
}

fn invert_monotone<S: Spring + ?Sized>(s: &S, target: f64, d: f64) -> Result<f64, SpringError> {
    if !target.is_finite() {
        return Err(SpringError::NonFiniteTorque { torque_nm: target });
    }
    // Bracket [lo, hi] with tau(lo) <= target <= tau(hi).
    let mut lo = -0.1_f64;
    let mut hi = 0.1_f64;
    let mut grow = 0;
    while s.torque(lo, d) > target {
        lo *= 2.0;
        grow += 1;
        if grow > 60 {
            return Err(SpringError::NoConvergence { torque_nm: target, d, x: lo });
        }
    }
    while s.torque(hi, d) < target {
        hi *= 2.0;
        grow += 1;
        if grow > 60 {
            return Err(SpringError::NoConvergence { torque_nm: target, d, x: hi });
        }
    }
    // Start from the linearisation at zero deflection, clamped into the bracket.
    let (t0, k0) = s.torque_and_stiffness(0.0, d);
    let mut x = ((target - t0) / k0).clamp(lo, hi);
    for _ in 0..200 {
        let (tau, sigma) = s.torque_and_stiffness(x, d);
        let f = tau - target;
        if f.abs() < 1e-14 {
            return Ok(x);
        }
        if f > 0.0 {
            hi = x;
        } else {
            lo = x;
        }
        let newton = x - f / sigma;
        let next = if newton > lo && newton < hi && sigma > 0.0 { newton } else { 0.5 * (lo + hi) };
        if (next - x).abs() < 1e-14 || hi - lo < 1e-15 {
            return Ok(next);
        }
        x = next;
    }
    Err(SpringError::NoConvergence { torque_nm: target, d, x })
}

/// The qbmove transmission (the paper's eq. 25): two antagonistic nonlinear springs,
/// `tau(x, d) = 2 k cosh(a d) sinh(a x) + m x`, motor positions `theta_1,2 = r ± d`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QbmoveSpring {
    /// Shape constant `a`, 1/rad.
    #[serde(default = "QbmoveSpring::default_a")]
    pub a_per_rad: f64,
    /// Torque constant `k`, N·m.
    #[serde(default = "QbmoveSpring::default_k")]
    pub k_nm: f64,
    /// Linear parallel stiffness `m`, N·m/rad.
    #[serde(default = "QbmoveSpring::default_m")]
    pub m_nm_per_rad: f64,
    /// Mechanical deflection range |x|, rad.
    #[serde(default = "QbmoveSpring::default_max_deflection")]
    pub max_deflection_rad: f64,
}

impl QbmoveSpring {
    fn default_a() -> f64 {
        6.7328
    }
    fn default_k() -> f64 {
        0.0222
    }
    fn default_m() -> f64 {
        0.5
    }
    fn default_max_deflection() -> f64 {
        0.6
    }

    /// Checks that the parameters give a strictly increasing spring.
    pub fn validate(&self) -> Result<(), SpringError> {
        let positive =
            [("a_per_rad", self.a_per_rad), ("k_nm", self.k_nm), ("max_deflection_rad", self.max_deflection_rad)];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(SpringError::InvalidParameter { field, value, expected: "a finite value > 0" });
            }
        }
        if !(self.m_nm_per_rad.is_finite() && self.m_nm_per_rad >= 0.0) {
            return Err(SpringError::InvalidParameter {
                field: "m_nm_per_rad",
                value: self.m_nm_per_rad,
                expected: "a finite value >= 0",
            });
        }
        Ok(())
    }

    /// The two motor positions `(theta_1, theta_2) = (r + d, r - d)` of the antagonistic pair, rad.
    pub fn motor_positions(r: f64, d: f64) -> (f64, f64) {
        (r + d, r - d)
    }
}

impl Default for QbmoveSpring {
    fn default() -> Self {
        Self {
            a_per_rad: Self::default_a(),
            k_nm: Self::default_k(),
            m_nm_per_rad: Self::default_m(),
            max_deflection_rad: Self::default_max_deflection(),
        }
    }
}

impl Spring for QbmoveSpring {
    #[inline]
    fn torque(&self, x: f64, d: f64) -> f64 {
        2.0 * self.k_nm * (self.a_per_rad * d).cosh() * (self.a_per_rad * x).sinh() + self.m_nm_per_rad * x
    }

    #[inline]
    fn stiffness(&self, x: f64, d: f64) -> f64 {
        2.0 * self.a_per_rad * self.k_nm * (self.a_per_rad * d).cosh() * (self.a_per_rad * x).cosh() + self.m_nm_per_rad
    }

    #[inline]
    fn torque_and_stiffness(&self, x: f64, d: f64) -> (f64, f64) {
        // One exponential each for x and d instead of four hyperbolic functions.
        let ex = (self.a_per_rad * x).exp();
        let ed = (self.a_per_rad * d).exp();
        let cosh_d = 0.5 * (ed + 1.0 / ed);
        let inv_ex = 1.0 / ex;
        let sinh_x = 0.5 * (ex - inv_ex);
        let cosh_x = 0.5 * (ex + inv_ex);
        let c = 2.0 * self.k_nm * cosh_d;
        (c * sinh_x + self.m_nm_per_rad * x, c * self.a_per_rad * cosh_x + self.m_nm_per_rad)
    }

    fn max_deflection(&self) -> f64 {
        self.max_deflection_rad
    }
}

/// A series-elastic actuator: `tau = K x`, independent of `d`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinearSpring {
    /// Stiffness `K`, N·m/rad.
    pub stiffness_nm_per_rad: f64,
    /// Mechanical deflection range |x|, rad.
    #[serde(default = "LinearSpring::default_max_deflection")]
    pub max_deflection_rad: f64,
}

impl LinearSpring {
    fn default_max_deflection() -> f64 {
        0.6
    }

    /// Checks `K > 0` and a positive range.
    pub fn validate(&self) -> Result<(), SpringError> {
        for (field, value) in
            [("stiffness_nm_per_rad", self.stiffness_nm_per_rad), ("max_deflection_rad", self.max_deflection_rad)]
        {
            if !(value.is_finite() && value > 0.0) {
                return Err(SpringError::InvalidParameter { field, value, expected: "a finite value > 0" });
            }
        }
        Ok(())
    }
}

impl Spring for LinearSpring {
    #[inline]
    fn torque(&self, x: f64, _d: f64) -> f64 {
        self.stiffness_nm_per_rad * x
    }
    #[inline]
    fn stiffness(&self, _x: f64, _d: f64) -> f64 {
        self.stiffness_nm_per_rad
    }
    fn max_deflection(&self) -> f64 {
        self.max_deflection_rad
    }
    fn deflection_for_torque(&self, torque_nm: f64, _d: f64) -> Result<f64, SpringError> {
        if !torque_nm.is_finite() {
            return Err(SpringError::NonFiniteTorque { torque_nm });
        }
        Ok(torque_nm / self.stiffness_nm_per_rad)
    }
}

/// The spring models a config can name (TOML `spring = { model = "qbmove" }`). Implements
/// [`Spring`] by static dispatch so the simulator's inner loop inlines it; user models can
/// implement [`Spring`] directly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum SpringModel {
    Qbmove(QbmoveSpring),
    Linear(LinearSpring),
}

impl Default for SpringModel {
    fn default() -> Self {
        Self::Qbmove(QbmoveSpring::default())
    }
}

impl SpringModel {
    /// Checks the model's parameters.
    pub fn validate(&self) -> Result<(), SpringError> {
        match self {
            Self::Qbmove(s) => s.validate(),
            Self::Linear(s) => s.validate(),
        }
    }
}

impl Spring for SpringModel {
    #[inline]
    fn torque(&self, x: f64, d: f64) -> f64 {
        match self {
            Self::Qbmove(s) => s.torque(x, d),
            Self::Linear(s) => s.torque(x, d),
        }
    }
    #[inline]
    fn stiffness(&self, x: f64, d: f64) -> f64 {
        match self {
            Self::Qbmove(s) => s.stiffness(x, d),
            Self::Linear(s) => s.stiffness(x, d),
        }
    }
    #[inline]
    fn torque_and_stiffness(&self, x: f64, d: f64) -> (f64, f64) {
        match self {
            Self::Qbmove(s) => s.torque_and_stiffness(x, d),
            Self::Linear(s) => s.torque_and_stiffness(x, d),
        }
    }
    fn max_deflection(&self) -> f64 {
        match self {
            Self::Qbmove(s) => s.max_deflection(),
            Self::Linear(s) => s.max_deflection(),
        }
    }
    fn deflection_for_torque(&self, torque_nm: f64, d: f64) -> Result<f64, SpringError> {
        match self {
            Self::Qbmove(s) => s.deflection_for_torque(torque_nm, d),
            Self::Linear(s) => s.deflection_for_torque(torque_nm, d),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    #[test]
    fn qbmove_matches_closed_form_at_known_points() {
        let s = QbmoveSpring::default();
        // tau(0, d) = 0; sigma(0, 0) = 2 a k + m.
        assert_eq!(s.torque(0.0, 0.3), 0.0);
        assert_relative_eq!(s.stiffness(0.0, 0.0), 2.0 * 6.7328 * 0.0222 + 0.5, max_relative = 1e-15);
        // A hand-evaluated point: x = 0.1, d = 0.2.
        let expected = 2.0 * 0.0222 * (6.7328_f64 * 0.2).cosh() * (0.67328_f64).sinh() + 0.05;
        assert_relative_eq!(s.torque(0.1, 0.2), expected, max_relative = 1e-15);
    }

    #[test]
    fn combined_evaluation_matches_separate_ones() {
        let s = QbmoveSpring::default();
        for &(x, d) in &[(0.0, 0.0), (0.31, 0.17), (-0.5, 0.44), (0.59, 0.6)] {
            let (t, k) = s.torque_and_stiffness(x, d);
            assert_relative_eq!(t, s.torque(x, d), max_relative = 1e-13, epsilon = 1e-15);
            assert_relative_eq!(k, s.stiffness(x, d), max_relative = 1e-13);
        }
    }

    #[test]
    fn stiffness_is_the_derivative_of_torque() {
        let s = QbmoveSpring::default();
        let h = 1e-6;
        for &(x, d) in &[(0.0, 0.0), (0.2, 0.1), (-0.4, 0.44)] {
            let fd = (s.torque(x + h, d) - s.torque(x - h, d)) / (2.0 * h);
            assert_relative_eq!(fd, s.stiffness(x, d), max_relative = 1e-8);
        }
    }

    #[test]
    fn rejects_bad_parameters() {
        let s = QbmoveSpring { k_nm: -1.0, ..Default::default() };
        assert!(matches!(s.validate(), Err(SpringError::InvalidParameter { field: "k_nm", .. })));
        assert!(LinearSpring { stiffness_nm_per_rad: 0.0, max_deflection_rad: 0.5 }.validate().is_err());
        assert!(QbmoveSpring::default().deflection_for_torque(f64::NAN, 0.0).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn qbmove_is_strictly_increasing(x in -0.6f64..0.6, dx in 1e-6f64..0.2, d in 0.0f64..0.6) {
            let s = QbmoveSpring::default();
            prop_assert!(s.torque(x + dx, d) > s.torque(x, d));
            prop_assert!(s.stiffness(x, d) > 0.0);
        }

        #[test]
        fn qbmove_inverse_round_trips(x in -0.6f64..0.6, d in 0.0f64..0.6) {
            let s = QbmoveSpring::default();
            let tau = s.torque(x, d);
            let back = s.deflection_for_torque(tau, d).unwrap();
            prop_assert!((back - x).abs() < 1e-12, "x = {x}, back = {back}");
        }

        #[test]
        fn inverse_of_large_torques_is_bracketed(tau in -500.0f64..500.0, d in 0.0f64..0.6) {
            let s = SpringModel::default();
            let x = s.deflection_for_torque(tau, d).unwrap();
            prop_assert!((s.torque(x, d) - tau).abs() <= 1e-12 * tau.abs().max(1.0));
        }

        #[test]
        fn linear_inverse_round_trips(x in -0.6f64..0.6, k in 0.1f64..100.0) {
            let s = SpringModel::Linear(LinearSpring { stiffness_nm_per_rad: k, max_deflection_rad: 0.6 });
            let back = s.deflection_for_torque(s.torque(x, 0.0), 0.0).unwrap();
            prop_assert!((back - x).abs() < 1e-12);
        }
    }
}
