//! Feedforward that carries over to new tasks: the model file, its training from learned runs,
//! the robot's state folder that keeps it across tasks, and the warm start of a config
//! (`[learning] warm_start = "model.json"`, or `"robot"` for the model kept in
//! `[learning] robot_state`). The per-joint model and its fit are `pliant_control::transfer`'s;
//! this module holds what is tied to a robot and a file.
//!
//! The file (`pliant train-ff` writes it, and so does every run of a config with a
//! `robot_state`; JSON):
//!
//! ```json
//! {"format": "pliant-feedforward-model", "version": 2, "robot": "9f3c0c7a5be2d611",
//!  "dt_s": 0.001, "trained_on": ["configs/transfer/train-cos.toml: R=3", "..."],
//!  "joints": [{"features": ["qdd", "qd", "one", "sin_q", "cos_q", "friction_sign"],
//!              "theta": [...], "samples": 59800, "residual_rms_nm": 0.0021,
//!              "statistics": {"gram": [[...6], ...6 rows], "moment": [...6],
//!                             "sum_u2": 12.5, "count": 59800}}, ...]}
//! ```
//!
//! - `robot` is the fingerprint of the robot it was trained on ([`robot_fingerprint`]: its
//!   links, joints, springs, damping and gravity, not its task): a config on another robot
//!   refuses the file.
//! - `statistics` (version 2) are the fit's sufficient statistics
//!   (`pliant_control::TorqueSamples`): the samples of a new run are added to them and the model
//!   refitted, exactly as if it had been fitted on every run's samples at once. A version 1 file
//!   (no statistics) still warm-starts a config, but cannot grow.
//!
//! A robot's state folder (`[learning] robot_state = "DIR"`) holds its model as
//! [`ROBOT_STATE_MODEL`]; after every run of the config the last trial of each case is added to it
//! (any trial is valid data: the torque its spring supplied against its own motion, whether the
//! trial tracked well or not), once: `kept_runs` holds a fingerprint of each run's trials
//! ([`trials_fingerprint`]), and a run already there is not added again. An empty folder is
//! started from the config's `warm_start` model, when that one can grow, plus the run.

use crate::config::fnv1a64;
use crate::{Experiment, RunResult};
use pliant_control::{ControlError, JointFeedforwardModel, TorqueSamples};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file's `format`.
pub const FORMAT: &str = "pliant-feedforward-model";
/// The version written: 2 (with the fit's statistics). Version 1 files are read too.
pub const VERSION: u32 = 2;
/// The model's file name in a robot's state folder.
pub const ROBOT_STATE_MODEL: &str = "feedforward-model.json";
/// The largest model file read, bytes (a model is about 8 KB, plus some 60 bytes per case it was
/// trained on: room for some 250 000 cases).
const MAX_FILE_BYTES: u64 = 16 << 20;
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
    /// Fingerprints of the runs added ([`trials_fingerprint`]): a run whose trials are already in
    /// the model (the same run kept again, a learner that replayed its trials) is not added twice.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub kept_runs: Vec<String>,
}

/// A fingerprint of the trials a run adds to a model: FNV-1a (64 bit) over the bits of the
/// positions and applied references of each case's last trial. Equal trials, equal fingerprint;
/// a new run on hardware (new measurements) differs.
pub fn trials_fingerprint(result: &RunResult) -> String {
    let mut h = crate::config::FNV1A64_OFFSET;
    for case in &result.cases {
        for log in &case.last_trial.logs {
            for v in log.q.iter().chain(&log.r) {
                h = crate::config::fnv1a64_update(h, &v.to_bits().to_le_bytes());
            }
        }
    }
    format!("{h:016x}")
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
        m.check()?;
        Ok(m)
    }

    /// What [`Self::read`] checks of a model (format, version, every joint's coefficients and
    /// statistics finite and consistent): a model that fails is never written
    /// ([`Self::to_file_bytes`]).
    pub fn check(&self) -> Result<(), String> {
        if self.format != FORMAT || !(1..=VERSION).contains(&self.version) {
            return Err(format!(
                "format `{}` version {}: expected `{FORMAT}` version 1 to {VERSION}",
                self.format, self.version
            ));
        }
        for (i, j) in self.joints.iter().enumerate() {
            j.check().map_err(|why| format!("joints[{i}]: {why}"))?;
            if self.version >= 2 && j.statistics.is_none() {
                return Err(format!("joints[{i}]: a version {} model must hold its statistics", self.version));
            }
        }
        Ok(())
    }

    /// The model file's bytes, only for a model that reads back: checked ([`Self::check`]), and
    /// the JSON parsed again and compared, so a number that JSON cannot hold (`inf`, `NaN`,
    /// written as `null`) is an error here instead of a file the next run refuses.
    pub fn to_file_bytes(&self) -> Result<Vec<u8>, String> {
        self.check().map_err(|why| format!("refusing to write a model that would not load: {why}"))?;
        let json = serde_json::to_vec_pretty(self).map_err(|e| format!("encoding the model: {e}"))?;
        let back: Self =
            serde_json::from_slice(&json).map_err(|e| format!("refusing to write a model that would not load: {e}"))?;
        if back != *self {
            return Err("refusing to write a model that would not load: it does not read back as written".into());
        }
        Ok(json)
    }

    /// Whether runs can be added to the model: every joint must hold its statistics (version 2).
    pub fn can_grow(&self) -> Result<(), String> {
        match self.joints.iter().position(|j| j.statistics.is_none()) {
            None => Ok(()),
            Some(i) => Err(format!(
                "joints[{i}] has no statistics (a version {} model): it can warm-start a config (`warm_start = \"FILE\"`) but not grow; move it out of the robot state folder (a model `pliant train-ff` fits can take its place)",
                self.version
            )),
        }
    }

    /// Fits a new model on the last trial of every case of `result` (a run of `e`).
    pub fn from_run(e: &Experiment, result: &RunResult) -> Result<Self, ControlError> {
        let mut samples = vec![TorqueSamples::default(); e.dof()];
        collect(e, result, &mut samples)?;
        let mut model = fit(e, &samples, run_names(e, result))?;
        model.kept_runs.push(trials_fingerprint(result));
        Ok(model)
    }

    /// Adds the last trial of every case of `result` (a run of `e`, this model's robot) to the
    /// model's statistics and refits it. `false`: the model already holds these trials
    /// ([`Self::kept_runs`]), and nothing changed.
    pub fn grow(&mut self, e: &Experiment, result: &RunResult) -> Result<bool, String> {
        self.check_for(e)?;
        self.can_grow()?;
        let fingerprint = trials_fingerprint(result);
        if self.kept_runs.contains(&fingerprint) {
            return Ok(false);
        }
        let mut samples: Vec<TorqueSamples> =
            self.joints.iter().map(|j| j.statistics.clone().unwrap_or_default()).collect();
        collect(e, result, &mut samples).map_err(|err| err.to_string())?;
        let mut joints = Vec::with_capacity(samples.len());
        for (i, s) in samples.iter().enumerate() {
            joints.push(s.fit().map_err(|err| format!("joint {i}: {err}"))?);
        }
        self.joints = joints;
        self.version = VERSION;
        self.trained_on.extend(run_names(e, result));
        self.kept_runs.push(fingerprint);
        Ok(true)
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

/// A robot's state folder (`[learning] robot_state`): where its feedforward model is kept across
/// tasks (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    /// The folder (created when the model is first kept).
    pub dir: PathBuf,
}

impl RobotState {
    /// The model's file, [`ROBOT_STATE_MODEL`] in the folder.
    pub fn model_path(&self) -> PathBuf {
        self.dir.join(ROBOT_STATE_MODEL)
    }

    /// The model kept for `e`'s robot: `None` while nothing has been kept; an error for a file
    /// that is not a model, or another robot's.
    pub fn read_model(&self, e: &Experiment) -> Result<Option<FeedforwardModel>, String> {
        let path = self.model_path();
        if !path.exists() {
            return Ok(None);
        }
        // Every run of a config with a state folder adds to its model: it must be able to grow.
        let model = FeedforwardModel::read(&path).and_then(|m| m.check_for(e).and_then(|()| m.can_grow()).map(|()| m));
        model.map(Some).map_err(|why| format!("{}: {why}", path.display()))
    }
}

/// How the cases of a run of `e` are named in a model's `trained_on`.
fn run_names(e: &Experiment, result: &RunResult) -> Vec<String> {
    result.cases.iter().map(|c| format!("{}: {}", e.source.display(), c.name)).collect()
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
        kept_runs: Vec::new(),
    })
}
