//! The fleet library's nodes in one process: the plant node, the joint agents and the learner's
//! executor as tokio tasks, each on its own zenoh peer session over loopback TCP (multicast
//! scouting off, every peer linked to every other: zenoh peers do not route for each other), as
//! the `pliant` binary runs them in separate processes.

mod lockstep;
mod support;
mod take;
// (The CLI tests use the rest of it.)
#[allow(dead_code)]
#[path = "../../../../tests/wall_clock.rs"]
mod wall_clock;
