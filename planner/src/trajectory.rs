//! Trajectory inverse kinematics of the Delta robot: a demonstrated end-effector path becomes
//! smooth joint references `q(t)`, `q'(t)`, `q''(t)` at the control rate, within the joint
//! position and velocity limits, by Gauss-Newton iterations of one convex QP each, solved with
//! clarabel.
//!
//! # Formulation (it exploits the problem's structure)
//!
//! Solving for the joint angles at every control sample (10,000 samples × 3 joints for a 10 s
//! demonstration) makes one large banded QP. Instead each joint's trajectory is a **uniform cubic
//! B-spline** with knot spacing `h` (settings, default 0.02 s; the spacing used is
//! `duration / ceil(duration / h)` so that the knots end exactly at the demonstration's last
//! time), with control points `c_{j,k}`, `k = 0 .. S + 2` for `S` segments. In segment `s`, at
//! `u = (t - t0) / h - s`,
//!
//! ```text
//! q_j(t) = [(1-u)^3 c_s + (3u^3 - 6u^2 + 4) c_{s+1} + (-3u^3 + 3u^2 + 3u + 1) c_{s+2} + u^3 c_{s+3}] / 6
//! ```
//!
//! and `q'`, `q''` follow analytically; the spline is C2 everywhere. The QP has `3 (S + 3)`
//! control points instead of 30,000 samples; the result is then sampled at the control period.
//!
//! - **Targets.** Evaluation points lie uniformly at spacing `h / eval_per_knot` (default `h/2`)
//!   over the demonstration's span. The target at each one comes from the raw samples by a local
//!   weighted linear fit over the window `±h` (tricube weights `(1 - |Δt/h|^3)^3`), which averages
//!   the noise and copes with uneven sampling; with fewer than 3 samples inside the window it falls
//!   back to linear interpolation between the neighbouring samples; the report counts those
//!   targets (`interpolated_targets`, the first at `first_interpolated_t_s`; the two end targets,
//!   whose windows are one-sided, are not counted), and `pliant plan` warns about them: there the
//!   demonstration is too sparse for the fit to average its noise.
//! - **Initial iterate.** Per-point inverse kinematics ([`DeltaGeometry::inverse`], elbow out) of
//!   every raw sample (to name the first unreachable one) and of every target.
//! - **Gauss-Newton iteration.** Forward kinematics is linearised at the current joint values
//!   `q~_m` of each evaluation point: `p(q) ≈ p(q~_m) + J_m (q - q~_m)`. The QP's variables are the
//!   control-point step `δ = c - c~` (so the solver's accuracy is relative to a shrinking step) and
//!   residuals `e_m` (3 per point, in mm for conditioning) tied by equality rows
//!   `e_m - 1000 J_m B_m δ = 1000 (p(q~_m) + J_m (B_m c~ - q~_m) - y_m)`; `B_m` holds the 4 basis
//!   weights of point `m`. The objective is `w_p Σ_m |e_m|^2 Δt_eval + λ Σ_j ∫ q_j''(t)^2 dt`,
//!   the integral being exact for the piecewise-linear `q''` (per segment
//!   `(a0^2 + a0 a1 + a1^2) h / 3` with `a0`, `a1` the accelerations at its ends), so `P` is
//!   constant and only `q = P c~` changes.
//!   The first iteration linearises at the IK of the targets with `c~ = 0`.
//! - **Constraints.** Position limits by the convex-hull property of B-splines: every control
//!   point within `[q_min, q_max]` (from the geometry) keeps `q(t)` within them everywhere.
//!   Optional rest-to-rest (default on): `c_0 = c_1 = c_2` and the last three equal, so `q'` and
//!   `q''` vanish at both ends.
//! - **Velocity limit: checked on the plan.** The velocity limit is not a constraint of the QP (a
//!   plan slowed down by it would leave the demonstrated path, silently). Once converged, the
//!   plan's exact peak `|q_j'(t)|` is found per segment (the derivative spline is quadratic: its
//!   ends and its vertex), reported as `peak_velocity_rad_per_s`, and a peak above `v_max` is an
//!   error naming the joint, the time and the nearest demonstration sample. A plan within the
//!   limit is therefore the optimum of the objective, exactly as if the limit were absent.
//! - **Solver reuse.** The sparsity of `A` never changes: each iteration rewrites `A`'s values
//!   (the Jacobians), `b` and `q` in place (`update_A`, `update_b`, `update_q`, presolve off) on
//!   the one solver built in the first iteration.
//! - **Stopping.** When the linearisation error `max_m |p(q(t_m)) - (p(q~_m) + J_m (q(t_m) - q~_m))|`
//!   is below `linearisation_tol_m` and the step is below `step_tol_rad` (the largest control-point
//!   change; in the first iteration, the largest change of the joint values at the evaluation
//!   points from the per-point IK), at most `max_iterations` iterations.
//! - **Checks first.** Every raw sample must be a pose within the limits (the first that is not
//!   is an error naming it); a QP that clarabel finds infeasible is an error too.
//!
//! The report gives the iterations, each solve's time, and the path residual (rms and max, m) of
//! the final forward kinematics against the targets at the evaluation points and, at the full
//! control rate, against the linearly interpolated raw demonstration.

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT};
use pliant_model::delta::{DeltaError, DeltaGeometry};

use crate::demo::Demonstration;

/// Settings of the trajectory IK (module docs). Joint position limits come from the geometry.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrajectorySettings {
    /// Requested knot spacing `h`, s (> 0). The spacing used is `duration / ceil(duration / h)`.
    pub knot_spacing_s: f64,
    /// Evaluation points per knot spacing (>= 1).
    pub eval_per_knot: usize,
    /// Control period of the output, s (> 0).
    pub control_period_s: f64,
    /// `w_p`, weight of the squared path residual integrated over time, 1/(m^2 s) (> 0).
    pub path_weight: f64,
    /// `λ`, weight of `Σ_j ∫ q_j''^2 dt`, s^3/rad^2 (> 0). With the path weight it sets a smoothing
    /// cut-off near `(w_p |J|^2 / λ)^(1/4)` rad/s, `|J|` ≈ 0.1 m/rad on the qbDelta: about 5 Hz for
    /// the defaults.
    pub smoothness_weight: f64,
    /// Joint velocity limit, rad/s (> 0), the same for the three joints.
    pub v_max_rad_per_s: f64,
    /// Zero velocity and acceleration at both ends.
    pub rest_to_rest: bool,
    /// Tolerance on the linearisation error, m (> 0).
    pub linearisation_tol_m: f64,
    /// Tolerance on the step, rad (> 0).
    pub step_tol_rad: f64,
    /// Gauss-Newton iteration cap (>= 1).
    pub max_iterations: usize,
}

impl Default for TrajectorySettings {
    fn default() -> Self {
        Self {
            knot_spacing_s: 0.02,
            eval_per_knot: 2,
            control_period_s: 1e-3,
            path_weight: 1e4,
            smoothness_weight: 1e-4,
            v_max_rad_per_s: 4.0,
            rest_to_rest: true,
            linearisation_tol_m: 1e-7,
            step_tol_rad: 1e-7,
            max_iterations: 20,
        }
    }
}

impl TrajectorySettings {
    /// Checks every field, naming the first bad one.
    pub fn validate(&self) -> Result<(), TrajectoryError> {
        let positive = [
            ("knot_spacing_s", self.knot_spacing_s),
            ("control_period_s", self.control_period_s),
            ("path_weight", self.path_weight),
            ("smoothness_weight", self.smoothness_weight),
            ("v_max_rad_per_s", self.v_max_rad_per_s),
            ("linearisation_tol_m", self.linearisation_tol_m),
            ("step_tol_rad", self.step_tol_rad),
        ];
        for (what, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return Err(TrajectoryError::Settings { what, why: format!("must be finite and > 0, got {v}") });
            }
        }
        if self.eval_per_knot == 0 {
            return Err(TrajectoryError::Settings { what: "eval_per_knot", why: "must be >= 1".into() });
        }
        if self.max_iterations == 0 || self.max_iterations > MAX_GN_ITERATIONS {
            return Err(TrajectoryError::Settings {
                what: "max_iterations",
                why: format!("must be 1 to {MAX_GN_ITERATIONS}, got {}", self.max_iterations),
            });
        }
        Ok(())
    }
}

/// Errors of the trajectory IK.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    #[error("trajectory setting `{what}` {why}")]
    Settings { what: &'static str, why: String },
    #[error(transparent)]
    Geometry(DeltaError),
    /// A raw sample that the robot cannot reach (the kinematics error names the arm and, for a
    /// joint limit, the limit).
    #[error("demonstration sample {sample} (t = {t_s} s): {source}")]
    Unreachable { sample: usize, t_s: f64, source: DeltaError },
    /// A smoothed target that the robot cannot reach although the raw samples are reachable.
    #[error("the smoothed target at t = {t_s} s (nearest sample {sample}): {source}")]
    TargetUnreachable { sample: usize, t_s: f64, source: DeltaError },
    /// The plan moves a joint faster than the limit: `needed_rad_per_s` is the plan's peak speed of
    /// that joint, at `t_s` (nearest demonstration sample `sample`).
    #[error("joint {joint} of the plan peaks at {needed_rad_per_s:.4} rad/s at t = {t_s} s (nearest demonstration sample {sample}), beyond the velocity limit {limit_rad_per_s} rad/s: the demonstration is too fast there")]
    Velocity { sample: usize, t_s: f64, joint: usize, needed_rad_per_s: f64, limit_rad_per_s: f64 },
    #[error("Gauss-Newton iteration {iteration}: clarabel finds the QP infeasible ({status})")]
    Infeasible { iteration: usize, status: String },
    #[error("Gauss-Newton iteration {iteration}: clarabel stopped with {status}")]
    Solver { iteration: usize, status: String },
    #[error("Gauss-Newton iteration {iteration}: the joint trajectory leaves the workspace at t = {t_s} s: {source}")]
    Kinematics { iteration: usize, t_s: f64, source: DeltaError },
    #[error("no convergence in {iterations} Gauss-Newton iterations: linearisation error {linearisation_m:e} m, step {step_rad:e} rad")]
    NotConverged { iterations: usize, linearisation_m: f64, step_rad: f64 },
    /// The demonstration and settings would size the problem beyond the planner's bounds
    /// ([`MAX_DEMO_SAMPLES`], [`MAX_SEGMENTS`], [`MAX_PLAN_SAMPLES`]): refused before anything is
    /// allocated, so that no request can exhaust the planner's memory.
    #[error("{what}: {got} is beyond the planner's bound of {max}")]
    TooLarge { what: &'static str, got: f64, max: usize },
}

// The bounds hold the planner's memory: its peak grows about 1 kB per plan sample (the plan,
// its CSV or reply text, the figures, the QP); a 900 s plan at 1 kHz peaked at 964 MB. At these
// bounds (300 s at 1 kHz) a whole `pliant plan` stays near a third of that.

/// The most demonstration samples the planner takes (5 minutes at 1 kHz).
pub const MAX_DEMO_SAMPLES: usize = 300_000;
/// The most spline segments (knot intervals): 15,000 is 300 s at the default 20 ms.
pub const MAX_SEGMENTS: usize = 15_000;
/// The most samples of a plan at the control rate (300 s at 1 kHz; 38 MB of plan table).
pub const MAX_PLAN_SAMPLES: usize = 300_000;
/// The most evaluation points of the path residual (the QP's residual variables are 3 per point).
pub const MAX_EVAL_POINTS: usize = 60_000;
/// The most Gauss-Newton iterations a request may ask for (each is one QP solve).
pub const MAX_GN_ITERATIONS: usize = 100;

/// What the trajectory IK did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrajectoryReport {
    /// Gauss-Newton iterations (QP solves).
    pub iterations: usize,
    /// Times the clarabel solver was constructed (1: it is kept between iterations).
    pub solver_constructions: usize,
    /// Per iteration: clarabel's solve time, s.
    pub solve_time_s: Vec<f64>,
    /// Per iteration: clarabel's interior-point iterations.
    pub qp_iterations: Vec<u32>,
    /// Per iteration: linearisation error, m.
    pub linearisation_error_m: Vec<f64>,
    /// Per iteration: step, rad (module docs).
    pub step_rad: Vec<f64>,
    /// Knot spacing used, s, and the number of segments.
    pub knot_spacing_s: f64,
    pub segments: usize,
    /// Evaluation points.
    pub eval_points: usize,
    /// QP size: variables, constraint rows.
    pub variables: usize,
    pub constraints: usize,
    /// Path residual |FK(q(t_m)) - target_m| at the evaluation points, m.
    pub residual_eval_rms_m: f64,
    pub residual_eval_max_m: f64,
    /// Path residual at the control rate against the linearly interpolated raw demonstration, m.
    pub residual_full_rms_m: f64,
    pub residual_full_max_m: f64,
    /// Per joint: the plan's peak `|q'(t)|`, rad/s (exact, over the whole spline).
    #[serde(default)]
    pub peak_velocity_rad_per_s: [f64; 3],
    /// Targets that fell back to linear interpolation (fewer than 3 samples within `±h`; the two
    /// end targets not counted), and the time of the first, s.
    #[serde(default)]
    pub interpolated_targets: usize,
    #[serde(default)]
    pub first_interpolated_t_s: Option<f64>,
    /// Wall time of the whole trajectory IK, s.
    pub total_time_s: f64,
}

impl TrajectoryReport {
    /// A warning for targets that fell back to interpolation (`None` without any): where, how
    /// many, and why it matters.
    pub fn sparse_warning(&self) -> Option<String> {
        let first = self.first_interpolated_t_s?;
        Some(format!(
            "{} of {} path targets (the first at t = {first:.3} s) had fewer than 3 demonstration samples \
             within +-{:.0} ms: they follow the samples by linear interpolation, unsmoothed (record \
             the demonstration more densely there, or raise knot_spacing_s)",
            self.interpolated_targets,
            self.eval_points,
            1e3 * self.knot_spacing_s
        ))
    }
}

/// Joint references sampled at the control period: sample `i` at `t0_s + i dt_s`, covering the
/// demonstration's span. Joint angles `q` in the kinematic convention of
/// [`pliant_model::delta`] (rad, below the horizontal), `qd` rad/s, `qdd` rad/s^2.
#[derive(Debug, Clone, PartialEq)]
pub struct JointPlan {
    pub t0_s: f64,
    pub dt_s: f64,
    pub q: [Vec<f64>; 3],
    pub qd: [Vec<f64>; 3],
    pub qdd: [Vec<f64>; 3],
    pub spline: [CubicBSpline; 3],
    pub report: TrajectoryReport,
}

impl JointPlan {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.q[0].len()
    }

    /// True when there are no samples (never, for a plan from [`plan_trajectory`]).
    pub fn is_empty(&self) -> bool {
        self.q[0].is_empty()
    }

    /// Time of sample `i`, s.
    pub fn time(&self, i: usize) -> f64 {
        self.t0_s + i as f64 * self.dt_s
    }
}

/// A uniform cubic B-spline (module docs): `segments` segments of `h_s` from `t0_s`, control
/// points `c` (`segments + 3` of them). Outside `[t0, t0 + segments h]` it extends its end
/// segments' polynomials.
#[derive(Debug, Clone, PartialEq)]
pub struct CubicBSpline {
    pub t0_s: f64,
    pub h_s: f64,
    pub segments: usize,
    pub c: Vec<f64>,
}

/// Segment and local parameter of `t` on a uniform knot grid.
fn locate(t0: f64, h: f64, segments: usize, t: f64) -> (usize, f64) {
    let x = (t - t0) / h;
    let s = (x.floor().max(0.0) as usize).min(segments - 1);
    (s, x - s as f64)
}

fn basis(u: f64) -> [f64; 4] {
    let (u2, u3) = (u * u, u * u * u);
    let v = 1.0 - u;
    [v * v * v / 6.0, (3.0 * u3 - 6.0 * u2 + 4.0) / 6.0, (-3.0 * u3 + 3.0 * u2 + 3.0 * u + 1.0) / 6.0, u3 / 6.0]
}

fn basis_d(u: f64) -> [f64; 4] {
    let u2 = u * u;
    let v = 1.0 - u;
    [-0.5 * v * v, 0.5 * (3.0 * u2 - 4.0 * u), 0.5 * (-3.0 * u2 + 2.0 * u + 1.0), 0.5 * u2]
}

fn basis_dd(u: f64) -> [f64; 4] {
    [1.0 - u, 3.0 * u - 2.0, 1.0 - 3.0 * u, u]
}

impl CubicBSpline {
    /// The exact peak of `|q'(t)|` over the spline's span and the time it is reached first, per s
    /// and s. In a segment `q'` is the quadratic `(a2 u^2 + a1 u + a0) / h`, whose extremes on
    /// `[0, 1]` are at its ends or its vertex.
    pub fn peak_rate(&self) -> (f64, f64) {
        let (mut peak, mut at) = (0.0_f64, self.t0_s);
        for s in 0..self.segments {
            let [c0, c1, c2, c3] = [self.c[s], self.c[s + 1], self.c[s + 2], self.c[s + 3]];
            let a2 = -0.5 * c0 + 1.5 * c1 - 1.5 * c2 + 0.5 * c3;
            let a1 = c0 - 2.0 * c1 + c2;
            let a0 = 0.5 * (c2 - c0);
            let rate = |u: f64| ((a2 * u + a1) * u + a0).abs() / self.h_s;
            let mut candidates = [0.0, 1.0, 0.0];
            let vertex = if a2 != 0.0 { -a1 / (2.0 * a2) } else { -1.0 };
            let n = if vertex > 0.0 && vertex < 1.0 {
                candidates[2] = vertex;
                3
            } else {
                2
            };
            for &u in &candidates[..n] {
                let r = rate(u);
                if r > peak {
                    peak = r;
                    at = self.t0_s + (s as f64 + u) * self.h_s;
                }
            }
        }
        (peak, at)
    }

    /// `(q, q', q'')` at `t` (units of `c`, per s, per s^2).
    pub fn eval(&self, t: f64) -> (f64, f64, f64) {
        let (s, u) = locate(self.t0_s, self.h_s, self.segments, t);
        let (b, bd, bdd) = (basis(u), basis_d(u), basis_dd(u));
        let c = &self.c[s..s + 4];
        let (mut q, mut qd, mut qdd) = (0.0, 0.0, 0.0);
        for i in 0..4 {
            q += b[i] * c[i];
            qd += bd[i] * c[i];
            qdd += bdd[i] * c[i];
        }
        (q, qd / self.h_s, qdd / (self.h_s * self.h_s))
    }
}

/// Targets at the evaluation times: local weighted linear fit over `±h` (module docs), with the
/// indices of those that fell back to linear interpolation.
fn targets(demo: &Demonstration, times: &[f64], h: f64) -> (Vec<[f64; 3]>, Vec<usize>) {
    let (ts, ps) = (demo.times(), demo.positions());
    let mut lo = 0;
    let mut out = Vec::with_capacity(times.len());
    let mut interpolated = Vec::new();
    for (m, &tau) in times.iter().enumerate() {
        while lo < ts.len() && ts[lo] <= tau - h {
            lo += 1;
        }
        let (mut s0, mut s1, mut s2) = (0.0, 0.0, 0.0);
        let (mut t0, mut t1) = ([0.0; 3], [0.0; 3]);
        let mut count = 0;
        let mut k = lo;
        while k < ts.len() && ts[k] < tau + h {
            let d = ts[k] - tau;
            let a = 1.0 - (d.abs() / h).powi(3);
            let w = a * a * a;
            if w > 0.0 {
                count += 1;
                s0 += w;
                s1 += w * d;
                s2 += w * d * d;
                for r in 0..3 {
                    t0[r] += w * ps[k][r];
                    t1[r] += w * d * ps[k][r];
                }
            }
            k += 1;
        }
        let det = s0 * s2 - s1 * s1;
        if count >= 3 && det > 1e-9 * s0 * s2 {
            out.push([
                (s2 * t0[0] - s1 * t1[0]) / det,
                (s2 * t0[1] - s1 * t1[1]) / det,
                (s2 * t0[2] - s1 * t1[2]) / det,
            ]);
        } else {
            // The two end targets sit on the demonstration's ends, where the window is one-sided
            // (and the rest-to-rest ends hold anyway): those are not counted.
            if m > 0 && m + 1 < times.len() {
                interpolated.push(m);
            }
            out.push(demo.interpolate(tau));
        }
    }
    (out, interpolated)
}

fn status_name(s: SolverStatus) -> String {
    format!("{s:?}")
}

/// A sparse matrix in CSC form built from entries given in a fixed order, remembering where each
/// entry landed so that values can be rewritten in the same order later.
struct Pattern {
    colptr: Vec<usize>,
    rowval: Vec<usize>,
    /// `slot[e]`: position in `nzval` of entry `e`.
    slot: Vec<usize>,
}

impl Pattern {
    /// Entries must be unique (row, col) pairs.
    fn new(n_cols: usize, entries: &[(usize, usize)]) -> Self {
        let mut order: Vec<usize> = (0..entries.len()).collect();
        order.sort_unstable_by_key(|&e| (entries[e].1, entries[e].0));
        let mut colptr = vec![0; n_cols + 1];
        let mut rowval = Vec::with_capacity(entries.len());
        let mut slot = vec![0; entries.len()];
        for (pos, &e) in order.iter().enumerate() {
            colptr[entries[e].1 + 1] += 1;
            rowval.push(entries[e].0);
            slot[e] = pos;
        }
        for c in 0..n_cols {
            colptr[c + 1] += colptr[c];
        }
        Self { colptr, rowval, slot }
    }

    fn scatter(&self, values: &[f64], nz: &mut [f64]) {
        for (e, &v) in values.iter().enumerate() {
            nz[self.slot[e]] = v;
        }
    }

    fn matrix(&self, m: usize, nz: Vec<f64>) -> CscMatrix<f64> {
        CscMatrix::new(m, self.colptr.len() - 1, self.colptr.clone(), self.rowval.clone(), nz)
    }
}

/// The QP's fixed structure.
struct Layout {
    /// Control points per joint, evaluation points.
    k: usize,
    m: usize,
    /// Per evaluation point: segment and basis weights.
    seg: Vec<usize>,
    w: Vec<[f64; 4]>,
    rest: bool,
}

const MM_PER_M: f64 = 1000.0;

impl Layout {
    fn n_vars(&self) -> usize {
        3 * self.k + 3 * self.m
    }
    fn n_eq(&self) -> usize {
        3 * self.m + if self.rest { 12 } else { 0 }
    }
    fn n_rows(&self) -> usize {
        self.n_eq() + 6 * self.k
    }
    fn col_c(&self, j: usize, k: usize) -> usize {
        j * self.k + k
    }
    fn col_e(&self, m: usize, r: usize) -> usize {
        3 * self.k + 3 * m + r
    }

    /// Every entry of `A` in a fixed order, with its value for the Jacobians `jac`.
    fn for_each_entry(&self, jac: &[[[f64; 3]; 3]], mut f: impl FnMut(usize, usize, f64)) {
        for m in 0..self.m {
            for r in 0..3 {
                let row = 3 * m + r;
                f(row, self.col_e(m, r), 1.0);
                for j in 0..3 {
                    for i in 0..4 {
                        if self.w[m][i] != 0.0 {
                            f(row, self.col_c(j, self.seg[m] + i), -MM_PER_M * jac[m][r][j] * self.w[m][i]);
                        }
                    }
                }
            }
        }
        let mut row = 3 * self.m;
        if self.rest {
            for j in 0..3 {
                for k in [0, 1, self.k - 3, self.k - 2] {
                    f(row, self.col_c(j, k), 1.0);
                    f(row, self.col_c(j, k + 1), -1.0);
                    row += 1;
                }
            }
        }
        for sign in [1.0, -1.0] {
            for j in 0..3 {
                for k in 0..self.k {
                    f(row, self.col_c(j, k), sign);
                    row += 1;
                }
            }
        }
    }

    /// The right-hand side `b` for the linearisation (`q_lin`, `p_lin`, `jac`) about `c~`.
    #[allow(clippy::too_many_arguments)]
    fn fill_b(
        &self,
        c: &[f64],
        q_lin: &[[f64; 3]],
        p_lin: &[[f64; 3]],
        jac: &[[[f64; 3]; 3]],
        y: &[[f64; 3]],
        limits: (f64, f64),
        b: &mut [f64],
    ) {
        let (q_min, q_max) = limits;
        for m in 0..self.m {
            let mut dq = [0.0; 3];
            for j in 0..3 {
                let mut q = 0.0;
                for i in 0..4 {
                    q += self.w[m][i] * c[self.col_c(j, self.seg[m] + i)];
                }
                dq[j] = q - q_lin[m][j];
            }
            for r in 0..3 {
                let lin = p_lin[m][r] + jac[m][r][0] * dq[0] + jac[m][r][1] * dq[1] + jac[m][r][2] * dq[2];
                b[3 * m + r] = MM_PER_M * (lin - y[m][r]);
            }
        }
        let mut row = 3 * self.m;
        if self.rest {
            for j in 0..3 {
                for k in [0, 1, self.k - 3, self.k - 2] {
                    b[row] = c[self.col_c(j, k + 1)] - c[self.col_c(j, k)];
                    row += 1;
                }
            }
        }
        for j in 0..3 {
            for k in 0..self.k {
                b[row] = q_max - c[self.col_c(j, k)];
                b[row + 3 * self.k] = c[self.col_c(j, k)] - q_min;
                row += 1;
            }
        }
    }
}

/// The smoothness Hessian of one joint, `∫ q''^2 dt = c^T H c`, as its upper band:
/// `band[k][o] = H[k][k + o]`, `o = 0..=3`.
fn smoothness_band(k: usize, h: f64) -> Vec<[f64; 4]> {
    // ∫ = Σ_s (D_s^2 + D_s D_{s+1} + D_{s+1}^2) / (3 h^3), D_k = c_k - 2 c_{k+1} + c_{k+2}.
    let nd = k - 2;
    let d = [1.0, -2.0, 1.0];
    let mut band = vec![[0.0; 4]; k];
    let scale = 1.0 / (3.0 * h * h * h);
    let mut add = |a: usize, b: usize, v: f64| {
        let (r, c) = if a <= b { (a, b) } else { (b, a) };
        band[r][c - r] += v;
    };
    for s in 0..nd - 1 {
        // T: D_s^2 + D_{s+1}^2 + D_s D_{s+1}.
        for (p, q, t) in [(s, s, 1.0), (s + 1, s + 1, 1.0), (s, s + 1, 0.5), (s + 1, s, 0.5)] {
            for a in 0..3 {
                for b in 0..3 {
                    let (r, c) = (p + a, q + b);
                    if r <= c {
                        add(r, c, scale * t * d[a] * d[b]);
                    }
                }
            }
        }
    }
    band
}

/// Plans joint references for `demo` (module docs).
pub fn plan_trajectory(
    demo: &Demonstration,
    geometry: &DeltaGeometry,
    settings: &TrajectorySettings,
) -> Result<JointPlan, TrajectoryError> {
    let started = Instant::now();
    settings.validate()?;
    geometry.validate().map_err(TrajectoryError::Geometry)?;
    let (ta, tb) = demo.span();
    let (q_min, q_max) = (geometry.q_min_rad, geometry.q_max_rad);

    let duration = tb - ta;
    let segments_f = (duration / settings.knot_spacing_s).ceil();
    let samples_f = (duration / settings.control_period_s).floor() + 1.0;
    let bounds = [
        ("demonstration samples", demo.len() as f64, MAX_DEMO_SAMPLES),
        ("spline segments (duration / knot_spacing_s)", segments_f, MAX_SEGMENTS),
        ("plan samples (duration / control_period_s)", samples_f, MAX_PLAN_SAMPLES),
        ("evaluation points (segments x eval_per_knot)", segments_f * settings.eval_per_knot as f64, MAX_EVAL_POINTS),
    ];
    for (what, got, max) in bounds {
        if !(got <= max as f64) {
            return Err(TrajectoryError::TooLarge { what, got, max });
        }
    }
    // Every raw sample must be reachable within the joint limits.
    for (i, p) in demo.positions().iter().enumerate() {
        geometry.inverse(*p).map_err(|source| TrajectoryError::Unreachable {
            sample: i,
            t_s: demo.times()[i],
            source,
        })?;
    }

    let segments = (segments_f as usize).max(1);
    let h = duration / segments as f64;
    let n_eval = settings.eval_per_knot;
    let m_pts = segments * n_eval + 1;
    let times: Vec<f64> =
        (0..m_pts).map(|m| if m + 1 == m_pts { tb } else { ta + m as f64 * h / n_eval as f64 }).collect();
    let (y, interpolated) = targets(demo, &times, h);
    let mut q_lin = Vec::with_capacity(m_pts);
    for (m, p) in y.iter().enumerate() {
        let q = geometry.inverse(*p).map_err(|source| TrajectoryError::TargetUnreachable {
            sample: demo.nearest_sample(times[m]),
            t_s: times[m],
            source,
        })?;
        q_lin.push(q);
    }
    let k = segments + 3;
    let mut seg = Vec::with_capacity(m_pts);
    let mut w = Vec::with_capacity(m_pts);
    for &t in &times {
        let (s, u) = locate(ta, h, segments, t);
        seg.push(s);
        let mut b = basis(u);
        // Exact zeros at the knots keep them out of A's pattern.
        for v in &mut b {
            if v.abs() < 1e-15 {
                *v = 0.0;
            }
        }
        w.push(b);
    }
    let layout = Layout { k, m: m_pts, seg, w, rest: settings.rest_to_rest };
    let (n, n_rows) = (layout.n_vars(), layout.n_rows());

    // P: smoothness per joint and the residual weight, both scaled by 1 / (w_p Δt_eval 1e-6) so
    // that a residual of 1 mm costs 1.
    let dt_eval = h / n_eval as f64;
    let norm = settings.path_weight * dt_eval / (MM_PER_M * MM_PER_M);
    let band = smoothness_band(k, h);
    let p_scale = 2.0 * settings.smoothness_weight / norm;
    let mut p_entries = Vec::new();
    let mut p_values = Vec::new();
    for j in 0..3 {
        for r in 0..k {
            for o in 0..4 {
                if r + o < k && band[r][o] != 0.0 {
                    p_entries.push((layout.col_c(j, r), layout.col_c(j, r + o)));
                    p_values.push(p_scale * band[r][o]);
                }
            }
        }
    }
    for m in 0..m_pts {
        for r in 0..3 {
            let c = layout.col_e(m, r);
            p_entries.push((c, c));
            p_values.push(2.0);
        }
    }
    let p_pattern = Pattern::new(n, &p_entries);
    let mut p_nz = vec![0.0; p_values.len()];
    p_pattern.scatter(&p_values, &mut p_nz);
    let p_mat = p_pattern.matrix(n, p_nz);
    // q = P c~ on the control points (P's smoothness block is symmetric banded).
    let fill_q = |c: &[f64], q: &mut [f64]| {
        q.iter_mut().for_each(|v| *v = 0.0);
        for j in 0..3 {
            let base = j * k;
            for r in 0..k {
                for o in 0..4 {
                    if r + o < k {
                        let v = p_scale * band[r][o];
                        q[base + r] += v * c[base + r + o];
                        if o > 0 {
                            q[base + r + o] += v * c[base + r];
                        }
                    }
                }
            }
        }
    };

    let jac_at = |q: &[[f64; 3]], iteration: usize| -> Result<Vec<[[f64; 3]; 3]>, TrajectoryError> {
        q.iter()
            .enumerate()
            .map(|(m, qm)| {
                geometry.jacobian(*qm).map_err(|source| TrajectoryError::Kinematics {
                    iteration,
                    t_s: times[m],
                    source,
                })
            })
            .collect()
    };
    let fk_at = |q: &[[f64; 3]], iteration: usize| -> Result<Vec<[f64; 3]>, TrajectoryError> {
        q.iter()
            .enumerate()
            .map(|(m, qm)| {
                geometry.forward_any(*qm).map_err(|source| TrajectoryError::Kinematics {
                    iteration,
                    t_s: times[m],
                    source,
                })
            })
            .collect()
    };

    let mut c = vec![0.0; 3 * k];
    let mut p_lin = fk_at(&q_lin, 0)?;
    let mut jac = jac_at(&q_lin, 0)?;
    let mut a_entries = Vec::new();
    let mut a_values = Vec::new();
    layout.for_each_entry(&jac, |r, col, v| {
        a_entries.push((r, col));
        a_values.push(v);
    });
    let a_pattern = Pattern::new(n, &a_entries);
    let mut a_nz = vec![0.0; a_values.len()];
    a_pattern.scatter(&a_values, &mut a_nz);
    let mut b = vec![0.0; n_rows];
    let limits = (q_min, q_max);
    layout.fill_b(&c, &q_lin, &p_lin, &jac, &y, limits, &mut b);
    let mut qv = vec![0.0; n];
    fill_q(&c, &mut qv);
    let cones = [SupportedConeT::ZeroConeT(layout.n_eq()), SupportedConeT::NonnegativeConeT(n_rows - layout.n_eq())];
    let solver_settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .build()
        .map_err(|e| TrajectoryError::Solver { iteration: 0, status: format!("settings: {e}") })?;
    let mut solver =
        DefaultSolver::new(&p_mat, &qv, &a_pattern.matrix(n_rows, a_nz.clone()), &b, &cones, solver_settings)
            .map_err(|e| TrajectoryError::Solver { iteration: 0, status: format!("setup: {e}") })?;
    let mut report = TrajectoryReport {
        iterations: 0,
        solver_constructions: 1,
        solve_time_s: Vec::new(),
        qp_iterations: Vec::new(),
        linearisation_error_m: Vec::new(),
        step_rad: Vec::new(),
        knot_spacing_s: h,
        segments,
        eval_points: m_pts,
        variables: n,
        constraints: n_rows,
        residual_eval_rms_m: 0.0,
        residual_eval_max_m: 0.0,
        residual_full_rms_m: 0.0,
        residual_full_max_m: 0.0,
        peak_velocity_rad_per_s: [0.0; 3],
        interpolated_targets: interpolated.len(),
        first_interpolated_t_s: interpolated.first().map(|&m| times[m]),
        total_time_s: 0.0,
    };

    let mut converged = false;
    let mut q_new = vec![[0.0; 3]; m_pts];
    for iteration in 0..settings.max_iterations {
        if iteration > 0 {
            a_values.clear();
            layout.for_each_entry(&jac, |_, _, v| a_values.push(v));
            a_pattern.scatter(&a_values, &mut a_nz);
            layout.fill_b(&c, &q_lin, &p_lin, &jac, &y, limits, &mut b);
            fill_q(&c, &mut qv);
            let upd = |e: clarabel::solver::DataUpdateError| TrajectoryError::Solver {
                iteration,
                status: format!("data update: {e}"),
            };
            solver.update_A(&a_nz).map_err(upd)?;
            solver.update_b(&b).map_err(upd)?;
            solver.update_q(&qv).map_err(upd)?;
        }
        solver.solve();
        let sol = &solver.solution;
        report.iterations = iteration + 1;
        report.solve_time_s.push(sol.solve_time);
        report.qp_iterations.push(sol.iterations);
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            s @ (SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible) => {
                return Err(TrajectoryError::Infeasible { iteration, status: status_name(s) })
            }
            s => return Err(TrajectoryError::Solver { iteration, status: status_name(s) }),
        }
        let mut step: f64 = 0.0;
        for (ci, d) in c.iter_mut().zip(&sol.x[..3 * k]) {
            *ci += d;
            step = step.max(d.abs());
        }
        for m in 0..m_pts {
            for j in 0..3 {
                let mut q = 0.0;
                for i in 0..4 {
                    q += layout.w[m][i] * c[layout.col_c(j, layout.seg[m] + i)];
                }
                q_new[m][j] = q;
            }
        }
        if iteration == 0 {
            step = q_new
                .iter()
                .zip(&q_lin)
                .flat_map(|(a, b)| (0..3).map(move |j| (a[j] - b[j]).abs()))
                .fold(0.0, f64::max);
        }
        let p_new = fk_at(&q_new, iteration)?;
        let mut lin_err: f64 = 0.0;
        for m in 0..m_pts {
            let dq = [q_new[m][0] - q_lin[m][0], q_new[m][1] - q_lin[m][1], q_new[m][2] - q_lin[m][2]];
            let mut e2 = 0.0;
            for r in 0..3 {
                let pred = p_lin[m][r] + jac[m][r][0] * dq[0] + jac[m][r][1] * dq[1] + jac[m][r][2] * dq[2];
                e2 += (p_new[m][r] - pred).powi(2);
            }
            lin_err = lin_err.max(e2.sqrt());
        }
        report.linearisation_error_m.push(lin_err);
        report.step_rad.push(step);
        q_lin.copy_from_slice(&q_new);
        p_lin = p_new;
        if lin_err < settings.linearisation_tol_m && step < settings.step_tol_rad {
            converged = true;
            break;
        }
        jac = jac_at(&q_lin, iteration + 1)?;
    }
    if !converged {
        return Err(TrajectoryError::NotConverged {
            iterations: report.iterations,
            linearisation_m: report.linearisation_error_m.last().copied().unwrap_or(f64::NAN),
            step_rad: report.step_rad.last().copied().unwrap_or(f64::NAN),
        });
    }

    // Residual at the evaluation points.
    let (mut sum2, mut max): (f64, f64) = (0.0, 0.0);
    for m in 0..m_pts {
        let e = dist(p_lin[m], y[m]);
        sum2 += e * e;
        max = max.max(e);
    }
    report.residual_eval_rms_m = (sum2 / m_pts as f64).sqrt();
    report.residual_eval_max_m = max;

    let spline: [CubicBSpline; 3] =
        std::array::from_fn(|j| CubicBSpline { t0_s: ta, h_s: h, segments, c: c[j * k..(j + 1) * k].to_vec() });
    // The velocity limit, on the plan itself (module docs).
    for (j, sp) in spline.iter().enumerate() {
        let (peak, t_peak) = sp.peak_rate();
        report.peak_velocity_rad_per_s[j] = peak;
        if peak > settings.v_max_rad_per_s {
            return Err(TrajectoryError::Velocity {
                sample: demo.nearest_sample(t_peak),
                t_s: t_peak,
                joint: j,
                needed_rad_per_s: peak,
                limit_rad_per_s: settings.v_max_rad_per_s,
            });
        }
    }
    let dt = settings.control_period_s;
    let len = ((duration / dt) * (1.0 + 1e-12)).floor() as usize + 1;
    let mut q_out: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(len));
    let mut qd_out = q_out.clone();
    let mut qdd_out = q_out.clone();
    let (mut sum2, mut max): (f64, f64) = (0.0, 0.0);
    for i in 0..len {
        let t = ta + i as f64 * dt;
        let mut q = [0.0; 3];
        for j in 0..3 {
            let (v, vd, vdd) = spline[j].eval(t);
            q[j] = v;
            q_out[j].push(v);
            qd_out[j].push(vd);
            qdd_out[j].push(vdd);
        }
        let p = geometry.forward_any(q).map_err(|source| TrajectoryError::Kinematics {
            iteration: report.iterations,
            t_s: t,
            source,
        })?;
        let e = dist(p, demo.interpolate(t));
        sum2 += e * e;
        max = max.max(e);
    }
    report.residual_full_rms_m = (sum2 / len as f64).sqrt();
    report.residual_full_max_m = max;
    report.total_time_s = started.elapsed().as_secs_f64();
    Ok(JointPlan { t0_s: ta, dt_s: dt, q: q_out, qd: qd_out, qdd: qdd_out, spline, report })
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn spline_derivatives_match_finite_differences_and_are_continuous() {
        let s = CubicBSpline { t0_s: 0.5, h_s: 0.1, segments: 4, c: vec![0.0, 0.3, -0.2, 0.5, 0.1, 0.4, 0.2] };
        let e = 1e-6;
        for &t in &[0.52, 0.6, 0.63, 0.7, 0.85, 0.899] {
            let (q, qd, qdd) = s.eval(t);
            let (qp, qdp, _) = s.eval(t + e);
            let (qm, qdm, _) = s.eval(t - e);
            assert!(((qp - qm) / (2.0 * e) - qd).abs() < 1e-6, "t = {t}");
            // q''' jumps at the knots: the central difference is off by about e · jump / 4 there.
            assert!(((qdp - qdm) / (2.0 * e) - qdd).abs() < 1e-2, "t = {t}");
            let _ = q;
        }
        // At a knot both neighbouring segments agree on q, q', q''.
        let left = {
            let c = &s.c[0..4];
            let (b, bd, bdd) = (basis(1.0), basis_d(1.0), basis_dd(1.0));
            (0..4).fold((0.0, 0.0, 0.0), |acc, i| (acc.0 + b[i] * c[i], acc.1 + bd[i] * c[i], acc.2 + bdd[i] * c[i]))
        };
        let right = {
            let c = &s.c[1..5];
            let (b, bd, bdd) = (basis(0.0), basis_d(0.0), basis_dd(0.0));
            (0..4).fold((0.0, 0.0, 0.0), |acc, i| (acc.0 + b[i] * c[i], acc.1 + bd[i] * c[i], acc.2 + bdd[i] * c[i]))
        };
        assert!(
            (left.0 - right.0).abs() < 1e-15 && (left.1 - right.1).abs() < 1e-15 && (left.2 - right.2).abs() < 1e-14
        );
    }

    #[test]
    fn the_peak_rate_is_the_densely_sampled_maximum_of_the_derivative() {
        let s = CubicBSpline { t0_s: 0.5, h_s: 0.1, segments: 4, c: vec![0.0, 0.3, -0.2, 0.5, 0.1, 0.4, 0.2] };
        let (peak, at) = s.peak_rate();
        let n = 400_000;
        let (mut dense, mut dense_at) = (0.0_f64, 0.0);
        for i in 0..=n {
            let t = 0.5 + 0.4 * i as f64 / n as f64;
            let v = s.eval(t).1.abs();
            if v > dense {
                (dense, dense_at) = (v, t);
            }
        }
        // The dense maximum is below the exact one, by at most the sampling's second-order error.
        assert!(dense <= peak * (1.0 + 1e-12) && peak - dense < 1e-6 * peak, "{peak} vs {dense}");
        assert!((at - dense_at).abs() < 1e-5, "{at} vs {dense_at}");
        assert!((s.eval(at).1.abs() - peak).abs() < 1e-12 * peak);
    }

    #[test]
    fn the_smoothness_form_is_the_integral_of_the_squared_acceleration() {
        let (k, h) = (9, 0.05);
        let c: Vec<f64> = (0..k).map(|i| ((i * i) as f64 * 0.37).sin()).collect();
        let band = smoothness_band(k, h);
        let mut form = 0.0;
        for r in 0..k {
            for o in 0..4 {
                if r + o < k {
                    form += band[r][o] * c[r] * c[r + o] * if o == 0 { 1.0 } else { 2.0 };
                }
            }
        }
        let s = CubicBSpline { t0_s: 0.0, h_s: h, segments: k - 3, c };
        let n = 60_000;
        let dt = (k - 3) as f64 * h / n as f64;
        let integral: f64 = (0..n).map(|i| s.eval((i as f64 + 0.5) * dt).2.powi(2) * dt).sum();
        assert!((form - integral).abs() < 1e-6 * integral, "{form} vs {integral}");
    }

    #[test]
    fn settings_are_validated() {
        assert!(TrajectorySettings::default().validate().is_ok());
        let bad = TrajectorySettings { knot_spacing_s: 0.0, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("knot_spacing_s"));
        let bad = TrajectorySettings { smoothness_weight: f64::NAN, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("smoothness_weight"));
        let bad = TrajectorySettings { max_iterations: 0, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("max_iterations"));
    }
}
