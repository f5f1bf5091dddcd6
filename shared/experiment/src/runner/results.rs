//! What a run reports: the trace of a trial, each case's result (E(k), deltas, the joints'
//! models), the PII baseline's tuning and the impact phase's contact forces, and the whole run.

use pliant_control::gains::{ConvergenceChecks, DeltaDefinition, JointGains};
use pliant_control::ident::StepEstimate;
use pliant_control::law::PiiGains;
use pliant_control::session::RollbackEvent;
use pliant_control::{JointModel, TrialLog};
use pliant_model::SampledProfile;
use serde::Serialize;

/// One trial's samples of all joints (measured unless noted).
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrialTrace {
    /// The trial's number (1-based; 0 outside learning).
    pub iteration: usize,
    pub t_s: Vec<f64>,
    pub logs: Vec<TrialLog>,
    /// The feedforward part of each joint's command, rad.
    pub feedforward: Vec<Vec<f64>>,
    /// The simulator's true positions, rad.
    pub q_true: Vec<Vec<f64>>,
    /// Largest total contact force over each control period `[t_j, t_j+1)`, N (impact phase).
    pub contact_force_n: Vec<f64>,
    /// Per obstacle of the robot's scene (a Delta's), the largest contact force over each control
    /// period, N, as the plant logged it; empty without obstacles.
    pub obstacle_force_n: Vec<Vec<f64>>,
    /// Ticks on which the deflection limiter changed a command.
    pub clamped_ticks: u64,
    /// Real-time fleets only (`None` in process and in lockstep): how the wall clock went.
    pub realtime: Option<RealtimeStats>,
}

/// How a trial on the wall clock went (a real-time fleet's plant log).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RealtimeStats {
    /// Commands that arrived too late and were replaced by the previous one.
    pub late_commands: u64,
    /// Ticks that started more than a period late.
    pub deadline_misses: u64,
    /// p99 and max lateness of the tick starts, µs.
    pub tick_lateness_p99_us: f64,
    pub tick_lateness_max_us: f64,
}

/// What the controller of one joint was built from.
#[derive(Debug, Clone, Serialize)]
pub struct JointReport {
    pub model: JointModel,
    /// The step-response fit, when identified.
    pub identification: Option<StepEstimate>,
    /// The simulator's values for comparison: diagonal inertia at the start pose and damping.
    pub true_inertia_kg_m2: f64,
    pub true_damping_nms_per_rad: f64,
    /// Lemma 1 as the paper reports it: `max_t sigma(0, d(t)) |K_pon(t)|`, N·m/rad.
    pub delta_nm_per_rad: f64,
    /// The worst case along the trajectory: `max_t sigma(qhat - r^0, d) |K_pon|`, N·m/rad.
    pub delta_loaded_max_nm_per_rad: f64,
    pub checks: ConvergenceChecks,
    /// Identified over true inertia (1 when the model is the simulator's own).
    pub inertia_ratio: f64,
    /// Condition (21) evaluated with the simulator's inertia instead of the model's:
    /// `max_t |1 - K_doff sigma / I_true|` for the paper's law, `|1 - gamma I_model / I_true|` for
    /// the inversion law (its analogue); above 1, the learning law is not guaranteed to converge
    /// on the real joint.
    pub offline_check_on_true_inertia: f64,
    /// The trial-to-trial error map of the case's law on the simulator's own joint values
    /// (`pliant_control::contraction`): its worst factor and its worst in the learning band.
    pub contraction_on_true_model: pliant_control::Contraction,
}

/// Why learning stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    Threshold,
    MaxIterations,
    Diverged,
}

impl StopReason {
    /// In words, for a person reading a run's output.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Threshold => "stopped at the E threshold",
            Self::MaxIterations => "trial budget used",
            Self::Diverged => "stopped as diverged",
        }
    }
}

/// `n` and the noun, plural unless `n` is 1 (`plural(1, "case", "cases")` is "1 case").
pub fn plural(n: usize, one: &str, many: &str) -> String {
    format!("{n} {}", if n == 1 { one } else { many })
}

/// How E changed from `first` to `last`, in words: "97.5% lower", or "27.1% higher" when it rose.
pub fn e_change(first: f64, last: f64) -> String {
    let change = 100.0 * (1.0 - last / first);
    if change >= 0.0 {
        format!("{change:.1}% lower")
    } else {
        format!("{:.1}% higher", -change)
    }
}

/// The outcome of one case.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    pub name: String,
    #[serde(rename = "R")]
    pub r: f64,
    /// Lemma 1 as the paper reports it, `max_i max_t sigma_i(0, d_i(t)) |K_pon,i(t)|`, N·m/rad.
    pub delta_nm_per_rad: f64,
    pub delta_per_joint_nm_per_rad: Vec<f64>,
    /// The worst case along the trajectory, `max_i max_t sigma_i(qhat_i - r_i^0, d_i) |K_pon,i|`.
    pub delta_loaded_max_nm_per_rad: f64,
    pub delta_loaded_max_per_joint_nm_per_rad: Vec<f64>,
    /// The budget R was found from, when the case gave one.
    pub delta_budget: Option<DeltaBudget>,
    pub joints: Vec<JointReport>,
    /// E(k) of (26), measured positions, rad.
    #[serde(rename = "E")]
    pub e: Vec<f64>,
    #[serde(rename = "E_per_joint")]
    pub e_per_joint: Vec<Vec<f64>>,
    /// E(k) on the simulator's true positions, rad.
    #[serde(rename = "E_true")]
    pub e_true: Vec<f64>,
    pub rms_feedback: Vec<f64>,
    pub rms_feedback_per_joint: Vec<Vec<f64>>,
    pub iterations: usize,
    pub converged: bool,
    pub stop_reason: StopReason,
    pub diverged: bool,
    pub rolled_back: Vec<RollbackEvent>,
    pub best_iteration: usize,
    /// The offline law the case learned with: `paper` or `inversion`.
    pub learning_law: &'static str,
    /// The E a perfect tracker shows through the encoders, rad: the mean magnitude of the
    /// rounding error, a quarter of a step (`2 pi / 2^bits / 4`); `null` without quantisation.
    pub encoder_floor_rad: Option<f64>,
    /// The first iteration whose E is at most twice the encoder floor (`null`: none was).
    pub iterations_to_2x_floor: Option<usize>,
    /// With `[learning] warm_start`: this case learned cold and warm (the rest of the case is the
    /// warm run); `null` otherwise.
    pub warm_start: Option<WarmStartReport>,
    /// With a warm start: how each joint's first table was made (copied into `warm_start`).
    #[serde(skip)]
    pub warm_joints: Vec<crate::transfer::JointWarmStart>,
    /// Control ticks, over all trials and joints, on which the deflection limiter changed a
    /// command (the learning law then learns from the applied value).
    pub deflection_limited_ticks: u64,
    /// Real-time fleets (0 otherwise): commands that arrived too late over all trials, ticks that
    /// started a period late, and the worst p99 / max tick-start lateness of any trial, µs.
    pub late_commands: u64,
    pub deadline_misses: u64,
    pub tick_lateness_p99_us: f64,
    pub tick_lateness_max_us: f64,
    /// A Delta robot's scene: contact with each obstacle per iteration (`null` without obstacles).
    pub obstacles: Option<ObstacleReport>,
    pub wall_time_s: f64,
    #[serde(skip)]
    pub first_trial: TrialTrace,
    #[serde(skip)]
    pub last_trial: TrialTrace,
    #[serde(skip)]
    pub stiffness: Vec<Vec<f64>>,
    #[serde(skip)]
    pub references: Vec<SampledProfile>,
    #[serde(skip)]
    pub final_tables: Vec<Vec<f64>>,
    #[serde(skip)]
    pub gains: Vec<JointGains>,
}

/// A case learned from a feedforward model's prediction (warm) and, unless `cold_baseline` is
/// false, from `r^0` (cold), on the same plant, sensors, seeds and gains. Without the cold
/// baseline `E1_cold` and `iterations_to_2x_floor_cold` are `null` and `E_cold` is empty (with it,
/// a `null` `iterations_to_2x_floor_cold` means the cold run never reached twice the floor).
#[derive(Debug, Clone, Serialize)]
pub struct WarmStartReport {
    /// What the model was trained on.
    pub trained_on: Vec<String>,
    #[serde(rename = "E1_cold")]
    pub e1_cold: Option<f64>,
    #[serde(rename = "E1_warm")]
    pub e1_warm: f64,
    pub iterations_to_2x_floor_cold: Option<usize>,
    pub iterations_to_2x_floor_warm: Option<usize>,
    /// The cold run's E(k), rad (empty without the cold baseline).
    #[serde(rename = "E_cold")]
    pub e_cold: Vec<f64>,
    /// Per joint: how far the task lies from the model's training (its extrapolation figure), the
    /// model's weight in the first table, and what trial 1 showed (a joint whose start explained
    /// its spring's torque worse than the cold model restarts cold at trial 2).
    pub extrapolation: Vec<crate::transfer::JointWarmStart>,
}

impl WarmStartReport {
    pub fn new(model: &crate::transfer::FeedforwardModel, cold: Option<&CaseResult>, warm: &CaseResult) -> Self {
        Self {
            trained_on: model.trained_on.clone(),
            e1_cold: cold.and_then(|c| c.e.first().copied()),
            e1_warm: warm.e.first().copied().unwrap_or(f64::NAN),
            iterations_to_2x_floor_cold: cold.and_then(|c| c.iterations_to_2x_floor),
            iterations_to_2x_floor_warm: warm.iterations_to_2x_floor,
            e_cold: cold.map(|c| c.e.clone()).unwrap_or_default(),
            extrapolation: warm.warm_joints.clone(),
        }
    }
}

/// Contact with the obstacles of the robot's scene, iteration by iteration (iteration `k` is
/// index `k - 1`; a diverged trial gives `null`).
#[derive(Debug, Clone, Serialize)]
pub struct ObstacleReport {
    /// The obstacles, in the config's order.
    pub names: Vec<String>,
    /// Per iteration, the largest contact force with any obstacle during the trial, N.
    pub peak_force_n: Vec<f64>,
    /// Per obstacle and iteration, the largest contact force during the trial, N.
    pub peak_force_per_obstacle_n: Vec<Vec<f64>>,
    /// Per obstacle, the first iteration from which it is cleared: no contact in that trial and
    /// every later one (`null`: still touched in the last trial).
    pub cleared_from_iteration: Vec<Option<usize>>,
}

impl ObstacleReport {
    /// From each obstacle's per-iteration peak force (N; NaN for a diverged trial).
    pub fn new(names: Vec<String>, per_obstacle: Vec<Vec<f64>>) -> Self {
        let iterations = per_obstacle.first().map_or(0, |p| p.len());
        let peak_force_n = (0..iterations)
            .map(|k| {
                per_obstacle
                    .iter()
                    .map(|p| p[k])
                    .fold(0.0, |m: f64, f| if f.is_nan() || m.is_nan() { f64::NAN } else { m.max(f) })
            })
            .collect();
        let cleared_from_iteration = per_obstacle
            .iter()
            .map(|p| {
                // The last iteration that touched (or diverged); cleared from the one after.
                let last_bad = p.iter().rposition(|f| !(*f == 0.0));
                match last_bad {
                    None if p.is_empty() => None,
                    None => Some(1),
                    Some(k) if k + 1 < p.len() => Some(k + 2),
                    Some(_) => None,
                }
            })
            .collect();
        Self { names, peak_force_n, peak_force_per_obstacle_n: per_obstacle, cleared_from_iteration }
    }
}

/// One PII controller's figures on the free trajectory (no bar), as a learned case's last trial
/// would give them.
#[derive(Debug, Clone, Serialize)]
pub struct PiiFreeRun {
    pub gains: PiiGains,
    /// The gains over the paper's (2, 2, 0.3).
    pub scale: f64,
    /// E (26) on the measured positions, rad.
    #[serde(rename = "E")]
    pub e_rad: f64,
    /// RMS of the feedback action over the joints: all of a PII's command is feedback, rad.
    pub rms_feedback_rad: f64,
    /// `max_i max_t sigma_i(0, d_i(t)) kp`: Lemma 1's figure for the proportional gain, as the
    /// paper reports it (the integrators come on top: the PII's static stiffness is unbounded).
    pub delta_nm_per_rad: f64,
    /// `max_i max_t sigma_i(q_i - r_i, d_i) kp` along this free trial, N·m/rad.
    pub delta_loaded_max_nm_per_rad: f64,
}

/// How the PII baseline was tuned (docs/method.md, "PII tuning").
#[derive(Debug, Clone, Serialize)]
pub struct PiiReport {
    /// The procedure in words.
    pub procedure: String,
    pub tracking_factor: f64,
    /// The learned case whose best E sets the target, and that E, rad.
    pub reference_case: String,
    pub reference_e_rad: f64,
    /// `tracking_factor * reference_e_rad`.
    pub target_e_rad: f64,
    /// Whether some scale met the target (if not, `tuned` is the scale of lowest E).
    pub met: bool,
    pub tuned: PiiFreeRun,
    /// The paper's gains as written, on the same free trajectory.
    pub paper: PiiFreeRun,
    /// Every scale tried, with its E (rad; null if the simulation blew up).
    pub sweep: Vec<(f64, f64)>,
}

/// A delta budget as a case asked for it.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct DeltaBudget {
    pub nm_per_rad: f64,
    /// `unloaded` or `loaded_max`: which delta the budget bounds.
    pub definition: DeltaDefinition,
}

/// Contact forces of one controller against the bar.
#[derive(Debug, Clone, Serialize)]
pub struct ImpactResult {
    pub controller: String,
    #[serde(rename = "R")]
    pub r: Option<f64>,
    /// Largest force during the trial (over the integrator's substeps), N.
    pub peak_force_n: f64,
    /// Largest force during the hold phase, N.
    pub hold_peak_force_n: f64,
    /// Mean over a window common to all controllers, from the time the reference reaches the bar
    /// (`window_start_s`) to the end of the trial, N.
    pub mean_force_n: f64,
    pub window_start_s: f64,
    /// Mean over the hold phase after the trial (0 without one), N.
    pub hold_mean_force_n: f64,
    /// At the end of the hold phase, N.
    pub final_force_n: f64,
    pub contact_duration_s: f64,
    pub first_contact_s: Option<f64>,
    pub impulse_n_s: f64,
    /// Time during which the deflection limiter clamped this controller's commands, s.
    pub deflection_limited_s: f64,
    #[serde(skip)]
    pub force_n: Vec<f64>,
}

/// A trial a fleet's learner refused and ran again (see [`pliant_node::admission`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RefusedTrial {
    pub case: String,
    /// `learning` or `identification`.
    pub phase: String,
    pub trial: usize,
    /// The refused attempt's number (`TrialStart::attempt`).
    pub attempt: u64,
    /// Each bound it broke.
    pub why: Vec<String>,
    /// What to change.
    pub diagnosis: String,
    pub figures: pliant_node::Integrity,
}

/// A whole run.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub name: String,
    pub config: String,
    /// The experiment's fingerprint ([`crate::Experiment::fingerprint`]), recorded in the output
    /// folder's marker (not in summary.json).
    #[serde(skip)]
    pub fingerprint: String,
    pub cases: Vec<CaseResult>,
    pub impact: Vec<ImpactResult>,
    /// The PII baseline's tuning and its free-trajectory figures (with an impact phase that
    /// runs it).
    pub pii: Option<PiiReport>,
    /// Where the impact phase ran: the in-process simulator (`pliant run`, and the learner's own
    /// copy of it in a fleet: the impact phase is not run on the fleet's plant); `null` when the
    /// config has no impact phase.
    pub impact_ran_on: Option<String>,
    /// Trials a fleet's learner refused (`[admission]`: their integrity figures were past the
    /// bounds) and ran again; empty in process and in lockstep on the simulator.
    pub refused_trials: Vec<RefusedTrial>,
    pub wall_time_s: f64,
    #[serde(skip)]
    pub t_s: Vec<f64>,
    /// A Delta robot's scene, for the figures (not in summary.json).
    #[serde(skip)]
    pub delta_scene: Option<DeltaScene>,
}

/// What the figures of a Delta robot's run draw besides the trials: the geometry (to turn joint
/// angles into platform positions), the obstacles and the tool, the demonstration and the plan.
#[derive(Debug, Clone)]
pub struct DeltaScene {
    pub geometry: pliant_model::delta::DeltaGeometry,
    pub obstacles: Vec<pliant_sim::Obstacle>,
    /// The tool sphere's centre from the platform centre (m, base frame) and its radius (m).
    pub tool_offset_m: [f64; 3],
    pub tool_radius_m: f64,
    /// The demonstration's sample times (s) and platform positions (m), when the task was planned
    /// from one.
    pub demonstration: Option<(Vec<f64>, Vec<[f64; 3]>)>,
    /// The planned platform path on the trial's samples, m.
    pub planned_p_m: Vec<[f64; 3]>,
}

impl DeltaScene {
    /// The scene of experiment `e`, if its robot is a Delta.
    pub fn of(e: &crate::config::Experiment) -> Option<Self> {
        let delta = e.robot.delta()?;
        let plan = e.task_plan.as_ref();
        Some(Self {
            geometry: delta.geometry,
            obstacles: delta.obstacles.clone(),
            tool_offset_m: delta.tool_offset_m,
            tool_radius_m: delta.tool_radius_m,
            demonstration: plan
                .and_then(|p| p.demonstration.as_ref())
                .map(|d| (d.times().to_vec(), d.positions().to_vec())),
            planned_p_m: plan.map(|p| p.planned_p_m.clone()).unwrap_or_default(),
        })
    }
}
