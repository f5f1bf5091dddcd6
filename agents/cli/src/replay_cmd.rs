//! `pliant replay`: a logged trial's commands replayed open loop on the simulator, against the
//! positions the log recorded.

use anyhow::{Context, Result};
use pliant_experiment::{load, replay};
use std::path::{Path, PathBuf};

/// `pliant replay`: prints, as JSON, how far the replayed trial `trial` (of `case`) departs
/// from the logged one, per joint.
pub(crate) fn replay(log: &Path, trial: usize, case: Option<&str>, config: Option<PathBuf>) -> Result<()> {
    let recorded = pliant_report::read_recorded_trial(log, case, trial)?;
    let config = match config {
        Some(c) => c,
        None => {
            let only_metadata = |_: &str, _| false;
            let contents = pliant_report::read_run_log_with(
                log,
                &pliant_report::ReadOptions { keep: Some(&only_metadata), recover_truncated: false },
            )?;
            let recorded_config = contents.metadata.get("pliant").and_then(|m| m.get("config")).cloned();
            PathBuf::from(
                recorded_config
                    .with_context(|| format!("{}: no `pliant` metadata naming its config", log.display()))?,
            )
        }
    };
    let e = load(&config).with_context(|| {
        format!("{} names its config {}: pass --config CONFIG if it moved", log.display(), config.display())
    })?;
    if e.dof() != recorded.r_rad.len() || (e.grid.dt_s - recorded.dt_s).abs() > 1e-12 {
        anyhow::bail!(
            "{}: the log has {} joints at dt = {} s, {} has {} at {} s",
            log.display(),
            recorded.r_rad.len(),
            recorded.dt_s,
            config.display(),
            e.dof(),
            e.grid.dt_s
        );
    }
    let truth = replay::replay_commands(&e, &recorded.r_rad, &recorded.d_rad)
        .with_context(|| format!("replaying trial {trial} of {}", log.display()))?;
    let per_joint: Vec<Option<f64>> = truth
        .iter()
        .zip(&recorded.q_true_rad)
        .map(|(now, then)| {
            now.iter().zip(then).map(|(a, b)| b.map(|b| (a - b).abs())).try_fold(0.0, |m: f64, d| d.map(|d| m.max(d)))
        })
        .collect();
    let json = serde_json::json!({
        "log": log,
        "config": config,
        "case": recorded.case,
        "trial": trial,
        "ticks": recorded.r_rad.first().map_or(0, Vec::len),
        "max_deviation_per_joint_rad": per_joint,
        "max_deviation_rad": per_joint.iter().flatten().copied().fold(0.0, f64::max),
    });
    println!("{json}");
    Ok(())
}
