//! The figures of a Delta robot's plan (`pliant plan`), from a plain [`PlanFigureInput`] the
//! caller fills from its plan (so this crate needs no planner types):
//!
//! ```text
//! plan_path.{png,svg}     demonstrated (points) and planned (line) paths, top and side views,
//!                         with the obstacles (and, given a tool, the tool centre's path and the
//!                         obstacles grown by its radius, dashed)
//! plan_joints.{png,svg}   three stacked panels over t: qhat_i(t), qhat'_i(t) and d_i(t) per joint
//! ```

use std::path::Path;

use pliant_sim::Obstacle;

use crate::paths::{render_paths, PathScene, PathStyle, PathTrace, ToolSphere};
use crate::plot::{render_panels, Format};
use crate::{Figure, ReportError, Series};

/// What the plan's figures are drawn from. Every per-joint list holds one `Vec` per joint, each
/// as long as `t_s`.
#[derive(Debug, Clone, Copy)]
pub struct PlanFigureInput<'a> {
    /// The demonstration's sample times (s) and platform centre positions (m, base frame).
    pub demo_t_s: &'a [f64],
    pub demo_p_m: &'a [[f64; 3]],
    /// The plan's sample times (s) and planned platform centre positions (m, forward kinematics
    /// of the planned joints).
    pub t_s: &'a [f64],
    pub planned_p_m: &'a [[f64; 3]],
    /// The joint references `qhat_i(t)`, rad.
    pub q_rad: &'a [Vec<f64>],
    /// Their rates `qhat'_i(t)`, rad/s.
    pub qd_rad_per_s: &'a [Vec<f64>],
    /// The stiffness inputs `d_i(t)`, rad.
    pub d_rad: &'a [Vec<f64>],
    /// The robot's obstacles, drawn when given.
    pub obstacles: Option<&'a [Obstacle]>,
    /// The tool: with it the paths are the tool centre's and the obstacles are also drawn grown
    /// by its radius.
    pub tool: Option<ToolSphere>,
}

fn per_joint(t: &[f64], values: &[Vec<f64>], name: &str) -> Vec<Series> {
    values
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let n = v.len().min(t.len());
            Series::new(format!("{name}_{{{i}}}"), t[..n].to_vec(), v[..n].to_vec())
        })
        .collect()
}

/// Writes `plan_path.{png,svg}` and `plan_joints.{png,svg}` into `dir` (created if needed), each
/// atomically; returns the file names written.
///
/// Errors: no finite point on either path, a joint list with no plottable value, or the
/// plotting library failing.
pub fn plan_figures(plan: &PlanFigureInput<'_>, dir: &Path) -> Result<Vec<String>, ReportError> {
    let demo: Vec<[f64; 3]> = plan.demo_p_m.to_vec();
    let scene = PathScene {
        title: format!(
            "Plan: demonstrated ({} samples over {:.2} s) and planned ({} samples) paths",
            plan.demo_p_m.len(),
            plan.demo_t_s.last().copied().unwrap_or(0.0) - plan.demo_t_s.first().copied().unwrap_or(0.0),
            plan.planned_p_m.len()
        ),
        traces: vec![
            PathTrace { label: "demonstration".into(), p_m: demo, style: PathStyle::Points },
            PathTrace { label: "planned".into(), p_m: plan.planned_p_m.to_vec(), style: PathStyle::Line },
        ],
        obstacles: plan.obstacles.unwrap_or(&[]),
        tool: plan.tool,
    };
    render_paths(&scene, dir, "plan_path")?;
    let panel = |title: &str, y_label: &str, values: &[Vec<f64>], name: &str| Figure {
        title: title.into(),
        x_label: "t (s)".into(),
        y_label: y_label.into(),
        log_y: false,
        series: per_joint(plan.t_s, values, name),
    };
    let joints = [
        panel("Plan: joint references q\u{302}_{i}(t)", "q\u{302} (rad)", plan.q_rad, "q\u{302}"),
        panel(
            "Plan: joint reference rates q\u{302}\u{2032}_{i}(t)",
            "q\u{302}\u{2032} (rad/s)",
            plan.qd_rad_per_s,
            "q\u{302}\u{2032}",
        ),
        panel("Plan: stiffness inputs d_{i}(t)", "d (rad)", plan.d_rad, "d"),
    ];
    render_panels(&joints, dir, "plan_joints", &[Format::Png, Format::Svg])?;
    Ok(["plan_path.png", "plan_path.svg", "plan_joints.png", "plan_joints.svg"].map(String::from).to_vec())
}
