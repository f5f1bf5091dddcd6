//! pliant-model's integration tests (one test binary): the Delta's kinematics against published reference values and at its workspace's boundary.

mod delta_boundary;
mod delta_reference;
