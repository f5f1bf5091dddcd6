//! A published reference reproduced for a non-qbDelta geometry (issue 8, "Delta kinematics").
//!
//! Source: R. L. Williams II, "The Delta Parallel Robot: Kinematics Solutions", internet
//! publication, Mechanical Engineering, Ohio University (edition read: April 2015; the document
//! asks to be cited as www.ohio.edu/people/williar4/html/pdf/DeltaKin.pdf), section
//! "Revolute-Input Delta Robot Position Kinematics Examples" (p. 16-19): the ABB FlexPicker
//! IRB 360-1/1600 with s_B = 0.567, s_P = 0.076, L = 0.524, l = 1.244, h = 0.131 (m).
//!
//! His published numbers (angles in degrees, points in m):
//! - IPK snapshots (p. 16), "the preferred kinked out solution":
//!   P = {0, 0, -0.9} -> Theta = {-20.5, -20.5, -20.5};
//!   P = {0.3, 0.5, -1.1} -> Theta = {47.5, -11.6, 21.4}.
//! - FPK snapshots (p. 19), "the admissible solution below the base":
//!   Theta = {0, 0, 0} -> P = {0, 0, -1.065}; Theta = {10, 20, 30} -> P = {0.108, -0.180, -1.244}.
//! - Circular checks (p. 19): IPK of the two FPK points gives {0, 0, 0} and {10, 20, 30}; FPK of
//!   {-20.5, -20.5, -20.5} gives {0, 0, -0.9} and FPK of {47.5, -11.6, 21.4} gives {0.3, 0.5, -1.1}.
//!
//! Mapping of his conventions to `DeltaGeometry` (module docs of `pliant_model::delta`):
//! - Frames: his {B} has its origin at the centre of the base triangle, z up, the platform below
//!   (z < 0): the same as ours. His platform point P_P is the platform centre: our `P`.
//! - Arm placement: his hips are B_1 = (0, -w_B, 0), B_2 = (sqrt3/2 w_B, w_B/2, 0),
//!   B_3 = (-sqrt3/2 w_B, w_B/2, 0): arm angles phi = -90, 30, 150 degrees about z, and the motor
//!   axis at distance w_B = sqrt3/6 s_B from the centre (the base triangle's side midpoint), so
//!   `base_radius_m = w_B`.
//! - Platform: his ankles are P + (0, -u_P, 0), P + (s_P/2, w_P, 0), P + (-s_P/2, w_P, 0); each lies
//!   at distance u_P = sqrt3/3 s_P (since (s_P/2)^2 + w_P^2 = u_P^2 with w_P = u_P/2) along its own
//!   arm's direction, so `platform_radius_m = u_P` (a platform vertex, not w_P).
//! - Angles: his knee is A_1 = (0, -w_B - L cos theta_1, -L sin theta_1), i.e. theta_i is the upper
//!   leg's angle below the horizontal, 0 when level and pointing outward, positive down: our q_i,
//!   zero at the level arm. His "kinked out" IPK branch is our elbow-out branch; his FPK "below the
//!   base" is our lower branch.
//! - w_B and u_P are computed from s_B and s_P by his formulas (his table rounds them to mm:
//!   w_B = 164, u_P = 44 mm; the April 2015 table misprints w_P = 65 and u_P = 131 mm, which are not
//!   the formulas' values for s_P = 76 mm).
//!
//! Tolerance: he prints points to 1 mm (3 decimals in m) or to 0.1 m, and angles to 0.1 degree, so
//! a value matches when it is within half a unit of his last printed digit. One published value
//! needs a wider bound, stated where it is checked: the nominal FPK height, whose exact value
//! -1.064452 m prints as -1.0645 at four decimals (MATLAB's short format) and then as -1.065, a
//! double rounding; the circular IPK checks start from his rounded points, and 0.5 mm of rounding
//! in the point moves an angle by up to 0.06 degree, so those are matched to 0.1 degree.

#![allow(clippy::unwrap_used)]

use pliant_model::delta::DeltaGeometry;

/// His example robot in our terms (see the mapping above). Limits: +-90 degrees, wide enough for
/// all his examples.
fn flexpicker() -> DeltaGeometry {
    let (s_b, s_p) = (0.567_f64, 0.076_f64);
    DeltaGeometry {
        base_radius_m: 3f64.sqrt() / 6.0 * s_b,
        platform_radius_m: 3f64.sqrt() / 3.0 * s_p,
        upper_arm_m: 0.524,
        forearm_m: 1.244,
        arm_angles_rad: [(-90f64).to_radians(), 30f64.to_radians(), 150f64.to_radians()],
        q_min_rad: -std::f64::consts::FRAC_PI_2,
        q_max_rad: std::f64::consts::FRAC_PI_2,
    }
}

fn deg(q: [f64; 3]) -> [f64; 3] {
    q.map(f64::to_radians)
}

fn assert_point(got: [f64; 3], published: [f64; 3], tol_m: f64, what: &str) {
    for k in 0..3 {
        assert!(
            (got[k] - published[k]).abs() <= tol_m,
            "{what}: coordinate {k} is {:.6} m, Williams prints {} m (tolerance {tol_m} m)",
            got[k],
            published[k]
        );
    }
}

fn assert_angles(got_rad: [f64; 3], published_deg: [f64; 3], tol_deg: f64, what: &str) {
    for k in 0..3 {
        let got = got_rad[k].to_degrees();
        assert!(
            (got - published_deg[k]).abs() <= tol_deg,
            "{what}: theta_{} is {got:.4} deg, Williams prints {} deg (tolerance {tol_deg} deg)",
            k + 1,
            published_deg[k]
        );
    }
}

/// Half a unit of a last printed digit, with room for the last bit of floating point.
const HALF_MM: f64 = 0.5e-3 + 1e-12;
const HALF_TENTH_DEG: f64 = 0.05 + 1e-9;

#[test]
fn williams_geometry_matches_his_table() {
    let g = flexpicker();
    g.validate().unwrap();
    // His table, rounded to mm: w_B = 164, u_B = 327, u_P = 44, and w_P = u_P / 2 = 22.
    assert_eq!((g.base_radius_m * 1e3).round(), 164.0);
    assert_eq!((2.0 * g.base_radius_m * 1e3).round(), 327.0);
    assert_eq!((g.platform_radius_m * 1e3).round(), 44.0);
    assert_eq!((g.platform_radius_m / 2.0 * 1e3).round(), 22.0);
}

#[test]
fn williams_inverse_kinematics_snapshots() {
    let g = flexpicker();
    // p. 16, nominal position.
    let q = g.inverse([0.0, 0.0, -0.9]).unwrap();
    assert_angles(q, [-20.5, -20.5, -20.5], HALF_TENTH_DEG, "IPK of {0, 0, -0.9}");
    // p. 16, general position.
    let q = g.inverse([0.3, 0.5, -1.1]).unwrap();
    assert_angles(q, [47.5, -11.6, 21.4], HALF_TENTH_DEG, "IPK of {0.3, 0.5, -1.1}");
}

#[test]
fn williams_forward_kinematics_snapshots() {
    let g = flexpicker();
    // p. 19, general position: within half a millimetre.
    let p = g.forward(deg([10.0, 20.0, 30.0])).unwrap();
    assert_point(p, [0.108, -0.180, -1.244], HALF_MM, "FPK of {10, 20, 30} deg");

    // p. 19, nominal position, printed {0, 0, -1.065}. Our height is the closed form of the
    // symmetric pose, -sqrt(l^2 - (w_B - u_P + L)^2) = -1.064452 m, which rounds to -1.0645 at four
    // decimals and only then to his -1.065 (a double rounding), so the bound here is 0.6 mm.
    let p = g.forward([0.0; 3]).unwrap();
    let rho = g.base_radius_m - g.platform_radius_m + g.upper_arm_m;
    let z = -(g.forearm_m.powi(2) - rho * rho).sqrt();
    assert!((p[2] - z).abs() < 1e-12, "{} vs the closed form {z}", p[2]);
    assert_eq!((p[2] * 1e4).round() / 1e4, -1.0645);
    assert_point(p, [0.0, 0.0, -1.065], 0.6e-3, "FPK of {0, 0, 0} deg");
}

#[test]
fn williams_circular_checks() {
    let g = flexpicker();
    // FPK of the IPK snapshots' printed angles: he prints {0, 0, -0.9} and {0.3, 0.5, -1.1} (to
    // 0.1 m); we hold them to half a millimetre, since his angles are the IPK answers rounded.
    let p = g.forward(deg([-20.5, -20.5, -20.5])).unwrap();
    assert_point(p, [0.0, 0.0, -0.9], HALF_MM, "FPK of {-20.5, -20.5, -20.5} deg");
    let p = g.forward(deg([47.5, -11.6, 21.4])).unwrap();
    assert_point(p, [0.3, 0.5, -1.1], HALF_MM, "FPK of {47.5, -11.6, 21.4} deg");

    // IPK of the FPK snapshots' printed points: {0, 0, 0} and {10, 20, 30} deg. The points are
    // rounded to 1 mm, which moves the angles by up to 0.06 deg: matched to 0.1 deg.
    let q = g.inverse([0.0, 0.0, -1.065]).unwrap();
    assert_angles(q, [0.0, 0.0, 0.0], 0.1, "IPK of {0, 0, -1.065}");
    let q = g.inverse([0.108, -0.180, -1.244]).unwrap();
    assert_angles(q, [10.0, 20.0, 30.0], 0.1, "IPK of {0.108, -0.180, -1.244}");
    // Without his rounding in between, the round trip is exact.
    for published in [[0.0, 0.0, 0.0], [10.0, 20.0, 30.0], [-20.5; 3], [47.5, -11.6, 21.4]] {
        let back = g.inverse(g.forward(deg(published)).unwrap()).unwrap();
        assert_angles(back, published, 1e-9, "IPK of FPK");
    }
}
