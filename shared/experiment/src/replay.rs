//! Open-loop replay (`pliant simulate`): given motor references `r(t)` and stiffness inputs `d(t)`
//! per joint, simulate the robot and write its motion, so the model can be checked against other
//! simulators.
//!
//! Robot file: either a robot file (`[robot]` plus an optional `[simulation]` with `period_s`,
//! `substeps`, `stability_bound`, `initial_position_rad`) or any experiment config (its
//! `[timing]` and `[robot]`).
//!
//! Joint angles are relative: `q_i` is link i's angle from link i-1 (link 0's from the base
//! direction `base_angle_rad`), counter-clockwise positive; `r_i` and `d_i` are joint i's motor
//! reference (rad, same frame as `q_i`) and stiffness input (rad).
//!
//! Inputs CSV: header `t_s,r_0,..,r_{N-1},d_0,..,d_{N-1}` (rad), `t_s` strictly increasing from 0.
//! Each control period `[t_j, t_j + period)`, `t_j = j period`, uses the last row with
//! `t_s <= t_j` (zero-order hold); the run covers `[0, t_last]`, so the last row marks the end
//! of the run: its values are in force only from `t_last` on and are not applied (repeat the
//! previous values there to hold them to the end).
//!
//! By default the motor references go through the deflection limiter that `pliant run` and the
//! fleet's plant apply (`|q_i - r_i| <= max_deflection_rad` of the joint's spring, clamped at each
//! period's start); [`Limiter::Off`] replays the references as given.
//!
//! Output CSV: `t_s,q_0,..,q_{N-1},qd_0,..,qd_{N-1}` (rad, rad/s, the simulator's true state,
//! no sensor model), one row per control tick from the initial state at `t = 0`.

use crate::config::{robot_params, ConfigError, Ctx, Experiment, RobotSpec, TimingSpec};
use pliant_model::actuator::{Actuator, DeflectionLimiter};
use pliant_model::{SensorConfig, Spring};
use pliant_sim::{build_plant, Integration, Plant, RobotParams, SimActuator, SimError};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// `[simulation]` of a robot file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationSpec {
    #[serde(default = "default_period")]
    pub period_s: f64,
    /// RK4 substeps per control period, at least.
    #[serde(default = "one")]
    pub substeps: usize,
    /// Add substeps where the integrator's stability bound asks for them (default true).
    #[serde(default = "yes")]
    pub stability_bound: bool,
    /// Initial joint positions, rad (default all zero); the robot starts at rest.
    pub initial_position_rad: Option<Vec<f64>>,
}

fn default_period() -> f64 {
    1e-3
}
fn one() -> usize {
    1
}
fn yes() -> bool {
    true
}

impl Default for SimulationSpec {
    fn default() -> Self {
        Self { period_s: default_period(), substeps: 1, stability_bound: true, initial_position_rad: None }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotFileSpec {
    robot: RobotSpec,
    #[serde(default)]
    simulation: SimulationSpec,
}

/// A validated robot for replay.
#[derive(Debug, Clone)]
pub struct Robot {
    pub robot: RobotParams,
    pub period_s: f64,
    pub integration: Integration,
    pub initial_q: Vec<f64>,
}

/// Whether the replay applies the deflection limiter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Limiter {
    /// Clamp each `r_i` to `q_i +- max_deflection_rad`, as `pliant run` does (default).
    #[default]
    On,
    /// Replay `r` as given, whatever the deflection.
    Off,
}

/// Reads a robot file or an experiment config.
pub fn load_robot(path: &Path) -> Result<Robot, ConfigError> {
    let text = ConfigError::read_config(path)?;
    let value: toml::Table = toml::from_str(&text).map_err(|e| ConfigError::parse(path, &text, &e))?;
    let cx = Ctx::new(path);
    let parse_err = |e: toml::de::Error| ConfigError::parse(path, &text, &e);
    let (robot, sim) = if value.contains_key("task") {
        // An experiment config: take its robot and timing.
        #[derive(Deserialize)]
        struct Partial {
            timing: TimingSpec,
            robot: RobotSpec,
        }
        let p: Partial = toml::Table::try_into(value).map_err(parse_err)?;
        (
            p.robot,
            SimulationSpec {
                period_s: p.timing.period_s,
                substeps: p.timing.substeps,
                stability_bound: p.timing.stability_bound,
                initial_position_rad: None,
            },
        )
    } else {
        let f: RobotFileSpec = toml::from_str(&text).map_err(parse_err)?;
        (f.robot, f.simulation)
    };
    let params = robot_params(&robot, &cx)?;
    let n = params.dof();
    cx.positive("simulation.period_s", sim.period_s)?;
    if sim.substeps == 0 || sim.substeps > pliant_sim::MAX_SUBSTEPS {
        return Err(cx.err("simulation.substeps", format!("must be 1 to {}", pliant_sim::MAX_SUBSTEPS)));
    }
    let initial_q = match sim.initial_position_rad {
        Some(q) if q.len() != n => {
            return Err(
                cx.err("simulation.initial_position_rad", format!("needs {n} values (one per joint), got {}", q.len()))
            )
        }
        Some(q) if q.iter().any(|v| !v.is_finite()) => {
            return Err(cx.err("simulation.initial_position_rad", "must hold finite numbers"))
        }
        Some(q) => q,
        None => vec![0.0; n],
    };
    let integration = Integration { min_substeps: sim.substeps, stability_bound: sim.stability_bound };
    Ok(Robot { robot: params, period_s: sim.period_s, integration, initial_q })
}

/// Replay inputs.
#[derive(Debug, Clone)]
pub struct Inputs {
    pub t_s: Vec<f64>,
    /// `r[row][joint]`, `d[row][joint]`.
    pub r: Vec<Vec<f64>>,
    pub d: Vec<Vec<f64>>,
}

/// Reads an inputs CSV for a robot of `dof` joints.
pub fn load_inputs(path: &Path, dof: usize) -> Result<Inputs, ConfigError> {
    let err = |line: usize, message: String| ConfigError::Table { file: PathBuf::from(path), line, message };
    let text = pliant_model::input::read_text(path, pliant_model::input::MAX_TABLE_BYTES)
        .map_err(|source| ConfigError::Read { file: path.into(), source })?;
    let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(text.as_bytes());
    let headers = reader.headers().map_err(|e| err(1, e.to_string()))?.clone();
    let mut expected = vec!["t_s".to_string()];
    expected.extend((0..dof).map(|i| format!("r_{i}")));
    expected.extend((0..dof).map(|i| format!("d_{i}")));
    let got: Vec<&str> = headers.iter().collect();
    if got != expected.iter().map(String::as_str).collect::<Vec<_>>() {
        return Err(err(
            1,
            format!("header must be `{}` for a {dof}-joint robot, got `{}`", expected.join(","), got.join(",")),
        ));
    }
    let mut inputs = Inputs { t_s: Vec::new(), r: Vec::new(), d: Vec::new() };
    for (row, record) in reader.records().enumerate() {
        let line = row + 2;
        let record = record.map_err(|e| err(line, e.to_string()))?;
        if record.len() != expected.len() {
            return Err(err(line, format!("{} fields, expected {}", record.len(), expected.len())));
        }
        let mut vals = Vec::with_capacity(record.len());
        for (i, field) in record.iter().enumerate() {
            let v: f64 =
                field.parse().ok().filter(|v: &f64| v.is_finite()).ok_or_else(|| {
                    err(line, format!("`{field}` in column `{}` is not a finite number", expected[i]))
                })?;
            vals.push(v);
        }
        let t = vals[0];
        match inputs.t_s.last() {
            None if t != 0.0 => return Err(err(line, format!("the first row must be at t_s = 0, got {t}"))),
            Some(&prev) if t <= prev => {
                return Err(err(
                    line,
                    format!("t_s = {t} does not increase (previous row {prev}); t_s must be strictly increasing"),
                ))
            }
            _ => {}
        }
        inputs.t_s.push(t);
        inputs.r.push(vals[1..=dof].to_vec());
        inputs.d.push(vals[dof + 1..].to_vec());
    }
    if inputs.t_s.is_empty() {
        return Err(err(2, "no data rows".into()));
    }
    Ok(inputs)
}

/// Runs the replay and returns the output CSV text. The robot is driven through the actuator seam
/// as the runner and the plant node drive it (with [`Limiter::On`], behind the deflection
/// limiter); the output is the simulator's true state.
pub fn replay(robot: &Robot, inputs: &Inputs, limiter: Limiter) -> Result<String, SimError> {
    let sim = SimActuator::new(build_plant(&robot.robot, robot.period_s, robot.integration)?, &SensorConfig::ideal());
    match limiter {
        Limiter::On => {
            let limits = robot.robot.joints().iter().map(|j| j.spring.max_deflection()).collect();
            let mut limited = DeflectionLimiter::new(sim, limits)?;
            drive(robot, inputs, &mut limited, |a| a.inner().plant())
        }
        Limiter::Off => {
            let mut sim = sim;
            drive(robot, inputs, &mut sim, SimActuator::plant)
        }
    }
}

fn drive<A: Actuator>(
    robot: &Robot,
    inputs: &Inputs,
    actuator: &mut A,
    sim: impl Fn(&A) -> &dyn Plant,
) -> Result<String, SimError> {
    let n = robot.robot.dof();
    actuator.prepare(&robot.initial_q, 0)?;
    let mut out = String::from("t_s");
    for i in 0..n {
        out.push_str(&format!(",q_{i}"));
    }
    for i in 0..n {
        out.push_str(&format!(",qd_{i}"));
    }
    out.push('\n');
    let write_row = |out: &mut String, t: f64, plant: &dyn Plant| {
        out.push_str(&format!("{t}"));
        for v in plant.positions().iter().chain(plant.velocities()) {
            out.push_str(&format!(",{v}"));
        }
        out.push('\n');
    };
    write_row(&mut out, 0.0, sim(actuator));
    let t_end = *inputs.t_s.last().unwrap_or(&0.0);
    let ticks = (t_end / robot.period_s + 1e-9).floor() as usize;
    let mut row = 0;
    for j in 0..ticks {
        let t = j as f64 * robot.period_s;
        while row + 1 < inputs.t_s.len() && inputs.t_s[row + 1] <= t + 1e-12 {
            row += 1;
        }
        actuator.command(&inputs.r[row], &inputs.d[row])?;
        actuator.advance()?;
        write_row(&mut out, (j + 1) as f64 * robot.period_s, sim(actuator));
    }
    Ok(out)
}

/// Re-runs a recorded trial of experiment `e` open loop: the robot as the runner builds it
/// (its integration, the deflection limiter), at rest at the trial's start pose `e.q0()`, driven
/// tick by tick by the recorded motor references `r[joint][tick]` (rad, as applied) and stiffness
/// inputs `d[joint][tick]`. Returns the true positions at the start of every tick (what a plant
/// log records as `q_true`), per joint.
pub fn replay_commands(e: &Experiment, r: &[Vec<f64>], d: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, SimError> {
    let n = e.dof();
    if r.len() != n || d.len() != n {
        return Err(SimError::WrongLength { what: "recorded joints", expected: n, got: r.len().min(d.len()) });
    }
    let len = r.iter().chain(d).map(Vec::len).min().unwrap_or(0);
    let mut robot = pliant_sim::build_actuator(&e.robot, e.grid.dt_s, e.integration, &e.sensors)?;
    robot.prepare(&e.q0(), 0)?;
    let mut truth = vec![Vec::with_capacity(len); n];
    let (mut rj, mut dj) = (vec![0.0; n], vec![0.0; n]);
    for j in 0..len {
        let now = robot.true_positions().unwrap_or(&[]);
        for i in 0..n {
            truth[i].push(now.get(i).copied().unwrap_or(f64::NAN));
            rj[i] = r[i][j];
            dj[i] = d[i][j];
        }
        robot.command(&rj, &dj)?;
        robot.advance()?;
    }
    Ok(truth)
}
