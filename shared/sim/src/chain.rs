//! Rigid-body dynamics of a planar serial chain with elastic joints.

use crate::SimError;
use nalgebra::{SMatrix, SVector};
use pliant_model::{Spring, SpringModel};

/// The largest chain the simulator builds.
pub const MAX_LINKS: usize = 8;

/// One rigid link.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LinkParams {
    /// Joint-to-joint length along the link, m.
    pub length_m: f64,
    /// Mass, kg (including whatever actuator the link carries).
    pub mass_kg: f64,
    /// Distance of the centre of mass from the link's joint, along the link, m.
    pub com_m: f64,
    /// Inertia about the centre of mass, about the plane normal, kg·m².
    pub inertia_kg_m2: f64,
}

/// One joint: its transmission and what acts at it besides the rigid bodies.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JointParams {
    pub spring: SpringModel,
    /// Viscous friction, N·m·s/rad.
    pub damping_nms_per_rad: f64,
    /// Coulomb friction level, N·m, smoothed as `f_c tanh(q' / v_s)`.
    pub coulomb_nm: f64,
    /// Smoothing velocity `v_s` of the Coulomb model, rad/s.
    pub coulomb_smoothing_rad_per_s: f64,
    /// Rotor/output inertia added at the joint, kg·m².
    pub armature_kg_m2: f64,
    /// An unmodelled spring in parallel with the joint: `(stiffness N·m/rad, rest angle rad)`.
    pub parallel_spring: Option<(f64, f64)>,
}

/// A whole chain.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ChainParams {
    pub links: Vec<LinkParams>,
    pub joints: Vec<JointParams>,
    /// Gravity along -y, m/s²; 0 for a chain in the horizontal plane.
    pub gravity_m_per_s2: f64,
    /// Absolute angle of link 0 when `q_0 = 0`, rad from +x.
    pub base_angle_rad: f64,
}

impl ChainParams {
    /// Checks the parameters, naming the joint and field.
    pub fn validate(&self) -> Result<(), SimError> {
        let n = self.links.len();
        if n == 0 || n > MAX_LINKS {
            return Err(SimError::InvalidParameter { what: format!("links ({n})"), expected: "1 to 8 links" });
        }
        if self.joints.len() != n {
            return Err(SimError::WrongLength { what: "joints", expected: n, got: self.joints.len() });
        }
        let bad = |what: String, expected| Err(SimError::InvalidParameter { what, expected });
        for (i, l) in self.links.iter().enumerate() {
            if !(l.mass_kg > 0.0 && l.mass_kg.is_finite()) {
                return bad(format!("joint {i} mass_kg = {}", l.mass_kg), "> 0");
            }
            if !(l.length_m >= 0.0 && l.com_m.is_finite() && l.length_m.is_finite()) {
                return bad(format!("joint {i} length_m = {}", l.length_m), ">= 0 and finite");
            }
            if !(l.inertia_kg_m2 >= 0.0 && l.inertia_kg_m2.is_finite()) {
                return bad(format!("joint {i} inertia_kg_m2 = {}", l.inertia_kg_m2), ">= 0");
            }
        }
        for (i, j) in self.joints.iter().enumerate() {
            j.validate(i)?;
        }
        if !self.gravity_m_per_s2.is_finite() || !self.base_angle_rad.is_finite() {
            return bad("gravity/base angle".into(), "finite");
        }
        Ok(())
    }
}

/// Kinematic quantities of one configuration, world frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Kinematics<const N: usize> {
    /// Unit vector along each link.
    pub u: [[f64; 2]; N],
    /// Position of each joint (p_0 = origin).
    pub p: [[f64; 2]; N],
}

#[inline]
fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

/// `w x v` for a scalar angular rate/acceleration `w` about +z.
#[inline]
fn perp(w: f64, v: [f64; 2]) -> [f64; 2] {
    [-w * v[1], w * v[0]]
}

/// A chain of exactly `N` links, with its parameters unpacked for the inner loop.
#[derive(Debug, Clone)]
pub(crate) struct Chain<const N: usize> {
    pub links: [LinkParams; N],
    pub joints: [JointParams; N],
    pub gravity: f64,
    pub base_angle: f64,
}

impl<const N: usize> Chain<N> {
    pub fn new(p: &ChainParams) -> Self {
        Self {
            links: std::array::from_fn(|i| p.links[i]),
            joints: std::array::from_fn(|i| p.joints[i]),
            gravity: p.gravity_m_per_s2,
            base_angle: p.base_angle_rad,
        }
    }

    pub fn kinematics(&self, q: &SVector<f64, N>) -> Kinematics<N> {
        let mut phi = self.base_angle;
        let mut u = [[0.0; 2]; N];
        let mut p = [[0.0; 2]; N];
        let mut at = [0.0, 0.0];
        for i in 0..N {
            phi += q[i];
            let (s, c) = phi.sin_cos();
            u[i] = [c, s];
            p[i] = at;
            at = [at[0] + self.links[i].length_m * c, at[1] + self.links[i].length_m * s];
        }
        Kinematics { u, p }
    }

    /// World position of the point `s_m` metres along link `link`.
    pub fn point_on_link(k: &Kinematics<N>, link: usize, s_m: f64) -> [f64; 2] {
        [k.p[link][0] + s_m * k.u[link][0], k.p[link][1] + s_m * k.u[link][1]]
    }

    /// Mass matrix, `M_ij = sum_{k >= max(i,j)} m_k (c_k - p_i).(c_k - p_j) + J_k`, plus armature.
    pub fn mass_matrix(&self, k: &Kinematics<N>) -> SMatrix<f64, N, N> {
        let mut m = SMatrix::<f64, N, N>::zeros();
        for l in 0..N {
            let link = &self.links[l];
            let c = Self::point_on_link(k, l, link.com_m);
            for i in 0..=l {
                let ri = [c[0] - k.p[i][0], c[1] - k.p[i][1]];
                for j in 0..=i {
                    let rj = [c[0] - k.p[j][0], c[1] - k.p[j][1]];
                    let v = link.mass_kg * (ri[0] * rj[0] + ri[1] * rj[1]) + link.inertia_kg_m2;
                    m[(i, j)] += v;
                    if i != j {
                        m[(j, i)] += v;
                    }
                }
            }
        }
        for i in 0..N {
            m[(i, i)] += self.joints[i].armature_kg_m2;
        }
        m
    }

    /// Joint torques of recursive Newton-Euler for accelerations `qdd` (bias `C q' + G` when
    /// `qdd = 0`).
    pub fn inverse_dynamics(
        &self,
        k: &Kinematics<N>,
        qd: &SVector<f64, N>,
        qdd: &SVector<f64, N>,
        gravity: bool,
    ) -> SVector<f64, N> {
        // Forward: base acceleration -g (so gravity appears as an inertial force).
        let mut a_p = [0.0, if gravity { self.gravity } else { 0.0 }];
        let (mut w, mut alpha) = (0.0, 0.0);
        let mut force = [[0.0; 2]; N];
        let mut alphas = [0.0; N];
        for i in 0..N {
            w += qd[i];
            alpha += qdd[i];
            alphas[i] = alpha;
            let link = &self.links[i];
            let c_rel = [link.com_m * k.u[i][0], link.com_m * k.u[i][1]];
            let l_rel = [link.length_m * k.u[i][0], link.length_m * k.u[i][1]];
            let (ac, al) = (perp(alpha, c_rel), perp(alpha, l_rel));
            let a_c = [a_p[0] + ac[0] - w * w * c_rel[0], a_p[1] + ac[1] - w * w * c_rel[1]];
            force[i] = [link.mass_kg * a_c[0], link.mass_kg * a_c[1]];
            a_p = [a_p[0] + al[0] - w * w * l_rel[0], a_p[1] + al[1] - w * w * l_rel[1]];
        }
        // Backward: f_i = F_i + f_{i+1}; n_i = J_i alpha_i + c_rel x F_i + l_rel x f_{i+1} + n_{i+1}.
        let mut tau = SVector::<f64, N>::zeros();
        let mut f_next = [0.0, 0.0];
        let mut n_next = 0.0;
        for i in (0..N).rev() {
            let link = &self.links[i];
            let c_rel = [link.com_m * k.u[i][0], link.com_m * k.u[i][1]];
            let l_rel = [link.length_m * k.u[i][0], link.length_m * k.u[i][1]];
            let n = link.inertia_kg_m2 * alphas[i] + cross(c_rel, force[i]) + cross(l_rel, f_next) + n_next;
            tau[i] = n;
            f_next = [force[i][0] + f_next[0], force[i][1] + f_next[1]];
            n_next = n;
        }
        for i in 0..N {
            tau[i] += self.joints[i].armature_kg_m2 * qdd[i];
        }
        tau
    }

    /// Torques at the joints other than the rigid bodies': transmission, friction, parallel spring;
    /// `stiffness` receives each joint's elastic stiffness `d(-tau)/dq` (transmission plus
    /// parallel spring), N·m/rad.
    #[inline]
    pub fn joint_torques(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        r: &[f64; N],
        d: &[f64; N],
        stiffness: &mut [f64; N],
    ) -> SVector<f64, N> {
        let mut tau = SVector::<f64, N>::zeros();
        for i in 0..N {
            (tau[i], stiffness[i]) = self.joints[i].torque(q[i], qd[i], r[i], d[i]);
        }
        tau
    }
}

impl JointParams {
    /// Checks joint `i`'s parameters, naming the joint and the field.
    pub fn validate(&self, i: usize) -> Result<(), SimError> {
        let bad = |what: String, expected| Err(SimError::InvalidParameter { what, expected });
        if !(self.damping_nms_per_rad >= 0.0 && self.coulomb_nm >= 0.0 && self.armature_kg_m2 >= 0.0) {
            return bad(format!("joint {i} friction/armature"), "damping, coulomb and armature >= 0");
        }
        if self.coulomb_nm > 0.0 && !(self.coulomb_smoothing_rad_per_s > 0.0) {
            return bad(format!("joint {i} coulomb_smoothing_rad_per_s"), "> 0 when coulomb_nm > 0");
        }
        if let Err(e) = self.spring.validate() {
            return bad(format!("joint {i} spring: {e}"), "a valid spring");
        }
        Ok(())
    }

    /// The torque at the joint other than the rigid bodies' (N·m): transmission `-tau(q - r, d)`,
    /// viscous and smoothed Coulomb friction, the parallel spring; with the joint's elastic
    /// stiffness `d(-tau)/dq` (transmission plus parallel spring), N·m/rad.
    #[inline]
    pub fn torque(&self, q: f64, qd: f64, r: f64, d: f64) -> (f64, f64) {
        let (spring, mut sigma) = self.spring.torque_and_stiffness(q - r, d);
        let mut t = -spring - self.damping_nms_per_rad * qd;
        if self.coulomb_nm > 0.0 {
            t -= self.coulomb_nm * (qd / self.coulomb_smoothing_rad_per_s).tanh();
        }
        if let Some((k, rest)) = self.parallel_spring {
            t -= k * (q - rest);
            sigma += k;
        }
        (t, sigma)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use pliant_model::LinearSpring;

    fn joint() -> JointParams {
        JointParams {
            spring: SpringModel::Linear(LinearSpring { stiffness_nm_per_rad: 1.0, max_deflection_rad: 1.0 }),
            damping_nms_per_rad: 0.0,
            coulomb_nm: 0.0,
            coulomb_smoothing_rad_per_s: 0.01,
            armature_kg_m2: 0.0,
            parallel_spring: None,
        }
    }

    fn two_link() -> Chain<2> {
        let l = |m: f64, len: f64| LinkParams {
            length_m: len,
            mass_kg: m,
            com_m: 0.4 * len,
            inertia_kg_m2: m * len * len / 12.0,
        };
        Chain::new(&ChainParams {
            links: vec![l(0.3, 0.1), l(0.2, 0.08)],
            joints: vec![joint(), joint()],
            gravity_m_per_s2: 9.81,
            base_angle_rad: 0.2,
        })
    }

    #[test]
    fn two_link_matches_the_textbook_equations() {
        // Spong's planar 2R: M11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I1 + I2, ...
        let c = two_link();
        let (m1, m2, l1, lc1, lc2) = (0.3, 0.2, 0.1, 0.04, 0.032);
        let (i1, i2) = (0.3 * 0.01 / 12.0, 0.2 * 0.0064 / 12.0);
        let q = SVector::<f64, 2>::new(0.3, -0.7);
        let qd = SVector::<f64, 2>::new(1.1, -0.4);
        let k = c.kinematics(&q);
        let m = c.mass_matrix(&k);
        let c2 = q[1].cos();
        assert_relative_eq!(
            m[(0, 0)],
            m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + i1 + i2,
            epsilon = 1e-15
        );
        assert_relative_eq!(m[(0, 1)], m2 * (lc2 * lc2 + l1 * lc2 * c2) + i2, epsilon = 1e-15);
        assert_relative_eq!(m[(1, 1)], m2 * lc2 * lc2 + i2, epsilon = 1e-15);
        // Bias: h = -m2 l1 lc2 sin q2; C q' = [h q2' (2 q1' + q2'), -h q1'^2]; G with phi1 = base + q1.
        let h = -m2 * l1 * lc2 * q[1].sin();
        let (phi1, phi2) = (0.2 + q[0], 0.2 + q[0] + q[1]);
        let g = 9.81;
        let g1 = (m1 * lc1 + m2 * l1) * g * phi1.cos() + m2 * lc2 * g * phi2.cos();
        let g2 = m2 * lc2 * g * phi2.cos();
        let bias = c.inverse_dynamics(&k, &qd, &SVector::zeros(), true);
        assert_relative_eq!(bias[0], h * qd[1] * (2.0 * qd[0] + qd[1]) + g1, epsilon = 1e-14);
        assert_relative_eq!(bias[1], -h * qd[0] * qd[0] + g2, epsilon = 1e-14);
    }

    #[test]
    fn newton_euler_with_accelerations_matches_mass_matrix() {
        let c = two_link();
        let q = SVector::<f64, 2>::new(-0.2, 1.3);
        let qd = SVector::<f64, 2>::new(0.5, 0.9);
        let qdd = SVector::<f64, 2>::new(2.0, -3.0);
        let k = c.kinematics(&q);
        let full = c.inverse_dynamics(&k, &qd, &qdd, true);
        let bias = c.inverse_dynamics(&k, &qd, &SVector::zeros(), true);
        let mq = c.mass_matrix(&k) * qdd;
        for i in 0..2 {
            assert_relative_eq!(full[i], bias[i] + mq[i], epsilon = 1e-14);
        }
    }
}
