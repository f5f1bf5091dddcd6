//! Obstacles in 3-D as smooth contact fields on a probe sphere (a Delta robot's tool).
//!
//! Each obstacle is a solid given by its signed distance `s(p)` (m; negative inside): a
//! [`Shape::Column`] is a vertical cylinder standing on the floor up to `top_z_m`, a
//! [`Shape::Block`] an axis-aligned box. The probe is a sphere of radius `rho` centred at `p`;
//! its penetration is `delta = rho - s(p)` and, while `delta > 0`, the obstacle pushes it along the
//! outward normal `n = grad s` with the Hunt-Crossley force `F = k delta^1.5 (1 + c delta')`,
//! `delta' = -n . v`, clamped at zero so an obstacle never pulls. Outside the solid, `s` is the
//! Euclidean distance, whose gradient is continuous: the force is C1 in the probe's position at
//! first touch and continuous everywhere the probe can reach without passing through the solid.
//!
//! Frame: the Delta's base frame (z up, the platform below the base at z < 0), metres.

use crate::SimError;

/// The solid of an obstacle, base frame, m.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum Shape {
    /// A vertical cylinder of radius `radius_m` about the vertical line through `centre_m` (x, y),
    /// from the floor (unbounded below) up to its flat top at `top_z_m`.
    Column { centre_m: [f64; 2], radius_m: f64, top_z_m: f64 },
    /// The axis-aligned box `min_m <= p <= max_m`.
    Block { min_m: [f64; 3], max_m: [f64; 3] },
}

/// One obstacle: a named solid and its contact law.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Obstacle {
    /// Shown in reports ("O1 left column").
    pub name: String,
    pub shape: Shape,
    /// Hunt-Crossley stiffness `k`, N/m^1.5.
    pub stiffness_n_per_m1_5: f64,
    /// Hunt-Crossley damping `c`, s/m.
    pub damping_s_per_m: f64,
}

impl Shape {
    /// The signed distance `s(p)` (m, negative inside) and its gradient, the outward unit normal.
    pub fn distance(&self, p: [f64; 3]) -> (f64, [f64; 3]) {
        match *self {
            Shape::Column { centre_m, radius_m, top_z_m } => {
                let (dx, dy) = (p[0] - centre_m[0], p[1] - centre_m[1]);
                let rho = dx.hypot(dy);
                // Radial unit (any horizontal direction on the axis itself).
                let radial = if rho > 1e-15 { [dx / rho, dy / rho] } else { [1.0, 0.0] };
                let (d_side, d_top) = (rho - radius_m, p[2] - top_z_m);
                if d_side <= 0.0 && d_top <= 0.0 {
                    // Inside: the nearer of the side and the top.
                    if d_side > d_top {
                        (d_side, [radial[0], radial[1], 0.0])
                    } else {
                        (d_top, [0.0, 0.0, 1.0])
                    }
                } else {
                    let (a, b) = (d_side.max(0.0), d_top.max(0.0));
                    let s = a.hypot(b);
                    (s, [a / s * radial[0], a / s * radial[1], b / s])
                }
            }
            Shape::Block { min_m, max_m } => {
                // Per axis, the signed distance to the nearer face pair.
                let mut q = [0.0; 3];
                let mut sign = [0.0; 3];
                for k in 0..3 {
                    let (centre, half) = (0.5 * (min_m[k] + max_m[k]), 0.5 * (max_m[k] - min_m[k]));
                    let off = p[k] - centre;
                    q[k] = off.abs() - half;
                    sign[k] = if off >= 0.0 { 1.0 } else { -1.0 };
                }
                let outside = [q[0].max(0.0), q[1].max(0.0), q[2].max(0.0)];
                let s_out = (outside[0] * outside[0] + outside[1] * outside[1] + outside[2] * outside[2]).sqrt();
                if s_out > 0.0 {
                    (s_out, [sign[0] * outside[0] / s_out, sign[1] * outside[1] / s_out, sign[2] * outside[2] / s_out])
                } else {
                    // Inside: the axis of the nearest face.
                    let k = (0..3).fold(0, |best, k| if q[k] > q[best] { k } else { best });
                    let mut n = [0.0; 3];
                    n[k] = sign[k];
                    (q[k], n)
                }
            }
        }
    }

    fn validate(&self) -> Result<(), &'static str> {
        match *self {
            Shape::Column { centre_m, radius_m, top_z_m } => {
                if !(radius_m > 0.0
                    && radius_m.is_finite()
                    && top_z_m.is_finite()
                    && centre_m.iter().all(|x| x.is_finite()))
                {
                    return Err("a column needs a finite centre and top and a radius > 0");
                }
            }
            Shape::Block { min_m, max_m } => {
                if !(0..3).all(|k| min_m[k].is_finite() && max_m[k].is_finite() && min_m[k] < max_m[k]) {
                    return Err("a block needs finite corners with min_m < max_m on every axis");
                }
            }
        }
        Ok(())
    }
}

/// The contact of a probe with one obstacle, base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Normal force magnitude, N (0 out of contact).
    pub force_n: f64,
    /// Outward unit normal; the force on the probe is `force_n * normal`.
    pub normal: [f64; 3],
    /// `(dF/d delta, dF/d delta')` = `(1.5 k delta^0.5 (1 + c delta'), k c delta^1.5)`, N/m and
    /// N·s/m, for the integrator's stability bound.
    pub slopes: (f64, f64),
}

impl Obstacle {
    /// Checks the obstacle, naming it.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |expected| SimError::InvalidParameter { what: format!("obstacle `{}`", self.name), expected };
        self.shape.validate().map_err(bad)?;
        if !(self.stiffness_n_per_m1_5 > 0.0
            && self.stiffness_n_per_m1_5.is_finite()
            && self.damping_s_per_m >= 0.0
            && self.damping_s_per_m.is_finite())
        {
            return Err(bad("stiffness > 0 and damping >= 0, both finite"));
        }
        Ok(())
    }

    /// The contact of a probe sphere of radius `radius_m` at `p` moving at `v` (m, m/s);
    /// `None` out of contact.
    #[inline]
    pub fn contact(&self, p: [f64; 3], v: [f64; 3], radius_m: f64) -> Option<Contact> {
        let (s, n) = self.shape.distance(p);
        let rate = -(v[0] * n[0] + v[1] * n[1] + v[2] * n[2]);
        let (force, slopes) =
            crate::contact::hunt_crossley(self.stiffness_n_per_m1_5, self.damping_s_per_m, radius_m - s, rate)?;
        Some(Contact { force_n: force, normal: n, slopes })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn column() -> Shape {
        Shape::Column { centre_m: [0.01, -0.02], radius_m: 0.005, top_z_m: -0.15 }
    }

    #[test]
    fn distances_by_hand() {
        let c = column();
        // Beside the column, above the floor, below its top: the radial gap.
        let (s, n) = c.distance([0.02, -0.02, -0.16]);
        assert!((s - 0.005).abs() < 1e-15 && (n[0] - 1.0).abs() < 1e-15);
        // Above the top, over the axis: the height above the top.
        let (s, n) = c.distance([0.01, -0.02, -0.14]);
        assert!((s - 0.01).abs() < 1e-15 && n == [0.0, 0.0, 1.0]);
        // Diagonally off the rim: Euclidean distance to the rim.
        let (s, _) = c.distance([0.01 + 0.005 + 0.003, -0.02, -0.15 + 0.004]);
        assert!((s - 0.005).abs() < 1e-12);
        // Inside, near the side.
        let (s, n) = c.distance([0.014, -0.02, -0.2]);
        assert!((s + 0.001).abs() < 1e-12 && n[0] > 0.99);
        let b = Shape::Block { min_m: [-0.03, 0.02, -0.3], max_m: [0.03, 0.03, -0.15] };
        let (s, n) = b.distance([0.0, 0.025, -0.14]);
        assert!((s - 0.01).abs() < 1e-15 && n == [0.0, 0.0, 1.0]);
        let (s, n) = b.distance([0.0, 0.0, -0.16]);
        assert!((s - 0.02).abs() < 1e-15 && n == [0.0, -1.0, 0.0]);
        let (s, n) = b.distance([0.0, 0.024, -0.16]);
        assert!((s + 0.004).abs() < 1e-12 && n == [0.0, -1.0, 0.0]);
    }

    #[test]
    fn the_gradient_is_the_normal_and_continuous_outside() {
        let shapes = [column(), Shape::Block { min_m: [-0.03, 0.02, -0.3], max_m: [0.03, 0.03, -0.15] }];
        let points = [[0.02, -0.01, -0.145], [0.0, 0.04, -0.149], [0.035, 0.035, -0.14], [0.018, -0.02, -0.16]];
        for shape in shapes {
            for p in points {
                let (s, n) = shape.distance(p);
                assert!(s > 0.0);
                let h = 1e-7;
                for k in 0..3 {
                    let (mut a, mut b) = (p, p);
                    a[k] += h;
                    b[k] -= h;
                    let fd = (shape.distance(a).0 - shape.distance(b).0) / (2.0 * h);
                    assert!((fd - n[k]).abs() < 1e-6, "{shape:?} at {p:?}: d/dx{k} {fd} vs {}", n[k]);
                }
            }
        }
    }

    #[test]
    fn force_pushes_out_never_pulls_and_validates() {
        let o = Obstacle { name: "c".into(), shape: column(), stiffness_n_per_m1_5: 1e6, damping_s_per_m: 0.5 };
        assert!(o.validate().is_ok());
        assert!(o.contact([0.03, -0.02, -0.16], [0.0; 3], 0.004).is_none());
        let c = o.contact([0.018, -0.02, -0.16], [0.0; 3], 0.004).unwrap();
        // delta = 0.004 - 0.003 = 1 mm: k delta^1.5 = 1e6 * 3.16e-5.
        assert!((c.force_n - 1e6 * 1e-3f64.powf(1.5)).abs() < 1e-9 && c.normal[0] > 0.99);
        // Leaving fast: the damping term would pull; clamped at zero.
        let c = o.contact([0.018, -0.02, -0.16], [100.0, 0.0, 0.0], 0.004).unwrap();
        assert_eq!(c.force_n, 0.0);
        let bad = Obstacle { shape: Shape::Column { centre_m: [0.0; 2], radius_m: 0.0, top_z_m: 0.0 }, ..o };
        assert!(bad.validate().unwrap_err().to_string().contains("obstacle `c`"));
    }
}
