//! A delta budget instead of an R, in either definition (docs/method.md, "The controller"): the R found
//! meets the budget in the definition asked for, and the summary says which one it used.

#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

use pliant_control::DeltaDefinition;
use pliant_experiment::config::RChoice;
use pliant_experiment::{load, run, Quiet};
use std::path::Path;

#[test]
fn a_budget_in_either_definition_is_met_in_that_definition() {
    // Experiment 3 at d = 0: gravity loads the spring, so the two definitions differ by 32%.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/exp3.toml");
    let mut e = load(&path).unwrap();
    e.stop.max_iterations = 1;
    e.cases.truncate(1);
    e.impact = None;
    let budget = 0.2;
    let mut found = Vec::new();
    for definition in [DeltaDefinition::Unloaded, DeltaDefinition::LoadedMax] {
        e.cases[0].r = RChoice::Budget { nm_per_rad: budget, definition };
        let result = run(&e, &Quiet).unwrap();
        let case = &result.cases[0];
        let b = case.delta_budget.unwrap();
        assert_eq!((b.nm_per_rad, b.definition), (budget, definition));
        let got = match definition {
            DeltaDefinition::Unloaded => case.delta_nm_per_rad,
            DeltaDefinition::LoadedMax => case.delta_loaded_max_nm_per_rad,
        };
        // Met, and tight: the bisection stops within 1e-6 in log R.
        assert!(got <= budget && got > 0.999 * budget, "{definition:?}: delta {got} for budget {budget}");
        found.push(case.r);
    }
    // The loaded worst case is the larger, so meeting it needs the softer controller.
    assert!(found[1] > found[0], "R for unloaded {} vs loaded_max {}", found[0], found[1]);
}
