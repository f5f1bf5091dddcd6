//! Safety decorators around any [`Plant`] (simulated or, later, hardware).
//!
//! [`DeflectionLimiter`] keeps every commanded transmission deflection within the spring's range:
//! each motor reference is clamped to `[q_i - x_max, q_i + x_max]` around the joint's current
//! position before it reaches the actuator, so no controller (an integrator winding up against an
//! obstacle, say) can drive a spring past its mechanical range. Clamped ticks are counted.

use crate::{ChainParams, Integration, Plant, SimError, Wall};
use pliant_model::Spring;

/// The simulated robot as its drivers run it: the chain of `params` ([`crate::build_plant`])
/// behind a [`DeflectionLimiter`] at each joint spring's range. The in-process runner and the
/// fleet's plant node both build their plant here.
pub fn build_limited_plant(
    params: &ChainParams,
    period_s: f64,
    integration: Integration,
) -> Result<Box<dyn Plant>, SimError> {
    let bare = crate::build_plant(params, period_s, integration)?;
    let limits = params.joints.iter().map(|j| j.spring.max_deflection()).collect();
    Ok(Box::new(DeflectionLimiter::new(bare, limits)?))
}

/// Clamps motor references so that `|q - r| <= max_deflection` per joint.
#[derive(Debug)]
pub struct DeflectionLimiter<P: Plant + ?Sized> {
    inner: Box<P>,
    max_rad: Vec<f64>,
    clamped: Vec<u64>,
    buf: Vec<f64>,
}

impl<P: Plant + ?Sized> DeflectionLimiter<P> {
    /// Wraps `inner` with one limit per joint (rad).
    pub fn new(inner: Box<P>, max_rad: Vec<f64>) -> Result<Self, SimError> {
        if max_rad.len() != inner.dof() {
            return Err(SimError::WrongLength { what: "deflection limits", expected: inner.dof(), got: max_rad.len() });
        }
        let n = max_rad.len();
        Ok(Self { inner, max_rad, clamped: vec![0; n], buf: vec![0.0; n] })
    }

    /// Ticks on which each joint's command was clamped since the last reset.
    pub fn clamped_ticks_per_joint(&self) -> &[u64] {
        &self.clamped
    }
}

impl<P: Plant + ?Sized> Plant for DeflectionLimiter<P> {
    fn dof(&self) -> usize {
        self.inner.dof()
    }
    fn period_s(&self) -> f64 {
        self.inner.period_s()
    }
    fn time_s(&self) -> f64 {
        self.inner.time_s()
    }
    fn reset(&mut self, q: &[f64]) -> Result<(), SimError> {
        self.clamped.iter_mut().for_each(|c| *c = 0);
        self.inner.reset(q)
    }
    fn step(&mut self, r: &[f64], d: &[f64]) -> Result<(), SimError> {
        if r.len() != self.buf.len() {
            return Err(SimError::WrongLength { what: "motor references r", expected: self.buf.len(), got: r.len() });
        }
        let q = self.inner.positions();
        for i in 0..r.len() {
            let (lo, hi) = (q[i] - self.max_rad[i], q[i] + self.max_rad[i]);
            self.buf[i] = r[i].clamp(lo, hi);
            if self.buf[i] != r[i] {
                self.clamped[i] += 1;
            }
        }
        let buf = std::mem::take(&mut self.buf);
        let out = self.inner.step(&buf, d);
        self.buf = buf;
        out
    }
    fn positions(&self) -> &[f64] {
        self.inner.positions()
    }
    fn velocities(&self) -> &[f64] {
        self.inner.velocities()
    }
    fn contact_force_n(&self) -> f64 {
        self.inner.contact_force_n()
    }
    fn peak_contact_force_n(&self) -> f64 {
        self.inner.peak_contact_force_n()
    }
    fn applied_references(&self) -> Option<&[f64]> {
        Some(&self.buf)
    }
    fn set_walls(&mut self, walls: Vec<Wall>) -> Result<(), SimError> {
        self.inner.set_walls(walls)
    }
    fn inverse_dynamics(&self, q: &[f64], qd: &[f64], qdd: &[f64]) -> Vec<f64> {
        self.inner.inverse_dynamics(q, qd, qdd)
    }
    fn inertia_diagonal(&self, q: &[f64]) -> Vec<f64> {
        self.inner.inertia_diagonal(q)
    }
    fn clamped_ticks(&self) -> u64 {
        self.clamped.iter().sum::<u64>() + self.inner.clamped_ticks()
    }
    fn substeps_since_reset(&self) -> u64 {
        self.inner.substeps_since_reset()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{build_plant, ChainParams, Integration, JointParams, LinkParams};
    use pliant_model::SpringModel;

    #[test]
    fn clamps_and_counts() {
        let p = ChainParams {
            links: vec![LinkParams { length_m: 0.1, mass_kg: 0.2, com_m: 0.05, inertia_kg_m2: 1e-4 }],
            joints: vec![JointParams {
                spring: SpringModel::default(),
                damping_nms_per_rad: 0.01,
                coulomb_nm: 0.0,
                coulomb_smoothing_rad_per_s: 0.01,
                armature_kg_m2: 0.0,
                parallel_spring: None,
            }],
            gravity_m_per_s2: 0.0,
            base_angle_rad: 0.0,
        };
        let mut plant =
            DeflectionLimiter::new(build_plant(&p, 1e-3, Integration::fixed(1)).unwrap(), vec![0.6]).unwrap();
        plant.reset(&[0.0]).unwrap();
        plant.step(&[5.0], &[0.0]).unwrap();
        assert_eq!(Plant::clamped_ticks(&plant), 1);
        assert_eq!(plant.clamped_ticks_per_joint(), &[1]);
        // The link moved as if commanded 0.6 rad.
        let mut reference = build_plant(&p, 1e-3, Integration::fixed(1)).unwrap();
        reference.reset(&[0.0]).unwrap();
        reference.step(&[0.6], &[0.0]).unwrap();
        assert_eq!(plant.positions(), reference.positions());
        plant.step(&[0.1], &[0.0]).unwrap();
        assert_eq!(Plant::clamped_ticks(&plant), 1);
    }
}
