//! One 1 ms simulated step (RK4, 1 substep, qbmove joints, gravity) for chains of 1 to 6 links.
//! Compare with MuJoCo's RK4 step of a 3-hinge chain: `python3 shared/sim/benches/mujoco_chain.py`.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use pliant_model::{QbmoveSpring, SpringModel};
use pliant_sim::{build_plant, ChainParams, Integration, JointParams, LinkParams};
use std::hint::black_box;

fn chain(n: usize) -> ChainParams {
    ChainParams {
        links: (0..n)
            .map(|_| LinkParams { length_m: 0.09, mass_kg: 0.2, com_m: 0.045, inertia_kg_m2: 1.35e-4 })
            .collect(),
        joints: (0..n)
            .map(|_| JointParams {
                spring: SpringModel::Qbmove(QbmoveSpring::default()),
                damping_nms_per_rad: 0.01,
                coulomb_nm: 0.01,
                coulomb_smoothing_rad_per_s: 0.01,
                armature_kg_m2: 1e-4,
                parallel_spring: None,
            })
            .collect(),
        gravity_m_per_s2: 9.81,
        base_angle_rad: 0.0,
    }
}

fn step(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim_step_1ms");
    for n in 1..=6 {
        let mut plant = build_plant(&chain(n), 1e-3, Integration::fixed(1)).expect("plant");
        let q0: Vec<f64> = (0..n).map(|i| if i % 2 == 0 { 0.26 } else { -0.26 }).collect();
        plant.reset(&q0).expect("reset");
        let d = vec![0.2; n];
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            let mut j = 0u64;
            b.iter(|| {
                j += 1;
                if j.is_multiple_of(20_000) {
                    plant.reset(&q0).expect("reset");
                }
                plant.step(black_box(&q0), black_box(&d)).expect("step");
            })
        });
    }
    group.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
