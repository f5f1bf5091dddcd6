//! The qbmove driver: qbrobotics qbmove advanced variable-stiffness actuators on their RS-485 bus.
//!
//! - [`frame`]: the frame codec, no I/O: encode, and an incremental decoder that resynchronises
//!   on garbage and counts what it drops.
//! - [`command`]: the commands a driver needs, which of them reply and how (not every reply is a
//!   frame), and the parsing of their replies.
//! - [`units`]: wire ticks and radians at a sensor's resolution.
//!
//! Sources, read for this crate (the firmware is what a device does where an API disagrees): the
//! firmware NMMI/qbmove-advanced `qbmove_adv_firmware.cydsn/` (`command_processing.c`,
//! `interruptions.c`, `main.c`, `globals.h`, `utils.c`, `commands.h`; v6.1.2 at the repository's
//! head, v6.1.6 in its merge's second parent), qbAPI v6 (`qbmove_communications.cpp`) and v7
//! (`qbrobotics_research_api.cpp`, `qbmove_research_api.cpp`).

pub mod bus;
pub mod command;
pub mod emulator;
pub mod firmware;
pub mod frame;
pub mod port;
pub mod spec;
pub mod units;

pub use frame::{Decoder, Frame};
pub use spec::QbmoveSpec;
pub use units::Resolution;
