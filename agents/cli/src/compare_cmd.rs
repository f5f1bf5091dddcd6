//! `pliant compare CONFIG`: the paper's offline law against the plant-inversion law on the
//! identical simulated plant, sensors and seeds, in one run, at the same online gains (the same
//! delta); prints the table and writes `compare.json`.

use anyhow::{Context, Result};
use pliant_control::{GuardSettings, OfflineLaw};
use pliant_experiment::runner::{encoder_floor, first_at_most};
use pliant_experiment::{CaseResult, Experiment, Quiet};
use serde::Serialize;
use std::path::Path;

/// One case under both laws.
#[derive(Debug, Serialize)]
pub struct CaseComparison {
    pub case: String,
    /// Lemma 1's delta, N·m/rad: the online gains, the same under both laws.
    pub delta_nm_per_rad: f64,
    pub paper: LawRun,
    pub inversion: LawRun,
    /// The E both laws are timed to: 1.1 x the larger of the two best E's, rad.
    pub common_target_rad: f64,
    /// Iterations of the paper's law to the common target over the inversion law's (`null` if
    /// either never reached it).
    pub speedup_to_common_target: Option<f64>,
}

/// One law's run of a case.
#[derive(Debug, Serialize)]
pub struct LawRun {
    #[serde(rename = "E")]
    pub e: Vec<f64>,
    pub best_e_rad: f64,
    pub iterations_to_2x_floor: Option<usize>,
    pub iterations_to_common_target: Option<usize>,
    pub rollbacks: usize,
    pub diverged: bool,
    /// The worst per-trial factor of the errors in the learning band, on the simulator's joints
    /// (`pliant_control::contraction`), over the joints.
    pub in_band_contraction: f64,
    /// (21) or its analogue on the simulator's inertia, worst joint.
    pub offline_check_on_true_inertia: f64,
}

/// What `compare.json` holds.
#[derive(Debug, Serialize)]
pub struct Comparison {
    pub config: String,
    pub encoder_floor_rad: Option<f64>,
    pub inversion_gain: f64,
    pub cases: Vec<CaseComparison>,
}

/// `e` with `law` and, unless the config chose that law, the law's default guard.
fn with_law(e: &Experiment, law: OfflineLaw) -> Experiment {
    let mut x = e.clone();
    if x.learning.law.name() != law.name() {
        x.guard = match law {
            OfflineLaw::Paper => GuardSettings::default(),
            OfflineLaw::Inversion { .. } => GuardSettings::monotonic(),
        };
    }
    x.learning.law = law;
    // Learning only (the impact phase does not depend on the law's speed), from r^0 (11).
    x.impact = None;
    x.warm_start = None;
    x
}

fn law_run(c: &CaseResult, target: f64) -> LawRun {
    LawRun {
        e: c.e.clone(),
        best_e_rad: best(&c.e),
        iterations_to_2x_floor: c.iterations_to_2x_floor,
        iterations_to_common_target: first_at_most(&c.e, target),
        rollbacks: c.rolled_back.len(),
        diverged: c.diverged,
        in_band_contraction: c.joints.iter().map(|j| j.contraction_on_true_model.in_band_max).fold(0.0, f64::max),
        offline_check_on_true_inertia: c.joints.iter().map(|j| j.offline_check_on_true_inertia).fold(0.0, f64::max),
    }
}

fn best(e: &[f64]) -> f64 {
    e.iter().copied().filter(|v| v.is_finite()).fold(f64::INFINITY, f64::min)
}

/// Runs `config` under both laws and compares them (see the module docs).
pub fn compare(
    config: &Path,
    out: Option<&Path>,
    iterations: Option<usize>,
    limits: &crate::limits::LimitArgs,
) -> Result<()> {
    let (mut e, _) = crate::limits::load_within(config, limits)?;
    if let Some(n) = iterations {
        if n == 0 {
            anyhow::bail!("--iterations must be at least 1");
        }
        e.stop.max_iterations = n;
    }
    let gamma = match e.learning.law {
        OfflineLaw::Inversion { gamma } => gamma,
        OfflineLaw::Paper => pliant_control::DEFAULT_INVERSION_GAIN,
    };
    let out = out.map(Path::to_path_buf).unwrap_or_else(|| Path::new("out").join(format!("{}-compare", e.name)));
    let mut results = Vec::new();
    for law in [OfflineLaw::Paper, OfflineLaw::Inversion { gamma }] {
        let x = with_law(&e, law);
        eprintln!(
            "compare: {}: learning with the {} law ({} trials at most per case)",
            e.name,
            law.name(),
            x.stop.max_iterations
        );
        let r = pliant_experiment::run(&x, &Quiet).with_context(|| format!("the {} law", law.name()))?;
        results.push(r);
    }
    let cases: Vec<CaseComparison> = results[0]
        .cases
        .iter()
        .zip(&results[1].cases)
        .map(|(p, i)| {
            let target = 1.1 * best(&p.e).max(best(&i.e));
            let (paper, inversion) = (law_run(p, target), law_run(i, target));
            let speedup = match (paper.iterations_to_common_target, inversion.iterations_to_common_target) {
                (Some(a), Some(b)) => Some(a as f64 / b as f64),
                _ => None,
            };
            CaseComparison {
                case: p.name.clone(),
                delta_nm_per_rad: p.delta_nm_per_rad,
                paper,
                inversion,
                common_target_rad: target,
                speedup_to_common_target: speedup,
            }
        })
        .collect();
    let comparison = Comparison {
        config: config.display().to_string(),
        encoder_floor_rad: encoder_floor(&e),
        inversion_gain: gamma,
        cases,
    };
    print_table(&comparison);
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("compare.json");
    let json = serde_json::to_vec_pretty(&comparison)?;
    pliant_report::output::write_file_atomic(&path, &json).with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}

fn print_table(c: &Comparison) {
    let k = |v: Option<usize>| v.map_or("-".to_string(), |k| k.to_string());
    match c.encoder_floor_rad {
        Some(f) => println!(
            "{}: encoder floor {f:.3e} rad (2x: {:.3e}); inversion gain {}",
            c.config,
            2.0 * f,
            c.inversion_gain
        ),
        None => println!("{}: no encoder quantisation (no floor); inversion gain {}", c.config, c.inversion_gain),
    }
    println!(
        "{:<10} {:>9} | {:>10} {:>10} {:>6} {:>6} | {:>10} {:>10} {:>6} {:>6} | {:>10} {:>7}",
        "case",
        "delta",
        "paper E1",
        "best E",
        "k(2xF)",
        "band",
        "inv. E1",
        "best E",
        "k(2xF)",
        "band",
        "target E",
        "speedup"
    );
    for x in &c.cases {
        println!(
            "{:<10} {:>9.4} | {:>10.3e} {:>10.3e} {:>6} {:>6.3} | {:>10.3e} {:>10.3e} {:>6} {:>6.3} | {:>10.3e} {:>7}",
            x.case,
            x.delta_nm_per_rad,
            x.paper.e.first().copied().unwrap_or(f64::NAN),
            x.paper.best_e_rad,
            k(x.paper.iterations_to_2x_floor),
            x.paper.in_band_contraction,
            x.inversion.e.first().copied().unwrap_or(f64::NAN),
            x.inversion.best_e_rad,
            k(x.inversion.iterations_to_2x_floor),
            x.inversion.in_band_contraction,
            x.common_target_rad,
            x.speedup_to_common_target.map_or("-".to_string(), |s| format!("{s:.1}x")),
        );
    }
}
