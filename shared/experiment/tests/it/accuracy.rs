//! The simulator's accuracy as docs/simulator.md ("Accuracy") states it: for every shipped config, friction on, the
//! default integration (1 substep at least, more where the stability bound asks) stays within
//! `TOLERANCE_RAD` of a converged reference over the whole trial, not only at its end.
//!
//! Inputs: each config's initial feedforward `r^0` (11) from the simulator's own joint model and
//! its first case's `d(t)`, replayed open loop through `pliant simulate`'s code path (deflection
//! limiter on). The robot file `configs/robots/chain3.toml` gets Experiment 2's 3-joint inputs.
//! The reference is the same model at 256 fixed substeps, itself checked against 128.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use pliant_experiment::replay::{load_robot, replay, Inputs, Limiter, Robot};
use pliant_experiment::{load, TrialBench};
use pliant_model::{Actuator, SensorConfig};
use pliant_sim::Integration;
use std::path::{Path, PathBuf};

/// Largest position error over the trial, rad (docs/simulator.md, "Accuracy", gives the measured
/// errors per config: at most 4.0e-8 rad).
const TOLERANCE_RAD: f64 = 1e-7;

fn configs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

/// `r^0` and `d` of a config's first case as replay inputs (one row per control tick, plus the
/// closing row), and the start pose `qhat(0)` the trials start from.
fn inputs_of(config: &Path) -> (Inputs, Vec<f64>) {
    let e = load(config).unwrap();
    let bench = TrialBench::new(&e).unwrap();
    let n = e.dof();
    let mut inputs = Inputs { t_s: Vec::new(), r: Vec::new(), d: Vec::new() };
    for j in 0..e.grid.len {
        inputs.t_s.push(e.grid.time(j));
        inputs.r.push((0..n).map(|i| bench.gains()[i].r0[j]).collect());
        inputs.d.push((0..n).map(|i| bench.stiffness()[i][j]).collect());
    }
    let last = e.grid.len - 1;
    inputs.t_s.push(e.grid.time(last) + e.grid.dt_s);
    inputs.r.push(inputs.r[last].clone());
    inputs.d.push(inputs.d[last].clone());
    (inputs, e.q0())
}

/// Positions per row (`q_0..q_{N-1}`) of a replay.
fn positions(robot: &Robot, inputs: &Inputs) -> Vec<Vec<f64>> {
    let n = robot.robot.dof();
    let csv = replay(robot, inputs, Limiter::On).unwrap();
    csv.lines().skip(1).map(|l| l.split(',').skip(1).take(n).map(|v| v.parse().unwrap()).collect()).collect()
}

fn max_error(a: &[Vec<f64>], b: &[Vec<f64>]) -> (f64, usize) {
    let mut worst = (0.0_f64, 0);
    for (row, (x, y)) in a.iter().zip(b).enumerate() {
        for (p, q) in x.iter().zip(y) {
            let e = (p - q).abs();
            if e > worst.0 {
                worst = (e, row);
            }
        }
    }
    worst
}

fn check(robot_file: &Path, (inputs, q0): &(Inputs, Vec<f64>)) {
    let robot = Robot { initial_q: q0.clone(), ..load_robot(robot_file).unwrap() };
    assert!(
        robot.robot.joints().iter().any(|j| j.coulomb_nm > 0.0),
        "{}: the accuracy check is meant with friction on",
        robot_file.display()
    );
    let with = |integration: Integration| positions(&Robot { integration, ..robot.clone() }, inputs);
    let shipped = with(robot.integration);
    let fine = with(Integration::fixed(256));
    let finer = with(Integration::fixed(128));
    let (converged, _) = max_error(&fine, &finer);
    assert!(
        converged < 0.1 * TOLERANCE_RAD,
        "{}: the reference itself moves by {converged:e} rad",
        robot_file.display()
    );
    let (err, row) = max_error(&shipped, &fine);
    let fixed_one = max_error(&with(Integration::fixed(1)), &fine).0;
    let mut robot_sim =
        pliant_sim::build_actuator(&robot.robot, robot.period_s, robot.integration, &SensorConfig::ideal()).unwrap();
    robot_sim.prepare(&robot.initial_q, 0).unwrap();
    for row in 0..inputs.t_s.len() - 1 {
        robot_sim.command(&inputs.r[row], &inputs.d[row]).unwrap();
        robot_sim.advance().unwrap();
    }
    let mean_substeps = robot_sim.inner().plant().substeps_since_reset() as f64 / (inputs.t_s.len() - 1) as f64;
    eprintln!(
        "{}: max |q - q_ref| = {err:.2e} rad at t = {:.3} s, {mean_substeps:.2} substeps per period \
         (1 fixed substep: {fixed_one:.2e} rad)",
        robot_file.display(),
        row as f64 * robot.period_s
    );
    assert!(err < TOLERANCE_RAD, "{}: {err:e} rad at row {row}", robot_file.display());
}

#[test]
fn every_shipped_experiment_config_is_accurate_over_its_whole_trial() {
    let mut checked = 0;
    for entry in std::fs::read_dir(configs_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|x| x == "toml") {
            check(&path, &inputs_of(&path));
            checked += 1;
        }
    }
    assert!(checked >= 6, "found only {checked} configs");
}

#[test]
fn the_shipped_robot_file_is_accurate_over_a_whole_trial() {
    let inputs = inputs_of(&configs_dir().join("exp2-3dof.toml"));
    check(&configs_dir().join("robots/chain3.toml"), &inputs);
}
