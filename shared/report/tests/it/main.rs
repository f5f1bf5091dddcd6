//! pliant-report's integration tests (one test binary): Experiment 4's figures, plots, run logs, takes.

mod exp4;
mod plots;
mod run_log;
mod take;
