//! Gain design (initial guess, backward Riccati sweep, K_on, K_off) and the between-trials
//! learning update with its Q-filter, per joint, for trials of 2, 20 and 30 s at 1 kHz.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use pliant_control::gains::{design_joint, GainSettings};
use pliant_control::{next_table, JointModel, LearningSettings, TrialLog};
use pliant_model::{Grid, Profile, SpringModel};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let model = JointModel {
        inertia_kg_m2: 2.35e-3,
        damping_nms_per_rad: 0.01,
        holding_torque_nm: 0.05,
        spring: SpringModel::default(),
    };
    let settings = GainSettings { r: 1.0, ..Default::default() };
    let mut design = c.benchmark_group("gain_design");
    for duration in [2.0, 20.0, 30.0] {
        let grid = Grid::new(duration, 1e-3);
        let qhat =
            Profile::Cosine { amplitude: -0.785, omega_rad_per_s: 0.42, phase_rad: 0.0, offset: 0.785 }.sample(&grid);
        let d = vec![0.17; grid.len];
        design.bench_with_input(BenchmarkId::from_parameter(duration), &duration, |b, _| {
            b.iter(|| black_box(design_joint(0, &model, &qhat, &d, grid.dt_s, &settings).expect("design")))
        });
    }
    design.finish();
    let mut update = c.benchmark_group("learning_update");
    for duration in [2.0, 20.0, 30.0] {
        let grid = Grid::new(duration, 1e-3);
        let qhat =
            Profile::Cosine { amplitude: -0.785, omega_rad_per_s: 0.42, phase_rad: 0.0, offset: 0.785 }.sample(&grid);
        let d = vec![0.17; grid.len];
        let gains = design_joint(0, &model, &qhat, &d, grid.dt_s, &settings).expect("design");
        let log =
            TrialLog { q: qhat.value.iter().map(|v| v + 1e-3).collect(), qd: qhat.rate.clone(), r: gains.r0.clone() };
        let learning = LearningSettings::default();
        update.bench_with_input(BenchmarkId::from_parameter(duration), &duration, |b, _| {
            b.iter(|| {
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
                )
            })
        });
    }
    update.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
