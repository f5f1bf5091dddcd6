//! The actuator seam: what an actuator node can do, whether it is a simulator or hardware (a bus
//! of qbmoves). Only this; what only a model knows (inverse dynamics, inertia, contact geometry)
//! is the simulator's `Dynamics` side and never asked of an actuator.
//!
//! Units and frames: joint positions are output-shaft angles in rad, in the joint frame of the
//! robot file (the same `q` the controller tracks); motor references `r` are rad in that frame; the
//! stiffness input `d` is the controller's (rad of antagonistic motor offset: motor 1 at `r + d`,
//! motor 2 at `r - d`).
//!
//! Time: an actuator is driven one control period at a time. [`Actuator::advance`] lets one period
//! pass with the last command held: a simulator integrates it; hardware returns at once, because
//! the wall clock does it. The same loop therefore drives both (lockstep on a simulator, real time
//! on either).

pub mod script;

use std::fmt;

pub use script::{ScriptStep, ScriptedActuator};

/// Why an actuator could not do what it was asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ActuatorError {
    /// A joint left its safe envelope (a simulator: the state diverged or became non-finite);
    /// the trial is over and diverged.
    #[error("joint {joint} ran away at t = {t_s:.4} s: q = {q_rad}, q' = {qd_rad_per_s}")]
    Runaway { t_s: f64, joint: usize, q_rad: f64, qd_rad_per_s: f64 },
    /// The device reports a fault (over-current, a lost encoder, a watchdog...).
    #[error("fault on joint {joint:?}: {message}")]
    Fault { joint: Option<usize>, message: String },
    /// The link to the device failed (a serial port, a timeout).
    #[error("actuator link: {0}")]
    Link(String),
    /// Inputs of the wrong size.
    #[error("expected {expected} values for {what}, got {got}")]
    WrongLength { what: &'static str, expected: usize, got: usize },
}

/// What an actuator node can do (see the module docs). Implemented by the simulator
/// (`pliant_sim::SimActuator`), by decorators such as the deflection limiter, by
/// [`ScriptedActuator`] for tests, and by hardware drivers.
pub trait Actuator: Send + fmt::Debug {
    /// Number of joints driven.
    fn dof(&self) -> usize;
    /// Brings the joints to rest at `q0_rad` before a trial and zeroes the per-trial counters.
    /// `episode` seeds a simulator's sensor noise (hardware ignores it).
    fn prepare(&mut self, q0_rad: &[f64], episode: u64) -> Result<(), ActuatorError>;
    /// Reads every joint's encoder now into `out` (rad).
    fn read_joints(&mut self, out: &mut [f64]) -> Result<(), ActuatorError>;
    /// Reads both motors of every joint, `[m1, m2]` in rad, when the device measures them;
    /// `Ok(false)` when it does not.
    fn read_motors(&mut self, _out: &mut [[f64; 2]]) -> Result<bool, ActuatorError> {
        Ok(false)
    }
    /// The true joint positions (rad), where a simulator knows them; `None` on hardware.
    fn true_positions(&self) -> Option<&[f64]> {
        None
    }
    /// Per obstacle, the largest contact force over the last period (N), where a simulator knows
    /// them; `None` on hardware. Empty for a simulated robot without obstacles.
    fn contact_forces_n(&self) -> Option<&[f64]> {
        None
    }
    /// Commands motor references `r` (rad) and stiffness inputs `d`, held until the next command.
    fn command(&mut self, r: &[f64], d: &[f64]) -> Result<(), ActuatorError>;
    /// The references that reached the motors with the last command, when a decorator may have
    /// changed them (`None`: as commanded).
    fn applied_references(&self) -> Option<&[f64]> {
        None
    }
    /// Lets one control period pass with the last command held (see the module docs).
    fn advance(&mut self) -> Result<(), ActuatorError>;
    /// Commands altered by safety decorators since [`Actuator::prepare`] (0 without any).
    fn altered_commands(&self) -> u64 {
        0
    }
    /// Per joint, readings since [`Actuator::prepare`] that repeat the previous one because the
    /// device did not answer; `None` where readings cannot go stale (a simulator).
    fn stale_readings(&self) -> Option<&[u64]> {
        None
    }
    /// Stops: holds still where the joints are (a simulator: nothing to do). Called when a trial
    /// is abandoned and when the node stops.
    fn stop(&mut self) -> Result<(), ActuatorError> {
        Ok(())
    }
    /// An emergency stop: switches the motors off (hardware) and refuses to run after it. By
    /// default [`Actuator::stop`] (a simulator has nothing to switch off).
    fn halt(&mut self) -> Result<(), ActuatorError> {
        self.stop()
    }
}

impl<A: Actuator + ?Sized> Actuator for Box<A> {
    fn dof(&self) -> usize {
        (**self).dof()
    }
    fn prepare(&mut self, q0_rad: &[f64], episode: u64) -> Result<(), ActuatorError> {
        (**self).prepare(q0_rad, episode)
    }
    fn read_joints(&mut self, out: &mut [f64]) -> Result<(), ActuatorError> {
        (**self).read_joints(out)
    }
    fn read_motors(&mut self, out: &mut [[f64; 2]]) -> Result<bool, ActuatorError> {
        (**self).read_motors(out)
    }
    fn true_positions(&self) -> Option<&[f64]> {
        (**self).true_positions()
    }
    fn contact_forces_n(&self) -> Option<&[f64]> {
        (**self).contact_forces_n()
    }
    fn command(&mut self, r: &[f64], d: &[f64]) -> Result<(), ActuatorError> {
        (**self).command(r, d)
    }
    fn applied_references(&self) -> Option<&[f64]> {
        (**self).applied_references()
    }
    fn advance(&mut self) -> Result<(), ActuatorError> {
        (**self).advance()
    }
    fn altered_commands(&self) -> u64 {
        (**self).altered_commands()
    }
    fn stale_readings(&self) -> Option<&[u64]> {
        (**self).stale_readings()
    }
    fn stop(&mut self) -> Result<(), ActuatorError> {
        (**self).stop()
    }
    fn halt(&mut self) -> Result<(), ActuatorError> {
        (**self).halt()
    }
}

/// Keeps every commanded transmission deflection within the spring's range: each motor reference
/// is clamped to `[q_i - x_max,i, q_i + x_max,i]` around the joint's position before it reaches the
/// actuator, so no controller (an integrator winding up against an obstacle, say) can drive a
/// spring past its mechanical range. The position is the best the actuator knows: a simulator's
/// true position, else the last encoder reading. Clamped commands are counted per joint.
#[derive(Debug)]
pub struct DeflectionLimiter<A> {
    inner: A,
    max_rad: Vec<f64>,
    clamped: Vec<u64>,
    applied: Vec<f64>,
    last_read: Vec<f64>,
}

impl<A: Actuator> DeflectionLimiter<A> {
    /// Wraps `inner` with one limit per joint (rad).
    pub fn new(inner: A, max_rad: Vec<f64>) -> Result<Self, ActuatorError> {
        let n = inner.dof();
        if max_rad.len() != n {
            return Err(ActuatorError::WrongLength { what: "deflection limits", expected: n, got: max_rad.len() });
        }
        Ok(Self { inner, max_rad, clamped: vec![0; n], applied: vec![0.0; n], last_read: vec![0.0; n] })
    }

    /// Commands clamped per joint since the last [`Actuator::prepare`].
    pub fn clamped_per_joint(&self) -> &[u64] {
        &self.clamped
    }

    /// The wrapped actuator.
    pub fn inner(&self) -> &A {
        &self.inner
    }

    /// The wrapped actuator, mutably.
    pub fn inner_mut(&mut self) -> &mut A {
        &mut self.inner
    }
}

impl<A: Actuator> Actuator for DeflectionLimiter<A> {
    fn dof(&self) -> usize {
        self.inner.dof()
    }
    fn prepare(&mut self, q0_rad: &[f64], episode: u64) -> Result<(), ActuatorError> {
        self.clamped.fill(0);
        self.inner.prepare(q0_rad, episode)?;
        let n = self.last_read.len().min(q0_rad.len());
        self.last_read[..n].copy_from_slice(&q0_rad[..n]);
        Ok(())
    }
    fn read_joints(&mut self, out: &mut [f64]) -> Result<(), ActuatorError> {
        self.inner.read_joints(out)?;
        let n = self.last_read.len().min(out.len());
        self.last_read[..n].copy_from_slice(&out[..n]);
        Ok(())
    }
    fn read_motors(&mut self, out: &mut [[f64; 2]]) -> Result<bool, ActuatorError> {
        self.inner.read_motors(out)
    }
    fn true_positions(&self) -> Option<&[f64]> {
        self.inner.true_positions()
    }
    fn contact_forces_n(&self) -> Option<&[f64]> {
        self.inner.contact_forces_n()
    }
    fn command(&mut self, r: &[f64], d: &[f64]) -> Result<(), ActuatorError> {
        let n = self.applied.len();
        if r.len() != n {
            return Err(ActuatorError::WrongLength { what: "motor references r", expected: n, got: r.len() });
        }
        let q = self.inner.true_positions().unwrap_or(&self.last_read);
        for i in 0..n {
            let (lo, hi) = (q[i] - self.max_rad[i], q[i] + self.max_rad[i]);
            self.applied[i] = r[i].clamp(lo, hi);
            if self.applied[i] != r[i] {
                self.clamped[i] += 1;
            }
        }
        self.inner.command(&self.applied, d)
    }
    fn applied_references(&self) -> Option<&[f64]> {
        Some(&self.applied)
    }
    fn advance(&mut self) -> Result<(), ActuatorError> {
        self.inner.advance()
    }
    fn altered_commands(&self) -> u64 {
        self.clamped.iter().sum::<u64>() + self.inner.altered_commands()
    }
    fn stale_readings(&self) -> Option<&[u64]> {
        self.inner.stale_readings()
    }
    fn stop(&mut self) -> Result<(), ActuatorError> {
        self.inner.stop()
    }
    fn halt(&mut self) -> Result<(), ActuatorError> {
        self.inner.halt()
    }
}
