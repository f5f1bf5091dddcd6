//! The workspace boundary behaving (issue 8, "Delta kinematics"): just inside solves, just outside
//! is an error naming the point and the arm, never a NaN; forward kinematics errors exactly where
//! the forearms cannot meet; along a ray from the axis the inverse kinematics goes from Ok to Err
//! once, and where it stops either an arm's reach ends (the Jacobian loses rank) or a joint limit
//! is hit.

#![allow(clippy::unwrap_used)]

use pliant_model::delta::{DeltaError, DeltaGeometry, WorkspaceOptions};

fn det3(m: &[[f64; 3]; 3]) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// A lower bound on the 2-norm condition number of `m`: `|m|_F |m^-1|_F / 3` (each Frobenius
/// norm is at most sqrt(3) times the largest singular value); infinite when `m` is singular.
fn condition_lower_bound(m: &[[f64; 3]; 3]) -> f64 {
    let det = det3(m);
    if det == 0.0 {
        return f64::INFINITY;
    }
    let (mut norm, mut inv_norm) = (0.0, 0.0);
    for r in 0..3 {
        for c in 0..3 {
            norm += m[r][c] * m[r][c];
            // Cofactor of (c, r) over the determinant: the inverse's (r, c) entry.
            let (r1, r2) = ((c + 1) % 3, (c + 2) % 3);
            let (c1, c2) = ((r + 1) % 3, (r + 2) % 3);
            let inv = (m[r1][c1] * m[r2][c2] - m[r1][c2] * m[r2][c1]) / det;
            inv_norm += inv * inv;
        }
    }
    (norm * inv_norm).sqrt() / 3.0
}

/// Heights through the middle of the qbDelta's workspace, m.
const HEIGHTS: [f64; 4] = [-0.08, -0.13, -0.18, -0.22];

fn options() -> WorkspaceOptions {
    WorkspaceOptions { directions: 24, grid_cells: 40, tolerance_m: 1e-9, section_rows: 20 }
}

#[test]
fn just_inside_solves_and_just_outside_names_the_point_and_the_arm() {
    let g = DeltaGeometry::qb_delta();
    let mut checked = 0;
    for z in HEIGHTS {
        let s = g.workspace_slice(z, &options()).unwrap();
        assert!(s.axis_reachable(), "z = {z}");
        for (b, &theta) in s.boundary.iter().zip(&s.directions_rad) {
            let rho = b[0].hypot(b[1]);
            let at = |r: f64| [r * theta.cos(), r * theta.sin(), z];
            let q = g.inverse(at(rho - 1e-6)).unwrap();
            assert!(q.iter().all(|v| v.is_finite() && *v >= g.q_min_rad && *v <= g.q_max_rad), "{q:?}");
            let outside = at(rho + 1e-6);
            match g.inverse(outside) {
                Err(e @ DeltaError::Unreachable { arm: Some(arm), .. }) => {
                    let text = e.to_string();
                    assert!(text.contains(&format!("{outside:?}")), "{text}");
                    assert!(text.contains(&format!("by arm {arm}")), "{text}");
                    assert!(!text.contains("NaN"), "{text}");
                }
                other => panic!("z = {z}, theta = {theta}: {outside:?} gives {other:?}"),
            }
            checked += 1;
        }
    }
    assert_eq!(checked, HEIGHTS.len() * 24);
}

#[test]
fn no_nan_anywhere_in_a_box_around_the_workspace() {
    let g = DeltaGeometry::qb_delta();
    let reach = g.max_horizontal_reach_m();
    let n = 24;
    let (mut ok, mut err) = (0, 0);
    for ix in -n..=n {
        for iy in -n..=n {
            for iz in -n..=n {
                let p = [reach * ix as f64 / n as f64, reach * iy as f64 / n as f64, reach * iz as f64 / n as f64];
                match g.inverse(p) {
                    Ok(q) => {
                        assert!(q.iter().all(|v| v.is_finite()), "{p:?} -> {q:?}");
                        ok += 1;
                    }
                    Err(e) => {
                        assert!(!e.to_string().contains("NaN"), "{e}");
                        err += 1;
                    }
                }
            }
        }
    }
    assert!(ok > 100 && err > 100, "{ok} solved, {err} not");
}

/// The virtual sphere centres by the module docs' formula, written out here independently.
fn centres(g: &DeltaGeometry, q: [f64; 3]) -> [[f64; 3]; 3] {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        let phi = g.arm_angles_rad[i];
        let radial = g.base_radius_m - g.platform_radius_m + g.upper_arm_m * q[i].cos();
        c[i] = [radial * phi.cos(), radial * phi.sin(), -g.upper_arm_m * q[i].sin()];
    }
    c
}

/// Three equal spheres of radius l meet iff their centres' circumradius is at most l.
fn circumradius(c: &[[f64; 3]; 3]) -> f64 {
    let d = |a: [f64; 3], b: [f64; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    let (a, b, e) = (d(c[1], c[2]), d(c[0], c[2]), d(c[0], c[1]));
    let s = 0.5 * (a + b + e);
    let area = (s * (s - a) * (s - b) * (s - e)).max(0.0).sqrt();
    a * b * e / (4.0 * area)
}

#[test]
fn forward_kinematics_errors_exactly_where_the_forearms_cannot_meet() {
    let g = DeltaGeometry::qb_delta();
    let steps: Vec<f64> = (0..=24).map(|k| -1.5 + 4.5 * k as f64 / 24.0).collect();
    let (mut meet, mut apart) = (0, 0);
    for &a in &steps {
        for &b in &steps {
            for &c in &steps {
                let q = [a, b, c];
                let rho = circumradius(&centres(&g, q));
                // Skip the knife edge, where rounding decides.
                if (rho - g.forearm_m).abs() < 1e-9 {
                    continue;
                }
                match g.forward_any(q) {
                    Ok(p) => {
                        assert!(rho < g.forearm_m, "q = {q:?}: circumradius {rho} > l, yet FK gives {p:?}");
                        assert!(p.iter().all(|v| v.is_finite()));
                        meet += 1;
                    }
                    Err(DeltaError::Unreachable { arm: None, what, why }) => {
                        assert!(rho > g.forearm_m, "q = {q:?}: circumradius {rho} < l, yet FK fails");
                        assert!(what.contains(&format!("{q:?}")) && why.contains("cannot meet"), "{what}: {why}");
                        assert!(!why.contains("NaN"), "{why}");
                        apart += 1;
                    }
                    Err(other) => panic!("q = {q:?}: {other}"),
                }
            }
        }
    }
    assert!(meet > 1000 && apart > 100, "{meet} met, {apart} did not");
}

/// Counts, over rays at `HEIGHTS`, the boundaries where an arm's reach ends and where a joint
/// limit binds, asserting the single Ok -> Err switch and the reason's signature on the way.
fn ray_boundaries(g: &DeltaGeometry) -> (usize, usize) {
    let reach = g.max_horizontal_reach_m();
    let (mut reach_ends, mut limit_binds) = (0, 0);
    for z in HEIGHTS {
        for k in 0..12 {
            let theta = 2.0 * std::f64::consts::PI * (k as f64 + 0.25) / 12.0;
            let at = |r: f64| [r * theta.cos(), r * theta.sin(), z];
            // A fine march: the Ok/Err pattern must be Ok...Ok Err...Err.
            let n = 3000;
            let ok: Vec<bool> = (0..=n).map(|i| g.inverse(at(reach * i as f64 / n as f64)).is_ok()).collect();
            let switches = ok.windows(2).filter(|w| w[0] != w[1]).count();
            assert!(ok[0] && !ok[n] && switches == 1, "z = {z}, theta = {theta}: {switches} switches");
            let last = ok.iter().rposition(|&o| o).unwrap();
            // Bisection to 1e-12 m between the last Ok and the first Err.
            let (mut lo, mut hi) = (reach * last as f64 / n as f64, reach * (last + 1) as f64 / n as f64);
            while hi - lo > 1e-12 {
                let mid = 0.5 * (lo + hi);
                if g.inverse(at(mid)).is_ok() {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let q = g.inverse(at(lo)).unwrap();
            let Err(DeltaError::Unreachable { arm: Some(arm), why, .. }) = g.inverse(at(hi)) else {
                panic!("z = {z}, theta = {theta}: no arm named beyond the boundary")
            };
            if why.contains("outside the limits") {
                // A joint limit binds: the failing arm sits on it.
                let to_limit = (q[arm] - g.q_min_rad).abs().min((q[arm] - g.q_max_rad).abs());
                assert!(to_limit < 1e-4, "z = {z}, theta = {theta}: arm {arm} at q = {} rad", q[arm]);
                limit_binds += 1;
            } else {
                // The arm's reach ends: its upper arm and forearm fall in line, so the forearm
                // (P - C_i) is perpendicular to the elbow's velocity C_i'(q_i), and the Jacobian
                // dP/dq = A^-1 diag((P - C_i) . C_i') loses rank; 1e-12 m from the end its
                // condition number is above 1e4 (it grows as 1/sqrt(distance)).
                assert!(why.contains("cannot reach"), "{why}");
                let (c, p, phi) = (centres(g, q)[arm], at(lo), g.arm_angles_rad[arm]);
                let (s, co) = (q[arm].sin(), q[arm].cos());
                let rate = [-g.upper_arm_m * s * phi.cos(), -g.upper_arm_m * s * phi.sin(), -g.upper_arm_m * co];
                let along = ((p[0] - c[0]) * rate[0] + (p[1] - c[1]) * rate[1] + (p[2] - c[2]) * rate[2])
                    / (g.forearm_m * g.upper_arm_m);
                assert!(along.abs() < 1e-5, "z = {z}, theta = {theta}: cos(forearm, elbow velocity) = {along}");
                let cond = condition_lower_bound(&g.jacobian(q).unwrap());
                assert!(cond > 1e4, "z = {z}, theta = {theta}: condition number >= {cond} only");
                reach_ends += 1;
            }
        }
    }
    assert_eq!(reach_ends + limit_binds, HEIGHTS.len() * 12);
    (reach_ends, limit_binds)
}

#[test]
fn along_a_ray_ik_fails_once_where_a_reach_ends_or_a_limit_binds() {
    // The qbDelta's limits [-0.5, 1.5] rad bind on every ray at these heights.
    let (reach_ends, limit_binds) = ray_boundaries(&DeltaGeometry::qb_delta());
    assert!(limit_binds > 0, "{reach_ends} reach ends, {limit_binds} limits");
    // With limits [-1.2, 2.2] rad the arms' reach ends first on some rays: the Jacobian check runs.
    let wide = DeltaGeometry { q_min_rad: -1.2, q_max_rad: 2.2, ..DeltaGeometry::qb_delta() };
    let (reach_ends, limit_binds) = ray_boundaries(&wide);
    assert!(reach_ends > 0, "{reach_ends} reach ends, {limit_binds} limits");
}

/// An inverse-kinematics answer is a pose (issue 24): over a box reaching above the motor plane,
/// every answer lies within the limits and its forward kinematics is the point again, and where
/// the three arms each have a root but no pose exists (above the plane of the sphere centres,
/// near the axis) the answer is an error naming the point and how far those angles would put the
/// platform. The per-arm roots there are real: that region is what the check refuses.
#[test]
fn ik_answers_only_poses_and_refuses_the_region_above_the_plane() {
    let g = DeltaGeometry::qb_delta();
    let tolerance = g.pose_tolerance_m();
    let reach = g.max_horizontal_reach_m();
    let n = 30;
    let (mut poses, mut other_branch) = (0, 0);
    for ix in -n..=n {
        for iy in -n..=n {
            for iz in -n..=n {
                let p = [reach * ix as f64 / n as f64, reach * iy as f64 / n as f64, reach * iz as f64 / n as f64];
                let arms: Vec<_> = (0..3).map(|i| g.inverse_arm(i, p)).collect();
                match g.inverse(p) {
                    Ok(q) => {
                        assert!(q.iter().all(|v| *v >= g.q_min_rad && *v <= g.q_max_rad), "{p:?} -> {q:?}");
                        let back = g.forward(q).unwrap();
                        assert!((0..3).all(|k| (back[k] - p[k]).abs() <= tolerance), "{p:?} -> {q:?} -> {back:?}");
                        assert!(g.reachable(p));
                        poses += 1;
                    }
                    Err(DeltaError::Unreachable { arm: None, what, why }) => {
                        // Only the pose check says no arm: every arm solved, within its limits.
                        assert!(arms.iter().all(|a| a.is_ok()), "{p:?}: {why}");
                        assert!(what.contains(&format!("{p:?}")) && why.contains("mm away"), "{what}: {why}");
                        assert!(!g.reachable(p));
                        other_branch += 1;
                    }
                    Err(DeltaError::Unreachable { arm: Some(_), .. }) => assert!(!g.reachable(p)),
                    Err(other) => panic!("{p:?}: {other}"),
                }
            }
        }
    }
    let cell = (reach / n as f64).powi(3) * 1e6;
    eprintln!(
        "{poses} poses, {other_branch} points refused on the other branch (about {:.0} cm^3)",
        other_branch as f64 * cell
    );
    assert!(poses > 1000 && other_branch > 50, "{poses} poses, {other_branch} refused on the other branch");

    // The point: 10 cm above the plane on the axis, each arm's root q = -0.353 rad, whose
    // pose is 137.8 mm away.
    let above = [0.0, 0.0, 0.1];
    let q_arm = g.inverse_arm(0, above).unwrap();
    assert!((q_arm + 0.353).abs() < 1e-3, "{q_arm}");
    let text = g.inverse(above).unwrap_err().to_string();
    assert!(text.contains("[0.0, 0.0, 0.1]") && text.contains("137.8 mm away"), "{text}");
    // Nothing above the plane is in the workspace slice either: the two commands agree.
    for z in [0.04, 0.08, 0.12] {
        let slice = g.workspace_slice(z, &options()).unwrap();
        assert!(!slice.axis_reachable(), "z = {z}");
    }
}

#[test]
fn fk_checks_the_limits_and_nan_is_named_not_computed() {
    let g = DeltaGeometry::qb_delta();
    let text = g.forward([3.0, 3.0, 3.0]).unwrap_err().to_string();
    assert!(text.contains("joint 0 at 3 rad is outside the limits [-0.5, 1.5]"), "{text}");
    let text = g.forward([0.2, 1.6, 0.2]).unwrap_err().to_string();
    assert!(text.contains("joint 1 at 1.6 rad"), "{text}");
    // The geometry alone (the simulator's soft joints may pass a limit) still answers.
    assert!(g.forward_any([0.2, 1.6, 0.2]).is_ok());
    for q in [[f64::NAN, 0.2, 0.2], [0.2, 0.2, f64::INFINITY]] {
        for result in [g.forward(q), g.forward_any(q)] {
            let text = result.unwrap_err().to_string();
            assert!(text.contains("is not finite") && !text.contains("short"), "{text}");
        }
    }
    for p in [[f64::NAN, 0.0, -0.15], [0.0, 0.0, f64::NEG_INFINITY]] {
        let text = g.inverse(p).unwrap_err().to_string();
        assert!(text.contains("is not finite"), "{text}");
        assert!(!g.reachable(p));
    }
}

#[test]
fn the_retired_motor_zero_is_refused_unless_zero() {
    let table = |extra: &str| {
        format!(
            "base_radius_m = 0.1\nplatform_radius_m = 0.0445\nupper_arm_m = 0.09\nforearm_m = 0.156\n\
             arm_angles_rad = [0.0, 2.0943951023931953, 4.1887902047863905]\nq_min_rad = -0.5\nq_max_rad = 1.5\n{extra}"
        )
    };
    let parse = |extra: &str| toml::from_str::<DeltaGeometry>(&table(extra));
    assert_eq!(parse("").unwrap(), DeltaGeometry::qb_delta());
    assert_eq!(parse("motor_zero_rad = 0.0").unwrap(), DeltaGeometry::qb_delta());
    let text = parse("motor_zero_rad = 0.3").unwrap_err().to_string();
    assert!(text.contains("`motor_zero_rad` = 0.3 is not supported"), "{text}");
    let text = parse("motor_zero = 0.0").unwrap_err().to_string();
    assert!(text.contains("unknown field `motor_zero`"), "{text}");
}
