//! The decentralized iterative learning controller of Angelini, Della Santina et al.
//! (IEEE T-RO 34(4), 2018), per joint, with no knowledge of the robot's kinematics.
//!
//! | module | what | paper |
//! |---|---|---|
//! | [`joint`] | the decoupled joint model `I q'' = -beta q' - tau(q - r, d) + I D` | (4) |
//! | [`gains`] | initial guess `r^0`, linearisation, `K_on`, `K_off`, checks, `delta` | (11) (15)-(23), Lemma 1 |
//! | [`riccati`] | backward time-varying Riccati sweep | (19) |
//! | [`law`] | the online law `r = r_ff + K_on e` and the PII baseline | (24), (28) |
//! | [`learning`] | the offline update `r_ff^{k+1} = r^k + K_off e^k` and its Q-filter | (24) |
//! | [`filter`] | zero-phase Butterworth low-pass (forward-backward) | project choice |
//! | [`metrics`] | `E(k)` and the RMS of the feedback action | (26) |
//! | [`session`] | trials, stopping rule, divergence guard with roll-back | Algorithm 1 + project choice |
//! | [`ident`] | `I`, `beta` from a step response, `Delta` as holding torque | Section IV |
//!
//! Everything is a plain function or struct of data; time is passed in as sample indices on a
//! fixed grid. Nothing here depends on an async runtime or a transport.

pub mod filter;
pub mod gains;
pub mod ident;
pub mod joint;
pub mod law;
pub mod learning;
pub mod metrics;
pub mod riccati;
pub mod session;
pub mod transfer;

pub use gains::{
    design_joint, smallest_r_for_delta, ConvergenceChecks, Delta, DeltaDefinition, GainSettings, JointGains,
};
pub use joint::JointModel;
pub use law::{OnlineLaw, PiiController};
pub use learning::{
    contraction, inversion_check, next_table, Contraction, JointPlan, LearningSettings, OfflineLaw, QFilter, TrialLog,
    DEFAULT_INVERSION_GAIN,
};
pub use session::{GuardSettings, LearningSession, RollbackEvent, StopRule, TrialDecision};
pub use transfer::{Extrapolation, Feature, JointFeedforwardModel, MeasuredMotion, Structure, TorqueSamples};

/// Errors of the control core. Joint indices are 0-based; times are in seconds from trial start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    /// The reference needs a transmission deflection beyond the spring's range.
    #[error(
        "joint {joint}: the reference cannot be realised at t = {t_s:.3} s: it needs a deflection of \
         {deflection_rad:.4} rad (torque {torque_nm:.4} N·m) but the spring allows |x| <= {max_rad} rad"
    )]
    UnrealisableReference { joint: usize, t_s: f64, deflection_rad: f64, torque_nm: f64, max_rad: f64 },
    /// A spring could not be inverted.
    #[error("joint {joint}: {source}")]
    Spring { joint: usize, source: pliant_model::SpringError },
    /// A setting is out of its domain.
    #[error("invalid setting `{field}` = {value}: expected {expected}")]
    InvalidSetting { field: &'static str, value: f64, expected: &'static str },
    /// Inputs of different lengths.
    #[error("length mismatch: {what} has {got} samples, expected {expected}")]
    LengthMismatch { what: &'static str, got: usize, expected: usize },
    /// The Riccati sweep produced a non-finite value.
    #[error("joint {joint}: Riccati sweep diverged at t = {t_s:.4} s")]
    RiccatiDiverged { joint: usize, t_s: f64 },
    /// No R in the search range meets a delta budget.
    #[error("no R in [{r_min:e}, {r_max:e}] meets the delta budget {budget} N·m/rad (delta at R = {r_max:e} is {delta_at_max})")]
    BudgetUnreachable { budget: f64, r_min: f64, r_max: f64, delta_at_max: f64 },
    /// Identification failed (e.g. a degenerate step response).
    #[error("identification of joint {joint} failed: {reason}")]
    Identification { joint: usize, reason: String },
    /// A feedforward model could not be fitted (see [`transfer`]).
    #[error("feedforward model: {0}")]
    Transfer(String),
}
