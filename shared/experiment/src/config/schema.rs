//! The TOML schema of an experiment file: the `*Spec` types as serde reads them
//! (`deny_unknown_fields`, units in the field names) and their defaults; nothing is checked here.

use pliant_control::DeltaDefinition;
use pliant_model::{SensorConfig, SpringModel};
use serde::Deserialize;
use std::path::PathBuf;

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
    /// (default true; docs/simulator.md, "Integration", and `pliant_sim::plant` document the bounds). `false` keeps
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

/// `[[robot.joints]]`: a joint and, on a chain, the link it drives (the `link_*` fields are a
/// chain's only; a Delta robot's arms are in `[robot.delta]`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointSpec {
    pub link_length_m: Option<f64>,
    pub link_mass_kg: Option<f64>,
    /// Centre of mass from the joint along the link, m.
    pub link_com_m: Option<f64>,
    /// Inertia about the centre of mass, kg·m².
    pub link_inertia_kg_m2: Option<f64>,
    #[serde(default)]
    pub armature_kg_m2: f64,
    pub damping_nms_per_rad: f64,
    #[serde(default)]
    pub coulomb_nm: f64,
    #[serde(default = "default_coulomb_smoothing")]
    pub coulomb_smoothing_rad_per_s: f64,
    /// Transmission; default the qbmove of the paper's eq. 25.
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

/// Which robot `[robot]` describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotKind {
    /// A planar serial chain (default): `plane`, `base_angle_rad`, links in `[[robot.joints]]`.
    #[default]
    Chain,
    /// A 3-DoF Delta robot: `[robot.delta]`, three `[[robot.joints]]` (the motors, arm order),
    /// `[[robot.obstacles]]`.
    Delta,
}

/// `[robot]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    #[serde(default)]
    pub kind: RobotKind,
    /// A chain's plane of motion (required for a chain; a Delta robot's gravity is along -z).
    pub plane: Option<Plane>,
    /// Absolute angle of link 0 at `q_0 = 0`, rad from +x (counter-clockwise).
    #[serde(default)]
    pub base_angle_rad: f64,
    pub joints: Vec<JointSpec>,
    #[serde(default)]
    pub sensors: SensorConfig,
    /// A Delta robot's arms, platform and tool.
    pub delta: Option<DeltaSpec>,
    /// A Delta robot's obstacles.
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
}

/// `[robot.delta]`: the Delta robot's geometry (from a robot file) and masses, lumped by the
/// rule of `pliant_sim::delta` (each forearm half at its elbow, half at the platform).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeltaSpec {
    /// A robot file with a `[delta]` table (`pliant_model::delta::DeltaGeometry`'s fields),
    /// relative to the config file.
    pub geometry: PathBuf,
    pub upper_arm_mass_kg: f64,
    /// From the motor axis, m.
    pub upper_arm_com_m: f64,
    /// About the arm's centre of mass, kg·m².
    pub upper_arm_inertia_kg_m2: f64,
    /// One forearm (both rods), kg.
    pub forearm_mass_kg: f64,
    pub platform_mass_kg: f64,
    /// The tool sphere's centre from the platform centre, base frame (z up), m.
    #[serde(default)]
    pub tool_offset_m: [f64; 3],
    /// The tool sphere's radius, m: what touches the obstacles.
    pub tool_radius_m: f64,
    /// Along -z, m/s² (default 9.81).
    #[serde(default = "default_gravity")]
    pub gravity_m_per_s2: f64,
}

fn default_gravity() -> f64 {
    9.81
}

/// `[[robot.obstacles]]`: a solid the Delta's tool must not enter, with a Hunt-Crossley contact
/// law; base frame (z up), m.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum ObstacleSpec {
    /// A vertical cylinder standing on the floor up to `top_z_m`.
    Column {
        name: String,
        centre_m: [f64; 2],
        radius_m: f64,
        top_z_m: f64,
        stiffness_n_per_m1_5: f64,
        #[serde(default)]
        damping_s_per_m: f64,
    },
    /// An axis-aligned box.
    Block {
        name: String,
        min_m: [f64; 3],
        max_m: [f64; 3],
        stiffness_n_per_m1_5: f64,
        #[serde(default)]
        damping_s_per_m: f64,
    },
}

/// `[task]`: what each joint must track.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// `qhat_i(t)`, one per joint, rad (or give `demonstration` or `plan` instead).
    #[serde(default)]
    pub references: Vec<ProfileSpec>,
    /// `d_i(t)`, one per joint, rad (qbmove co-contraction; from the plan with `demonstration` or
    /// `plan`).
    #[serde(default)]
    pub stiffness: Vec<ProfileSpec>,
    /// A Delta robot's demonstrated platform path (`pliant_planner::demo`'s CSV, relative to the
    /// config file), planned when the config loads into the references and stiffness inputs.
    pub demonstration: Option<PathBuf>,
    /// A plan file written by `pliant plan` (`pliant_planner::plan`'s CSV), used as it is.
    pub plan: Option<PathBuf>,
    /// The planner's settings for `demonstration` (`pliant_planner::PlanSettings`; defaults when
    /// absent).
    pub planner: Option<pliant_planner::PlanSettings>,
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
    /// The offline law: `"paper"` (default, (24)) or `"inversion"` (plant inversion from each
    /// joint's own model, `pliant_control::learning`).
    #[serde(default = "default_law")]
    pub law: String,
    /// A feedforward model file (`pliant train-ff`) of this robot, or `"robot"` for the model kept
    /// in `robot_state`: each case starts from its prediction instead of `r^0` (11), and is learned
    /// cold too, for the comparison (unless `cold_baseline = false`).
    pub warm_start: Option<PathBuf>,
    /// The robot's state folder: its feedforward model is kept there across tasks, every run
    /// adding the last trial of each case to it (`pliant_experiment::transfer`).
    pub robot_state: Option<PathBuf>,
    /// With a warm start, also learn each case cold (as `<case>.cold`) for the report's
    /// comparison; default true.
    pub cold_baseline: Option<bool>,
    /// With `robot_state`: a run repeating a task on devices is new measurements, added to the
    /// model again (default false: the same task on the same plant is added once; on the
    /// simulator always).
    pub keep_repeats: Option<bool>,
    /// With `robot_state`: the weight, in (0, 1], of the samples kept so far when a run is added
    /// (exponential forgetting); default 1 (every run at full weight).
    pub forgetting: Option<f64>,
    /// The inversion law's gain gamma, in (0, 2); default 0.8 (`pliant_control::DEFAULT_INVERSION_GAIN`).
    pub inversion_gain: Option<f64>,
    #[serde(default)]
    pub guard: GuardSpec,
}

fn default_law() -> String {
    "paper".into()
}

fn yes() -> bool {
    true
}

fn default_q_filter() -> f64 {
    10.0
}

/// `[learning.guard]`. Unset fields take the law's defaults: the paper's law window 5, growth
/// 1.5, reduction 0.5, 4 roll-backs; the inversion law (a monotonic guard: roll back and halve the
/// gain as soon as E grows past the best by 20 %) window 1, growth 1.2, reduction 0.5, 8
/// roll-backs.
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct GuardSpec {
    pub enabled: Option<bool>,
    pub window: Option<usize>,
    pub growth_factor: Option<f64>,
    pub gain_reduction: Option<f64>,
    pub max_rollbacks: Option<usize>,
}

/// `[identification]`.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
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
    /// 1.5; see docs/method.md, "PII tuning").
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
    /// `[admission]`: the bounds a fleet's trial must keep to be learned from.
    #[serde(default)]
    pub admission: AdmissionSpec,
}

/// `[admission]` (every field optional; defaults in [`pliant_node::Admission`]): a fleet's
/// learner learns from a trial only within these bounds, runs a refused one again, and stops
/// after `max_refusals` refusals of one trial.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdmissionSpec {
    /// Late commands, as a fraction of the trial's commands (ticks × joints).
    pub max_late_commands: Option<f64>,
    /// Ticks started more than a period late, as a fraction of the trial's ticks.
    pub max_deadline_misses: Option<f64>,
    /// p99 of the tick-start lateness, as a fraction of the period.
    pub max_tick_lateness_p99: Option<f64>,
    /// Readings a device did not answer, per trial.
    pub max_stale_readings: Option<u64>,
    /// Refusals of one trial before the run stops.
    pub max_refusals: Option<usize>,
}
