//! Validation of a parsed config, section by section and in file order (name, `[timing]`,
//! `[robot]`, `[task]`, `[controller]` and `[[cases]]`, `[learning]`, `[identification]`,
//! `[impact]`, then the springs' reach), into an [`Experiment`]; [`Ctx`] builds the errors.

use super::naming::{case_name, slug};
use super::schema::{
    AdmissionSpec, ControllerSpec, ExperimentSpec, IdentificationSpec, ImpactSpec, JointSpec, LearningSpec,
    ObstacleSpec, Plane, ProfileSpec, RobotKind, RobotSpec, TaskSpec, TimingSpec,
};
use super::{tables, Case, ConfigError, Experiment, Impact, PiiPlan, RChoice, TaskPlan};
use pliant_control::{DeltaDefinition, GainSettings, GuardSettings, LearningSettings, OfflineLaw, QFilter, StopRule};
use pliant_model::delta::DeltaGeometry;
use pliant_model::{Grid, Profile, SampledProfile};
use pliant_planner::PlanTable;
use pliant_sim::{
    ChainParams, DeltaParams, Integration, JointParams, LinkParams, Obstacle, ReachError, RobotParams, Shape, Wall,
};
use std::path::Path;

/// Where validation errors point: the file; [`Ctx::err`] adds the field and what was expected.
pub(crate) struct Ctx<'a> {
    pub(crate) file: &'a Path,
}

impl<'a> Ctx<'a> {
    pub(crate) fn new(file: &'a Path) -> Self {
        Self { file }
    }

    /// An error at `field` of the file.
    pub(crate) fn err(&self, field: impl Into<String>, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid { file: self.file.into(), field: field.into(), message: message.into() }
    }

    /// `path` as written in the config: relative paths are relative to the config file.
    pub(crate) fn relative(&self, path: &Path) -> std::path::PathBuf {
        if path.is_relative() {
            self.file.parent().unwrap_or(Path::new(".")).join(path)
        } else {
            path.to_path_buf()
        }
    }

    /// A file named at `field` (as `written`) that cannot be read, said with the folder its
    /// relative path was resolved against; other errors (the file's own) pass as they are.
    pub(crate) fn unreadable(&self, field: &str, written: &Path, err: ConfigError) -> ConfigError {
        match err {
            ConfigError::Read { file, source } => {
                let folder = std::path::absolute(self.file)
                    .ok()
                    .and_then(|f| f.parent().map(Path::to_path_buf))
                    .unwrap_or_else(|| Path::new(".").into());
                let whence = if written.is_relative() {
                    format!(" (relative to the config's folder {})", folder.display())
                } else {
                    String::new()
                };
                self.err(field, format!("`{}`{whence}: {} cannot be read: {source}", written.display(), file.display()))
            }
            other => other,
        }
    }

    /// `v` if it is finite and > 0.
    pub(crate) fn positive(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number > 0, got {v}")))
        }
    }

    /// `v` if it lies in `[lo, hi]` (`unit` names its unit in the error).
    pub(crate) fn within(&self, field: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<f64, ConfigError> {
        if v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(self.err(field, format!("must lie in [{}, {}]{unit}, got {}", num(lo), num(hi), num(v))))
        }
    }

    /// `v` if it is finite and >= 0.
    fn non_negative(&self, field: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("must be a finite number >= 0, got {v}")))
        }
    }

    /// A profile of the config sampled on `grid` (a table's path is relative to the config file).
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
                let path = self.relative(path);
                Profile::Table(tables::read_table(&path, column, grid)?)
            }
        };
        Ok(profile.sample(grid))
    }
}

/// `[admission]` over the defaults: fractions in [0, 1], the lateness bound positive, at least
/// one refusal and at most 100 before the run stops.
fn admission(spec: &AdmissionSpec, cx: &Ctx<'_>) -> Result<pliant_node::Admission, ConfigError> {
    let d = pliant_node::Admission::default();
    let fraction = |v: Option<f64>, default: f64, field: &str| match v {
        None => Ok(default),
        Some(x) if (0.0..=1.0).contains(&x) => Ok(x),
        Some(x) => Err(cx.err(format!("admission.{field}"), format!("must be a fraction in [0, 1], got {x}"))),
    };
    let lateness = match spec.max_tick_lateness_p99 {
        None => d.max_tick_lateness_p99,
        Some(x) if x.is_finite() && x > 0.0 && x <= 100.0 => x,
        Some(x) => {
            return Err(cx.err(
                "admission.max_tick_lateness_p99",
                format!("must be a fraction of the period in (0, 100], got {x}"),
            ))
        }
    };
    let max_refusals = match spec.max_refusals {
        None => d.max_refusals,
        Some(n @ 1..=100) => n,
        Some(n) => return Err(cx.err("admission.max_refusals", format!("must be 1 to 100, got {n}"))),
    };
    Ok(pliant_node::Admission {
        max_late_commands: fraction(spec.max_late_commands, d.max_late_commands, "max_late_commands")?,
        max_deadline_misses: fraction(spec.max_deadline_misses, d.max_deadline_misses, "max_deadline_misses")?,
        max_tick_lateness_p99: lateness,
        max_stale_readings: spec.max_stale_readings.unwrap_or(d.max_stale_readings),
        max_refusals,
    })
}

/// Validates a parsed spec (`file` names it in errors).
pub fn validate(spec: ExperimentSpec, file: &Path) -> Result<Experiment, ConfigError> {
    let cx = Ctx { file };
    identifier(&spec.name).map_err(|why| cx.err("name", why))?;
    let grid = timing(&spec.timing, &cx)?;
    let integration = |min_substeps| Integration { min_substeps, stability_bound: spec.timing.stability_bound };

    // Robot.
    let robot = robot_params(&spec.robot, &cx)?;
    let n = robot.dof();
    spec.robot.sensors.validate().map_err(|e| cx.err("robot.sensors", e.to_string()))?;

    let (references, default_stiffness, task_plan) = task(&spec.task, &robot, &grid, &cx)?;
    let gains = controller(&spec.controller, &cx)?;
    let cases = cases(&spec, n, &grid, &default_stiffness, &cx)?;
    let (learning, stop, guard) = learning(&spec.learning, grid.dt_s, &cx)?;
    identification(&spec.identification, grid.dt_s, &cx)?;
    let admission = admission(&spec.admission, &cx)?;
    let impact = match &spec.impact {
        None => None,
        Some(im) => Some(impact(im, &spec.robot, &references, &grid, integration(im.substeps), &cx)?),
    };

    let experiment = Experiment {
        name: spec.name,
        description: spec.description,
        source: file.into(),
        grid,
        integration: integration(spec.timing.substeps),
        robot,
        task_plan,
        sensors: spec.robot.sensors,
        references,
        gains,
        model: spec.controller.model,
        learning,
        stop,
        guard,
        warm_start: None,
        cold_baseline: true,
        robot_state: None,
        identification: spec.identification.clone(),
        cases,
        impact,
        admission,
    };
    check_reach(&experiment, &cx)?;
    let mut experiment = experiment;
    experiment.robot_state = match spec.learning.robot_state.as_ref() {
        Some(dir) => {
            let forgetting = spec.learning.forgetting.unwrap_or(1.0);
            if !(forgetting > 0.0 && forgetting <= 1.0) {
                return Err(cx.err(
                    "learning.forgetting",
                    format!("{}: expected a weight in (0, 1] (1 keeps every run at full weight)", num(forgetting)),
                ));
            }
            Some(crate::transfer::RobotState {
                dir: robot_state_dir(dir, &cx)?,
                keep_repeats: spec.learning.keep_repeats.unwrap_or(false),
                forgetting,
            })
        }
        None => {
            for (field, set) in [
                ("learning.keep_repeats", spec.learning.keep_repeats.is_some()),
                ("learning.forgetting", spec.learning.forgetting.is_some()),
            ] {
                if set {
                    return Err(cx.err(field, "only means something with `learning.robot_state`"));
                }
            }
            None
        }
    };
    experiment.cold_baseline = spec.learning.cold_baseline.unwrap_or(true);
    // A model kept in the state folder is grown by this run: it must be this robot's, readable
    // and able to grow, now rather than after the learning.
    let kept = match &experiment.robot_state {
        Some(state) => state.read_model(&experiment).map_err(|why| cx.err("learning.robot_state", why))?,
        None => None,
    };
    if experiment.robot_state.is_some() {
        // Each case adds its last trial: a run that would start the model must give enough.
        let per_case = pliant_control::TorqueSamples::samples_of_trial(experiment.grid.len, experiment.grid.dt_s);
        let samples = per_case * experiment.cases.len();
        // A model started here is coupled: ten samples per feature of a joint's model.
        let needed = pliant_control::transfer::MIN_SAMPLES_PER_FEATURE
            * pliant_control::Structure::Coupled.features(0, experiment.dof()).len();
        if per_case == 0 || (kept.is_none() && samples < needed) {
            return Err(cx.err(
                "learning.robot_state",
                format!(
                    "a trial of {} samples gives {per_case} samples per joint to the model ({} cases: {samples}; 0.1 s at each end are left out); a model needs {needed}",
                    experiment.grid.len,
                    experiment.cases.len()
                ),
            ));
        }
    }
    if let Some(path) = &spec.learning.warm_start {
        // `"robot"`: the model kept in the robot's state folder (none yet: the run starts cold).
        let (full, model) = if path.as_os_str() == "robot" {
            let Some(state) = &experiment.robot_state else {
                return Err(cx.err(
                    "learning.warm_start",
                    "`robot` takes the model kept in the robot's state folder: set `learning.robot_state` too",
                ));
            };
            (state.model_path(), kept)
        } else {
            let full = cx.relative(path);
            let model = crate::transfer::FeedforwardModel::read(&full)
                .and_then(|m| m.check_for(&experiment).map(|()| m))
                .map_err(|why| cx.err("learning.warm_start", format!("{}: {why}", full.display())))?;
            (full, Some(model))
        };
        if let Some(model) = model {
            for case in &experiment.cases {
                let d: Vec<Vec<f64>> = case.stiffness.iter().map(|p| p.value.clone()).collect();
                model.warm_tables(&experiment, &d).map_err(|why| {
                    cx.err("learning.warm_start", format!("{}: case `{}`: {why}", full.display(), case.name))
                })?;
            }
            experiment.warm_start = Some(model);
        }
    }
    if spec.learning.cold_baseline.is_some() && spec.learning.warm_start.is_none() {
        return Err(cx.err("learning.cold_baseline", "only means something with `warm_start`"));
    }
    Ok(experiment)
}

/// `v` in a short form: plain for moderate magnitudes, scientific otherwise (`1e300`, not 301
/// digits).
fn num(v: f64) -> String {
    if v == 0.0 || (v.abs() >= 1e-4 && v.abs() < 1e5) || !v.is_finite() {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// An experiment's `name`: it names the default output folder `out/<name>` and the run's files,
/// so it is an identifier: 1 to [`MAX_NAME_CHARS`] ASCII letters, digits, `-`, `_` or `.`,
/// starting with a letter or digit (no `/`, no `..`, no spaces).
pub fn identifier(name: &str) -> Result<&str, String> {
    let ok_chars = name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    let ok_start = name.chars().next().is_some_and(|c| c.is_ascii_alphanumeric());
    if ok_chars && ok_start && name.len() <= MAX_NAME_CHARS {
        Ok(name)
    } else {
        Err(format!(
            "`{}` is not an identifier: use 1 to {MAX_NAME_CHARS} letters, digits, '-', '_' or '.', starting with a letter or digit (it names the output folder out/<name>)",
            name.escape_debug()
        ))
    }
}

/// Longest experiment or case name, characters.
pub const MAX_NAME_CHARS: usize = 64;

/// Shortest and longest control period, s (100 kHz to 10 Hz).
pub const PERIOD_RANGE_S: (f64, f64) = (1e-5, 0.1);

/// Most samples in one trial (of learning, identification or impact): 10^7, 80 MB per array.
pub const MAX_TRIAL_SAMPLES: usize = 10_000_000;

/// Longest identification phase and impact hold, s.
pub const MAX_PHASE_S: f64 = 600.0;

/// Most learning trials per case.
pub const MAX_ITERATIONS: usize = 100_000;

/// The range of `R` of (19) (the paper uses 1 to 5; outside it the gains are degenerate).
pub const R_RANGE: (f64, f64) = (1e-6, 1e6);

/// `[timing]`: the control grid covering `[0, duration_s)` at `period_s`.
fn timing(t: &TimingSpec, cx: &Ctx) -> Result<Grid, ConfigError> {
    let period = cx.within("timing.period_s", t.period_s, PERIOD_RANGE_S.0, PERIOD_RANGE_S.1, " s")?;
    let duration = cx.within("timing.duration_s", t.duration_s, 0.0, pliant_msgs::MAX_TRIAL_S, " s")?;
    if duration < 10.0 * period {
        return Err(cx.err("timing.duration_s", format!("{duration} s is shorter than 10 control periods")));
    }
    if duration / period > MAX_TRIAL_SAMPLES as f64 {
        return Err(cx.err(
            "timing.duration_s",
            format!(
                "{duration} s at {period} s is {:.0} samples, over the {MAX_TRIAL_SAMPLES} a trial may have",
                duration / period
            ),
        ));
    }
    if t.substeps == 0 || t.substeps > pliant_sim::MAX_SUBSTEPS {
        return Err(cx.err("timing.substeps", format!("must be 1 to {}", pliant_sim::MAX_SUBSTEPS)));
    }
    Ok(Grid::new(duration, period))
}

/// A validated `[task]`: the references, the default stiffness inputs, and the plan they came
/// from (a Delta robot's planned task).
type Task = (Vec<SampledProfile>, Vec<SampledProfile>, Option<TaskPlan>);

/// `[task]`: the references `qhat_i` and the default stiffness inputs `d_i`, one per joint: as
/// profiles, or planned from a Delta robot's demonstration, or read from a plan file.
fn task(task: &TaskSpec, robot: &RobotParams, grid: &Grid, cx: &Ctx) -> Result<Task, ConfigError> {
    let n = robot.dof();
    if task.demonstration.is_some() || task.plan.is_some() {
        return planned_task(task, robot, grid, cx);
    }
    if task.planner.is_some() {
        return Err(cx.err("task.planner", "planner settings need a `demonstration` to plan"));
    }
    if task.references.len() != n {
        return Err(
            cx.err("task.references", format!("needs one profile per joint ({n}), got {}", task.references.len()))
        );
    }
    let references = task
        .references
        .iter()
        .enumerate()
        .map(|(i, p)| cx.profile(&format!("task.references[{i}]"), p, grid))
        .collect::<Result<Vec<_>, _>>()?;
    let default_stiffness = stiffness("task.stiffness", &task.stiffness, n, grid, cx)?;
    Ok((references, default_stiffness, None))
}

/// `[task]` with `demonstration` (planned now) or `plan` (a plan file): the plan's samples are
/// the trial's, from its first one, at the config's period.
fn planned_task(task: &TaskSpec, robot: &RobotParams, grid: &Grid, cx: &Ctx) -> Result<Task, ConfigError> {
    let Some(delta) = robot.delta() else {
        return Err(cx.err("task", "`demonstration` and `plan` are for a Delta robot (`[robot] kind = \"delta\"`)"));
    };
    if !task.references.is_empty() || !task.stiffness.is_empty() {
        return Err(cx.err("task", "give `references`/`stiffness` or a `demonstration`/`plan`, not both"));
    }
    let (field, table, plan) = match (&task.demonstration, &task.plan) {
        (Some(_), Some(_)) => return Err(cx.err("task", "give a `demonstration` or a `plan`, not both")),
        (Some(demo_path), None) => {
            let path = cx.relative(demo_path);
            let demo = pliant_planner::Demonstration::read_csv(&path)
                .map_err(|e| cx.err("task.demonstration", e.to_string()))?;
            let mut settings = task.planner.clone().unwrap_or_default();
            settings.trajectory.control_period_s = grid.dt_s;
            let plan = pliant_planner::plan_demonstration(&demo, &delta.geometry, &settings)
                .map_err(|e| cx.err("task.demonstration", format!("{}: {e}", path.display())))?;
            if let Some(warning) = plan.joints.report.sparse_warning() {
                tracing::warn!("{}: {warning}", path.display());
            }
            let table = plan.table();
            let info = TaskPlan {
                source: path,
                planned_p_m: plan.p_m.clone(),
                demonstration: Some(demo),
                settings: Some(settings),
                report: Some(plan.joints.report.clone()),
                stiffness: Vec::new(),
            };
            ("task.demonstration", table, info)
        }
        (None, Some(plan_path)) => {
            if task.planner.is_some() {
                return Err(
                    cx.err("task.planner", "a `plan` file is used as written: planner settings need a `demonstration`")
                );
            }
            let path = cx.relative(plan_path);
            let table = pliant_planner::plan::read_plan_table(&path).map_err(|e| cx.err("task.plan", e.to_string()))?;
            // A plan file is used as written: its joint references must lie within the robot's
            // joint limits (the planner's own plans do, by construction).
            let g = &delta.geometry;
            let tolerance = 1e-9;
            for (j, q) in table.q_rad.iter().enumerate() {
                if let Some((i, v)) =
                    q.iter().enumerate().find(|(_, v)| **v < g.q_min_rad - tolerance || **v > g.q_max_rad + tolerance)
                {
                    return Err(cx.err(
                        "task.plan",
                        format!(
                            "{}: row {} (t = {} s): q{j}_rad = {v} rad is outside the joint limits [{}, {}]",
                            path.display(),
                            i + 2,
                            table.t_s[i],
                            g.q_min_rad,
                            g.q_max_rad
                        ),
                    ));
                }
            }
            let info = TaskPlan {
                source: path,
                planned_p_m: table.p_m.clone(),
                demonstration: None,
                settings: None,
                report: None,
                stiffness: Vec::new(),
            };
            ("task.plan", table, info)
        }
        (None, None) => unreachable!("checked by the caller"),
    };
    let (references, stiffness) = plan_profiles(&table, grid).map_err(|why| cx.err(field, why))?;
    let mut plan = plan;
    plan.planned_p_m.truncate(grid.len);
    plan.stiffness = stiffness.clone();
    Ok((references, stiffness, Some(plan)))
}

/// A plan table's first `grid.len` samples as the references and stiffness inputs of the three
/// joints (the table must hold enough samples at the grid's period; `d` within [0, 1] rad).
pub(crate) fn plan_profiles(
    table: &PlanTable,
    grid: &Grid,
) -> Result<(Vec<SampledProfile>, Vec<SampledProfile>), String> {
    if table.t_s.len() < grid.len {
        return Err(format!(
            "the plan has {} samples ({:.3} s), the trial needs {} (timing.duration_s)",
            table.t_s.len(),
            table.t_s.len() as f64 * grid.dt_s,
            grid.len
        ));
    }
    if let [a, b, ..] = table.t_s[..] {
        if ((b - a) - grid.dt_s).abs() > 1e-9 * grid.dt_s.max(1.0) {
            return Err(format!("the plan's period {} s is not timing.period_s = {} s", b - a, grid.dt_s));
        }
    }
    let cut = |v: &[f64]| v[..grid.len].to_vec();
    let references = (0..3)
        .map(|i| SampledProfile {
            value: cut(&table.q_rad[i]),
            rate: cut(&table.qd_rad_per_s[i]),
            accel: cut(&table.qdd_rad_per_s2[i]),
        })
        .collect();
    let stiffness = (0..3)
        .map(|i| {
            let d = cut(&table.d_rad[i]);
            if let Some(j) = d.iter().position(|v| !(*v >= 0.0 && *v <= 1.0)) {
                return Err(format!("d{i} = {} rad at sample {j} is outside [0, 1] rad", d[j]));
            }
            Ok(SampledProfile::from_samples(d, grid.dt_s))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((references, stiffness))
}

/// Stiffness inputs `d_i` at `field`, one per joint, each within [0, 1] rad.
fn stiffness(
    field: &str,
    list: &[ProfileSpec],
    n: usize,
    grid: &Grid,
    cx: &Ctx,
) -> Result<Vec<SampledProfile>, ConfigError> {
    if list.len() != n {
        return Err(cx.err(field, format!("needs one profile per joint ({n}), got {}", list.len())));
    }
    let mut out = Vec::with_capacity(n);
    for (i, p) in list.iter().enumerate() {
        let s = cx.profile(&format!("{field}[{i}]"), p, grid)?;
        if let Some((j, v)) = s.value.iter().enumerate().find(|(_, v)| !(**v >= 0.0 && **v <= 1.0)) {
            return Err(cx.err(
                format!("{field}[{i}]"),
                format!("d must stay within [0, 1] rad; it is {v} at t = {:.3} s", grid.time(j)),
            ));
        }
        out.push(s);
    }
    Ok(out)
}

/// `[controller]`'s weights `Q`, `eps` of (19) (`R` is the cases'; 1 until they set it).
fn controller(c: &ControllerSpec, cx: &Ctx) -> Result<GainSettings, ConfigError> {
    cx.positive("controller.q[0]", c.q[0])?;
    cx.positive("controller.q[1]", c.q[1])?;
    if !(c.eps > 0.0 && c.eps < 1.0) {
        return Err(cx.err("controller.eps", format!("must lie in (0, 1), got {}", c.eps)));
    }
    Ok(GainSettings { q: c.q, r: 1.0, eps: c.eps })
}

/// How `field` (`controller` or a case) chooses R: a fixed `r`, a delta budget of `definition`,
/// or neither.
fn r_choice(
    field: &str,
    r: Option<f64>,
    budget: Option<f64>,
    definition: DeltaDefinition,
    cx: &Ctx,
) -> Result<Option<RChoice>, ConfigError> {
    match (r, budget) {
        (Some(_), Some(_)) => Err(cx.err(field, "give either `r` or `delta_budget_nm_per_rad`, not both")),
        (Some(r), None) => Ok(Some(RChoice::Fixed(cx.within(&format!("{field}.r"), r, R_RANGE.0, R_RANGE.1, "")?))),
        (None, Some(b)) => Ok(Some(RChoice::Budget {
            nm_per_rad: cx.within(&format!("{field}.delta_budget_nm_per_rad"), b, 1e-9, 1e6, " N·m/rad")?,
            definition,
        })),
        (None, None) => Ok(None),
    }
}

/// `[[cases]]`, with `[controller]`'s R choice and delta definition as their defaults (one case
/// from `[controller]` alone when none is given); names must differ in their [`slug`].
fn cases(
    spec: &ExperimentSpec,
    n: usize,
    grid: &Grid,
    default_stiffness: &[SampledProfile],
    cx: &Ctx,
) -> Result<Vec<Case>, ConfigError> {
    let c = &spec.controller;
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
    let default_r = r_choice("controller", c.r, c.delta_budget_nm_per_rad, default_definition, cx)?;

    let mut cases = Vec::new();
    if spec.cases.is_empty() {
        let r = default_r.ok_or_else(|| {
            cx.err("controller.r", "missing: set `r` or `delta_budget_nm_per_rad` (or give [[cases]])")
        })?;
        cases.push(Case { name: case_name(None, r, None), r, stiffness: default_stiffness.to_vec() });
    }
    for (k, cs) in spec.cases.iter().enumerate() {
        let field = format!("cases[{k}]");
        let r =
            r_choice(&field, cs.r, cs.delta_budget_nm_per_rad, cs.delta_definition.unwrap_or(default_definition), cx)?
                .or(default_r)
                .ok_or_else(|| cx.err(format!("{field}.r"), "missing, and [controller] sets no default"))?;
        let stiffness = match &cs.stiffness {
            Some(list) => stiffness(&format!("{field}.stiffness"), list, n, grid, cx)?,
            None => default_stiffness.to_vec(),
        };
        let name = case_name(cs.name.as_deref(), r, cs.stiffness.as_ref().map(|_| &stiffness));
        if name.trim().is_empty() || name.chars().count() > MAX_NAME_CHARS || name.chars().any(char::is_control) {
            return Err(cx.err(
                format!("{field}.name"),
                format!("must be 1 to {MAX_NAME_CHARS} printable characters (it names the case's output folder)"),
            ));
        }
        if cases.iter().any(|c: &Case| c.name == name || slug(&c.name) == slug(&name)) {
            return Err(cx.err(
                format!("{field}.name"),
                format!("duplicate case name `{name}` (names must differ in letters and digits: they name the output folders)"),
            ));
        }
        cases.push(Case { name, r, stiffness });
    }
    Ok(cases)
}

/// `[learning]`: the Q-filter (below Nyquist of the control `period` s), the stop rule and the
/// guard.
fn learning(
    l: &LearningSpec,
    period: f64,
    cx: &Ctx,
) -> Result<(LearningSettings, StopRule, GuardSettings), ConfigError> {
    if l.max_iterations == 0 || l.max_iterations > MAX_ITERATIONS {
        return Err(
            cx.err("learning.max_iterations", format!("must be 1 to {MAX_ITERATIONS}, got {}", l.max_iterations))
        );
    }
    if let Some(th) = l.e_threshold_rad {
        cx.positive("learning.e_threshold_rad", th)?;
    }
    cx.non_negative("learning.q_filter_hz", l.q_filter_hz)?;
    let nyquist = 0.5 / period;
    if l.q_filter_hz >= nyquist {
        return Err(cx.err("learning.q_filter_hz", format!("must be below the Nyquist frequency {nyquist} Hz")));
    }
    let law = match (l.law.as_str(), l.inversion_gain) {
        ("paper", None) => OfflineLaw::Paper,
        ("paper", Some(_)) => {
            return Err(
                cx.err("learning.inversion_gain", "is the inversion law's: set `law = \"inversion\"` or remove it")
            )
        }
        ("inversion", _) if l.q_filter_hz == 0.0 => {
            return Err(cx.err(
                "learning.law",
                "\"inversion\" differentiates the measured error twice: it needs the Q-filter (q_filter_hz > 0)",
            ))
        }
        ("inversion", gamma) => {
            let gamma = gamma.unwrap_or(pliant_control::DEFAULT_INVERSION_GAIN);
            if !(gamma > 0.0 && gamma < 2.0) {
                return Err(cx.err("learning.inversion_gain", format!("must lie in (0, 2), got {gamma}")));
            }
            OfflineLaw::Inversion { gamma }
        }
        (other, _) => return Err(cx.err("learning.law", format!("`{other}`: expected \"paper\" or \"inversion\""))),
    };
    let defaults = match law {
        OfflineLaw::Paper => GuardSettings::default(),
        OfflineLaw::Inversion { .. } => GuardSettings::monotonic(),
    };
    let g = GuardSettings {
        enabled: l.guard.enabled.unwrap_or(defaults.enabled),
        window: l.guard.window.unwrap_or(defaults.window),
        growth_factor: l.guard.growth_factor.unwrap_or(defaults.growth_factor),
        gain_reduction: l.guard.gain_reduction.unwrap_or(defaults.gain_reduction),
        max_rollbacks: l.guard.max_rollbacks.unwrap_or(defaults.max_rollbacks),
    };
    if g.window == 0 {
        return Err(cx.err("learning.guard.window", "must be at least 1"));
    }
    if !(g.growth_factor > 1.0) {
        return Err(cx.err("learning.guard.growth_factor", format!("must be > 1, got {}", g.growth_factor)));
    }
    if !(g.gain_reduction > 0.0 && g.gain_reduction < 1.0) {
        return Err(cx.err("learning.guard.gain_reduction", format!("must lie in (0, 1), got {}", g.gain_reduction)));
    }
    Ok((
        LearningSettings { q_filter: (l.q_filter_hz > 0.0).then_some(QFilter { cutoff_hz: l.q_filter_hz }), law },
        StopRule { max_iterations: l.max_iterations, e_threshold_rad: l.e_threshold_rad },
        g,
    ))
}

/// `[identification]`: the step, and hold and record phases long enough at the control `period`.
fn identification(id: &IdentificationSpec, period: f64, cx: &Ctx) -> Result<(), ConfigError> {
    cx.positive("identification.step_rad", id.step_rad)?;
    for (field, v) in [("identification.settle_s", id.settle_s), ("identification.record_s", id.record_s)] {
        cx.within(field, v, 0.0, MAX_PHASE_S, " s")?;
    }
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
    Ok(())
}

/// `[impact]`: the bar (radial, met by link 0 within its length, ahead of the start pose and
/// reached by the reference), the PII plan and the hold phase; its trials integrate with
/// `integration` (its substeps checked here).
fn impact(
    im: &ImpactSpec,
    robot: &RobotSpec,
    references: &[SampledProfile],
    grid: &Grid,
    integration: Integration,
    cx: &Ctx,
) -> Result<Impact, ConfigError> {
    let n = robot.joints.len();
    let period = grid.dt_s;
    let Some(link_length) = robot.joints[0].link_length_m.filter(|_| robot.kind == RobotKind::Chain) else {
        return Err(cx.err("impact", "the impact phase is a chain's (a radial bar met by link 0)"));
    };
    if im.link != 0 {
        return Err(cx.err(
            "impact.link",
            format!("the bar is radial about the base joint, so only link 0 can meet it (got link {})", im.link),
        ));
    }
    if im.probe_m > link_length {
        return Err(
            cx.err("impact.probe_m", format!("{} m lies beyond the end of link 0 ({link_length} m)", im.probe_m))
        );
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
    let hold = cx.within("impact.hold_s", im.hold_s, 0.0, MAX_PHASE_S, " s")?;
    if !(im.pii_tracking_factor >= 1.0 && im.pii_tracking_factor.is_finite()) {
        return Err(cx.err(
            "impact.pii_tracking_factor",
            format!("must be a finite number >= 1, got {}", im.pii_tracking_factor),
        ));
    }
    // The first sample at which the reference's absolute link angle reaches the bar.
    let nominal_contact = (0..grid.len)
        .find(|&j| {
            let angle: f64 = robot.base_angle_rad + references[..=im.link].iter().map(|p| p.value[j]).sum::<f64>();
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
    Ok(Impact {
        wall,
        integration,
        pii: im.pii.then_some(PiiPlan { tracking_factor: im.pii_tracking_factor, paper_gains: im.pii_paper_gains }),
        hold_len: (hold / period).round() as usize,
        nominal_contact,
    })
}

/// Validates `[robot]` into the simulator's robot parameters (a chain or a Delta robot).
pub(crate) fn robot_params(robot: &RobotSpec, cx: &Ctx) -> Result<RobotParams, ConfigError> {
    match robot.kind {
        RobotKind::Chain => chain_params(robot, cx).map(RobotParams::Chain),
        RobotKind::Delta => delta_params(robot, cx).map(RobotParams::Delta),
    }
}

/// A joint's transmission, friction and armature.
fn joint_params(i: usize, j: &JointSpec, cx: &Ctx) -> Result<JointParams, ConfigError> {
    let f = |name: &str| format!("robot.joints[{i}].{name}");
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
    Ok(JointParams {
        spring: j.spring,
        damping_nms_per_rad: cx.non_negative(&f("damping_nms_per_rad"), j.damping_nms_per_rad)?,
        coulomb_nm: cx.non_negative(&f("coulomb_nm"), j.coulomb_nm)?,
        coulomb_smoothing_rad_per_s: cx.positive(&f("coulomb_smoothing_rad_per_s"), j.coulomb_smoothing_rad_per_s)?,
        armature_kg_m2: cx.non_negative(&f("armature_kg_m2"), j.armature_kg_m2)?,
        parallel_spring: parallel,
    })
}

fn chain_params(robot: &RobotSpec, cx: &Ctx) -> Result<ChainParams, ConfigError> {
    let n = robot.joints.len();
    if n == 0 || n > pliant_sim::MAX_LINKS {
        return Err(cx.err("robot.joints", format!("needs 1 to {} joints, got {n}", pliant_sim::MAX_LINKS)));
    }
    if robot.delta.is_some() || !robot.obstacles.is_empty() {
        return Err(cx.err("robot", "`delta` and `obstacles` are for `kind = \"delta\"`"));
    }
    let plane = robot.plane.ok_or_else(|| cx.err("robot.plane", "a chain needs `plane` (horizontal or vertical)"))?;
    let mut links = Vec::with_capacity(n);
    let mut joints = Vec::with_capacity(n);
    for (i, j) in robot.joints.iter().enumerate() {
        let f = |name: &str| format!("robot.joints[{i}].{name}");
        let need = |name: &str, v: Option<f64>| v.ok_or_else(|| cx.err(f(name), "a chain's joint needs it"));
        links.push(LinkParams {
            length_m: cx.non_negative(&f("link_length_m"), need("link_length_m", j.link_length_m)?)?,
            mass_kg: cx.positive(&f("link_mass_kg"), need("link_mass_kg", j.link_mass_kg)?)?,
            com_m: cx.non_negative(&f("link_com_m"), need("link_com_m", j.link_com_m)?)?,
            inertia_kg_m2: cx
                .non_negative(&f("link_inertia_kg_m2"), need("link_inertia_kg_m2", j.link_inertia_kg_m2)?)?,
        });
        joints.push(joint_params(i, j, cx)?);
    }
    if !robot.base_angle_rad.is_finite() {
        return Err(cx.err("robot.base_angle_rad", "must be finite"));
    }
    Ok(ChainParams {
        links,
        joints,
        gravity_m_per_s2: match plane {
            Plane::Horizontal => 0.0,
            Plane::Vertical => 9.81,
        },
        base_angle_rad: robot.base_angle_rad,
    })
}

fn delta_params(robot: &RobotSpec, cx: &Ctx) -> Result<DeltaParams, ConfigError> {
    let spec = robot.delta.as_ref().ok_or_else(|| cx.err("robot.delta", "a Delta robot needs `[robot.delta]`"))?;
    if robot.joints.len() != 3 {
        return Err(cx.err("robot.joints", format!("a Delta robot has 3 joints, got {}", robot.joints.len())));
    }
    if robot.plane.is_some() || robot.base_angle_rad != 0.0 {
        return Err(cx.err("robot", "`plane` and `base_angle_rad` are a chain's; a Delta's gravity is along -z"));
    }
    let mut joints = Vec::with_capacity(3);
    for (i, j) in robot.joints.iter().enumerate() {
        if j.link_length_m.is_some()
            || j.link_mass_kg.is_some()
            || j.link_com_m.is_some()
            || j.link_inertia_kg_m2.is_some()
        {
            return Err(cx.err(
                format!("robot.joints[{i}]"),
                "`link_*` fields are a chain's; a Delta's arms are in `[robot.delta]`",
            ));
        }
        joints.push(joint_params(i, j, cx)?);
    }
    let path = cx.relative(&spec.geometry);
    let geometry = load_delta_geometry(&path).map_err(|e| cx.unreadable("robot.delta.geometry", &spec.geometry, e))?;
    let f = |name: &str| format!("robot.delta.{name}");
    let finite3 = |name: &str, v: [f64; 3]| {
        if v.iter().all(|x| x.is_finite()) {
            Ok(v)
        } else {
            Err(cx.err(f(name), "must be finite"))
        }
    };
    // Every substep tests the tool against every obstacle: a scene is a few of them, not a
    // point cloud (10,000 took a 6 s run from seconds to minutes).
    if robot.obstacles.len() > MAX_OBSTACLES {
        return Err(cx.err(
            "robot.obstacles",
            format!(
                "{} obstacles, at most {MAX_OBSTACLES}: model the scene with fewer, larger shapes",
                robot.obstacles.len()
            ),
        ));
    }
    let mut obstacles = Vec::with_capacity(robot.obstacles.len());
    for (k, o) in robot.obstacles.iter().enumerate() {
        let field = format!("robot.obstacles[{k}]");
        let (name, shape, stiffness, damping) = match o {
            ObstacleSpec::Column { name, centre_m, radius_m, top_z_m, stiffness_n_per_m1_5, damping_s_per_m } => (
                name,
                Shape::Column { centre_m: *centre_m, radius_m: *radius_m, top_z_m: *top_z_m },
                *stiffness_n_per_m1_5,
                *damping_s_per_m,
            ),
            ObstacleSpec::Block { name, min_m, max_m, stiffness_n_per_m1_5, damping_s_per_m } => {
                (name, Shape::Block { min_m: *min_m, max_m: *max_m }, *stiffness_n_per_m1_5, *damping_s_per_m)
            }
        };
        if name.trim().is_empty() {
            return Err(cx.err(format!("{field}.name"), "must not be empty"));
        }
        let obstacle =
            Obstacle { name: name.clone(), shape, stiffness_n_per_m1_5: stiffness, damping_s_per_m: damping };
        obstacle.validate().map_err(|e| cx.err(&field, e.to_string()))?;
        obstacles.push(obstacle);
    }
    let params = DeltaParams {
        geometry,
        upper_arm_mass_kg: cx.positive(&f("upper_arm_mass_kg"), spec.upper_arm_mass_kg)?,
        upper_arm_com_m: cx.non_negative(&f("upper_arm_com_m"), spec.upper_arm_com_m)?,
        upper_arm_inertia_kg_m2: cx.non_negative(&f("upper_arm_inertia_kg_m2"), spec.upper_arm_inertia_kg_m2)?,
        forearm_mass_kg: cx.non_negative(&f("forearm_mass_kg"), spec.forearm_mass_kg)?,
        platform_mass_kg: cx.positive(&f("platform_mass_kg"), spec.platform_mass_kg)?,
        tool_offset_m: finite3("tool_offset_m", spec.tool_offset_m)?,
        tool_radius_m: cx.non_negative(&f("tool_radius_m"), spec.tool_radius_m)?,
        gravity_m_per_s2: cx.non_negative(&f("gravity_m_per_s2"), spec.gravity_m_per_s2)?,
        joints,
        obstacles,
    };
    params.validate().map_err(|e| cx.err("robot", e.to_string()))?;
    Ok(params)
}

/// Reads a robot file's `[delta]` table (the fields of [`DeltaGeometry`], all required; other
/// tables of the file are ignored) and validates it.
pub fn load_delta_geometry(path: &Path) -> Result<DeltaGeometry, ConfigError> {
    #[derive(serde::Deserialize)]
    struct RobotFile {
        delta: Option<DeltaGeometry>,
    }
    let text = ConfigError::read_config(path)?;
    let file: RobotFile = toml::from_str(&text).map_err(|e| ConfigError::parse(path, &text, &e))?;
    let geometry = file.delta.ok_or_else(|| ConfigError::Invalid {
        file: path.into(),
        field: "delta".into(),
        message: "no `[delta]` table".into(),
    })?;
    geometry.validate().map_err(|e| ConfigError::Invalid {
        file: path.into(),
        field: "delta".into(),
        message: e.to_string(),
    })?;
    Ok(geometry)
}

/// Checks that the springs can realise every case's reference within their deflection range
/// ([`pliant_sim::check_reach`]: the joint torques the rigid bodies need along `qhat`, full
/// inverse dynamics, friction and parallel springs included, must be reachable with
/// `|q - r| <= max_deflection`); the first case that cannot is named in the error.
fn check_reach(e: &Experiment, cx: &Ctx) -> Result<(), ConfigError> {
    for case in &e.cases {
        pliant_sim::check_reach(&e.robot, &e.references, &case.stiffness, &e.grid).map_err(|err| match err {
            ReachError::Model(err) => cx.err("robot", err.to_string()),
            ReachError::Spring { joint, source, .. } => {
                cx.err(format!("robot.joints[{joint}].spring"), source.to_string())
            }
            ReachError::OutOfRange { joint, .. } => {
                cx.err(format!("task.references[{joint}]"), format!("case `{}`: {err}", case.name))
            }
            other => cx.err("task", other.to_string()),
        })?;
    }
    Ok(())
}

/// The most obstacles a Delta robot's scene may hold.
pub const MAX_OBSTACLES: usize = 64;

/// `[learning] robot_state`, checked now rather than after the run: a folder path (not empty),
/// outside the kernel's and devices' trees, and either absent (it is created when the model is
/// first kept) or a folder (not a file, not a device).
fn robot_state_dir(dir: &std::path::Path, cx: &Ctx) -> Result<std::path::PathBuf, ConfigError> {
    let field = "learning.robot_state";
    if dir.as_os_str().is_empty() {
        return Err(cx.err(field, "must not be empty (give the folder, e.g. \"state/arm\")"));
    }
    let path = cx.relative(dir);
    let absolute = std::path::absolute(&path).unwrap_or_else(|_| path.clone());
    for system in ["/proc", "/sys", "/dev"] {
        if absolute.starts_with(system) {
            return Err(
                cx.err(field, format!("{} is under {system}, not a folder for the robot's model", path.display()))
            );
        }
    }
    match std::fs::metadata(&path) {
        Ok(meta) if !meta.is_dir() => Err(cx.err(field, format!("{} exists and is not a folder", path.display()))),
        Ok(meta) if meta.permissions().readonly() => Err(cx.err(field, format!("{} is not writable", path.display()))),
        _ => Ok(path),
    }
}
