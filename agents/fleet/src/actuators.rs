//! What a node drives, and how it is opened: the plant node's actuator ([`ActuatorSpec`]: the
//! simulator or a bus of qbmoves, [`NodeActuator`] behind the deflection limiter), a joint
//! agent's ([`AgentActuator`]: the plant node over zenoh, or its own device), the clock either
//! runs on ([`Clock`]), and opening a qbmove bus ([`open_qbmove`]: refusing lockstep on hardware,
//! probing what period a real-time bus holds). The plant node ([`crate::plant`]), the joint
//! agents ([`crate::agent`], [`crate::device_agent`]) and the launcher ([`crate::supervisor`])
//! take them from here.

use crate::error::{FleetError, Result};
use pliant_experiment::Experiment;
use pliant_model::actuator::{Actuator, ActuatorError, DeflectionLimiter};
use pliant_sim::{build_actuator, SimActuator};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// The plant node's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Clock {
    /// Simulated time: each tick waits for every joint's command (deterministic).
    Lockstep,
    /// Wall clock at the control rate: late commands are replaced by the previous ones.
    Realtime,
}

/// What a plant node drives (`pliant plant --actuator`, a fleet file's `actuator`).
#[derive(Debug, Clone, PartialEq, Default)]
pub enum ActuatorSpec {
    /// The simulator of the config's robot (`sim`).
    #[default]
    Sim,
    /// A bus of qbmoves, joint `i` the `i`-th id (`qbmove:PORT,ids=1,2,3`).
    Qbmove(pliant_qbmove::QbmoveSpec),
}

impl std::str::FromStr for ActuatorSpec {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        if s == "sim" {
            return Ok(Self::Sim);
        }
        if s.starts_with("qbmove:") {
            return s.parse().map(Self::Qbmove).map_err(|e: pliant_qbmove::spec::SpecError| e.to_string());
        }
        Err(format!("`{s}`: expected `sim` or `qbmove:PORT,ids=1,2,3`"))
    }
}

impl std::fmt::Display for ActuatorSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Sim => f.write_str("sim"),
            Self::Qbmove(q) => q.fmt(f),
        }
    }
}

/// Where a joint agent's actuator is (`pliant agent --actuator`).
#[derive(Debug, Clone, PartialEq, Default)]
pub enum AgentActuator {
    /// The robot's plant node (`plant`; `sim-over-zenoh` is an older name): encoder readings
    /// arrive on `joint/<i>/sensor`, commands leave on `joint/<i>/motor` (the simulator, or a
    /// node that owns a bus of devices: `pliant plant --actuator qbmove:...`).
    #[default]
    Plant,
    /// One qbmove on this node's own serial port (`qbmove:PORT,id=N[,...]`, the settings of
    /// [`pliant_qbmove::QbmoveSpec`] with exactly one id), driven by this agent
    /// ([`crate::device_agent`]); the robot has no plant node.
    Qbmove(pliant_qbmove::QbmoveSpec),
}

impl std::str::FromStr for AgentActuator {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "plant" | "sim-over-zenoh" => Ok(Self::Plant),
            _ if s.starts_with("qbmove:") => {
                let q: pliant_qbmove::QbmoveSpec =
                    s.parse().map_err(|e: pliant_qbmove::spec::SpecError| e.to_string())?;
                if q.ids.len() != 1 {
                    return Err(format!(
                        "`{s}`: an agent drives one device (`id=N`); a node serving several ids on one port is `pliant plant --actuator`"
                    ));
                }
                Ok(Self::Qbmove(q))
            }
            _ => Err(format!("`{s}`: expected `plant` or `qbmove:PORT,id=N`")),
        }
    }
}

impl std::fmt::Display for AgentActuator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Plant => f.write_str("plant"),
            Self::Qbmove(q) => q.fmt(f),
        }
    }
}

/// The plant node's actuator, behind the deflection limiter either way: the simulator, or a
/// device bus.
#[derive(Debug)]
pub enum NodeActuator {
    Sim(DeflectionLimiter<SimActuator>),
    Device(DeflectionLimiter<Box<dyn Actuator>>),
}

impl NodeActuator {
    /// The simulator, when it is one (a scripted hand acts on it).
    pub fn sim_mut(&mut self) -> Option<&mut SimActuator> {
        match self {
            Self::Sim(s) => Some(s.inner_mut()),
            Self::Device(_) => None,
        }
    }

    fn get(&self) -> &dyn Actuator {
        match self {
            Self::Sim(s) => s,
            Self::Device(d) => d,
        }
    }

    fn get_mut(&mut self) -> &mut dyn Actuator {
        match self {
            Self::Sim(s) => s,
            Self::Device(d) => d,
        }
    }
}

impl Actuator for NodeActuator {
    fn dof(&self) -> usize {
        self.get().dof()
    }
    fn prepare(&mut self, q0_rad: &[f64], episode: u64) -> std::result::Result<(), ActuatorError> {
        self.get_mut().prepare(q0_rad, episode)
    }
    fn read_joints(&mut self, out: &mut [f64]) -> std::result::Result<(), ActuatorError> {
        self.get_mut().read_joints(out)
    }
    fn read_motors(&mut self, out: &mut [[f64; 2]]) -> std::result::Result<bool, ActuatorError> {
        self.get_mut().read_motors(out)
    }
    fn true_positions(&self) -> Option<&[f64]> {
        self.get().true_positions()
    }
    fn contact_forces_n(&self) -> Option<&[f64]> {
        self.get().contact_forces_n()
    }
    fn command(&mut self, r: &[f64], d: &[f64]) -> std::result::Result<(), ActuatorError> {
        self.get_mut().command(r, d)
    }
    fn applied_references(&self) -> Option<&[f64]> {
        self.get().applied_references()
    }
    fn advance(&mut self) -> std::result::Result<(), ActuatorError> {
        self.get_mut().advance()
    }
    fn altered_commands(&self) -> u64 {
        self.get().altered_commands()
    }
    fn stale_readings(&self) -> Option<&[u64]> {
        self.get().stale_readings()
    }
    fn stop(&mut self) -> std::result::Result<(), ActuatorError> {
        self.get_mut().stop()
    }
    fn halt(&mut self) -> std::result::Result<(), ActuatorError> {
        self.get_mut().halt()
    }
}

/// Builds the node's actuator for `e` and its emergency stop flag (a device bus's).
pub(crate) fn build_node_actuator(
    e: &Experiment,
    spec: &ActuatorSpec,
    clock: Clock,
) -> Result<(NodeActuator, Option<Arc<AtomicBool>>)> {
    match spec {
        ActuatorSpec::Sim => {
            Ok((NodeActuator::Sim(build_actuator(&e.robot, e.grid.dt_s, e.integration, &e.sensors)?), None))
        }
        ActuatorSpec::Qbmove(q) => {
            if q.ids.len() != e.dof() {
                return Err(FleetError::Setup {
                    what: "--actuator".into(),
                    why: format!("{} ids for a robot of {} joints", q.ids.len(), e.dof()),
                });
            }
            let joints: Vec<usize> = (0..e.dof()).collect();
            let (limited, estop) = open_qbmove(e, q, clock, &joints)?;
            Ok((NodeActuator::Device(limited), Some(estop)))
        }
    }
}

/// A qbmove device or bus, behind the deflection limiter of the springs of `joints` of `e`'s
/// robot (its `i`-th id drives `joints[i]`).
pub type LimitedDevice = DeflectionLimiter<Box<dyn Actuator>>;

/// Opens the qbmove bus `q` at `e`'s control period (refusing lockstep on a port that is not an
/// emulator's pseudo-terminal: hardware does not wait) behind the deflection limiter of
/// `joints`' springs; also returns the bus's emergency stop flag.
pub fn open_qbmove(
    e: &Experiment,
    q: &pliant_qbmove::QbmoveSpec,
    clock: Clock,
    joints: &[usize],
) -> Result<(LimitedDevice, Arc<AtomicBool>)> {
    if clock == Clock::Lockstep && !q.is_emulated() {
        return Err(FleetError::Setup {
            what: "--actuator".into(),
            why: format!(
                "{} is not a pseudo-terminal: hardware does not wait for lockstep ticks; use --clock realtime",
                q.port.display()
            ),
        });
    }
    let mut bus = q
        .open(e.grid.dt_s, clock == Clock::Realtime)
        .map_err(|err| FleetError::Setup { what: "--actuator".into(), why: format!("{q}: {err}") })?;
    if clock == Clock::Realtime {
        // What the bus holds, before the first trial: a period it cannot hold is refused now,
        // not found out as trials refused one after another.
        let probe = bus.probe(pliant_qbmove::bus::PROBE_CYCLES).map_err(|err| FleetError::Setup {
            what: "--actuator".into(),
            why: format!("{q}: probing the bus: {err}"),
        })?;
        tracing::info!(
            devices = probe.devices,
            p50_ms = probe.p50_s * 1e3,
            p99_ms = probe.p99_s * 1e3,
            max_ms = probe.max_s * 1e3,
            unanswered = probe.unanswered,
            shortest_period_s = probe.shortest_period_s(),
            "the bus's I/O per tick"
        );
        if !probe.holds(e.grid.dt_s) {
            return Err(FleetError::Setup {
                what: "[timing] period_s".into(),
                why: format!(
                    "the bus of {} devices on {} takes {:.2} ms per tick (p50 of {} ticks; p99 {:.2} ms), more than {:.0} % \
                     of the {:.2} ms period (the rest is the agents' round trip and the step): set [timing] period_s >= {}, \
                     or give each joint its own port",
                    probe.devices,
                    q.port.display(),
                    probe.p50_s * 1e3,
                    probe.cycles,
                    probe.p99_s * 1e3,
                    pliant_qbmove::bus::BUS_SHARE_OF_PERIOD * 100.0,
                    e.grid.dt_s * 1e3,
                    probe.shortest_period_s()
                ),
            });
        }
    }
    let estop = bus.emergency_stop();
    let springs = e.robot.joints();
    let limits = joints
        .iter()
        .map(|&j| springs.get(j).map(|s| pliant_model::Spring::max_deflection(&s.spring)))
        .collect::<Option<Vec<f64>>>()
        .ok_or_else(|| FleetError::Invalid {
            what: "--actuator".into(),
            why: format!("joints {joints:?} of a {}-joint robot", springs.len()),
        })?;
    let limited = DeflectionLimiter::new(Box::new(bus) as Box<dyn Actuator>, limits)
        .map_err(|err| FleetError::Invalid { what: "--actuator".into(), why: err.to_string() })?;
    Ok((limited, estop))
}
