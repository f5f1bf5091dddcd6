//! Pliant's planner: turns tasks into joint references and stiffness profiles.
//!
//! Here now: [`stiffness`], stiffness-input schedules `d(t)` ("stiff while positioning, soft while
//! passing the obstacles", SPEC §3.4) with smooth transitions. To come (the Delta-robot issue):
//! Delta kinematics, inverse kinematics posed as a convex program solved with clarabel, and
//! kinesthetic demonstrations turned into references.

pub mod stiffness;

pub use stiffness::{ScheduleError, StiffnessLevel, StiffnessSchedule};
