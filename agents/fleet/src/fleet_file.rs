//! Fleet files: which robots a fleet runs, each with its experiment config.
//!
//! A fleet file is TOML with `[[robots]]` entries, each `name` (one key chunk, unique) and
//! `config` (an experiment config, relative to the fleet file), and an optional `description`;
//! optionally `actuator` (what its plant node drives: `sim`, the default, or a qbmove bus line) or
//! `joint_actuators` (no plant node: one `qbmove:PORT,id=N` per joint, each driven by its agent).
//! A config without `[[robots]]` is one robot. Every named config is loaded and validated before
//! anything starts.

use crate::supervisor::RobotPlan;
use pliant_msgs::Keys;
use std::path::{Path, PathBuf};

/// Why a fleet file was refused; every variant names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FleetFileError {
    #[error("reading {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a valid fleet file: {source}")]
    Parse { path: PathBuf, source: toml::de::Error },
    #[error("{path}: `robots` is empty")]
    Empty { path: PathBuf },
    #[error("{path}: robots[{index}].name: {source}")]
    Name { path: PathBuf, index: usize, source: pliant_msgs::KeyError },
    #[error("{path}: robots[{index}].name: duplicate robot `{name}`")]
    Duplicate { path: PathBuf, index: usize, name: String },
    #[error("{path}: robots[{index}].actuator: {why}")]
    Actuator { path: PathBuf, index: usize, why: String },
    #[error("{path}: robots[{index}].joint_actuators: {why}")]
    JointActuators { path: PathBuf, index: usize, why: String },
    #[error("{path}: robots[{index}] `{name}`: {source}")]
    Config { path: PathBuf, index: usize, name: String, source: Box<pliant_experiment::ConfigError> },
    #[error("--fleet: {source}")]
    FleetName { source: pliant_msgs::KeyError },
    #[error("{path}: {robots} robots, {processes} node processes: beyond what one `fleet up` starts on a host (at most {MAX_ROBOTS} robots and {MAX_PROCESSES} processes); split the fleet")]
    TooLarge { path: PathBuf, robots: usize, processes: usize },
}

/// The most robots one fleet file may hold.
pub const MAX_ROBOTS: usize = 64;
/// The most node processes one `fleet up` starts (learners, plants, planners and agents).
pub const MAX_PROCESSES: usize = 256;

/// The file's schema.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct FleetFile {
    #[serde(default)]
    #[allow(dead_code)]
    description: String,
    robots: Vec<FleetRobot>,
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct FleetRobot {
    name: String,
    config: PathBuf,
    /// What its plant node drives: `sim` (default) or `qbmove:PORT,ids=1,2,3`.
    #[serde(default)]
    actuator: Option<String>,
    /// Instead of a plant node: each joint's agent drives its own device, one
    /// `qbmove:PORT,id=N` per joint in joint order.
    #[serde(default)]
    joint_actuators: Option<Vec<String>>,
}

/// What a config file is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A fleet file (`[[robots]]`).
    Fleet,
    /// One experiment config.
    Experiment,
}

/// Whether the TOML at `path` is a fleet file (it has a `robots` key).
pub fn kind(path: &Path) -> Result<Kind, FleetFileError> {
    let text = read(path)?;
    Ok(kind_of(&text))
}

/// A fleet file's text (a regular file of at most `MAX_CONFIG_BYTES`).
fn read(path: &Path) -> Result<String, FleetFileError> {
    pliant_model::input::read_text(path, pliant_model::input::MAX_CONFIG_BYTES)
        .map_err(|source| FleetFileError::Read { path: path.into(), source })
}

fn kind_of(text: &str) -> Kind {
    match toml::from_str::<toml::Table>(text) {
        Ok(t) if t.contains_key("robots") => Kind::Fleet,
        _ => Kind::Experiment,
    }
}

/// The robots of `config` in fleet `fleet`: those of a fleet file (outputs under `out/<name>`),
/// or one experiment config as robot `robot` (outputs in `out`). Every config is loaded and
/// validated.
pub fn robots(config: &Path, fleet: &str, robot: &str, out: &Path) -> Result<Vec<RobotPlan>, FleetFileError> {
    let path = config.to_path_buf();
    Keys::fleet_wildcard(fleet).map_err(|source| FleetFileError::FleetName { source })?;
    let text = read(config)?;
    type Entry = (String, PathBuf, Option<String>, Option<Vec<String>>);
    let (entries, per_robot_out): (Vec<Entry>, bool) = match kind_of(&text) {
        Kind::Fleet => {
            let f: FleetFile =
                toml::from_str(&text).map_err(|source| FleetFileError::Parse { path: path.clone(), source })?;
            if f.robots.is_empty() {
                return Err(FleetFileError::Empty { path });
            }
            if f.robots.len() > MAX_ROBOTS {
                // Refused before any config is loaded.
                let robots = f.robots.len();
                return Err(FleetFileError::TooLarge { path, robots, processes: 2 * robots });
            }
            let base = config.parent().unwrap_or(Path::new("."));
            (f.robots.into_iter().map(|r| (r.name, base.join(r.config), r.actuator, r.joint_actuators)).collect(), true)
        }
        Kind::Experiment => (vec![(robot.to_string(), path.clone(), None, None)], false),
    };
    let mut robots: Vec<RobotPlan> = Vec::new();
    for (index, (name, cfg, actuator, joint_actuators)) in entries.into_iter().enumerate() {
        let joint_err = |why: String| FleetFileError::JointActuators { path: path.clone(), index, why };
        if actuator.is_some() && joint_actuators.is_some() {
            return Err(joint_err(
                "a robot has a plant node (`actuator`) or agents driving their own devices (`joint_actuators`), not both"
                    .into(),
            ));
        }
        let joint_actuators = joint_actuators
            .unwrap_or_default()
            .iter()
            .enumerate()
            .map(|(i, line)| match line.parse::<crate::actuators::AgentActuator>() {
                Ok(crate::actuators::AgentActuator::Plant) => {
                    Err(joint_err(format!("[{i}] `{line}`: expected `qbmove:PORT,id=N`")))
                }
                Ok(a) => Ok(a),
                Err(why) => Err(joint_err(format!("[{i}] {why}"))),
            })
            .collect::<Result<Vec<_>, _>>()?;
        let actuator = match actuator {
            Some(a) => Some(a.parse::<crate::actuators::ActuatorSpec>().map_err(|why| FleetFileError::Actuator {
                path: path.clone(),
                index,
                why,
            })?),
            None => None,
        };
        Keys::new(fleet, &name).map_err(|source| FleetFileError::Name { path: path.clone(), index, source })?;
        if robots.iter().any(|r| r.name == name) {
            return Err(FleetFileError::Duplicate { path, index, name });
        }
        let e = pliant_experiment::load(&cfg).map_err(|source| FleetFileError::Config {
            path: path.clone(),
            index,
            name: name.clone(),
            source: Box::new(source),
        })?;
        let robot_out = if per_robot_out { out.join(&name) } else { out.to_path_buf() };
        let planner = e.task_plan.as_ref().is_some_and(|p| p.demonstration.is_some());
        let estimate = pliant_experiment::config::RunEstimate::of(&e);
        if let Some(crate::actuators::ActuatorSpec::Qbmove(q)) = &actuator {
            if q.ids.len() != e.dof() {
                return Err(FleetFileError::Actuator {
                    path,
                    index,
                    why: format!("{} ids for the {} joints of {}", q.ids.len(), e.dof(), cfg.display()),
                });
            }
        }
        if !joint_actuators.is_empty() && joint_actuators.len() != e.dof() {
            return Err(FleetFileError::JointActuators {
                path,
                index,
                why: format!("{} devices for the {} joints of {}", joint_actuators.len(), e.dof(), cfg.display()),
            });
        }
        robots.push(RobotPlan {
            name,
            config: cfg,
            joints: e.dof(),
            out: robot_out,
            log: None,
            planner,
            estimate,
            actuator,
            joint_actuators,
        });
    }
    let processes: usize =
        robots.iter().map(|r| 1 + usize::from(r.has_plant()) + usize::from(r.planner) + r.joints).sum();
    if processes > MAX_PROCESSES {
        return Err(FleetFileError::TooLarge { path, robots: robots.len(), processes });
    }
    Ok(robots)
}
