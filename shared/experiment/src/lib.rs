//! Pliant's experiments: configs, the in-process learning runner, identification, replay.
//!
//! The runner drives the same pure pieces a distributed deployment uses (the online law, the
//! per-joint offline update, the learning session) against the simulator through the
//! [`pliant_sim::Plant`] seam, in one process, deterministically.
//!
//! - [`config`]: experiment configs (TOML) and their validation ([`load`]);
//! - [`runner`]: the in-process runner ([`run`], [`run_with`]) and the trial executor seam
//!   ([`TrialExecutor`]);
//! - [`replay`]: open-loop replay of recorded inputs (their parsing included).
//!
//! This crate writes no output files and draws no plots: a run's output folder, its figures and
//! the state folder of resumable runs live in `pliant-report` (`pliant_report::write_outputs`,
//! `pliant_report::figures`, `pliant_report::Persisting`).

pub mod config;

pub use config::{load, ConfigError, Experiment};
pub mod runner;

pub use runner::{
    hold_last, run, run_with, CaseResult, ImpactResult, InProcess, Progress, Quiet, RealtimeStats, RunError, RunResult,
    TrialBench, TrialError, TrialExecutor, TrialKind, TrialPlan, TrialTrace,
};
pub mod replay;
pub mod teach;
pub mod transfer;
