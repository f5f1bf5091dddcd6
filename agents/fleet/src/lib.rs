//! Pliant's distributed processes: every joint an agent, the physics a plant node standing in for
//! the hardware, a learner service, and a supervisor that starts them as OS processes. They speak
//! the wire contract of `pliant-msgs` over zenoh; the control maths is the same pure code the
//! in-process runner uses, so a lockstep fleet reproduces an in-process run exactly.
//!
//! - [`bus`]: opening zenoh sessions (loopback peers by default, router mode, a JSON5 config file
//!   for real deployments), publishing and strictly decoding payloads, counting rejects.
//! - [`actuators`]: what a node drives (the simulator, a qbmove bus, a joint's own device) and
//!   its clock; opening a qbmove bus.
//! - [`plant`]: the plant node: the simulator's physics or a device bus behind one node (lockstep
//!   and real-time clocks).
//! - [`pingpong`]: zenoh round trips, raw and through the real agent (benchmarks).
//! - [`agent`]: one joint's agent.
//! - [`device_agent`]: one joint's agent driving its own device (no plant node).
//! - [`rt`]: `SCHED_FIFO` for real-time nodes.
//! - [`signal`]: stop requests (Ctrl-C, `SIGTERM`), one helper for every process.
//! - [`record`]: kinesthetic takes over the bus: mode switches, take controls, the recorder's feed.
//! - [`recorder`]: the take recorder: one take from a running robot into an MCAP file.
//! - [`planner`]: the planner service (a queryable planning a Delta robot's demonstration).
//! - [`learner`]: the learner service: a [`pliant_experiment::TrialExecutor`] over zenoh.
//! - [`learner_node`]: the learner node's run: the planner's plan, the trials over the fleet, the
//!   state folder, the run log and the output folder.
//! - [`supervisor`]: `pliant fleet up` and the launcher `pliant bench --fleet` shares.
//! - [`fleet_file`]: fleet files (`[[robots]]`), parsed once and validated.
//! - [`status`]: the learner's status on the bus and `fleet status`'s query of it.
//! - [`secure`]: per-node certificates and the access control of an authenticated fleet.
//! - [`acl_audit`]: counting what a node's access control denied.
//! - [`stats`]: every node's counters on the bus, and `fleet up`'s sum of them.
//! - [`error`]: [`FleetError`], what the library's fallible functions return.

pub mod acl_audit;
pub mod actuators;
pub mod agent;
pub mod bus;
pub mod device_agent;
pub mod error;
pub mod fleet_file;
pub mod learner;
pub mod learner_node;
pub mod pingpong;
pub mod planner;
pub mod plant;
pub mod record;
pub mod recorder;
pub mod rt;
pub mod secure;
pub mod signal;
pub mod stats;
pub mod status;
pub mod supervisor;

pub use error::FleetError;
