//! The PII baseline's tuning procedure (docs/method.md, "PII tuning") on Experiment 1, with a factor it
//! can meet: the tuned gains meet the stated tracking factor, and they are the smallest scale
//! that does (every smaller scale tried fails, the nearest within the bisection's precision).

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use pliant_experiment::config::PiiPlan;
use pliant_experiment::{load, run, Quiet};
use std::path::Path;

#[test]
fn tuned_pii_meets_its_tracking_factor_with_the_smallest_scale() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/exp1.toml");
    let mut e = load(&path).unwrap();
    e.stop.max_iterations = 30;
    e.cases.truncate(1);
    let impact = e.impact.as_mut().unwrap();
    impact.pii = Some(PiiPlan { tracking_factor: 10.0, paper_gains: false });
    let result = run(&e, &Quiet).unwrap();
    let p = result.pii.as_ref().unwrap();
    assert!(p.met, "{p:?}");
    let best = result.cases[0].e[result.cases[0].best_iteration - 1];
    assert!((p.target_e_rad - 10.0 * best).abs() < 1e-15);
    assert!(p.tuned.e_rad <= p.target_e_rad, "{} > {}", p.tuned.e_rad, p.target_e_rad);
    let s = p.tuned.scale;
    assert_eq!(p.tuned.gains.kp, 2.0 * s);
    assert_eq!(p.tuned.gains.kii, 0.3 * s);
    let below: Vec<&(f64, f64)> = p.sweep.iter().filter(|(x, _)| *x < s).collect();
    assert!(below.iter().all(|(_, err)| *err > p.target_e_rad), "a smaller scale met the target: {below:?}");
    let nearest = below.iter().map(|(x, _)| *x).fold(0.0, f64::max);
    assert!((s / nearest).ln() < 1e-3, "nearest failing scale {nearest} vs tuned {s}");
    // The impact ran with the tuned gains.
    assert!(result.impact.iter().any(|i| i.controller == "PII (28), tuned"));
    assert!(!result.impact.iter().any(|i| i.controller == "PII (28), paper gains"));
}
