//! The plant seam and its simulated implementation.
//!
//! Integration: classical RK4 with equal substeps per control period, the inputs `r`, `d` held
//! constant over the period (zero-order hold, as a motor driver does). The number of substeps is
//! [`Integration::min_substeps`], raised where the bounds at the period's start state ask for more
//! ([`Integration::stability_bound`], on by default): see `ChainPlant::rate_bounds` for the
//! eigenvalue bounds, `ChainPlant::substeps` for the rule, and [`STABLE_STEP`],
//! [`OSCILLATION_STEP`], [`FRICTION_STEP`] for the steps they allow. Near rest the smoothed Coulomb friction
//! `f_c tanh(q'/v_s)` is a damper of slope `f_c / v_s` (2 N·m·s/rad for 20 mN·m at 0.01 rad/s),
//! far stiffer than the joint's viscous damping: on light distal links of a chain a fixed 1 ms
//! step is beyond RK4's stability limit there, and sticking joints creep instead of sticking.
//! Accuracy, as the maximum over a whole trial with friction on, is tested for every shipped
//! config (`tests/it/accuracy.rs` of `pliant-experiment`).

use crate::chain::{Chain, Kinematics};
use crate::contact::Wall;
use crate::delta::DeltaPlant;
use crate::{ChainParams, JointParams, RobotParams, SimError, MAX_LINKS};
use nalgebra::{Cholesky, Const, SVector};

/// The simulation of a robot: motor references `r` (rad) and stiffness inputs `d` held over one
/// control period at a time; true positions (rad), velocities (rad/s) and contact forces out;
/// obstacles placed at will. This is what only a simulator can do: controllers drive it through
/// the actuator seam ([`crate::SimActuator`]), and the model side ([`crate::Dynamics`]) answers
/// what gain design asks of a model.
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
    /// Per obstacle (a Delta robot's, in its parameters' order; empty for a chain), the largest
    /// normal force over the substeps of the last step, N.
    fn contact_forces_n(&self) -> &[f64] {
        &[]
    }
    /// Replaces the obstacles.
    fn set_walls(&mut self, walls: Vec<Wall>) -> Result<(), SimError>;
    /// Integrator substeps taken since the last reset (0 where the plant does not integrate).
    fn substeps_since_reset(&self) -> u64 {
        0
    }
    /// The end effector's position (m) and velocity (m/s) in the base frame: a chain's tip (the
    /// end of its last link, in its plane: `z` = 0), a Delta robot's platform centre.
    fn end_effector(&self) -> Result<([f64; 3], [f64; 3]), SimError>;
    /// A force on the end effector, N in the base frame (a chain takes `x`, `y`: its plane),
    /// held over the coming steps until changed; a reset clears it. What a hand pulling the
    /// robot, or a load hung on it, applies.
    fn set_end_effector_force(&mut self, force_n: [f64; 3]);
}

/// How a control period is split into RK4 substeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Integration {
    /// Substeps per control period, at least this many (>= 1).
    pub min_substeps: usize,
    /// Raise the count, period by period, to what the bounds at the period's start ask for
    /// (damping rate, oscillation, friction transition; at most [`MAX_SUBSTEPS`]).
    pub stability_bound: bool,
}

impl Integration {
    /// Exactly `substeps` per period, whatever the state (for benchmarks and comparisons).
    pub fn fixed(substeps: usize) -> Self {
        Self { min_substeps: substeps, stability_bound: false }
    }

    /// At least `min_substeps` per period, more where the stability bound asks for them.
    pub fn bounded(min_substeps: usize) -> Self {
        Self { min_substeps, stability_bound: true }
    }
}

impl Default for Integration {
    /// At least 1 substep, more where the stability bound asks for them.
    fn default() -> Self {
        Self::bounded(1)
    }
}

/// The largest `h * rho_B` a substep of length `h` may have, `rho_B = tr(M^-1 B)` the damping
/// rate bound. RK4's stability region holds
/// the left half-disc of radius 2.6 (it reaches 2.785 on the negative real axis, 2.83 on the
/// imaginary one), and the trace bound of `ChainPlant::rate_bounds` sits above the true
/// spectral radius (up to N times), so 2.0 keeps every mode inside the region with a margin.
/// Chosen by measurement against a 256-substep reference, friction on, maximum over the whole
/// trial (`pliant-experiment`'s `tests/it/accuracy.rs`): 2.0 gives at most 7e-9 rad on the shipped
/// configs with 4.3 substeps per period on the 3-joint chain; 1.0 gives 2e-10 with 8.3; 2.5
/// gives 4e-8 with 4.0.
pub const STABLE_STEP: f64 = 2.0;

/// The largest `h * omega` a substep may have, `omega = sqrt(tr(M^-1 K))` the bound on the
/// fastest oscillation: an accuracy bound, not a stability one (RK4 loses about
/// `(h omega)^6 / 72` of an undamped oscillation's energy per step).
pub const OSCILLATION_STEP: f64 = 0.15;

/// The longest substep, in units of `v_s / |q''|`, while a joint's velocity crosses the smoothed
/// Coulomb friction's transition `|q'| < v_s` (see `ChainPlant::substeps`).
pub const FRICTION_STEP: f64 = 1.0;

/// The most substeps the stability bound may ask for in one control period.
pub const MAX_SUBSTEPS: usize = 256;

/// The substeps for a control period of `dt` from the evaluation at its start: the rate bounds
/// `(tr(M^-1 B), sqrt(tr(M^-1 K)))` and `q''` (see `ChainPlant::substeps` for the three bounds).
pub(crate) fn substeps_needed<const N: usize>(
    dt: f64,
    integration: Integration,
    rates: (f64, f64),
    joints: &[JointParams; N],
    qd: &SVector<f64, N>,
    qdd: &SVector<f64, N>,
) -> usize {
    let min = integration.min_substeps;
    if !integration.stability_bound {
        return min;
    }
    let (damping_rate, oscillation_rate) = rates;
    let mut need = (dt * damping_rate / STABLE_STEP).max(dt * oscillation_rate / OSCILLATION_STEP);
    for i in 0..N {
        let j = &joints[i];
        let (v, a) = (qd[i].abs(), qdd[i].abs());
        if j.coulomb_nm > 0.0 && v <= a * dt + 3.0 * j.coulomb_smoothing_rad_per_s {
            need = need.max(dt * a / (FRICTION_STEP * j.coulomb_smoothing_rad_per_s));
        }
    }
    if !(need < MAX_SUBSTEPS as f64) {
        MAX_SUBSTEPS
    } else {
        min.max(need.ceil() as usize)
    }
}

/// Classical RK4 over `substeps` equal substeps of `h` from `(q, q')`, the first stage's
/// acceleration `a_start` given (it sized the substeps); `accel` evaluates `q''` at a state with
/// the inputs held, `after` sees the state after each substep (e.g. for peak contact forces).
pub(crate) fn rk4_substeps<const N: usize>(
    q: &mut SVector<f64, N>,
    qd: &mut SVector<f64, N>,
    a_start: SVector<f64, N>,
    h: f64,
    substeps: usize,
    mut accel: impl FnMut(&SVector<f64, N>, &SVector<f64, N>) -> Result<SVector<f64, N>, SimError>,
    mut after: impl FnMut(&SVector<f64, N>, &SVector<f64, N>),
) -> Result<(), SimError> {
    for s in 0..substeps {
        let a1 = if s == 0 { a_start } else { accel(q, qd)? };
        let (q2, v2) = (*q + *qd * (0.5 * h), *qd + a1 * (0.5 * h));
        let a2 = accel(&q2, &v2)?;
        let (q3, v3) = (*q + v2 * (0.5 * h), *qd + a2 * (0.5 * h));
        let a3 = accel(&q3, &v3)?;
        let (q4, v4) = (*q + v3 * h, *qd + a3 * h);
        let a4 = accel(&q4, &v4)?;
        *q += (*qd + v2 * 2.0 + v3 * 2.0 + v4) * (h / 6.0);
        *qd += (a1 + a2 * 2.0 + a3 * 2.0 + a4) * (h / 6.0);
        after(q, qd);
    }
    Ok(())
}

/// Builds the simulated plant of `robot` with control period `period_s` and the substeps of
/// `integration`.
pub fn build_plant(robot: &RobotParams, period_s: f64, integration: Integration) -> Result<Box<dyn Plant>, SimError> {
    robot.validate()?;
    let substeps = integration.min_substeps;
    if !(period_s > 0.0 && period_s.is_finite()) || substeps == 0 || substeps > MAX_SUBSTEPS {
        return Err(SimError::InvalidParameter {
            what: format!("period {period_s} s with {substeps} substeps"),
            expected: "period > 0 and 1 to 256 substeps",
        });
    }
    let params = match robot {
        RobotParams::Chain(chain) => chain,
        RobotParams::Delta(delta) => return Ok(Box::new(DeltaPlant::new(delta, period_s, integration))),
    };
    fn make<const N: usize>(p: &ChainParams, dt: f64, integration: Integration) -> Box<dyn Plant> {
        Box::new(ChainPlant::<N>::new(Chain::new(p), dt, integration))
    }
    Ok(match params.links.len() {
        1 => make::<1>(params, period_s, integration),
        2 => make::<2>(params, period_s, integration),
        3 => make::<3>(params, period_s, integration),
        4 => make::<4>(params, period_s, integration),
        5 => make::<5>(params, period_s, integration),
        6 => make::<6>(params, period_s, integration),
        7 => make::<7>(params, period_s, integration),
        MAX_LINKS => make::<MAX_LINKS>(params, period_s, integration),
        n => unreachable!("validated chain length {n}"),
    })
}

/// One evaluation of the dynamics at a state.
#[derive(Debug, Clone, Copy)]
struct Evaluation<const N: usize> {
    qdd: SVector<f64, N>,
    /// Total normal force of the contacts, N.
    force: f64,
    /// `(damping rate, oscillation rate)` bounds, 1/s (zeros when not asked for).
    rates: (f64, f64),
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
    integration: Integration,
    /// Per joint, the largest damping slope: `beta_i + f_c,i / v_s,i`, N·m·s/rad.
    damping_slope: [f64; N],
    /// Substeps taken since the last reset.
    substeps_taken: u64,
    walls: Vec<Wall>,
    contact_force: f64,
    peak_contact_force: f64,
    /// The force on the tip, N (its plane's x, y).
    tip_force: [f64; 2],
}

impl<const N: usize> ChainPlant<N> {
    fn new(chain: Chain<N>, dt: f64, integration: Integration) -> Self {
        let damping_slope = std::array::from_fn(|i| {
            let j = &chain.joints[i];
            j.damping_nms_per_rad + if j.coulomb_nm > 0.0 { j.coulomb_nm / j.coulomb_smoothing_rad_per_s } else { 0.0 }
        });
        Self {
            damping_slope,
            chain,
            q: SVector::zeros(),
            qd: SVector::zeros(),
            t: 0.0,
            dt,
            integration,
            substeps_taken: 0,
            walls: Vec::new(),
            contact_force: 0.0,
            peak_contact_force: 0.0,
            tip_force: [0.0; 2],
        }
    }

    /// The tip: the end of the last link.
    fn tip(&self, k: &Kinematics<N>) -> [f64; 2] {
        Chain::<N>::point_on_link(k, N - 1, self.chain.links[N - 1].length_m)
    }

    /// Substeps for the coming period, from the evaluation at its start (`q''`, rate bounds).
    ///
    /// Three bounds, the largest wins: stability, `h rho_B <= STABLE_STEP`; accuracy of the
    /// fastest oscillation, `h omega <= OSCILLATION_STEP`; and the Coulomb
    /// model's transition, which a joint whose velocity may reach zero within the period
    /// (`|q'| <= |q''| T + 3 v_s`) crosses in about `2 v_s / |q''|`: substeps of at most
    /// `FRICTION_STEP v_s / |q''|` resolve it (a violent reversal, a link released against a
    /// spring, takes tens of microseconds to cross; a trial's reversals take tens of ms and
    /// need nothing).
    fn substeps(&self, start: &Evaluation<N>) -> usize {
        substeps_needed(self.dt, self.integration, start.rates, &self.chain.joints, &self.qd, &start.qdd)
    }

    /// Upper bounds (1/s) on the eigenvalue magnitudes of the dynamics linearised at state
    /// `(q, q')`, from the mass matrix's factor `chol`, the kinematics `k` and each joint's
    /// elastic stiffness: `(tr(M^-1 B), sqrt(tr(M^-1 K)))`, the damping rate and the fastest
    /// oscillation.
    ///
    /// `B` holds the damping slopes: viscous `beta_i` plus the Coulomb model's largest slope
    /// `f_c,i / v_s,i` (at `q' = 0`), plus a contact's damping `k c delta^1.5` along its normal;
    /// `K` the stiffnesses: the spring's `sigma_i(q_i - r_i, d_i)`, the parallel spring's, a
    /// contact's `1.5 k delta^0.5 (1 + c delta')` along its normal (both through the probe's
    /// Jacobian, `J^T J`). Why it bounds: an eigenpair `(s, v)` of `s^2 M + s B + K` gives the
    /// scalar quadratic `s^2 m + s b + k = 0` with `m, b, k` the forms of `v`, whose roots have
    /// `|s| <= max(b/m, sqrt(k/m))`; `b/m <= lambda_max(M^-1 B) <= tr(M^-1 B)` for positive
    /// semi-definite `B`, and the same for `K`. Gravity and the velocity terms are left out:
    /// for the links this simulator is for they are orders of magnitude below the springs and
    /// friction near rest.
    fn rate_bounds(
        &self,
        chol: &Cholesky<f64, Const<N>>,
        k: &Kinematics<N>,
        qd: &SVector<f64, N>,
        stiffness: &[f64; N],
    ) -> (f64, f64) {
        let m_inv = chol.inverse();
        let (mut trace_b, mut trace_k) = (0.0, 0.0);
        for i in 0..N {
            trace_b += self.damping_slope[i] * m_inv[(i, i)];
            trace_k += stiffness[i] * m_inv[(i, i)];
        }
        for w in &self.walls {
            let p = Chain::<N>::point_on_link(k, w.link, w.probe_m);
            let Some((kn, bn)) = w.normal_slopes(p, Self::probe_velocity(k, w, qd)) else {
                continue;
            };
            // The normal's Jacobian row: d delta / d q_j = n . (z x (p - p_j)) for j <= link.
            let mut jn = SVector::<f64, N>::zeros();
            for j in 0..=w.link {
                let rel = [p[0] - k.p[j][0], p[1] - k.p[j][1]];
                jn[j] = -rel[1] * w.normal[0] + rel[0] * w.normal[1];
            }
            let s = (m_inv * jn).dot(&jn);
            trace_k += kn * s;
            trace_b += bn * s;
        }
        (trace_b, trace_k.max(0.0).sqrt())
    }

    /// World velocity of a wall's probe point: the sum over joints `j <= link` of
    /// `q_j' z x (p - p_j)`.
    fn probe_velocity(k: &Kinematics<N>, w: &Wall, qd: &SVector<f64, N>) -> [f64; 2] {
        let p = Chain::<N>::point_on_link(k, w.link, w.probe_m);
        let mut v = [0.0, 0.0];
        for j in 0..=w.link {
            let rel = [p[0] - k.p[j][0], p[1] - k.p[j][1]];
            v[0] -= qd[j] * rel[1];
            v[1] += qd[j] * rel[0];
        }
        v
    }

    /// Contact torques `J^T F` of all walls, and the total normal force.
    fn contact(&self, k: &Kinematics<N>, qd: &SVector<f64, N>) -> (SVector<f64, N>, f64) {
        let mut tau = SVector::zeros();
        let mut total = 0.0;
        for w in &self.walls {
            let p = Chain::<N>::point_on_link(k, w.link, w.probe_m);
            let f = w.normal_force(p, Self::probe_velocity(k, w, qd));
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
        self.evaluate::<false>(q, qd, r, d).map(|e| (e.qdd, e.force))
    }

    /// `q''`, the contact force and, with `RATES`, the rate bounds of [`Self::rate_bounds`] at a
    /// state, inputs held (one pass shares the kinematics, the mass matrix's factor and the
    /// springs' stiffness between them).
    #[inline(always)]
    fn evaluate<const RATES: bool>(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        r: &[f64; N],
        d: &[f64; N],
    ) -> Result<Evaluation<N>, SimError> {
        let k = self.chain.kinematics(q);
        let m = self.chain.mass_matrix(&k);
        let bias = self.chain.inverse_dynamics(&k, qd, &SVector::zeros(), true);
        let mut stiffness = [0.0; N];
        let mut tau = self.chain.joint_torques(q, qd, r, d, &mut stiffness) - bias;
        let mut force = 0.0;
        if !self.walls.is_empty() {
            let (tc, f) = self.contact(&k, qd);
            tau += tc;
            force = f;
        }
        if self.tip_force != [0.0; 2] {
            // J^T F: joint j feels (tip - p_j) x F.
            let (tip, f) = (self.tip(&k), self.tip_force);
            for j in 0..N {
                let rel = [tip[0] - k.p[j][0], tip[1] - k.p[j][1]];
                tau[j] += rel[0] * f[1] - rel[1] * f[0];
            }
        }
        let Some(chol) = m.cholesky() else {
            // A non-finite state reaches the mass matrix first: name the joint.
            return Err(self.non_finite(q, qd).unwrap_or(SimError::SingularMassMatrix { t_s: self.t }));
        };
        let qdd = chol.solve(&tau);
        if let Some(i) = (0..N).find(|&i| !qdd[i].is_finite()) {
            return Err(SimError::Diverged { t_s: self.t, joint: i, q: q[i], qd: qd[i] });
        }
        let rates = if RATES { self.rate_bounds(&chol, &k, qd, &stiffness) } else { (0.0, 0.0) };
        Ok(Evaluation { qdd, force, rates })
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
        self.substeps_taken = 0;
        self.contact_force = 0.0;
        self.peak_contact_force = 0.0;
        self.tip_force = [0.0; 2];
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
        // The first stage's evaluation, at the period's start, also sizes the substeps.
        let start = if self.integration.stability_bound {
            self.evaluate::<true>(&self.q, &self.qd, &r, &d)?
        } else {
            self.evaluate::<false>(&self.q, &self.qd, &r, &d)?
        };
        let substeps = self.substeps(&start);
        let a_start = start.qdd;
        self.substeps_taken += substeps as u64;
        let h = self.dt / substeps as f64;
        let (mut q, mut qd) = (self.q, self.qd);
        let mut peak = 0.0_f64;
        let this = &*self;
        rk4_substeps(
            &mut q,
            &mut qd,
            a_start,
            h,
            substeps,
            |q, qd| this.accel(q, qd, &r, &d).map(|(a, _)| a),
            |q, qd| {
                if !this.walls.is_empty() {
                    let k = this.chain.kinematics(q);
                    peak = peak.max(this.contact(&k, qd).1);
                }
            },
        )?;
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

    fn substeps_since_reset(&self) -> u64 {
        self.substeps_taken
    }

    fn set_walls(&mut self, walls: Vec<Wall>) -> Result<(), SimError> {
        for w in &walls {
            w.validate(N)?;
        }
        self.walls = walls;
        Ok(())
    }

    fn end_effector(&self) -> Result<([f64; 3], [f64; 3]), SimError> {
        let k = self.chain.kinematics(&self.q);
        let tip = self.tip(&k);
        let mut v = [0.0; 3];
        for j in 0..N {
            let rel = [tip[0] - k.p[j][0], tip[1] - k.p[j][1]];
            v[0] -= self.qd[j] * rel[1];
            v[1] += self.qd[j] * rel[0];
        }
        Ok(([tip[0], tip[1], 0.0], v))
    }

    fn set_end_effector_force(&mut self, force_n: [f64; 3]) {
        self.tip_force = [force_n[0], force_n[1]];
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

    #[test]
    fn a_tip_force_bends_the_chain_by_its_lever_arm_and_the_tip_moves_with_the_joints() {
        // One link hanging down (no gravity), linear spring: at rest K q = (tip - p_0) x F.
        let k = 2.0;
        let p =
            chain(1, SpringModel::Linear(LinearSpring { stiffness_nm_per_rad: k, max_deflection_rad: 1.0 }), 0.05, 0.0);
        let mut plant = build_plant(&RobotParams::Chain(p), 1e-3, Integration::default()).unwrap();
        plant.reset(&[0.0]).unwrap();
        plant.set_end_effector_force([0.5, 0.0, 9.0]);
        for _ in 0..20000 {
            plant.step(&[0.0], &[0.0]).unwrap();
        }
        let q = plant.positions()[0];
        // The link points along -y at q = 0: the tip is (0.09 sin q, -0.09 cos q).
        let (tip, _) = plant.end_effector().unwrap();
        assert_relative_eq!(tip[0], 0.09 * q.sin(), epsilon = 1e-12);
        assert_relative_eq!(tip[1], -0.09 * q.cos(), epsilon = 1e-12);
        assert_relative_eq!(k * q, tip[0] * 0.0 - tip[1] * 0.5, epsilon = 1e-9);
        // Velocity: v = q' z x tip.
        plant.set_end_effector_force([0.0; 3]);
        plant.step(&[0.0], &[0.0]).unwrap();
        let (tip, v) = plant.end_effector().unwrap();
        let w = plant.velocities()[0];
        assert_relative_eq!(v[0], -w * tip[1], epsilon = 1e-12);
        assert_relative_eq!(v[1], w * tip[0], epsilon = 1e-12);
    }

    /// Kinetic + gravitational + spring energy of a chain at `r = 0` and stiffness input `d`:
    /// each joint's spring stores `int_0^q tau(x, d) dx`.
    fn energy(p: &ChainParams, d: f64, q: &[f64], qd: &[f64]) -> f64 {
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
            e += match p.joints[i].spring {
                SpringModel::Linear(s) => 0.5 * s.stiffness_nm_per_rad * q[i] * q[i],
                // 2 k cosh(a d) (cosh(a x) - 1) / a + m x^2 / 2.
                SpringModel::Qbmove(s) => {
                    2.0 * s.k_nm * (s.a_per_rad * d).cosh() * ((s.a_per_rad * q[i]).cosh() - 1.0) / s.a_per_rad
                        + 0.5 * s.m_nm_per_rad * q[i] * q[i]
                }
            };
            let _ = cx;
            x += l.length_m * c;
            y += l.length_m * s;
            vx -= w * l.length_m * s;
            vy += w * l.length_m * c;
        }
        e
    }

    /// Largest relative energy drift over 5 s of a hanging chain released from a bent pose
    /// (swinging chaotically: a hard test of the step), frictionless, at `r = 0` and `d`.
    fn energy_drift(n: usize, spring: SpringModel, d: f64, integration: Integration) -> f64 {
        let p = chain(n, spring, 0.0, 9.81);
        let mut plant = build_plant(&RobotParams::from(p.clone()), 1e-3, integration).unwrap();
        let q0: Vec<f64> = (0..n).map(|i| if i % 2 == 0 { 0.4 } else { -0.3 }).collect();
        plant.reset(&q0).unwrap();
        let e0 = energy(&p, d, plant.positions(), plant.velocities());
        let (zeros, ds) = (vec![0.0; n], vec![d; n]);
        let mut worst = 0.0_f64;
        for _ in 0..5000 {
            plant.step(&zeros, &ds).unwrap();
            worst = worst.max((energy(&p, d, plant.positions(), plant.velocities()) - e0).abs());
        }
        worst / e0.abs()
    }

    #[test]
    fn energy_is_conserved_without_friction() {
        // (spring, d, bounds at 1 fixed substep, 4 fixed substeps, the default bounded count):
        // docs/simulator.md ("Energy") quotes these, each 1.5-2.5x the worst drift measured over 1, 3 and 6 links.
        let linear = SpringModel::Linear(LinearSpring { stiffness_nm_per_rad: 1.0, max_deflection_rad: 1.0 });
        let qbmove = SpringModel::Qbmove(QbmoveSpring::default());
        let cases = [
            ("linear 1 N·m/rad", linear, 0.0, 5e-4, 5e-6, 5e-4),
            ("qbmove d = 0", qbmove, 0.0, 5e-4, 5e-6, 5e-4),
            ("qbmove d = 0.6", qbmove, 0.6, 3.0, 2e-2, 3e-3),
        ];
        for n in [1, 3, 6] {
            for (name, spring, d, one, four, bounded) in cases {
                let d1 = energy_drift(n, spring, d, Integration::fixed(1));
                let d4 = energy_drift(n, spring, d, Integration::fixed(4));
                let db = energy_drift(n, spring, d, Integration::default());
                eprintln!("{n} links, {name}: drift {d1:.2e} (1 substep), {d4:.2e} (4), {db:.2e} (bounded)");
                assert!(d1 < one, "{n} links, {name}, 1 substep: relative energy drift {d1:e}");
                assert!(d4 < four, "{n} links, {name}, 4 substeps: relative energy drift {d4:e}");
                assert!(db < bounded, "{n} links, {name}, bounded substeps: relative energy drift {db:e}");
            }
        }
    }

    #[test]
    fn bounded_substeps_match_a_fine_reference_along_the_whole_run_with_friction() {
        let mut p = chain(3, SpringModel::Qbmove(QbmoveSpring::default()), 0.02, 9.81);
        for j in &mut p.joints {
            j.coulomb_nm = 0.02;
        }
        // Positions at every tick of 2 s, and the substeps taken.
        let run = |integration: Integration| {
            let mut plant = build_plant(&RobotParams::from(p.clone()), 1e-3, integration).unwrap();
            plant.reset(&[0.26, -0.26, 0.26]).unwrap();
            let d = [0.1, 0.2, 0.3];
            let mut path = Vec::new();
            for j in 0..2000 {
                let t = j as f64 * 1e-3;
                let r = [0.3 * (2.0 * t).sin(), 0.0, -0.2];
                plant.step(&r, &d).unwrap();
                path.extend_from_slice(plant.positions());
            }
            (path, plant.substeps_since_reset())
        };
        let worst = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
        let (fine, _) = run(Integration::fixed(256));
        let (bounded, taken) = run(Integration::default());
        let (one, _) = run(Integration::fixed(1));
        // Friction's slope f_c / v_s = 2 N·m·s/rad on these light links puts 1 ms beyond RK4's
        // stability limit: a fixed step creeps; the bounded one takes the substeps it needs.
        assert!(worst(&one, &fine) > 1e-5, "1 fixed substep: {:e}", worst(&one, &fine));
        assert!(worst(&bounded, &fine) < 1e-7, "bounded: {:e}", worst(&bounded, &fine));
        assert!(taken > 2000, "{taken} substeps in 2000 periods");
    }

    #[test]
    fn a_wall_stops_the_link_and_reports_force() {
        let spring = SpringModel::Qbmove(QbmoveSpring::default());
        let mut p = chain(1, spring, 0.01, 0.0);
        p.base_angle_rad = 0.0;
        let mut plant = build_plant(&RobotParams::from(p.clone()), 1e-3, Integration::fixed(10)).unwrap();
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
        let mut plant = build_plant(&RobotParams::from(p.clone()), 1e-3, Integration::fixed(1)).unwrap();
        plant.reset(&[0.1, 0.1]).unwrap();
        let err = (0..100).find_map(|_| plant.step(&[0.0, 0.0], &[0.0, 0.0]).err()).unwrap();
        assert!(matches!(err, SimError::Diverged { .. }), "{err}");
        assert!(err.to_string().contains("joint"), "{err}");
    }

    #[test]
    fn rejects_wrong_lengths_and_bad_chains() {
        let spring = SpringModel::default();
        let mut plant =
            build_plant(&RobotParams::from(chain(2, spring, 0.0, 0.0)), 1e-3, Integration::fixed(1)).unwrap();
        assert!(plant.reset(&[0.0]).is_err());
        assert!(plant.step(&[0.0], &[0.0, 0.0]).is_err());
        assert!(build_plant(&RobotParams::from(chain(9, spring, 0.0, 0.0)), 1e-3, Integration::fixed(1)).is_err());
        let mut bad = chain(1, spring, 0.0, 0.0);
        bad.links[0].mass_kg = -1.0;
        assert!(build_plant(&RobotParams::from(bad.clone()), 1e-3, Integration::fixed(1))
            .unwrap_err()
            .to_string()
            .contains("joint 0"));
    }
}
