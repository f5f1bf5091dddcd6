//! Simulator of articulated soft robots, planar serial chains and a Delta robot (eq. 3):
//!
//! `M(q) q'' + C(q, q') q' + G(q) = -tau(q - r, d) - beta q' - f_c(q') - K_p (q - q_p) + J^T F_ext`
//!
//! - [`chain`]: rigid-body dynamics of a planar serial chain of 1 to [`MAX_LINKS`] links: the mass
//!   matrix from the composite-inertia sum over the links and the bias `C q' + G` from recursive
//!   Newton-Euler, generic in the number of links (no per-N hand expansion).
//! - [`delta`]: a 3-DoF Delta robot on three elastic joints (lumped masses, dynamics by virtual
//!   work through its kinematics), behind the same [`Plant`] and [`Dynamics`] as the chain;
//!   [`obstacle`]: its 3-D obstacles (columns, blocks) as smooth contact fields on the tool.
//! - [`contact`]: the environment as smooth force fields (a rigid bar as a half-plane with a
//!   Hunt-Crossley contact law).
//! - [`plant`]: the simulation ([`Plant`]: motor references `r`, stiffness inputs `d` held over a
//!   period, true positions out) by RK4 with zero-order hold on the inputs, in substeps chosen per
//!   control period from a stability bound.
//! - [`actuator`]: the simulation behind the actuator seam ([`SimActuator`]: encoders, motor
//!   commands, one period at a time), which is all the plant node and the runner's trials use;
//!   [`build_actuator`] adds the deflection limiter.
//! - [`model`]: the model side ([`Dynamics`]: inverse dynamics, inertia) for gain design and the
//!   reach check.
//! - [`reach`]: the reach check ([`check_reach`]: can the springs realise a reference within
//!   their deflection range?), on the model side.
//!
//! Frames and signs: the chain moves in the world x-y plane; link `i`'s absolute angle is
//! `base_angle + q_0 + ... + q_i` from the +x axis, counter-clockwise positive; gravity, when on,
//! points along -y.

pub mod actuator;
pub mod chain;
pub mod contact;
pub mod delta;
pub mod hand;
pub mod model;
pub mod obstacle;
pub mod plant;
pub mod reach;

pub use actuator::{build_actuator, SimActuator};
pub use chain::{ChainParams, JointParams, LinkParams, MAX_LINKS};
pub use contact::Wall;
pub use delta::DeltaParams;
pub use hand::{Hand, HandParams, HandPath};
pub use model::{build_model, Dynamics};
pub use obstacle::{Obstacle, Shape};
pub use plant::{build_plant, Integration, Plant, MAX_SUBSTEPS, STABLE_STEP};
pub use reach::{check_reach, ReachError};

/// Errors of the simulator. Joints are numbered from 0; times are seconds of simulated time.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The state became non-finite or absurdly fast.
    #[error("simulation diverged at t = {t_s:.4} s on joint {joint}: q = {q}, q' = {qd}")]
    Diverged { t_s: f64, joint: usize, q: f64, qd: f64 },
    /// The mass matrix lost positive definiteness (should not happen with positive masses).
    #[error("mass matrix not positive definite at t = {t_s:.4} s")]
    SingularMassMatrix { t_s: f64 },
    /// Bad parameters.
    #[error("invalid simulator parameter {what}: {expected}")]
    InvalidParameter { what: String, expected: &'static str },
    /// Inputs of the wrong size.
    #[error("expected {expected} values for {what}, got {got}")]
    WrongLength { what: &'static str, expected: usize, got: usize },
}

/// The robots the simulator builds: a planar serial chain or a Delta robot.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum RobotParams {
    Chain(ChainParams),
    Delta(DeltaParams),
}

impl RobotParams {
    /// The joints, in the controller's order.
    pub fn joints(&self) -> &[JointParams] {
        match self {
            RobotParams::Chain(c) => &c.joints,
            RobotParams::Delta(d) => &d.joints,
        }
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joints().len()
    }

    /// Checks the parameters, naming the joint and field.
    pub fn validate(&self) -> Result<(), SimError> {
        match self {
            RobotParams::Chain(c) => c.validate(),
            RobotParams::Delta(d) => d.validate(),
        }
    }

    /// The end effector at joint positions `q` (rad), base frame, m: a chain's tip (its plane's
    /// x, y; z = 0), a Delta robot's platform centre; `None` where it is not defined (a Delta
    /// pose whose forearms cannot close, a wrong number of joints).
    pub fn end_effector_m(&self, q: &[f64]) -> Option<[f64; 3]> {
        if q.len() != self.dof() {
            return None;
        }
        match self {
            RobotParams::Chain(c) => {
                let (mut phi, mut at) = (c.base_angle_rad, [0.0, 0.0, 0.0]);
                for (link, qi) in c.links.iter().zip(q) {
                    phi += qi;
                    at[0] += link.length_m * phi.cos();
                    at[1] += link.length_m * phi.sin();
                }
                Some(at)
            }
            RobotParams::Delta(d) => d.geometry.forward_any([q[0], q[1], q[2]]).ok(),
        }
    }

    /// The robot's kind, as configs name it: `chain` or `delta`.
    pub fn kind(&self) -> &'static str {
        match self {
            RobotParams::Chain(_) => "chain",
            RobotParams::Delta(_) => "delta",
        }
    }

    /// The Delta robot's parameters, if it is one.
    pub fn delta(&self) -> Option<&DeltaParams> {
        match self {
            RobotParams::Delta(d) => Some(d),
            RobotParams::Chain(_) => None,
        }
    }
}

impl From<ChainParams> for RobotParams {
    fn from(chain: ChainParams) -> Self {
        RobotParams::Chain(chain)
    }
}

impl From<DeltaParams> for RobotParams {
    fn from(delta: DeltaParams) -> Self {
        RobotParams::Delta(delta)
    }
}
