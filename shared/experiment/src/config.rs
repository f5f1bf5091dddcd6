//! Experiment configuration: the TOML schema (`*Spec` types, `deny_unknown_fields`, units in the
//! field names) and its validation into an [`Experiment`], which is all the runner needs. Every
//! error names the file and the field (or the CSV line) and says what is expected; nothing runs
//! before a config validates.
//!
//! - `schema`: the TOML types as read ([`ExperimentSpec`] and its sections);
//! - `validate`: their validation, section by section, into an [`Experiment`] ([`validate`]);
//! - `tables`: reading the CSV tables a profile may name;
//! - `naming`: case names and their file-system-safe form ([`slug`]);
//! - [`budget`]: a run's memory and work, estimated before it runs, and the limits it must meet.

pub mod budget;
mod naming;
mod schema;
mod tables;
mod validate;

pub use budget::{BudgetError, Limits, RunEstimate};
pub use naming::slug;
pub use schema::{
    CaseSpec, ControllerSpec, DeltaSpec, ExperimentSpec, GuardSpec, IdentificationSpec, ImpactSpec, JointSpec,
    LearningSpec, LevelSpec, ModelSource, ObstacleSpec, ParallelSpringSpec, Plane, ProfileSpec, RobotKind, RobotSpec,
    TaskSpec, TimingSpec,
};
pub use validate::{
    identifier, load_delta_geometry, validate, MAX_ITERATIONS, MAX_NAME_CHARS, MAX_PHASE_S, MAX_TRIAL_SAMPLES,
    PERIOD_RANGE_S, R_RANGE,
};
pub(crate) use validate::{robot_params, Ctx};

use pliant_control::{DeltaDefinition, GainSettings, GuardSettings, LearningSettings, StopRule};
use pliant_model::{Grid, SampledProfile, SensorConfig};
use pliant_sim::{Integration, RobotParams, Wall};
use std::path::{Path, PathBuf};

/// A config error: which file, which field, what was expected.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Read { file: PathBuf, source: std::io::Error },
    /// TOML syntax or a field of the wrong type; `line` 0 when the parser gives no position.
    /// The message never quotes the file's text (the path may name a file that is not a config).
    #[error("{file}{}: {message}", if *line > 0 { format!(", line {line}, column {column}") } else { String::new() })]
    Parse { file: PathBuf, line: usize, column: usize, message: String },
    #[error("{file}: `{field}`: {message}")]
    Invalid { file: PathBuf, field: String, message: String },
    #[error("{file}, line {line}: {message}")]
    Table { file: PathBuf, line: usize, message: String },
}

impl ConfigError {
    /// A TOML error of `file`, whose text is `text`, as a [`ConfigError::Parse`].
    pub fn parse(file: &Path, text: &str, err: &toml::de::Error) -> Self {
        let (line, column) = match err.span() {
            Some(span) => {
                let before = &text.as_bytes()[..span.start.min(text.len())];
                let line = before.iter().filter(|b| **b == b'\n').count() + 1;
                let column = before.iter().rev().take_while(|b| **b != b'\n').count() + 1;
                (line, column)
            }
            None => (0, 0),
        };
        Self::Parse { file: file.into(), line, column, message: err.message().trim().to_string() }
    }

    /// Reads a config or robot file (a regular file of at most
    /// [`pliant_model::input::MAX_CONFIG_BYTES`]).
    pub fn read_config(path: &Path) -> Result<String, Self> {
        pliant_model::input::read_text(path, pliant_model::input::MAX_CONFIG_BYTES)
            .map_err(|source| ConfigError::Read { file: path.into(), source })
    }
}

/// How a case's R is chosen.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum RChoice {
    Fixed(f64),
    /// The smallest R whose delta of `definition` is within `nm_per_rad`.
    Budget {
        nm_per_rad: f64,
        definition: DeltaDefinition,
    },
}

/// One validated case.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Case {
    pub name: String,
    pub r: RChoice,
    /// `d_i` per joint, sampled on the grid.
    pub stiffness: Vec<SampledProfile>,
}

/// The impact phase, validated.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Impact {
    pub wall: Wall,
    pub integration: Integration,
    /// The PII baseline, when asked for.
    pub pii: Option<PiiPlan>,
    /// Samples of the hold phase after the trial.
    pub hold_len: usize,
    /// The first sample at which the reference itself reaches the bar.
    pub nominal_contact: usize,
}

/// The PII baseline of the impact phase.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PiiPlan {
    /// Tracking factor of the tuning procedure (> 1).
    pub tracking_factor: f64,
    /// Also run the paper's gains as written.
    pub paper_gains: bool,
}

/// Where a Delta robot's planned task came from, for the report. Serialized (the fingerprint's
/// form, [`Experiment::fingerprint`]) without its file and the planner's report, which vary from
/// run to run without changing the trials.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TaskPlan {
    /// The demonstration or plan file.
    #[serde(skip)]
    pub source: PathBuf,
    /// The demonstration, when the task was planned from one.
    pub demonstration: Option<pliant_planner::Demonstration>,
    /// The planned platform path on the trial's samples, m (base frame).
    pub planned_p_m: Vec<[f64; 3]>,
    /// The planner settings, when planned from a demonstration.
    pub settings: Option<pliant_planner::PlanSettings>,
    /// The trajectory IK's report, when planned now.
    #[serde(skip)]
    pub report: Option<pliant_planner::TrajectoryReport>,
    /// The stiffness inputs the plan gave (the task's default), per joint.
    pub stiffness: Vec<SampledProfile>,
}

/// A validated experiment: everything the runner needs. Serialized, it is the canonical form
/// that [`Experiment::fingerprint`] hashes: every field that determines the trials, in
/// declaration order, without the config's path, where the robot's model is kept and the
/// admission bounds (`#[serde(skip)]`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Experiment {
    pub name: String,
    pub description: String,
    #[serde(skip)]
    pub source: PathBuf,
    pub grid: Grid,
    pub integration: Integration,
    pub robot: RobotParams,
    /// A Delta robot's task as planned (`[task] demonstration` or `plan`).
    pub task_plan: Option<TaskPlan>,
    pub sensors: SensorConfig,
    pub references: Vec<SampledProfile>,
    pub gains: GainSettings,
    pub model: ModelSource,
    pub learning: LearningSettings,
    pub stop: StopRule,
    pub guard: GuardSettings,
    /// `[learning] warm_start`: the robot's feedforward model, whose prediction starts each case
    /// instead of `r^0` (11); the run then learns each case twice, cold and warm (unless
    /// `cold_baseline` is false).
    pub warm_start: Option<crate::transfer::FeedforwardModel>,
    /// `[learning] cold_baseline` (default true): with a warm start, also learn each case cold.
    pub cold_baseline: bool,
    /// `[learning] robot_state`: the folder that keeps the robot's feedforward model across tasks
    /// (the runs of this config add to it; the caller writes it, the runner does not). Where the
    /// model is kept does not change the trials (the model used, `warm_start`, does).
    #[serde(skip)]
    pub robot_state: Option<crate::transfer::RobotState>,
    pub identification: IdentificationSpec,
    pub cases: Vec<Case>,
    pub impact: Option<Impact>,
    /// `[admission]`: the bounds a fleet's trial must keep to be learned from (they decide which
    /// trials are kept, not what a trial does: no part of the fingerprint).
    #[serde(skip)]
    pub admission: pliant_node::Admission,
}

impl Experiment {
    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.robot.dof()
    }

    /// Replaces a planned task's references, and its default stiffness inputs (in every case that
    /// uses them), by `table`'s (a plan another planner made, e.g. the fleet's planner service);
    /// returns the largest change of a reference, rad. An error says why the table does not fit.
    pub fn use_plan(&mut self, table: &pliant_planner::PlanTable) -> Result<f64, String> {
        let Some(plan) = self.task_plan.as_mut() else {
            return Err("the task was not planned (no `demonstration` or `plan`)".into());
        };
        let (references, stiffness) = validate::plan_profiles(table, &self.grid)?;
        let change = references
            .iter()
            .zip(&self.references)
            .flat_map(|(a, b)| a.value.iter().zip(&b.value).map(|(x, y)| (x - y).abs()))
            .fold(0.0, f64::max);
        for case in &mut self.cases {
            if case.stiffness == plan.stiffness {
                case.stiffness = stiffness.clone();
            }
        }
        plan.stiffness = stiffness;
        plan.planned_p_m = table.p_m.iter().take(self.grid.len).copied().collect();
        self.references = references;
        Ok(change)
    }

    /// A fingerprint of everything that determines this experiment's trials: the validated
    /// config (robot, sensors and their seeds, references, stiffness inputs, timing, controller
    /// weights, cases, learning, identification, impact) and this build's version. Two runs
    /// with equal fingerprints run equal trials; a state folder written under another one must
    /// not be replayed. 16 hex digits: FNV-1a, 64 bit, over `pliant VERSION | ` and the
    /// experiment as JSON (its `Serialize` form: declared field order, floats in shortest
    /// round-trip form, without the file's path, the planner's report, where the model is kept
    /// and the admission bounds). Not the `Debug` text, whose form Rust does not promise to
    /// keep: a new compiler must not make a state folder another experiment's.
    pub fn fingerprint(&self) -> String {
        let json = serde_json::to_string(self).expect("an experiment serializes: no map has non-string keys");
        let text = format!("pliant {} | {json}", env!("CARGO_PKG_VERSION"));
        format!("{:016x}", fnv1a64(&text))
    }

    /// The start pose: every reference's first sample, rad.
    pub fn q0(&self) -> Vec<f64> {
        self.references.iter().map(|p| p.value[0]).collect()
    }
}

/// FNV-1a, 64 bit, of `text` (the fingerprints' hash: stable across builds and platforms).
pub fn fnv1a64(text: &str) -> u64 {
    pliant_msgs::fnv1a64(text.as_bytes())
}

pub use pliant_msgs::{fnv1a64_update, FNV1A64_OFFSET};

/// The environment variable that caps every config's `[learning] max_iterations` (read by
/// [`load`]): for a quick smoke run of any command (the documentation's commands run in CI under
/// it). It only lowers: a config asking fewer trials keeps its own.
pub const MAX_ITERATIONS_ENV: &str = "PLIANT_MAX_ITERATIONS";

/// Reads, parses and validates a config file; `PLIANT_MAX_ITERATIONS`, when set, caps
/// `[learning] max_iterations` (said on stderr).
pub fn load(path: &Path) -> Result<Experiment, ConfigError> {
    let text = ConfigError::read_config(path)?;
    let mut spec: ExperimentSpec = toml::from_str(&text)
        .map_err(|e| other_kind_of_file(path, &text).unwrap_or_else(|| ConfigError::parse(path, &text, &e)))?;
    if let Some(cap) = iterations_cap(path)? {
        if cap < spec.learning.max_iterations {
            tracing::warn!(
                "{MAX_ITERATIONS_ENV}={cap}: {} learns for at most {cap} iterations (its config says {})",
                path.display(),
                spec.learning.max_iterations
            );
            spec.learning.max_iterations = cap;
        }
    }
    validate(spec, path)
}

/// `PLIANT_MAX_ITERATIONS` as a positive count, `None` when unset or empty.
fn iterations_cap(path: &Path) -> Result<Option<usize>, ConfigError> {
    let Some(value) = std::env::var_os(MAX_ITERATIONS_ENV) else { return Ok(None) };
    let value = value.to_string_lossy();
    if value.trim().is_empty() {
        return Ok(None);
    }
    match value.trim().parse::<usize>() {
        Ok(cap) if cap >= 1 => Ok(Some(cap)),
        _ => Err(ConfigError::Invalid {
            file: path.into(),
            field: "learning.max_iterations".into(),
            message: format!(
                "{MAX_ITERATIONS_ENV}=`{value}` in the environment: expected a whole number of at least 1"
            ),
        }),
    }
}

/// A file that fails to parse as an experiment config because it is another of the project's
/// files (a fleet file, a robot file): said so, with the command that takes it.
fn other_kind_of_file(path: &Path, text: &str) -> Option<ConfigError> {
    let table: toml::Table = toml::from_str(text).ok()?;
    let (what, hint) = if table.contains_key("robots") {
        (
            "a fleet file (`[[robots]]`), not an experiment config",
            format!("run it with `pliant fleet up {}`", path.display()),
        )
    } else if table.contains_key("robot") && !table.contains_key("task") && !table.contains_key("timing") {
        (
            "a robot file (a `[robot]` without `[timing]` or `[task]`), not an experiment config",
            format!(
                "replay inputs through it with `pliant simulate {} --inputs INPUTS.csv --out OUT.csv`",
                path.display()
            ),
        )
    } else {
        return None;
    };
    Some(ConfigError::Parse { file: path.into(), line: 0, column: 0, message: format!("{what}: {hint}") })
}
