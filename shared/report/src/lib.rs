//! Run outputs for Pliant: PNG/SVG line charts ([`plot`]), CSV tables
//! ([`csv`]) and crash-safe output folders and files ([`output`]), and on top
//! of them everything an experiment writes:
//!
//! - [`run_output`]: a run's output folder ([`write_outputs`]: `summary.json`,
//!   CSVs, plots; [`SUMMARY_SCHEMA_VERSION`]);
//! - [`figures`]: the figures of a run and the paper's figures;
//! - [`delta`]: the Delta robot's workspace plot ([`delta_workspace_figure`]);
//! - [`paths`]: a Delta robot's paths among its obstacles (top and side views), for a run's
//!   Experiment 4 figures and [`plan_figures`];
//! - [`plan`]: the figures of a Delta robot's plan ([`plan_figures`], `pliant plan`);
//! - [`checkpoint`]: the state folder of a resumable run ([`Persisting`], a
//!   [`pliant_experiment::TrialExecutor`] that stores every trial and replays
//!   it on restart);
//! - [`run_log`]: MCAP run logs (`pliant run --log`: [`RunLog`], the [`Logging`] executor,
//!   [`read_run_log`]);
//! - [`take`]: kinesthetic takes in MCAP (`pliant record`: [`take::TakeWriter`], [`take::read_take`]).
//!
//! Plots use an embedded DejaVu Sans font, so rendering never depends on the
//! fonts installed on the machine.

mod canvas;
pub mod checkpoint;
pub mod csv;
pub mod delta;
mod error;
pub mod figures;
pub mod output;
pub mod paths;
mod pdf;
pub mod plan;
pub mod plot;
pub mod run_log;
pub mod run_output;
pub mod take;

pub use crate::csv::columns_to_csv;
pub use checkpoint::Persisting;
pub use delta::delta_workspace_figure;
pub use error::ReportError;
pub use output::{write_file_atomic, OutputDir};
pub use paths::{render_paths, PathScene, PathStyle, PathTrace, ToolSphere};
pub use plan::{plan_figures, PlanFigureInput};
pub use plot::{plain_text, render, render_panels, Figure, Format, Role, Series};
pub use run_log::{
    read_recorded_trial, read_run_log, read_run_log_with, Logging, ReadOptions, RecordedTrial, RunLog, RunLogContents,
    RunLogMeta, RunLogSummary,
};
pub use run_output::{
    check_output_folder, check_output_target, claim_output_folder, output_marker, write_outputs, OUTPUT_MARKER,
    SUMMARY_SCHEMA_VERSION,
};
