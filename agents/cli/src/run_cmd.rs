//! `pliant run` and `pliant figures`: the paper's experiments in process, with progress bars,
//! their outputs and the figures.

use anyhow::{Context, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use pliant_experiment::{load, CaseResult, Progress};
use pliant_report::write_outputs;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use crate::{limits, transfer_cmd};

/// A case's cold and warm starts in one line (`pliant run`, the fleet's learner).
pub(crate) fn warm_start_line(w: &pliant_experiment::runner::WarmStartReport) -> String {
    let k = |v: Option<usize>| v.map_or("never".to_string(), |k| k.to_string());
    let mut line = e1_line(w, k);
    // How far the task lies from the model's training, and what the first trial showed.
    let robot = pliant_experiment::transfer::robot_figure(w.extrapolation.iter().map(|j| j.figure));
    if let Some(weight) = w.extrapolation.first().map(|j| j.weight) {
        match robot {
            None => line.push_str("; the model has no statistics to score the task by: used whole"),
            Some(figure) if weight == 1.0 => {
                line.push_str(&format!("; within the model's training (extrapolation figure {figure:.2})"))
            }
            Some(figure) => line.push_str(&format!(
                "; outside the model's training (extrapolation figure {figure:.2}, trusted up to {}): first tables {:.0}% the model's",
                pliant_experiment::transfer::EXTRAPOLATION_TRUSTED,
                100.0 * weight
            )),
        }
    }
    let restarted: Vec<String> =
        w.extrapolation.iter().filter(|j| j.restarted_cold).map(|j| j.joint.to_string()).collect();
    if !restarted.is_empty() {
        line.push_str(&format!(
            "; joint(s) {} restarted cold at trial 2 (their start explained trial 1's spring torque worse than the cold model)",
            restarted.join(", ")
        ));
    }
    line
}

fn e1_line(w: &pliant_experiment::runner::WarmStartReport, k: impl Fn(Option<usize>) -> String) -> String {
    match w.e1_cold {
        Some(cold) => format!(
            "warm start: E(1) = {:.3e} rad against {cold:.3e} cold ({:.1}%); trials to 2x the encoder floor: {} warm, {} cold",
            w.e1_warm,
            100.0 * w.e1_warm / cold,
            k(w.iterations_to_2x_floor_warm),
            k(w.iterations_to_2x_floor_cold)
        ),
        None => format!(
            "warm start: E(1) = {:.3e} rad (no cold baseline); trials to 2x the encoder floor: {}",
            w.e1_warm,
            k(w.iterations_to_2x_floor_warm)
        ),
    }
}

struct Bars {
    multi: MultiProgress,
    current: Mutex<Option<ProgressBar>>,
}

impl Progress for Bars {
    fn case_started(&self, name: &str, max_iterations: usize) {
        let bar = self.multi.add(ProgressBar::new(max_iterations as u64));
        bar.set_style(
            ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos:>3}/{len} trials  {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar.set_prefix(name.to_string());
        if let Ok(mut c) = self.current.lock() {
            *c = Some(bar);
        }
    }
    fn iteration(&self, _name: &str, k: usize, e: f64) {
        if let Ok(c) = self.current.lock() {
            if let Some(bar) = c.as_ref() {
                bar.set_position(k as u64);
                bar.set_message(format!("E = {e:.3e} rad"));
            }
        }
    }
    fn case_finished(&self, r: &CaseResult) {
        if let Ok(mut c) = self.current.lock() {
            if let Some(bar) = c.take() {
                bar.finish_with_message(format!(
                    "E {:.3e} -> {:.3e} rad, delta {:.4} (loaded max {:.4}) N m/rad, {}{}",
                    r.e.first().copied().unwrap_or(f64::NAN),
                    r.e.last().copied().unwrap_or(f64::NAN),
                    r.delta_nm_per_rad,
                    r.delta_loaded_max_nm_per_rad,
                    r.stop_reason.describe(),
                    if r.rolled_back.is_empty() {
                        String::new()
                    } else {
                        format!(", {} roll-backs", r.rolled_back.len())
                    }
                ));
            }
        }
    }
    fn message(&self, text: &str) {
        let _ = self.multi.println(text);
    }
}

pub(crate) struct Plain;
impl Progress for Plain {}

/// `pliant figures`: runs Experiments 1-3 and writes the paper's figures into `out`.
pub(crate) fn figures(configs: &Path, out: &Path) -> Result<()> {
    let run_one = |name: &str| -> Result<pliant_experiment::RunResult> {
        let path = configs.join(name);
        let e = load(&path)?;
        eprintln!("running {} ...", path.display());
        pliant_experiment::run(&e, &Plain).with_context(|| format!("running {}", path.display()))
    };
    let exp1 = run_one("exp1.toml")?;
    let exp2 = ["exp2-1dof.toml", "exp2-2dof.toml", "exp2-3dof.toml"]
        .iter()
        .map(|n| run_one(n))
        .collect::<Result<Vec<_>>>()?;
    let exp3 = run_one("exp3.toml")?;
    let runs = pliant_report::figures::PaperRuns { exp1: &exp1, exp2: &exp2, exp3: &exp3 };
    let written = pliant_report::figures::paper_figures(&runs, out)
        .with_context(|| format!("writing the figures to {}", out.display()))?;
    for name in &written {
        println!("wrote {}", out.join(name).display());
    }
    Ok(())
}

/// `pliant run`: one experiment in process, its outputs written to `out` (default
/// `out/<name>`), optionally every trial logged to MCAP.
pub(crate) fn run(
    config: PathBuf,
    out: Option<PathBuf>,
    quiet: bool,
    log: Option<PathBuf>,
    log_lz4: bool,
    limits: &limits::LimitArgs,
) -> Result<()> {
    let (experiment, _) = limits::load_within(&config, limits)?;
    let out = out.unwrap_or_else(|| PathBuf::from("out").join(&experiment.name));
    pliant_report::check_output_target(&out)?;
    let progress: Box<dyn Progress> =
        if quiet { Box::new(Plain) } else { Box::new(Bars { multi: MultiProgress::new(), current: Mutex::new(None) }) };
    let running = || format!("running {}", config.display());
    let (result, logged) = match &log {
        None => (pliant_experiment::run(&experiment, progress.as_ref()).with_context(running)?, None),
        Some(file) => {
            let meta = pliant_report::RunLogMeta::of(&experiment);
            let run_log = pliant_report::RunLog::create_with(file, meta, log_lz4)?;
            let exec = pliant_experiment::InProcess::new(&experiment).with_context(running)?;
            let mut logging = pliant_report::Logging::new(exec, run_log);
            let result =
                pliant_experiment::run_with(&experiment, progress.as_ref(), &mut logging).with_context(running)?;
            let (_, summary) = logging.finish();
            (result, Some(summary?))
        }
    };
    let path = write_outputs(&result, &out).with_context(|| format!("writing {}", out.display()))?;
    if let Some(s) = &logged {
        println!("logged {} trials, {} messages ({} bytes) to {}", s.trials, s.messages, s.bytes, s.path.display());
    }
    println!(
        "{}: {} in {:.2} s",
        experiment.name,
        pliant_experiment::runner::plural(result.cases.len(), "case", "cases"),
        result.wall_time_s
    );
    for c in &result.cases {
        println!(
            "  {:<10} R = {:<7.4} delta = {:.4} (loaded max {:.4}) N·m/rad  E(1) = {:.3e}  E({}) = {:.3e} rad  ({})  rms feedback {:.2e} -> {:.2e} rad",
            c.name,
            c.r,
            c.delta_nm_per_rad,
            c.delta_loaded_max_nm_per_rad,
            c.e[0],
            c.iterations,
            c.e[c.iterations - 1],
            pliant_experiment::runner::e_change(c.e[0], c.e[c.iterations - 1]),
            c.rms_feedback[0],
            c.rms_feedback[c.iterations - 1],
        );
        if let Some(w) = &c.warm_start {
            println!("  {:<10} {}", "", warm_start_line(w));
        }
    }
    if let Some(k) = transfer_cmd::keep(&experiment, &result, &pliant_experiment::transfer::RunPlant::Simulator)? {
        println!("{}", transfer_cmd::kept_line(&k));
    }
    if let Some(p) = &result.pii {
        for (what, run) in [("tuned", &p.tuned), ("paper gains", &p.paper)] {
            println!(
                "  PII (28), {what:<11} gains ({:.3}, {:.3}, {:.3}) = paper x {:.3}: E = {:.3e} rad on the free trajectory, rms feedback {:.2e} rad, delta = {:.3} (loaded max {:.3}) N·m/rad",
                run.gains.kp, run.gains.ki, run.gains.kii, run.scale, run.e_rad, run.rms_feedback_rad, run.delta_nm_per_rad, run.delta_loaded_max_nm_per_rad
            );
        }
        println!(
            "  PII tuning target: E <= {} x {:.3e} rad (best learned, {}) = {:.3e} rad: {}",
            p.tracking_factor,
            p.reference_e_rad,
            p.reference_case,
            p.target_e_rad,
            if p.met { "met" } else { "not met (the lowest E any scale reached is used)" }
        );
    }
    for i in &result.impact {
        println!(
            "  impact {:<14} peak {:7.3} N  mean {:6.3} N (t >= {:.3} s)  hold {:6.3} N",
            i.controller, i.peak_force_n, i.mean_force_n, i.window_start_s, i.hold_mean_force_n
        );
    }
    println!("wrote {}", path.display());
    Ok(())
}
