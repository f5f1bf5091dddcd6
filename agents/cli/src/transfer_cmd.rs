//! `pliant train-ff`: a robot's feedforward model from learned runs of several tasks
//! (`pliant_experiment::transfer`).

use anyhow::{Context, Result};
use pliant_control::TorqueSamples;
use pliant_experiment::transfer::{collect, fit, robot_fingerprint};
use pliant_experiment::Quiet;
use std::path::{Path, PathBuf};

/// Learns every case of every config (learning only), fits each joint's model on the last trial
/// of every case, and writes the model to `out`.
pub fn train(out: &Path, configs: &[PathBuf], limits: &crate::limits::LimitArgs) -> Result<()> {
    let mut first = None;
    let mut samples: Vec<TorqueSamples> = Vec::new();
    let mut trained_on = Vec::new();
    for config in configs {
        let (mut e, _) = crate::limits::load_within(config, limits)?;
        e.impact = None;
        e.warm_start = None;
        let robot = robot_fingerprint(&e);
        match &first {
            None => {
                samples = vec![TorqueSamples::default(); e.dof()];
                first = Some((e.clone(), robot));
            }
            Some((f, r)) if *r != robot => anyhow::bail!(
                "{}: another robot than {}'s ({robot} vs {r}): a model is fitted on one robot's tasks",
                config.display(),
                f.source.display()
            ),
            Some(_) => {}
        }
        eprintln!("train-ff: learning {} ({} cases)", config.display(), e.cases.len());
        let result = pliant_experiment::run(&e, &Quiet).with_context(|| format!("learning {}", config.display()))?;
        for c in &result.cases {
            let last = c.e.last().copied().unwrap_or(f64::NAN);
            eprintln!("train-ff:   case `{}`: {} trials, last E = {last:.3e} rad", c.name, c.iterations);
            trained_on.push(format!("{}: {}", config.display(), c.name));
        }
        collect(&e, &result, &mut samples).with_context(|| format!("the trials of {}", config.display()))?;
    }
    let Some((first, _)) = first else { anyhow::bail!("no configs to train on") };
    let model = fit(&first, &samples, trained_on).context("fitting the feedforward model")?;
    for (i, j) in model.joints.iter().enumerate() {
        let theta: Vec<String> = j.features.iter().zip(&j.theta).map(|(f, t)| format!("{f} {t:.4e}")).collect();
        println!("joint {i}: {} samples, residual {:.3e} N·m; {}", j.samples, j.residual_rms_nm, theta.join(", "));
    }
    let json = serde_json::to_vec_pretty(&model)?;
    pliant_report::write_file_atomic(out, &json).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {} (robot {})", out.display(), model.robot);
    Ok(())
}
