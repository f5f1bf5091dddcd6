//! `pliant delta`: the Delta robot's forward and inverse kinematics and its workspace.

use anyhow::{Context, Result};

use crate::plan_cmd::load_delta;
use crate::DeltaCommand;

/// `pliant delta fk|ik|workspace`: prints the answer as JSON (the workspace also as a plot).
pub(crate) fn delta(command: DeltaCommand) -> Result<()> {
    let three = |what: &str, v: &[f64]| -> Result<[f64; 3]> {
        match v {
            [a, b, c] => Ok([*a, *b, *c]),
            _ => anyhow::bail!("--{what} takes 3 comma-separated numbers, got {}", v.len()),
        }
    };
    let json = match command {
        DeltaCommand::Fk { robot, q } => {
            let g = load_delta(robot.as_deref())?;
            let q = three("q", &q)?;
            let p = g.forward(q)?;
            let j = g.jacobian(q)?;
            serde_json::json!({ "q_rad": q, "p_m": p, "jacobian_m_per_rad": j })
        }
        DeltaCommand::Ik { robot, p } => {
            let g = load_delta(robot.as_deref())?;
            let p = three("p", &p)?;
            let q = g.inverse(p)?;
            serde_json::json!({ "p_m": p, "q_rad": q })
        }
        DeltaCommand::Workspace { robot, out, heights } => {
            let g = load_delta(robot.as_deref())?;
            let opts = pliant_model::delta::WorkspaceOptions::default();
            let heights = match heights {
                Some(h) => h,
                None => g.suggested_heights(4, &opts)?,
            };
            let ws = g.workspace(&heights, &opts)?;
            pliant_report::delta_workspace_figure(&ws, &out).with_context(|| format!("writing {}", out.display()))?;
            let slices: Vec<_> = ws
                .slices
                .iter()
                .map(|s| {
                    serde_json::json!({
                        "z_m": s.z_m,
                        "area_m2": s.grid_area_m2(),
                        "axis_reachable": s.axis_reachable(),
                        "boundary_points": s.boundary.len(),
                    })
                })
                .collect();
            serde_json::json!({ "plot": out, "slices": slices })
        }
    };
    println!("{json}");
    Ok(())
}
