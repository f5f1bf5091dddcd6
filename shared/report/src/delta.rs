//! The Delta robot's workspace plot (`pliant delta workspace`): a top view of the reachable region's
//! boundary at each height, one colour per height with a legend, beside the x-z section at
//! `y = 0` with the same heights marked. Axes in mm.

use std::path::Path;

use pliant_model::delta::DeltaWorkspace;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::canvas::{chart_on, draw_legend, draw_mesh, write_to_path, Drawing};
use crate::plot::{COLOURS, FONT_FAMILY};
use crate::ReportError;

/// Pixel size of the workspace figure (two square-ish panels side by side).
pub const WORKSPACE_SIZE: (u32, u32) = (1400, 700);

const TITLE: &str = "Delta workspace";

/// Writes the workspace figure to `path`: SVG when it ends in `.svg`, PNG when it ends in `.png`,
/// atomically (temporary file in the same folder, fsync, rename); the folder must exist.
///
/// The left panel is the top view (x-y, mm, equal scales): each slice's boundary as a closed line
/// in its own colour, labelled with its height; a slice whose axis point is unreachable has no
/// boundary and shows its reachable grid points as dots instead. The right panel is the x-z
/// section at `y = 0` (mm): the reachable interval's outline in grey, each slice's height as a
/// line across the slice's extent on `y = 0` in the slice's colour.
///
/// Errors: another extension, no slice with any reachable point, or the plotting library failing.
pub fn delta_workspace_figure(workspace: &DeltaWorkspace, path: &Path) -> Result<(), ReportError> {
    let extent =
        extent_mm(workspace).ok_or_else(|| ReportError::NoPlottableData { figure: TITLE.into(), log_y: false })?;
    write_to_path(&WorkspaceDrawing { workspace, extent }, path, WORKSPACE_SIZE)
}

struct WorkspaceDrawing<'a> {
    workspace: &'a DeltaWorkspace,
    extent: Extent,
}

impl Drawing for WorkspaceDrawing<'_> {
    fn title(&self) -> &str {
        TITLE
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String> {
        draw(root, self.workspace, self.extent)
    }
}

/// The plotted ranges, mm: half side of the (square) top view, and the section's z range.
#[derive(Debug, Clone, Copy)]
struct Extent {
    half_mm: f64,
    z_lo_mm: f64,
    z_hi_mm: f64,
}

fn extent_mm(ws: &DeltaWorkspace) -> Option<Extent> {
    let mut half: f64 = 0.0;
    let mut any = false;
    for s in &ws.slices {
        for p in s.boundary.iter().chain(&s.reachable) {
            if p[0].is_finite() && p[1].is_finite() {
                half = half.max(p[0].abs()).max(p[1].abs());
                any = true;
            }
        }
    }
    if !any {
        return None;
    }
    for r in &ws.section_xz {
        half = half.max(r.x_min_m.abs()).max(r.x_max_m.abs());
    }
    let zs = ws.section_xz.iter().map(|r| r.z_m).chain(ws.slices.iter().map(|s| s.z_m));
    let (lo, hi) = zs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), z| (a.min(z), b.max(z)));
    let half_mm = 1e3 * half.max(1e-6) * 1.1;
    let pad = (1e3 * (hi - lo) * 0.08).max(1.0);
    Some(Extent { half_mm, z_lo_mm: 1e3 * lo - pad, z_hi_mm: 1e3 * hi + pad })
}

fn label(z_m: f64, has_boundary: bool) -> String {
    let z = format!("z = {:.1} mm", z_m * 1e3);
    if has_boundary {
        z
    } else {
        format!("{z} (axis unreachable: grid points)")
    }
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, ws: &DeltaWorkspace, ext: Extent) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(TITLE, (FONT_FAMILY, 28)).map_err(err)?;
    let (left, right) = root.split_horizontally(WORKSPACE_SIZE.0 / 2);
    let h = ext.half_mm;

    // Top view.
    let mut top = chart_on(&left, "top view (x-y)", -h..h, -h..h)?;
    draw_mesh(&mut top, "x (mm)", "y (mm)")?;
    for (i, s) in ws.slices.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let mm = |p: &[f64; 2]| (p[0] * 1e3, p[1] * 1e3);
        let anno = if s.boundary.is_empty() {
            top.draw_series(s.reachable.iter().map(|p| Circle::new(mm(p), 1, colour.filled()))).map_err(err)?
        } else {
            let closed = s.boundary.iter().chain(s.boundary.first()).map(mm);
            top.draw_series(LineSeries::new(closed, colour.stroke_width(2))).map_err(err)?
        };
        anno.label(label(s.z_m, !s.boundary.is_empty()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3)));
    }
    draw_legend(&mut top, SeriesLabelPosition::UpperRight)?;

    // Side view: the x-z section at y = 0.
    let mut side = chart_on(&right, "side view (x-z section at y = 0)", -h..h, ext.z_lo_mm..ext.z_hi_mm)?;
    draw_mesh(&mut side, "x (mm)", "z (mm, up)")?;
    if !ws.section_xz.is_empty() {
        // Rows run top to bottom: down the right edge, back up the left one.
        let outline: Vec<(f64, f64)> = ws
            .section_xz
            .iter()
            .map(|r| (r.x_max_m * 1e3, r.z_m * 1e3))
            .chain(ws.section_xz.iter().rev().map(|r| (r.x_min_m * 1e3, r.z_m * 1e3)))
            .collect();
        side.draw_series(std::iter::once(Polygon::new(outline.clone(), RGBColor(200, 200, 200).mix(0.5))))
            .map_err(err)?;
        let closed = outline.iter().copied().chain(outline.first().copied());
        side.draw_series(LineSeries::new(closed, RGBColor(90, 90, 90).stroke_width(2)))
            .map_err(err)?
            .label("reachable at y = 0")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], RGBColor(90, 90, 90).stroke_width(3)));
    }
    for (i, s) in ws.slices.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        // The slice's extent on the line y = 0: its boundary points there (directions 0 and pi)
        // and its grid points on that row.
        let on_row = s.boundary.iter().filter(|p| p[1].abs() <= 1e-9);
        let on_grid = s.reachable.iter().filter(|p| p[1].abs() <= 0.5 * s.grid_step_m);
        let xs = on_row.chain(on_grid).map(|p| p[0] * 1e3);
        let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
        if lo <= hi {
            let z = s.z_m * 1e3;
            side.draw_series(LineSeries::new([(lo, z), (hi, z)], colour.stroke_width(2))).map_err(err)?;
        }
    }
    draw_legend(&mut side, SeriesLabelPosition::UpperRight)?;
    root.present().map_err(err)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use pliant_model::delta::{DeltaGeometry, WorkspaceOptions};

    fn workspace() -> DeltaWorkspace {
        let g = DeltaGeometry::qb_delta();
        let options = WorkspaceOptions { directions: 48, grid_cells: 30, tolerance_m: 1e-6, section_rows: 40 };
        let heights = g.suggested_heights(4, &options).unwrap();
        g.workspace(&heights, &options).unwrap()
    }

    #[test]
    fn the_workspace_figure_is_a_non_empty_svg_with_a_legend_per_height() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("workspace.svg");
        let ws = workspace();
        delta_workspace_figure(&ws, &path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.len() > 1000);
        assert!(text.trim_start().starts_with("<svg") || text.trim_start().starts_with("<?xml"), "{}", &text[..80]);
        assert!(text.trim_end().ends_with("</svg>"));
        for s in &ws.slices {
            assert!(text.contains(&label(s.z_m, true)), "no legend entry for z = {}", s.z_m);
        }
        for words in ["x (mm)", "y (mm)", "z (mm, up)", "side view"] {
            assert!(text.contains(words), "{words}");
        }
        // Atomic: nothing but the figure is left in the folder.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn the_workspace_figure_writes_png_too_and_refuses_other_names() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("workspace.png");
        delta_workspace_figure(&workspace(), &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"));
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        let err = delta_workspace_figure(&workspace(), &dir.path().join("workspace.pdf")).unwrap_err();
        assert!(matches!(err, ReportError::InvalidPath { .. }), "{err}");
        // A folder that does not exist is named, in words (not the image crate's Debug text).
        let err = delta_workspace_figure(&workspace(), &dir.path().join("nodir/ws.png")).unwrap_err().to_string();
        assert!(err.contains("nodir") && err.contains("folder does not exist"), "{err}");
    }

    #[test]
    fn an_empty_workspace_is_an_error_not_a_blank_figure() {
        let g = DeltaGeometry::qb_delta();
        let ws = g.workspace(&[1.0], &WorkspaceOptions::default()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let err = delta_workspace_figure(&ws, &dir.path().join("w.svg")).unwrap_err();
        assert!(matches!(err, ReportError::NoPlottableData { .. }), "{err}");
    }
}
