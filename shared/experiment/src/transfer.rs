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
//! {"format": "pliant-feedforward-model", "version": 3, "robot": "9f3c0c7a5be2d611",
//!  "dt_s": 0.001, "trained_on": ["configs/transfer/train-cos.toml: R=3", "..."],
//!  "joints": [{"features": ["qdd", "qd", "one", "sin_q", "cos_q", "friction_sign"],
//!              "theta": [...], "samples": 59800, "residual_rms_nm": 0.0021,
//!              "statistics": {"gram": [[...6], ...6 rows], "moment": [...6],
//!                             "sum_u2": 12.5, "count": 59800}}, ...]}
//! ```
//!
//! - `features` name the joint's own features, and in a coupled model (version 3,
//!   `pliant train-ff --structure coupled`) the other joints' too, `qdd[j]`, `qd[j]`,
//!   `sin_q[j]`, `cos_q[j]` (`pliant_control::transfer::Structure`); `gram` is one row and
//!   column per feature. A model grows in its own structure.
//!
//! - `robot` is the fingerprint of the robot it was trained on ([`robot_fingerprint`]: its
//!   links, joints, springs, damping and gravity, not its task): a config on another robot
//!   refuses the file.
//! - `statistics` (version 2) are the fit's sufficient statistics
//!   (`pliant_control::TorqueSamples`): the samples of a new run are added to them and the model
//!   refitted, exactly as if it had been fitted on every run's samples at once. A version 1 file
//!   (no statistics) still warm-starts a config, but cannot grow. Reading refits every joint
//!   from its statistics and refuses coefficients that are not their fit (an edited file).
//!
//! The warm start of a case ([`FeedforwardModel::warm_start`]) scores, per joint, how far the
//! task's planned motion lies from the motion the model was fitted on (its extrapolation figure,
//! `pliant_control::transfer::FeatureDistance`), and blends the model's first table with the
//! cold start (11) by that figure ([`blend_weight`]); after the first trial the runner compares
//! the start with the cold model on the torque the springs actually supplied, and restarts a joint
//! cold whose start did worse.
//!
//! A robot's state folder (`[learning] robot_state = "DIR"`) holds its model as
//! [`ROBOT_STATE_MODEL`]; after every run of the config the last trial of each case is added to it
//! (any trial is valid data: the torque its spring supplied against its own motion, whether the
//! trial tracked well or not), once per task and plant: `kept_runs` holds each run's key
//! ([`run_key`]: the task and plant, not the tables it started from), and a run already there is
//! not added again (`[learning] keep_repeats = true` adds a repeat on devices, new measurements).
//! `[learning] forgetting` down-weights the runs kept so far each time one is added. An empty
//! folder is started from the config's `warm_start` model, when that one can grow, plus the run.

use crate::config::fnv1a64;
use crate::{Experiment, RunResult};
use pliant_control::transfer::{Extrapolation, Feature, MeasuredMotion, Structure};
use pliant_control::{ControlError, JointFeedforwardModel, TorqueSamples};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file's `format`.
pub const FORMAT: &str = "pliant-feedforward-model";
/// The version written: 3 (features may name other joints' motion, a coupled model). Versions 1
/// (no statistics) and 2 (the joint's own features) are read too.
pub const VERSION: u32 = 3;
/// The model's file name in a robot's state folder.
pub const ROBOT_STATE_MODEL: &str = "feedforward-model.json";
/// The largest model file read, bytes (a model is about 8 KB, plus some 60 bytes per case it was
/// trained on: room for some 250 000 cases).
const MAX_FILE_BYTES: u64 = 16 << 20;
/// The cutoff of the position filter before differentiation, Hz (as the default Q-filter).
const CUTOFF_HZ: f64 = 10.0;
/// Up to this extrapolation figure the first tables are the model's whole (see
/// [`blend_weight`]).
pub const EXTRAPOLATION_TRUSTED: f64 = 5.0;
/// From this extrapolation figure on, the robot starts cold (see [`blend_weight`]).
pub const EXTRAPOLATION_COLD: f64 = 50.0;
/// After the first trial, a joint restarts cold when its start's torque residual exceeds the
/// cold model's by more than this factor (within it the two are not told apart, and a restart
/// gives up a trial's learning).
pub const RESTART_MARGIN: f64 = 1.1;

/// The weight of a model's first tables against the cold start (11), from the task's
/// extrapolation figure `x` (the largest over the joints of their samples' 95th-percentile
/// distance from the training's, 1 being as typical as a training sample, [`Extrapolation`]): 1
/// up to [`EXTRAPOLATION_TRUSTED`], 0 from [`EXTRAPOLATION_COLD`], linear in `ln x` between.
/// Why these: the distance's mean over the training samples is 1, so at most one in five of them
/// lie at 5 or beyond and at most one in fifty at 50 (Markov's inequality; for the shipped
/// chain's cosine training far fewer); a task whose motion is, for 5 % of its samples, where at
/// most one training sample in fifty was asks the model to extrapolate, and a load model
/// extrapolates badly in the robot's pose (gravity and the coupling change with every joint's
/// angle: a far pose made the warm start 3.6 times worse than cold). The largest over the joints,
/// because each joint's load depends on the others' motion: a joint whose own motion is familiar
/// while another's is not is extrapolating too (an own-structure model cannot see it in its own
/// features). A model without statistics (version 1) cannot be scored and is used whole.
pub fn blend_weight(x: Option<f64>) -> f64 {
    let Some(x) = x else { return 1.0 };
    if x <= EXTRAPOLATION_TRUSTED {
        1.0
    } else if x >= EXTRAPOLATION_COLD {
        0.0
    } else {
        (EXTRAPOLATION_COLD / x).ln() / (EXTRAPOLATION_COLD / EXTRAPOLATION_TRUSTED).ln()
    }
}

/// The robot's extrapolation figure from its joints' ([`blend_weight`]): the largest; `None` when
/// a joint could not be scored (a model without statistics) or there are none.
pub fn robot_figure(joints: impl IntoIterator<Item = Option<f64>>) -> Option<f64> {
    joints.into_iter().try_fold(None, |largest: Option<f64>, x| x.map(|x| Some(largest.map_or(x, |l| l.max(x)))))?
}

/// A case's first tables from a model, and per joint how they were made.
#[derive(Debug, Clone, PartialEq)]
pub struct WarmTables {
    /// Per joint: `r^0 = r_cold + w (r_model - r_cold)`, rad.
    pub tables: Vec<Vec<f64>>,
    pub joints: Vec<JointWarmStart>,
}

/// How one joint's first table was made from a model, and what its first trial showed (filled
/// in by the runner).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JointWarmStart {
    pub joint: usize,
    /// The task's extrapolation figure against the joint's model (`null`: a model without
    /// statistics).
    pub figure: Option<f64>,
    /// The largest distance of any of the task's samples.
    pub max: Option<f64>,
    /// The model's weight `w` in the first table (1: the model's table, 0: the cold start).
    pub weight: f64,
    /// After the first trial: the RMS of the torque the spring supplied minus the load the first
    /// table was made for (the blend of the model's and the cold model's), and minus the cold
    /// model's load (`I q'' + beta q' + Delta`), both on the measured motion, N·m.
    pub trial1_residual_warm_nm: Option<f64>,
    pub trial1_residual_cold_nm: Option<f64>,
    /// The joint's start explained its first trial's torque worse than the cold model: it was
    /// restarted from the cold start at trial 2.
    pub restarted_cold: bool,
}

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
    /// Keys of the runs added ([`run_key`]: the task and the plant, or a repeat's measurements): a
    /// run already in the model (the same task run again on the same plant, a learner that
    /// replayed its trials) is not added twice.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub kept_runs: Vec<String>,
}

/// Where a run's trials ran, for [`run_key`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunPlant {
    /// The simulator (in process, or a fleet's simulated plant): the same task gives the same
    /// measurements.
    Simulator,
    /// Devices, named by what identifies them (a qbmove bus's port and ids): a repeat measures
    /// anew.
    Devices(String),
}

/// The key a run is kept under in a model's `kept_runs`: what makes it the same run. That is the
/// task and the plant ([`task_fingerprint`], and the devices it ran on), not the tables it
/// started from (a warm start from the robot's own model changes them at every run, yet the
/// simulator then measures the same physics along the same task). With `keep_repeats` on
/// devices, a repeat is new measurements and its key is its trials ([`trials_fingerprint`]);
/// on the simulator a repeat is always the same run.
pub fn run_key(e: &Experiment, result: &RunResult, plant: &RunPlant, keep_repeats: bool) -> String {
    match plant {
        RunPlant::Simulator => format!("task {} on the simulator", task_fingerprint(e)),
        RunPlant::Devices(_) if keep_repeats => format!("trials {}", trials_fingerprint(result)),
        RunPlant::Devices(which) => {
            format!("task {} on {:016x}", task_fingerprint(e), crate::config::fnv1a64(which))
        }
    }
}

/// A fingerprint of a config's task and plant alone: its timing, integration, robot, sensors
/// (with their seeds), references and each case's stiffness inputs; not its controller, learning
/// settings, warm start or cases' names (16 hex digits, FNV-1a over their full-precision debug
/// form).
pub fn task_fingerprint(e: &Experiment) -> String {
    let stiffness: Vec<_> = e.cases.iter().map(|c| &c.stiffness).collect();
    let text = format!(
        "task | {:?} | {:?} | {:?} | {:?} | {:?} | {:?}",
        e.grid, e.integration, e.robot, e.sensors, e.references, stiffness
    );
    format!("{:016x}", crate::config::fnv1a64(&text))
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
        let dof = self.joints.len();
        for (i, j) in self.joints.iter().enumerate() {
            j.check(i, dof).map_err(|why| format!("joints[{i}]: {why}"))?;
            if self.version < 3 && j.structure(i, dof) != Some(Structure::Own) {
                return Err(format!("joints[{i}]: a version {} model has the joint's own features only", self.version));
            }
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

    /// The structure of the model's joints (a model read or fitted here has one for all).
    pub fn structure(&self) -> Structure {
        let dof = self.joints.len();
        self.joints.first().and_then(|j| j.structure(0, dof)).unwrap_or_default()
    }

    /// Fits a new model of `structure` on the last trial of every case of `result` (a run of `e`).
    pub fn from_run(
        e: &Experiment,
        result: &RunResult,
        plant: &RunPlant,
        structure: Structure,
    ) -> Result<Self, ControlError> {
        let mut samples = empty_samples(e.dof(), structure);
        collect(e, result, structure, &mut samples)?;
        let mut model = fit(e, structure, &samples, run_names(e, result))?;
        model.kept_runs.push(run_key(e, result, plant, keep_repeats(e)));
        Ok(model)
    }

    /// Adds the last trial of every case of `result` (a run of `e` on `plant`, this model's
    /// robot) to the model's statistics and refits it. `false`: the model already holds this run
    /// ([`Self::kept_runs`], [`run_key`]), and nothing changed.
    pub fn grow(&mut self, e: &Experiment, result: &RunResult, plant: &RunPlant) -> Result<bool, String> {
        self.check_for(e)?;
        self.can_grow()?;
        let fingerprint = run_key(e, result, plant, keep_repeats(e));
        if self.kept_runs.contains(&fingerprint) {
            return Ok(false);
        }
        let structure = self.structure();
        let dof = self.joints.len();
        let mut samples: Vec<TorqueSamples> = self
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| j.statistics.clone().unwrap_or_else(|| TorqueSamples::new(structure.features(i, dof).len())))
            .collect();
        let forgetting = e.robot_state.as_ref().map_or(1.0, |s| s.forgetting);
        samples.iter_mut().for_each(|s| s.forget(forgetting));
        collect(e, result, structure, &mut samples).map_err(|err| err.to_string())?;
        let mut joints = Vec::with_capacity(samples.len());
        for (i, s) in samples.iter().enumerate() {
            joints.push(s.fit(&structure.features(i, dof), i).map_err(|err| format!("joint {i}: {err}"))?);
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

    /// The model's own tables of a case: joint `i`'s `r^0` on the references of every joint with
    /// its stiffness `d[i]` (unblended: what a config's check needs to know realisable).
    pub fn warm_tables(&self, e: &Experiment, d: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, ControlError> {
        let springs = e.robot.joints();
        (0..e.dof())
            .map(|i| self.joints[i].warm_start(i, &springs[i].spring, &e.references, &d[i], e.grid.dt_s))
            .collect()
    }

    /// A case's first tables: per joint the model's table blended with the cold start `cold[i]`
    /// (11) by the task's extrapolation figure ([`blend_weight`]). Both tables keep the
    /// deflection within the spring's range, so their blend does.
    pub fn warm_start(&self, e: &Experiment, d: &[Vec<f64>], cold: &[Vec<f64>]) -> Result<WarmTables, ControlError> {
        let model = self.warm_tables(e, d)?;
        let figures: Vec<Option<Extrapolation>> =
            (0..e.dof()).map(|i| self.joints[i].extrapolation(i, &e.references)).collect::<Result<_, _>>()?;
        let w = blend_weight(robot_figure(figures.iter().map(|x| x.map(|x| x.figure))));
        let mut tables = Vec::with_capacity(e.dof());
        let mut joints = Vec::with_capacity(e.dof());
        for (i, ((m, c), x)) in model.iter().zip(cold).zip(figures).enumerate() {
            tables.push(m.iter().zip(c).map(|(m, c)| c + w * (m - c)).collect());
            joints.push(JointWarmStart {
                joint: i,
                figure: x.map(|x| x.figure),
                max: x.map(|x| x.max),
                weight: w,
                trial1_residual_warm_nm: None,
                trial1_residual_cold_nm: None,
                restarted_cold: false,
            });
        }
        Ok(WarmTables { tables, joints })
    }

    /// After a warm-started case's first trial (`trace`, on stiffness inputs `d`): per joint, the
    /// RMS of the torque its spring supplied minus the load its first table was made for
    /// (`w` model + `(1 - w)` cold), and minus the cold model's `cold_load(i, q, q', q'')` alone,
    /// on the measured motion, N·m; `None` for a trial too short to tell.
    pub fn first_trial_residuals(
        &self,
        e: &Experiment,
        trace: &crate::TrialTrace,
        d: &[Vec<f64>],
        weights: &[f64],
        cold_load: impl Fn(usize, f64, f64, f64) -> f64,
    ) -> Result<Option<Vec<(f64, f64)>>, ControlError> {
        let q: Vec<&[f64]> = trace.logs.iter().map(|l| l.q.as_slice()).collect();
        let Some(motion) = MeasuredMotion::new(&q, e.grid.dt_s, CUTOFF_HZ)? else { return Ok(None) };
        let springs = e.robot.joints();
        let mut out = Vec::with_capacity(e.dof());
        for i in 0..e.dof() {
            let u = motion.torque(i, &springs[i].spring, &trace.logs[i].r, &d[i])?;
            let model = self.joints[i].measured_loads(i, &motion)?;
            let m = &motion.joints[i];
            let (mut warm, mut cold) = (0.0, 0.0);
            for (j, k) in (motion.start..motion.end).enumerate() {
                let c = cold_load(i, m.value[k], m.rate[k], m.accel[k]);
                let start = c + weights[i] * (model[j] - c);
                warm += (u[j] - start).powi(2);
                cold += (u[j] - c).powi(2);
            }
            let n = u.len().max(1) as f64;
            out.push(((warm / n).sqrt(), (cold / n).sqrt()));
        }
        Ok(Some(out))
    }
}

/// A robot's state folder (`[learning] robot_state`): where its feedforward model is kept across
/// tasks (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    /// The folder (created when the model is first kept).
    pub dir: PathBuf,
    /// `[learning] keep_repeats`: a run repeated on devices is new measurements and is added
    /// again (on the simulator a repeat is never added).
    pub keep_repeats: bool,
    /// `[learning] forgetting`: before a run is added, the samples kept so far are down-weighted
    /// by this factor in (0, 1] (a run `m` runs old weighs `forgetting^m`: a robot whose springs
    /// age follows them); 1, the default, keeps every run at full weight.
    pub forgetting: f64,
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

/// Whether `e`'s state folder adds a repeat on devices (`[learning] keep_repeats`).
fn keep_repeats(e: &Experiment) -> bool {
    e.robot_state.as_ref().is_some_and(|s| s.keep_repeats)
}

/// How the cases of a run of `e` are named in a model's `trained_on`.
fn run_names(e: &Experiment, result: &RunResult) -> Vec<String> {
    result.cases.iter().map(|c| format!("{}: {}", e.source.display(), c.name)).collect()
}

/// Empty statistics for every joint of a robot of `dof` joints, in `structure`.
pub fn empty_samples(dof: usize, structure: Structure) -> Vec<TorqueSamples> {
    (0..dof).map(|i| TorqueSamples::new(structure.features(i, dof).len())).collect()
}

/// Collects, per joint, the torque samples of the last trial of every case of `result` (a run of
/// `e`), with the features of `structure`.
pub fn collect(
    e: &Experiment,
    result: &RunResult,
    structure: Structure,
    samples: &mut [TorqueSamples],
) -> Result<(), ControlError> {
    let springs = e.robot.joints();
    let dof = e.dof();
    let features: Vec<Vec<Feature>> = (0..dof).map(|i| structure.features(i, dof)).collect();
    for case in &result.cases {
        let trace = &case.last_trial;
        if trace.logs.len() != dof || case.stiffness.len() != dof {
            continue;
        }
        let q: Vec<&[f64]> = trace.logs.iter().map(|l| l.q.as_slice()).collect();
        let Some(motion) = MeasuredMotion::new(&q, e.grid.dt_s, CUTOFF_HZ)? else { continue };
        for (i, s) in samples.iter_mut().enumerate() {
            s.add_trial(&features[i], &motion, i, &springs[i].spring, &trace.logs[i].r, &case.stiffness[i])?;
        }
    }
    Ok(())
}

/// Fits the model of `structure` from the samples of runs of `first`'s robot (`trained_on` names
/// them).
pub fn fit(
    first: &Experiment,
    structure: Structure,
    samples: &[TorqueSamples],
    trained_on: Vec<String>,
) -> Result<FeedforwardModel, ControlError> {
    let dof = samples.len();
    let joints = samples
        .iter()
        .enumerate()
        .map(|(i, s)| s.fit(&structure.features(i, dof), i))
        .collect::<Result<Vec<_>, _>>()?;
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
