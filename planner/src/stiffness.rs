//! Stiffness schedules: piecewise-constant stiffness inputs `d` (rad, qbmove co-contraction)
//! joined by smooth transitions.
//!
//! Level `k` holds `d_k` until `until_s[k]`; around each boundary the schedule moves from one level
//! to the next along the quintic smoothstep `s(u) = 10u^3 - 15u^4 + 6u^5` over `blend_s` seconds
//! centred on the boundary, so `d`, `d'` and `d''` are continuous (the actuator's co-contraction
//! motors get a C2 command). The last level holds forever.

use pliant_model::{Grid, ProfilePoint, SampledProfile};

/// One level of a schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StiffnessLevel {
    /// The level holds until this time, s (ignored for the last level).
    pub until_s: f64,
    /// Stiffness input, rad.
    pub d_rad: f64,
}

/// Errors building a schedule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScheduleError {
    #[error("a stiffness schedule needs at least one level")]
    Empty,
    #[error("level {index}: d = {d} rad is outside [0, {max}] rad")]
    OutOfRange { index: usize, d: f64, max: f64 },
    #[error("level {index}: until_s = {until} s must be later than the previous boundary {previous} s plus the blend {blend} s")]
    Overlap { index: usize, until: f64, previous: f64, blend: f64 },
    #[error("blend_s = {0} s must be finite and >= 0")]
    BadBlend(f64),
}

/// A validated schedule.
#[derive(Debug, Clone, PartialEq)]
pub struct StiffnessSchedule {
    levels: Vec<StiffnessLevel>,
    blend_s: f64,
}

fn smoothstep(u: f64) -> (f64, f64, f64) {
    let u = u.clamp(0.0, 1.0);
    let (u2, u3) = (u * u, u * u * u);
    (
        10.0 * u3 - 15.0 * u3 * u + 6.0 * u3 * u2,
        30.0 * u2 - 60.0 * u3 + 30.0 * u2 * u2,
        60.0 * u - 180.0 * u2 + 120.0 * u3,
    )
}

impl StiffnessSchedule {
    /// Checks that levels lie in `[0, max_d_rad]` and that transitions (of `blend_s`) do not overlap.
    pub fn new(levels: Vec<StiffnessLevel>, blend_s: f64, max_d_rad: f64) -> Result<Self, ScheduleError> {
        if levels.is_empty() {
            return Err(ScheduleError::Empty);
        }
        if !(blend_s.is_finite() && blend_s >= 0.0) {
            return Err(ScheduleError::BadBlend(blend_s));
        }
        let mut previous = f64::NEG_INFINITY;
        for (index, l) in levels.iter().enumerate() {
            if !(l.d_rad >= 0.0 && l.d_rad <= max_d_rad) {
                return Err(ScheduleError::OutOfRange { index, d: l.d_rad, max: max_d_rad });
            }
            if index + 1 < levels.len() {
                if !(l.until_s.is_finite() && l.until_s - previous > blend_s) {
                    return Err(ScheduleError::Overlap { index, until: l.until_s, previous, blend: blend_s });
                }
                previous = l.until_s;
            }
        }
        Ok(Self { levels, blend_s })
    }

    /// `d(t)` and its derivatives. Transitions do not overlap, so at most one is active.
    pub fn eval(&self, t: f64) -> ProfilePoint {
        for w in self.levels.windows(2) {
            let (from, to) = (w[0], w[1]);
            let start = from.until_s - 0.5 * self.blend_s;
            if t < start || (self.blend_s == 0.0 && t < from.until_s) {
                return ProfilePoint { value: from.d_rad, rate: 0.0, accel: 0.0 };
            }
            if t < start + self.blend_s {
                let (s, ds, dds) = smoothstep((t - start) / self.blend_s);
                let jump = to.d_rad - from.d_rad;
                let (lo, hi) = (from.d_rad.min(to.d_rad), from.d_rad.max(to.d_rad));
                return ProfilePoint {
                    // Clamped: rounding near the ends must not leave [lo, hi] (d >= 0 matters).
                    value: (from.d_rad + jump * s).clamp(lo, hi),
                    rate: jump * ds / self.blend_s,
                    accel: jump * dds / (self.blend_s * self.blend_s),
                };
            }
        }
        let last = self.levels[self.levels.len() - 1];
        ProfilePoint { value: last.d_rad, rate: 0.0, accel: 0.0 }
    }

    /// Samples `d(t)` on a control grid.
    pub fn sample(&self, grid: &Grid) -> SampledProfile {
        SampledProfile::from_fn(grid, |t| self.eval(t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn stiff_soft_stiff() -> StiffnessSchedule {
        StiffnessSchedule::new(
            vec![
                StiffnessLevel { until_s: 1.0, d_rad: 0.44 },
                StiffnessLevel { until_s: 3.0, d_rad: 0.0 },
                StiffnessLevel { until_s: 0.0, d_rad: 0.44 },
            ],
            0.4,
            0.6,
        )
        .unwrap()
    }

    #[test]
    fn holds_levels_away_from_the_boundaries() {
        let s = stiff_soft_stiff();
        assert_eq!(s.eval(0.5).value, 0.44);
        assert_relative_eq!(s.eval(2.0).value, 0.0, epsilon = 1e-15);
        assert_relative_eq!(s.eval(5.0).value, 0.44, epsilon = 1e-15);
        // Half-way through the first transition, at the boundary itself.
        assert_relative_eq!(s.eval(1.0).value, 0.22, epsilon = 1e-12);
    }

    #[test]
    fn derivatives_are_consistent_and_continuous() {
        let s = stiff_soft_stiff();
        let h = 1e-6;
        for &t in &[0.85, 0.95, 1.0, 1.1, 2.9, 3.05] {
            let fd = (s.eval(t + h).value - s.eval(t - h).value) / (2.0 * h);
            assert_relative_eq!(fd, s.eval(t).rate, epsilon = 1e-6);
            let fdd = (s.eval(t + h).rate - s.eval(t - h).rate) / (2.0 * h);
            assert_relative_eq!(fdd, s.eval(t).accel, epsilon = 1e-4);
        }
        // Transitions start and end at rest (C2 joins).
        for &t in &[0.8, 1.2, 2.8, 3.2] {
            let p = s.eval(t);
            assert!(p.rate.abs() < 1e-9 && p.accel.abs() < 1e-6, "t = {t}: {p:?}");
        }
    }

    #[test]
    fn rejects_bad_schedules() {
        assert_eq!(StiffnessSchedule::new(vec![], 0.1, 0.6), Err(ScheduleError::Empty));
        let over = vec![StiffnessLevel { until_s: 1.0, d_rad: 0.7 }];
        assert!(matches!(StiffnessSchedule::new(over, 0.1, 0.6), Err(ScheduleError::OutOfRange { index: 0, .. })));
        let overlap = vec![
            StiffnessLevel { until_s: 1.0, d_rad: 0.1 },
            StiffnessLevel { until_s: 1.2, d_rad: 0.2 },
            StiffnessLevel { until_s: 0.0, d_rad: 0.3 },
        ];
        assert!(matches!(StiffnessSchedule::new(overlap, 0.3, 0.6), Err(ScheduleError::Overlap { index: 1, .. })));
    }

    proptest! {
        #[test]
        fn stays_between_neighbouring_levels(t in -1.0f64..6.0, a in 0.0f64..0.6, b in 0.0f64..0.6) {
            let s = StiffnessSchedule::new(
                vec![StiffnessLevel { until_s: 2.0, d_rad: a }, StiffnessLevel { until_s: 0.0, d_rad: b }],
                0.5,
                0.6,
            ).unwrap();
            let v = s.eval(t).value;
            prop_assert!(v >= a.min(b) - 1e-12 && v <= a.max(b) + 1e-12);
        }
    }
}
