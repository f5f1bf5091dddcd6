//! The qbmove driver: qbrobotics qbmove advanced variable-stiffness actuators on their RS-485 bus.
//!
//! - [`frame`]: the frame codec, no I/O: encode, and an incremental decoder that resynchronises
//!   on garbage and counts what it drops.
//! - [`command`]: the commands a driver needs, which of them reply and how (not every reply is a
//!   frame), and the parsing of their replies.
//! - [`units`]: wire ticks and radians at a sensor's resolution.
//! - [`spec`]: an actuator line (`qbmove:PORT,ids=...`) and what it names.
//! - [`port`]: serial I/O at the edge: the port the bus owner drives, a Linux serial port (raw
//!   8N1 through termios, 2 Mbaud or 460.8 kbaud) and the pseudo-terminal an emulated bus serves on.
//! - [`bus`]: the bus owner: one process drives every qbmove on a port as one actuator.
//! - [`firmware`]: an emulated qbmove advanced, byte for byte as its firmware answers (no I/O,
//!   no clock of its own).
//! - `emulator` (cargo feature `emulator`, which brings in the simulator): an emulated bus on a
//!   pseudo-terminal with a simulated robot behind it. Without the feature the driver depends on
//!   neither the simulator nor its plant models.
//!
//! Sources, read for this crate (the firmware is what a device does where an API disagrees): the
//! firmware NMMI/qbmove-advanced `qbmove_adv_firmware.cydsn/` (`command_processing.c`,
//! `interruptions.c`, `main.c`, `globals.h`, `utils.c`, `commands.h`; v6.1.2 at the repository's
//! head, v6.1.6 in its merge's second parent), qbAPI v6 (`qbmove_communications.cpp`) and v7
//! (`qbrobotics_research_api.cpp`, `qbmove_research_api.cpp`).

pub mod bus;
pub mod command;
#[cfg(feature = "emulator")]
pub mod emulator;
pub mod firmware;
pub mod frame;
pub mod port;
pub mod spec;
pub mod units;

pub use frame::{Decoder, Frame};
pub use spec::QbmoveSpec;
pub use units::Resolution;
