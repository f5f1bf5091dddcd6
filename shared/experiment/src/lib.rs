//! Pliant's experiments: configs, the in-process learning runner, identification, outputs.
//!
//! The runner drives the same pure pieces a distributed deployment uses (the online law, the
//! per-joint offline update, the learning session) against the simulator through the
//! [`pliant_sim::Plant`] seam, in one process, deterministically.

pub mod config;

pub use config::{load, ConfigError, Experiment};
pub mod runner;

pub use runner::{
    hold_last, run, run_with, CaseResult, ImpactResult, InProcess, Progress, Quiet, RunError, RunResult, TrialBench,
    TrialError, TrialExecutor, TrialKind, TrialPlan, TrialTrace,
};
pub mod output;

pub use output::{write_outputs, SUMMARY_SCHEMA_VERSION};
pub mod checkpoint;
pub mod figures;
pub mod replay;

pub use checkpoint::Persisting;
