//! The plant seam and its simulated implementation.
//!
//! Integration: classical RK4 with `substeps` equal steps per control period, the inputs `r`, `d`
//! held constant over the period (zero-order hold, as a motor driver does). Accuracy (tested):
//! a 3-link qbmove chain under gravity driven for 2 s at 1 ms with 1 substep stays within 2e-7 rad
//! of a 64-substep reference; a frictionless 1-, 3- and 6-link chain with springs keeps its energy
//! within 5e-4 of its value over 5 s of chaotic swinging at 1 substep, 5e-6 at 4. Contact is stiff and needs substeps (the impact
//! configs use 10).

use crate::chain::{Chain, Kinematics};
use crate::contact::Wall;
use crate::{ChainParams, SimError, MAX_LINKS};
use nalgebra::SVector;

/// What a joint controller drives: per-joint motor references `r` (rad) and stiffness inputs `d`,
/// one control period at a time; per-joint positions (rad) and velocities (rad/s) come out.
/// Hardware drivers implement the same seam.
pub trait Plant: Send + std::fmt::Debug {
    /// Number of joints.
    fn dof(&self) -> usize;
    /// Control period, s.
    fn period_s(&self) -> f64;
    /// Time since the last reset, s.
    fn time_s(&self) -> f64;
    /// Puts the robot at rest at `q` (rad) and the clock at 0.
    fn reset(&mut self, q: &[f64]) -> Result<(), SimError>;
    /// Advances one control period with `r`, `d` held.
    fn step(&mut self, r: &[f64], d: &[f64]) -> Result<(), SimError>;
    /// Joint positions, rad.
    fn positions(&self) -> &[f64];
    /// Joint velocities, rad/s.
    fn velocities(&self) -> &[f64];
    /// Total normal force of all contacts at the end of the last step, N.
    fn contact_force_n(&self) -> f64;
    /// The largest total normal force over the substeps of the last step, N.
    fn peak_contact_force_n(&self) -> f64 {
        self.contact_force_n()
    }
    /// The motor references that reached the actuator in the last step, when a decorator may
    /// have changed them (`None`: as commanded).
    fn applied_references(&self) -> Option<&[f64]> {
        None
    }
    /// Replaces the obstacles.
    fn set_walls(&mut self, walls: Vec<Wall>) -> Result<(), SimError>;
    /// Rigid-body inverse dynamics `M(q) q'' + C(q, q') q' + G(q)` (N·m), e.g. to check that a
    /// reference is within the springs' reach or to find holding torques (`q' = q'' = 0`).
    fn inverse_dynamics(&self, q: &[f64], qd: &[f64], qdd: &[f64]) -> Vec<f64>;
    /// The diagonal of the mass matrix at `q` (kg·m²), including armature.
    fn inertia_diagonal(&self, q: &[f64]) -> Vec<f64>;
    /// Commands altered by safety decorators since the last reset (0 for a bare plant).
    fn clamped_ticks(&self) -> u64 {
        0
    }
}

/// Builds the simulated plant of `params` with control period `period_s` and `substeps` RK4 steps
/// per period.
pub fn build_plant(params: &ChainParams, period_s: f64, substeps: usize) -> Result<Box<dyn Plant>, SimError> {
    params.validate()?;
    if !(period_s > 0.0 && period_s.is_finite()) || substeps == 0 {
        return Err(SimError::InvalidParameter {
            what: format!("period {period_s} s with {substeps} substeps"),
            expected: "period > 0 and at least 1 substep",
        });
    }
    fn make<const N: usize>(p: &ChainParams, dt: f64, sub: usize) -> Box<dyn Plant> {
        Box::new(ChainPlant::<N>::new(Chain::new(p), dt, sub))
    }
    Ok(match params.links.len() {
        1 => make::<1>(params, period_s, substeps),
        2 => make::<2>(params, period_s, substeps),
        3 => make::<3>(params, period_s, substeps),
        4 => make::<4>(params, period_s, substeps),
        5 => make::<5>(params, period_s, substeps),
        6 => make::<6>(params, period_s, substeps),
        7 => make::<7>(params, period_s, substeps),
        MAX_LINKS => make::<MAX_LINKS>(params, period_s, substeps),
        n => unreachable!("validated chain length {n}"),
    })
}

/// Speed beyond which the state is taken to have blown up, rad/s.
const MAX_SPEED: f64 = 1e4;

#[derive(Debug, Clone)]
struct ChainPlant<const N: usize> {
    chain: Chain<N>,
    q: SVector<f64, N>,
    qd: SVector<f64, N>,
    t: f64,
    dt: f64,
    substeps: usize,
    walls: Vec<Wall>,
    contact_force: f64,
    peak_contact_force: f64,
}

impl<const N: usize> ChainPlant<N> {
    fn new(chain: Chain<N>, dt: f64, substeps: usize) -> Self {
        Self {
            chain,
            q: SVector::zeros(),
            qd: SVector::zeros(),
            t: 0.0,
            dt,
            substeps,
            walls: Vec::new(),
            contact_force: 0.0,
            peak_contact_force: 0.0,
        }
    }

    /// Contact torques `J^T F` of all walls, and the total normal force.
    fn contact(&self, k: &Kinematics<N>, qd: &SVector<f64, N>) -> (SVector<f64, N>, f64) {
        let mut tau = SVector::zeros();
        let mut total = 0.0;
        for w in &self.walls {
            let p = Chain::<N>::point_on_link(k, w.link, w.probe_m);
            // Probe velocity: sum over joints k <= link of q_k' z x (p - p_k).
            let mut v = [0.0, 0.0];
            for j in 0..=w.link {
                let r = [p[0] - k.p[j][0], p[1] - k.p[j][1]];
                v[0] -= qd[j] * r[1];
                v[1] += qd[j] * r[0];
            }
            let f = w.normal_force(p, v);
            if f > 0.0 {
                total += f;
                let force = [-f * w.normal[0], -f * w.normal[1]];
                for j in 0..=w.link {
                    let r = [p[0] - k.p[j][0], p[1] - k.p[j][1]];
                    tau[j] += r[0] * force[1] - r[1] * force[0];
                }
            }
        }
        (tau, total)
    }

    /// `q''` and the contact force at a state, inputs held.
    #[inline]
    fn accel(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        r: &[f64; N],
        d: &[f64; N],
    ) -> Result<(SVector<f64, N>, f64), SimError> {
        let k = self.chain.kinematics(q);
        let m = self.chain.mass_matrix(&k);
        let bias = self.chain.inverse_dynamics(&k, qd, &SVector::zeros(), true);
        let mut tau = self.chain.joint_torques(q, qd, r, d) - bias;
        let mut force = 0.0;
        if !self.walls.is_empty() {
            let (tc, f) = self.contact(&k, qd);
            tau += tc;
            force = f;
        }
        let Some(chol) = m.cholesky() else {
            // A non-finite state reaches the mass matrix first: name the joint.
            return Err(self.non_finite(q, qd).unwrap_or(SimError::SingularMassMatrix { t_s: self.t }));
        };
        let qdd = chol.solve(&tau);
        if let Some(i) = (0..N).find(|&i| !qdd[i].is_finite()) {
            return Err(SimError::Diverged { t_s: self.t, joint: i, q: q[i], qd: qd[i] });
        }
        Ok((qdd, force))
    }

    /// The first joint whose position or velocity is not finite, as an error.
    fn non_finite(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> Option<SimError> {
        (0..N).find(|&i| !(q[i].is_finite() && qd[i].is_finite())).map(|i| SimError::Diverged {
            t_s: self.t,
            joint: i,
            q: q[i],
            qd: qd[i],
        })
    }

    fn check(&self) -> Result<(), SimError> {
        for i in 0..N {
            if !(self.q[i].is_finite() && self.qd[i].is_finite()) || self.qd[i].abs() > MAX_SPEED {
                return Err(SimError::Diverged { t_s: self.t, joint: i, q: self.q[i], qd: self.qd[i] });
            }
        }
        Ok(())
    }
}

impl<const N: usize> Plant for ChainPlant<N> {
    fn dof(&self) -> usize {
        N
    }

    fn period_s(&self) -> f64 {
        self.dt
    }

    fn time_s(&self) -> f64 {
        self.t
    }

    fn reset(&mut self, q: &[f64]) -> Result<(), SimError> {
        if q.len() != N {
            return Err(SimError::WrongLength { what: "initial positions", expected: N, got: q.len() });
        }
        self.q = SVector::from_column_slice(q);
        self.qd = SVector::zeros();
        self.t = 0.0;
        self.contact_force = 0.0;
        self.peak_contact_force = 0.0;
        self.check()
    }

    fn step(&mut self, r: &[f64], d: &[f64]) -> Result<(), SimError> {
        if r.len() != N || d.len() != N {
            return Err(SimError::WrongLength {
                what: "motor references r / stiffness inputs d",
                expected: N,
                got: r.len().min(d.len()),
            });
        }
        let r: [f64; N] = std::array::from_fn(|i| r[i]);
        let d: [f64; N] = std::array::from_fn(|i| d[i]);
        let h = self.dt / self.substeps as f64;
        let (mut q, mut qd) = (self.q, self.qd);
        let mut peak = 0.0_f64;
        for _ in 0..self.substeps {
            let (a1, _) = self.accel(&q, &qd, &r, &d)?;
            let (q2, v2) = (q + qd * (0.5 * h), qd + a1 * (0.5 * h));
            let (a2, _) = self.accel(&q2, &v2, &r, &d)?;
            let (q3, v3) = (q + v2 * (0.5 * h), qd + a2 * (0.5 * h));
            let (a3, _) = self.accel(&q3, &v3, &r, &d)?;
            let (q4, v4) = (q + v3 * h, qd + a3 * h);
            let (a4, _) = self.accel(&q4, &v4, &r, &d)?;
            q += (qd + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0);
            qd += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
            if !self.walls.is_empty() {
                let k = self.chain.kinematics(&q);
                peak = peak.max(self.contact(&k, &qd).1);
            }
        }
        self.q = q;
        self.qd = qd;
        self.t += self.dt;
        self.check()?;
        if !self.walls.is_empty() {
            let k = self.chain.kinematics(&self.q);
            self.contact_force = self.contact(&k, &self.qd).1;
        }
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

    fn set_walls(&mut self, walls: Vec<Wall>) -> Result<(), SimError> {
        for w in &walls {
            w.validate(N)?;
        }
        self.walls = walls;
        Ok(())
    }

    fn inverse_dynamics(&self, q: &[f64], qd: &[f64], qdd: &[f64]) -> Vec<f64> {
        let v = |x: &[f64]| SVector::<f64, N>::from_fn(|i, _| x.get(i).copied().unwrap_or(0.0));
        let k = self.chain.kinematics(&v(q));
        self.chain.inverse_dynamics(&k, &v(qd), &v(qdd), true).as_slice().to_vec()
    }

    fn inertia_diagonal(&self, q: &[f64]) -> Vec<f64> {
        let q = SVector::<f64, N>::from_fn(|i, _| q.get(i).copied().unwrap_or(0.0));
        let m = self.chain.mass_matrix(&self.chain.kinematics(&q));
        (0..N).map(|i| m[(i, i)]).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{JointParams, LinkParams};
    use approx::assert_relative_eq;
    use pliant_model::{LinearSpring, QbmoveSpring, Spring, SpringModel};

    fn chain(n: usize, spring: SpringModel, damping: f64, gravity: f64) -> ChainParams {
        ChainParams {
            links: (0..n)
                .map(|_| LinkParams {
                    length_m: 0.09,
                    mass_kg: 0.25,
                    com_m: 0.045,
                    inertia_kg_m2: 0.25 * 0.0081 / 12.0,
                })
                .collect(),
            joints: (0..n)
                .map(|_| JointParams {
                    spring,
                    damping_nms_per_rad: damping,
                    coulomb_nm: 0.0,
                    coulomb_smoothing_rad_per_s: 0.01,
                    armature_kg_m2: 0.0,
                    parallel_spring: None,
                })
                .collect(),
            gravity_m_per_s2: gravity,
            base_angle_rad: -std::f64::consts::FRAC_PI_2,
        }
    }

    /// Kinetic + gravitational + spring energy of a chain with linear springs of stiffness k.
    fn energy(p: &ChainParams, k: f64, q: &[f64], qd: &[f64]) -> f64 {
        let mut phi = p.base_angle_rad;
        let (mut x, mut y, mut vx, mut vy, mut w) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let mut e = 0.0;
        for i in 0..q.len() {
            phi += q[i];
            w += qd[i];
            let l = &p.links[i];
            let (s, c) = phi.sin_cos();
            let (cx, cy) = (x + l.com_m * c, y + l.com_m * s);
            let (cvx, cvy) = (vx - w * l.com_m * s, vy + w * l.com_m * c);
            e += 0.5 * l.mass_kg * (cvx * cvx + cvy * cvy)
                + 0.5 * l.inertia_kg_m2 * w * w
                + l.mass_kg * p.gravity_m_per_s2 * cy;
            e += 0.5 * k * q[i] * q[i];
            let _ = cx;
            x += l.length_m * c;
            y += l.length_m * s;
            vx -= w * l.length_m * s;
            vy += w * l.length_m * c;
        }
        e
    }

    #[test]
    fn energy_is_conserved_without_friction() {
        let spring = SpringModel::Linear(LinearSpring { stiffness_nm_per_rad: 1.0, max_deflection_rad: 1.0 });
        // Hanging chains released from a bent pose swing chaotically: a hard test of the step.
        for n in [1, 3, 6] {
            let p = chain(n, spring, 0.0, 9.81);
            let drift = |sub: usize| {
                let mut plant = build_plant(&p, 1e-3, sub).unwrap();
                let q0: Vec<f64> = (0..n).map(|i| if i % 2 == 0 { 0.4 } else { -0.3 }).collect();
                plant.reset(&q0).unwrap();
                let e0 = energy(&p, 1.0, plant.positions(), plant.velocities());
                let zeros = vec![0.0; n];
                let mut worst = 0.0_f64;
                for _ in 0..5000 {
                    plant.step(&zeros, &zeros).unwrap();
                    worst = worst.max((energy(&p, 1.0, plant.positions(), plant.velocities()) - e0).abs());
                }
                worst / e0.abs()
            };
            let (one, four) = (drift(1), drift(4));
            assert!(one < 5e-4, "{n} links, 1 substep: relative energy drift {one:e}");
            assert!(four < 5e-6, "{n} links, 4 substeps: relative energy drift {four:e}");
        }
    }

    #[test]
    fn one_substep_matches_a_fine_reference() {
        let p = chain(3, SpringModel::Qbmove(QbmoveSpring::default()), 0.02, 9.81);
        let run = |sub: usize| {
            let mut plant = build_plant(&p, 1e-3, sub).unwrap();
            plant.reset(&[0.26, -0.26, 0.26]).unwrap();
            let d = [0.1, 0.2, 0.3];
            for j in 0..2000 {
                let t = j as f64 * 1e-3;
                let r = [0.3 * (2.0 * t).sin(), 0.0, -0.2];
                plant.step(&r, &d).unwrap();
            }
            plant.positions().to_vec()
        };
        let (coarse, fine) = (run(1), run(64));
        for i in 0..3 {
            assert!((coarse[i] - fine[i]).abs() < 2e-7, "joint {i}: {} vs {}", coarse[i], fine[i]);
        }
    }

    #[test]
    fn a_wall_stops_the_link_and_reports_force() {
        let spring = SpringModel::Qbmove(QbmoveSpring::default());
        let mut p = chain(1, spring, 0.01, 0.0);
        p.base_angle_rad = 0.0;
        let mut plant = build_plant(&p, 1e-3, 10).unwrap();
        plant.set_walls(vec![Wall::radial(0, 0.09, 0.3, 2e6, 0.5)]).unwrap();
        plant.reset(&[0.0]).unwrap();
        for _ in 0..3000 {
            plant.step(&[0.5], &[0.0]).unwrap();
        }
        // At rest against the bar: spring torque balanced by the contact force at 0.09 m.
        let q = plant.positions()[0];
        // Penetration ~1e-4 m at 2 N: the probe sits about 1.1e-3 rad past the bar.
        assert!(q > 0.3 && q < 0.302, "q = {q}");
        let torque = QbmoveSpring::default().torque(0.5 - q, 0.0);
        assert_relative_eq!(plant.contact_force_n() * 0.09, torque, max_relative = 1e-3);
    }

    #[test]
    fn blow_up_names_time_and_joint() {
        let spring = SpringModel::Linear(LinearSpring { stiffness_nm_per_rad: 1e9, max_deflection_rad: 1.0 });
        let p = chain(2, spring, 0.0, 0.0);
        let mut plant = build_plant(&p, 1e-3, 1).unwrap();
        plant.reset(&[0.1, 0.1]).unwrap();
        let err = (0..100).find_map(|_| plant.step(&[0.0, 0.0], &[0.0, 0.0]).err()).unwrap();
        assert!(matches!(err, SimError::Diverged { .. }), "{err}");
        assert!(err.to_string().contains("joint"), "{err}");
    }

    #[test]
    fn rejects_wrong_lengths_and_bad_chains() {
        let spring = SpringModel::default();
        let mut plant = build_plant(&chain(2, spring, 0.0, 0.0), 1e-3, 1).unwrap();
        assert!(plant.reset(&[0.0]).is_err());
        assert!(plant.step(&[0.0], &[0.0, 0.0]).is_err());
        assert!(build_plant(&chain(9, spring, 0.0, 0.0), 1e-3, 1).is_err());
        let mut bad = chain(1, spring, 0.0, 0.0);
        bad.links[0].mass_kg = -1.0;
        assert!(build_plant(&bad, 1e-3, 1).unwrap_err().to_string().contains("joint 0"));
    }
}
