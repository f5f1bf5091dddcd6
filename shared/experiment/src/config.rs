//! Experiment configuration: the TOML schema (`*Spec` types, `deny_unknown_fields`, units in the
//! field names) and its validation into an [`Experiment`], which is all the runner needs. Every
//! error names the file and the field (or the CSV line) and says what is expected; nothing runs
//! before a config validates.

use pliant_control::{DeltaDefinition, GainSettings, GuardSettings, LearningSettings, QFilter, StopRule};
use pliant_model::{CubicSpline, Grid, Profile, SampledProfile, SensorConfig, Spring, SpringModel};
use pliant_sim::{ChainParams, Integration, JointParams, LinkParams, Wall};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// A config error: which file, which field, what was expected.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Read { file: PathBuf, source: std::io::Error },
    #[error("{file}: {message}")]
    Parse { file: PathBuf, message: String },
    #[error("{file}: `{field}`: {message}")]
    Invalid { file: PathBuf, field: String, message: String },
    #[error("{file}, line {line}: {message}")]
    Table { file: PathBuf, line: usize, message: String },
}

/// A time profile as written in a config (`{ kind = "cosine", amplitude = 0.26, ... }`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ProfileSpec {
    /// `value` for all t.
    Constant { value: f64 },
    /// `sum_i coefficients[i] t^i`.
    Polynomial { coefficients: Vec<f64> },
    /// `offset + amplitude cos(angular_frequency t + phase)`.
    Cosine {
        amplitude: f64,
        angular_frequency_rad_per_s: f64,
        #[serde(default)]
        phase_rad: f64,
        #[serde(default)]
        offset: f64,
    },
    /// A CSV file with a header: the time column `t_s` and the value column `column` (relative
    /// paths are relative to the config file). Interpolated by a natural cubic spline.
    Table { path: PathBuf, column: String },
    /// Piecewise-constant levels joined by C2 smoothstep transitions of `blend_s` (for stiffness
    /// inputs: stiff while positioning, soft while passing obstacles).
    Schedule { levels: Vec<LevelSpec>, blend_s: f64 },
}

/// `{ until_s = .., value = .. }`: a schedule level (the last one's `until_s` may be omitted).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LevelSpec {
    pub until_s: Option<f64>,
    pub value: f64,
}

fn default_period() -> f64 {
    1e-3
}
fn one() -> usize {
    1
}

/// `[timing]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingSpec {
    /// Control period, s (default 1 ms).
    #[serde(default = "default_period")]
    pub period_s: f64,
    /// Trial duration, s; the trial covers `[0, duration_s)`.
    pub duration_s: f64,
    /// RK4 substeps per control period, at least (default 1).
    #[serde(default = "one")]
    pub substeps: usize,
    /// Add substeps, period by period, where the integrator's stability bound asks for them
    /// (default true; the README's "Simulator" and `pliant_sim::plant` document the bounds). `false` keeps
    /// exactly `substeps`.
    #[serde(default = "yes")]
    pub stability_bound: bool,
}

/// The plane of motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Plane {
    /// No gravity.
    Horizontal,
    /// Gravity 9.81 m/s² along -y.
    Vertical,
}

/// `[[robot.joints]]`: a joint and the link it drives.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointSpec {
    pub link_length_m: f64,
    pub link_mass_kg: f64,
    /// Centre of mass from the joint along the link, m.
    pub link_com_m: f64,
    /// Inertia about the centre of mass, kg·m².
    pub link_inertia_kg_m2: f64,
    #[serde(default)]
    pub armature_kg_m2: f64,
    pub damping_nms_per_rad: f64,
    #[serde(default)]
    pub coulomb_nm: f64,
    #[serde(default = "default_coulomb_smoothing")]
    pub coulomb_smoothing_rad_per_s: f64,
    /// Transmission; default the qbmove of SPEC eq. 25.
    #[serde(default)]
    pub spring: SpringModel,
    /// An unmodelled spring in parallel with the joint.
    pub parallel_spring: Option<ParallelSpringSpec>,
}

fn default_coulomb_smoothing() -> f64 {
    0.01
}

/// `parallel_spring = { stiffness_nm_per_rad = .., rest_rad = .. }`.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParallelSpringSpec {
    pub stiffness_nm_per_rad: f64,
    pub rest_rad: f64,
}

/// `[robot]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    pub plane: Plane,
    /// Absolute angle of link 0 at `q_0 = 0`, rad from +x (counter-clockwise).
    #[serde(default)]
    pub base_angle_rad: f64,
    pub joints: Vec<JointSpec>,
    #[serde(default)]
    pub sensors: SensorConfig,
}

/// `[task]`: what each joint must track.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// `qhat_i(t)`, one per joint, rad.
    pub references: Vec<ProfileSpec>,
    /// `d_i(t)`, one per joint, rad (qbmove co-contraction).
    pub stiffness: Vec<ProfileSpec>,
}

/// Where the controller's joint model comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelSource {
    /// Step-response identification on the simulated robot (default; the paper's procedure).
    Identified,
    /// The simulator's own values (diagonal inertia at the start pose): for comparisons only.
    True,
}

/// `[controller]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerSpec {
    /// `R` of (19) unless a case or a delta budget sets it.
    pub r: Option<f64>,
    /// Ask for a closed-loop stiffness change budget (N·m/rad) instead of an R.
    pub delta_budget_nm_per_rad: Option<f64>,
    /// Which delta a budget bounds (this one and the cases'): `loaded_max` (default: the worst
    /// case along the trajectory) or `unloaded` (the paper's figure, at zero deflection). An
    /// error where no budget is given.
    pub delta_definition: Option<DeltaDefinition>,
    #[serde(default = "default_q")]
    pub q: [f64; 2],
    #[serde(default = "default_eps")]
    pub eps: f64,
    #[serde(default = "default_model")]
    pub model: ModelSource,
}

fn default_q() -> [f64; 2] {
    [1.0, 0.01]
}
fn default_eps() -> f64 {
    0.9
}
fn default_model() -> ModelSource {
    ModelSource::Identified
}

/// `[learning]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearningSpec {
    pub max_iterations: usize,
    pub e_threshold_rad: Option<f64>,
    /// Q-filter cutoff, Hz; `0` turns the filter off (the paper's literal law). Default 10 Hz.
    #[serde(default = "default_q_filter")]
    pub q_filter_hz: f64,
    #[serde(default)]
    pub guard: GuardSpec,
}

fn default_q_filter() -> f64 {
    10.0
}

/// `[learning.guard]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuardSpec {
    #[serde(default = "yes")]
    pub enabled: bool,
    #[serde(default = "default_window")]
    pub window: usize,
    #[serde(default = "default_growth")]
    pub growth_factor: f64,
    #[serde(default = "default_reduction")]
    pub gain_reduction: f64,
    #[serde(default = "default_rollbacks")]
    pub max_rollbacks: usize,
}

fn yes() -> bool {
    true
}
fn default_window() -> usize {
    5
}
fn default_growth() -> f64 {
    1.5
}
fn default_reduction() -> f64 {
    0.5
}
fn default_rollbacks() -> usize {
    4
}

impl Default for GuardSpec {
    fn default() -> Self {
        Self {
            enabled: true,
            window: default_window(),
            growth_factor: default_growth(),
            gain_reduction: default_reduction(),
            max_rollbacks: default_rollbacks(),
        }
    }
}

/// `[identification]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IdentificationSpec {
    #[serde(default = "default_step")]
    pub step_rad: f64,
    #[serde(default = "default_settle")]
    pub settle_s: f64,
    #[serde(default = "default_record")]
    pub record_s: f64,
}

fn default_step() -> f64 {
    0.1
}
fn default_settle() -> f64 {
    3.0
}
fn default_record() -> f64 {
    1.5
}

impl Default for IdentificationSpec {
    fn default() -> Self {
        Self { step_rad: default_step(), settle_s: default_settle(), record_s: default_record() }
    }
}

/// `[[cases]]`: one learning run each; unset fields fall back to `[controller]` / `[task]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseSpec {
    pub name: Option<String>,
    pub r: Option<f64>,
    pub delta_budget_nm_per_rad: Option<f64>,
    /// As `[controller] delta_definition`, for this case's budget (an error without one);
    /// default that of `[controller]`.
    pub delta_definition: Option<DeltaDefinition>,
    pub stiffness: Option<Vec<ProfileSpec>>,
}

/// `[impact]`: after learning, a rigid bar is placed and one trial is run under each learned
/// controller and under the PII baseline (28).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImpactSpec {
    /// The link that hits the bar and where along it, m.
    pub link: usize,
    pub probe_m: f64,
    /// The bar is radial, met by link 0's probe at this absolute angle (rad from +x).
    pub contact_angle_rad: f64,
    pub stiffness_n_per_m1_5: f64,
    #[serde(default)]
    pub damping_s_per_m: f64,
    /// RK4 substeps per control period during the impact trials, at least (more where the
    /// stability bound asks for them, as `[timing] stability_bound` says).
    #[serde(default = "default_impact_substeps")]
    pub substeps: usize,
    /// Also run the PII controller (28), with gains tuned to track comparably (below).
    #[serde(default = "yes")]
    pub pii: bool,
    /// The PII's gains are the paper's (2, 2, 0.3) times the smallest scale whose tracking error
    /// E on the free trajectory is at most this factor times the best learned case's E (default
    /// 1.5; see the README's "PII tuning").
    #[serde(default = "default_pii_factor")]
    pub pii_tracking_factor: f64,
    /// Also run the PII with the paper's gains as written, for comparison (default false).
    #[serde(default)]
    pub pii_paper_gains: bool,
    /// After the trial, hold the final reference (and each controller's final feedforward and
    /// gains) this long against the bar, s: shows how hard each controller keeps pressing.
    #[serde(default)]
    pub hold_s: f64,
}

fn default_impact_substeps() -> usize {
    10
}
fn default_pii_factor() -> f64 {
    1.5
}

/// The whole file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentSpec {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub timing: TimingSpec,
    pub robot: RobotSpec,
    pub task: TaskSpec,
    pub controller: ControllerSpec,
    pub learning: LearningSpec,
    #[serde(default)]
    pub identification: IdentificationSpec,
    #[serde(default)]
    pub cases: Vec<CaseSpec>,
    pub impact: Option<ImpactSpec>,
}

/// How a case's R is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RChoice {
    Fixed(f64),
    /// The smallest R whose delta of `definition` is within `nm_per_rad`.
    Budget {
        nm_per_rad: f64,
        definition: DeltaDefinition,
    },
}

/// One validated case.
#[derive(Debug, Clone)]
pub struct Case {
    pub name: String,
    pub r: RChoice,
    /// `d_i` per joint, sampled on the grid.
    pub stiffness: Vec<SampledProfile>,
}

/// The impact phase, validated.
#[derive(Debug, Clone)]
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
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PiiPlan {
    /// Tracking factor of the tuning procedure (> 1).
    pub tracking_factor: f64,
    /// Also run the paper's gains as written.
    pub paper_gains: bool,
}

/// A validated experiment: everything the runner needs.
#[derive(Debug, Clone)]
pub struct Experiment {
    pub name: String,
    pub description: String,
    pub source: PathBuf,
    pub grid: Grid,
    pub integration: Integration,
    pub chain: ChainParams,
    pub sensors: SensorConfig,
    pub references: Vec<SampledProfile>,
    pub gains: GainSettings,
    pub model: ModelSource,
    pub learning: LearningSettings,
    pub stop: StopRule,
    pub guard: GuardSettings,
    pub identification: IdentificationSpec,
    pub cases: Vec<Case>,
    pub impact: Option<Impact>,
}

impl Experiment {
    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.chain.joints.len()
    }

    /// The start pose: every reference's first sample, rad.
    pub fn q0(&self) -> Vec<f64> {
        self.references.iter().map(|p| p.value[0]).collect()
    }
}

/// Reads, parses and validates a config file.
pub fn load(path: &Path) -> Result<Experiment, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { file: path.into(), source })?;
    let spec: ExperimentSpec =
        toml::from_str(&text).map_err(|e| ConfigError::Parse { file: path.into(), message: e.to_string() })?;
    validate(spec, path)
}

pub(crate) struct Ctx<'a> {
    pub(crate) file: &'a Path,
}

impl<'a> Ctx<'a> {
    pub(crate) fn new(file: &'a Path) -> Self {
        Self { file }
    }

    pub(crate) fn err(&self, field: impl Into<String>, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid { file: self.file.into(), field: field.into(), message: message.into() }
    }

    pub(crate) fn positive(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number > 0, got {v}")))
        }
    }

    fn non_negative(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number >= 0, got {v}")))
        }
    }

    fn profile(&self, field: &str, spec: &ProfileSpec, grid: &Grid) -> Result<SampledProfile, ConfigError> {
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(v)
            } else {
                Err(self.err(format!("{field}.{name}"), format!("must be finite, got {v}")))
            }
        };
        let profile = match spec {
            ProfileSpec::Constant { value } => Profile::Constant(finite("value", *value)?),
            ProfileSpec::Polynomial { coefficients } => {
                if coefficients.is_empty() {
                    return Err(self.err(format!("{field}.coefficients"), "needs at least one coefficient"));
                }
                for c in coefficients {
                    finite("coefficients", *c)?;
                }
                Profile::Polynomial(coefficients.clone())
            }
            ProfileSpec::Cosine { amplitude, angular_frequency_rad_per_s, phase_rad, offset } => Profile::Cosine {
                amplitude: finite("amplitude", *amplitude)?,
                omega_rad_per_s: finite("angular_frequency_rad_per_s", *angular_frequency_rad_per_s)?,
                phase_rad: finite("phase_rad", *phase_rad)?,
                offset: finite("offset", *offset)?,
            },
            ProfileSpec::Schedule { levels, blend_s } => {
                let levels = levels
                    .iter()
                    .enumerate()
                    .map(|(k, l)| match (l.until_s, k + 1 == levels.len()) {
                        (Some(until_s), _) => Ok(pliant_planner::StiffnessLevel { until_s, d_rad: l.value }),
                        (None, true) => Ok(pliant_planner::StiffnessLevel { until_s: f64::INFINITY, d_rad: l.value }),
                        (None, false) => Err(self
                            .err(format!("{field}.levels[{k}].until_s"), "missing (only the last level may omit it)")),
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                let schedule = pliant_planner::StiffnessSchedule::new(levels, *blend_s, 1.0)
                    .map_err(|e| self.err(format!("{field}.levels"), e.to_string()))?;
                return Ok(schedule.sample(grid));
            }
            ProfileSpec::Table { path, column } => {
                let path = if path.is_relative() {
                    self.file.parent().unwrap_or(Path::new(".")).join(path)
                } else {
                    path.clone()
                };
                Profile::Table(read_table(&path, column, grid)?)
            }
        };
        Ok(profile.sample(grid))
    }
}

/// Reads column `column` against `t_s` from a CSV file into a spline; the table must cover the
/// trial.
fn read_table(path: &Path, column: &str, grid: &Grid) -> Result<CubicSpline, ConfigError> {
    let table_err = |line: usize, message: String| ConfigError::Table { file: path.into(), line, message };
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| ConfigError::Read { file: path.into(), source: std::io::Error::other(e.to_string()) })?;
    let headers = reader.headers().map_err(|e| table_err(1, e.to_string()))?.clone();
    let find = |name: &str| {
        headers.iter().position(|h| h == name).ok_or_else(|| {
            table_err(
                1,
                format!(
                    "no column `{name}` in the header (columns: {})",
                    headers.iter().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    };
    let (ti, vi) = (find("t_s")?, find(column)?);
    let (mut t, mut v) = (Vec::new(), Vec::new());
    for (row, record) in reader.records().enumerate() {
        let line = row + 2;
        let record = record.map_err(|e| table_err(line, e.to_string()))?;
        if record.len() != headers.len() {
            return Err(table_err(line, format!("{} fields, the header has {}", record.len(), headers.len())));
        }
        let num = |i: usize| {
            record[i].parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| {
                table_err(line, format!("`{}` in column `{}` is not a finite number", &record[i], &headers[i]))
            })
        };
        let (tv, vv) = (num(ti)?, num(vi)?);
        if let Some(&prev) = t.last() {
            if tv <= prev {
                return Err(table_err(
                    line,
                    format!("time t_s = {tv} does not increase (previous row {prev}); t_s must be strictly increasing"),
                ));
            }
        }
        t.push(tv);
        v.push(vv);
    }
    if t.len() < 2 {
        return Err(table_err(t.len() + 1, format!("needs at least 2 rows, found {}", t.len())));
    }
    let (first, last) = (t[0], t[t.len() - 1]);
    let end = grid.time(grid.len - 1);
    if first > 0.0 || last < end {
        return Err(table_err(2, format!("the table spans t_s = {first}..{last} s but the trial needs 0..{end} s")));
    }
    CubicSpline::new(t, v).map_err(|e| table_err(0, e.to_string()))
}

/// Validates a parsed spec (`file` names it in errors).
pub fn validate(spec: ExperimentSpec, file: &Path) -> Result<Experiment, ConfigError> {
    let cx = Ctx { file };
    if spec.name.trim().is_empty() {
        return Err(cx.err("name", "must not be empty"));
    }
    // Timing.
    let period = cx.positive("timing.period_s", spec.timing.period_s)?;
    let duration = cx.positive("timing.duration_s", spec.timing.duration_s)?;
    if duration < 10.0 * period {
        return Err(cx.err("timing.duration_s", format!("{duration} s is shorter than 10 control periods")));
    }
    if spec.timing.substeps == 0 || spec.timing.substeps > pliant_sim::MAX_SUBSTEPS {
        return Err(cx.err("timing.substeps", format!("must be 1 to {}", pliant_sim::MAX_SUBSTEPS)));
    }
    let integration = |min_substeps| Integration { min_substeps, stability_bound: spec.timing.stability_bound };
    let grid = Grid::new(duration, period);

    // Robot.
    let chain = robot_params(&spec.robot, &cx)?;
    let n = chain.joints.len();
    spec.robot.sensors.validate().map_err(|e| cx.err("robot.sensors", e.to_string()))?;

    // Task.
    if spec.task.references.len() != n {
        return Err(
            cx.err("task.references", format!("needs one profile per joint ({n}), got {}", spec.task.references.len()))
        );
    }
    let references = spec
        .task
        .references
        .iter()
        .enumerate()
        .map(|(i, p)| cx.profile(&format!("task.references[{i}]"), p, &grid))
        .collect::<Result<Vec<_>, _>>()?;
    let stiffness_of = |field: &str, list: &[ProfileSpec]| -> Result<Vec<SampledProfile>, ConfigError> {
        if list.len() != n {
            return Err(cx.err(field, format!("needs one profile per joint ({n}), got {}", list.len())));
        }
        let mut out = Vec::with_capacity(n);
        for (i, p) in list.iter().enumerate() {
            let s = cx.profile(&format!("{field}[{i}]"), p, &grid)?;
            if let Some((j, v)) = s.value.iter().enumerate().find(|(_, v)| !(**v >= 0.0 && **v <= 1.0)) {
                return Err(cx.err(
                    format!("{field}[{i}]"),
                    format!("d must stay within [0, 1] rad; it is {v} at t = {:.3} s", grid.time(j)),
                ));
            }
            out.push(s);
        }
        Ok(out)
    };
    let default_stiffness = stiffness_of("task.stiffness", &spec.task.stiffness)?;

    // Controller.
    let c = &spec.controller;
    cx.positive("controller.q[0]", c.q[0])?;
    cx.positive("controller.q[1]", c.q[1])?;
    if !(c.eps > 0.0 && c.eps < 1.0) {
        return Err(cx.err("controller.eps", format!("must lie in (0, 1), got {}", c.eps)));
    }
    let r_choice = |field: &str,
                    r: Option<f64>,
                    budget: Option<f64>,
                    definition: DeltaDefinition|
     -> Result<Option<RChoice>, ConfigError> {
        match (r, budget) {
            (Some(_), Some(_)) => Err(cx.err(field, "give either `r` or `delta_budget_nm_per_rad`, not both")),
            (Some(r), None) => Ok(Some(RChoice::Fixed(cx.positive(&format!("{field}.r"), r)?))),
            (None, Some(b)) => Ok(Some(RChoice::Budget {
                nm_per_rad: cx.positive(&format!("{field}.delta_budget_nm_per_rad"), b)?,
                definition,
            })),
            (None, None) => Ok(None),
        }
    };
    let default_definition = c.delta_definition.unwrap_or_default();
    let any_budget =
        c.delta_budget_nm_per_rad.is_some() || spec.cases.iter().any(|cs| cs.delta_budget_nm_per_rad.is_some());
    if c.delta_definition.is_some() && !any_budget {
        return Err(cx.err(
            "controller.delta_definition",
            "has no effect: neither [controller] nor any case gives `delta_budget_nm_per_rad`",
        ));
    }
    if let Some(k) =
        spec.cases.iter().position(|cs| cs.delta_definition.is_some() && cs.delta_budget_nm_per_rad.is_none())
    {
        return Err(cx.err(
            format!("cases[{k}].delta_definition"),
            "has no effect without `delta_budget_nm_per_rad` in the same case",
        ));
    }
    let default_r = r_choice("controller", c.r, c.delta_budget_nm_per_rad, default_definition)?;

    // Cases.
    let mut cases = Vec::new();
    if spec.cases.is_empty() {
        let r = default_r.ok_or_else(|| {
            cx.err("controller.r", "missing: set `r` or `delta_budget_nm_per_rad` (or give [[cases]])")
        })?;
        cases.push(Case { name: case_name(None, r, None), r, stiffness: default_stiffness.clone() });
    }
    for (k, cs) in spec.cases.iter().enumerate() {
        let field = format!("cases[{k}]");
        let r = r_choice(&field, cs.r, cs.delta_budget_nm_per_rad, cs.delta_definition.unwrap_or(default_definition))?
            .or(default_r)
            .ok_or_else(|| cx.err(format!("{field}.r"), "missing, and [controller] sets no default"))?;
        let stiffness = match &cs.stiffness {
            Some(list) => stiffness_of(&format!("{field}.stiffness"), list)?,
            None => default_stiffness.clone(),
        };
        let name = case_name(cs.name.as_deref(), r, cs.stiffness.as_ref().map(|_| &stiffness));
        if cases.iter().any(|c: &Case| c.name == name || crate::output::slug(&c.name) == crate::output::slug(&name)) {
            return Err(cx.err(
                format!("{field}.name"),
                format!("duplicate case name `{name}` (names must differ in letters and digits: they name the output folders)"),
            ));
        }
        cases.push(Case { name, r, stiffness });
    }

    // Learning.
    let l = &spec.learning;
    if l.max_iterations == 0 {
        return Err(cx.err("learning.max_iterations", "must be at least 1"));
    }
    if let Some(th) = l.e_threshold_rad {
        cx.positive("learning.e_threshold_rad", th)?;
    }
    cx.non_negative("learning.q_filter_hz", l.q_filter_hz)?;
    let nyquist = 0.5 / period;
    if l.q_filter_hz >= nyquist {
        return Err(cx.err("learning.q_filter_hz", format!("must be below the Nyquist frequency {nyquist} Hz")));
    }
    let g = &l.guard;
    if g.window == 0 {
        return Err(cx.err("learning.guard.window", "must be at least 1"));
    }
    if !(g.growth_factor > 1.0) {
        return Err(cx.err("learning.guard.growth_factor", format!("must be > 1, got {}", g.growth_factor)));
    }
    if !(g.gain_reduction > 0.0 && g.gain_reduction < 1.0) {
        return Err(cx.err("learning.guard.gain_reduction", format!("must lie in (0, 1), got {}", g.gain_reduction)));
    }

    // Identification.
    let id = &spec.identification;
    cx.positive("identification.step_rad", id.step_rad)?;
    if !(id.settle_s >= 10.0 * period) {
        return Err(cx.err(
            "identification.settle_s",
            format!("must cover at least 10 control periods ({} s), got {}", 10.0 * period, id.settle_s),
        ));
    }
    if !(id.record_s >= 100.0 * period) {
        return Err(cx.err(
            "identification.record_s",
            format!("must cover at least 100 control periods ({} s), got {}", 100.0 * period, id.record_s),
        ));
    }

    // Impact.
    let impact = match &spec.impact {
        None => None,
        Some(im) => {
            if im.link != 0 {
                return Err(cx.err(
                    "impact.link",
                    format!(
                        "the bar is radial about the base joint, so only link 0 can meet it (got link {})",
                        im.link
                    ),
                ));
            }
            if im.probe_m > spec.robot.joints[0].link_length_m {
                return Err(cx.err(
                    "impact.probe_m",
                    format!(
                        "{} m lies beyond the end of link 0 ({} m)",
                        im.probe_m, spec.robot.joints[0].link_length_m
                    ),
                ));
            }
            if im.link >= n {
                return Err(cx.err("impact.link", format!("joint {} does not exist (the robot has {n})", im.link)));
            }
            if im.substeps == 0 || im.substeps > pliant_sim::MAX_SUBSTEPS {
                return Err(cx.err("impact.substeps", format!("must be 1 to {}", pliant_sim::MAX_SUBSTEPS)));
            }
            let wall = Wall::radial(
                im.link,
                cx.positive("impact.probe_m", im.probe_m)?,
                im.contact_angle_rad,
                cx.positive("impact.stiffness_n_per_m1_5", im.stiffness_n_per_m1_5)?,
                cx.non_negative("impact.damping_s_per_m", im.damping_s_per_m)?,
            );
            let hold = cx.non_negative("impact.hold_s", im.hold_s)?;
            if !(im.pii_tracking_factor >= 1.0 && im.pii_tracking_factor.is_finite()) {
                return Err(cx.err(
                    "impact.pii_tracking_factor",
                    format!("must be a finite number >= 1, got {}", im.pii_tracking_factor),
                ));
            }
            // The first sample at which the reference's absolute link angle reaches the bar.
            let nominal_contact = (0..grid.len)
                .find(|&j| {
                    let angle: f64 =
                        spec.robot.base_angle_rad + references[..=im.link].iter().map(|p| p.value[j]).sum::<f64>();
                    angle >= im.contact_angle_rad
                })
                .ok_or_else(|| {
                    cx.err(
                        "impact.contact_angle_rad",
                        format!("the reference never reaches the bar at {} rad", im.contact_angle_rad),
                    )
                })?;
            if nominal_contact == 0 {
                return Err(cx.err(
                    "impact.contact_angle_rad",
                    format!(
                        "the link starts at or past the bar ({} rad): place the bar ahead of the start pose",
                        im.contact_angle_rad
                    ),
                ));
            }
            Some(Impact {
                wall,
                integration: integration(im.substeps),
                pii: im
                    .pii
                    .then_some(PiiPlan { tracking_factor: im.pii_tracking_factor, paper_gains: im.pii_paper_gains }),
                hold_len: (hold / period).round() as usize,
                nominal_contact,
            })
        }
    };

    let experiment = Experiment {
        name: spec.name,
        description: spec.description,
        source: file.into(),
        grid,
        integration: integration(spec.timing.substeps),
        chain,
        sensors: spec.robot.sensors,
        references,
        gains: GainSettings { q: c.q, r: 1.0, eps: c.eps },
        model: c.model,
        learning: LearningSettings { q_filter: (l.q_filter_hz > 0.0).then_some(QFilter { cutoff_hz: l.q_filter_hz }) },
        stop: StopRule { max_iterations: l.max_iterations, e_threshold_rad: l.e_threshold_rad },
        guard: GuardSettings {
            enabled: g.enabled,
            window: g.window,
            growth_factor: g.growth_factor,
            gain_reduction: g.gain_reduction,
            max_rollbacks: g.max_rollbacks,
        },
        identification: spec.identification.clone(),
        cases,
        impact,
    };
    check_reach(&experiment, &cx)?;
    Ok(experiment)
}

/// Validates `[robot]` into the simulator's chain parameters.
pub(crate) fn robot_params(robot: &RobotSpec, cx: &Ctx) -> Result<ChainParams, ConfigError> {
    let n = robot.joints.len();
    if n == 0 || n > pliant_sim::MAX_LINKS {
        return Err(cx.err("robot.joints", format!("needs 1 to {} joints, got {n}", pliant_sim::MAX_LINKS)));
    }
    let mut links = Vec::with_capacity(n);
    let mut joints = Vec::with_capacity(n);
    for (i, j) in robot.joints.iter().enumerate() {
        let f = |name: &str| format!("robot.joints[{i}].{name}");
        links.push(LinkParams {
            length_m: cx.non_negative(&f("link_length_m"), j.link_length_m)?,
            mass_kg: cx.positive(&f("link_mass_kg"), j.link_mass_kg)?,
            com_m: cx.non_negative(&f("link_com_m"), j.link_com_m)?,
            inertia_kg_m2: cx.non_negative(&f("link_inertia_kg_m2"), j.link_inertia_kg_m2)?,
        });
        j.spring.validate().map_err(|e| cx.err(f("spring"), e.to_string()))?;
        let parallel = match j.parallel_spring {
            Some(p) => Some((cx.non_negative(&f("parallel_spring.stiffness_nm_per_rad"), p.stiffness_nm_per_rad)?, {
                if !p.rest_rad.is_finite() {
                    return Err(cx.err(f("parallel_spring.rest_rad"), "must be finite"));
                }
                p.rest_rad
            })),
            None => None,
        };
        joints.push(JointParams {
            spring: j.spring,
            damping_nms_per_rad: cx.non_negative(&f("damping_nms_per_rad"), j.damping_nms_per_rad)?,
            coulomb_nm: cx.non_negative(&f("coulomb_nm"), j.coulomb_nm)?,
            coulomb_smoothing_rad_per_s: cx
                .positive(&f("coulomb_smoothing_rad_per_s"), j.coulomb_smoothing_rad_per_s)?,
            armature_kg_m2: cx.non_negative(&f("armature_kg_m2"), j.armature_kg_m2)?,
            parallel_spring: parallel,
        });
    }
    if !robot.base_angle_rad.is_finite() {
        return Err(cx.err("robot.base_angle_rad", "must be finite"));
    }
    Ok(ChainParams {
        links,
        joints,
        gravity_m_per_s2: match robot.plane {
            Plane::Horizontal => 0.0,
            Plane::Vertical => 9.81,
        },
        base_angle_rad: robot.base_angle_rad,
    })
}

fn case_name(given: Option<&str>, r: RChoice, _stiffness: Option<&Vec<SampledProfile>>) -> String {
    match (given, r) {
        (Some(name), _) => name.to_string(),
        (None, RChoice::Fixed(r)) => format!("R={r}"),
        (None, RChoice::Budget { nm_per_rad, .. }) => format!("delta<={nm_per_rad}"),
    }
}

/// Checks that the springs can realise every case's reference within their deflection range:
/// the joint torques the rigid bodies need along `qhat` (full inverse dynamics, friction and
/// parallel springs included) must be reachable with `|q - r| <= max_deflection`.
fn check_reach(e: &Experiment, cx: &Ctx) -> Result<(), ConfigError> {
    let plant = pliant_sim::build_model(&e.chain).map_err(|err| cx.err("robot", err.to_string()))?;
    let n = e.dof();
    let (mut q, mut qd, mut qdd) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for case in &e.cases {
        for j in 0..e.grid.len {
            for i in 0..n {
                q[i] = e.references[i].value[j];
                qd[i] = e.references[i].rate[j];
                qdd[i] = e.references[i].accel[j];
            }
            let tau = plant.inverse_dynamics(&q, &qd, &qdd);
            for i in 0..n {
                let jp = &e.chain.joints[i];
                let mut need = tau[i]
                    + jp.damping_nms_per_rad * qd[i]
                    + jp.coulomb_nm * (qd[i] / jp.coulomb_smoothing_rad_per_s).tanh();
                if let Some((k, rest)) = jp.parallel_spring {
                    need += k * (q[i] - rest);
                }
                let d = case.stiffness[i].value[j];
                let x = jp
                    .spring
                    .deflection_for_torque(-need, d)
                    .map_err(|err| cx.err(format!("robot.joints[{i}].spring"), err.to_string()))?;
                if x.abs() > jp.spring.max_deflection() {
                    return Err(cx.err(
                        format!("task.references[{i}]"),
                        format!(
                            "case `{}`: the spring of joint {i} cannot realise the reference at t = {:.3} s: it needs {need:.4} N·m, \
                             a deflection of {x:.4} rad, beyond its range of {} rad (at d = {d})",
                            case.name,
                            e.grid.time(j),
                            jp.spring.max_deflection()
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}
