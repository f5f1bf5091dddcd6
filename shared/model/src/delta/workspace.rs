//! The reachable workspace of a Delta robot: pure computation, no I/O.
//!
//! A point is **reachable** when [`DeltaGeometry::inverse`] solves it (every arm reaches it elbow
//! out with its joint angle within `[q_min_rad, q_max_rad]`) and [`DeltaGeometry::forward`] of
//! those angles gives the point back (to `1e-9` of the horizontal reach). The second condition
//! drops the mirror image of the workspace above the plane of the three sphere centres, which the
//! per-arm inverse kinematics solves too (the platform above the base, forearms pointing up) but
//! which is not the lower branch that the forward kinematics, and the robot, take. (A point
//! reachable only elbow in is not counted either: it is not what the inverse kinematics commands.)
//!
//! - A [`WorkspaceSlice`] is the horizontal section at one height `z`: the reachable points of a
//!   square x-y grid centred on the axis, and a boundary found per direction from the axis by
//!   marching outward one grid step at a time until the inverse kinematics first fails, then
//!   bisecting between the last success and that failure to `tolerance_m`. The boundary is
//!   therefore the outline of the part of the section that is star-shaped about the axis; it is
//!   empty when the axis point `(0, 0, z)` itself is unreachable.
//! - The x-z section ([`SectionRow`]) at `y = 0` gives, for each of evenly spaced heights, the
//!   smallest and largest reachable `x` (scanned on the grid, both ends refined by bisection): the
//!   side view's silhouette.
//!
//! Cost: a slice takes `(2 grid_cells + 1)^2` inverse kinematics on the grid plus about
//! `directions * (grid_cells + log2(step / tolerance))` along the rays; the section
//! `section_rows * (2 grid_cells + 1)` plus its bisections. The defaults take milliseconds.

use serde::{Deserialize, Serialize};

use super::{DeltaError, DeltaGeometry};

/// How finely to sample the workspace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorkspaceOptions {
    /// Boundary directions per slice, evenly spaced counter-clockwise from `+x` (at least 3).
    pub directions: usize,
    /// Grid cells from the axis to the edge of the search square (at least 2): the grid step is
    /// [`DeltaGeometry::max_horizontal_reach_m`] / `grid_cells`, and so is the outward march's step.
    pub grid_cells: usize,
    /// Bisection stops when the bracket is narrower than this, m (> 0).
    pub tolerance_m: f64,
    /// Heights of the x-z section, evenly spaced over the vertical reach (at least 2).
    pub section_rows: usize,
}

impl Default for WorkspaceOptions {
    fn default() -> Self {
        Self { directions: 72, grid_cells: 60, tolerance_m: 1e-6, section_rows: 80 }
    }
}

impl WorkspaceOptions {
    fn validate(&self) -> Result<(), DeltaError> {
        let bad = |why: String| Err(DeltaError::Workspace { why });
        if self.directions < 3 {
            return bad(format!("directions must be at least 3, got {}", self.directions));
        }
        if self.grid_cells < 2 {
            return bad(format!("grid_cells must be at least 2, got {}", self.grid_cells));
        }
        if !(self.tolerance_m > 0.0 && self.tolerance_m.is_finite()) {
            return bad(format!("tolerance_m must be > 0, got {}", self.tolerance_m));
        }
        if self.section_rows < 2 {
            return bad(format!("section_rows must be at least 2, got {}", self.section_rows));
        }
        Ok(())
    }
}

/// The horizontal section of the workspace at one height.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkspaceSlice {
    /// Height of the section (base frame, z up), m.
    pub z_m: f64,
    /// Boundary points `[x, y]` (m), one per direction, counter-clockwise from `+x`, each the last
    /// reachable point of its ray from the axis (within `tolerance_m` of the first unreachable
    /// one). Empty when the axis point is unreachable.
    pub boundary: Vec<[f64; 2]>,
    /// The rays' directions, rad, as long as `boundary` (empty with it).
    pub directions_rad: Vec<f64>,
    /// The grid's reachable points `[x, y]`, m.
    pub reachable: Vec<[f64; 2]>,
    /// The grid's step, m (the grid holds `(2 grid_cells + 1)^2` points centred on the axis).
    pub grid_step_m: f64,
    /// How many grid points were tested.
    pub grid_points: usize,
}

impl WorkspaceSlice {
    /// Whether the axis point `(0, 0, z)` is reachable (then `boundary` is not empty).
    pub fn axis_reachable(&self) -> bool {
        !self.boundary.is_empty()
    }

    /// The reachable area estimated from the grid, m^2.
    pub fn grid_area_m2(&self) -> f64 {
        self.reachable.len() as f64 * self.grid_step_m * self.grid_step_m
    }

    /// The area enclosed by the boundary polygon (shoelace), m^2; 0 without a boundary.
    pub fn boundary_area_m2(&self) -> f64 {
        let n = self.boundary.len();
        let twice: f64 = (0..n)
            .map(|k| {
                let (a, b) = (self.boundary[k], self.boundary[(k + 1) % n]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        0.5 * twice.abs()
    }
}

/// One height of the x-z section at `y = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SectionRow {
    /// Height, m.
    pub z_m: f64,
    /// Smallest and largest reachable `x` on the line `y = 0` at this height, m.
    pub x_min_m: f64,
    pub x_max_m: f64,
}

/// The workspace at a few heights plus its x-z section: what `pliant delta workspace` plots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeltaWorkspace {
    /// One slice per requested height, in the order given.
    pub slices: Vec<WorkspaceSlice>,
    /// The x-z section at `y = 0`, top to bottom; heights with nothing reachable are left out.
    pub section_xz: Vec<SectionRow>,
}

impl DeltaGeometry {
    /// The largest horizontal distance of the platform centre from the axis that any arm could
    /// reach: `|R - r| + L + l`, m. The workspace search square's half side.
    pub fn max_horizontal_reach_m(&self) -> f64 {
        (self.base_radius_m - self.platform_radius_m).abs() + self.upper_arm_m + self.forearm_m
    }

    /// Whether `p` is in the workspace (module docs): [`Self::inverse`] solves it, which means
    /// elbow out, within the joint limits, and the forward kinematics of the answer is `p` again.
    pub fn reachable(&self, p: [f64; 3]) -> bool {
        self.inverse(p).is_ok()
    }

    /// The horizontal section of the workspace at height `z_m` (module docs).
    pub fn workspace_slice(&self, z_m: f64, options: &WorkspaceOptions) -> Result<WorkspaceSlice, DeltaError> {
        self.validate()?;
        options.validate()?;
        if !z_m.is_finite() {
            return Err(DeltaError::Workspace { why: format!("the height must be finite, got {z_m}") });
        }
        let reach = self.max_horizontal_reach_m();
        let step = reach / options.grid_cells as f64;
        let cells = options.grid_cells as i64;
        let mut reachable = Vec::new();
        for iy in -cells..=cells {
            for ix in -cells..=cells {
                let (x, y) = (ix as f64 * step, iy as f64 * step);
                if self.reachable([x, y, z_m]) {
                    reachable.push([x, y]);
                }
            }
        }
        let side = (2 * options.grid_cells + 1).pow(2);
        let (mut boundary, mut directions_rad) = (Vec::new(), Vec::new());
        if self.reachable([0.0, 0.0, z_m]) {
            for k in 0..options.directions {
                let theta = 2.0 * std::f64::consts::PI * k as f64 / options.directions as f64;
                let (c, s) = (theta.cos(), theta.sin());
                let at = |rho: f64| [rho * c, rho * s, z_m];
                let rho = self.ray_exit(&at, step, reach, options.tolerance_m);
                boundary.push([rho * c, rho * s]);
                directions_rad.push(theta);
            }
        }
        Ok(WorkspaceSlice { z_m, boundary, directions_rad, reachable, grid_step_m: step, grid_points: side })
    }

    /// Along `at(rho)` for `rho >= 0` (with `at(0)` reachable): the last reachable `rho` before
    /// the first failure, marching by `step` up to `limit` and then bisecting to `tolerance`.
    fn ray_exit(&self, at: &dyn Fn(f64) -> [f64; 3], step: f64, limit: f64, tolerance: f64) -> f64 {
        let mut lo = 0.0;
        loop {
            let hi = (lo + step).min(limit);
            if !self.reachable(at(hi)) {
                return self.bisect(at, lo, hi, tolerance);
            }
            if hi >= limit {
                return hi;
            }
            lo = hi;
        }
    }

    /// Bisection between a reachable `at(lo)` and an unreachable `at(hi)`: the last reachable
    /// parameter found, within `tolerance` of the first unreachable one.
    fn bisect(&self, at: &dyn Fn(f64) -> [f64; 3], mut lo: f64, mut hi: f64, tolerance: f64) -> f64 {
        while (hi - lo).abs() > tolerance {
            let mid = 0.5 * (lo + hi);
            if self.reachable(at(mid)) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// The x-z section at `y = 0` (module docs): `section_rows` heights evenly spaced from
    /// `L + l` above the base to `L + l` below it, top to bottom, keeping those where some `x`
    /// on the grid is reachable.
    pub fn workspace_section_xz(&self, options: &WorkspaceOptions) -> Result<Vec<SectionRow>, DeltaError> {
        self.validate()?;
        options.validate()?;
        let reach = self.max_horizontal_reach_m();
        let step = reach / options.grid_cells as f64;
        let cells = options.grid_cells as i64;
        let top = self.upper_arm_m + self.forearm_m;
        let mut rows = Vec::new();
        for k in 0..options.section_rows {
            let z = top - 2.0 * top * k as f64 / (options.section_rows - 1) as f64;
            let at = |x: f64| [x, 0.0, z];
            let hits: Vec<i64> = (-cells..=cells).filter(|&ix| self.reachable(at(ix as f64 * step))).collect();
            let (Some(&first), Some(&last)) = (hits.first(), hits.last()) else { continue };
            let (x_first, x_last) = (first as f64 * step, last as f64 * step);
            // Refine both ends outward: the first and last grid hits are reachable, their outer
            // neighbours are not (or lie beyond the reach, where nothing is).
            let x_min_m =
                if first > -cells { self.bisect(&at, x_first, x_first - step, options.tolerance_m) } else { x_first };
            let x_max_m =
                if last < cells { self.bisect(&at, x_last, x_last + step, options.tolerance_m) } else { x_last };
            rows.push(SectionRow { z_m: z, x_min_m, x_max_m });
        }
        Ok(rows)
    }

    /// The slices at `heights_m` and the x-z section: the data of `pliant delta workspace`.
    pub fn workspace(&self, heights_m: &[f64], options: &WorkspaceOptions) -> Result<DeltaWorkspace, DeltaError> {
        if heights_m.is_empty() {
            return Err(DeltaError::Workspace { why: "no heights given".into() });
        }
        let slices = heights_m.iter().map(|&z| self.workspace_slice(z, options)).collect::<Result<Vec<_>, _>>()?;
        Ok(DeltaWorkspace { slices, section_xz: self.workspace_section_xz(options)? })
    }

    /// `n` heights (m) spread over the part of the axis the platform can reach: the axis' highest
    /// and lowest reachable heights (found by scanning `section_rows` heights and bisecting to
    /// `tolerance_m`) split into `n + 1` equal parts, the `n` inner division points, top to
    /// bottom. Errors when no point of the axis is reachable or `n` is 0.
    pub fn suggested_heights(&self, n: usize, options: &WorkspaceOptions) -> Result<Vec<f64>, DeltaError> {
        self.validate()?;
        options.validate()?;
        if n == 0 {
            return Err(DeltaError::Workspace { why: "at least one height must be asked for".into() });
        }
        let top = self.upper_arm_m + self.forearm_m;
        let rows = options.section_rows.max(2 * n + 2);
        let step = 2.0 * top / (rows - 1) as f64;
        // Depth below `top` (so the parameter grows downward) of the reachable axis points.
        let on_axis = |depth: f64| [0.0, 0.0, top - depth];
        let hits: Vec<usize> = (0..rows).filter(|&k| self.reachable(on_axis(k as f64 * step))).collect();
        let (Some(&first), Some(&last)) = (hits.first(), hits.last()) else {
            return Err(DeltaError::Workspace { why: "no point of the central axis is reachable".into() });
        };
        let (d_first, d_last) = (first as f64 * step, last as f64 * step);
        let upper =
            if first > 0 { self.bisect(&on_axis, d_first, d_first - step, options.tolerance_m) } else { d_first };
        let lower =
            if last + 1 < rows { self.bisect(&on_axis, d_last, d_last + step, options.tolerance_m) } else { d_last };
        Ok((1..=n).map(|k| top - (upper + (lower - upper) * k as f64 / (n + 1) as f64)).collect())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn options() -> WorkspaceOptions {
        WorkspaceOptions { directions: 36, grid_cells: 40, tolerance_m: 1e-7, section_rows: 40 }
    }

    #[test]
    fn a_slice_through_the_middle_has_a_closed_reachable_boundary() {
        let g = DeltaGeometry::qb_delta();
        let s = g.workspace_slice(-0.17, &options()).unwrap();
        assert!(s.axis_reachable());
        assert_eq!(s.boundary.len(), 36);
        assert_eq!(s.directions_rad.len(), 36);
        assert_eq!(s.grid_points, 81 * 81);
        for (b, &theta) in s.boundary.iter().zip(&s.directions_rad) {
            assert!(b[0].is_finite() && b[1].is_finite());
            // Each boundary point is reachable, on its ray, and just beyond it is not.
            let rho = b[0].hypot(b[1]);
            assert!(rho > 0.0, "direction {theta}: boundary on the axis");
            assert!(g.reachable([b[0], b[1], s.z_m]), "{b:?}");
            let out = rho + 2e-7;
            assert!(!g.reachable([out * theta.cos(), out * theta.sin(), s.z_m]), "beyond {b:?}");
            assert!((b[1].atan2(b[0]) - theta).sin().abs() < 1e-12);
        }
        // Every reachable grid point is reachable; the grid and the polygon agree on the area
        // (to the grid's resolution: a ring one cell wide around the outline).
        assert!(s.reachable.iter().all(|p| g.reachable([p[0], p[1], s.z_m])));
        let (grid, poly) = (s.grid_area_m2(), s.boundary_area_m2());
        let perimeter: f64 = (0..36)
            .map(|k| {
                let (a, b) = (s.boundary[k], s.boundary[(k + 1) % 36]);
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .sum();
        assert!((grid - poly).abs() < perimeter * s.grid_step_m, "grid {grid} m^2, polygon {poly} m^2");
    }

    #[test]
    fn the_qb_delta_slice_has_its_threefold_symmetry() {
        // Arms at 0, 120, 240 degrees: the boundary radius repeats every 120 degrees (directions
        // 36 = 3 x 12) and is mirror-symmetric about each arm's plane.
        let g = DeltaGeometry::qb_delta();
        let s = g.workspace_slice(-0.16, &options()).unwrap();
        let rho: Vec<f64> = s.boundary.iter().map(|b| b[0].hypot(b[1])).collect();
        for k in 0..36 {
            assert!((rho[k] - rho[(k + 12) % 36]).abs() < 1e-6, "k = {k}: {} vs {}", rho[k], rho[(k + 12) % 36]);
            assert!((rho[k] - rho[(36 - k) % 36]).abs() < 1e-6, "k = {k}: mirror");
        }
    }

    #[test]
    fn heights_outside_the_reach_give_empty_slices_not_errors() {
        let g = DeltaGeometry::qb_delta();
        for z in [0.5, -0.5] {
            let s = g.workspace_slice(z, &options()).unwrap();
            assert!(!s.axis_reachable() && s.reachable.is_empty() && s.boundary_area_m2() == 0.0, "z = {z}");
        }
    }

    #[test]
    fn suggested_heights_lie_inside_the_axis_reach_top_to_bottom() {
        let g = DeltaGeometry::qb_delta();
        let h = g.suggested_heights(4, &options()).unwrap();
        assert_eq!(h.len(), 4);
        assert!(h.windows(2).all(|w| w[0] > w[1]), "{h:?}");
        for &z in &h {
            assert!(g.reachable([0.0, 0.0, z]), "{z}");
        }
        // The axis' reach by hand: all three arms alike, q from q_max (lowest) to where the
        // elbow-out solution's q drops to q_min (highest).
        let lowest = g.forward([g.q_max_rad; 3]).unwrap()[2];
        let highest = g.forward([g.q_min_rad; 3]).unwrap()[2];
        let (upper, lower) = (h[0] + (h[0] - h[1]), h[3] - (h[0] - h[1]));
        assert!((upper - highest).abs() < 1e-6, "{upper} vs {highest}");
        assert!((lower - lowest).abs() < 1e-6, "{lower} vs {lowest}");
    }

    #[test]
    fn the_xz_section_brackets_the_slices() {
        let g = DeltaGeometry::qb_delta();
        let rows = g.workspace_section_xz(&options()).unwrap();
        assert!(rows.len() > 5);
        assert!(rows.windows(2).all(|w| w[0].z_m > w[1].z_m));
        for r in &rows {
            assert!(r.x_min_m <= r.x_max_m);
            assert!(g.reachable([r.x_min_m, 0.0, r.z_m]) && g.reachable([r.x_max_m, 0.0, r.z_m]), "{r:?}");
            assert!(!g.reachable([r.x_max_m + 2e-7, 0.0, r.z_m]) && !g.reachable([r.x_min_m - 2e-7, 0.0, r.z_m]));
            // Where the axis is reachable, the slice's rays along +x and -x end where the row does
            // (the section here is an interval containing the axis).
            if g.reachable([0.0, 0.0, r.z_m]) {
                let s = g.workspace_slice(r.z_m, &options()).unwrap();
                assert!((s.boundary[0][0] - r.x_max_m).abs() < 1e-6, "{r:?} vs {:?}", s.boundary[0]);
                assert!((s.boundary[18][0] - r.x_min_m).abs() < 1e-6, "{r:?} vs {:?}", s.boundary[18]);
            }
        }
    }

    #[test]
    fn workspace_collects_slices_in_order_and_rejects_bad_input() {
        let g = DeltaGeometry::qb_delta();
        let w = g.workspace(&[-0.15, -0.2], &options()).unwrap();
        assert_eq!(w.slices.iter().map(|s| s.z_m).collect::<Vec<_>>(), vec![-0.15, -0.2]);
        assert!(!w.section_xz.is_empty());
        assert!(g.workspace(&[], &options()).unwrap_err().to_string().contains("no heights"));
        assert!(g.workspace(&[f64::NAN], &options()).unwrap_err().to_string().contains("finite"));
        let bad = WorkspaceOptions { directions: 2, ..options() };
        assert!(g.workspace_slice(-0.15, &bad).unwrap_err().to_string().contains("directions"));
        let bad = WorkspaceOptions { tolerance_m: 0.0, ..options() };
        assert!(g.workspace_section_xz(&bad).unwrap_err().to_string().contains("tolerance_m"));
        let broken = DeltaGeometry { upper_arm_m: 0.0, ..g };
        assert!(broken.workspace_slice(-0.15, &options()).unwrap_err().to_string().contains("upper_arm_m"));
        assert!(g.suggested_heights(0, &options()).is_err());
    }
}
