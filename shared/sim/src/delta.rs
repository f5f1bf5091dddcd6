//! Dynamics of a 3-DoF Delta robot whose three arms are driven through elastic joints (qbmoves),
//! with the platform touching obstacles.
//!
//! Geometry and frames: [`DeltaGeometry`] (base frame z up, the platform below at z < 0; `q_i`
//! the upper arm's angle below the horizontal). Gravity points along -z.
//!
//! Masses, lumped by a rule (the forearms are light rods):
//! - upper arm `i` rotates about its motor axis with inertia
//!   `I = I_arm,com + m_arm l_c^2 + (m_fore / 2) L^2 + armature`;
//! - each forearm (the parallelogram's rod pair) of mass `m_fore` is split half to its elbow
//!   (carried by the upper arm at distance `L`) and half to the platform;
//! - the platform is a point mass `m_P = m_platform + 3 m_fore / 2` (it only translates).
//!
//! Equations of motion, by virtual work with `P(q)` the forward kinematics and `J = dP/dq`:
//!
//! `(diag(I) + m_P J^T J) q'' = tau_joint + g_arm cos(q) + J^T (F_contact - m_P g z - m_P J' q')`
//!
//! where `g_arm = (m_arm l_c + m_fore L / 2) g` (gravity pulls each elbow down, towards positive
//! `q`) and `tau_joint` is the joint's transmission, friction and parallel spring as on a chain
//! ([`JointParams`]). `J` and the velocity product `J' q'` come from differentiating the three
//! constraints `|P - C_i(q_i)|^2 = l^2` (`C_i` the virtual sphere centres) once and twice:
//! `A P'' = diag(b) q'' + h` with rows `A_i = (P - C_i)^T`, `b_i = (P - C_i) . C_i'`, and
//! `h_i = (P - C_i) . C_i'' q_i'^2 - |P' - C_i' q_i'|^2`; so `J = A^-1 diag(b)`, `J' q' = A^-1 h`.
//!
//! Contact: a tool sphere of radius `tool_radius_m` at `P + tool_offset_m` meets the obstacles
//! ([`Obstacle`]); their forces act on the platform.
//!
//! Integration: the chain's RK4 with zero-order hold and the same substep rule
//! (`crate::plant`), with the rate bounds taken from this mass matrix.

use crate::obstacle::Obstacle;
use crate::plant::{rk4_substeps, substeps_needed};
use crate::{Dynamics, Integration, JointParams, Plant, SimError, Wall};
use nalgebra::{Matrix3, Vector3};
use pliant_model::delta::DeltaGeometry;

/// A Delta robot as the simulator builds it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DeltaParams {
    pub geometry: DeltaGeometry,
    /// Mass of one upper arm, kg.
    pub upper_arm_mass_kg: f64,
    /// Distance of the upper arm's centre of mass from its motor axis, m.
    pub upper_arm_com_m: f64,
    /// Inertia of one upper arm about its centre of mass, about the motor axis's direction, kg·m².
    pub upper_arm_inertia_kg_m2: f64,
    /// Mass of one forearm (both rods of its parallelogram), kg: half lumped at the elbow, half at
    /// the platform.
    pub forearm_mass_kg: f64,
    /// The platform with whatever it carries, kg.
    pub platform_mass_kg: f64,
    /// The tool sphere's centre relative to the platform centre, base frame, m.
    pub tool_offset_m: [f64; 3],
    /// The tool sphere's radius, m (what touches the obstacles).
    pub tool_radius_m: f64,
    /// Gravity along -z, m/s².
    pub gravity_m_per_s2: f64,
    /// The three motor joints (transmission, friction, armature), arm order.
    pub joints: Vec<JointParams>,
    pub obstacles: Vec<Obstacle>,
}

impl DeltaParams {
    /// Checks the parameters, naming the field.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |what: String, expected| Err(SimError::InvalidParameter { what, expected });
        if let Err(e) = self.geometry.validate() {
            return bad(e.to_string(), "a valid Delta geometry");
        }
        if self.joints.len() != 3 {
            return Err(SimError::WrongLength { what: "Delta joints", expected: 3, got: self.joints.len() });
        }
        let positive = [("upper_arm_mass_kg", self.upper_arm_mass_kg), ("platform_mass_kg", self.platform_mass_kg)];
        for (what, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return bad(format!("delta {what} = {v}"), "> 0");
            }
        }
        let non_negative = [
            ("upper_arm_com_m", self.upper_arm_com_m),
            ("upper_arm_inertia_kg_m2", self.upper_arm_inertia_kg_m2),
            ("forearm_mass_kg", self.forearm_mass_kg),
            ("tool_radius_m", self.tool_radius_m),
        ];
        for (what, v) in non_negative {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(format!("delta {what} = {v}"), ">= 0 and finite");
            }
        }
        if !(self.gravity_m_per_s2.is_finite() && self.tool_offset_m.iter().all(|x| x.is_finite())) {
            return bad("delta gravity/tool offset".into(), "finite");
        }
        for (i, j) in self.joints.iter().enumerate() {
            j.validate(i)?;
        }
        for o in &self.obstacles {
            o.validate()?;
        }
        Ok(())
    }

    /// The platform's lumped mass `m_P`, kg.
    pub fn platform_lumped_mass_kg(&self) -> f64 {
        self.platform_mass_kg + 1.5 * self.forearm_mass_kg
    }
}

/// The rigid-body side, unpacked for the inner loop.
#[derive(Debug, Clone)]
pub(crate) struct DeltaBody {
    pub geometry: DeltaGeometry,
    pub joints: [JointParams; 3],
    /// Per arm, inertia about the motor axis including the elbow's lump and the armature, kg·m².
    pub arm_inertia: [f64; 3],
    /// `g_arm`, N·m: the arm's gravity torque is `g_arm cos q`.
    pub arm_gravity: f64,
    /// `m_P`, kg.
    pub platform_mass: f64,
    pub gravity: f64,
}

/// What the kinematics of a state give the dynamics.
#[derive(Debug, Clone, Copy)]
pub(crate) struct DeltaKinematics {
    /// Platform centre and velocity, m, m/s.
    pub p: Vector3<f64>,
    pub v: Vector3<f64>,
    /// `J = dP/dq`, m/rad.
    pub jac: Matrix3<f64>,
    /// `J' q'`, m/s².
    pub bias_accel: Vector3<f64>,
}

impl DeltaBody {
    pub fn new(p: &DeltaParams) -> Self {
        let g = &p.geometry;
        let half_fore = 0.5 * p.forearm_mass_kg;
        let arm_inertia = std::array::from_fn(|i| {
            p.upper_arm_inertia_kg_m2
                + p.upper_arm_mass_kg * p.upper_arm_com_m.powi(2)
                + half_fore * g.upper_arm_m.powi(2)
                + p.joints[i].armature_kg_m2
        });
        Self {
            geometry: *g,
            joints: std::array::from_fn(|i| p.joints[i]),
            arm_inertia,
            arm_gravity: (p.upper_arm_mass_kg * p.upper_arm_com_m + half_fore * g.upper_arm_m) * p.gravity_m_per_s2,
            platform_mass: p.platform_lumped_mass_kg(),
            gravity: p.gravity_m_per_s2,
        }
    }

    /// Platform position, velocity, Jacobian and `J' q'` at `(q, q')` (module docs). A
    /// configuration the forearms cannot close, or a singular one, is an error naming the state.
    pub fn kinematics(&self, q: &Vector3<f64>, qd: &Vector3<f64>, t_s: f64) -> Result<DeltaKinematics, SimError> {
        let g = &self.geometry;
        let fail = || {
            let joint = (0..3).find(|&i| !(q[i].is_finite() && qd[i].is_finite())).unwrap_or(0);
            SimError::Diverged { t_s, joint, q: q[joint], qd: qd[joint] }
        };
        let p = Vector3::from(g.forward_any([q[0], q[1], q[2]]).map_err(|_| fail())?);
        let mut a = Matrix3::zeros();
        let mut b = Vector3::zeros();
        let mut centres = [[Vector3::zeros(); 3]; 3];
        for i in 0..3 {
            let [c, dc, ddc] = g.sphere_centre(i, q[i]);
            let (c, dc, ddc) = (Vector3::from(c), Vector3::from(dc), Vector3::from(ddc));
            let w = p - c;
            a.set_row(i, &w.transpose());
            b[i] = w.dot(&dc);
            centres[i] = [w, dc, ddc];
        }
        let a_inv = a.try_inverse().ok_or_else(fail)?;
        let jac = a_inv * Matrix3::from_diagonal(&b);
        let v = jac * qd;
        let mut h = Vector3::zeros();
        for i in 0..3 {
            let [w, dc, ddc] = centres[i];
            let rel = v - dc * qd[i];
            h[i] = w.dot(&ddc) * qd[i] * qd[i] - rel.dot(&rel);
        }
        Ok(DeltaKinematics { p, v, jac, bias_accel: a_inv * h })
    }

    /// The mass matrix `diag(I) + m_P J^T J`, kg·m².
    pub fn mass_matrix(&self, k: &DeltaKinematics) -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::from(self.arm_inertia)) + k.jac.transpose() * k.jac * self.platform_mass
    }

    /// The bias `C(q, q') q' + G(q)` (N·m): what the motors must supply at `q'' = 0`.
    pub fn bias(&self, q: &Vector3<f64>, k: &DeltaKinematics) -> Vector3<f64> {
        let platform = (k.bias_accel + Vector3::new(0.0, 0.0, self.gravity)) * self.platform_mass;
        k.jac.transpose() * platform - q.map(|x| self.arm_gravity * x.cos())
    }
}

/// One evaluation of the dynamics at a state.
#[derive(Debug, Clone, Copy)]
struct Evaluation {
    qdd: Vector3<f64>,
    /// `(damping rate, oscillation rate)` bounds, 1/s (zeros when not asked for).
    rates: (f64, f64),
    /// With the rates: whether the tool is in contact or within reach of an obstacle during the
    /// period (see [`DeltaPlant::contact_within_reach`]).
    near_contact: bool,
}

/// The fewest substeps of a period in which the tool is in contact or may touch an obstacle (see
/// [`DeltaPlant::contact_within_reach`]). The Hunt-Crossley force grows as `delta^1.5`: its second
/// derivative is unbounded at first touch, and a touch inside a period that the rate bounds at the
/// period's start cannot see (out of contact there) costs RK4 its order. Chosen by measurement
/// (`pliant-experiment`'s `tests/it/accuracy.rs`, Experiment 4 open loop, riding over its barrier):
/// the largest error over the trial against 256 substeps is 2.9e-6 rad without this rule (1.7
/// substeps per period on average), 4.5e-7 rad with at least 3 substeps everywhere, 4.0e-8 rad
/// with this rule (2.2 substeps per period on average; 16 gives 4.0e-8 too, at 2.9); the
/// tolerance is 1e-7 rad. Without obstacles the same trial is within 1.2e-9 rad at 1.6.
pub const CONTACT_SUBSTEPS: usize = 8;

/// Speed beyond which the state is taken to have blown up, rad/s.
const MAX_SPEED: f64 = 1e4;

/// The simulated Delta robot (see the module docs).
#[derive(Debug, Clone)]
pub(crate) struct DeltaPlant {
    body: DeltaBody,
    obstacles: Vec<Obstacle>,
    tool_offset: Vector3<f64>,
    tool_radius: f64,
    q: Vector3<f64>,
    qd: Vector3<f64>,
    t: f64,
    dt: f64,
    integration: Integration,
    /// Per joint, the largest damping slope `beta_i + f_c,i / v_s,i`, N·m·s/rad.
    damping_slope: [f64; 3],
    substeps_taken: u64,
    contact_force: f64,
    peak_contact_force: f64,
    /// Per obstacle, the largest normal force over the substeps of the last period, N.
    peak_forces: Vec<f64>,
    /// Per obstacle, the force at the latest substep (a buffer reused every period), N.
    forces_now: Vec<f64>,
    /// The force on the platform centre, N (base frame).
    platform_force: Vector3<f64>,
}

impl DeltaPlant {
    pub fn new(p: &DeltaParams, dt: f64, integration: Integration) -> Self {
        let body = DeltaBody::new(p);
        let damping_slope = std::array::from_fn(|i| {
            let j = &body.joints[i];
            j.damping_nms_per_rad + if j.coulomb_nm > 0.0 { j.coulomb_nm / j.coulomb_smoothing_rad_per_s } else { 0.0 }
        });
        Self {
            body,
            obstacles: p.obstacles.clone(),
            tool_offset: Vector3::from(p.tool_offset_m),
            tool_radius: p.tool_radius_m,
            q: Vector3::zeros(),
            qd: Vector3::zeros(),
            t: 0.0,
            dt,
            integration,
            damping_slope,
            substeps_taken: 0,
            contact_force: 0.0,
            peak_contact_force: 0.0,
            peak_forces: vec![0.0; p.obstacles.len()],
            forces_now: vec![0.0; p.obstacles.len()],
            platform_force: Vector3::zeros(),
        }
    }

    /// The obstacles' forces on the platform at a state: the total force vector (N) and, into
    /// `each`, every obstacle's normal force; `slopes` receives `(k_n, b_n, J^T n)` per contact
    /// for the rate bounds.
    fn contacts(
        &self,
        k: &DeltaKinematics,
        mut each: impl FnMut(usize, f64),
        mut slopes: impl FnMut(f64, f64, Vector3<f64>),
    ) -> Vector3<f64> {
        let tool = k.p + self.tool_offset;
        let mut total = Vector3::zeros();
        for (o, obstacle) in self.obstacles.iter().enumerate() {
            let Some(c) = obstacle.contact(tool.into(), k.v.into(), self.tool_radius) else {
                each(o, 0.0);
                continue;
            };
            let n = Vector3::from(c.normal);
            total += n * c.force_n;
            each(o, c.force_n);
            slopes(c.slopes.0, c.slopes.1, k.jac.transpose() * n);
        }
        total
    }

    fn joint_torques(
        &self,
        q: &Vector3<f64>,
        qd: &Vector3<f64>,
        r: &[f64; 3],
        d: &[f64; 3],
    ) -> (Vector3<f64>, [f64; 3]) {
        let mut stiffness = [0.0; 3];
        let mut tau = Vector3::zeros();
        for i in 0..3 {
            (tau[i], stiffness[i]) = self.body.joints[i].torque(q[i], qd[i], r[i], d[i]);
        }
        (tau, stiffness)
    }

    /// `q''` and, with `RATES`, the rate bounds at a state, inputs held.
    /// The bounds are the chain's (`crate::plant`): `tr(M^-1 B)` and `sqrt(tr(M^-1 K))` with `B`
    /// the joints' damping slopes plus each contact's `b_n J^T n n^T J`, `K` the springs'
    /// stiffnesses plus each contact's `k_n J^T n n^T J`.
    #[inline(always)]
    fn evaluate<const RATES: bool>(
        &self,
        q: &Vector3<f64>,
        qd: &Vector3<f64>,
        r: &[f64; 3],
        d: &[f64; 3],
    ) -> Result<Evaluation, SimError> {
        let k = self.body.kinematics(q, qd, self.t)?;
        let m = self.body.mass_matrix(&k);
        let (tau_joint, stiffness) = self.joint_torques(q, qd, r, d);
        let (mut contact_b, mut contact_k) = (Vec::new(), Vec::new());
        let f_contact = if self.obstacles.is_empty() {
            Vector3::zeros()
        } else {
            self.contacts(
                &k,
                |_, _| {},
                |kn, bn, jn| {
                    if RATES {
                        contact_k.push((kn, jn));
                        contact_b.push((bn, jn));
                    }
                },
            )
        };
        let mut tau = tau_joint + k.jac.transpose() * f_contact - self.body.bias(q, &k);
        if self.platform_force != Vector3::zeros() {
            tau += k.jac.transpose() * self.platform_force;
        }
        let Some(chol) = m.cholesky() else {
            return Err(SimError::SingularMassMatrix { t_s: self.t });
        };
        let qdd = chol.solve(&tau);
        if let Some(i) = (0..3).find(|&i| !qdd[i].is_finite()) {
            return Err(SimError::Diverged { t_s: self.t, joint: i, q: q[i], qd: qd[i] });
        }
        let near_contact = RATES && self.contact_within_reach(&k);
        let rates = if RATES {
            let m_inv = chol.inverse();
            let (mut trace_b, mut trace_k) = (0.0, 0.0);
            for i in 0..3 {
                trace_b += self.damping_slope[i] * m_inv[(i, i)];
                trace_k += stiffness[i] * m_inv[(i, i)];
            }
            for (kn, jn) in contact_k {
                trace_k += kn * (m_inv * jn).dot(&jn);
            }
            for (bn, jn) in contact_b {
                trace_b += bn * (m_inv * jn).dot(&jn);
            }
            (trace_b, trace_k.max(0.0).sqrt())
        } else {
            (0.0, 0.0)
        };
        Ok(Evaluation { qdd, rates, near_contact })
    }

    /// Every obstacle's normal force at a state into `out` (N); the total.
    fn forces_at(&self, q: &Vector3<f64>, qd: &Vector3<f64>, out: &mut [f64]) -> Result<f64, SimError> {
        let k = self.body.kinematics(q, qd, self.t)?;
        let mut total = 0.0;
        self.contacts(
            &k,
            |o, f| {
                out[o] = f;
                total += f;
            },
            |_, _, _| {},
        );
        Ok(total)
    }

    /// Whether the tool, at kinematics `k`, is in contact with an obstacle or may reach one within
    /// this period: its gap (signed distance minus radius) is below its speed times the period plus
    /// 0.1 mm.
    fn contact_within_reach(&self, k: &DeltaKinematics) -> bool {
        let tool: [f64; 3] = (k.p + self.tool_offset).into();
        let reach = k.v.norm() * self.dt + 1e-4;
        self.obstacles.iter().any(|o| o.shape.distance(tool).0 - self.tool_radius < reach)
    }

    fn check(&self) -> Result<(), SimError> {
        for i in 0..3 {
            if !(self.q[i].is_finite() && self.qd[i].is_finite()) || self.qd[i].abs() > MAX_SPEED {
                return Err(SimError::Diverged { t_s: self.t, joint: i, q: self.q[i], qd: self.qd[i] });
            }
        }
        Ok(())
    }
}

impl Plant for DeltaPlant {
    fn dof(&self) -> usize {
        3
    }

    fn period_s(&self) -> f64 {
        self.dt
    }

    fn time_s(&self) -> f64 {
        self.t
    }

    fn reset(&mut self, q: &[f64]) -> Result<(), SimError> {
        if q.len() != 3 {
            return Err(SimError::WrongLength { what: "initial positions", expected: 3, got: q.len() });
        }
        self.q = Vector3::from_column_slice(q);
        self.qd = Vector3::zeros();
        self.t = 0.0;
        self.substeps_taken = 0;
        self.contact_force = 0.0;
        self.peak_contact_force = 0.0;
        self.peak_forces.iter_mut().for_each(|f| *f = 0.0);
        self.platform_force = Vector3::zeros();
        self.check()?;
        self.body.kinematics(&self.q, &self.qd, 0.0).map(|_| ()).map_err(|_| SimError::InvalidParameter {
            what: format!("Delta start pose {q:?} rad"),
            expected: "joint angles whose forearms close (forward kinematics defined)",
        })
    }

    fn step(&mut self, r: &[f64], d: &[f64]) -> Result<(), SimError> {
        if r.len() != 3 || d.len() != 3 {
            return Err(SimError::WrongLength {
                what: "motor references r / stiffness inputs d",
                expected: 3,
                got: r.len().min(d.len()),
            });
        }
        let r = [r[0], r[1], r[2]];
        let d = [d[0], d[1], d[2]];
        let start = if self.integration.stability_bound {
            self.evaluate::<true>(&self.q, &self.qd, &r, &d)?
        } else {
            self.evaluate::<false>(&self.q, &self.qd, &r, &d)?
        };
        let mut substeps =
            substeps_needed(self.dt, self.integration, start.rates, &self.body.joints, &self.qd, &start.qdd);
        if start.near_contact {
            substeps = substeps.max(CONTACT_SUBSTEPS);
        }
        self.substeps_taken += substeps as u64;
        let h = self.dt / substeps as f64;
        let (mut q, mut qd) = (self.q, self.qd);
        let (mut peak, mut last) = (0.0_f64, 0.0_f64);
        let mut peaks = std::mem::take(&mut self.peak_forces);
        peaks.fill(0.0);
        let mut now = std::mem::take(&mut self.forces_now);
        let mut failure = None;
        let this = &*self;
        let integrated = rk4_substeps(
            &mut q,
            &mut qd,
            start.qdd,
            h,
            substeps,
            |q, qd| this.evaluate::<false>(q, qd, &r, &d).map(|e| e.qdd),
            |q, qd| {
                if this.obstacles.is_empty() || failure.is_some() {
                    return;
                }
                match this.forces_at(q, qd, &mut now) {
                    Ok(total) => {
                        last = total;
                        peak = peak.max(total);
                        for (p, f) in peaks.iter_mut().zip(&now) {
                            *p = f64::max(*p, *f);
                        }
                    }
                    Err(e) => failure = Some(e),
                }
            },
        );
        // The buffers go back whatever happened (a failed step leaves zeros in them).
        self.peak_forces = peaks;
        self.forces_now = now;
        integrated?;
        if let Some(e) = failure {
            return Err(e);
        }
        self.q = q;
        self.qd = qd;
        self.t += self.dt;
        self.check()?;
        if self.obstacles.is_empty() {
            // The state must stay one the forearms close (with obstacles, the forces at the last
            // substep, at this very state, checked it).
            self.body.kinematics(&self.q, &self.qd, self.t)?;
        }
        // The last substep ends at the new state: its forces are the state's.
        self.contact_force = last;
        self.peak_contact_force = peak;
        Ok(())
    }

    fn positions(&self) -> &[f64] {
        self.q.as_slice()
    }

    fn velocities(&self) -> &[f64] {
        self.qd.as_slice()
    }

    fn contact_force_n(&self) -> f64 {
        self.contact_force
    }

    fn peak_contact_force_n(&self) -> f64 {
        self.peak_contact_force
    }

    fn contact_forces_n(&self) -> &[f64] {
        &self.peak_forces
    }

    fn substeps_since_reset(&self) -> u64 {
        self.substeps_taken
    }

    fn set_walls(&mut self, walls: Vec<Wall>) -> Result<(), SimError> {
        if walls.is_empty() {
            return Ok(());
        }
        Err(SimError::InvalidParameter {
            what: "walls on a Delta robot".into(),
            expected: "its obstacles, given with its parameters (planar walls are for chains)",
        })
    }

    fn end_effector(&self) -> Result<([f64; 3], [f64; 3]), SimError> {
        let k = self.body.kinematics(&self.q, &self.qd, self.t)?;
        Ok((k.p.into(), k.v.into()))
    }

    fn set_end_effector_force(&mut self, force_n: [f64; 3]) {
        self.platform_force = Vector3::from(force_n);
    }
}

/// The model side of the Delta robot.
#[derive(Debug, Clone)]
pub(crate) struct DeltaModel {
    pub body: DeltaBody,
}

impl Dynamics for DeltaModel {
    fn dof(&self) -> usize {
        3
    }

    fn inverse_dynamics(&self, q: &[f64], qd: &[f64], qdd: &[f64]) -> Vec<f64> {
        let v = |x: &[f64]| Vector3::from_fn(|i, _| x.get(i).copied().unwrap_or(0.0));
        let (q, qd, qdd) = (v(q), v(qd), v(qdd));
        match self.body.kinematics(&q, &qd, 0.0) {
            Ok(k) => (self.body.mass_matrix(&k) * qdd + self.body.bias(&q, &k)).as_slice().to_vec(),
            // Outside the workspace no torque holds the robot there.
            Err(_) => vec![f64::INFINITY; 3],
        }
    }

    fn inertia_diagonal(&self, q: &[f64]) -> Vec<f64> {
        let q = Vector3::from_fn(|i, _| q.get(i).copied().unwrap_or(0.0));
        match self.body.kinematics(&q, &Vector3::zeros(), 0.0) {
            Ok(k) => {
                let m = self.body.mass_matrix(&k);
                (0..3).map(|i| m[(i, i)]).collect()
            }
            Err(_) => self.body.arm_inertia.to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::obstacle::Shape;
    use crate::{build_model, build_plant, RobotParams};
    use pliant_model::{LinearSpring, QbmoveSpring, Spring, SpringModel};

    fn joint(spring: SpringModel, damping: f64) -> JointParams {
        JointParams {
            spring,
            damping_nms_per_rad: damping,
            coulomb_nm: 0.0,
            coulomb_smoothing_rad_per_s: 0.01,
            armature_kg_m2: 1e-4,
            parallel_spring: None,
        }
    }

    fn delta(spring: SpringModel, damping: f64, gravity: f64) -> DeltaParams {
        DeltaParams {
            geometry: DeltaGeometry::qb_delta(),
            upper_arm_mass_kg: 0.04,
            upper_arm_com_m: 0.045,
            upper_arm_inertia_kg_m2: 0.04 * 0.09 * 0.09 / 12.0,
            forearm_mass_kg: 0.02,
            platform_mass_kg: 0.15,
            tool_offset_m: [0.0, 0.0, -0.01],
            tool_radius_m: 0.005,
            gravity_m_per_s2: gravity,
            joints: vec![joint(spring, damping); 3],
            obstacles: Vec::new(),
        }
    }

    fn linear() -> SpringModel {
        SpringModel::Linear(LinearSpring { stiffness_nm_per_rad: 1.0, max_deflection_rad: 1.0 })
    }

    /// Kinetic, gravitational and spring energy at `r` held and `d = 0`, from the kinematics alone
    /// (platform velocity by finite differences of the forward kinematics).
    fn energy(p: &DeltaParams, r: [f64; 3], q: &[f64], qd: &[f64]) -> f64 {
        let body = DeltaBody::new(p);
        let g = &p.geometry;
        let qa = [q[0], q[1], q[2]];
        let pos = g.forward(qa).unwrap();
        let h = 1e-6;
        let (mut ahead, mut behind) = (qa, qa);
        for i in 0..3 {
            ahead[i] += h * qd[i];
            behind[i] -= h * qd[i];
        }
        let (pa, pb) = (g.forward(ahead).unwrap(), g.forward(behind).unwrap());
        let v2: f64 = (0..3).map(|k| ((pa[k] - pb[k]) / (2.0 * h)).powi(2)).sum();
        let mut e = 0.5 * body.platform_mass * v2 + body.platform_mass * p.gravity_m_per_s2 * pos[2];
        for i in 0..3 {
            e += 0.5 * body.arm_inertia[i] * qd[i] * qd[i] - body.arm_gravity * q[i].sin();
            e += match p.joints[i].spring {
                SpringModel::Linear(s) => 0.5 * s.stiffness_nm_per_rad * (q[i] - r[i]).powi(2),
                SpringModel::Qbmove(s) => {
                    let x = q[i] - r[i];
                    2.0 * s.k_nm * ((s.a_per_rad * x).cosh() - 1.0) / s.a_per_rad + 0.5 * s.m_nm_per_rad * x * x
                }
            };
        }
        e
    }

    #[test]
    fn energy_is_conserved_without_friction_and_contacts() {
        for spring in [linear(), SpringModel::Qbmove(QbmoveSpring::default())] {
            let p = delta(spring, 0.0, 9.81);
            let mut plant = build_plant(&RobotParams::Delta(p.clone()), 1e-3, Integration::default()).unwrap();
            let r = [0.5, 0.5, 0.5];
            plant.reset(&[0.2, 0.8, 0.4]).unwrap();
            let e0 = energy(&p, r, plant.positions(), plant.velocities());
            let (mut worst, mut swing) = (0.0_f64, 0.0_f64);
            for _ in 0..3000 {
                plant.step(&r, &[0.0; 3]).unwrap();
                let e = energy(&p, r, plant.positions(), plant.velocities());
                worst = worst.max((e - e0).abs());
                swing = swing.max(plant.velocities().iter().fold(0.0_f64, |m, v| m.max(v.abs())));
            }
            // Finite differences of the kinematics limit the energy's own accuracy to ~1e-9 J.
            let scale: f64 = 0.3 * 0.3;
            eprintln!("{spring:?}: energy drift {worst:.2e} J over 3 s, peak speed {swing:.2} rad/s");
            assert!(swing > 1.0, "the robot hardly moved: {swing} rad/s");
            assert!(worst < 1e-6 * scale.max(e0.abs()), "energy drift {worst:e} J (E0 = {e0} J)");
        }
    }

    /// Settles at `r` held with damping; returns the plant.
    fn settle(p: &DeltaParams, r: [f64; 3], q0: [f64; 3]) -> Box<dyn Plant> {
        let mut plant = build_plant(&RobotParams::Delta(p.clone()), 1e-3, Integration::default()).unwrap();
        plant.reset(&q0).unwrap();
        for _ in 0..8000 {
            plant.step(&r, &[0.0; 3]).unwrap();
        }
        assert!(plant.velocities().iter().all(|v| v.abs() < 1e-7), "not at rest: {:?}", plant.velocities());
        plant
    }

    /// `J` by central differences of the forward kinematics.
    fn jacobian_fd(g: &DeltaGeometry, q: [f64; 3]) -> [[f64; 3]; 3] {
        let mut j = [[0.0; 3]; 3];
        let h = 1e-7;
        for c in 0..3 {
            let (mut a, mut b) = (q, q);
            a[c] += h;
            b[c] -= h;
            let (pa, pb) = (g.forward(a).unwrap(), g.forward(b).unwrap());
            for r in 0..3 {
                j[r][c] = (pa[r] - pb[r]) / (2.0 * h);
            }
        }
        j
    }

    #[test]
    fn static_equilibrium_balances_the_weights_through_the_jacobian() {
        // At rest: spring torque = g_arm cos q + J^T F, F the platform's weight (downwards)
        // plus the contact force.
        let spring = SpringModel::Qbmove(QbmoveSpring::default());
        let mut p = delta(spring, 0.05, 9.81);
        let g = p.geometry;
        let r = [0.3, 0.45, 0.6];
        let body = DeltaBody::new(&p);
        let check = |plant: &dyn Plant, force: [f64; 3]| {
            let q = [plant.positions()[0], plant.positions()[1], plant.positions()[2]];
            let j = jacobian_fd(&g, q);
            for i in 0..3 {
                let spring_torque = spring.torque(q[i] - r[i], 0.0);
                let by_hand = body.arm_gravity * q[i].cos() + (0..3).map(|k| j[k][i] * force[k]).sum::<f64>();
                assert!(
                    (spring_torque - by_hand).abs() < 1e-6,
                    "joint {i}: spring {spring_torque} N·m vs J^T F + arm gravity {by_hand} N·m"
                );
            }
        };
        let weight = [0.0, 0.0, -body.platform_mass * 9.81];
        let free = settle(&p, r, r);
        check(free.as_ref(), weight);
        // The same pose pressed onto a block: the contact's upward force enters J^T F too.
        let tool_z = g.forward([free.positions()[0], free.positions()[1], free.positions()[2]]).unwrap()[2] - 0.01;
        p.obstacles = vec![Obstacle {
            name: "table".into(),
            shape: Shape::Block { min_m: [-0.2, -0.2, -0.5], max_m: [0.2, 0.2, tool_z - 0.003] },
            stiffness_n_per_m1_5: 2e5,
            damping_s_per_m: 1.0,
        }];
        let mut r_down = r;
        r_down.iter_mut().for_each(|x| *x += 0.15);
        let pressed = settle(&p, r_down, r);
        let f = pressed.contact_force_n();
        assert!(f > 0.5, "contact force {f} N");
        assert_eq!(pressed.contact_forces_n(), &[pressed.peak_contact_force_n()]);
        let check_pressed = |plant: &dyn Plant| {
            let q = [plant.positions()[0], plant.positions()[1], plant.positions()[2]];
            let j = jacobian_fd(&g, q);
            for i in 0..3 {
                let spring_torque = spring.torque(q[i] - r_down[i], 0.0);
                let by_hand = body.arm_gravity * q[i].cos() + j[2][i] * (f + weight[2]);
                assert!((spring_torque - by_hand).abs() < 1e-6, "joint {i}: {spring_torque} vs {by_hand}");
            }
        };
        check_pressed(pressed.as_ref());
    }

    #[test]
    fn a_force_on_the_platform_enters_through_the_jacobian_and_the_end_effector_is_the_platform() {
        let spring = SpringModel::Qbmove(QbmoveSpring::default());
        let p = delta(spring, 0.05, 9.81);
        let g = p.geometry;
        let body = DeltaBody::new(&p);
        let r = [0.3, 0.45, 0.6];
        let pull = [1.5, -0.5, 2.0];
        let mut plant = build_plant(&RobotParams::Delta(p.clone()), 1e-3, Integration::default()).unwrap();
        plant.reset(&r).unwrap();
        plant.set_end_effector_force(pull);
        for _ in 0..8000 {
            plant.step(&r, &[0.0; 3]).unwrap();
        }
        let q = [plant.positions()[0], plant.positions()[1], plant.positions()[2]];
        let j = jacobian_fd(&g, q);
        let force = [pull[0], pull[1], pull[2] - body.platform_mass * 9.81];
        for i in 0..3 {
            let spring_torque = spring.torque(q[i] - r[i], 0.0);
            let by_hand = body.arm_gravity * q[i].cos() + (0..3).map(|k| j[k][i] * force[k]).sum::<f64>();
            assert!((spring_torque - by_hand).abs() < 1e-6, "joint {i}: {spring_torque} vs {by_hand}");
        }
        let (ee, v) = plant.end_effector().unwrap();
        assert_eq!(ee, g.forward(q).unwrap());
        assert!(v.iter().all(|x| x.abs() < 1e-6));
        // A reset lets go.
        plant.reset(&r).unwrap();
        let settled = settle(&p, r, r);
        for _ in 0..8000 {
            plant.step(&r, &[0.0; 3]).unwrap();
        }
        assert!((plant.positions()[0] - settled.positions()[0]).abs() < 1e-9);
    }

    #[test]
    fn linearised_natural_frequencies_match_the_eigenvalues() {
        // No gravity, no damping: about the rest pose at r, M(q) x'' = -K x with K the springs'
        // stiffness. Each mode of K v = w^2 M v, excited alone, oscillates at w.
        let spring = SpringModel::Qbmove(QbmoveSpring::default());
        let p = delta(spring, 0.0, 0.0);
        let r = [0.3, 0.6, 0.45];
        let model = build_model(&RobotParams::Delta(p.clone())).unwrap();
        let _ = model.dof();
        let body = DeltaBody::new(&p);
        let k = body.kinematics(&Vector3::from(r), &Vector3::zeros(), 0.0).unwrap();
        let m = body.mass_matrix(&k);
        let sigma = spring.stiffness(0.0, 0.0);
        // Symmetric form: L^-1 K L^-T with M = L L^T.
        let l = m.cholesky().unwrap().l();
        let l_inv = l.try_inverse().unwrap();
        let eig = (l_inv * l_inv.transpose() * sigma).symmetric_eigen();
        for mode in 0..3 {
            let w = eig.eigenvalues[mode].sqrt();
            let v = l_inv.transpose() * eig.eigenvectors.column(mode);
            let amp = 1e-4 / v.amax();
            let mut plant = build_plant(&RobotParams::Delta(p.clone()), 1e-4, Integration::fixed(1)).unwrap();
            let start: Vec<f64> = (0..3).map(|i| r[i] + amp * v[i]).collect();
            plant.reset(&start).unwrap();
            // Project the motion on the mode (M-orthogonal) and time its zero crossings.
            let mv = m * v;
            let coord = |q: &[f64]| (0..3).map(|i| (q[i] - r[i]) * mv[i]).sum::<f64>();
            let (mut last, mut crossings, mut first, mut t_last) = (coord(plant.positions()), 0, None, 0.0);
            let steps = (12.0 * std::f64::consts::TAU / w / 1e-4) as usize;
            for j in 1..=steps {
                plant.step(&r, &[0.0; 3]).unwrap();
                let x = coord(plant.positions());
                if x.signum() != last.signum() {
                    // Interpolate the crossing inside the step.
                    let t = (j as f64 - x.abs() / (x - last).abs()) * 1e-4;
                    first.get_or_insert(t);
                    t_last = t;
                    crossings += 1;
                }
                last = x;
            }
            let measured = std::f64::consts::PI * (crossings - 1) as f64 / (t_last - first.unwrap());
            eprintln!("mode {mode}: w = {w:.3} rad/s predicted, {measured:.3} measured");
            assert!(crossings >= 20, "{crossings} crossings");
            assert!((measured - w).abs() < 2e-3 * w, "mode {mode}: {measured} vs {w} rad/s");
        }
    }

    #[test]
    fn an_obstacle_blocks_the_platform_without_tunnelling_and_reports_its_force() {
        let spring = SpringModel::Qbmove(QbmoveSpring::default());
        let mut p = delta(spring, 0.02, 9.81);
        let g = p.geometry;
        let q0 = g.inverse([0.0, -0.04, -0.15]).unwrap();
        let goal = g.inverse([0.0, 0.04, -0.15]).unwrap();
        p.obstacles = vec![
            Obstacle {
                name: "far".into(),
                shape: Shape::Column { centre_m: [0.06, 0.06], radius_m: 0.005, top_z_m: -0.1 },
                stiffness_n_per_m1_5: 1e6,
                damping_s_per_m: 0.5,
            },
            Obstacle {
                name: "wall".into(),
                shape: Shape::Block { min_m: [-0.1, -0.004, -0.3], max_m: [0.1, 0.004, -0.1] },
                stiffness_n_per_m1_5: 1e6,
                damping_s_per_m: 0.5,
            },
        ];
        let mut plant = build_plant(&RobotParams::Delta(p.clone()), 1e-3, Integration::default()).unwrap();
        plant.reset(&q0).unwrap();
        // Drive through the wall: the references ramp over 1 s to beyond the goal.
        let target: Vec<f64> = (0..3).map(|i| goal[i] + 0.5 * (goal[i] - q0[i])).collect();
        let (mut deepest, mut peak) = (f64::INFINITY, 0.0_f64);
        for j in 0..3000 {
            let s = (j as f64 / 1000.0).min(1.0);
            let r: Vec<f64> = (0..3).map(|i| q0[i] + s * (target[i] - q0[i])).collect();
            plant.step(&r, &[0.2; 3]).unwrap();
            let q = plant.positions();
            let pos = g.forward([q[0], q[1], q[2]]).unwrap();
            let tool = [pos[0], pos[1], pos[2] - 0.01];
            deepest = deepest.min(p.obstacles[1].shape.distance(tool).0);
            peak = peak.max(plant.contact_forces_n()[1]);
            assert_eq!(plant.contact_forces_n()[0], 0.0);
            assert!(tool[1] < 0.0, "the tool passed through the wall: {tool:?}");
        }
        // Pressed with tens of newtons (near the workspace's edge the arms have a large mechanical
        // advantage along y), penetrating a few millimetres at most.
        assert!(peak > 1.0, "peak force {peak} N");
        assert!(deepest > 0.005 - 3e-3, "penetration {} m", 0.005 - deepest);
        assert!((plant.contact_force_n() - plant.contact_forces_n()[1]).abs() < 0.5);
    }

    #[test]
    fn rejects_bad_parameters_and_walls() {
        let mut p = delta(linear(), 0.0, 9.81);
        p.joints.pop();
        assert!(build_plant(&RobotParams::Delta(p), 1e-3, Integration::default()).is_err());
        let mut p = delta(linear(), 0.0, 9.81);
        p.platform_mass_kg = 0.0;
        let err = build_plant(&RobotParams::Delta(p), 1e-3, Integration::default()).unwrap_err();
        assert!(err.to_string().contains("platform_mass_kg"), "{err}");
        let p = delta(linear(), 0.0, 9.81);
        let mut plant = build_plant(&RobotParams::Delta(p), 1e-3, Integration::default()).unwrap();
        assert!(plant.set_walls(vec![Wall::radial(0, 0.1, 0.0, 1e6, 0.0)]).is_err());
        assert!(plant.reset(&[f64::NAN, 0.0, 0.0]).is_err());
    }
}
