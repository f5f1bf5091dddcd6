//! The planner end to end on synthetic demonstrations inside the qbDelta's workspace.
#![allow(clippy::unwrap_used)]

use pliant_model::delta::DeltaGeometry;
use pliant_planner::plan::{read_plan_meta, read_plan_table, sidecar_path, PlanTable};
use pliant_planner::{
    plan_demonstration, plan_trajectory, Demonstration, PlanSettings, SegmentLabel, StiffnessSource, TrajectoryError,
    TrajectorySettings,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// The clean path: rest to rest in 5 s in the plane x = 0, y from -0.07 to 0.07 m along a quintic
/// smoothstep, z dipping between -0.14 and -0.16 m.
fn path(t: f64) -> [f64; 3] {
    let u = (t / 5.0).clamp(0.0, 1.0);
    let s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u);
    [0.0, -0.07 + 0.14 * s, -0.15 - 0.01 * (2.0 * std::f64::consts::PI * s).sin()]
}

fn clean_demo() -> Demonstration {
    let t: Vec<f64> = (0..=500).map(|i| i as f64 * 0.01).collect();
    let p = t.iter().map(|&t| path(t)).collect();
    Demonstration::new(t, p, None).unwrap()
}

fn noisy_demo(seed: u64) -> Demonstration {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 1e-3).unwrap();
    let mut t: Vec<f64> = vec![0.0];
    while *t.last().unwrap() < 5.0 {
        let next: f64 = t.last().unwrap() + rng.gen_range(0.002..0.015);
        t.push(next.min(5.0));
        if next >= 5.0 {
            break;
        }
    }
    let p = t
        .iter()
        .map(|&t| {
            let c = path(t);
            [c[0] + noise.sample(&mut rng), c[1] + noise.sample(&mut rng), c[2] + noise.sample(&mut rng)]
        })
        .collect();
    Demonstration::new(t, p, None).unwrap()
}

fn rms(v: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0);
    for x in v {
        s += x * x;
        n += 1;
    }
    (s / n as f64).sqrt()
}

#[test]
fn a_clean_path_is_followed_within_limits_with_consistent_derivatives() {
    let g = DeltaGeometry::qb_delta();
    let settings = TrajectorySettings::default();
    let plan = plan_trajectory(&clean_demo(), &g, &settings).unwrap();
    let r = &plan.report;
    eprintln!("{r:#?}");
    assert!(r.residual_full_max_m < 1e-4, "full-rate residual {} m", r.residual_full_max_m);
    assert!(r.residual_full_rms_m < 5e-5, "full-rate rms {} m", r.residual_full_rms_m);
    assert_eq!(plan.len(), 5001);
    assert!((plan.time(plan.len() - 1) - 5.0).abs() < 1e-9);
    let dt = plan.dt_s;
    for j in 0..3 {
        for i in 0..plan.len() {
            let q = plan.q[j][i];
            assert!(q >= g.q_min_rad && q <= g.q_max_rad, "joint {j} sample {i}: q = {q}");
            assert!(plan.qd[j][i].abs() <= settings.v_max_rad_per_s, "joint {j} sample {i}: qd = {}", plan.qd[j][i]);
        }
        // Central differences against the analytic derivatives (errors O(dt^2 q''')).
        for i in 1..plan.len() - 1 {
            let fd1 = (plan.q[j][i + 1] - plan.q[j][i - 1]) / (2.0 * dt);
            let fd2 = (plan.q[j][i + 1] - 2.0 * plan.q[j][i] + plan.q[j][i - 1]) / (dt * dt);
            assert!((fd1 - plan.qd[j][i]).abs() < 1e-5, "joint {j} sample {i}: qd {} vs {fd1}", plan.qd[j][i]);
            assert!((fd2 - plan.qdd[j][i]).abs() < 1e-2, "joint {j} sample {i}: qdd {} vs {fd2}", plan.qdd[j][i]);
        }
        // Rest to rest.
        for i in [0, plan.len() - 1] {
            assert!(plan.qd[j][i].abs() < 1e-9 && plan.qdd[j][i].abs() < 1e-6, "joint {j} end {i}");
        }
    }
}

#[test]
fn a_noisy_unevenly_sampled_path_becomes_smooth_and_close_to_the_clean_one() {
    let g = DeltaGeometry::qb_delta();
    let demo = noisy_demo(7);
    let plan = plan_trajectory(&demo, &g, &TrajectorySettings::default()).unwrap();
    let clean = plan_trajectory(&clean_demo(), &g, &TrajectorySettings::default()).unwrap();
    eprintln!("noisy: {:#?}", plan.report);
    let err = rms((0..plan.len()).map(|i| {
        let q = [plan.q[0][i], plan.q[1][i], plan.q[2][i]];
        let p = g.forward(q).unwrap();
        let c = path(plan.time(i));
        ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()
    }));
    eprintln!("rms distance to the clean path: {err} m");
    assert!(err < 1e-3, "rms distance to the clean path {err} m");
    let peak = |p: &pliant_planner::JointPlan| p.qdd.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
    let (noisy_peak, clean_peak) = (peak(&plan), peak(&clean));
    eprintln!("peak |qdd|: noisy {noisy_peak} rad/s^2, clean {clean_peak} rad/s^2");
    assert!(noisy_peak < 10.0, "peak |qdd| {noisy_peak} rad/s^2");
}

#[test]
fn gauss_newton_converges_on_one_solver() {
    let g = DeltaGeometry::qb_delta();
    let settings = TrajectorySettings::default();
    let plan = plan_trajectory(&clean_demo(), &g, &settings).unwrap();
    let r = &plan.report;
    assert_eq!(r.solver_constructions, 1);
    assert!(r.iterations >= 2 && r.iterations <= settings.max_iterations, "{} iterations", r.iterations);
    let last = *r.linearisation_error_m.last().unwrap();
    assert!(last < settings.linearisation_tol_m, "linearisation error {last} m");
    assert!(*r.step_rad.last().unwrap() < settings.step_tol_rad);
    assert_eq!(r.solve_time_s.len(), r.iterations);
    // With too few iterations allowed it reports the failure.
    let capped = TrajectorySettings { max_iterations: 1, ..settings };
    let e = plan_trajectory(&clean_demo(), &g, &capped).unwrap_err();
    assert!(matches!(e, TrajectoryError::NotConverged { iterations: 1, .. }), "{e}");
}

#[test]
fn an_unreachable_sample_is_named() {
    let g = DeltaGeometry::qb_delta();
    let clean = clean_demo();
    let mut p = clean.positions().to_vec();
    p[123] = [0.0, 0.0, -0.5];
    p[300] = [0.0, 0.0, -0.5];
    let demo = Demonstration::new(clean.times().to_vec(), p, None).unwrap();
    let e = plan_trajectory(&demo, &g, &TrajectorySettings::default()).unwrap_err();
    let text = e.to_string();
    assert!(matches!(e, TrajectoryError::Unreachable { sample: 123, .. }), "{text}");
    assert!(text.contains("sample 123") && text.contains("t = 1.23 s") && text.contains("arm 0"), "{text}");
    // Reachable by the arms but beyond a joint limit.
    let tight = DeltaGeometry { q_max_rad: 0.5, ..g };
    let e = plan_trajectory(&clean, &tight, &TrajectorySettings::default()).unwrap_err().to_string();
    assert!(e.contains("outside the limits") && e.contains("demonstration sample"), "{e}");
}

#[test]
fn the_velocity_limit_is_checked_on_the_plan_itself() {
    let g = DeltaGeometry::qb_delta();
    let plan = plan_trajectory(&clean_demo(), &g, &TrajectorySettings::default()).unwrap();
    let peak = plan.report.peak_velocity_rad_per_s;
    // The report's peak is the plan's: no control-rate sample exceeds it, and one comes close.
    for j in 0..3 {
        let sampled = plan.qd[j].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        assert!(
            sampled <= peak[j] * (1.0 + 1e-12) && sampled > peak[j] * (1.0 - 1e-3),
            "joint {j}: {sampled} vs {}",
            peak[j]
        );
    }
    let (joint, top) = (0..3).map(|j| (j, peak[j])).fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    // A limit just above the peak plans, and the plan is the unlimited one exactly.
    let above = TrajectorySettings { v_max_rad_per_s: top * 1.001, ..Default::default() };
    let limited = plan_trajectory(&clean_demo(), &g, &above).unwrap();
    assert_eq!(limited.q, plan.q);
    // Just below it is an error naming the joint, the time of the peak and the figure.
    let below = TrajectorySettings { v_max_rad_per_s: top * 0.999, ..Default::default() };
    let e = plan_trajectory(&clean_demo(), &g, &below).unwrap_err();
    let text = e.to_string();
    let TrajectoryError::Velocity { sample, t_s, joint: j, needed_rad_per_s, .. } = e else { panic!("{text}") };
    assert_eq!((j, needed_rad_per_s), (joint, top), "{text}");
    let at = ((t_s - plan.t0_s) / plan.dt_s).round() as usize;
    assert!((plan.qd[j][at].abs() - top).abs() < 1e-3 * top, "{text}");
    eprintln!("peak {top} rad/s on joint {joint} at {t_s} s (sample {sample}): {text}");
}

#[test]
fn the_plan_file_round_trips_and_bad_lines_are_rejected() {
    let g = DeltaGeometry::qb_delta();
    let clean = clean_demo();
    // Annotate: stiff, soft in the middle, stiff.
    let labels = clean
        .times()
        .iter()
        .map(|&t| if (1.5..3.5).contains(&t) { SegmentLabel::Soft } else { SegmentLabel::Stiff })
        .collect();
    let demo = Demonstration::new(clean.times().to_vec(), clean.positions().to_vec(), Some(labels)).unwrap();
    let plan = plan_demonstration(&demo, &g, &PlanSettings::default()).unwrap();
    assert_eq!(plan.stiffness_source, StiffnessSource::Annotations);
    let mid = plan.joints.len() / 2;
    assert_eq!(plan.d_rad[1][mid], 0.0);
    assert_eq!(plan.d_rad[2][0], 0.44);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("plan.csv");
    plan.write(&path, Some("configs/robots/qbdelta.toml")).unwrap();
    let back = read_plan_table(&path).unwrap();
    assert_eq!(back, plan.table());
    let meta = read_plan_meta(&sidecar_path(&path)).unwrap();
    assert_eq!(meta, plan.meta(&path, Some("configs/robots/qbdelta.toml")));
    // Nothing else left in the directory (the temporary files were renamed).
    let mut names: Vec<String> =
        std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    names.sort();
    assert_eq!(names, ["plan.csv", "plan.json"]);

    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let with = |k: usize, line: &str| {
        let mut l = lines.clone();
        l[k] = line;
        l.join("\n")
    };
    let bad = [
        (with(0, "# comment"), ":1:", "not the plan header"),
        (with(3, "0.1,2,3"), ":4:", "3 fields"),
        (with(5, &lines[5].replacen(',', ",x", 1)), ":6:", "is not a number"),
        (
            with(7, &{
                let mut f: Vec<&str> = lines[7].split(',').collect();
                f[2] = "inf";
                f.join(",")
            }),
            ":8:",
            "`q1_rad` = inf is not finite",
        ),
        (with(9, lines[8]), ":10:", "not later"),
    ];
    for (text, place, why) in bad {
        let e = PlanTable::parse_csv(&text, "plan.csv").unwrap_err().to_string();
        assert!(e.starts_with("plan.csv") && e.contains(place) && e.contains(why), "{e}");
    }
}

#[test]
fn a_sample_above_the_motor_plane_is_unreachable_not_a_fast_move() {
    // Issue 24: one sample held at (0, 0, 0.08) m, where each arm's equation has a root but no
    // pose exists, is named as unreachable, not planned (nor reported as a velocity).
    let clean = clean_demo();
    let mut p = clean.positions().to_vec();
    p[300] = [0.0, 0.0, 0.08];
    let demo = Demonstration::new(clean.times().to_vec(), p, None).unwrap();
    let text =
        plan_trajectory(&demo, &DeltaGeometry::qb_delta(), &TrajectorySettings::default()).unwrap_err().to_string();
    assert!(text.contains("demonstration sample 300") && text.contains("mm away"), "{text}");
}

#[test]
fn sparse_samples_are_counted_where_targets_fall_back_to_interpolation() {
    let g = DeltaGeometry::qb_delta();
    let dense = plan_trajectory(&clean_demo(), &g, &TrajectorySettings::default()).unwrap();
    assert_eq!((dense.report.interpolated_targets, dense.report.first_interpolated_t_s), (0, None));
    // Drop the samples between 2.0 and 2.1 s: the windows of +-20 ms around the targets there hold
    // fewer than 3 samples.
    let clean = clean_demo();
    let keep: Vec<usize> = (0..clean.len()).filter(|&i| !(2.0..2.1).contains(&clean.times()[i])).collect();
    let demo = Demonstration::new(
        keep.iter().map(|&i| clean.times()[i]).collect(),
        keep.iter().map(|&i| clean.positions()[i]).collect(),
        None,
    )
    .unwrap();
    let r = plan_trajectory(&demo, &g, &TrajectorySettings::default()).unwrap().report;
    assert!(r.interpolated_targets > 0, "{r:?}");
    let first = r.first_interpolated_t_s.unwrap();
    assert!((1.97..2.11).contains(&first), "{first}");
}
