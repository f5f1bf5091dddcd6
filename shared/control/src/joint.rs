//! The decoupled joint model seen by one joint's controller (paper eq. 4):
//!
//! `I_i q_i'' = -beta_i q_i' - tau_i(q_i - r_i, d_i) + I_i D_i(q, q')`
//!
//! where `D_i` (all coupling, gravity and contact) is unknown. The controller only needs `I_i`,
//! `beta_i`, the spring model and `Delta_i`, the torque that holds the robot at its initial pose.

use pliant_model::SpringModel;
use serde::{Deserialize, Serialize};

/// What one joint's controller knows about its joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointModel {
    /// Inertia seen from the joint, kg·m².
    pub inertia_kg_m2: f64,
    /// Viscous damping seen from the joint, N·m·s/rad.
    pub damping_nms_per_rad: f64,
    /// `Delta_i` of eq. (11), N·m: the load at the initial pose, in the sign of a torque resisting
    /// the link (gravity's `G_i`); at rest the transmission supplies `tau = -Delta_i`.
    pub holding_torque_nm: f64,
    /// The transmission.
    pub spring: SpringModel,
}

impl JointModel {
    /// The load the spring must supply to move the joint at rate `qd` (rad/s) and acceleration
    /// `qdd` (rad/s^2), N·m: `I qdd + beta qd + Delta`, as in the initial guess (11).
    pub fn load_nm(&self, qd: f64, qdd: f64) -> f64 {
        self.inertia_kg_m2 * qdd + self.damping_nms_per_rad * qd + self.holding_torque_nm
    }
}
