//! Kinematics of a 3-DoF translational Delta robot (revolute inputs): one geometry type for
//! forward kinematics, inverse kinematics and the Jacobian.
//!
//! Frames and conventions:
//! - The base frame has its origin at the centre of the base (the plane of the three motor axes),
//!   `z` pointing **up**; the platform hangs below, at `z < 0`. Arm `i` lies in the vertical plane
//!   at angle `phi_i` about `z`, measured from `+x`; `u_i = (cos phi_i, sin phi_i, 0)` points from
//!   the centre towards its motor axis, which is tangent to the base circle at `base_radius * u_i`.
//! - The kinematic joint angle `q_i` (rad) is the upper arm's angle **below** the horizontal: at
//!   `q_i = 0` the upper arm points radially outward, level with the base; a positive `q_i` moves
//!   the elbow down. The joint's encoder must read the same zero (the actuator's calibration).
//! - The platform stays parallel to the base (the forearms are parallelograms); the point `P`
//!   (m) is the platform's centre. Forearm `i` joins the elbow
//!   `E_i = (R + L cos q_i) u_i - L sin q_i z` to `P + r u_i`, so `|P - C_i| = l` with the virtual
//!   sphere centre `C_i = (R - r + L cos q_i) u_i - L sin q_i z`.
//! - Branches: forward kinematics takes the intersection of the three spheres **below** the base
//!   plane's side of their centres (the lower `z`); inverse kinematics takes the elbow **out** (of
//!   the two angles reaching a point, the one whose elbow is farther from the central axis).

use serde::{Deserialize, Serialize};

pub mod workspace;

pub use workspace::{DeltaWorkspace, SectionRow, WorkspaceOptions, WorkspaceSlice};

/// A Delta robot's dimensions (see the module docs for the frames).
///
/// Read from a robot file's `[delta]` table or a plan request's `geometry` (unknown fields are
/// refused). Older files may still carry `motor_zero_rad`: it never had an effect, so it is
/// accepted only as 0 and refused otherwise (a joint's angles are the kinematic ones: a motor whose
/// zero differs must be zeroed so that `q = 0` holds its upper arm level).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "GeometryFields")]
pub struct DeltaGeometry {
    /// Distance from the base centre to each motor axis, m.
    pub base_radius_m: f64,
    /// Distance from the platform centre to each forearm's lower joint, m.
    pub platform_radius_m: f64,
    /// Upper arm (motor axis to elbow), m.
    pub upper_arm_m: f64,
    /// Forearm (elbow to platform joint), m.
    pub forearm_m: f64,
    /// Arm angles `phi_i` about `z` from `+x`, rad.
    pub arm_angles_rad: [f64; 3],
    /// Joint limits on `q`, rad.
    pub q_min_rad: f64,
    pub q_max_rad: f64,
}

/// [`DeltaGeometry`] as written, with the retired `motor_zero_rad`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct GeometryFields {
    base_radius_m: f64,
    platform_radius_m: f64,
    upper_arm_m: f64,
    forearm_m: f64,
    arm_angles_rad: [f64; 3],
    #[serde(default)]
    motor_zero_rad: Option<f64>,
    q_min_rad: f64,
    q_max_rad: f64,
}

impl TryFrom<GeometryFields> for DeltaGeometry {
    type Error = String;

    fn try_from(f: GeometryFields) -> Result<Self, String> {
        if let Some(zero) = f.motor_zero_rad.filter(|z| *z != 0.0) {
            return Err(format!(
                "`motor_zero_rad` = {zero} is not supported: it never changed the kinematics, and joint \
                 angles are the kinematic ones (q = 0: the upper arm level); zero the motor there, and \
                 remove the field (0 is accepted for older files)"
            ));
        }
        Ok(Self {
            base_radius_m: f.base_radius_m,
            platform_radius_m: f.platform_radius_m,
            upper_arm_m: f.upper_arm_m,
            forearm_m: f.forearm_m,
            arm_angles_rad: f.arm_angles_rad,
            q_min_rad: f.q_min_rad,
            q_max_rad: f.q_max_rad,
        })
    }
}

impl DeltaGeometry {
    /// The qbrobotics qbDelta as its own forward kinematics and URDF give it: base radius
    /// 0.100 m, platform radius 0.0445 m, upper arm 0.090 m, forearm 0.156 m, arms at 0, 120 and
    /// 240 degrees. (The vendor's inverse kinematics uses 0.0375 m and 0.16 m, which disagree with
    /// its forward kinematics by several millimetres; this one consistent set is used for both.)
    /// Limits: -0.5 to 1.5 rad.
    pub fn qb_delta() -> Self {
        let third = 2.0 * std::f64::consts::PI / 3.0;
        Self {
            base_radius_m: 0.100,
            platform_radius_m: 0.0445,
            upper_arm_m: 0.090,
            forearm_m: 0.156,
            arm_angles_rad: [0.0, third, 2.0 * third],
            q_min_rad: -0.5,
            q_max_rad: 1.5,
        }
    }

    /// Checks the dimensions, naming the offending field.
    pub fn validate(&self) -> Result<(), DeltaError> {
        let positive = [
            ("base_radius_m", self.base_radius_m),
            ("platform_radius_m", self.platform_radius_m),
            ("upper_arm_m", self.upper_arm_m),
            ("forearm_m", self.forearm_m),
        ];
        for (what, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return Err(DeltaError::Geometry { what, why: format!("must be > 0, got {v}") });
            }
        }
        if !(self.q_min_rad < self.q_max_rad) {
            return Err(DeltaError::Geometry {
                what: "q_min_rad",
                why: format!("must be below q_max_rad ({} >= {})", self.q_min_rad, self.q_max_rad),
            });
        }
        Ok(())
    }

    fn u(&self, i: usize) -> [f64; 3] {
        let phi = self.arm_angles_rad[i];
        [phi.cos(), phi.sin(), 0.0]
    }

    /// The virtual sphere centre `C_i(q_i)` (module docs), m.
    fn centre(&self, i: usize, q: f64) -> [f64; 3] {
        let u = self.u(i);
        let radial = self.base_radius_m - self.platform_radius_m + self.upper_arm_m * q.cos();
        [radial * u[0], radial * u[1], -self.upper_arm_m * q.sin()]
    }

    /// `dC_i/dq_i`, m/rad.
    fn centre_rate(&self, i: usize, q: f64) -> [f64; 3] {
        let u = self.u(i);
        let radial = -self.upper_arm_m * q.sin();
        [radial * u[0], radial * u[1], -self.upper_arm_m * q.cos()]
    }

    /// The virtual sphere centre of arm `i` at joint angle `q` (rad) with its first and second
    /// derivatives in `q`: `(C_i, dC_i/dq_i, d2C_i/dq_i2)`, m, m/rad, m/rad². The simulator's
    /// dynamics differentiate the constraint `|P - C_i|^2 = l^2` with them.
    pub fn sphere_centre(&self, i: usize, q: f64) -> [[f64; 3]; 3] {
        let u = self.u(i);
        let (s, c) = q.sin_cos();
        let big_l = self.upper_arm_m;
        let accel = [-big_l * c * u[0], -big_l * c * u[1], big_l * s];
        [self.centre(i, q), self.centre_rate(i, q), accel]
    }

    /// The elbow of arm `i` at joint angle `q` (rad): `E_i = (R + L cos q) u_i - L sin q z`, m.
    pub fn elbow(&self, i: usize, q: f64) -> [f64; 3] {
        let u = self.u(i);
        let radial = self.base_radius_m + self.upper_arm_m * q.cos();
        [radial * u[0], radial * u[1], -self.upper_arm_m * q.sin()]
    }

    /// Forward kinematics: the platform centre (m) for joint angles `q` (rad), which must be
    /// finite and within `[q_min_rad, q_max_rad]` (an error names the joint otherwise).
    pub fn forward(&self, q: [f64; 3]) -> Result<[f64; 3], DeltaError> {
        self.check_angles(q)?;
        self.forward_any(q)
    }

    /// Whether `q` (rad) is a set of finite joint angles within the limits; the error names the
    /// first joint that is not.
    pub fn check_angles(&self, q: [f64; 3]) -> Result<(), DeltaError> {
        for (i, &qi) in q.iter().enumerate() {
            let why = if !qi.is_finite() {
                format!("joint {i}'s angle is not finite")
            } else if qi < self.q_min_rad || qi > self.q_max_rad {
                format!("joint {i} at {qi} rad is outside the limits [{}, {}]", self.q_min_rad, self.q_max_rad)
            } else {
                continue;
            };
            return Err(DeltaError::Angles { q_rad: q, joint: i, why });
        }
        Ok(())
    }

    /// Forward kinematics for any finite joint angles, limits not checked: what the simulator's
    /// dynamics use, whose soft joints may pass a limit for a moment. Non-finite angles are an
    /// error.
    pub fn forward_any(&self, q: [f64; 3]) -> Result<[f64; 3], DeltaError> {
        if let Some(i) = q.iter().position(|v| !v.is_finite()) {
            return Err(DeltaError::Angles { q_rad: q, joint: i, why: format!("joint {i}'s angle is not finite") });
        }
        let c = [self.centre(0, q[0]), self.centre(1, q[1]), self.centre(2, q[2])];
        let l = self.forearm_m;
        // Trilateration in the frame of the three centres (equal radii l).
        let d12 = sub(c[1], c[0]);
        let d = norm(d12);
        let singular = || DeltaError::Singular { q_rad: q, why: "the three sphere centres are (nearly) collinear" };
        if d < 1e-12 {
            return Err(singular());
        }
        let ex = scale(d12, 1.0 / d);
        let d13 = sub(c[2], c[0]);
        let i = dot(ex, d13);
        let ey_raw = sub(d13, scale(ex, i));
        let j = norm(ey_raw);
        if j < 1e-12 {
            return Err(singular());
        }
        let ey = scale(ey_raw, 1.0 / j);
        let ez = cross(ex, ey);
        let x = 0.5 * d;
        let y = (i * i + j * j) / (2.0 * j) - (i / j) * x;
        let z2 = l * l - x * x - y * y;
        if !(z2 >= 0.0) {
            return Err(DeltaError::Unreachable {
                what: format!("joint angles {q:?} rad"),
                arm: None,
                why: format!("the forearms cannot meet: they are {:.6} m short", (x * x + y * y).sqrt() - l),
            });
        }
        let base = add(c[0], add(scale(ex, x), scale(ey, y)));
        let h = z2.sqrt();
        // The branch below: of base +- h ez, the one of lower z.
        let sign = if ez[2] > 0.0 { -1.0 } else { 1.0 };
        Ok(add(base, scale(ez, sign * h)))
    }

    /// Inverse kinematics of arm `i` alone: its joint angle (rad) placing the platform at `p` (m),
    /// elbow out. Errors name the point and the arm; never NaN.
    pub fn inverse_arm(&self, i: usize, p: [f64; 3]) -> Result<f64, DeltaError> {
        let u = self.u(i);
        let t = [-u[1], u[0], 0.0];
        // The platform joint relative to the motor axis, in (radial, tangential, vertical).
        let rel = sub(add(p, scale(u, self.platform_radius_m)), scale(u, self.base_radius_m));
        let (a, b, c) = (dot(rel, u), dot(rel, t), rel[2]);
        let (big_l, l) = (self.upper_arm_m, self.forearm_m);
        // |rel - (L cos q, 0, -L sin q)|^2 = l^2  <=>  A cos q + B sin q = K.
        let (ca, cb) = (-2.0 * a * big_l, 2.0 * c * big_l);
        let k = l * l - a * a - b * b - c * c - big_l * big_l;
        let rho = ca.hypot(cb);
        if rho < 1e-15 || !(k.abs() <= rho) {
            return Err(DeltaError::Unreachable {
                what: format!("point {p:?} m"),
                arm: Some(i),
                why: if rho < 1e-15 {
                    "the point is on the arm's motor axis".into()
                } else {
                    format!("the arm cannot reach it (|K| / rho = {:.6})", k.abs() / rho)
                },
            });
        }
        let phase = cb.atan2(ca);
        let spread = (k / rho).acos();
        let (q1, q2) = (wrap(phase + spread), wrap(phase - spread));
        // Elbow out: the larger radial elbow position, R + L cos q.
        Ok(if q1.cos() >= q2.cos() { q1 } else { q2 })
    }

    /// Inverse kinematics: the joint angles (rad) placing the platform at `p` (m), elbow out.
    ///
    /// An answer is a pose: every angle is within the joint limits and the forward kinematics of
    /// the answer gives `p` back (to [`Self::pose_tolerance_m`]). Each arm's equation alone can
    /// have a root where no pose exists (above the plane of the sphere centres, where the three
    /// spheres meet on the other branch than the one the forearms assemble on): such a point is an
    /// error naming it, the angles and where they would put the platform. Never NaN.
    pub fn inverse(&self, p: [f64; 3]) -> Result<[f64; 3], DeltaError> {
        if let Some(k) = p.iter().position(|v| !v.is_finite()) {
            return Err(DeltaError::Unreachable {
                what: format!("point {p:?} m"),
                arm: None,
                why: format!("its coordinate {} is not finite", ["x", "y", "z"][k]),
            });
        }
        let mut q = [0.0; 3];
        for (i, qi) in q.iter_mut().enumerate() {
            *qi = self.inverse_arm(i, p)?;
            if *qi < self.q_min_rad || *qi > self.q_max_rad {
                return Err(DeltaError::Unreachable {
                    what: format!("point {p:?} m"),
                    arm: Some(i),
                    why: format!(
                        "it needs q = {:.6} rad, outside the limits [{}, {}]",
                        *qi, self.q_min_rad, self.q_max_rad
                    ),
                });
            }
        }
        let tolerance = self.pose_tolerance_m();
        let unposed = |why: String| DeltaError::Unreachable { what: format!("point {p:?} m"), arm: None, why };
        match self.forward_any(q) {
            Ok(back) if (0..3).all(|k| (back[k] - p[k]).abs() <= tolerance) => Ok(q),
            Ok(back) => Err(unposed(format!(
                "each arm reaches it alone (q = [{:.6}, {:.6}, {:.6}] rad), but together those angles hold \
                 the platform at [{:.6}, {:.6}, {:.6}] m, {:.1} mm away: the point lies on the other \
                 branch of the forearms' spheres, where no pose of this robot puts the platform",
                q[0],
                q[1],
                q[2],
                back[0],
                back[1],
                back[2],
                1e3 * norm(sub(back, p))
            ))),
            Err(e) => Err(unposed(format!(
                "each arm reaches it alone (q = [{:.6}, {:.6}, {:.6}] rad), but not together: {e}",
                q[0], q[1], q[2]
            ))),
        }
    }

    /// How far the forward kinematics of an inverse-kinematics answer may land from the point
    /// asked for: `1e-9` of [`Self::max_horizontal_reach_m`] (0.3 nm on the qbDelta), m. The
    /// workspace's membership test uses the same figure.
    pub fn pose_tolerance_m(&self) -> f64 {
        1e-9 * self.max_horizontal_reach_m()
    }

    /// The Jacobian `dP/dq` (m/rad, row = coordinate, column = joint) at `q`, from differentiating
    /// `|P - C_i(q_i)|^2 = l^2`: `(P - C_i)^T dP = (P - C_i) . C_i'(q_i) dq_i`.
    pub fn jacobian(&self, q: [f64; 3]) -> Result<[[f64; 3]; 3], DeltaError> {
        let p = self.forward_any(q)?;
        let mut a = [[0.0; 3]; 3];
        let mut b = [0.0; 3];
        for i in 0..3 {
            let w = sub(p, self.centre(i, q[i]));
            a[i] = w;
            b[i] = dot(w, self.centre_rate(i, q[i]));
        }
        let inv = inverse3(&a).ok_or(DeltaError::Singular {
            q_rad: q,
            why: "the forearms are coplanar: the platform moves without the motors",
        })?;
        let mut j = [[0.0; 3]; 3];
        for r in 0..3 {
            for c in 0..3 {
                j[r][c] = inv[r][c] * b[c];
            }
        }
        Ok(j)
    }
}

/// Errors of the Delta kinematics.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DeltaError {
    /// No configuration reaches it (`arm`: the arm that cannot, for inverse kinematics).
    #[error("{what} is unreachable{}: {why}", arm.map(|a| format!(" by arm {a}")).unwrap_or_default())]
    Unreachable { what: String, arm: Option<usize>, why: String },
    /// Joint angles that are not finite, or beyond the limits (`joint`: the first such).
    #[error("joint angles {q_rad:?} rad: {why}")]
    Angles { q_rad: [f64; 3], joint: usize, why: String },
    /// A singular configuration.
    #[error("singular configuration at q = {q_rad:?} rad: {why}")]
    Singular { q_rad: [f64; 3], why: &'static str },
    /// Bad dimensions.
    #[error("Delta geometry `{what}` {why}")]
    Geometry { what: &'static str, why: String },
    /// A workspace computation asked for something impossible (bad options, no heights).
    #[error("Delta workspace: {why}")]
    Workspace { why: String },
}

fn wrap(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let w = a.rem_euclid(two_pi);
    if w > std::f64::consts::PI {
        w - two_pi
    } else {
        w
    }
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// The inverse of a 3x3 matrix by cofactors; `None` when (nearly) singular relative to its scale.
fn inverse3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let det = dot(m[0], cross(m[1], m[2]));
    let scale = norm(m[0]) * norm(m[1]) * norm(m[2]);
    if !(det.abs() > 1e-12 * scale) {
        return None;
    }
    // Rows of the inverse's transpose are the cross products of the other rows.
    let c0 = cross(m[1], m[2]);
    let c1 = cross(m[2], m[0]);
    let c2 = cross(m[0], m[1]);
    let mut inv = [[0.0; 3]; 3];
    for r in 0..3 {
        inv[r] = [c0[r] / det, c1[r] / det, c2[r] / det];
    }
    Some(inv)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn grid_q() -> Vec<[f64; 3]> {
        let steps: Vec<f64> = (0..7).map(|k| -0.3 + 0.2 * k as f64).collect();
        let mut out = Vec::new();
        for &a in &steps {
            for &b in &steps {
                for &c in &steps {
                    out.push([a, b, c]);
                }
            }
        }
        out
    }

    #[test]
    fn ik_of_fk_returns_the_joint_angles_over_a_grid() {
        let g = DeltaGeometry::qb_delta();
        let mut checked = 0;
        for q in grid_q() {
            let Ok(p) = g.forward(q) else { continue };
            let back = g.inverse(p).unwrap();
            for i in 0..3 {
                assert!((back[i] - q[i]).abs() < 1e-9, "q = {q:?}: IK gives {back:?}");
            }
            checked += 1;
        }
        assert!(checked > 200, "only {checked} grid points reachable");
    }

    #[test]
    fn fk_of_ik_returns_the_point_over_a_workspace_grid() {
        let g = DeltaGeometry::qb_delta();
        let mut checked = 0;
        for ix in -4..=4 {
            for iy in -4..=4 {
                for iz in 0..5 {
                    let p = [0.01 * ix as f64, 0.01 * iy as f64, -0.12 - 0.01 * iz as f64];
                    let Ok(q) = g.inverse(p) else { continue };
                    let back = g.forward(q).unwrap();
                    assert!(norm(sub(back, p)) < 1e-9, "p = {p:?}: FK of IK gives {back:?}");
                    checked += 1;
                }
            }
        }
        assert!(checked > 300, "only {checked} workspace points reachable");
    }

    #[test]
    fn symmetric_pose_is_on_the_axis_below_the_base() {
        let g = DeltaGeometry::qb_delta();
        let q = 0.4;
        let p = g.forward([q; 3]).unwrap();
        assert!(p[0].abs() < 1e-12 && p[1].abs() < 1e-12);
        // By hand: horizontal distance R - r + L cos q from the axis, drop L sin q, forearm l.
        let rho = g.base_radius_m - g.platform_radius_m + g.upper_arm_m * q.cos();
        let z = -g.upper_arm_m * q.sin() - (g.forearm_m.powi(2) - rho * rho).sqrt();
        assert!((p[2] - z).abs() < 1e-12, "{} vs {z}", p[2]);
    }

    #[test]
    fn the_jacobian_matches_finite_differences() {
        let g = DeltaGeometry::qb_delta();
        for q in [[0.2, 0.5, 0.9], [0.0, 0.0, 0.0], [-0.2, 0.7, 0.3]] {
            let j = g.jacobian(q).unwrap();
            let h = 1e-6;
            for c in 0..3 {
                let (mut qp, mut qm) = (q, q);
                qp[c] += h;
                qm[c] -= h;
                let (pp, pm) = (g.forward(qp).unwrap(), g.forward(qm).unwrap());
                for r in 0..3 {
                    let fd = (pp[r] - pm[r]) / (2.0 * h);
                    assert!((j[r][c] - fd).abs() < 1e-7, "q = {q:?}, J[{r}][{c}] = {} vs {fd}", j[r][c]);
                }
            }
        }
    }

    #[test]
    fn out_of_reach_is_an_error_naming_the_point_and_the_arm() {
        let g = DeltaGeometry::qb_delta();
        let err = g.inverse([0.0, 0.0, -1.0]).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("[0.0, 0.0, -1.0]") && text.contains("arm 0"), "{text}");
        // A point reachable by the arms but needing angles beyond the limits.
        let tight = DeltaGeometry { q_max_rad: 0.1, ..g };
        let p = g.forward([0.8; 3]).unwrap();
        assert!(tight.inverse(p).unwrap_err().to_string().contains("outside the limits"));
        // Joint angles whose forearms cannot meet: sphere centres 0.146 m from the axis, forearms
        // of 0.02 m.
        let short = DeltaGeometry { forearm_m: 0.02, ..g };
        assert!(matches!(short.forward([0.0; 3]), Err(DeltaError::Unreachable { arm: None, .. })));
        assert!(g.validate().is_ok());
        let bad = DeltaGeometry { forearm_m: -1.0, ..g };
        assert!(bad.validate().unwrap_err().to_string().contains("forearm_m"));
    }
}
