//! `pliant bench`: speed figures measured in one run, as medians over repetitions (the machines
//! are shared and noisy: compare figures from the same run only).

use anyhow::{Context, Result};
use pliant_control::gains::{design_joint, GainSettings};
use pliant_control::{next_table, JointModel, LearningSettings, TrialLog};
use pliant_experiment::{load, Quiet, TrialBench};
use pliant_model::{Grid, Profile, SpringModel};
use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

/// Median wall time of `f` over `reps` runs, seconds.
fn median_s(reps: usize, mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn row(what: &str, value: String, target: &str) {
    println!("  {what:<58} {value:>14}   {target}");
}

pub fn run(configs: &Path, quick: bool) -> Result<()> {
    let reps = if quick { 3 } else { 11 };
    let cfg =
        |name: &str| load(&configs.join(name)).with_context(|| format!("loading {name} from {}", configs.display()));
    println!("pliant bench ({} repetitions per figure, medians)", reps);

    println!("simulator step (1 ms control period, RK4, 1 substep):");
    let mut step_3link_us = f64::NAN;
    for name in ["exp1.toml", "exp2-3dof.toml"] {
        let e = cfg(name)?;
        let n = e.dof();
        let q0: Vec<f64> = e.q0();
        let d: Vec<f64> = e.cases[0].stiffness.iter().map(|p| p.value[0]).collect();
        let steps = if quick { 20_000 } else { 200_000 };
        // Median wall time per control period of `steps` periods of small sines about q0.
        let per_period = |plant: &mut Box<dyn pliant_sim::Plant>| {
            median_s(reps, || {
                plant.reset(&q0).expect("reset");
                for j in 0..steps {
                    let r: Vec<f64> =
                        (0..n).map(|i| q0[i] + 0.05 * ((j as f64) * 1e-3 * (i + 1) as f64).sin()).collect();
                    plant.step(black_box(&r), &d).expect("step");
                }
            }) / steps as f64
        };
        let per_step =
            per_period(&mut pliant_sim::build_plant(&e.robot, e.grid.dt_s, pliant_sim::Integration::fixed(1))?);
        if n == 3 {
            step_3link_us = per_step * 1e6;
        }
        row(
            &format!("{n}-link qbmove chain ({name})"),
            format!("{:.3} us/step", per_step * 1e6),
            if n == 3 { "target < 1.8 us (3x MuJoCo RK4)" } else { "" },
        );
        // The default integration: substeps from the stability bound, same inputs.
        let mut bounded = pliant_sim::build_plant(&e.robot, e.grid.dt_s, e.integration)?;
        let per_period = per_period(&mut bounded);
        let mean_substeps = bounded.substeps_since_reset() as f64 / steps as f64;
        row(
            &format!("{n}-link, default integration ({mean_substeps:.2} substeps/period)"),
            format!("{:.3} us/period", per_period * 1e6),
            "",
        );
    }
    if let Some(mujoco) = mujoco_us_per_step(quick) {
        row("MuJoCo RK4 3-hinge chain, same run (mujoco_chain.py)", format!("{mujoco:.3} us/step"), "");
        row("ratio MuJoCo / Pliant (3 links)", format!("{:.2}x", mujoco / step_3link_us), "target >= 3x");
    } else {
        row("MuJoCo comparison", "skipped".into(), "(python3 with `mujoco` not found)");
    }

    println!("one trial, in process (online law, sensors, plant):");
    for name in ["exp1.toml", "exp2-1dof.toml", "exp2-2dof.toml", "exp2-3dof.toml", "exp3.toml"] {
        let e = cfg(name)?;
        let b = TrialBench::new(&e)?;
        let t = median_s(reps, || {
            black_box(b.trial().expect("trial"));
        });
        row(&format!("{} ({} joints, {:.0} s)", e.name, e.dof(), e.grid.duration()), format!("{:.2} ms", t * 1e3), "");
    }

    println!("gain design and between-trials update, per joint:");
    let model = JointModel {
        inertia_kg_m2: 2.35e-3,
        damping_nms_per_rad: 0.01,
        holding_torque_nm: 0.05,
        spring: SpringModel::default(),
    };
    for duration in [2.0, 30.0] {
        let grid = Grid::new(duration, 1e-3);
        let qhat =
            Profile::Cosine { amplitude: -0.785, omega_rad_per_s: 0.42, phase_rad: 0.0, offset: 0.785 }.sample(&grid);
        let d = vec![0.17; grid.len];
        let settings = GainSettings { r: 1.0, ..Default::default() };
        let gains = design_joint(0, &model, &qhat, &d, grid.dt_s, &settings)?;
        let t_design = median_s(reps, || {
            black_box(design_joint(0, &model, &qhat, &d, grid.dt_s, &settings).expect("design"));
        });
        let log =
            TrialLog { q: qhat.value.iter().map(|v| v + 1e-3).collect(), qd: qhat.rate.clone(), r: gains.r0.clone() };
        let learning = LearningSettings::default();
        let t_update = median_s(reps, || {
            black_box(
                next_table(
                    &gains.r0,
                    &log,
                    &pliant_control::JointPlan { qhat: &qhat, gains: &gains, model: &model },
                    1.0,
                    &learning,
                    grid.dt_s,
                )
                .expect("update"),
            );
        });
        row(
            &format!("gain design (r0, Riccati sweep, K_on, K_off), {duration:.0} s trial"),
            format!("{:.3} ms", t_design * 1e3),
            "",
        );
        row(&format!("learning law + Q-filter, {duration:.0} s trial"), format!("{:.3} ms", t_update * 1e3), "");
        row(
            &format!("between-trials total (sweep + law + filter), {duration:.0} s"),
            format!("{:.3} ms", (t_design + t_update) * 1e3),
            if duration > 10.0 { "target < 20 ms per joint" } else { "" },
        );
    }

    println!("whole learning runs (identification, all cases, impact phase):");
    let run_reps = if quick { 1 } else { 3 };
    for (name, target) in [
        ("exp1.toml", "target < 1 s"),
        ("exp2-1dof.toml", ""),
        ("exp2-2dof.toml", ""),
        ("exp2-3dof.toml", "target < 15 s"),
        ("exp3.toml", ""),
    ] {
        let e = cfg(name)?;
        let t = median_s(run_reps, || {
            black_box(pliant_experiment::run(&e, &Quiet).expect("run"));
        });
        row(
            &format!("{} ({} cases x {} trials)", e.name, e.cases.len(), e.stop.max_iterations),
            format!("{t:.3} s"),
            target,
        );
    }
    // The price of the stability bound, same run: exp2-3dof with exactly 1 substep per period
    // (creeping friction, 2.5e-4 rad off along the trial; docs/simulator.md, "Accuracy").
    let mut e = cfg("exp2-3dof.toml")?;
    e.integration = pliant_sim::Integration::fixed(1);
    let t = median_s(run_reps, || {
        black_box(pliant_experiment::run(&e, &Quiet).expect("run"));
    });
    row("exp2-3dof with 1 fixed substep (no stability bound), for comparison", format!("{t:.3} s"), "");
    Ok(())
}

/// Runs `shared/sim/benches/mujoco_chain.py` if python3 has `mujoco`; its median us/step.
fn mujoco_us_per_step(quick: bool) -> Option<f64> {
    let script = ["shared/sim/benches/mujoco_chain.py", "../shared/sim/benches/mujoco_chain.py"]
        .into_iter()
        .map(Path::new)
        .find(|p| p.exists())?;
    let mut cmd = std::process::Command::new("python3");
    cmd.arg(script).arg("--json-only");
    if quick {
        cmd.args(["--reps", "3", "--steps", "20000"]);
    }
    let out = cmd.output().ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().rev().find(|l| l.trim_start().starts_with('{'))?;
    let v: serde_json::Value = serde_json::from_str(line).ok()?;
    v.get("us_per_step_median")?.as_f64()
}
