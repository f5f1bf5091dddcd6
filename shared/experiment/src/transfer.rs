//! Feedforward that carries over to new tasks: the model file, its training from learned runs,
//! and the warm start of a config (`[learning] warm_start = "model.json"`). The per-joint model and
//! its fit are `pliant_control::transfer`'s; this module holds what is tied to a robot and a file.
//!
//! The file (`pliant train-ff` writes it; JSON):
//!
//! ```json
//! {"format": "pliant-feedforward-model", "version": 1, "robot": "9f3c0c7a5be2d611",
//!  "dt_s": 0.001, "trained_on": ["configs/transfer/train-cos.toml: R=3", "..."],
//!  "joints": [{"features": ["qdd", "qd", "one", "sin_q", "cos_q", "friction_sign"],
//!              "theta": [...], "samples": 59800, "residual_rms_nm": 0.0021}, ...]}
//! ```
//!
//! `robot` is the fingerprint of the robot it was trained on ([`robot_fingerprint`]: its links,
//! joints, springs, damping and gravity, not its task): a config on another robot refuses the file.

use crate::config::fnv1a64;
use crate::{Experiment, RunResult};
use pliant_control::{ControlError, JointFeedforwardModel, TorqueSamples};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The file's `format`.
pub const FORMAT: &str = "pliant-feedforward-model";
/// The file's `version`.
pub const VERSION: u32 = 1;
/// The largest model file read, bytes.
const MAX_FILE_BYTES: u64 = 1 << 20;
/// The cutoff of the position filter before differentiation, Hz (as the default Q-filter).
const CUTOFF_HZ: f64 = 10.0;

/// A robot's feedforward model (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeedforwardModel {
    pub format: String,
    pub version: u32,
    pub robot: String,
    pub dt_s: f64,
    pub trained_on: Vec<String>,
    pub joints: Vec<JointFeedforwardModel>,
}

/// The fingerprint of `e`'s robot alone (not its task, gains or sensors).
pub fn robot_fingerprint(e: &Experiment) -> String {
    format!("{:016x}", fnv1a64(&format!("{:?}", e.robot)))
}

impl FeedforwardModel {
    /// Reads and checks a model file (format, version, coefficients).
    pub fn read(path: &Path) -> Result<Self, String> {
        let text = pliant_model::input::read_text(path, MAX_FILE_BYTES).map_err(|e| e.to_string())?;
        let m: Self = serde_json::from_str(&text).map_err(|e| format!("not a feedforward model: {e}"))?;
        if m.format != FORMAT || m.version != VERSION {
            return Err(format!("format `{}` version {}: expected `{FORMAT}` version {VERSION}", m.format, m.version));
        }
        for (i, j) in m.joints.iter().enumerate() {
            j.check().map_err(|why| format!("joints[{i}]: {why}"))?;
        }
        Ok(m)
    }

    /// Checks that the model is for `e`'s robot.
    pub fn check_for(&self, e: &Experiment) -> Result<(), String> {
        if self.joints.len() != e.dof() {
            return Err(format!("{} joints, the config's robot has {}", self.joints.len(), e.dof()));
        }
        let robot = robot_fingerprint(e);
        if self.robot != robot {
            return Err(format!(
                "trained on robot {} but the config's robot is {robot}: a model carries over to new tasks of the same robot only",
                self.robot
            ));
        }
        Ok(())
    }

    /// The warm-start tables of a case: joint `i`'s `r^0` on its reference with stiffness `d[i]`.
    pub fn warm_tables(&self, e: &Experiment, d: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, ControlError> {
        let springs = e.robot.joints();
        (0..e.dof())
            .map(|i| self.joints[i].warm_start(i, &springs[i].spring, &e.references[i], &d[i], e.grid.dt_s))
            .collect()
    }
}

/// Collects, per joint, the torque samples of the last trial of every case of `result` (a run of
/// `e`).
pub fn collect(e: &Experiment, result: &RunResult, samples: &mut [TorqueSamples]) -> Result<(), ControlError> {
    let springs = e.robot.joints();
    for case in &result.cases {
        let trace = &case.last_trial;
        for (i, s) in samples.iter_mut().enumerate() {
            let (Some(log), Some(d)) = (trace.logs.get(i), case.stiffness.get(i)) else { continue };
            s.add_trial(&springs[i].spring, &log.q, &log.r, d, e.grid.dt_s, CUTOFF_HZ)?;
        }
    }
    Ok(())
}

/// Fits the model from the samples of runs of `first`'s robot (`trained_on` names them).
pub fn fit(
    first: &Experiment,
    samples: &[TorqueSamples],
    trained_on: Vec<String>,
) -> Result<FeedforwardModel, ControlError> {
    let joints = samples.iter().map(TorqueSamples::fit).collect::<Result<Vec<_>, _>>()?;
    Ok(FeedforwardModel {
        format: FORMAT.into(),
        version: VERSION,
        robot: robot_fingerprint(first),
        dt_s: first.grid.dt_s,
        trained_on,
        joints,
    })
}
