//! Pliant's node cores, with no I/O: each is a state machine that takes events (a decoded
//! message, a liveliness change, the time) and returns values (a command, a reading, a log, an
//! acknowledgement, a warning). The zenoh nodes of `pliant-fleet` are thin adapters around them
//! (decode, call, publish what comes back); the in-process runner wires the same values together
//! without a transport ([`local`]). Nothing here depends on an async runtime or a transport.
//!
//! - [`agent`]: one joint's agent ([`JointAgent`]): tables, trial announcements, encoder readings
//!   in; motor commands, state samples, the trial log, acknowledgements and warnings out.
//! - [`plant`]: the plant node's tick logic ([`PlantCore`]) over any
//!   [`Actuator`](pliant_model::Actuator), for both clocks.
//! - [`learner`]: the learner's sequence for one trial ([`TrialRound`]): acknowledgements, logs,
//!   completeness.
//! - [`admission`]: whether a complete trial is fit to learn from (its integrity figures against
//!   the bounds of `[admission]`), and what to change when it is not.
//! - [`teach`]: what an agent commands between trials (`track`, `teach`, `hold`) and how it
//!   blends from one mode to the next.
//! - [`local`]: the cores wired in one process: a lockstep trial, and one joint driving its own
//!   actuator.

pub mod admission;
pub mod agent;
pub mod learner;
pub mod local;
pub mod plant;
pub mod teach;

pub use admission::{Admission, Integrity, Refusal};
pub use agent::{AgentStats, JointAgent, PlantLiveliness, Tick, Warning, FREE_RUN_TRIAL};
pub use learner::{LogReceipt, RoundOutcome, TrialRound};
pub use local::{lockstep_trial, LocalJoint};
pub use plant::{percentiles, Accept, Clock, PlantCore, PlantError, Schedule, TickEnd};
pub use teach::{holding_reference, HoldingModel, TeachSetup};
