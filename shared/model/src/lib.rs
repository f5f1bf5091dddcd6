//! Pliant's pure models, shared by the controller, the simulator, the node cores and the agents.
//!
//! - [`spring`]: elastic transmissions `tau(x, d)` with `x = q - r` (the paper's eq. 25), behind the
//!   [`Spring`] trait; the qbmove model is the default, a linear SEA the simplest case.
//! - [`profile`]: time profiles for references `qhat(t)` and stiffness inputs `d(t)`: the paper's
//!   polynomial and cosine references and sampled tables, sampled on a fixed control grid.
//! - [`sensor`]: what the real actuator measures: 12-bit encoder quantisation, velocity by a filtered
//!   derivative, optional seeded noise.
//!
//! - [`delta`]: kinematics of a 3-DoF Delta robot (forward, inverse, Jacobian) from one geometry,
//!   and its reachable workspace (horizontal slices with their boundary, the x-z section).
//! - [`actuator`]: the seam every actuator implements (simulator, hardware driver, test double):
//!   read encoders, command motor references and stiffness inputs, let a period pass, stop; and
//!   the deflection limiter that decorates any of them.
//!
//! - [`input`]: reading input files with a size cap; [`output`]: writing files atomically.
//!
//! Nothing here depends on an async runtime or a transport; time is always passed in.

pub mod actuator;
pub mod delta;
pub mod input;
pub mod output;
pub mod profile;
pub mod sensor;
pub mod spring;

pub use actuator::{Actuator, ActuatorError, DeflectionLimiter};
pub use profile::{CubicSpline, Grid, Profile, ProfilePoint, SampledProfile, TableError};
pub use sensor::{Encoder, JointSensor, SensorConfig, SensorError, VelocityFilter};
pub use spring::{LinearSpring, QbmoveSpring, Spring, SpringError, SpringModel};
