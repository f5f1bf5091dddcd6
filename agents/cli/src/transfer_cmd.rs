//! `pliant train-ff`: a robot's feedforward model from learned runs of several tasks
//! (`pliant_experiment::transfer`).

use anyhow::{Context, Result};
use pliant_control::transfer::Structure;
use pliant_control::TorqueSamples;
use pliant_experiment::transfer::{collect, empty_samples, fit, robot_fingerprint};
use pliant_experiment::Quiet;
use std::path::{Path, PathBuf};

/// Learns every case of every config (learning only), fits each joint's model (of `structure`)
/// on the last trial of every case, and writes the model to `out`; then learns each `held_out`
/// config (cold) and prints how well the model explains its last trials, joint by joint.
pub fn train(
    out: &Path,
    configs: &[PathBuf],
    held_out: &[PathBuf],
    structure: Structure,
    limits: &crate::limits::LimitArgs,
) -> Result<()> {
    let mut first = None;
    let mut samples: Vec<TorqueSamples> = Vec::new();
    let mut trained_on = Vec::new();
    let mut kept_runs = Vec::new();
    for config in configs {
        let (mut e, _) = crate::limits::load_within(config, limits)?;
        e.impact = None;
        e.warm_start = None;
        let robot = robot_fingerprint(&e);
        match &first {
            None => {
                samples = empty_samples(e.dof(), structure);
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
        collect(&e, &result, structure, &mut samples).with_context(|| format!("the trials of {}", config.display()))?;
        kept_runs.push(pliant_experiment::transfer::run_key(
            &e,
            &result,
            &pliant_experiment::transfer::RunPlant::Simulator,
            false,
        ));
    }
    let Some((first, _)) = first else { anyhow::bail!("no configs to train on") };
    let mut model = fit(&first, structure, &samples, trained_on).context("fitting the feedforward model")?;
    model.kept_runs = kept_runs;
    for (i, j) in model.joints.iter().enumerate() {
        let theta: Vec<String> = j.features.iter().zip(&j.theta).map(|(f, t)| format!("{f} {t:.4e}")).collect();
        println!(
            "joint {i} ({}): {} samples, residual {:.3e} N·m; {}",
            structure.name(),
            j.samples,
            j.residual_rms_nm,
            theta.join(", ")
        );
    }
    let json =
        model.to_file_bytes().map_err(anyhow::Error::msg).with_context(|| format!("writing {}", out.display()))?;
    // Into a robot state folder: under its lock, as the runs that keep a model there.
    let _lock = match (out.file_name(), out.parent()) {
        (Some(name), Some(dir)) if name == pliant_experiment::transfer::ROBOT_STATE_MODEL => {
            Some(lock_folder(if dir.as_os_str().is_empty() { Path::new(".") } else { dir })?)
        }
        _ => None,
    };
    pliant_report::write_file_atomic(out, &json).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {} (robot {})", out.display(), model.robot);
    for config in held_out {
        let (mut e, _) = crate::limits::load_within(config, limits)?;
        e.impact = None;
        e.warm_start = None;
        model.check_for(&e).map_err(anyhow::Error::msg).with_context(|| format!("held-out {}", config.display()))?;
        eprintln!("train-ff: learning the held-out {} ({} cases)", config.display(), e.cases.len());
        let result = pliant_experiment::run(&e, &Quiet).with_context(|| format!("learning {}", config.display()))?;
        let mut held = empty_samples(e.dof(), structure);
        collect(&e, &result, structure, &mut held).with_context(|| format!("the trials of {}", config.display()))?;
        let residuals: Vec<String> = model
            .joints
            .iter()
            .zip(&held)
            .enumerate()
            .map(|(i, (j, s))| format!("joint {i} {:.3e}", s.residual_rms(&j.theta)))
            .collect();
        println!("held-out {} ({}): residual {} N·m", config.display(), structure.name(), residuals.join(", "));
    }
    Ok(())
}

/// What [`keep`] did.
#[derive(Debug)]
pub struct Kept {
    pub path: PathBuf,
    /// What happened to the model.
    pub change: KeptChange,
    /// Samples per joint now.
    pub samples: Vec<usize>,
    /// Cases it has been trained on, in all.
    pub cases: usize,
}

/// How [`keep`] changed the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KeptChange {
    /// The folder held none: started from this run (and the config's `warm_start` model, when
    /// that one can grow).
    Started,
    /// This run was added.
    Grew,
    /// The model already held this run's trials: unchanged.
    AlreadyKept,
}

/// Holds an exclusive lock on `dir/.lock` (creating `dir`) until dropped: runs of several robots
/// of one fleet, and `pliant train-ff`, may write one state folder.
fn lock_folder(dir: &Path) -> Result<nix::fcntl::Flock<std::fs::File>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating the robot state folder {}", dir.display()))?;
    let lock_path = dir.join(".lock");
    let lock_file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .with_context(|| format!("opening {}", lock_path.display()))?;
    nix::fcntl::Flock::lock(lock_file, nix::fcntl::FlockArg::LockExclusive)
        .map_err(|(_, errno)| anyhow::anyhow!("locking {}: {errno}", lock_path.display()))
}

/// Keeps the learned feedforward of `result` (a run of `e` on `plant`) in the robot's state
/// folder (`[learning] robot_state`; nothing to do without one): the last trial of each case is
/// added to the model there, once per task and plant (`pliant_experiment::transfer::run_key`: a
/// repeat leaves it unchanged, unless `[learning] keep_repeats` adds a repeat on a device); an
/// empty folder's model starts from the config's `warm_start` model when that one can grow, else
/// from this run alone (coupled structure). The folder is locked meanwhile and the file replaced
/// atomically.
pub fn keep(
    e: &pliant_experiment::Experiment,
    result: &pliant_experiment::RunResult,
    plant: &pliant_experiment::transfer::RunPlant,
) -> Result<Option<Kept>> {
    use pliant_experiment::transfer::FeedforwardModel;
    let Some(state) = &e.robot_state else { return Ok(None) };
    let _lock = lock_folder(&state.dir)?;
    let path = state.model_path();
    let adding = || format!("adding this run to {}", path.display());
    let seed = e.warm_start.clone().filter(|m| m.can_grow().is_ok());
    let (model, change) = match (state.read_model(e).map_err(anyhow::Error::msg)?, seed) {
        (Some(mut model), _) => {
            let grew = model.grow(e, result, plant).map_err(anyhow::Error::msg).with_context(adding)?;
            (model, if grew { KeptChange::Grew } else { KeptChange::AlreadyKept })
        }
        (None, Some(mut model)) => {
            model.grow(e, result, plant).map_err(anyhow::Error::msg).with_context(adding)?;
            (model, KeptChange::Started)
        }
        (None, None) => (
            FeedforwardModel::from_run(e, result, plant, Structure::Coupled).with_context(adding)?,
            KeptChange::Started,
        ),
    };
    if change != KeptChange::AlreadyKept {
        let json = model.to_file_bytes().map_err(anyhow::Error::msg).with_context(adding)?;
        pliant_report::write_file_atomic(&path, &json).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(Some(Kept {
        path,
        change,
        samples: model.joints.iter().map(|j| j.samples).collect(),
        cases: model.trained_on.len(),
    }))
}

/// The line a run prints after [`keep`].
pub fn kept_line(k: &Kept) -> String {
    let what = match k.change {
        KeptChange::Started => "started the feedforward model in",
        KeptChange::Grew => "grew the feedforward model in",
        KeptChange::AlreadyKept => {
            "unchanged (it already holds this task on this plant; `[learning] keep_repeats = true` adds a repeat on a device): the feedforward model in"
        }
    };
    format!(
        "{what} {}: {} samples per joint (joint 0), {} cases trained on",
        k.path.display(),
        k.samples.first().copied().unwrap_or(0),
        k.cases
    )
}
