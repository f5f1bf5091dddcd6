//! A test double of the [`Actuator`] seam: it plays back a recorded script of encoder readings
//! (one [`ScriptStep`] per control period, optionally a fault) and records every command it is
//! given, so the code above it (a joint agent's local loop, the plant core) is tested without a
//! simulator, a process or a socket. [`Recorder`] makes a script from any actuator's run; scripts
//! are JSON (`Vec<ScriptStep>`).

use super::{Actuator, ActuatorError};
use serde::{Deserialize, Serialize};

/// One control period of a script.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScriptStep {
    /// What the encoders read during this period, rad, one per joint.
    pub joints_rad: Vec<f64>,
    /// A fault the device reports when this period ends (`advance` fails with it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
}

/// Plays back a script (see the module docs).
#[derive(Debug, Clone)]
pub struct ScriptedActuator {
    dof: usize,
    steps: Vec<ScriptStep>,
    at: usize,
    /// Every command received, `(r, d)` per joint, in order.
    pub commands: Vec<(Vec<f64>, Vec<f64>)>,
    /// Every `prepare` call: start pose and episode.
    pub prepared: Vec<(Vec<f64>, u64)>,
    /// Number of `stop` calls.
    pub stops: usize,
}

impl ScriptedActuator {
    /// A double of `dof` joints playing `steps`; fails if a step has another number of joints.
    pub fn new(dof: usize, steps: Vec<ScriptStep>) -> Result<Self, ActuatorError> {
        if let Some(bad) = steps.iter().find(|s| s.joints_rad.len() != dof) {
            return Err(ActuatorError::WrongLength {
                what: "script readings",
                expected: dof,
                got: bad.joints_rad.len(),
            });
        }
        Ok(Self { dof, steps, at: 0, commands: Vec::new(), prepared: Vec::new(), stops: 0 })
    }

    /// A script from one joint's readings, one per period.
    pub fn single_joint(readings_rad: &[f64]) -> Self {
        let steps = readings_rad.iter().map(|&q| ScriptStep { joints_rad: vec![q], fault: None }).collect();
        Self { dof: 1, steps, at: 0, commands: Vec::new(), prepared: Vec::new(), stops: 0 }
    }

    /// The period the script is at (0-based).
    pub fn position(&self) -> usize {
        self.at
    }
}

impl Actuator for ScriptedActuator {
    fn dof(&self) -> usize {
        self.dof
    }
    fn prepare(&mut self, q0_rad: &[f64], episode: u64) -> Result<(), ActuatorError> {
        self.prepared.push((q0_rad.to_vec(), episode));
        self.at = 0;
        Ok(())
    }
    fn read_joints(&mut self, out: &mut [f64]) -> Result<(), ActuatorError> {
        let step = self
            .steps
            .get(self.at)
            .ok_or_else(|| ActuatorError::Link(format!("script exhausted after {} periods", self.steps.len())))?;
        if out.len() != self.dof {
            return Err(ActuatorError::WrongLength { what: "joint readings", expected: self.dof, got: out.len() });
        }
        out.copy_from_slice(&step.joints_rad);
        Ok(())
    }
    fn command(&mut self, r: &[f64], d: &[f64]) -> Result<(), ActuatorError> {
        if r.len() != self.dof || d.len() != self.dof {
            return Err(ActuatorError::WrongLength {
                what: "motor references r / stiffness inputs d",
                expected: self.dof,
                got: r.len().min(d.len()),
            });
        }
        self.commands.push((r.to_vec(), d.to_vec()));
        Ok(())
    }
    fn advance(&mut self) -> Result<(), ActuatorError> {
        let fault = self.steps.get(self.at).and_then(|s| s.fault.clone());
        self.at += 1;
        match fault {
            Some(message) => Err(ActuatorError::Fault { joint: None, message }),
            None => Ok(()),
        }
    }
    fn stop(&mut self) -> Result<(), ActuatorError> {
        self.stops += 1;
        Ok(())
    }
}

/// Records the readings of any actuator, period by period, as a script.
#[derive(Debug)]
pub struct Recorder<A> {
    inner: A,
    current: Vec<f64>,
    /// The script so far.
    pub steps: Vec<ScriptStep>,
}

impl<A: Actuator> Recorder<A> {
    pub fn new(inner: A) -> Self {
        let n = inner.dof();
        Self { inner, current: vec![0.0; n], steps: Vec::new() }
    }
}

impl<A: Actuator> Actuator for Recorder<A> {
    fn dof(&self) -> usize {
        self.inner.dof()
    }
    fn prepare(&mut self, q0_rad: &[f64], episode: u64) -> Result<(), ActuatorError> {
        self.inner.prepare(q0_rad, episode)
    }
    fn read_joints(&mut self, out: &mut [f64]) -> Result<(), ActuatorError> {
        self.inner.read_joints(out)?;
        self.current.copy_from_slice(out);
        Ok(())
    }
    fn true_positions(&self) -> Option<&[f64]> {
        self.inner.true_positions()
    }
    fn command(&mut self, r: &[f64], d: &[f64]) -> Result<(), ActuatorError> {
        self.inner.command(r, d)
    }
    fn applied_references(&self) -> Option<&[f64]> {
        self.inner.applied_references()
    }
    fn advance(&mut self) -> Result<(), ActuatorError> {
        let out = self.inner.advance();
        self.steps
            .push(ScriptStep { joints_rad: self.current.clone(), fault: out.as_ref().err().map(ToString::to_string) });
        out
    }
    fn altered_commands(&self) -> u64 {
        self.inner.altered_commands()
    }
    fn stop(&mut self) -> Result<(), ActuatorError> {
        self.inner.stop()
    }
}
