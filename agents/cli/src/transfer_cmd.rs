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

/// What [`keep`] did.
#[derive(Debug)]
pub struct Kept {
    pub path: PathBuf,
    /// Whether the model was new (the folder held none).
    pub created: bool,
    /// Samples per joint now.
    pub samples: Vec<usize>,
    /// Cases it has been trained on, in all.
    pub cases: usize,
}

/// Keeps the learned feedforward of `result` (a run of `e`) in the robot's state folder
/// (`[learning] robot_state`; nothing to do without one): the last trial of each case is added
/// to the model there, or a model is fitted if there is none yet. The folder is locked
/// meanwhile (runs of several robots of one fleet may share it), and the file is replaced
/// atomically.
pub fn keep(e: &pliant_experiment::Experiment, result: &pliant_experiment::RunResult) -> Result<Option<Kept>> {
    use pliant_experiment::transfer::FeedforwardModel;
    let Some(state) = &e.robot_state else { return Ok(None) };
    let dir = &state.dir;
    std::fs::create_dir_all(dir).with_context(|| format!("creating the robot state folder {}", dir.display()))?;
    let lock_path = dir.join(".lock");
    let lock_file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .with_context(|| format!("opening {}", lock_path.display()))?;
    let _lock = nix::fcntl::Flock::lock(lock_file, nix::fcntl::FlockArg::LockExclusive)
        .map_err(|(_, errno)| anyhow::anyhow!("locking {}: {errno}", lock_path.display()))?;
    let path = state.model_path();
    let (model, created) = match state.read_model(e).map_err(anyhow::Error::msg)? {
        Some(mut model) => {
            model
                .grow(e, result)
                .map_err(anyhow::Error::msg)
                .with_context(|| format!("adding to {}", path.display()))?;
            (model, false)
        }
        None => (FeedforwardModel::from_run(e, result).with_context(|| format!("fitting {}", path.display()))?, true),
    };
    let json = serde_json::to_vec_pretty(&model)?;
    pliant_report::write_file_atomic(&path, &json).with_context(|| format!("writing {}", path.display()))?;
    Ok(Some(Kept {
        path,
        created,
        samples: model.joints.iter().map(|j| j.samples).collect(),
        cases: model.trained_on.len(),
    }))
}

/// The line a run prints after [`keep`].
pub fn kept_line(k: &Kept) -> String {
    format!(
        "{} the feedforward model in {}: {} samples per joint (joint 0), {} cases trained on",
        if k.created { "started" } else { "grew" },
        k.path.display(),
        k.samples.first().copied().unwrap_or(0),
        k.cases
    )
}
