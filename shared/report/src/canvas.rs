//! What every hand-drawn (non-[`crate::Figure`]) chart of this crate shares: writing a drawing
//! to SVG and PNG atomically, the house style of axes and legends, and charts with equal scales
//! on both axes.

use std::ops::Range;
use std::path::{Path, PathBuf};

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::output::write_file_atomic;
use crate::plot::{ensure_font, Format, FONT_BYTES, FONT_FAMILY, SCALE};
use crate::ReportError;

/// A chart drawn by hand onto any plotters backend.
pub(crate) trait Drawing {
    /// Named in errors.
    fn title(&self) -> &str;
    /// Draws the whole picture onto `root` (filling its background).
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

/// A 2-D chart of `f64` axes.
pub(crate) type Chart2d<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

fn svg_text(d: &impl Drawing, size: (u32, u32)) -> Result<String, ReportError> {
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        d.draw(&root).map_err(|message| ReportError::Plot { figure: d.title().into(), message })?;
    }
    Ok(text)
}

/// Draws `d` as a PNG (8-bit RGB) to `path`, atomically; with `dpi`, the file says its
/// resolution (a `pHYs` chunk), so that a paper's figure takes its printed width from it.
fn write_png(d: &impl Drawing, path: &Path, size: (u32, u32), dpi: Option<f64>) -> Result<(), ReportError> {
    let plot_err = |message: String| ReportError::Plot { figure: d.title().into(), message };
    let mut rgb = vec![0u8; 3 * size.0 as usize * size.1 as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        d.draw(&root).map_err(plot_err)?;
    }
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, size.0, size.1);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        // A figure is written once and read many times: the smallest file.
        encoder.set_compression(png::Compression::Best);
        encoder.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        if let Some(dpi) = dpi {
            let per_metre = (dpi / 0.0254).round() as u32;
            encoder.set_pixel_dims(Some(png::PixelDimensions {
                xppu: per_metre,
                yppu: per_metre,
                unit: png::Unit::Meter,
            }));
        }
        let encode_err = |e: png::EncodingError| plot_err(format!("encoding the PNG: {e}"));
        let mut writer = encoder.write_header().map_err(encode_err)?;
        writer.write_image_data(&rgb).map_err(encode_err)?;
        writer.finish().map_err(encode_err)?;
    }
    write_file_atomic(path, &bytes)
}

/// Writes `d` to `path`: SVG when it ends in `.svg`, PNG when it ends in `.png`, atomically; the
/// folder must exist.
pub(crate) fn write_to_path(d: &impl Drawing, path: &Path, size: (u32, u32)) -> Result<(), ReportError> {
    let svg = match path.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("svg") => true,
        Some(e) if e.eq_ignore_ascii_case("png") => false,
        _ => {
            return Err(ReportError::InvalidPath {
                path: path.to_path_buf(),
                reason: "a figure is written as .svg or .png",
            })
        }
    };
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty() && !p.is_dir()) {
        return Err(ReportError::InvalidPath {
            path: dir.to_path_buf(),
            reason: "the figure's folder does not exist (create it first)",
        });
    }
    ensure_font()?;
    if svg {
        write_file_atomic(path, svg_text(d, size)?.as_bytes())
    } else {
        write_png(d, path, size, None)
    }
}

/// Checks that `stem` is a plain file name, registers the font and creates `dir`: what every
/// figure writer does first.
fn prepare_dir(dir: &Path, stem: &str) -> Result<(), ReportError> {
    if stem.is_empty() || stem.contains(['/', '\\']) || stem == "." || stem == ".." {
        return Err(ReportError::InvalidPath {
            path: PathBuf::from(stem),
            reason: "a plot stem must be a plain file name",
        });
    }
    ensure_font()?;
    std::fs::create_dir_all(dir).map_err(|e| ReportError::io(dir, e))
}

/// Writes `<dir>/<stem>.png` and, with `svg_too`, `<dir>/<stem>.svg`, each atomically; `dir` is
/// created if needed and `stem` must be a plain file name.
pub(crate) fn write_to_dir(
    d: &impl Drawing,
    dir: &Path,
    stem: &str,
    size: (u32, u32),
    svg_too: bool,
) -> Result<(), ReportError> {
    prepare_dir(dir, stem)?;
    if svg_too {
        write_file_atomic(&dir.join(format!("{stem}.svg")), svg_text(d, size)?.as_bytes())?;
    }
    write_png(d, &dir.join(format!("{stem}.png")), size, None)
}

/// Writes `d`, drawn at [`crate::plot::SCALE`] canvas units per pt on a canvas of `size` units,
/// to `<dir>/<stem>.<ext>` in each of `formats`, atomically: the PNG as drawn (300 dpi), the
/// SVG sized in pt, the PDF drawn by [`crate::pdf::PdfBackend`] (vector, the font embedded). `dir` is created if needed and `stem` must
/// be a plain file name. Returns the file names written.
pub(crate) fn write_formats(
    d: &impl Drawing,
    dir: &Path,
    stem: &str,
    size: (u32, u32),
    formats: &[Format],
) -> Result<Vec<String>, ReportError> {
    prepare_dir(dir, stem)?;
    let mut written = Vec::new();
    for &format in formats {
        let name = format!("{stem}.{}", format.extension());
        let path = dir.join(&name);
        match format {
            Format::Png => write_png(d, &path, size, Some(crate::plot::PNG_DPI))?,
            Format::Svg => write_file_atomic(&path, sized_in_pt(&svg_text(d, size)?, size).as_bytes())?,
            Format::Pdf => {
                let pdf = crate::pdf::draw_pdf(size, SCALE, FONT_BYTES, |root| d.draw(root))
                    .map_err(|message| ReportError::Plot { figure: d.title().into(), message })?;
                write_file_atomic(&path, &pdf)?
            }
        }
        written.push(name);
    }
    Ok(written)
}

/// An SVG of plotters' (`width="W" height="H"` in canvas units) sized in pt, its view box kept.
fn sized_in_pt(svg: &str, (w, h): (u32, u32)) -> String {
    let units = format!("width=\"{w}\" height=\"{h}\"");
    let pt = |v: u32| tidy(f64::from(v) / SCALE);
    svg.replacen(&units, &format!("width=\"{}pt\" height=\"{}pt\"", pt(w), pt(h)), 1)
}

fn tidy(v: f64) -> String {
    let s = format!("{v:.2}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The house style of a hand-drawn chart's grid, ticks and axis names.
pub(crate) fn draw_mesh<DB: DrawingBackend>(chart: &mut Chart2d<'_, DB>, x: &str, y: &str) -> Result<(), String> {
    chart
        .configure_mesh()
        .x_desc(x)
        .y_desc(y)
        .axis_desc_style((FONT_FAMILY, 18))
        .label_style((FONT_FAMILY, 14))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(200, 200, 200))
        .draw()
        .map_err(|e| e.to_string())
}

/// The house style of a hand-drawn chart's legend, at `position`.
pub(crate) fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart2d<'a, DB>,
    position: SeriesLabelPosition,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .label_font((FONT_FAMILY, 15))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .margin(10)
        .draw()
        .map_err(|e| e.to_string())
}

/// Pixel sizes of a chart's frame on `area`.
const MARGIN: u32 = 16;
const X_LABEL_AREA: u32 = 50;
const Y_LABEL_AREA: u32 = 70;

/// A chart on `area` with a caption, the house margins and label areas, over `x` and `y`.
pub(crate) fn chart_on<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: &str,
    x: Range<f64>,
    y: Range<f64>,
) -> Result<Chart2d<'a, DB>, String> {
    ChartBuilder::on(area)
        .caption(caption, (FONT_FAMILY, 20))
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x, y)
        .map_err(|e| e.to_string())
}

/// Widens `x` or `y` about its centre so one unit is as many pixels on both axes of a plotting
/// area of `(width, height)` pixels.
pub(crate) fn equal_scales(x: Range<f64>, y: Range<f64>, (w, h): (u32, u32)) -> (Range<f64>, Range<f64>) {
    let (w, h) = (f64::from(w.max(1)), f64::from(h.max(1)));
    let (sx, sy) = ((x.end - x.start) / w, (y.end - y.start) / h);
    let widen = |r: Range<f64>, span: f64| {
        let c = 0.5 * (r.start + r.end);
        c - 0.5 * span..c + 0.5 * span
    };
    if sx >= sy {
        (x, widen(y, sx * h))
    } else {
        (widen(x, sy * w), y)
    }
}

/// A chart as [`chart_on`] whose ranges contain `x` and `y` with one unit as long on both axes
/// (the plotting area measured on a first, undrawn build).
pub(crate) fn equal_chart_on<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: &str,
    x: Range<f64>,
    y: Range<f64>,
) -> Result<Chart2d<'a, DB>, String> {
    // The caption is drawn at build time: measure on an area without it, as tall as the chart's.
    let (_, text_h) =
        area.estimate_text_size(caption, &(FONT_FAMILY, 20).into_text_style(area)).map_err(|e| e.to_string())?;
    let (w, h) = area.dim_in_pixel();
    let inner_w = w.saturating_sub(2 * MARGIN + Y_LABEL_AREA);
    // plotters puts the caption's height plus a pad of its half (at most 5 px) twice above the chart.
    let caption_h = text_h + 2 * (text_h / 2).min(5);
    let inner_h = h.saturating_sub(2 * MARGIN + X_LABEL_AREA + caption_h);
    let (x, y) = equal_scales(x, y, (inner_w, inner_h));
    chart_on(area, caption, x, y)
}

/// The corner of a plotting area where a legend of `w` by `h` (fractions of the area) covers the
/// fewest samples of `runs` (polylines in coordinates normalised to `0..1` on both axes, `y`
/// up): upper right, upper left, lower right, lower left, in that order on ties.
pub(crate) fn least_covered_corner(
    runs: impl IntoIterator<Item = Vec<(f64, f64)>>,
    w: f64,
    h: f64,
) -> SeriesLabelPosition {
    let corners = [
        (SeriesLabelPosition::UpperRight, 1.0 - w, 1.0 - h),
        (SeriesLabelPosition::UpperLeft, 0.0, 1.0 - h),
        (SeriesLabelPosition::LowerRight, 1.0 - w, 0.0),
        (SeriesLabelPosition::LowerLeft, 0.0, 0.0),
    ];
    let mut hits = [0usize; 4];
    let mut count = |px: f64, py: f64| {
        for (hit, &(_, cx, cy)) in hits.iter_mut().zip(&corners) {
            if px >= cx && px <= cx + w && py >= cy && py <= cy + h {
                *hit += 1;
            }
        }
    };
    for norm in runs {
        // Sample along each line segment so sparse data still counts.
        for pair in norm.windows(2) {
            let ((ax, ay), (bx, by)) = (pair[0], pair[1]);
            for k in 0..8 {
                let t = f64::from(k) / 8.0;
                count(ax + (bx - ax) * t, ay + (by - ay) * t);
            }
        }
        if let Some(&(px, py)) = norm.last() {
            count(px, py);
        }
    }
    let best = (0..4).min_by_key(|&i| (hits[i], i)).unwrap_or(0);
    corners[best].0.clone()
}
