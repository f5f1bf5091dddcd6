//! The figures of a run (its output folder's `plots/`) and the paper's Figures 3-6 with the
//! Experiment 2 and 3 figures (`pliant figures`), built from [`RunResult`]s.
//!
//! Every chart is built here once; [`crate::write_outputs`] and [`paper_figures`] only choose
//! which to render and where.

use crate::paths::{PathScene, PathStyle, PathTrace, ToolSphere};
use crate::{render_panels, Figure, Format, ReportError, Series};
use pliant_experiment::config::slug;
use pliant_experiment::runner::DeltaScene;
use pliant_experiment::{CaseResult, RunResult, TrialTrace};
use std::path::Path;

fn per_iteration(values: &[f64], label: &str) -> Series {
    Series::new(label, (1..=values.len()).map(|k| k as f64).collect(), values.to_vec())
}

/// A horizontal line at `y` over iterations `1..=len` (a point per iteration, so the legend
/// placement sees the line everywhere).
fn level(label: String, y: f64, len: usize) -> Series {
    let len = len.max(2);
    Series::new(label, (1..=len).map(|k| k as f64).collect(), vec![y; len])
}

fn longest(run: &RunResult) -> usize {
    run.cases.iter().map(|c| c.e.len()).max().unwrap_or(1)
}

/// E(k) of every case of `run` on a log axis; with `pii`, the tuned PII's E as a horizontal line
/// (the paper's Figure 3).
pub fn error_figure(run: &RunResult, pii: bool) -> Figure {
    let mut series: Vec<Series> = run.cases.iter().map(|c| per_iteration(&c.e, &c.name)).collect();
    if let Some(p) = run.pii.as_ref().filter(|_| pii) {
        series.push(level(
            format!("PII (28), tuned: E = {} rad", crate::plot::sci(p.tuned.e_rad, 3)),
            p.tuned.e_rad,
            longest(run),
        ));
    }
    Figure {
        title: format!("{}: tracking error E(k), eq. 26", run.name),
        x_label: "iteration k".into(),
        y_label: "E (rad)".into(),
        log_y: true,
        series,
    }
}

/// RMS of the feedback action `r - r_ff` per iteration of every case; with `pii`, the tuned
/// PII's (all of its command is feedback) as a horizontal line, on a log axis (the paper's
/// Figure 4).
pub fn rms_figure(run: &RunResult, pii: bool) -> Figure {
    let mut series: Vec<Series> = run.cases.iter().map(|c| per_iteration(&c.rms_feedback, &c.name)).collect();
    let pii = run.pii.as_ref().filter(|_| pii);
    if let Some(p) = pii {
        series.push(level(
            format!("PII (28), tuned: {} rad", crate::plot::sci(p.tuned.rms_feedback_rad, 3)),
            p.tuned.rms_feedback_rad,
            longest(run),
        ));
    }
    Figure {
        title: format!("{}: RMS of the feedback action r \u{2212} r_{{ff}}", run.name),
        x_label: "iteration k".into(),
        y_label: "RMS of r \u{2212} r_{ff} (rad)".into(),
        log_y: pii.is_some(),
        series,
    }
}

/// Joint `joint` of `case` as two panels: above, the reference `q̂(t)` (dashed, over the data)
/// and the measured `q(t)` of the first and last trials; below, their errors `q̂(t) − q(t)` in
/// mrad, where the learning shows.
pub fn tracking_figure(run: &RunResult, case: &CaseResult, joint: usize) -> Option<Vec<Figure>> {
    let len = case.last_trial.logs.first().map_or(0, |l| l.len());
    if len == 0 {
        return None;
    }
    let t = run.t_s[..len].to_vec();
    let reference = &case.references[joint].value[..len];
    let mut positions = Vec::new();
    let mut errors = Vec::new();
    for trace in [&case.first_trial, &case.last_trial] {
        if let Some(log) = trace.logs.get(joint) {
            let label = format!("trial {}", trace.iteration);
            positions.push(Series::new(format!("q, {label}"), t.clone(), log.q.clone()));
            let e_mrad = reference.iter().zip(&log.q).map(|(r, q)| 1e3 * (r - q)).collect();
            errors.push(Series::new(format!("q\u{302} \u{2212} q, {label}"), t.clone(), e_mrad));
        }
    }
    positions.push(Series::reference("q\u{302} (reference)", t, reference.to_vec()));
    Some(vec![
        Figure {
            title: format!("{}: {}: joint {joint}, q(t) against q\u{302}(t)", run.name, case.name),
            x_label: "t (s)".into(),
            y_label: format!("q_{{{joint}}} (rad)"),
            log_y: false,
            series: positions,
        },
        Figure {
            title: String::new(),
            x_label: "t (s)".into(),
            y_label: "error (mrad)".into(),
            log_y: false,
            series: errors,
        },
    ])
}

/// `d_i(t)` of every joint of `case` (the paper's Figure 6 for Experiment 2).
pub fn stiffness_figure(run: &RunResult, case: &CaseResult) -> Option<Figure> {
    let len = case.stiffness.first().map_or(0, Vec::len).min(run.t_s.len());
    // A constant d (every case of Experiments 1 and 3) is a number, said in the summary: no plot.
    let constant = case.stiffness.iter().all(|d| d[..len.min(d.len())].windows(2).all(|w| w[0] == w[1]));
    if len == 0 || constant {
        return None;
    }
    let t = run.t_s[..len].to_vec();
    Some(Figure {
        title: format!("{}: {}: stiffness inputs d_{{i}}(t)", run.name, case.name),
        x_label: "t (s)".into(),
        y_label: "d (rad)".into(),
        log_y: false,
        series: case
            .stiffness
            .iter()
            .enumerate()
            .map(|(i, d)| Series::new(format!("d_{{{i}}}"), t.clone(), d[..len].to_vec()))
            .collect(),
    })
}

/// E(k) of each joint of `case` and of all joints together, log axis (a Delta robot's run).
pub fn e_per_joint_figure(run: &RunResult, case: &CaseResult) -> Option<Figure> {
    if case.e_per_joint.iter().all(Vec::is_empty) {
        return None;
    }
    let mut series: Vec<Series> =
        case.e_per_joint.iter().enumerate().map(|(i, e)| per_iteration(e, &format!("joint {i}"))).collect();
    series.push(per_iteration(&case.e, "all joints (eq. 26)"));
    Some(Figure {
        title: format!("{}: {}: tracking error E(k) per joint", run.name, case.name),
        x_label: "iteration k".into(),
        y_label: "E (rad)".into(),
        log_y: true,
        series,
    })
}

/// When an obstacle stops being touched, for a legend.
fn cleared_note(cleared: Option<usize>, iterations: usize) -> String {
    match cleared {
        Some(1) => "never touched".into(),
        Some(k) => format!("cleared from k = {k}"),
        None if iterations == 0 => "no trials".into(),
        None => "touched in the last iteration".into(),
    }
}

/// Peak contact force per iteration of `case` with each obstacle of the robot's scene (its
/// legend entry saying from which iteration it is cleared) and with any of them; `None` without
/// obstacles. A diverged trial breaks the lines.
pub fn contact_force_figure(run: &RunResult, case: &CaseResult) -> Option<Figure> {
    let report = case.obstacles.as_ref()?;
    if report.names.is_empty() {
        return None;
    }
    let iterations = report.peak_force_n.len();
    let mut series: Vec<Series> = report
        .names
        .iter()
        .zip(&report.peak_force_per_obstacle_n)
        .zip(&report.cleared_from_iteration)
        .map(|((name, f), c)| per_iteration(f, &format!("{name} ({})", cleared_note(*c, iterations))))
        .collect();
    let all_cleared = report.cleared_from_iteration.iter().try_fold(1, |m, c| c.map(|k| m.max(k)));
    series.push(per_iteration(
        &report.peak_force_n,
        &format!("any obstacle ({})", cleared_note(all_cleared, iterations)),
    ));
    Some(Figure {
        title: format!("{}: {}: peak contact force per iteration", run.name, case.name),
        x_label: "iteration k".into(),
        y_label: "peak contact force (N)".into(),
        log_y: false,
        series,
    })
}

/// The platform path of `trace` (forward kinematics of its true joint angles; NaN where a trial
/// has no sample or the kinematics fail).
pub fn true_platform_path(scene: &DeltaScene, trace: &TrialTrace, len: usize) -> Vec<[f64; 3]> {
    (0..len)
        .map(|j| {
            let q = [0, 1, 2].map(|i| trace.q_true.get(i).and_then(|q| q.get(j)).copied().unwrap_or(f64::NAN));
            scene.geometry.forward_any(q).unwrap_or([f64::NAN; 3])
        })
        .collect()
}

/// `case`'s paths among the scene's obstacles: the demonstration (points), the planned path, the
/// first and the last iteration's true paths; drawn as the tool centre's, the obstacles grown by
/// the tool radius ([`crate::paths`]).
pub fn platform_path_scene<'a>(run: &RunResult, scene: &'a DeltaScene, case: &CaseResult) -> PathScene<'a> {
    let len = run.t_s.len();
    let mut traces = Vec::new();
    if let Some((_, p)) = &scene.demonstration {
        traces.push(PathTrace { label: "demonstration".into(), p_m: p.clone(), style: PathStyle::Points });
    }
    if !scene.planned_p_m.is_empty() {
        traces.push(PathTrace { label: "planned".into(), p_m: scene.planned_p_m.clone(), style: PathStyle::Line });
    }
    for trace in [&case.first_trial, &case.last_trial] {
        if trace.q_true.first().is_some_and(|q| !q.is_empty()) {
            traces.push(PathTrace {
                label: format!("iteration {} (true)", trace.iteration),
                p_m: true_platform_path(scene, trace, len),
                style: PathStyle::Line,
            });
        }
    }
    PathScene {
        title: format!("{}: {}: paths among the obstacles", run.name, case.name),
        traces,
        obstacles: &scene.obstacles,
        tool: Some(ToolSphere { offset_m: scene.tool_offset_m, radius_m: scene.tool_radius_m }),
    }
}

/// Contact force under every controller of the impact phase, trial and hold on one time axis,
/// from 0.2 s before the reference reaches the bar (the paper's Figure 5). `controllers` filters
/// by name (`None`: all).
pub fn impact_figure(run: &RunResult, controllers: Option<&dyn Fn(&str) -> bool>) -> Option<Figure> {
    if run.impact.is_empty() {
        return None;
    }
    let dt = if run.t_s.len() > 1 { run.t_s[1] - run.t_s[0] } else { 1e-3 };
    let from = run.impact.iter().map(|i| i.window_start_s).fold(f64::INFINITY, f64::min) - 0.2;
    let j0 = (from.max(0.0) / dt) as usize;
    let series = run
        .impact
        .iter()
        .filter(|i| controllers.is_none_or(|keep| keep(&i.controller)))
        .map(|i| {
            Series::new(
                i.controller.clone(),
                (j0..i.force_n.len()).map(|j| j as f64 * dt).collect(),
                i.force_n.get(j0..).unwrap_or(&[]).to_vec(),
            )
        })
        .collect();
    Some(Figure {
        title: format!("{}: contact force against the bar, trial then hold", run.name),
        x_label: "t (s)".into(),
        y_label: "normal force (N)".into(),
        log_y: false,
        series,
    })
}

/// The runs `pliant figures` makes its figures from.
#[derive(Debug)]
pub struct PaperRuns<'a> {
    /// Experiment 1 (with its impact phase and PII).
    pub exp1: &'a RunResult,
    /// Experiment 2's chains, in order of joints.
    pub exp2: &'a [RunResult],
    /// Experiment 3.
    pub exp3: &'a RunResult,
}

/// Renders the paper's figures into `dir`, each as PNG (300 dpi), SVG and PDF one paper column
/// wide; returns the file names written. Each file is written atomically.
pub fn paper_figures(runs: &PaperRuns<'_>, dir: &Path) -> Result<Vec<String>, ReportError> {
    let mut written = Vec::new();
    let mut put = |mut figs: Vec<Figure>, title: &str, stem: &str| -> Result<(), ReportError> {
        if let Some(first) = figs.first_mut() {
            first.title = title.into();
        }
        written.extend(render_panels(&figs, dir, stem, &[Format::Png, Format::Svg, Format::Pdf])?);
        Ok(())
    };
    let e1 = runs.exp1;
    put(vec![error_figure(e1, true)], "Experiment 1 (paper Fig. 3): E(k) per R, tuned PII as a line", "fig3_exp1_E")?;
    put(
        vec![rms_figure(e1, true)],
        "Experiment 1 (paper Fig. 4): RMS of the feedback action per iteration",
        "fig4_exp1_rms_feedback",
    )?;
    let paper_set = |name: &str| name.starts_with("learned") || name == "PII (28), tuned";
    if let Some(fig) = impact_figure(e1, Some(&paper_set)) {
        put(
            vec![fig],
            "Experiment 1 (paper Fig. 5): contact force at the bar, trial then 1 s hold",
            "fig5_exp1_impact_force",
        )?;
    }
    if !runs.exp2.is_empty() {
        let series = runs
            .exp2
            .iter()
            .flat_map(|r| r.cases.iter().map(move |c| per_iteration(&c.e, &format!("{} ({})", r.name, c.name))))
            .collect();
        put(
            vec![Figure {
                title: String::new(),
                x_label: "iteration k".into(),
                y_label: "E (rad)".into(),
                log_y: true,
                series,
            }],
            "Experiment 2: E(k) of the 1-, 2- and 3-joint chains, R = 3",
            "exp2_E",
        )?;
        if let Some(last) = runs.exp2.last() {
            if let Some(fig) = last.cases.first().and_then(|c| stiffness_figure(last, c)) {
                put(
                    vec![fig],
                    &format!("Experiment 2 (paper Fig. 6): {}, stiffness inputs d_{{i}}(t)", last.name),
                    "fig6_exp2_stiffness",
                )?;
            }
        }
    }
    let e3 = runs.exp3;
    put(vec![error_figure(e3, false)], "Experiment 3: E(k) per constant d, R = 1", "exp3_E")?;
    for case in &e3.cases {
        if let Some(panels) = tracking_figure(e3, case, 0) {
            let title = format!("Experiment 3, {}: q\u{302}(t) and q(t), first and last trial", case.name);
            put(panels, &title, &format!("exp3_tracking_{}", slug(&case.name)))?;
        }
    }
    Ok(written)
}
