//! `pliant plan`: a demonstration (a CSV path or a recorded take) planned into joint references
//! and stiffness profiles, written with their metadata and figures.

use anyhow::{Context, Result};
use std::path::Path;

/// A robot file's `[delta]` table (the fields of `pliant_model::delta::DeltaGeometry`).
pub(crate) fn load_delta(path: Option<&Path>) -> Result<pliant_model::delta::DeltaGeometry> {
    let Some(path) = path else { return Ok(pliant_model::delta::DeltaGeometry::qb_delta()) };
    Ok(pliant_experiment::config::load_delta_geometry(path)?)
}

/// A take's trimmed platform path as a demonstration, and the take's own geometry (see `pliant
/// plan --help`).
fn take_demonstration(
    path: &Path,
    recover: bool,
) -> Result<(pliant_planner::Demonstration, pliant_model::delta::DeltaGeometry, String)> {
    use pliant_report::take::{read_take, Segment, MIN_TAKE_ROWS};
    let take = read_take(path, recover)?;
    let bad = |why: String| anyhow::anyhow!("take `{}`: {why}", path.display());
    if take.meta.robot_kind != "delta" {
        return Err(bad(format!(
            "recorded on a {} robot ({}): the planner plans Delta robots' platform paths",
            take.meta.robot_kind, take.meta.robot_file
        )));
    }
    let geometry: pliant_model::delta::DeltaGeometry = serde_json::from_value(take.meta.geometry.clone())
        .map_err(|e| bad(format!("its metadata's `geometry` is not a Delta geometry: {e}")))?;
    let range = take.trimmed();
    if range.len() < MIN_TAKE_ROWS {
        return Err(bad(format!(
            "{} samples of motion (after trimming the idle ends at {} rad/s): at least {MIN_TAKE_ROWS} are needed",
            range.len(),
            take.meta.settings.velocity_threshold_rad_per_s
        )));
    }
    let rows = &take.rows[range.clone()];
    let poses = &take.pose_m[range];
    // A whole take has a row for every tick of its motion: a gap in `seq` is a sample lost (a
    // joint's state that never reached the recorder), and a plan over it would interpolate what
    // the hand did.
    let gaps: Vec<(u64, f64)> =
        rows.windows(2).filter(|w| w[1].seq > w[0].seq + 1).map(|w| (w[1].seq - w[0].seq - 1, w[0].t_s)).collect();
    if !gaps.is_empty() {
        let lost: u64 = gaps.iter().map(|g| g.0).sum();
        let (longest, at) = gaps.iter().copied().fold((0, 0.0), |a, g| if g.0 > a.0 { g } else { a });
        return Err(bad(format!(
            "{lost} samples of its motion are missing ({} in `seq`, the longest {longest} ticks after t = {at:.3} s): \
             states were lost on the way to the recorder; record the take again",
            if gaps.len() == 1 { "1 gap".to_string() } else { format!("{} gaps", gaps.len()) }
        )));
    }
    if let Some((row, _)) = rows.iter().zip(poses).find(|(_, p)| p.iter().any(|v| !v.is_finite())) {
        return Err(bad(format!("no platform pose at t = {} s (forward kinematics failed when recording)", row.t_s)));
    }
    let t0 = rows[0].t_s;
    let labels = rows
        .iter()
        .map(|r| match take.segment_at(r.t_s) {
            Some(Segment::Stiff) => pliant_planner::SegmentLabel::Stiff,
            _ => pliant_planner::SegmentLabel::Soft,
        })
        .collect();
    let demo =
        pliant_planner::Demonstration::new(rows.iter().map(|r| r.t_s - t0).collect(), poses.to_vec(), Some(labels))
            .map_err(|e| bad(e.to_string()))?;
    Ok((demo, geometry, take.meta.robot_file.clone()))
}

/// `pliant plan`: plans `demo_path` on the robot of `config`, `robot` or the take, into `out`.
pub(crate) fn plan(
    demo_path: &Path,
    robot: Option<&Path>,
    config: Option<&Path>,
    out: &Path,
    recover: bool,
) -> Result<()> {
    let is_take =
        demo_path.extension().is_some_and(|e| e == "mcap") || demo_path.to_string_lossy().contains(".mcap.partial-");
    let (demo, take_robot) = if is_take {
        let (demo, geometry, robot_file) = take_demonstration(demo_path, recover)?;
        (demo, Some((geometry, robot_file)))
    } else {
        (pliant_planner::Demonstration::read_csv(demo_path)?, None)
    };
    let (geometry, settings, scene, robot_file) = match config {
        Some(config) => {
            let e = pliant_experiment::load(config)?;
            let Some(delta) = e.robot.delta() else {
                anyhow::bail!("{}: not a Delta robot's config (`[robot] kind = \"delta\"`)", config.display());
            };
            let mut settings = e.task_plan.as_ref().and_then(|p| p.settings.clone()).unwrap_or_default();
            settings.trajectory.control_period_s = e.grid.dt_s;
            let tool = pliant_report::ToolSphere { offset_m: delta.tool_offset_m, radius_m: delta.tool_radius_m };
            (delta.geometry, settings, Some((delta.obstacles.clone(), tool)), config.display().to_string())
        }
        None => match (robot, &take_robot) {
            (None, Some((g, file))) => {
                (*g, pliant_planner::PlanSettings::default(), None, format!("{file} (the take's)"))
            }
            _ => (
                load_delta(robot)?,
                pliant_planner::PlanSettings::default(),
                None,
                robot.map_or_else(|| "configs/robots/qbdelta.toml (built in)".into(), |r| r.display().to_string()),
            ),
        },
    };
    if let Some((recorded, file)) = &take_robot {
        if *recorded != geometry {
            anyhow::bail!(
                "take `{}` was recorded on another robot: {file} has geometry {}, but {robot_file} has {}",
                demo_path.display(),
                serde_json::to_string(recorded)?,
                serde_json::to_string(&geometry)?
            );
        }
    }
    // A folder of the user's is never written into (a marker says which folders are Pliant's).
    pliant_report::check_output_folder(out, "plan")?;
    let plan = pliant_planner::plan_demonstration(&demo, &geometry, &settings)
        .with_context(|| format!("planning {}", demo_path.display()))?;
    pliant_report::claim_output_folder(out, "plan", &demo_path.display().to_string(), &robot_file)?;
    let csv = out.join("plan.csv");
    plan.write(&csv, Some(&robot_file)).with_context(|| format!("writing {}", csv.display()))?;
    let t_s: Vec<f64> = (0..plan.joints.len()).map(|j| plan.joints.time(j)).collect();
    let figures = pliant_report::plan_figures(
        &pliant_report::PlanFigureInput {
            demo_t_s: demo.times(),
            demo_p_m: demo.positions(),
            t_s: &t_s,
            planned_p_m: &plan.p_m,
            q_rad: &plan.joints.q[..],
            qd_rad_per_s: &plan.joints.qd[..],
            d_rad: &plan.d_rad[..],
            obstacles: scene.as_ref().map(|(o, _)| o.as_slice()),
            tool: scene.as_ref().map(|(_, t)| *t),
        },
        out,
    )?;
    // With an experiment config, the config that learns this plan, beside it.
    let learn = match config {
        Some(config) => {
            let path = out.join(LEARN_CONFIG);
            let text = learn_config(config, out, plan.joints.len(), plan.joints.dt_s)?;
            pliant_report::write_file_atomic(&path, text.as_bytes())?;
            pliant_experiment::load(&path).with_context(|| {
                format!(
                    "the config written to learn the plan, {}, does not load (a bug: please report it)",
                    path.display()
                )
            })?;
            Some(path)
        }
        None => None,
    };
    let r = &plan.joints.report;
    if let Some(warning) = r.sparse_warning() {
        eprintln!("warning: {}: {warning}", demo_path.display());
    }
    let json = serde_json::json!({
        "plan": csv,
        "metadata": pliant_planner::plan::sidecar_path(&csv),
        "figures": figures,
        "samples": plan.joints.len(),
        "dt_s": plan.joints.dt_s,
        "gauss_newton_iterations": r.iterations,
        "residual_full_rate_rms_m": r.residual_full_rms_m,
        "residual_full_rate_max_m": r.residual_full_max_m,
        "peak_velocity_rad_per_s": r.peak_velocity_rad_per_s,
        "interpolated_targets": r.interpolated_targets,
        "time_s": r.total_time_s,
        "stiffness_source": plan.stiffness_source,
        "learn_config": learn,
    });
    println!("{json}");
    Ok(())
}

/// The config `pliant plan --config` writes beside the plan (`OUT/learn.toml`).
pub(crate) const LEARN_CONFIG: &str = "learn.toml";

/// `config`'s text made into the config that learns the plan written to `out/plan.csv`: its task
/// is the plan (`[task] plan = "plan.csv"`, the references, stiffness inputs and demonstration it
/// had removed), its trial the plan's whole length (`samples` at `dt_s`), its name
/// `<name>-plan`, and every relative path in it (the geometry, `warm_start`, `robot_state`)
/// rewritten relative to `out`, so the file learns the plan from wherever it is run. Comments and
/// layout of the rest are kept.
pub(crate) fn learn_config(config: &Path, out: &Path, samples: usize, dt_s: f64) -> Result<String> {
    let text = std::fs::read_to_string(config).with_context(|| format!("reading {}", config.display()))?;
    let mut doc: toml_edit::DocumentMut =
        text.parse().with_context(|| format!("{}: not TOML (it loaded a moment ago)", config.display()))?;
    // The config's own header describes that config, not this one.
    if let Some(mut key) = doc.as_table_mut().key_mut("name") {
        key.leaf_decor_mut().set_prefix("");
    }
    let config_dir = std::path::absolute(config)?.parent().map(Path::to_path_buf).unwrap_or_default();
    let out_dir = std::path::absolute(out)?;
    // A relative path of the config, as seen from `out`.
    let moved = |written: &str| -> String {
        let p = Path::new(written);
        if p.is_absolute() {
            return written.to_string();
        }
        let target = config_dir.join(p);
        // Relative where the two share a folder below the root (a plan inside the project),
        // absolute otherwise (`../../..` up to the root says nothing a reader can use).
        let shared = target.components().zip(out_dir.components()).take_while(|(a, b)| a == b).count();
        let path = match pathdiff::diff_paths(&target, &out_dir) {
            Some(relative) if shared > 1 => relative,
            _ => target,
        };
        path.to_string_lossy().into_owned()
    };

    let name = doc.get("name").and_then(|v| v.as_str()).unwrap_or("plan").to_string();
    let learn_name: String = format!("{name}-plan").chars().take(pliant_experiment::config::MAX_NAME_CHARS).collect();
    doc["name"] = toml_edit::value(learn_name);
    let duration_s = ((samples as f64 * dt_s) * 1e9).floor() / 1e9;
    doc["timing"]["duration_s"] = toml_edit::value(duration_s);
    if let Some(geometry) = doc.get("robot").and_then(|r| r.get("delta")).and_then(|d| d.get("geometry")) {
        if let Some(g) = geometry.as_str() {
            let g = moved(g);
            doc["robot"]["delta"]["geometry"] = toml_edit::value(g);
        }
    }
    if let Some(learning) = doc.get_mut("learning").and_then(|l| l.as_table_like_mut()) {
        for key in ["warm_start", "robot_state"] {
            let written = learning.get(key).and_then(|v| v.as_str()).map(str::to_string);
            match written {
                Some(w) if !(key == "warm_start" && w == "robot") => {
                    learning.insert(key, toml_edit::value(moved(&w)));
                }
                _ => {}
            }
        }
    }
    let task = doc
        .entry("task")
        .or_insert_with(|| toml_edit::Item::Table(toml_edit::Table::new()))
        .as_table_like_mut()
        .with_context(|| format!("{}: `task` is not a table", config.display()))?;
    for key in ["references", "stiffness", "demonstration", "planner"] {
        task.remove(key);
    }
    task.insert("plan", toml_edit::value("plan.csv"));

    let header = format!(
        "# Written by `pliant plan` from {}: learns the plan beside it (plan.csv, {samples} samples at {dt_s} s).\n\
         # Run it with `pliant run {}`. The rest is that config's, paths made relative to this folder.\n",
        config.display(),
        out.join(LEARN_CONFIG).display(),
    );
    Ok(format!("{header}{}", doc))
}
