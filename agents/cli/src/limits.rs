//! `--max-memory-gib` and `--max-cpu-hours`: a config is loaded, validated and its run estimated
//! (`pliant_experiment::config::budget`) before anything runs, and refused over the limits.

use anyhow::Result;
use pliant_experiment::config::{budget, Limits, RunEstimate};
use pliant_experiment::Experiment;
use std::path::Path;

/// How much a run may cost (estimated before it runs).
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct LimitArgs {
    /// Refuse a run whose estimated peak memory exceeds this, GiB.
    #[arg(long, default_value_t = budget::DEFAULT_MAX_MEMORY_GIB, value_parser = positive)]
    pub max_memory_gib: f64,
    /// Refuse a run whose estimated simulation time on one core exceeds this, hours.
    #[arg(long, default_value_t = budget::DEFAULT_MAX_CPU_HOURS, value_parser = positive)]
    pub max_cpu_hours: f64,
}

fn positive(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("`{s}` is not a finite number > 0")),
    }
}

impl LimitArgs {
    pub fn limits(&self) -> Limits {
        Limits::new(self.max_memory_gib, self.max_cpu_hours)
    }

    /// The same limits as command-line flags (for the nodes a supervisor starts).
    pub fn to_args(self) -> Vec<String> {
        vec![
            "--max-memory-gib".into(),
            self.max_memory_gib.to_string(),
            "--max-cpu-hours".into(),
            self.max_cpu_hours.to_string(),
        ]
    }
}

/// Loads and validates `path`, then refuses it if its run's estimate exceeds `limits`.
pub fn load_within(path: &Path, limits: &LimitArgs) -> Result<(Experiment, RunEstimate)> {
    let e = pliant_experiment::load(path)?;
    let estimate = RunEstimate::of(&e);
    estimate.check(&limits.limits()).map_err(|err| anyhow::anyhow!("{}: {err}", path.display()))?;
    Ok((e, estimate))
}
