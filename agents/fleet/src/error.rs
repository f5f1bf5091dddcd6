//! The crate's error type: what every fallible function of the fleet library returns (fleet files
//! have their own, [`crate::fleet_file::FleetFileError`], and status queries theirs,
//! [`crate::status::StatusError`]).
//!
//! Every variant that wraps another error keeps it as its source; `what` says what was being
//! done ("publishing on `<key>`", "opening the zenoh session", ...).

use std::path::PathBuf;
use std::process::ExitStatus;
use std::time::Duration;

/// Results of the fleet library (`E` defaults to [`FleetError`]).
pub type Result<T, E = FleetError> = std::result::Result<T, E>;

/// Why a fleet process, or a step of it, failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FleetError {
    /// A zenoh operation failed (opening a session, a config key, declaring, publishing...).
    #[error("{what}: {source}")]
    Zenoh {
        what: String,
        #[source]
        source: zenoh::Error,
    },
    /// A file, process or thread operation failed.
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// A system call failed (e.g. `PR_SET_PDEATHSIG`).
    #[error("{what}: {source}")]
    Sys {
        what: String,
        #[source]
        source: nix::errno::Errno,
    },
    /// JSON could not be read or written.
    #[error("{what}: {source}")]
    Json {
        what: String,
        #[source]
        source: serde_json::Error,
    },
    /// A payload could not be decoded.
    #[error("{what}: {source}")]
    Decode {
        what: String,
        #[source]
        source: pliant_msgs::DecodeError,
    },
    /// A run's files (its state folder, run log or output folder) could not be read or written.
    #[error("{what}: {source}")]
    Report {
        what: String,
        #[source]
        source: pliant_report::ReportError,
    },
    /// A run over the fleet failed (a case's gains, a trial).
    #[error(transparent)]
    Run(#[from] pliant_experiment::RunError),
    /// The plant core failed.
    #[error(transparent)]
    Plant(#[from] pliant_node::PlantError),
    /// The simulator could not be built.
    #[error(transparent)]
    Sim(#[from] pliant_sim::SimError),
    /// A fleet or robot name that cannot be a key chunk.
    #[error(transparent)]
    Key(#[from] pliant_msgs::KeyError),
    /// Something did not happen in time (`what` says what, e.g. ``"`<key>` did not come up"``).
    #[error("{what} within {after:?}")]
    Timeout { what: String, after: Duration },
    /// A node reported that it listens on nothing.
    #[error("{node} listens on nothing")]
    NoLocators { node: String },
    /// A node was started without a stdout to read its locators from.
    #[error("{node}: no stdout to read its locators from")]
    NoStdout { node: String },
    /// A running fleet's endpoints file lists no endpoint.
    #[error("{}: no endpoints listed", path.display())]
    NoEndpoints { path: PathBuf },
    /// An argument, a setting or an answer is not what it must be (`what` names it, `why` says
    /// what is wrong: "--mode" "must be peer, client or router, got `x`").
    #[error("{what} {why}")]
    Invalid { what: String, why: String },
    /// A trial could not go on (`why`: the error that ended it).
    #[error("trial {trial}: {why}")]
    Trial { trial: u64, why: String },
    /// A thread panicked (`what` names it).
    #[error("{what} panicked")]
    Panicked { what: String },
    /// An emergency stop on `.../estop`: every motor was switched off and the node stopped. It
    /// exits with [`EXIT_EMERGENCY_STOP`], and `fleet up` does not restart it.
    #[error("emergency stop: every motor was switched off (restart the node by hand to run again)")]
    EmergencyStop,
    /// An error a restart cannot fix: the node's setup is wrong (a port or device that is not
    /// there, a device that refuses to run, an argument that does not fit the config). The node
    /// exits with [`EXIT_SETUP`], and `fleet up` stops the fleet at once instead of restarting it.
    #[error("{what}: {why}")]
    Setup { what: String, why: String },
    /// A node of a fleet failed and was not restarted (`why`: a restart cannot fix it, or it
    /// failed too often in a row); `last_error` is the last error it printed.
    #[error("{node} {why} ({status}){}", last_error.as_deref().map(|e| format!(": {e}")).unwrap_or_default())]
    NodeFailed { node: String, status: ExitStatus, why: String, last_error: Option<String> },
}

/// The exit code of a node stopped by an emergency stop.
pub const EXIT_EMERGENCY_STOP: u8 = 3;

/// The exit code of a node whose setup is wrong ([`FleetError::Setup`], a config that does not
/// validate): `fleet up` does not restart it. 78 is sysexits' `EX_CONFIG`.
pub const EXIT_SETUP: u8 = 78;

impl FleetError {
    /// A `map_err` adapter for zenoh errors; `what` becomes a `String` only on error.
    pub(crate) fn zenoh(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> Self {
        move |source| Self::Zenoh { what: what.into(), source }
    }

    /// A `map_err` adapter for I/O errors; `what` becomes a `String` only on error.
    pub(crate) fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> Self {
        move |source| Self::Io { what: what.into(), source }
    }
}
